//! Single transforms that carry an image and its boxes together. Geometric ones move the
//! boxes with the pixels (box corners mapped, re-fitted, clipped, dropped when mostly
//! outside); photometric ones leave boxes alone. Each draws its randomness from the RNG it is
//! given, so a seeded RNG gives the same output.

use crate::imgops::{Affine, warp_affine};
use crate::label::Label;
use crate::letterbox::letterbox;
use image::RgbImage;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A box in pixels of the current image: class and corners `[x1, y1, x2, y2]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixBox {
    pub class: usize,
    pub b: [f32; 4],
}

impl PixBox {
    pub fn width(&self) -> f32 {
        self.b[2] - self.b[0]
    }
    pub fn height(&self) -> f32 {
        self.b[3] - self.b[1]
    }
}

/// An image and its boxes, moved together through the transforms.
#[derive(Debug, Clone, PartialEq)]
pub struct AugSample {
    pub image: RgbImage,
    pub boxes: Vec<PixBox>,
}

impl AugSample {
    /// From normalised labels of `image`.
    pub fn from_labels(image: RgbImage, labels: &[Label]) -> Self {
        let (w, h) = (image.width() as f32, image.height() as f32);
        let boxes = labels
            .iter()
            .map(|l| {
                let [x1, y1, x2, y2] = l.xyxy();
                PixBox {
                    class: l.class,
                    b: [x1 * w, y1 * h, x2 * w, y2 * h],
                }
            })
            .collect();
        Self { image, boxes }
    }

    /// Boxes normalised to the current image size.
    pub fn to_labels(&self) -> Vec<Label> {
        let (w, h) = (self.image.width() as f32, self.image.height() as f32);
        self.boxes
            .iter()
            .map(|p| Label::from_xyxy(p.class, [p.b[0] / w, p.b[1] / h, p.b[2] / w, p.b[3] / h]))
            .collect()
    }
}

/// A step of the augmentation pipeline.
pub trait Transform: Send + Sync {
    fn apply(&self, s: AugSample, rng: &mut ChaCha8Rng) -> AugSample;
}

/// Transforms applied in order.
pub struct Compose(pub Vec<Box<dyn Transform>>);

impl Transform for Compose {
    fn apply(&self, mut s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        for t in &self.0 {
            s = t.apply(s, rng);
        }
        s
    }
}

/// Uniform in [lo, hi); `lo` when the range is empty (a zero magnitude never panics).
pub fn uniform(rng: &mut ChaCha8Rng, lo: f32, hi: f32) -> f32 {
    if hi > lo {
        lo + (hi - lo) * rng.random::<f32>()
    } else {
        lo
    }
}

/// True with probability `p`. Always draws, so the RNG stream does not depend on `p`'s value
/// being 0 or 1 (two configs differing in one probability stay comparable).
pub fn chance(rng: &mut ChaCha8Rng, p: f32) -> bool {
    rng.random::<f32>() < p
}

/// When a box survives a geometric transform.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BoxFilter {
    /// Fraction of the mapped box's area that must stay inside the image.
    pub min_visible: f32,
    /// Smallest width and height kept, pixels.
    pub min_px: f32,
    /// Largest aspect ratio kept (thin slivers along the border are dropped).
    pub max_aspect: f32,
}

impl Default for BoxFilter {
    fn default() -> Self {
        Self {
            min_visible: 0.3,
            min_px: 2.0,
            max_aspect: 20.0,
        }
    }
}

impl BoxFilter {
    /// Clips `mapped` to a `w` x `h` image; `None` when the box should be dropped.
    pub fn clip(&self, mapped: [f32; 4], w: f32, h: f32) -> Option<[f32; 4]> {
        let area = (mapped[2] - mapped[0]).max(0.0) * (mapped[3] - mapped[1]).max(0.0);
        let c = [
            mapped[0].clamp(0.0, w),
            mapped[1].clamp(0.0, h),
            mapped[2].clamp(0.0, w),
            mapped[3].clamp(0.0, h),
        ];
        let (cw, ch) = (c[2] - c[0], c[3] - c[1]);
        if cw < self.min_px || ch < self.min_px || cw <= 0.0 || ch <= 0.0 || area <= 0.0 {
            return None;
        }
        if cw * ch < self.min_visible * area {
            return None;
        }
        if cw / ch > self.max_aspect || ch / cw > self.max_aspect {
            return None;
        }
        Some(c)
    }
}

/// Warps image and boxes by `m` into a `w` x `h` output.
pub fn apply_affine(
    s: AugSample,
    m: &Affine,
    w: u32,
    h: u32,
    pad: u8,
    filter: &BoxFilter,
) -> AugSample {
    let image = warp_affine(&s.image, m, w, h, [pad; 3]);
    let boxes = s
        .boxes
        .iter()
        .filter_map(|b| {
            filter
                .clip(m.map_box(b.b), w as f32, h as f32)
                .map(|c| PixBox {
                    class: b.class,
                    b: c,
                })
        })
        .collect();
    AugSample { image, boxes }
}

/// Horizontal flip with probability `p`.
pub struct FlipLR {
    pub p: f32,
}

impl Transform for FlipLR {
    fn apply(&self, mut s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        if chance(rng, self.p) {
            image::imageops::flip_horizontal_in_place(&mut s.image);
            let w = s.image.width() as f32;
            for b in &mut s.boxes {
                b.b = [w - b.b[2], b.b[1], w - b.b[0], b.b[3]];
            }
        }
        s
    }
}

/// Vertical flip with probability `p`.
pub struct FlipUD {
    pub p: f32,
}

impl Transform for FlipUD {
    fn apply(&self, mut s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        if chance(rng, self.p) {
            image::imageops::flip_vertical_in_place(&mut s.image);
            let h = s.image.height() as f32;
            for b in &mut s.boxes {
                b.b = [b.b[0], h - b.b[3], b.b[2], h - b.b[1]];
            }
        }
        s
    }
}

/// Rotation about the image centre by a uniform angle in +/- `degrees`, with probability `p`
/// (AC-YOLO's random rotation). Same output size; corners that leave the image are filled
/// with `pad`.
pub struct Rotation {
    pub p: f32,
    pub degrees: f32,
    pub pad: u8,
    pub filter: BoxFilter,
}

impl Transform for Rotation {
    fn apply(&self, s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        let go = chance(rng, self.p);
        let a = uniform(rng, -self.degrees, self.degrees);
        if !go {
            return s;
        }
        let (w, h) = (s.image.width(), s.image.height());
        let (cx, cy) = (w as f32 / 2.0, h as f32 / 2.0);
        let m = Affine::translate(cx, cy)
            .after(&Affine::rotate(a))
            .after(&Affine::translate(-cx, -cy));
        apply_affine(s, &m, w, h, self.pad, &self.filter)
    }
}

/// Random crop with probability `p` (AC-YOLO's random cropping): a window whose sides are a
/// uniform fraction in [min_scale, 1] of the image's (one fraction, so the aspect is kept) at a
/// uniform position, resized back to the full image size.
pub struct Crop {
    pub p: f32,
    pub min_scale: f32,
    pub pad: u8,
    pub filter: BoxFilter,
}

impl Transform for Crop {
    fn apply(&self, s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        let go = chance(rng, self.p);
        let f = uniform(rng, self.min_scale, 1.0);
        let (ux, uy) = (rng.random::<f32>(), rng.random::<f32>());
        if !go {
            return s;
        }
        let (w, h) = (s.image.width() as f32, s.image.height() as f32);
        let (cw, ch) = (w * f, h * f);
        let (x0, y0) = ((w - cw) * ux, (h - ch) * uy);
        let m = Affine::scale(1.0 / f, 1.0 / f).after(&Affine::translate(-x0, -y0));
        apply_affine(s, &m, w as u32, h as u32, self.pad, &self.filter)
    }
}

/// Random affine (ultralytics' `random_perspective` without the perspective term): rotation
/// +/- `degrees`, scale in [1-scale, 1+scale], shear +/- `shear` degrees about the input's centre,
/// then placed at the output centre shifted by +/- `translate` of the output size. The output
/// is `out_w` x `out_h`, which may be smaller than the input (a mosaic canvas is 2x).
pub struct RandomAffine {
    pub degrees: f32,
    pub translate: f32,
    pub scale: f32,
    pub shear: f32,
    pub out_w: u32,
    pub out_h: u32,
    pub pad: u8,
    pub filter: BoxFilter,
}

impl RandomAffine {
    /// The matrix for one draw.
    pub fn matrix(&self, in_w: u32, in_h: u32, rng: &mut ChaCha8Rng) -> Affine {
        let a = uniform(rng, -self.degrees, self.degrees);
        let s = uniform(rng, 1.0 - self.scale, 1.0 + self.scale);
        let shx = uniform(rng, -self.shear, self.shear);
        let shy = uniform(rng, -self.shear, self.shear);
        let tx = uniform(rng, 0.5 - self.translate, 0.5 + self.translate) * self.out_w as f32;
        let ty = uniform(rng, 0.5 - self.translate, 0.5 + self.translate) * self.out_h as f32;
        let c = Affine::translate(-(in_w as f32) / 2.0, -(in_h as f32) / 2.0);
        let rs = Affine::rotate(a).after(&Affine::scale(s, s));
        Affine::translate(tx, ty)
            .after(&Affine::shear(shx, shy))
            .after(&rs)
            .after(&c)
    }
}

impl Transform for RandomAffine {
    fn apply(&self, s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        let m = self.matrix(s.image.width(), s.image.height(), rng);
        if m == Affine::IDENTITY && (s.image.width(), s.image.height()) == (self.out_w, self.out_h)
        {
            return s;
        }
        apply_affine(s, &m, self.out_w, self.out_h, self.pad, &self.filter)
    }
}

/// Letterbox to a `size` x `size` square.
pub struct Letterbox {
    pub size: u32,
    pub pad: u8,
}

impl Transform for Letterbox {
    fn apply(&self, s: AugSample, _rng: &mut ChaCha8Rng) -> AugSample {
        if (s.image.width(), s.image.height()) == (self.size, self.size) {
            return s;
        }
        let (image, lb) = letterbox(&s.image, self.size, self.pad);
        let boxes = s
            .boxes
            .iter()
            .map(|b| PixBox {
                class: b.class,
                b: lb.to_letterboxed(b.b),
            })
            .collect();
        AugSample { image, boxes }
    }
}

/// HSV jitter as ultralytics' `augment_hsv`: random gains in [1-g, 1+g] for hue, saturation
/// and value, applied through lookup tables in OpenCV's 8-bit HSV (H 0..180, S and V 0..255).
pub struct HsvJitter {
    pub h: f32,
    pub s: f32,
    pub v: f32,
}

impl Transform for HsvJitter {
    fn apply(&self, mut s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        let gh = 1.0 + uniform(rng, -1.0, 1.0) * self.h;
        let gs = 1.0 + uniform(rng, -1.0, 1.0) * self.s;
        let gv = 1.0 + uniform(rng, -1.0, 1.0) * self.v;
        if self.h == 0.0 && self.s == 0.0 && self.v == 0.0 {
            return s;
        }
        let lut_h: Vec<f32> = (0..181).map(|x| (x as f32 * gh) % 180.0).collect();
        let lut_s: Vec<f32> = (0..256)
            .map(|x| (x as f32 * gs).clamp(0.0, 255.0))
            .collect();
        let lut_v: Vec<f32> = (0..256)
            .map(|x| (x as f32 * gv).clamp(0.0, 255.0))
            .collect();
        for px in s.image.as_mut().chunks_exact_mut(3) {
            let (h, sat, val) = rgb_to_hsv8(px[0], px[1], px[2]);
            let rgb = hsv8_to_rgb(lut_h[h as usize], lut_s[sat as usize], lut_v[val as usize]);
            px.copy_from_slice(&rgb);
        }
        s
    }
}

/// OpenCV's 8-bit RGB to HSV: H in 0..180 (degrees / 2), S and V in 0..255.
fn rgb_to_hsv8(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let (rf, gf, bf) = (r as f32, g as f32, b as f32);
    let v = rf.max(gf).max(bf);
    let min = rf.min(gf).min(bf);
    let d = v - min;
    let s = if v > 0.0 { d * 255.0 / v } else { 0.0 };
    let mut h = if d == 0.0 {
        0.0
    } else if v == rf {
        60.0 * (gf - bf) / d
    } else if v == gf {
        120.0 + 60.0 * (bf - rf) / d
    } else {
        240.0 + 60.0 * (rf - gf) / d
    };
    if h < 0.0 {
        h += 360.0;
    }
    (
        ((h / 2.0).round() as u32 % 180) as u8,
        s.round() as u8,
        v as u8,
    )
}

/// Inverse of [`rgb_to_hsv8`] for float H (0..180), S, V (0..255).
fn hsv8_to_rgb(h: f32, s: f32, v: f32) -> [u8; 3] {
    let s = s / 255.0;
    let h6 = (h * 2.0 / 60.0).rem_euclid(6.0);
    let c = v * s;
    let x = c * (1.0 - ((h6 % 2.0) - 1.0).abs());
    let m = v - c;
    let (r, g, b) = match h6 as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    [
        (r + m + 0.5).min(255.0) as u8,
        (g + m + 0.5).min(255.0) as u8,
        (b + m + 0.5).min(255.0) as u8,
    ]
}

/// Random brightness with probability `p` (AC-YOLO): adds a uniform shift in +/- `delta` of
/// full scale to every channel.
pub struct Brightness {
    pub p: f32,
    pub delta: f32,
}

impl Transform for Brightness {
    fn apply(&self, mut s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        let go = chance(rng, self.p);
        let d = uniform(rng, -self.delta, self.delta) * 255.0;
        if go {
            let lut: Vec<u8> = (0..256)
                .map(|x| (x as f32 + d).round().clamp(0.0, 255.0) as u8)
                .collect();
            apply_lut(&mut s.image, &lut);
        }
        s
    }
}

/// Random contrast with probability `p` (AC-YOLO): scales the distance of each channel value
/// from the image's mean grey by a gain in [1-delta, 1+delta].
pub struct Contrast {
    pub p: f32,
    pub delta: f32,
}

impl Transform for Contrast {
    fn apply(&self, mut s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        let go = chance(rng, self.p);
        let g = uniform(rng, 1.0 - self.delta, 1.0 + self.delta);
        if go {
            let raw = s.image.as_raw();
            let mean = raw.iter().map(|&v| v as u64).sum::<u64>() as f32 / raw.len().max(1) as f32;
            let lut: Vec<u8> = (0..256)
                .map(|x| ((x as f32 - mean) * g + mean).round().clamp(0.0, 255.0) as u8)
                .collect();
            apply_lut(&mut s.image, &lut);
        }
        s
    }
}

fn apply_lut(img: &mut RgbImage, lut: &[u8]) {
    for v in img.as_mut().iter_mut() {
        *v = lut[*v as usize];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hsv_round_trip_is_close() {
        for (r, g, b) in [
            (255u8, 128u8, 0u8),
            (10, 200, 30),
            (0, 0, 0),
            (255, 255, 255),
            (90, 30, 200),
            (200, 100, 150),
        ] {
            let (h, s, v) = rgb_to_hsv8(r, g, b);
            let back = hsv8_to_rgb(h as f32, s as f32, v as f32);
            for (x, y) in [r, g, b].iter().zip(back) {
                assert!(
                    (*x as i32 - y as i32).abs() <= 4,
                    "{r},{g},{b} -> {h},{s},{v} -> {back:?}"
                );
            }
        }
    }

    #[test]
    fn box_filter_drops_mostly_outside() {
        let f = BoxFilter::default();
        assert_eq!(
            f.clip([10.0, 10.0, 20.0, 20.0], 100.0, 100.0),
            Some([10.0, 10.0, 20.0, 20.0])
        );
        assert_eq!(
            f.clip([-5.0, 10.0, 15.0, 20.0], 100.0, 100.0),
            Some([0.0, 10.0, 15.0, 20.0])
        );
        assert_eq!(
            f.clip([-18.0, 10.0, 2.0, 20.0], 100.0, 100.0),
            None,
            "10% inside"
        );
        assert_eq!(f.clip([200.0, 10.0, 220.0, 20.0], 100.0, 100.0), None);
    }
}
