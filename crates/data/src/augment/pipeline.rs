//! The training pipeline built from an [`AugmentConfig`], in ultralytics' order: mosaic of 4
//! (or letterbox) then random affine to the training size, mixup, the AC-YOLO rotation and
//! crop, HSV, brightness, contrast, flips.

use super::config::AugmentConfig;
use super::transforms::*;
use crate::imgops::paste;
use crate::letterbox::{Letterbox as LetterboxInfo, letterbox};
use image::{Rgb, RgbImage};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Builds augmented training samples of `imgsz` x `imgsz` pixels.
pub struct Augmenter {
    pub cfg: AugmentConfig,
    pub imgsz: u32,
    filter: BoxFilter,
}

impl Augmenter {
    pub fn new(cfg: AugmentConfig, imgsz: u32) -> Self {
        let filter = BoxFilter {
            min_visible: cfg.min_visible,
            min_px: cfg.min_box_px,
            ..BoxFilter::default()
        };
        Self { cfg, imgsz, filter }
    }

    /// Replaces the box filter (tests use a permissive one to see every box).
    pub fn with_filter(mut self, filter: BoxFilter) -> Self {
        self.filter = filter;
        self
    }

    fn affine(&self) -> RandomAffine {
        let c = &self.cfg;
        RandomAffine {
            degrees: c.degrees,
            translate: c.translate,
            scale: c.scale,
            shear: c.shear,
            out_w: self.imgsz,
            out_h: self.imgsz,
            pad: c.pad_value,
            filter: self.filter,
        }
    }

    /// One training sample for dataset index `index` of `n`. `load(i)` must return sample `i`
    /// resized so that its longer side is `imgsz` (ultralytics' `load_image`).
    pub fn train(
        &self,
        index: usize,
        n: usize,
        load: &dyn Fn(usize) -> AugSample,
        rng: &mut ChaCha8Rng,
    ) -> AugSample {
        let c = &self.cfg;
        let mut s = self.base(index, n, load, rng);
        if chance(rng, c.mixup) {
            let other = self.base(rng.random_range(0..n.max(1)), n, load, rng);
            s = mixup(s, other, rng);
        }
        let post = Compose(vec![
            Box::new(Rotation {
                p: c.rotation_p,
                degrees: c.rotation_degrees,
                pad: c.pad_value,
                filter: self.filter,
            }),
            Box::new(Crop {
                p: c.crop_p,
                min_scale: c.crop_min_scale,
                pad: c.pad_value,
                filter: self.filter,
            }),
            Box::new(HsvJitter {
                h: c.hsv_h,
                s: c.hsv_s,
                v: c.hsv_v,
            }),
            Box::new(Brightness {
                p: c.brightness_p,
                delta: c.brightness,
            }),
            Box::new(Contrast {
                p: c.contrast_p,
                delta: c.contrast,
            }),
            Box::new(FlipUD { p: c.flipud }),
            Box::new(FlipLR { p: c.fliplr }),
        ]);
        post.apply(s, rng)
    }

    /// Mosaic (with probability `mosaic`) or letterbox, then the random affine: an
    /// `imgsz` x `imgsz` sample.
    fn base(
        &self,
        index: usize,
        n: usize,
        load: &dyn Fn(usize) -> AugSample,
        rng: &mut ChaCha8Rng,
    ) -> AugSample {
        if chance(rng, self.cfg.mosaic) {
            let others = [
                rng.random_range(0..n.max(1)),
                rng.random_range(0..n.max(1)),
                rng.random_range(0..n.max(1)),
            ];
            let m = self.mosaic4([index, others[0], others[1], others[2]], load, rng);
            self.affine().apply(m, rng)
        } else {
            let s = Letterbox {
                size: self.imgsz,
                pad: self.cfg.pad_value,
            }
            .apply(load(index), rng);
            self.affine().apply(s, rng)
        }
    }

    /// Four samples on a `2*imgsz` square canvas around a random centre in the middle half, as
    /// ultralytics' `_mosaic4`: each image touches the centre and is cut only at the canvas edge.
    pub fn mosaic4(
        &self,
        indices: [usize; 4],
        load: &dyn Fn(usize) -> AugSample,
        rng: &mut ChaCha8Rng,
    ) -> AugSample {
        let s = self.imgsz as i64;
        let xc = rng.random_range(s / 2..=s * 3 / 2);
        let yc = rng.random_range(s / 2..=s * 3 / 2);
        let mut canvas =
            RgbImage::from_pixel(2 * s as u32, 2 * s as u32, Rgb([self.cfg.pad_value; 3]));
        let mut boxes = Vec::new();
        for (k, &i) in indices.iter().enumerate() {
            let img = load(i);
            let (w, h) = (img.image.width() as i64, img.image.height() as i64);
            // Top-left corner of the image on the canvas.
            let (x, y) = match k {
                0 => (xc - w, yc - h),
                1 => (xc, yc - h),
                2 => (xc - w, yc),
                _ => (xc, yc),
            };
            paste(&mut canvas, &img.image, x, y);
            let size = 2.0 * s as f32;
            for b in &img.boxes {
                let mapped = [
                    b.b[0] + x as f32,
                    b.b[1] + y as f32,
                    b.b[2] + x as f32,
                    b.b[3] + y as f32,
                ];
                if let Some(c) = self.filter.clip(mapped, size, size) {
                    boxes.push(PixBox {
                        class: b.class,
                        b: c,
                    });
                }
            }
        }
        AugSample {
            image: canvas,
            boxes,
        }
    }

    /// Validation: letterbox only; the [`LetterboxInfo`] maps predictions back to `s`'s pixels.
    pub fn validation(&self, s: AugSample) -> (AugSample, LetterboxInfo) {
        let (image, lb) = letterbox(&s.image, self.imgsz, self.cfg.pad_value);
        let boxes = s
            .boxes
            .iter()
            .map(|b| PixBox {
                class: b.class,
                b: lb.to_letterboxed(b.b),
            })
            .collect();
        (AugSample { image, boxes }, lb)
    }
}

/// Mixup: pixel blend `r * a + (1 - r) * b` with r near 0.5 (the mean of 22 uniforms, which
/// has the spread of ultralytics' Beta(32, 32)), boxes of both kept.
pub fn mixup(a: AugSample, b: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
    let r: f32 = (0..22).map(|_| rng.random::<f32>()).sum::<f32>() / 22.0;
    if a.image.dimensions() != b.image.dimensions() {
        return a;
    }
    let mut out = a.image;
    for (x, y) in out.as_mut().iter_mut().zip(b.image.as_raw()) {
        *x = (*x as f32 * r + *y as f32 * (1.0 - r) + 0.5) as u8;
    }
    let mut boxes = a.boxes;
    boxes.extend(b.boxes);
    AugSample { image: out, boxes }
}
