//! The stages of the v1 orchard renderer ([`super::render_scene`] runs them in order): the
//! light, the far wall, the fruit's placement, the canopy leaves, branches, fruit, the leaves
//! around the fruit, the near leaves, the truth, the colour image and the depth map.
//!
//! Every stage draws from the scene's one random stream, so the order of the stages, and of
//! the draws inside each, is part of every v1 scene (pinned by `v1_scenes_stay_what_they_were`).

use super::draw::*;
use super::render::{DepthMap, FruitSpec, FruitTruth, SceneConfig};
use citrus_core::camera::Intrinsics;
use image::{ImageBuffer, Rgb, RgbImage};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// A uniform draw from `r` (its lower end when the range is empty).
fn range(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

/// A uniform count from `r`, both ends included.
fn count(rng: &mut ChaCha8Rng, r: (usize, usize)) -> usize {
    if r.1 > r.0 {
        rng.random_range(r.0..=r.1)
    } else {
        r.0
    }
}

/// An empty `w` x `h` frame: black, infinitely far, no object.
pub(super) fn blank_frame(w: usize, h: usize) -> Frame {
    Frame {
        w,
        h,
        rgb: vec![[0.0; 3]; w * h],
        z: vec![f32::INFINITY; w * h],
        id: vec![-1; w * h],
    }
}

/// The sun of the scene: a direction from above and in front, intensity, ambient and tint.
pub(super) fn random_light(cfg: &SceneConfig, rng: &mut ChaCha8Rng) -> Light {
    let d: [f64; 3] = [
        rng.random_range(-0.6..0.6),
        rng.random_range(-0.9..-0.2),
        rng.random_range(-1.0..-0.3),
    ];
    let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    let warm = rng.random_range(-0.06f32..0.06);
    Light {
        dir: [d[0] / n, d[1] / n, d[2] / n],
        intensity: range(rng, cfg.light),
        ambient: rng.random_range(0.28..0.45),
        tint: [1.0 + warm, 1.0, 1.0 - warm],
    }
}

/// How bright the far wall and the branches are lit (half the sun plus the ambient).
fn diffuse_level(light: &Light) -> f32 {
    (light.ambient + light.intensity * 0.5) as f32
}

/// Fills the frame with the far wall (foliage texture with relief, some scenes with sky gaps
/// that get no depth); returns the wall's distance, mm.
pub(super) fn draw_far_wall(
    cfg: &SceneConfig,
    f: &mut Frame,
    light: &Light,
    rng: &mut ChaCha8Rng,
) -> f64 {
    let (w, h) = (f.w, f.h);
    let wall_seed = rng.random::<u64>();
    let wall_z = range(rng, cfg.background_mm);
    let sky = rng.random::<f64>() < cfg.sky_probability;
    let sky_level = rng.random_range(0.72..0.86) as f32;
    let wall_hue = rng.random_range(85.0..125.0);
    let sky_col = hsv(
        rng.random_range(195.0..220.0),
        rng.random_range(0.05..0.35),
        rng.random_range(0.8..1.0),
    );
    let lit = diffuse_level(light);
    for y in 0..h {
        for x in 0..w {
            let (xf, yf) = (x as f32, y as f32);
            let n = fbm(wall_seed, xf, yf, 38.0);
            let fine = value_noise(wall_seed ^ 7, xf / 5.0, yf / 5.0);
            let i = y * w + x;
            if sky && fbm(wall_seed ^ 99, xf, yf, 90.0) > sky_level {
                f.rgb[i] = sky_col;
                continue; // no depth: too far for the stereo pair
            }
            let v = (0.12 + 0.3 * n + 0.08 * fine) as f64;
            let c = hsv(wall_hue + 25.0 * (n as f64 - 0.5), 0.55, v);
            f.rgb[i] = [
                c[0] * lit * light.tint[0],
                c[1] * lit,
                c[2] * lit * light.tint[2],
            ];
            f.z[i] = wall_z as f32 + cfg.background_relief_mm as f32 * (n - 0.5);
        }
    }
    wall_z
}

/// Random fruit in view: a pixel position (a little beyond the border too) and distance.
pub(super) fn random_fruits(cfg: &SceneConfig, rng: &mut ChaCha8Rng) -> Vec<FruitSpec> {
    let k = &cfg.intrinsics;
    let n = count(rng, cfg.fruit_count);
    let mut out: Vec<FruitSpec> = Vec::new();
    let (w, h) = (k.width as f64, k.height as f64);
    for _ in 0..n {
        for _try in 0..40 {
            let r = range(rng, cfg.diameter_mm) / 2.0;
            let z = range(rng, cfg.distance_mm);
            // Citrus hang in clusters: half the fruit start near one already placed.
            let (u, v) = if !out.is_empty() && rng.random::<f64>() < 0.5 {
                let o = out[rng.random_range(0..out.len())];
                let p = k.project(o.center_mm).unwrap_or([w / 2.0, h / 2.0]);
                let spread = k.fx * 3.0 * o.radius_mm / o.center_mm[2];
                (
                    p[0] + rng.random_range(-spread..spread),
                    p[1] + rng.random_range(-spread..spread),
                )
            } else {
                (
                    rng.random_range(-0.03 * w..1.03 * w),
                    rng.random_range(-0.03 * h..1.03 * h),
                )
            };
            let c = k.deproject([u, v], z);
            let clash = out.iter().any(|o| {
                let d = ((o.center_mm[0] - c[0]).powi(2)
                    + (o.center_mm[1] - c[1]).powi(2)
                    + (o.center_mm[2] - c[2]).powi(2))
                .sqrt();
                d < o.radius_mm + r + 3.0
            });
            if !clash {
                out.push(FruitSpec {
                    center_mm: c,
                    radius_mm: r,
                });
                break;
            }
        }
    }
    out
}

/// A leaf green, darkened by `dark`.
fn leaf_colour(rng: &mut ChaCha8Rng, dark: f64) -> [f32; 3] {
    // Greens from yellow-green to blue-green; never near the fruit's orange.
    let hue = rng.random_range(78.0..140.0);
    hsv(
        hue,
        rng.random_range(0.45..0.85),
        rng.random_range(0.22..0.55) * dark,
    )
}

/// A random leaf at screen (u, v), depth z.
fn make_leaf(k: &Intrinsics, rng: &mut ChaCha8Rng, u: f64, v: f64, z: f64, light: &Light) -> Leaf {
    let len = rng.random_range(45.0..95.0);
    let width = len * rng.random_range(0.3..0.45);
    let foreshorten = rng.random_range(0.45..1.0);
    let tilt = rng.random_range(-0.6f64..0.6);
    let mm_per_px = z / k.fx;
    let lit = light.ambient + light.intensity * rng.random_range(0.35..0.9);
    let mut colour = leaf_colour(rng, lit.min(1.3));
    for (c, t) in colour.iter_mut().zip(light.tint) {
        *c *= t;
    }
    Leaf {
        u: u as f32,
        v: v as f32,
        z: z as f32,
        half_len: (k.fx * len / 2.0 / z) as f32,
        half_width: (k.fx * width / 2.0 / z * foreshorten) as f32,
        angle: rng.random_range(0.0..std::f32::consts::PI),
        slope: [
            (tilt * mm_per_px) as f32,
            (rng.random_range(-0.6..0.6) * mm_per_px) as f32,
        ],
        colour,
        side_shade: rng.random_range(-0.35..0.35),
    }
}

/// Draws the canopy leaves, scattered between 0.6 m and the wall (at most 2 m).
pub(super) fn draw_canopy_leaves(
    cfg: &SceneConfig,
    f: &mut Frame,
    light: &Light,
    wall_z: f64,
    rng: &mut ChaCha8Rng,
) {
    let (w, h) = (f.w, f.h);
    for _ in 0..count(rng, cfg.canopy_leaves) {
        let (u, v) = (
            rng.random_range(-20.0..w as f64 + 20.0),
            rng.random_range(-20.0..h as f64 + 20.0),
        );
        let z = rng.random_range(600.0..wall_z.clamp(700.0, 2000.0));
        let leaf = make_leaf(&cfg.intrinsics, rng, u, v, z, light);
        draw_leaf(f, &leaf);
    }
}

/// Draws the branches: dark brown, tapering, across the view.
pub(super) fn draw_branches(cfg: &SceneConfig, f: &mut Frame, light: &Light, rng: &mut ChaCha8Rng) {
    let k = &cfg.intrinsics;
    let (w, h) = (f.w, f.h);
    let lit = diffuse_level(light);
    for _ in 0..count(rng, cfg.branches) {
        let z1 = rng.random_range(500.0..1900.0);
        let z2 = z1 + rng.random_range(-300.0..300.0f64);
        let thick = rng.random_range(8.0..22.0);
        let p = [
            rng.random_range(0.0..w as f32),
            rng.random_range(0.0..h as f32),
        ];
        let ang = rng.random_range(0.0..std::f32::consts::TAU);
        let len = rng.random_range(0.3..0.9) * w as f32;
        let q = [p[0] + ang.cos() * len, p[1] + ang.sin() * len];
        let colour = hsv(
            rng.random_range(20.0..40.0),
            rng.random_range(0.3..0.5),
            rng.random_range(0.15..0.3),
        );
        let b = Branch {
            p,
            q,
            zp: z1 as f32,
            zq: z2.max(350.0) as f32,
            rp: (k.fx * thick / 2.0 / z1) as f32,
            rq: (k.fx * thick * 0.6 / 2.0 / z2.max(350.0)) as f32,
            colour: [colour[0] * lit, colour[1] * lit, colour[2] * lit],
        };
        draw_branch(f, &b);
    }
}

/// Draws each fruit (id = its index) with a random look; returns each one's pixel count
/// before occlusion, the denominator of its visible fraction.
pub(super) fn draw_fruits(
    cfg: &SceneConfig,
    f: &mut Frame,
    fruits: &[FruitSpec],
    light: &Light,
    rng: &mut ChaCha8Rng,
) -> Vec<usize> {
    let mut totals = Vec::with_capacity(fruits.len());
    for (i, fr) in fruits.iter().enumerate() {
        let look = FruitLook {
            hue: rng.random_range(20.0..40.0),
            sat: rng.random_range(0.82..0.97),
            val: rng.random_range(0.85..1.0),
            tex_seed: rng.random::<u64>(),
        };
        totals.push(draw_fruit(
            f,
            &cfg.intrinsics,
            fr.center_mm,
            fr.radius_mm,
            &look,
            light,
            i as i32,
        ));
    }
    totals
}

/// Draws the leaves hanging around each fruit: most behind it, some in front, off to a side.
pub(super) fn draw_fruit_leaves(
    cfg: &SceneConfig,
    f: &mut Frame,
    fruits: &[FruitSpec],
    light: &Light,
    rng: &mut ChaCha8Rng,
) {
    let k = &cfg.intrinsics;
    for fr in fruits {
        for _ in 0..count(rng, cfg.leaves_per_fruit) {
            let Some(c) = k.project(fr.center_mm) else {
                continue;
            };
            let rpx = k.fx * fr.radius_mm / fr.center_mm[2];
            let front = rng.random::<f64>() < cfg.front_leaf_probability;
            let z = if front {
                (fr.center_mm[2] - fr.radius_mm - rng.random_range(10.0..150.0)).max(300.0)
            } else {
                fr.center_mm[2] + rng.random_range(0.0..300.0)
            };
            // Front leaves hang off to one side so they cover part of the fruit, not all.
            let off = if front {
                rng.random_range(1.0..2.2)
            } else {
                rng.random_range(0.3..2.5)
            };
            let ang = rng.random_range(0.0..std::f64::consts::TAU);
            let leaf = make_leaf(
                k,
                rng,
                c[0] + ang.cos() * off * rpx,
                c[1] + ang.sin() * off * rpx,
                z,
                light,
            );
            draw_leaf(f, &leaf);
        }
    }
}

/// Draws the leaves close to the camera (0.3-0.6 m), anywhere in view.
pub(super) fn draw_near_leaves(
    cfg: &SceneConfig,
    f: &mut Frame,
    light: &Light,
    rng: &mut ChaCha8Rng,
) {
    let (w, h) = (f.w, f.h);
    for _ in 0..count(rng, cfg.near_leaves) {
        let (u, v) = (
            rng.random_range(0.0..w as f64),
            rng.random_range(0.0..h as f64),
        );
        let z = rng.random_range(300.0..600.0);
        let leaf = make_leaf(&cfg.intrinsics, rng, u, v, z, light);
        draw_leaf(f, &leaf);
    }
}

/// The truth of each fruit from the id buffer: visible fraction, visible box, and whether it
/// is visible and large enough to be labelled.
pub(super) fn fruit_truth(
    cfg: &SceneConfig,
    f: &Frame,
    fruits: &[FruitSpec],
    totals: &[usize],
) -> Vec<FruitTruth> {
    let (vis, boxes) = visible_pixels(&f.id, f.w, fruits.len());
    fruits
        .iter()
        .enumerate()
        .map(|(i, fr)| {
            let frac = if totals[i] > 0 {
                vis[i] as f64 / totals[i] as f64
            } else {
                0.0
            };
            let bbox = (vis[i] > 0).then_some(boxes[i]);
            let labelled = bbox.is_some_and(|b| {
                frac >= cfg.min_visible
                    && ((b[2] - b[0]) as f64) >= cfg.min_box_px
                    && ((b[3] - b[1]) as f64) >= cfg.min_box_px
            });
            FruitTruth {
                center_mm: fr.center_mm,
                radius_mm: fr.radius_mm,
                visible_fraction: frac,
                bbox,
                labelled,
            }
        })
        .collect()
}

/// The 8-bit colour image of the frame, with sensor noise.
pub(super) fn colour_image(cfg: &SceneConfig, f: &Frame, rng: &mut ChaCha8Rng) -> RgbImage {
    let noise = range(rng, cfg.sensor_noise) as f32;
    let noise_seed = rng.random::<u64>();
    let mut rgb = RgbImage::new(f.w as u32, f.h as u32);
    for (i, px) in rgb.pixels_mut().enumerate() {
        let c = f.rgb[i];
        let mut out = [0u8; 3];
        for ch in 0..3 {
            // Sum of two uniforms: a cheap bell-shaped noise with the wanted spread.
            let u = hash01(noise_seed, i as i64, ch as i64)
                + hash01(noise_seed ^ 1, i as i64, ch as i64)
                - 1.0;
            out[ch] = (c[ch] * 255.0 + u * noise * 2.45).round().clamp(0.0, 255.0) as u8;
        }
        *px = Rgb(out);
    }
    rgb
}

/// D435i-like depth: Gaussian noise with sd `depth_noise_mm_at_1m * Z^2` (Z in m), holes where
/// the stereo pair sees nothing (sky), in blobs, and along depth edges.
pub(super) fn depth_map(cfg: &SceneConfig, f: &Frame, rng: &mut ChaCha8Rng) -> DepthMap {
    let (w, h) = (f.w, f.h);
    let seed = rng.random::<u64>();
    let mut d = vec![0u16; w * h];
    for (i, out) in d.iter_mut().enumerate() {
        let z = f.z[i];
        if !z.is_finite() {
            continue;
        }
        let zm = z as f64 / 1000.0;
        let sd = cfg.depth_noise_mm_at_1m * zm * zm;
        // Box-Muller from two per-pixel hashes: the noise of a pixel depends only on the seed.
        let u1 = (hash01(seed, i as i64, 0) as f64).max(1e-7);
        let u2 = hash01(seed, i as i64, 1) as f64;
        let n = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
        *out = (z as f64 + n * sd).round().clamp(1.0, 65535.0) as u16;
    }
    // Stereo shadow along depth edges.
    let edge_seed = rng.random::<u64>();
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let z = f.z[i];
            let right = if x + 1 < w { f.z[i + 1] } else { z };
            let down = if y + 1 < h { f.z[i + w] } else { z };
            let jump = |a: f32, b: f32| a.is_finite() && b.is_finite() && (a - b).abs() > 80.0;
            if (jump(z, right) || jump(z, down))
                && (hash01(edge_seed, x as i64, y as i64) as f64) < cfg.edge_hole_probability
            {
                d[i] = 0;
                if x + 1 < w {
                    d[i + 1] = 0;
                }
            }
        }
    }
    for _ in 0..count(rng, cfg.depth_holes) {
        let (cx, cy) = (
            rng.random_range(0.0..w as f32),
            rng.random_range(0.0..h as f32),
        );
        let r = rng.random_range(2.0..10.0f32);
        for y in (cy - r).max(0.0) as usize..((cy + r).ceil() as usize).min(h) {
            for x in (cx - r).max(0.0) as usize..((cx + r).ceil() as usize).min(w) {
                if (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) < r * r {
                    d[y * w + x] = 0;
                }
            }
        }
    }
    ImageBuffer::from_raw(w as u32, h as u32, d).expect("buffer sized w*h")
}
