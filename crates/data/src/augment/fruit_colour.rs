//! Cross-fruit colour transfer: recolours the fruit inside each box toward citrus, so an
//! orchard dataset of another fruit (applebbch81's red and yellow-green apples) teaches a
//! detector what citrus looks like on a tree. Only fruit-coloured pixels inside the box's
//! inscribed ellipse change (leaves, sky and branches in the box's corners keep their colour);
//! each box draws a target hue (mostly orange, sometimes the yellow-green of unripe citrus)
//! and its pixels' hues are pulled onto it, keeping a third of their spread around the box's
//! mean so shading and highlights survive; saturation is raised toward a citrus peel's.

use image::RgbImage;
use rand::Rng;
use rand_chacha::ChaCha8Rng;

use super::transforms::{PixBox, ellipse_pixels};

/// Hues (degrees) of apple pixels that are recoloured: red through yellow. Leaf green (above
/// about 65 degrees, sunlit leaves included) is left alone.
const FRUIT_HUES: (f32, f32) = (-40.0, 60.0);
/// Pixels below this saturation (greys, sky, specular highlights) are left alone.
const MIN_SAT: f32 = 0.2;
/// Share of a box's targets drawn from unripe yellow-green citrus (the rest: orange).
const UNRIPE: f32 = 0.2;
/// Of each pixel's hue offset from its box's mean, how much is kept.
const KEEP_SPREAD: f32 = 0.35;

/// `(h degrees, s, v)` of an RGB pixel, all in 0..1 but `h` in `[0, 360)`.
pub fn rgb_to_hsv(r: u8, g: u8, b: u8) -> (f32, f32, f32) {
    let (r, g, b) = (r as f32 / 255.0, g as f32 / 255.0, b as f32 / 255.0);
    let v = r.max(g).max(b);
    let d = v - r.min(g).min(b);
    let s = if v > 0.0 { d / v } else { 0.0 };
    if d <= 0.0 {
        return (0.0, s, v);
    }
    let h = if v == r {
        60.0 * ((g - b) / d)
    } else if v == g {
        60.0 * ((b - r) / d + 2.0)
    } else {
        60.0 * ((r - g) / d + 4.0)
    };
    (h.rem_euclid(360.0), s, v)
}

/// The RGB pixel of `(h degrees, s, v)`.
pub fn hsv_to_rgb(h: f32, s: f32, v: f32) -> [u8; 3] {
    let h = h.rem_euclid(360.0) / 60.0;
    let c = v * s;
    let x = c * (1.0 - (h % 2.0 - 1.0).abs());
    let (r, g, b) = match h as u32 {
        0 => (c, x, 0.0),
        1 => (x, c, 0.0),
        2 => (0.0, c, x),
        3 => (0.0, x, c),
        4 => (x, 0.0, c),
        _ => (c, 0.0, x),
    };
    let m = v - c;
    let q = |u: f32| ((u + m) * 255.0).round().clamp(0.0, 255.0) as u8;
    [q(r), q(g), q(b)]
}

/// Hue as a signed angle in `(-180, 180]` (red at 0), so red's two ends are one range.
fn signed(h: f32) -> f32 {
    if h > 180.0 { h - 360.0 } else { h }
}

/// Is this pixel fruit-coloured (by [`FRUIT_HUES`] and [`MIN_SAT`])?
fn is_fruit(h: f32, s: f32, v: f32) -> bool {
    let h = signed(h);
    s >= MIN_SAT && v >= 0.15 && (FRUIT_HUES.0..=FRUIT_HUES.1).contains(&h)
}

/// Recolours the fruit of every box of `img` toward citrus (see the module doc). Draws the
/// RNG a fixed number of times per box.
pub fn recolour_fruit(img: &mut RgbImage, boxes: &[PixBox], rng: &mut ChaCha8Rng) {
    let (w, h) = img.dimensions();
    for b in boxes {
        let target = if rng.random::<f32>() < UNRIPE {
            rng.random_range(50.0..75.0)
        } else {
            rng.random_range(18.0..42.0)
        };
        let sat_gain = rng.random_range(1.1..1.5);
        // The box's mean fruit hue (signed), so each pixel keeps part of its offset.
        let (mut sum, mut n) = (0.0f32, 0usize);
        for (x, y) in ellipse_pixels(&b.b, w, h) {
            let p = img.get_pixel(x, y).0;
            let (hh, s, v) = rgb_to_hsv(p[0], p[1], p[2]);
            if is_fruit(hh, s, v) {
                sum += signed(hh);
                n += 1;
            }
        }
        if n == 0 {
            continue;
        }
        let mean = sum / n as f32;
        for (x, y) in ellipse_pixels(&b.b, w, h) {
            let px = img.get_pixel_mut(x, y);
            let (hh, s, v) = rgb_to_hsv(px.0[0], px.0[1], px.0[2]);
            if !is_fruit(hh, s, v) {
                continue;
            }
            let nh = target + KEEP_SPREAD * (signed(hh) - mean);
            px.0 = hsv_to_rgb(nh, (s * sat_gain).min(1.0), v);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn hsv_round_trips() {
        for p in [
            [200u8, 30, 30],
            [30, 200, 40],
            [20, 40, 220],
            [250, 160, 20],
            [90, 90, 90],
        ] {
            let (h, s, v) = rgb_to_hsv(p[0], p[1], p[2]);
            let q = hsv_to_rgb(h, s, v);
            for k in 0..3 {
                assert!((p[k] as i32 - q[k] as i32).abs() <= 1, "{p:?} -> {q:?}");
            }
        }
    }

    #[test]
    fn red_fruit_turns_citrus_and_leaves_stay() {
        // A red disc on leaf green, boxed; a leaf-green corner inside the box.
        let mut img = RgbImage::from_pixel(40, 40, image::Rgb([40, 120, 40]));
        for y in 10..30 {
            for x in 10..30 {
                let (dx, dy) = (x as f32 - 19.5, y as f32 - 19.5);
                if dx * dx + dy * dy < 81.0 {
                    img.put_pixel(x, y, image::Rgb([190, 30, 40]));
                }
            }
        }
        let before = img.clone();
        let boxes = [PixBox {
            class: 0,
            b: [10.0, 10.0, 30.0, 30.0],
        }];
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        recolour_fruit(&mut img, &boxes, &mut rng);
        let (h, s, _) = {
            let p = img.get_pixel(20, 20).0;
            rgb_to_hsv(p[0], p[1], p[2])
        };
        assert!(
            (15.0..=80.0).contains(&h) && s > 0.5,
            "centre hue {h}, sat {s}"
        );
        // Leaves (in the box's corner and outside it) are unchanged.
        assert_eq!(img.get_pixel(10, 10), before.get_pixel(10, 10));
        assert_eq!(img.get_pixel(2, 2), before.get_pixel(2, 2));
    }
}
