//! `bench --peak`: what one core of this CPU can compute at most, so every row's GFLOP/s can be
//! read as a fraction of the hardware's limit.
//!
//! Each probe is a loop of independent fused multiply-adds (or bf16 dot products) on registers
//! only: enough accumulator chains to cover the instruction's latency on every FMA port, no
//! memory traffic. That is the ceiling a GEMM microkernel approaches; nothing real exceeds it.
//! Probes the CPU lacks are reported as absent (detected at run time, so one binary runs on
//! any x86-64).

use std::hint::black_box;
use std::time::Instant;

/// One probe's result.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Peak {
    pub probe: &'static str,
    /// GFLOP/s of one core (multiply-add = 2 FLOPs), best of the repetitions; `None` when the
    /// CPU lacks the instructions or the probe was not run.
    pub gflops_per_s: Option<f64>,
    /// Why there is no figure.
    pub note: Option<&'static str>,
}

impl Peak {
    fn probed(probe: &'static str, gflops_per_s: Option<f64>) -> Self {
        let note = gflops_per_s.is_none().then_some("absent on this CPU");
        Peak {
            probe,
            gflops_per_s,
            note,
        }
    }
}

/// Loop trips per timed repetition: ~10^9 FLOPs, a fraction of a second.
const TRIPS: u64 = 5_000_000;
const REPS: usize = 7;

/// Runs every probe on the calling thread.
pub fn measure() -> Vec<Peak> {
    let mut out = Vec::new();
    #[cfg(target_arch = "x86_64")]
    {
        let avx2 = is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma");
        out.push(Peak::probed(
            "fp32 FMA, AVX2 (8 lanes)",
            // SAFETY: the features the function is compiled for were detected just above.
            avx2.then(|| best(|t| unsafe { x86::fma_avx2(t) })),
        ));
        let avx512 = is_x86_feature_detected!("avx512f");
        out.push(Peak::probed(
            "fp32 FMA, AVX-512 (16 lanes)",
            // SAFETY: as above.
            avx512.then(|| best(|t| unsafe { x86::fma_avx512(t) })),
        ));
        let bf16 = avx512 && is_x86_feature_detected!("avx512bf16");
        out.push(Peak::probed(
            "bf16 dot, AVX512-BF16 (vdpbf16ps)",
            // SAFETY: as above.
            bf16.then(|| best(|t| unsafe { x86::dp_bf16(t) })),
        ));
        // AMX needs the kernel's permission (arch_prctl) and tile configuration first; only
        // its presence is reported.
        let amx = std::fs::read_to_string("/proc/cpuinfo").is_ok_and(|c| c.contains(" amx_bf16"));
        out.push(Peak {
            probe: "bf16 tiles, AMX-BF16",
            gflops_per_s: None,
            note: Some(if amx {
                "present, not probed"
            } else {
                "absent on this CPU"
            }),
        });
    }
    out
}

/// Best GFLOP/s over the repetitions of `probe(trips) -> flops`.
fn best(probe: impl Fn(u64) -> f64) -> f64 {
    probe(TRIPS / 10); // warm the clock up
    (0..REPS)
        .map(|_| {
            let t = Instant::now();
            let flops = probe(black_box(TRIPS));
            flops / t.elapsed().as_secs_f64() / 1e9
        })
        .fold(0.0, f64::max)
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use std::arch::x86_64::*;
    use std::hint::black_box;

    /// Independent accumulators: FMA latency (4-5 cycles) x FMA ports (2) with room to spare,
    /// and fewer than the 16 (AVX2) or 32 (AVX-512) registers, so nothing spills.
    const CHAINS: usize = 12;

    /// `trips` x CHAINS FMAs of 8 lanes; returns the FLOPs done.
    ///
    /// # Safety
    /// The CPU must have AVX2 and FMA.
    #[target_feature(enable = "avx2,fma")]
    pub unsafe fn fma_avx2(trips: u64) -> f64 {
        let a = _mm256_set1_ps(black_box(0.999_999));
        let b = _mm256_set1_ps(black_box(1e-7));
        let mut acc = [_mm256_setzero_ps(); CHAINS];
        for _ in 0..trips {
            for x in acc.iter_mut() {
                *x = _mm256_fmadd_ps(*x, a, b);
            }
        }
        black_box(acc);
        (trips * CHAINS as u64 * 8 * 2) as f64
    }

    /// `trips` x CHAINS FMAs of 16 lanes.
    ///
    /// # Safety
    /// The CPU must have AVX-512F.
    #[target_feature(enable = "avx512f")]
    pub unsafe fn fma_avx512(trips: u64) -> f64 {
        let a = _mm512_set1_ps(black_box(0.999_999));
        let b = _mm512_set1_ps(black_box(1e-7));
        let mut acc = [_mm512_setzero_ps(); CHAINS];
        for _ in 0..trips {
            for x in acc.iter_mut() {
                *x = _mm512_fmadd_ps(*x, a, b);
            }
        }
        black_box(acc);
        (trips * CHAINS as u64 * 16 * 2) as f64
    }

    /// `trips` x CHAINS `vdpbf16ps`: 16 lanes, each two bf16 products summed into f32.
    ///
    /// # Safety
    /// The CPU must have AVX-512F and AVX512-BF16.
    #[target_feature(enable = "avx512f,avx512bf16")]
    pub unsafe fn dp_bf16(trips: u64) -> f64 {
        let a = _mm512_cvtne2ps_pbh(
            _mm512_set1_ps(black_box(0.5)),
            _mm512_set1_ps(black_box(0.25)),
        );
        let mut acc = [_mm512_setzero_ps(); CHAINS];
        for _ in 0..trips {
            for x in acc.iter_mut() {
                *x = _mm512_dpbf16_ps(*x, a, a);
            }
        }
        black_box(acc);
        (trips * CHAINS as u64 * 16 * 2 * 2) as f64
    }
}

/// The probes as a markdown table.
pub fn table(peaks: &[Peak]) -> String {
    let mut s = String::from("| probe (one core) | GFLOP/s |\n|---|---:|\n");
    for p in peaks {
        let v = p
            .gflops_per_s
            .map_or(p.note.unwrap_or("-").to_string(), |g| format!("{g:.1}"));
        s += &format!("| {} | {v} |\n", p.probe);
    }
    s
}
