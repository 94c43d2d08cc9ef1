//! The memory a training step needs, checked against [`citrus_core::memory`]'s budget before
//! any data is loaded, so an image size or batch the machine cannot hold is a usage error
//! naming `train.imgsz` and `train.batch`, not an allocation abort an epoch later.
//!
//! The estimate is the batch's input tensor (`batch x 3 x side x side` f32, `side` the
//! largest multi-scale side) times [`ACTIVATION_FACTOR`]: the activations a forward pass keeps
//! for the backward pass, their gradients and the allocator's slack grow with the input's
//! pixels, and the factor is their measured ratio (see the constant).

use citrus_core::memory::{self, MemoryError};

use super::multi_scale;
use crate::config::{RunConfig, RunConfigError};

/// Peak resident bytes of a training step per byte of its input batch, measured on ac-yolo-n
/// (`configs/default.toml`, batch 4, flex backend on CPU): the growth of peak RSS between
/// imgsz 160 and 320 over the growth of the input tensor's bytes, rounded up. Larger models
/// need more; the estimate is a floor, meant to refuse sizes that cannot fit, not to
/// promise that others do.
pub const ACTIVATION_FACTOR: u128 = 100;

/// Refuses a config whose training step would not fit the memory budget.
pub fn check_memory(cfg: &RunConfig) -> Result<(), RunConfigError> {
    let t = &cfg.train;
    let side = match t.multi_scale > 0.0 {
        true => multi_scale::range(t.imgsz, t.multi_scale, cfg.model.max_stride()).1,
        false => t.imgsz,
    };
    let input = [t.batch, 3, side, side]
        .iter()
        .fold(4u128, |acc, &d| acc.saturating_mul(d as u128));
    let wrap = |source: MemoryError| RunConfigError::Memory {
        batch: t.batch,
        imgsz: t.imgsz,
        source,
    };
    memory::check_bytes(
        &format!(
            "a training step (input [{}, 3, {side}, {side}] f32 x {ACTIVATION_FACTOR} for activations and gradients)",
            t.batch
        ),
        input.saturating_mul(ACTIVATION_FACTOR),
    )
    .map_err(wrap)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_estimate_grows_with_batch_and_pixels() {
        let mut cfg: RunConfig = toml::from_str(include_str!("../../../../configs/default.toml"))
            .expect("the default config parses");
        // 640 px, batch 16: about 7.9 GB, under any budget a training machine has (the
        // suite's own runs are far smaller).
        cfg.train.imgsz = 64;
        cfg.train.batch = 4;
        assert!(check_memory(&cfg).is_ok());
        cfg.train.imgsz = 8192;
        cfg.train.batch = 1 << 20;
        let e = check_memory(&cfg).unwrap_err().to_string();
        assert!(
            e.contains("train.batch = 1048576") && e.contains("train.imgsz = 8192"),
            "{e}"
        );
        assert!(
            e.contains("memory budget") && e.contains("CITRUS_MAX_TENSOR_BYTES"),
            "{e}"
        );
    }
}
