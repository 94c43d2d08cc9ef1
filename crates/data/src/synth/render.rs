//! Renders one orchard scene with known truth: a leafy far wall (with sky gaps), canopy
//! leaves and branches, and citrus fruit as shaded, textured spheres at known 3D positions,
//! seen through a pinhole camera. Every surface goes through one z-buffer, so occlusion
//! (leaves in front of fruit, fruit in front of fruit) follows depth order exactly, and the
//! aligned depth map comes from the same buffer (then D435i-like noise and holes).
//!
//! Camera frame and units are those of [`citrus_core::camera`]: X right, Y down, Z forward,
//! mm. This file holds the settings and the scene; the stages that draw it are in `stages`.

use super::stages::*;
use crate::label::Label;
use crate::rng::rng_for;
use citrus_core::BoundsError;
use citrus_core::bounds::{finite, float_in, in_range, rule};
use citrus_core::camera::Intrinsics;
use image::{ImageBuffer, Luma, RgbImage};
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

/// Renders the scene of `seed` (same seed and config, same scene, byte for byte).
pub fn render_scene(cfg: &SceneConfig, seed: u64) -> Scene {
    let k = cfg.intrinsics;
    let mut rng = rng_for(seed, &[0x5CE4E]);
    let mut f = blank_frame(k.width.max(1) as usize, k.height.max(1) as usize);
    // One random stream through every stage, in this order (see `stages`).
    let light = random_light(cfg, &mut rng);
    let wall_z = draw_far_wall(cfg, &mut f, &light, &mut rng);
    let fruits = cfg
        .fruits
        .clone()
        .unwrap_or_else(|| random_fruits(cfg, &mut rng));
    draw_canopy_leaves(cfg, &mut f, &light, wall_z, &mut rng);
    draw_branches(cfg, &mut f, &light, &mut rng);
    let totals = draw_fruits(cfg, &mut f, &fruits, &light, &mut rng);
    draw_fruit_leaves(cfg, &mut f, &fruits, &light, &mut rng);
    draw_near_leaves(cfg, &mut f, &light, &mut rng);
    let truth = fruit_truth(cfg, &f, &fruits, &totals);
    let rgb = colour_image(cfg, &f, &mut rng);
    let depth = depth_map(cfg, &f, &mut rng);
    Scene {
        rgb,
        depth,
        fruits: truth,
        intrinsics: k,
    }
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
