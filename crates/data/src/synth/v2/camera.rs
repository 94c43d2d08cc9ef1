//! The camera's effects on a v2 frame, in the order a phone camera applies them: exposure
//! and white balance on linear light, vignetting, defocus (everything a little, far from the
//! focus distance more), motion blur, a filmic tone curve to sRGB, sensor noise, 8 bits, and
//! JPEG artefacts from re-encoding at a lower quality.

use super::CameraV2Config;
use super::noise::hash;
use super::render::Frame;
use super::scene::{Camera, Layout, dot, norm, range};
use crate::rng::rng_for;
use image::{Rgb, RgbImage};
use rand::Rng;

/// Effects of one image, drawn from [`CameraV2Config`].
#[derive(Debug, Clone, PartialEq)]
pub struct Effects {
    /// Linear gain (2^EV).
    pub exposure: f32,
    /// Per-channel white-balance gains.
    pub wb: [f32; 3],
    /// Corner darkening (0 = none).
    pub vignette: f32,
    /// Blur of the whole image (Gaussian sigma, px).
    pub sigma: f32,
    /// Focus distance, metres, and the blur sigma (px) of a point at infinity.
    pub focus_m: f32,
    /// Sigma of the background far from focus, px.
    pub far_sigma: f32,
    /// Motion blur length (px) and angle (radians).
    pub motion: (f32, f32),
    /// Sensor noise at mid-grey, 8-bit levels.
    pub noise: f32,
    /// Re-encode at this JPEG quality first.
    pub jpeg: Option<u8>,
    /// Seed of the noise.
    pub seed: u64,
    /// Strength of the glare from a sun in front of the lens (0 = none).
    pub glare: f32,
}

impl Effects {
    /// Draws the effects of one image; `focus_m` is where the camera focused.
    pub fn draw(cfg: &CameraV2Config, seed: u64, focus_m: f32) -> Self {
        let mut rng = rng_for(seed, &[0xCA3]);
        let wb = range(&mut rng, (-cfg.white_balance, cfg.white_balance));
        let tint = range(&mut rng, (-cfg.white_balance, cfg.white_balance)) * 0.5;
        let mut fx = Effects {
            exposure: 2f32.powf(range(&mut rng, cfg.exposure_ev)),
            wb: [1.0 + wb, 1.0 + tint, 1.0 - wb],
            vignette: range(&mut rng, (0.0, 0.35)),
            sigma: range(&mut rng, cfg.defocus_px),
            focus_m,
            far_sigma: range(&mut rng, cfg.background_defocus_px),
            motion: (
                if rng.random::<f64>() < cfg.motion_probability {
                    range(&mut rng, cfg.motion_px)
                } else {
                    0.0
                },
                range(&mut rng, (0.0, std::f64::consts::PI)),
            ),
            noise: range(&mut rng, cfg.noise),
            jpeg: (rng.random::<f64>() < cfg.jpeg_probability).then(|| {
                range(
                    &mut rng,
                    (cfg.jpeg_quality.0 as f64, cfg.jpeg_quality.1 as f64),
                ) as u8
            }),
            seed: rng.random(),
            glare: 0.0,
        };
        // Drawn last and only when asked for, so v2's effects stay what they were.
        if cfg.glare.1 > 0.0 {
            fx.glare = range(&mut rng, cfg.glare);
        }
        fx
    }
}

/// Adds the light a lens scatters from a sun in front of it (linear light, before the
/// camera's exposure): a bright core around the sun's direction, a wide halo, and a veil over
/// the whole frame that grows as the sun nears the view axis; the canopy between the camera
/// and the sun dims it (sun through gaps in the leaves still flares, as in backlit orchard
/// photos). Sun behind the camera: nothing.
pub(super) fn glare(fr: &mut Frame, cam: &Camera, lay: &Layout, strength: f32) {
    let sun = &lay.sun;
    let towards = cam.dir_to_cam(sun.dir)[2];
    if sun.overcast || towards <= 0.0 {
        return;
    }
    let chord: f32 = lay.trees.iter().map(|t| t.chord(cam.pos, sun.dir)).sum();
    let through = (-sun.extinction * 0.25 * chord).exp().max(0.15);
    let k = strength * sun.intensity * through;
    let veil = 0.06 * towards.powi(4);
    let tint = [1.0, 0.96, 0.86];
    for y in 0..fr.h {
        for x in 0..fr.w {
            let d = norm(cam.ray(x as f32 + 0.5, y as f32 + 0.5));
            let a = dot(d, sun.dir).clamp(-1.0, 1.0).acos();
            let g = k * (0.9 * (-a / 0.05).exp() + 0.35 * (-a / 0.3).exp() + veil);
            let p = &mut fr.rgb[y * fr.w + x];
            for c in 0..3 {
                p[c] += g * tint[c];
            }
        }
    }
}

/// Blurs `img` (w x h) with a Gaussian of `sigma` px: a 3-tap kernel when small, three box
/// passes (running sums, any radius at the same cost) when larger.
pub(super) fn blur(img: &mut [[f32; 3]], w: usize, h: usize, sigma: f32) {
    if sigma < 0.2 {
        return;
    }
    if sigma < 0.8 {
        let a = sigma * sigma / 2.0;
        tap3(img, w, h, a, 1, w);
        tap3(img, w, h, a, w, h);
        return;
    }
    let r = (((4.0 * sigma * sigma + 1.0).sqrt() - 1.0) / 2.0)
        .round()
        .max(1.0) as usize;
    let mut line = Vec::new();
    for _ in 0..3 {
        for y in 0..h {
            box_row(&mut img[y * w..(y + 1) * w], r, &mut line);
        }
        box_columns(img, w, h, r);
    }
}

/// Box filter of radius `r` along each column, as running sums over whole rows (cache
/// friendly), edge rows repeated.
fn box_columns(img: &mut [[f32; 3]], w: usize, h: usize, r: usize) {
    let src = img.to_vec();
    let row = |y: isize| {
        let y = y.clamp(0, h as isize - 1) as usize;
        &src[y * w..(y + 1) * w]
    };
    let inv = 1.0 / (2 * r + 1) as f32;
    let mut s = vec![[0.0f32; 3]; w];
    for y in -(r as isize)..=(r as isize) {
        for (a, v) in s.iter_mut().zip(row(y)) {
            *a = [a[0] + v[0], a[1] + v[1], a[2] + v[2]];
        }
    }
    for y in 0..h {
        let out = &mut img[y * w..(y + 1) * w];
        let (add, sub) = (
            row(y as isize + r as isize + 1),
            row(y as isize - r as isize),
        );
        for x in 0..w {
            let a = &mut s[x];
            out[x] = [a[0] * inv, a[1] * inv, a[2] * inv];
            *a = [
                a[0] + add[x][0] - sub[x][0],
                a[1] + add[x][1] - sub[x][1],
                a[2] + add[x][2] - sub[x][2],
            ];
        }
    }
}

/// 3-tap [a, 1-2a, a] along lines of `n` samples `step` apart (all lines).
fn tap3(img: &mut [[f32; 3]], w: usize, h: usize, a: f32, step: usize, n: usize) {
    let lines = if step == 1 { h } else { w };
    let mut buf = vec![[0.0f32; 3]; n];
    for l in 0..lines {
        let start = if step == 1 { l * w } else { l };
        for i in 0..n {
            buf[i] = img[start + i * step];
        }
        for i in 0..n {
            let p = buf[i.saturating_sub(1)];
            let q = buf[(i + 1).min(n - 1)];
            let c = buf[i];
            img[start + i * step] = [
                c[0] + a * (p[0] + q[0] - 2.0 * c[0]),
                c[1] + a * (p[1] + q[1] - 2.0 * c[1]),
                c[2] + a * (p[2] + q[2] - 2.0 * c[2]),
            ];
        }
    }
}

/// Box filter of radius `r` over one row (edge samples repeated).
fn box_row(row: &mut [[f32; 3]], r: usize, buf: &mut Vec<[f32; 3]>) {
    let n = row.len();
    buf.clear();
    buf.extend_from_slice(row);
    let at = |i: isize| buf[i.clamp(0, n as isize - 1) as usize];
    let inv = 1.0 / (2 * r + 1) as f32;
    let mut s = [0.0f32; 3];
    for i in -(r as isize)..=(r as isize) {
        let v = at(i);
        s = [s[0] + v[0], s[1] + v[1], s[2] + v[2]];
    }
    for (i, out) in row.iter_mut().enumerate() {
        *out = [s[0] * inv, s[1] * inv, s[2] * inv];
        let (add, sub) = (at(i as isize + r as isize + 1), at(i as isize - r as isize));
        s = [
            s[0] + add[0] - sub[0],
            s[1] + add[1] - sub[1],
            s[2] + add[2] - sub[2],
        ];
    }
}

/// Filmic tone curve then sRGB gamma, as a table over sqrt(linear / 8).
struct Tone(Vec<f32>);

impl Tone {
    const N: usize = 4096;
    fn new() -> Self {
        Tone(
            (0..Self::N)
                .map(|i| {
                    let s = i as f32 / (Self::N - 1) as f32;
                    let x = s * s * 8.0;
                    (1.0 - (-1.8 * x).exp()).powf(1.0 / 2.2) * 255.0
                })
                .collect(),
        )
    }
    #[inline]
    fn map(&self, x: f32) -> f32 {
        let s = (x.max(0.0) / 8.0).sqrt().min(1.0) * (Self::N - 1) as f32;
        let i = (s as usize).min(Self::N - 2);
        let f = s - i as f32;
        self.0[i] + (self.0[i + 1] - self.0[i]) * f
    }
}

/// Turns the frame's linear light into the final 8-bit image.
/// Vignetting follows the whole sensor (`sensor` size, the frame being the window at
/// `offset`), so a crop is as dark as that part of its panorama.
pub(super) fn develop(fr: &Frame, fx: &Effects, sensor: [u32; 2], offset: [u32; 2]) -> RgbImage {
    let (w, h) = (fr.w, fr.h);
    let cxw = sensor[0] as f32 / 2.0 - offset[0] as f32;
    let cyw = sensor[1] as f32 / 2.0 - offset[1] as f32;
    let inv_r2 = 4.0 / (sensor[0] as f32 * sensor[0] as f32 + sensor[1] as f32 * sensor[1] as f32);
    let mut img: Vec<[f32; 3]> = fr
        .rgb
        .iter()
        .enumerate()
        .map(|(i, c)| {
            let (x, y) = ((i % w) as f32 - cxw, (i / w) as f32 - cyw);
            let g = fx.exposure * (1.0 - fx.vignette * (x * x + y * y) * inv_r2);
            [
                c[0] * g * fx.wb[0],
                c[1] * g * fx.wb[1],
                c[2] * g * fx.wb[2],
            ]
        })
        .collect();
    blur(&mut img, w, h, fx.sigma);
    if fx.far_sigma > 0.5 {
        // Depth of field: blend towards a blurred copy by the circle of confusion, which
        // grows with |1/z - 1/focus| and reaches `far_sigma` at infinity.
        let mut far = img.clone();
        blur(&mut far, w, h, fx.far_sigma);
        let inv_f = 1.0 / fx.focus_m.max(0.1);
        for (i, p) in img.iter_mut().enumerate() {
            let z = fr.z[i];
            let coc = ((1.0 / z.max(0.05) - inv_f).abs() / inv_f).min(1.0);
            let q = far[i];
            *p = [
                p[0] + (q[0] - p[0]) * coc,
                p[1] + (q[1] - p[1]) * coc,
                p[2] + (q[2] - p[2]) * coc,
            ];
        }
    }
    let (len, ang) = fx.motion;
    if len >= 1.0 {
        let taps = len.ceil() as i64 + 1;
        let (dx, dy) = (ang.cos() * len, ang.sin() * len);
        let offs: Vec<isize> = (0..taps)
            .map(|k| {
                let t = k as f32 / (taps - 1) as f32 - 0.5;
                let (ox, oy) = ((dx * t).round() as isize, (dy * t).round() as isize);
                oy * w as isize + ox
            })
            .collect();
        let src = img.clone();
        let n = src.len() as isize;
        let inv = 1.0 / taps as f32;
        for (i, p) in img.iter_mut().enumerate() {
            let mut s = [0.0f32; 3];
            for &o in &offs {
                let v = src[(i as isize + o).clamp(0, n - 1) as usize];
                s = [s[0] + v[0], s[1] + v[1], s[2] + v[2]];
            }
            *p = [s[0] * inv, s[1] * inv, s[2] * inv];
        }
    }
    let tone = Tone::new();
    let mut out = RgbImage::new(w as u32, h as u32);
    for (i, px) in out.pixels_mut().enumerate() {
        let c = img[i];
        let mut o = [0u8; 3];
        // Shot noise: stronger in the mid-tones than in the black.
        let luma = hash(fx.seed, i as i32, 7) + hash(fx.seed ^ 1, i as i32, 7) - 1.0;
        for ch in 0..3 {
            let v = tone.map(c[ch]);
            let u =
                hash(fx.seed, i as i32, ch as i32) + hash(fx.seed ^ 1, i as i32, ch as i32) - 1.0;
            let sd = fx.noise * (0.4 + 0.6 * (v / 128.0).min(1.5).sqrt());
            o[ch] = (v + (u * 0.6 + luma * 0.8) * sd * 2.45 + 0.5).clamp(0.0, 255.0) as u8;
        }
        *px = Rgb(o);
    }
    if let Some(q) = fx.jpeg {
        let mut buf = Vec::new();
        let enc = image::codecs::jpeg::JpegEncoder::new_with_quality(&mut buf, q.max(1));
        if out.write_with_encoder(enc).is_ok()
            && let Ok(img) = image::load_from_memory(&buf)
        {
            out = img.to_rgb8();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blur_keeps_the_mean_and_spreads_a_point() {
        let (w, h) = (41, 41);
        for sigma in [0.5f32, 1.5, 4.0] {
            let mut img = vec![[0.0f32; 3]; w * h];
            img[20 * w + 20] = [1.0, 2.0, 3.0];
            blur(&mut img, w, h, sigma);
            let sum: f32 = img.iter().map(|p| p[0]).sum();
            assert!((sum - 1.0).abs() < 1e-3, "sigma {sigma}: sum {sum}");
            // Spread along x: variance close to sigma^2.
            let var: f32 = (0..w)
                .map(|x| img[20 * w + x][0] * (x as f32 - 20.0).powi(2))
                .sum::<f32>()
                / (0..w).map(|x| img[20 * w + x][0]).sum::<f32>();
            assert!(
                (var.sqrt() - sigma).abs() < 0.35 * sigma,
                "sigma {sigma}: {}",
                var.sqrt()
            );
        }
    }
}
