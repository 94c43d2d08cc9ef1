//! The arithmetic precision of the convolutions' products: fp32, or bf16 inputs with fp32
//! accumulation (what AVX512-BF16's `vdpbf16ps`, AMX-BF16 tiles and PyTorch's
//! `torch.autocast("cpu", dtype=torch.bfloat16)` convolutions compute).
//!
//! Under [`Precision::Bf16`] every convolution on the fast path ([`crate::nn::conv_train`]: all
//! plain convs of both families, at inference and in training) rounds its operands to bf16
//! (round to nearest, ties to even) before the product and accumulates in f32: the input and
//! weight in the forward, the output gradient with the input (weight gradient) or the weight
//! (input gradient) in the backward. Weights stay fp32 masters; BN, activations, the loss and
//! the optimiser stay fp32. Depthwise and grouped convs (MobileNet) and the few ops outside
//! the fast path stay fp32.
//!
//! The rounding is done on f32 values, so on a CPU without bf16 instructions this measures
//! bf16's accuracy cost exactly but runs slower than fp32 (a copy per operand); the speed
//! needs bf16 kernels on hardware that has them.
//!
//! The precision is process-wide (like the rayon pool the kernels run on): binaries set it
//! once from `--precision` or `[train] precision`, before any forward pass.

use std::sync::atomic::{AtomicU8, Ordering};

/// Arithmetic of the convolutions' products.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// f32 operands and accumulation.
    #[default]
    Fp32,
    /// Operands rounded to bf16 (8-bit mantissa), f32 accumulation.
    Bf16,
}

impl std::str::FromStr for Precision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "fp32" | "f32" => Ok(Precision::Fp32),
            "bf16" => Ok(Precision::Bf16),
            other => Err(format!(
                "unknown precision '{other}' (precisions: fp32, bf16)"
            )),
        }
    }
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        })
    }
}

/// A precision this device cannot run.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PrecisionError {
    /// bf16 asked for on a backend other than Flex.
    #[error(
        "--precision bf16 runs on the flex (CPU) backend only (its convolutions round their \
         operands); this device is {0}"
    )]
    NotOnThisDevice(String),
}

static PRECISION: AtomicU8 = AtomicU8::new(0);

/// Sets the process's precision.
pub fn set(p: Precision) {
    PRECISION.store(p as u8, Ordering::Relaxed);
}

/// Sets the process's precision for work on `device`: bf16 is emulated by the CPU fast path
/// only, so asking for it on another backend is an error rather than a silent fp32 run.
pub fn set_for(p: Precision, device: &burn::prelude::Device) -> Result<(), PrecisionError> {
    if p == Precision::Bf16 && *device != burn::prelude::Device::flex() {
        return Err(PrecisionError::NotOnThisDevice(format!("{device:?}")));
    }
    set(p);
    Ok(())
}

/// The process's precision ([`Precision::Fp32`] unless [`set`]).
pub fn get() -> Precision {
    match PRECISION.load(Ordering::Relaxed) {
        0 => Precision::Fp32,
        _ => Precision::Bf16,
    }
}

/// `x` rounded to the nearest bf16 (ties to even), as an f32: the top 16 bits of the result
/// are the bf16. NaN stays NaN; values past bf16's largest finite round to infinity, as in
/// IEEE rounding (and in `vcvtne2ps2bf16`).
pub fn round_bf16(x: f32) -> f32 {
    if x.is_nan() {
        return x;
    }
    let b = x.to_bits();
    let lsb = (b >> 16) & 1;
    f32::from_bits(b.wrapping_add(0x7fff + lsb) & 0xffff_0000)
}

/// `v` with every value rounded to bf16 ([`round_bf16`]).
pub fn rounded(v: &[f32]) -> Vec<f32> {
    v.iter().map(|&x| round_bf16(x)).collect()
}

/// `v` as the products should see it under the process's precision: borrowed unchanged in
/// fp32, a rounded copy in bf16.
pub fn operand(v: &[f32]) -> std::borrow::Cow<'_, [f32]> {
    match get() {
        Precision::Fp32 => std::borrow::Cow::Borrowed(v),
        Precision::Bf16 => std::borrow::Cow::Owned(rounded(v)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_bf16_is_round_to_nearest_even_on_the_8_bit_mantissa() {
        // Exact bf16 values are kept.
        for x in [
            0.0f32,
            -0.0,
            1.0,
            -2.5,
            0.15625,
            f32::INFINITY,
            f32::NEG_INFINITY,
        ] {
            assert_eq!(round_bf16(x).to_bits(), x.to_bits(), "{x}");
        }
        // bf16 spacing at 1.0 is 2^-7: below half a step rounds down, above rounds up.
        let ulp = 2f32.powi(-7);
        assert_eq!(round_bf16(1.0 + 0.49 * ulp), 1.0);
        assert_eq!(round_bf16(1.0 + 0.51 * ulp), 1.0 + ulp);
        // Ties go to the even mantissa: 1 + ulp/2 -> 1 (even), 1 + 3 ulp/2 -> 1 + 2 ulp.
        assert_eq!(round_bf16(1.0 + 0.5 * ulp), 1.0);
        assert_eq!(round_bf16(1.0 + 1.5 * ulp), 1.0 + 2.0 * ulp);
        assert_eq!(round_bf16(-(1.0 + 1.5 * ulp)), -(1.0 + 2.0 * ulp));
        // A carry into the exponent: just below 2 rounds to 2.
        assert_eq!(round_bf16(2.0 - 0.25 * ulp), 2.0);
        // Past bf16's largest finite (0x7f7f0000) rounds to infinity; NaN stays NaN.
        assert_eq!(round_bf16(f32::MAX), f32::INFINITY);
        assert!(round_bf16(f32::NAN).is_nan());
        // The error is at most half a bf16 step, 2^(e - 8) for x in [2^e, 2^(e+1)).
        for i in 1..2000 {
            let x = (i as f32 * 0.7361).sin() * 10f32.powi(i % 9 - 4);
            let r = round_bf16(x);
            let e = ((x.to_bits() >> 23) & 0xff) as i32 - 127;
            assert!((r - x).abs() <= 2f32.powi(e - 8), "{x} -> {r}");
            assert_eq!(r.to_bits() & 0xffff, 0, "{x}: low bits left");
        }
    }

    #[test]
    fn precision_parses_and_prints() {
        assert_eq!("bf16".parse::<Precision>(), Ok(Precision::Bf16));
        assert_eq!("fp32".parse::<Precision>(), Ok(Precision::Fp32));
        assert!(
            "fp16"
                .parse::<Precision>()
                .unwrap_err()
                .contains("fp32, bf16")
        );
        assert_eq!(Precision::Bf16.to_string(), "bf16");
    }
}
