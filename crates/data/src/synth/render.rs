//! Renders one orchard scene with known truth: a leafy far wall (with sky gaps), canopy
//! leaves and branches, and citrus fruit as shaded, textured spheres at known 3D positions,
//! seen through a pinhole camera. Every surface goes through one z-buffer, so occlusion
//! (leaves in front of fruit, fruit in front of fruit) follows depth order exactly, and the
//! aligned depth map comes from the same buffer (then D435i-like noise and holes).
//!
//! Camera frame and units are those of [`crate::camera`]: X right, Y down, Z forward, mm.

use super::draw::*;
use crate::label::Label;
use crate::rng::rng_for;
use citrus_core::BoundsError;
use citrus_core::bounds::{finite, float_in, in_range, rule};
use citrus_core::camera::Intrinsics;
use image::{ImageBuffer, Luma, Rgb, RgbImage};
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

/// A 16-bit depth map in millimetres (0 = no depth), aligned with the colour image.
pub type DepthMap = ImageBuffer<Luma<u16>, Vec<u16>>;

/// A fruit to place: centre in the camera frame (mm) and radius (mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FruitSpec {
    /// Centre in the camera frame, mm.
    pub center_mm: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
}

/// Scene settings. Ranges are `(min, max)`, drawn uniformly per scene or per object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct SceneConfig {
    /// The camera.
    pub intrinsics: Intrinsics,
    /// Fruit count when `fruits` is not given.
    pub fruit_count: (usize, usize),
    /// Fruit centre distance (Z), mm.
    pub distance_mm: (f64, f64),
    /// Fruit diameter, mm (citrus: 48-81).
    pub diameter_mm: (f64, f64),
    /// Explicit fruit (the robot's scenes); `None` draws them at random.
    pub fruits: Option<Vec<FruitSpec>>,
    /// Leaves hanging around each fruit (most behind it, some in front).
    pub leaves_per_fruit: (usize, usize),
    /// Probability that a leaf near a fruit hangs in front of it.
    pub front_leaf_probability: f64,
    /// Leaves scattered over the canopy at 0.6-2 m.
    pub canopy_leaves: (usize, usize),
    /// Leaves close to the camera (0.3-0.6 m), anywhere in view.
    pub near_leaves: (usize, usize),
    /// Branches crossing the view.
    pub branches: (usize, usize),
    /// Distance of the far leaf wall, mm.
    pub background_mm: (f64, f64),
    /// Depth relief of the far wall (peak to peak), mm.
    pub background_relief_mm: f64,
    /// Probability that a scene shows sky gaps in the far wall (no depth there).
    pub sky_probability: f64,
    /// Depth noise standard deviation at 1 m, mm; it grows with Z squared.
    pub depth_noise_mm_at_1m: f64,
    /// Random depth holes (blobs of 0) per scene.
    pub depth_holes: (usize, usize),
    /// Probability that a pixel at a depth edge loses its depth (stereo shadow).
    pub edge_hole_probability: f64,
    /// Fruit less visible than this fraction (occlusion and image border) get no label.
    pub min_visible: f64,
    /// Fruit whose visible box is narrower or lower than this (pixels) get no label.
    pub min_box_px: f64,
    /// Light intensity range (1 = nominal sun).
    pub light: (f64, f64),
    /// Sensor noise standard deviation range, 8-bit levels.
    pub sensor_noise: (f64, f64),
}

impl Default for SceneConfig {
    fn default() -> Self {
        Self {
            intrinsics: Intrinsics::D435I_640X480,
            fruit_count: (3, 12),
            distance_mm: (400.0, 1500.0),
            diameter_mm: (48.0, 81.0),
            fruits: None,
            leaves_per_fruit: (1, 4),
            front_leaf_probability: 0.25,
            canopy_leaves: (40, 90),
            near_leaves: (0, 3),
            branches: (1, 4),
            background_mm: (1800.0, 3500.0),
            background_relief_mm: 400.0,
            sky_probability: 0.4,
            depth_noise_mm_at_1m: 4.0,
            depth_holes: (2, 10),
            edge_hole_probability: 0.5,
            min_visible: 0.3,
            min_box_px: 8.0,
            light: (0.75, 1.25),
            sensor_noise: (1.0, 3.5),
        }
    }
}

/// Most fruit, leaves or branches of one kind in a scene (a count range's upper end).
pub const MAX_SCENE_OBJECTS: u64 = 10_000;

/// Largest rendered image side, pixels.
pub const MAX_SCENE_SIDE: u64 = 8192;

impl SceneConfig {
    /// Checks every setting against its bounds (finite, in range, `min <= max` for each
    /// range, counts and image size bounded so a scene cannot run away), naming the field.
    pub fn validate(&self) -> Result<(), BoundsError> {
        let k = &self.intrinsics;
        in_range("intrinsics.width", k.width as u64, 1, MAX_SCENE_SIDE)?;
        in_range("intrinsics.height", k.height as u64, 1, MAX_SCENE_SIDE)?;
        for (name, v) in [("intrinsics.fx", k.fx), ("intrinsics.fy", k.fy)] {
            float_in(name, v, 1e-3, 1e6)?;
        }
        finite("intrinsics.cx", k.cx)?;
        finite("intrinsics.cy", k.cy)?;
        let counts = [
            ("fruit_count", self.fruit_count),
            ("leaves_per_fruit", self.leaves_per_fruit),
            ("canopy_leaves", self.canopy_leaves),
            ("near_leaves", self.near_leaves),
            ("branches", self.branches),
            ("depth_holes", self.depth_holes),
        ];
        for (name, (lo, hi)) in counts {
            in_range(name, hi as u64, 0, MAX_SCENE_OBJECTS)?;
            rule(name, lo <= hi, format!("min {lo} must not exceed max {hi}"))?;
        }
        let ranges = [
            ("distance_mm", self.distance_mm, 1.0, 1e6),
            ("diameter_mm", self.diameter_mm, 1.0, 1e4),
            ("background_mm", self.background_mm, 1.0, 1e6),
            ("light", self.light, 0.0, 100.0),
            ("sensor_noise", self.sensor_noise, 0.0, 255.0),
        ];
        for (name, (lo, hi), min, max) in ranges {
            float_in(name, lo, min, max)?;
            float_in(name, hi, min, max)?;
            rule(name, lo <= hi, format!("min {lo} must not exceed max {hi}"))?;
        }
        for (name, v) in [
            ("front_leaf_probability", self.front_leaf_probability),
            ("sky_probability", self.sky_probability),
            ("edge_hole_probability", self.edge_hole_probability),
            ("min_visible", self.min_visible),
        ] {
            float_in(name, v, 0.0, 1.0)?;
        }
        float_in("background_relief_mm", self.background_relief_mm, 0.0, 1e6)?;
        float_in("depth_noise_mm_at_1m", self.depth_noise_mm_at_1m, 0.0, 1e4)?;
        float_in("min_box_px", self.min_box_px, 0.0, MAX_SCENE_SIDE as f64)?;
        if let Some(f) = &self.fruits {
            in_range("fruits", f.len() as u64, 0, MAX_SCENE_OBJECTS)?;
            for s in f {
                for v in s.center_mm {
                    float_in("fruits.center_mm", v, -1e6, 1e6)?;
                }
                float_in("fruits.radius_mm", s.radius_mm, 0.1, 1e4)?;
            }
        }
        Ok(())
    }
}

pub use citrus_core::camera::FruitTruth;

/// A rendered scene.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The colour image.
    pub rgb: RgbImage,
    /// Aligned depth, mm (0 = missing).
    pub depth: DepthMap,
    /// Every fruit placed, with its truth.
    pub fruits: Vec<FruitTruth>,
    /// The camera it was rendered through.
    pub intrinsics: Intrinsics,
}

impl Scene {
    /// YOLO labels (class 0) of the labelled fruit: boxes of their visible part.
    pub fn labels(&self) -> Vec<Label> {
        let (w, h) = (self.rgb.width() as f32, self.rgb.height() as f32);
        self.fruits
            .iter()
            .filter(|f| f.labelled)
            .filter_map(|f| f.bbox)
            .map(|b| Label::from_xyxy(0, [b[0] / w, b[1] / h, b[2] / w, b[3] / h]))
            .collect()
    }
}

fn range(rng: &mut ChaCha8Rng, r: (f64, f64)) -> f64 {
    if r.1 > r.0 {
        rng.random_range(r.0..r.1)
    } else {
        r.0
    }
}

fn count(rng: &mut ChaCha8Rng, r: (usize, usize)) -> usize {
    if r.1 > r.0 {
        rng.random_range(r.0..=r.1)
    } else {
        r.0
    }
}

/// Random fruit in view: a pixel position (a little beyond the border too) and distance.
fn random_fruits(cfg: &SceneConfig, rng: &mut ChaCha8Rng) -> Vec<FruitSpec> {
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

fn leaf_colour(rng: &mut ChaCha8Rng, dark: f64) -> [f32; 3] {
    // Greens from yellow-green to blue-green; never near the fruit's orange.
    let hue = rng.random_range(78.0..140.0);
    hsv(
        hue,
        rng.random_range(0.45..0.85),
        rng.random_range(0.22..0.55) * dark,
    )
}

/// A leaf of `len_mm` at screen (u, v), depth z.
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

/// Renders the scene of `seed` (same seed and config, same scene, byte for byte).
pub fn render_scene(cfg: &SceneConfig, seed: u64) -> Scene {
    let k = cfg.intrinsics;
    let (w, h) = (k.width.max(1) as usize, k.height.max(1) as usize);
    let mut rng = rng_for(seed, &[0x5CE4E]);
    let mut f = Frame {
        w,
        h,
        rgb: vec![[0.0; 3]; w * h],
        z: vec![f32::INFINITY; w * h],
        id: vec![-1; w * h],
    };

    let light = {
        let d = [
            rng.random_range(-0.6..0.6),
            rng.random_range(-0.9..-0.2),
            rng.random_range(-1.0..-0.3),
        ];
        let n = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2] as f64).sqrt();
        let warm = rng.random_range(-0.06f32..0.06);
        Light {
            dir: [d[0] / n, d[1] / n, d[2] / n],
            intensity: range(&mut rng, cfg.light),
            ambient: rng.random_range(0.28..0.45),
            tint: [1.0 + warm, 1.0, 1.0 - warm],
        }
    };

    // Far wall: foliage texture at 1.8-3.5 m, with sky showing through some gaps.
    let wall_seed = rng.random::<u64>();
    let wall_z = range(&mut rng, cfg.background_mm);
    let sky = rng.random::<f64>() < cfg.sky_probability;
    let sky_level = rng.random_range(0.72..0.86) as f32;
    let wall_hue = rng.random_range(85.0..125.0);
    let sky_col = hsv(
        rng.random_range(195.0..220.0),
        rng.random_range(0.05..0.35),
        rng.random_range(0.8..1.0),
    );
    let lit = (light.ambient + light.intensity * 0.5) as f32;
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

    let fruits = cfg
        .fruits
        .clone()
        .unwrap_or_else(|| random_fruits(cfg, &mut rng));

    // Canopy leaves between the fruit and the wall.
    for _ in 0..count(&mut rng, cfg.canopy_leaves) {
        let (u, v) = (
            rng.random_range(-20.0..w as f64 + 20.0),
            rng.random_range(-20.0..h as f64 + 20.0),
        );
        let z = rng.random_range(600.0..wall_z.min(2000.0).max(700.0));
        let leaf = make_leaf(&k, &mut rng, u, v, z, &light);
        draw_leaf(&mut f, &leaf);
    }
    // Branches: dark brown, tapering, across the view.
    for _ in 0..count(&mut rng, cfg.branches) {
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
        draw_branch(&mut f, &b);
    }
    // Fruit, with a few leaves hanging around each (some in front of it).
    let mut totals = Vec::with_capacity(fruits.len());
    for (i, fr) in fruits.iter().enumerate() {
        let look = FruitLook {
            hue: rng.random_range(20.0..40.0),
            sat: rng.random_range(0.82..0.97),
            val: rng.random_range(0.85..1.0),
            tex_seed: rng.random::<u64>(),
        };
        totals.push(draw_fruit(
            &mut f,
            &k,
            fr.center_mm,
            fr.radius_mm,
            &look,
            &light,
            i as i32,
        ));
    }
    for fr in &fruits {
        for _ in 0..count(&mut rng, cfg.leaves_per_fruit) {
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
                &k,
                &mut rng,
                c[0] + ang.cos() * off * rpx,
                c[1] + ang.sin() * off * rpx,
                z,
                &light,
            );
            draw_leaf(&mut f, &leaf);
        }
    }
    for _ in 0..count(&mut rng, cfg.near_leaves) {
        let (u, v) = (
            rng.random_range(0.0..w as f64),
            rng.random_range(0.0..h as f64),
        );
        let z = rng.random_range(300.0..600.0);
        let leaf = make_leaf(&k, &mut rng, u, v, z, &light);
        draw_leaf(&mut f, &leaf);
    }

    // Truth from the id buffer: visible pixels and their box.
    let (vis, boxes) = visible_pixels(&f.id, w, fruits.len());
    let truth = fruits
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
        .collect();

    // Colour image: sensor noise, 8-bit.
    let noise = range(&mut rng, cfg.sensor_noise) as f32;
    let noise_seed = rng.random::<u64>();
    let mut rgb = RgbImage::new(w as u32, h as u32);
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

    let depth = depth_map(cfg, &f, &mut rng);
    Scene {
        rgb,
        depth,
        fruits: truth,
        intrinsics: k,
    }
}

/// D435i-like depth: Gaussian noise with sd `depth_noise_mm_at_1m * Z^2` (Z in m), holes where
/// the stereo pair sees nothing (sky), in blobs, and along depth edges.
fn depth_map(cfg: &SceneConfig, f: &Frame, rng: &mut ChaCha8Rng) -> DepthMap {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_settings_are_bounded() {
        SceneConfig::default().validate().unwrap();
        let bad = |f: fn(&mut SceneConfig)| {
            let mut c = SceneConfig::default();
            f(&mut c);
            c.validate().unwrap_err().to_string()
        };
        assert!(
            bad(|c| c.fruit_count = (100_000, 100_000))
                .contains("fruit_count = 100000 is outside 0..=10000")
        );
        assert!(
            bad(|c| c.distance_mm = (550.0, f64::INFINITY))
                .contains("distance_mm = inf is not a finite number")
        );
        assert!(bad(|c| c.branches = (5, 2)).contains("branches: min 5 must not exceed max 2"));
        assert!(bad(|c| c.intrinsics.width = 100_000).contains("intrinsics.width"));
        assert!(bad(|c| c.sky_probability = f64::NAN).contains("sky_probability"));
    }

    #[test]
    fn same_seed_same_scene_and_truth_is_consistent() {
        let cfg = SceneConfig::default();
        let a = render_scene(&cfg, 42);
        assert_eq!(a, render_scene(&cfg, 42));
        assert_ne!(a.rgb, render_scene(&cfg, 43).rgb);
        assert_eq!(a.rgb.dimensions(), (640, 480));
        assert_eq!(a.depth.dimensions(), (640, 480));
        for fr in &a.fruits {
            assert!((24.0..=40.5).contains(&fr.radius_mm), "{fr:?}");
            assert!((400.0..=1500.0).contains(&fr.center_mm[2]));
            assert!((0.0..=1.0).contains(&fr.visible_fraction));
            if fr.labelled {
                let b = fr.bbox.unwrap();
                assert!(b[2] - b[0] >= 8.0 && b[3] - b[1] >= 8.0 && fr.visible_fraction >= 0.3);
            }
        }
    }

    #[test]
    fn explicit_fruit_are_where_they_were_put() {
        let k = Intrinsics::D435I_640X480;
        let cfg = SceneConfig {
            fruits: Some(vec![
                FruitSpec {
                    center_mm: [0.0, 0.0, 800.0],
                    radius_mm: 35.0,
                },
                FruitSpec {
                    center_mm: [150.0, 50.0, 1000.0],
                    radius_mm: 30.0,
                },
            ]),
            leaves_per_fruit: (0, 0),
            near_leaves: (0, 0),
            canopy_leaves: (0, 0),
            branches: (0, 0),
            depth_holes: (0, 0),
            edge_hole_probability: 0.0,
            ..SceneConfig::default()
        };
        let s = render_scene(&cfg, 1);
        assert_eq!(s.fruits.len(), 2);
        for fr in &s.fruits {
            assert!(fr.labelled && fr.visible_fraction > 0.97, "{fr:?}");
            let b = fr.bbox.unwrap();
            let c = k.project(fr.center_mm).unwrap();
            // Box centred on the projected centre, diameter f * 2R / Z.
            assert!(
                ((b[0] + b[2]) as f64 / 2.0 - c[0]).abs() < 1.5
                    && ((b[1] + b[3]) as f64 / 2.0 - c[1]).abs() < 1.5,
                "{b:?} vs {c:?}"
            );
            let d = k.fx * 2.0 * fr.radius_mm / fr.center_mm[2];
            assert!(((b[2] - b[0]) as f64 - d).abs() < 2.5, "{b:?} vs {d}");
            // Depth at the centre is the near surface, Z - R, within the noise.
            let z = s.depth.get_pixel(c[0] as u32, c[1] as u32).0[0] as f64;
            assert!((z - (fr.center_mm[2] - fr.radius_mm)).abs() < 15.0, "{z}");
            // Fruit are orange: red > green > blue at the centre.
            let p = s.rgb.get_pixel(c[0] as u32, c[1] as u32).0;
            assert!(p[0] > p[1] && p[1] > p[2], "{p:?}");
        }
        let labels = s.labels();
        assert_eq!(labels.len(), 2);
    }

    #[test]
    fn depth_noise_grows_with_distance_squared() {
        // A flat wall at a known distance: spread of depth values.
        for (z, want) in [(1000.0, 4.0), (2000.0, 16.0)] {
            let cfg = SceneConfig {
                fruits: Some(vec![]),
                canopy_leaves: (0, 0),
                near_leaves: (0, 0),
                branches: (0, 0),
                background_mm: (z, z),
                background_relief_mm: 0.0,
                sky_probability: 0.0,
                depth_holes: (0, 0),
                edge_hole_probability: 0.0,
                ..SceneConfig::default()
            };
            let s = render_scene(&cfg, 5);
            // Flat wall: each pixel against its right neighbour, var(a - b) = 2 sd^2.
            let mut sum = 0.0;
            let mut n = 0.0;
            for y in 0..480 {
                for x in 0..639 {
                    let a = s.depth.get_pixel(x, y).0[0] as f64;
                    let b = s.depth.get_pixel(x + 1, y).0[0] as f64;
                    sum += (a - b).powi(2);
                    n += 1.0;
                }
            }
            let sd = (sum / n / 2.0).sqrt();
            assert!(
                (sd - want).abs() < want * 0.25 + 0.5,
                "at {z} mm: sd {sd}, want {want}"
            );
        }
    }

    /// A digest of bytes (splitmix64 chained over 8-byte words), as v2's tests pin theirs.
    fn digest(bytes: &[u8]) -> u64 {
        bytes.chunks(8).fold(bytes.len() as u64, |h, c| {
            let mut w = [0u8; 8];
            w[..c.len()].copy_from_slice(c);
            citrus_core::hash::splitmix64(h ^ u64::from_le_bytes(w))
        })
    }

    /// Digests of a scene's colour, depth and truth (every float by its bits).
    fn scene_digests(s: &Scene) -> [u64; 3] {
        let depth: Vec<u8> = s
            .depth
            .as_raw()
            .iter()
            .flat_map(|d| d.to_le_bytes())
            .collect();
        let mut truth = Vec::new();
        for f in &s.fruits {
            for v in f
                .center_mm
                .into_iter()
                .chain([f.radius_mm, f.visible_fraction])
            {
                truth.extend(v.to_bits().to_le_bytes());
            }
            for v in f.bbox.unwrap_or([-1.0; 4]) {
                truth.extend(v.to_bits().to_le_bytes());
            }
            truth.extend([f.bbox.is_some() as u8, f.labelled as u8]);
        }
        [digest(s.rgb.as_raw()), digest(&depth), digest(&truth)]
    }

    #[test]
    fn v1_scenes_stay_what_they_were() {
        // v1 scenes are the default training data and the simulated robot's camera: the
        // renderer's stages may be reorganised, never its pixels, depth or truth.
        let cfg = SceneConfig::default();
        let got: Vec<[u64; 3]> = [0, 7, 42]
            .iter()
            .map(|&s| scene_digests(&render_scene(&cfg, s)))
            .collect();
        assert_eq!(got, V1_DIGESTS, "{got:?}");
    }

    const V1_DIGESTS: [[u64; 3]; 3] = [
        [
            14489507409503833838,
            16229036239882925419,
            4645516026439038369,
        ],
        [
            15885297991004852307,
            388938406448664651,
            16400569679053247124,
        ],
        [
            17509523492449194767,
            4624640636404064944,
            16707698955443661585,
        ],
    ];

    #[test]
    fn occluded_fruit_are_not_labelled() {
        // A fruit right behind another bigger, nearer one is hidden.
        let cfg = SceneConfig {
            fruits: Some(vec![
                FruitSpec {
                    center_mm: [0.0, 0.0, 600.0],
                    radius_mm: 40.0,
                },
                FruitSpec {
                    center_mm: [0.0, 0.0, 1400.0],
                    radius_mm: 25.0,
                },
            ]),
            leaves_per_fruit: (0, 0),
            near_leaves: (0, 0),
            ..SceneConfig::default()
        };
        let s = render_scene(&cfg, 3);
        assert!(
            s.fruits[1].visible_fraction < 0.01 && !s.fruits[1].labelled,
            "{:?}",
            s.fruits[1]
        );
    }
}
