//! The training pipeline built from an [`AugmentConfig`], in ultralytics' order: mosaic of 4
//! (or letterbox) then random affine to the training size, mixup, the AC-YOLO rotation and
//! crop, HSV, brightness, contrast, flips.

use super::config::AugmentConfig;
use super::fruit_colour::recolour_fruit;
use super::transforms::*;
use crate::imgops::{Affine, paste};
use crate::letterbox::{Letterbox as LetterboxInfo, letterbox};
use image::{Rgb, RgbImage};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Builds augmented training samples of `imgsz` x `imgsz` pixels.
pub struct Augmenter {
    cfg: AugmentConfig,
    imgsz: u32,
    filter: BoxFilter,
}

impl Augmenter {
    /// A pipeline for `cfg` producing `imgsz` x `imgsz` samples.
    pub fn new(cfg: AugmentConfig, imgsz: u32) -> Self {
        let filter = BoxFilter {
            min_visible: cfg.min_visible,
            min_px: cfg.min_box_px,
            ..BoxFilter::default()
        };
        Self { cfg, imgsz, filter }
    }

    /// The settings (fixed at construction: the box filter is derived from them).
    pub fn cfg(&self) -> &AugmentConfig {
        &self.cfg
    }

    /// Side of the square samples, pixels.
    pub fn imgsz(&self) -> u32 {
        self.imgsz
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
    ///
    /// Every geometric step (letterbox or mosaic placement, random affine, rotation, crop,
    /// flips) is composed into one matrix and the pixels are warped once: faster than one
    /// warp per step, one interpolation instead of several, and boxes re-fitted once (tighter
    /// than re-fitting after each step). The photometric steps run as one pass, with the
    /// result the single [`Transform`]s give when chained (see the tests).
    pub fn train(
        &self,
        index: usize,
        n: usize,
        load: &dyn Fn(usize) -> AugSample,
        rng: &mut ChaCha8Rng,
    ) -> AugSample {
        let c = &self.cfg;
        let (src, m) = self.base_plan(index, n, load, rng);
        let second = chance(rng, c.mixup)
            .then(|| self.base_plan(rng.random_range(0..n.max(1)), n, load, rng));
        let post = self.post_matrix(rng);
        let (s, pad) = (self.imgsz, c.pad_value);
        let mut out = apply_affine(src, &post.after(&m), s, s, pad, &self.filter);
        if let Some((src2, m2)) = second {
            let other = apply_affine(src2, &post.after(&m2), s, s, pad, &self.filter);
            out = mixup(out, other, rng);
        }
        // After the warp, so a copy lands in the sample's own frame; off without drawing the RNG.
        if c.copy_paste > 0.0 {
            out = CopyPaste { p: c.copy_paste }.apply(out, rng);
        }
        // Before the photometric jitter, so recoloured fruit is jittered like everything else;
        // off by default without drawing the RNG (runs without it keep their numbers).
        if c.fruit_recolour > 0.0 && chance(rng, c.fruit_recolour) {
            recolour_fruit(&mut out.image, &out.boxes, rng);
        }
        self.photometric(&mut out.image, rng);
        out
    }

    /// Source (mosaic canvas, or the loaded image) and its map to the `imgsz` square: the
    /// random affine after the mosaic, or after the letterbox.
    fn base_plan(
        &self,
        index: usize,
        n: usize,
        load: &dyn Fn(usize) -> AugSample,
        rng: &mut ChaCha8Rng,
    ) -> (AugSample, Affine) {
        if chance(rng, self.cfg.mosaic) {
            let others = [
                rng.random_range(0..n.max(1)),
                rng.random_range(0..n.max(1)),
                rng.random_range(0..n.max(1)),
            ];
            let canvas = self.mosaic4([index, others[0], others[1], others[2]], load, rng);
            let m = self
                .affine()
                .matrix(canvas.image.width(), canvas.image.height(), rng);
            (canvas, m)
        } else {
            let img = load(index);
            let lb = letterbox_matrix(img.image.width(), img.image.height(), self.imgsz);
            let m = self.affine().matrix(self.imgsz, self.imgsz, rng).after(&lb);
            (img, m)
        }
    }

    /// Rotation, crop and flips of an `imgsz` square as one matrix (drawing the RNG as
    /// [`Rotation`], [`Crop`], [`FlipUD`] and [`FlipLR`] do).
    fn post_matrix(&self, rng: &mut ChaCha8Rng) -> Affine {
        let c = &self.cfg;
        let s = self.imgsz as f32;
        let mut m = Affine::IDENTITY;
        let go = chance(rng, c.rotation_p);
        let a = uniform(rng, -c.rotation_degrees, c.rotation_degrees);
        if go {
            let r = Affine::translate(s / 2.0, s / 2.0)
                .after(&Affine::rotate(a))
                .after(&Affine::translate(-s / 2.0, -s / 2.0));
            m = r.after(&m);
        }
        let go = chance(rng, c.crop_p);
        let f = uniform(rng, c.crop_min_scale, 1.0);
        let (ux, uy) = (rng.random::<f32>(), rng.random::<f32>());
        if go {
            let (x0, y0) = ((s - s * f) * ux, (s - s * f) * uy);
            m = Affine::scale(1.0 / f, 1.0 / f)
                .after(&Affine::translate(-x0, -y0))
                .after(&m);
        }
        if chance(rng, c.flipud) {
            m = Affine([1.0, 0.0, 0.0, 0.0, -1.0, s]).after(&m);
        }
        if chance(rng, c.fliplr) {
            m = Affine([-1.0, 0.0, s, 0.0, 1.0, 0.0]).after(&m);
        }
        m
    }

    /// HSV jitter, brightness and contrast in one pass plus one lookup table (drawing the RNG
    /// as [`HsvJitter`], [`Brightness`], [`Contrast`] do, with the same result).
    fn photometric(&self, img: &mut RgbImage, rng: &mut ChaCha8Rng) {
        let c = &self.cfg;
        let gh = 1.0 + uniform(rng, -1.0, 1.0) * c.hsv_h;
        let gs = 1.0 + uniform(rng, -1.0, 1.0) * c.hsv_s;
        let gv = 1.0 + uniform(rng, -1.0, 1.0) * c.hsv_v;
        let b_go = chance(rng, c.brightness_p);
        let shift = uniform(rng, -c.brightness, c.brightness) * 255.0;
        let c_go = chance(rng, c.contrast_p);
        let gain = uniform(rng, 1.0 - c.contrast, 1.0 + c.contrast);
        let hsv = c.hsv_h != 0.0 || c.hsv_s != 0.0 || c.hsv_v != 0.0;
        // Histogram of the values after HSV, for the contrast's mean after brightness.
        let mut hist = [0u64; 256];
        if hsv {
            let lut = HsvLut::new(gh, gs, gv);
            for px in img.as_mut().chunks_exact_mut(3) {
                let out = lut.apply(px[0], px[1], px[2]);
                px.copy_from_slice(&out);
                if c_go {
                    hist[out[0] as usize] += 1;
                    hist[out[1] as usize] += 1;
                    hist[out[2] as usize] += 1;
                }
            }
        } else if c_go {
            for &v in img.as_raw() {
                hist[v as usize] += 1;
            }
        }
        if !b_go && !c_go {
            return;
        }
        let mut lut: [u8; 256] = std::array::from_fn(|x| x as u8);
        if b_go {
            lut = std::array::from_fn(|x| (x as f32 + shift).round().clamp(0.0, 255.0) as u8);
        }
        if c_go {
            let sum: u64 = hist
                .iter()
                .enumerate()
                .map(|(x, &n)| n * lut[x] as u64)
                .sum();
            let mean = sum as f32 / img.as_raw().len().max(1) as f32;
            lut = lut.map(|v| ((v as f32 - mean) * gain + mean).round().clamp(0.0, 255.0) as u8);
        }
        for v in img.as_mut().iter_mut() {
            *v = lut[*v as usize];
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

/// The letterbox of a `w` x `h` image into a `size` square as a matrix (as [`letterbox`]).
fn letterbox_matrix(w: u32, h: u32, size: u32) -> Affine {
    let r = (size as f32 / w.max(1) as f32).min(size as f32 / h.max(1) as f32);
    let nw = ((w as f32 * r).round() as u32).clamp(1, size);
    let nh = ((h as f32 * r).round() as u32).clamp(1, size);
    Affine::translate(((size - nw) / 2) as f32, ((size - nh) / 2) as f32)
        .after(&Affine::scale(r, r))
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

#[cfg(test)]
impl Augmenter {
    pub(crate) fn photometric_for_test(&self, img: &mut RgbImage, rng: &mut ChaCha8Rng) {
        self.photometric(img, rng)
    }
}
