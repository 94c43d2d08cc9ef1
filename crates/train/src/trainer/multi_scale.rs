//! Multi-scale training (ultralytics' `multi_scale`, YOLOv5's `--multi-scale`): each batch is
//! resized, bilinearly, to a square side drawn from `imgsz x (1 +- multi_scale)` in
//! multiples of the model's largest stride, so the network sees every object at a range of
//! sizes. The targets are normalised by the image side, so they stay as they are; the loss
//! keeps the gains of the nominal `imgsz` (as YOLOv5 does).

use burn::prelude::*;
use burn::tensor::module::interpolate;
use burn::tensor::ops::{InterpolateMode, InterpolateOptions};
use citrus_data::rng::rng_for;
use rand::Rng;

/// Stream tag of the side draws, apart from the loader's.
const STREAM: u64 = 0x5CA1E;

/// The sides drawn: the multiples of `stride` in `[imgsz (1 - frac), imgsz (1 + frac)]`,
/// `(smallest, largest)`, the smallest at least `stride`.
pub fn range(imgsz: usize, frac: f64, stride: usize) -> (usize, usize) {
    let lo = ((imgsz as f64 * (1.0 - frac)) / stride as f64)
        .ceil()
        .max(1.0) as usize;
    let hi = ((imgsz as f64 * (1.0 + frac)) / stride as f64).floor() as usize;
    (lo * stride, hi.max(lo) * stride)
}

/// The side of batch `batch` of epoch `epoch`: uniform over the multiples of `stride` in
/// [`range`], fixed by `(seed, epoch, batch)` so a resumed run draws the same sides.
/// `frac = 0`: `imgsz`.
pub fn side(
    imgsz: usize,
    frac: f64,
    stride: usize,
    seed: u64,
    epoch: usize,
    batch: usize,
) -> usize {
    if frac <= 0.0 {
        return imgsz;
    }
    let (lo, hi) = range(imgsz, frac, stride);
    let mut rng = rng_for(seed, &[STREAM, epoch as u64, batch as u64]);
    rng.random_range(lo / stride..=hi / stride) * stride
}

/// `[B, C, H, W]` -> `[B, C, side, side]`, bilinear with half-pixel centres (PyTorch's
/// `align_corners=False`, what ultralytics uses). A batch already at `side` is returned as is.
pub fn resize(x: Tensor<4>, side: usize) -> Tensor<4> {
    let [_, _, h, w] = x.dims();
    if h == side && w == side {
        return x;
    }
    let mut o = InterpolateOptions::new(InterpolateMode::Bilinear);
    o.align_corners = false;
    o.output_size = Some([side, side]);
    interpolate(x, o)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sides_are_stride_multiples_inside_the_range_and_fixed_by_the_seed() {
        let sides: Vec<usize> = (0..400).map(|b| side(320, 0.5, 32, 7, 3, b)).collect();
        assert!(
            sides.iter().all(|s| s % 32 == 0 && (160..=480).contains(s)),
            "{sides:?}"
        );
        // Every multiple of 32 in 160..=480 is drawn, both ends included.
        for s in (160..=480).step_by(32) {
            assert!(sides.contains(&s), "{s} never drawn");
        }
        assert_eq!(
            sides,
            (0..400)
                .map(|b| side(320, 0.5, 32, 7, 3, b))
                .collect::<Vec<_>>()
        );
        assert_ne!(
            sides,
            (0..400)
                .map(|b| side(320, 0.5, 32, 8, 3, b))
                .collect::<Vec<_>>()
        );
        assert_eq!(side(320, 0.0, 32, 7, 3, 5), 320);
        assert_eq!(range(320, 0.5, 32), (160, 480));
        // A range narrower than one stride still gives a multiple of it, at least one stride.
        assert_eq!(side(64, 0.9, 32, 1, 0, 0) % 32, 0);
        assert!(side(64, 0.9, 32, 1, 0, 0) >= 32);
    }

    #[test]
    fn resize_keeps_a_constant_image_and_halves_a_ramp_mean_preserving() {
        let device = Device::default();
        let c = Tensor::<4>::full([2, 3, 8, 8], 0.25, &device);
        let r = resize(c, 4);
        assert_eq!(r.dims(), [2, 3, 4, 4]);
        let v: Vec<f32> = r.into_data().iter::<f32>().collect();
        assert!(v.iter().all(|x| (x - 0.25).abs() < 1e-6));
        // A horizontal ramp 0..7 halved with half-pixel centres: output pixel j samples input
        // x = 2j + 0.5, between pixels 2j and 2j+1, so it reads their mean.
        let ramp: Vec<f32> = (0..64).map(|i| (i % 8) as f32).collect();
        let x = Tensor::<4>::from_data(TensorData::new(ramp, [1, 1, 8, 8]), &device);
        let v: Vec<f32> = resize(x, 4).into_data().iter::<f32>().collect();
        for (j, got) in v[..4].iter().enumerate() {
            assert!((got - (2 * j) as f32 - 0.5).abs() < 1e-5, "{v:?}");
        }
    }
}
