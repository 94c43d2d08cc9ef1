//! Pixel operations shared by the augmentations and the letterbox: 2D affine maps, bilinear
//! warping with a constant border, resizing. Coordinates are continuous pixels: pixel (i, j)
//! covers [i, i+1) x [j, j+1), so boxes and pixels transform with the same matrix.

use image::{Rgb, RgbImage};

/// A 2D affine map `x' = a x + b y + c`, `y' = d x + e y + f`, stored as `[a, b, c, d, e, f]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine(pub [f32; 6]);

impl Affine {
    /// The map that changes nothing.
    pub const IDENTITY: Affine = Affine([1.0, 0.0, 0.0, 0.0, 1.0, 0.0]);

    /// Shift by (`tx`, `ty`).
    pub fn translate(tx: f32, ty: f32) -> Self {
        Affine([1.0, 0.0, tx, 0.0, 1.0, ty])
    }

    /// Scale by `sx`, `sy` about the origin.
    pub fn scale(sx: f32, sy: f32) -> Self {
        Affine([sx, 0.0, 0.0, 0.0, sy, 0.0])
    }

    /// Rotation by `degrees` (counter-clockwise as seen on screen, y pointing down) about the origin.
    pub fn rotate(degrees: f32) -> Self {
        let (s, c) = degrees.to_radians().sin_cos();
        Affine([c, s, 0.0, -s, c, 0.0])
    }

    /// Shear: x' = x + tan(sx) y, y' = y + tan(sy) x (angles in degrees).
    pub fn shear(sx_deg: f32, sy_deg: f32) -> Self {
        Affine([
            1.0,
            sx_deg.to_radians().tan(),
            0.0,
            sy_deg.to_radians().tan(),
            1.0,
            0.0,
        ])
    }

    /// `self` after `first`: (self ∘ first)(p) = self(first(p)).
    pub fn after(&self, first: &Affine) -> Affine {
        let [a, b, c, d, e, f] = self.0;
        let [p, q, r, s, t, u] = first.0;
        Affine([
            a * p + b * s,
            a * q + b * t,
            a * r + b * u + c,
            d * p + e * s,
            d * q + e * t,
            d * r + e * u + f,
        ])
    }

    /// The image of point (`x`, `y`).
    pub fn apply(&self, x: f32, y: f32) -> (f32, f32) {
        let [a, b, c, d, e, f] = self.0;
        (a * x + b * y + c, d * x + e * y + f)
    }

    /// Inverse map; `None` when singular.
    pub fn inverse(&self) -> Option<Affine> {
        let [a, b, c, d, e, f] = self.0;
        let det = a * e - b * d;
        if det.abs() < 1e-12 {
            return None;
        }
        let (ia, ib, id, ie) = (e / det, -b / det, -d / det, a / det);
        Some(Affine([
            ia,
            ib,
            -(ia * c + ib * f),
            id,
            ie,
            -(id * c + ie * f),
        ]))
    }

    /// Bounding box of the map of box `[x1, y1, x2, y2]`'s four corners.
    pub fn map_box(&self, b: [f32; 4]) -> [f32; 4] {
        let pts = [
            self.apply(b[0], b[1]),
            self.apply(b[2], b[1]),
            self.apply(b[0], b[3]),
            self.apply(b[2], b[3]),
        ];
        let mut out = [f32::MAX, f32::MAX, f32::MIN, f32::MIN];
        for (x, y) in pts {
            out = [out[0].min(x), out[1].min(y), out[2].max(x), out[3].max(y)];
        }
        out
    }
}

/// Fractional bits of the fixed-point source coordinates (16.16 in i64: exact enough for any
/// image size and no float-to-int conversion per pixel).
const FRAC: u32 = 16;
const ONE: i64 = 1 << FRAC;
/// Bilinear weights have 11 bits, so a weighted sum of two weighted sums fits in u32.
const WBITS: u32 = 11;
const WONE: u32 = 1 << WBITS;

/// Bilinear sample of an interior pixel: `q` starts at the top-left neighbour.
#[inline(always)]
fn lerp4(q: &[u8], stride: usize, wx: u32, wy: u32, px: &mut [u8]) {
    let q = &q[..stride + 6];
    for k in 0..3 {
        let top = q[k] as u32 * (WONE - wx) + q[k + 3] as u32 * wx;
        let bot = q[stride + k] as u32 * (WONE - wx) + q[stride + k + 3] as u32 * wx;
        px[k] = ((top * (WONE - wy) + bot * wy + (1 << (2 * WBITS - 1))) >> (2 * WBITS)) as u8;
    }
}

/// Bilinear sample at the image edge, where missing neighbours take the border colour (like
/// cv2's BORDER_CONSTANT). `x0`/`y0` are the top-left neighbour, possibly -1.
fn lerp_edge(
    src: &[u8],
    sw: i32,
    sh: i32,
    x0: i32,
    y0: i32,
    wx: u32,
    wy: u32,
    border: [u8; 3],
    px: &mut [u8],
) {
    let stride = sw as usize * 3;
    let get = |xx: i32, yy: i32, k: usize| -> u32 {
        (if xx >= 0 && yy >= 0 && xx < sw && yy < sh {
            src[yy as usize * stride + xx as usize * 3 + k]
        } else {
            border[k]
        }) as u32
    };
    for k in 0..3 {
        let top = get(x0, y0, k) * (WONE - wx) + get(x0 + 1, y0, k) * wx;
        let bot = get(x0, y0 + 1, k) * (WONE - wx) + get(x0 + 1, y0 + 1, k) * wx;
        px[k] = ((top * (WONE - wy) + bot * wy + (1 << (2 * WBITS - 1))) >> (2 * WBITS)) as u8;
    }
}

/// Warps `src` by the forward map `m` (source pixels to output pixels) into a `width` x
/// `height` image, bilinear, with `border` where the source has no pixel.
pub fn warp_affine(
    src: &RgbImage,
    m: &Affine,
    width: u32,
    height: u32,
    border: [u8; 3],
) -> RgbImage {
    let mut out = RgbImage::from_pixel(width, height, Rgb(border));
    let Some(inv) = m.inverse() else { return out };
    let [a, b, c, d, e, f] = inv.0.map(|v| v as f64);
    let (sw, sh) = (src.width() as i32, src.height() as i32);
    if sw == 0 || sh == 0 || width == 0 {
        return out;
    }
    let sbuf = src.as_raw();
    let stride = sw as usize * 3;
    let obuf: &mut [u8] = &mut out;
    let fixed = |v: f64| {
        (v * ONE as f64)
            .round()
            .clamp(-(1i64 << 40) as f64, (1i64 << 40) as f64) as i64
    };
    let wshift = FRAC - WBITS;
    let split = |v: i64| ((v >> FRAC) as i32, ((v & (ONE - 1)) >> wshift) as u32);
    let interior = |x0: i32, y0: i32| x0 >= 0 && y0 >= 0 && x0 + 1 < sw && y0 + 1 < sh;
    let touches = |x0: i32, y0: i32| x0 >= -1 && y0 >= -1 && x0 < sw && y0 < sh;
    if b == 0.0 && d == 0.0 {
        // Axis-aligned (scale and shift, the common case): the column of every output x is the
        // same on every row, so it is computed once.
        let cols: Vec<(i32, u32)> = (0..width)
            .map(|x| split(fixed(a * (x as f64 + 0.5) + c - 0.5)))
            .collect();
        for (y, row) in obuf.chunks_exact_mut(width as usize * 3).enumerate() {
            let (y0, wy) = split(fixed(e * (y as f64 + 0.5) + f - 0.5));
            if !touches(0, y0) {
                continue;
            }
            let row_inside = y0 >= 0 && y0 + 1 < sh;
            let base = if row_inside { y0 as usize * stride } else { 0 };
            for (px, &(x0, wx)) in row.chunks_exact_mut(3).zip(&cols) {
                if row_inside && x0 >= 0 && x0 + 1 < sw {
                    lerp4(&sbuf[base + x0 as usize * 3..], stride, wx, wy, px);
                } else if touches(x0, y0) {
                    lerp_edge(sbuf, sw, sh, x0, y0, wx, wy, border, px);
                }
            }
        }
        return out;
    }
    let (da, dd) = (fixed(a), fixed(d));
    for (y, row) in obuf.chunks_exact_mut(width as usize * 3).enumerate() {
        let yc = y as f64 + 0.5;
        // Source position of output pixel centre (x + 0.5, yc), in pixel-index units (-0.5).
        let mut sx = fixed(a * 0.5 + b * yc + c - 0.5);
        let mut sy = fixed(d * 0.5 + e * yc + f - 0.5);
        for px in row.chunks_exact_mut(3) {
            let (x0, wx) = split(sx);
            let (y0, wy) = split(sy);
            if interior(x0, y0) {
                lerp4(
                    &sbuf[y0 as usize * stride + x0 as usize * 3..],
                    stride,
                    wx,
                    wy,
                    px,
                );
            } else if touches(x0, y0) {
                lerp_edge(sbuf, sw, sh, x0, y0, wx, wy, border, px);
            }
            sx += da;
            sy += dd;
        }
    }
    out
}

/// Resizes to `width` x `height`: area averaging when shrinking by more than 2x (so thin
/// structures do not alias away), bilinear otherwise.
pub fn resize(src: &RgbImage, width: u32, height: u32) -> RgbImage {
    if (src.width(), src.height()) == (width, height) {
        return src.clone();
    }
    if width * 2 < src.width() && height * 2 < src.height() {
        return image::imageops::thumbnail(src, width, height);
    }
    let m = Affine::scale(
        width as f32 / src.width() as f32,
        height as f32 / src.height() as f32,
    );
    warp_affine(src, &m, width, height, [114, 114, 114])
}

/// Resizes so the longer side is `size` (the shorter rounded), as ultralytics' `load_image`.
/// Returns the image and the scale factor applied.
pub fn resize_long_side(src: &RgbImage, size: u32) -> (RgbImage, f32) {
    let r = size as f32 / src.width().max(src.height()) as f32;
    if (r - 1.0).abs() < 1e-6 {
        return (src.clone(), 1.0);
    }
    let w = ((src.width() as f32 * r).round() as u32).max(1);
    let h = ((src.height() as f32 * r).round() as u32).max(1);
    (resize(src, w, h), r)
}

/// Copies `src` into `dst` with its top-left at (x, y); parts outside `dst` are cut off.
pub fn paste(dst: &mut RgbImage, src: &RgbImage, x: i64, y: i64) {
    let (dw, dh) = (dst.width() as i64, dst.height() as i64);
    let x0 = x.max(0);
    let x1 = (x + src.width() as i64).min(dw);
    if x1 <= x0 {
        return;
    }
    let n = (x1 - x0) as usize * 3;
    for yy in y.max(0)..(y + src.height() as i64).min(dh) {
        let sy = (yy - y) as usize;
        let sx = (x0 - x) as usize;
        let s = sy * src.width() as usize * 3 + sx * 3;
        let d = yy as usize * dw as usize * 3 + x0 as usize * 3;
        dst.as_mut()[d..d + n].copy_from_slice(&src.as_raw()[s..s + n]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn affine_compose_and_invert() {
        let m = Affine::translate(10.0, -3.0)
            .after(&Affine::rotate(30.0))
            .after(&Affine::scale(2.0, 0.5));
        let inv = m.inverse().unwrap();
        let (x, y) = m.apply(7.0, 11.0);
        let (bx, by) = inv.apply(x, y);
        assert!((bx - 7.0).abs() < 1e-4 && (by - 11.0).abs() < 1e-4);
        assert!(Affine::scale(0.0, 1.0).inverse().is_none());
    }

    #[test]
    fn warp_identity_and_shift() {
        let src = RgbImage::from_fn(20, 10, |x, y| Rgb([x as u8 * 10, y as u8 * 20, 7]));
        assert_eq!(warp_affine(&src, &Affine::IDENTITY, 20, 10, [0; 3]), src);
        let out = warp_affine(&src, &Affine::translate(3.0, 2.0), 20, 10, [114; 3]);
        assert_eq!(out.get_pixel(5, 4), src.get_pixel(2, 2));
        assert_eq!(out.get_pixel(1, 1).0, [114; 3]);
    }

    #[test]
    fn resize_keeps_content_and_long_side() {
        let src = RgbImage::from_fn(400, 300, |x, _| {
            if x < 200 {
                Rgb([255, 0, 0])
            } else {
                Rgb([0, 0, 255])
            }
        });
        let (small, r) = resize_long_side(&src, 100);
        assert_eq!((small.width(), small.height(), r), (100, 75, 0.25));
        assert_eq!(small.get_pixel(10, 30).0, [255, 0, 0]);
        assert_eq!(small.get_pixel(90, 30).0, [0, 0, 255]);
        let big = resize(&src, 800, 600);
        assert_eq!(big.get_pixel(100, 100).0, [255, 0, 0]);
    }

    #[test]
    fn paste_clips() {
        let mut dst = RgbImage::new(10, 10);
        let src = RgbImage::from_pixel(4, 4, Rgb([9, 9, 9]));
        paste(&mut dst, &src, -2, 8);
        assert_eq!(dst.get_pixel(0, 8).0, [9; 3]);
        assert_eq!(dst.get_pixel(1, 9).0, [9; 3]);
        assert_eq!(dst.get_pixel(2, 9).0, [0; 3]);
        paste(&mut dst, &src, 20, 20);
    }
}
