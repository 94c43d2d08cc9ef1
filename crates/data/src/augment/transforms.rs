//! Single transforms that carry an image and its boxes together. Geometric ones move the
//! boxes with the pixels (box corners mapped, re-fitted, clipped, dropped when mostly
//! outside); photometric ones leave boxes alone. Each draws its randomness from the RNG it is
//! given, so a seeded RNG gives the same output.

use crate::imgops::{Affine, warp_affine};
use crate::label::Label;
use crate::letterbox::letterbox;
use citrus_core::geometry::{area, intersection, mirror_x};
use image::RgbImage;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A box in pixels of the current image: class and corners `[x1, y1, x2, y2]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PixBox {
    /// Class id.
    pub class: usize,
    /// Corners `[x1, y1, x2, y2]`, pixels.
    pub b: [f32; 4],
}

impl PixBox {
    /// Width, pixels.
    pub fn width(&self) -> f32 {
        self.b[2] - self.b[0]
    }
    /// Height, pixels.
    pub fn height(&self) -> f32 {
        self.b[3] - self.b[1]
    }
}

/// An image and its boxes, moved together through the transforms.
#[derive(Debug, Clone, PartialEq)]
pub struct AugSample {
    /// The pixels.
    pub image: RgbImage,
    /// Its boxes, in pixels of `image`.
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
    /// The transformed sample; all randomness is drawn from `rng`.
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
    /// Probability of flipping.
    pub p: f32,
}

impl Transform for FlipLR {
    fn apply(&self, mut s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        if chance(rng, self.p) {
            image::imageops::flip_horizontal_in_place(&mut s.image);
            let w = s.image.width() as f32;
            for b in &mut s.boxes {
                b.b = mirror_x(&b.b, w);
            }
        }
        s
    }
}

/// Vertical flip with probability `p`.
pub struct FlipUD {
    /// Probability of flipping.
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

/// Copy-paste (ultralytics' `copy_paste`, flip mode): a fraction `p` of the boxes, drawn at
/// random, are copied mirrored left-right to the mirrored place of the same image, unless the
/// copy would cover 30 % or more of a box already there. Without instance masks the fruit is
/// cut out by the ellipse inscribed in its box: citrus are round, so the ellipse holds the fruit
/// and little background. Each copy puts a real fruit in a new surround (a sunlit leaf, the
/// ground), so the fruit's own look, not its place, is what marks it.
pub struct CopyPaste {
    /// Fraction of the boxes copied.
    pub p: f32,
}

impl Transform for CopyPaste {
    fn apply(&self, mut s: AugSample, rng: &mut ChaCha8Rng) -> AugSample {
        let n = s.boxes.len();
        let k = (self.p * n as f32).round() as usize;
        if k == 0 {
            return s;
        }
        let src = s.image.clone();
        let w = src.width() as f32;
        for j in rand::seq::index::sample(rng, n, k.min(n)) {
            let b = s.boxes[j];
            let m = mirror_x(&b.b, w);
            let covers = s
                .boxes
                .iter()
                .any(|o| intersection(&m, &o.b) >= 0.3 * area(&o.b).max(f32::MIN_POSITIVE));
            if covers {
                continue;
            }
            paste_ellipse_mirrored(&mut s.image, &src, &m);
            s.boxes.push(PixBox {
                class: b.class,
                b: m,
            });
        }
        s
    }
}

/// Writes into `dst`, inside the ellipse inscribed in box `m`, the pixels of `src` mirrored
/// left-right (pixel column x takes `src`'s column `width - 1 - x`).
fn paste_ellipse_mirrored(dst: &mut RgbImage, src: &RgbImage, m: &[f32; 4]) {
    let wi = src.width();
    for (x, y) in ellipse_pixels(m, wi, src.height()) {
        dst.put_pixel(x, y, *src.get_pixel(wi - 1 - x, y));
    }
}

/// The pixels of a `w` x `h` image whose centres lie in the ellipse inscribed in box `b`
/// (radii at least half a pixel), row by row: where a round fruit in its box is.
pub(crate) fn ellipse_pixels(b: &[f32; 4], w: u32, h: u32) -> impl Iterator<Item = (u32, u32)> {
    let x0 = (b[0].floor() as i64).max(0);
    let y0 = (b[1].floor() as i64).max(0);
    let x1 = (b[2].ceil() as i64).min(w as i64).max(x0);
    let y1 = (b[3].ceil() as i64).min(h as i64).max(y0);
    let (cx, cy) = ((b[0] + b[2]) / 2.0, (b[1] + b[3]) / 2.0);
    let (rx, ry) = (
        ((b[2] - b[0]) / 2.0).max(0.5),
        ((b[3] - b[1]) / 2.0).max(0.5),
    );
    (y0..y1)
        .flat_map(move |y| (x0..x1).map(move |x| (x, y)))
        .filter(move |&(x, y)| {
            let (dx, dy) = ((x as f32 + 0.5 - cx) / rx, (y as f32 + 0.5 - cy) / ry);
            dx * dx + dy * dy <= 1.0
        })
        .map(|(x, y)| (x as u32, y as u32))
}

/// Rotation about the image centre by a uniform angle in +/- `degrees`, with probability `p`
/// (AC-YOLO's random rotation). Same output size; corners that leave the image are filled
/// with `pad`.
pub struct Rotation {
    /// Probability of rotating.
    pub p: f32,
    /// Largest angle, degrees (+/-).
    pub degrees: f32,
    /// Grey level of the uncovered corners.
    pub pad: u8,
    /// Which rotated boxes survive.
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
    /// Probability of cropping.
    pub p: f32,
    /// Smallest window side, fraction of the image side.
    pub min_scale: f32,
    /// Grey level of uncovered pixels.
    pub pad: u8,
    /// Which cropped boxes survive.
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
    /// Rotation range, degrees (+/-).
    pub degrees: f32,
    /// Translation range, fraction of the output size (+/-).
    pub translate: f32,
    /// Scale gain range: scale in [1-scale, 1+scale].
    pub scale: f32,
    /// Shear range, degrees (+/-).
    pub shear: f32,
    /// Output width, pixels.
    pub out_w: u32,
    /// Output height, pixels.
    pub out_h: u32,
    /// Grey level of uncovered pixels.
    pub pad: u8,
    /// Which mapped boxes survive.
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

/// Letterbox to a `size` x `size` square (the transform; [`crate::letterbox::Letterbox`] is
/// the record of how an image was letterboxed).
pub struct LetterboxTransform {
    /// Side of the output square, pixels.
    pub size: u32,
    /// Grey level of the padding.
    pub pad: u8,
}

impl Transform for LetterboxTransform {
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
    /// Hue gain range.
    pub h: f32,
    /// Saturation gain range.
    pub s: f32,
    /// Value gain range.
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
        let lut = HsvLut::new(gh, gs, gv);
        for px in s.image.as_mut().chunks_exact_mut(3) {
            let out = lut.apply(px[0], px[1], px[2]);
            px.copy_from_slice(&out);
        }
        s
    }
}

/// Per-image tables of an HSV jitter, and the per-pixel round trip through OpenCV's 8-bit
/// HSV (H 0..180, S and V 0..255). As in ultralytics the gains act on the 8-bit H, S, V
/// through lookup tables (results truncated to integers); the conversions are integer
/// fixed-point, with no float or branch on the (unpredictable) largest channel.
pub struct HsvLut {
    /// For each input hue 0..180: the jittered hue's weights of (R, G, B) in the
    /// `V - V S t` form of HSV-to-RGB, in 1/1024.
    t: [[u32; 3]; 181],
    /// Jittered saturation by integer saturation.
    sat: [u8; 256],
    /// Jittered value by integer value.
    val: [u8; 256],
}

/// round(2^20 / x) (0 for 0): divisions become multiplications.
const INV20: [i64; 256] = {
    let mut t = [0i64; 256];
    let mut i = 1;
    while i < 256 {
        t[i] = ((1i64 << 20) + i as i64 / 2) / i as i64;
        i += 1;
    }
    t
};

impl HsvLut {
    /// Tables for hue, saturation and value gains `gh`, `gs`, `gv`.
    pub fn new(gh: f32, gs: f32, gv: f32) -> Self {
        let mut l = HsvLut {
            t: [[0; 3]; 181],
            sat: [0; 256],
            val: [0; 256],
        };
        for x in 0..181 {
            // cv2 hue unit is 2 degrees; a sector (60 degrees) is 30 units.
            let h = ((x as f32 * gh) % 180.0).floor();
            let h6 = h / 30.0;
            for (k, n) in [5.0f32, 3.0, 1.0].into_iter().enumerate() {
                let kk = (n + h6) % 6.0;
                let t = kk.min(4.0 - kk).clamp(0.0, 1.0);
                l.t[x][k] = (t * 1024.0).round() as u32;
            }
        }
        for x in 0..256 {
            l.sat[x] = (x as f32 * gs).clamp(0.0, 255.0) as u8;
            l.val[x] = (x as f32 * gv).clamp(0.0, 255.0) as u8;
        }
        l
    }

    #[inline(always)]
    /// One RGB pixel through the jitter.
    pub fn apply(&self, r: u8, g: u8, b: u8) -> [u8; 3] {
        let (h, s, v) = rgb_to_hsv8(r, g, b);
        let (s, v) = (self.sat[s as usize] as u32, self.val[v as usize] as u32);
        let t = &self.t[h as usize];
        // channel = v - v * s/255 * t/1024, rounded.
        let vs = v * s;
        let ch = |t: u32| (v - (vs * t + 255 * 512) / (255 * 1024)) as u8;
        [ch(t[0]), ch(t[1]), ch(t[2])]
    }
}

/// OpenCV's 8-bit RGB to HSV: H in 0..180 (degrees / 2), S and V in 0..255, rounded.
#[inline(always)]
fn rgb_to_hsv8(r: u8, g: u8, b: u8) -> (u8, u8, u8) {
    let v = r.max(g).max(b);
    let d = v - r.min(g).min(b);
    let (ri, gi, bi, di) = (r as i64, g as i64, b as i64, d as i64);
    // Hue numerator in sectors (x 30 for cv2 units).
    let num = if v == r {
        gi - bi
    } else if v == g {
        bi - ri + 2 * di
    } else {
        ri - gi + 4 * di
    };
    let mut h = (num * 30 * INV20[d as usize] + (1 << 19)) >> 20;
    h += if h < 0 { 180 } else { 0 };
    h -= if h >= 180 { 180 } else { 0 };
    let s = (di * 255 * INV20[v as usize] + (1 << 19)) >> 20;
    (h as u8, s as u8, v)
}

/// Random brightness with probability `p` (AC-YOLO): adds a uniform shift in +/- `delta` of
/// full scale to every channel.
pub struct Brightness {
    /// Probability of a shift.
    pub p: f32,
    /// Largest shift, fraction of full scale (+/-).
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
    /// Probability of a change.
    pub p: f32,
    /// Gain range: gain in [1-delta, 1+delta].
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
    use rand::SeedableRng;

    /// A 100x60 grey image with a red fruit box at the left and a blue one in the middle.
    fn two_fruit() -> AugSample {
        let mut image = RgbImage::from_pixel(100, 60, image::Rgb([50, 50, 50]));
        for y in 10..30 {
            for x in 10..30 {
                image.put_pixel(x, y, image::Rgb([200, (x * 5) as u8, 0]));
            }
        }
        let boxes = vec![
            PixBox {
                class: 0,
                b: [10.0, 10.0, 30.0, 30.0],
            },
            PixBox {
                class: 1,
                b: [45.0, 30.0, 55.0, 40.0],
            },
        ];
        AugSample { image, boxes }
    }

    #[test]
    fn copy_paste_mirrors_the_fruit_inside_its_ellipse() {
        let s = two_fruit();
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let out = CopyPaste { p: 1.0 }.apply(s.clone(), &mut rng);
        // The left fruit is copied to [70, 10, 90, 30]; the centred box would cover itself.
        assert_eq!(out.boxes.len(), 3, "{:?}", out.boxes);
        assert_eq!(out.boxes[2].b, [70.0, 10.0, 90.0, 30.0]);
        assert_eq!(out.boxes[2].class, 0);
        // Inside the ellipse: the mirrored pixel (column 99 - x); its corners: untouched.
        for (x, y) in [(80, 20), (75, 20), (85, 14), (71, 20)] {
            assert_eq!(
                out.image.get_pixel(x, y),
                s.image.get_pixel(99 - x, y),
                "({x}, {y})"
            );
        }
        assert_eq!(out.image.get_pixel(71, 11), s.image.get_pixel(71, 11));
        assert_eq!(*out.image.get_pixel(89, 29), image::Rgb([50, 50, 50]));
        // Outside the copy nothing changed.
        for (x, y) in [(20, 20), (50, 35), (5, 5), (95, 50)] {
            assert_eq!(out.image.get_pixel(x, y), s.image.get_pixel(x, y));
        }
    }

    #[test]
    fn copy_paste_fraction_and_occupied_places() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        // Nothing drawn below half a box.
        let out = CopyPaste { p: 0.2 }.apply(two_fruit(), &mut rng);
        assert_eq!(out, two_fruit());
        // A fruit already at the mirrored place blocks the copy (it would cover 30 % of it).
        let mut s = two_fruit();
        s.boxes.push(PixBox {
            class: 0,
            b: [72.0, 12.0, 84.0, 24.0],
        });
        let out = CopyPaste { p: 1.0 }.apply(s.clone(), &mut rng);
        assert_eq!(out.boxes, s.boxes, "no copy may land on a fruit");
    }

    #[test]
    fn hsv_round_trip_is_close() {
        let lut = HsvLut::new(1.0, 1.0, 1.0);
        let mut worst = 0;
        for r in (0..=255u32).step_by(5) {
            for g in (0..=255u32).step_by(5) {
                for b in (0..=255u32).step_by(5) {
                    let out = lut.apply(r as u8, g as u8, b as u8);
                    for (x, y) in [r, g, b].iter().zip(out) {
                        worst = worst.max((*x as i32 - y as i32).abs());
                    }
                }
            }
        }
        // 8-bit HSV loses up to a few levels (hue is stored in 2-degree steps), as in cv2.
        assert!(worst <= 5, "worst round-trip error {worst}");
        let (h, s, v) = rgb_to_hsv8(255, 128, 0);
        assert_eq!((h, s, v), (15, 255, 255), "orange is 30 degrees");
        assert_eq!(rgb_to_hsv8(0, 0, 255).0, 120);
        assert_eq!(rgb_to_hsv8(255, 0, 128).0, 165);
        // A value gain brightens, a saturation gain of 0 gives grey.
        let grey = HsvLut::new(1.0, 0.0, 1.0).apply(200, 100, 50);
        assert_eq!(grey, [200, 200, 200]);
        let bright = HsvLut::new(1.0, 1.0, 1.2).apply(100, 50, 25);
        assert_eq!(bright[0], 120);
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
