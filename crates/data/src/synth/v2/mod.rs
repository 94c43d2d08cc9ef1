//! Synthetic orchard v2, made to transfer to real whole-tree citrus photos: rows of trees
//! with layered leaf-cluster crowns, branches and trunks, sky, clouds, ground and grass,
//! citrus from green to deep orange with highlights, sun shading and cast shadows, seen from
//! 1-5 m or from a drone, through a camera with blur, noise, JPEG artefacts, white-balance
//! and exposure shifts; every one of these drawn per image from a seed.
//!
//! [`generate`] writes panoramas (whole sensor, e.g. 4032x3024 or 6048x3024) and 640x640
//! crops (windows of a panorama's sensor rendered directly, so a crop has exactly the pixel
//! scale of a tile of that panorama) as a YOLO dataset beside v1's: `images/`, `labels/`
//! (class 0 `orange`), `truth/*.json` (3D centre in the camera frame, radius, ripeness,
//! visible fraction and box of every fruit reaching the image), optional `depth/*.png`
//! (16-bit mm), list files and `data.yaml` (+ `panoramas.yaml` for tiled evaluation).
//! [`generate_sequence`] writes a camera moving along a row instead: frames, aligned depth,
//! camera poses and MOT Challenge ground truth with each fruit's identity.
//! v1 ([`super::write_dataset`]) is untouched.

mod camera;
mod canopy;
mod fruit;
mod noise;
mod render;
mod scene;
mod sequence;
mod sky;
mod sway;
mod write;

#[cfg(test)]
mod tests;

pub use camera::Effects;
pub use render::{FruitTruthV2, View};
pub use scene::{Camera, Layout, Sun, Tree, ViewKind};
pub use sequence::{
    FramePose, GtRow, MAX_SEQUENCE_FRAMES, SequenceOptions, SequencePoses, SequenceSummary,
    generate_sequence,
};
pub use write::{SynthV2Summary, TruthV2, generate, view_labels};

use crate::rng::rng_for;
use citrus_core::BoundsError;
use citrus_core::bounds::{float_in, in_range, rule};
use rand::Rng;
use serde::{Deserialize, Serialize};

/// What the scenes look like. Ranges are `(min, max)`, drawn uniformly per scene, tree or
/// object.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SceneV2Config {
    /// Distance from the camera to the front of the nearest row, metres (ground views).
    pub distance_m: (f64, f64),
    /// Horizontal field of view of a 4:3 frame, degrees (phones: 65-75).
    pub fov_deg: (f64, f64),
    /// Probability of a drone view (above the rows, looking down).
    pub drone_probability: f64,
    /// Probability of a view along the alley between two rows.
    pub alley_probability: f64,
    /// Fruit per tree on the side facing the camera.
    pub fruit_per_tree: (usize, usize),
    /// Fruit diameter, mm (mandarins 50-65, oranges 65-90).
    pub fruit_diameter_mm: (f64, f64),
    /// Probability that a tree's fruit are still green to yellow.
    pub green_tree_probability: f64,
    /// Leaf layers over the crown surface (how dense the canopy is).
    pub leaf_layers: (f64, f64),
    /// Thickness of the leafy shell of a crown, metres.
    pub shell_depth_m: f64,
    /// Most leaves drawn per tree (bounds the work of near trees).
    pub max_leaves_per_tree: usize,
    /// Probability of an overcast sky (soft light).
    pub overcast_probability: f64,
    /// Sun elevation, degrees.
    pub sun_elevation_deg: (f64, f64),
    /// Windfalls per tree lying on the ground around it, never labelled (v3).
    pub fallen_fruit: (usize, usize),
    /// Probability that a ground or alley view looks towards a low sun (at the top of the
    /// frame or just above it): the backlit shots with haze and flare (v3).
    pub backlight_probability: f64,
    /// Share of leaf clusters that are pale yellow-green (young flush, chlorotic or ageing
    /// leaves): in the sun they are as light as an unripe fruit, so colour alone stops telling
    /// fruit from leaf. Off (0) by default; drawn from a stream of their own, so the scene and
    /// its labels are the same with it on.
    pub pale_leaf_fraction: f64,
}

impl Default for SceneV2Config {
    fn default() -> Self {
        Self {
            distance_m: (1.0, 5.0),
            fov_deg: (60.0, 75.0),
            drone_probability: 0.15,
            alley_probability: 0.2,
            fruit_per_tree: (30, 140),
            fruit_diameter_mm: (58.0, 88.0),
            green_tree_probability: 0.15,
            leaf_layers: (1.6, 2.8),
            shell_depth_m: 0.4,
            max_leaves_per_tree: 60_000,
            overcast_probability: 0.2,
            sun_elevation_deg: (15.0, 70.0),
            fallen_fruit: (0, 0),
            backlight_probability: 0.0,
            pale_leaf_fraction: 0.0,
        }
    }
}

/// The camera's effects, drawn per image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CameraV2Config {
    /// Exposure shift, EV (stops).
    pub exposure_ev: (f64, f64),
    /// White-balance shift: red and blue gains move by up to this, in opposite directions.
    pub white_balance: f64,
    /// Blur of the whole image (lens and focus), Gaussian sigma in pixels.
    pub defocus_px: (f64, f64),
    /// Extra blur of the background far from the focus distance, sigma in pixels.
    pub background_defocus_px: (f64, f64),
    /// Probability of camera shake.
    pub motion_probability: f64,
    /// Shake length, pixels.
    pub motion_px: (f64, f64),
    /// Sensor noise standard deviation at mid-grey, 8-bit levels.
    pub noise: (f64, f64),
    /// Probability of JPEG artefacts (a re-encoding at a lower quality).
    pub jpeg_probability: f64,
    /// Quality of that re-encoding.
    pub jpeg_quality: (u8, u8),
    /// Veiling glare and flare from a sun in front of the lens: strength drawn per image
    /// (0 = none; 1 = about the sun's own light scattered over the frame near it) (v3).
    pub glare: (f64, f64),
}

impl Default for CameraV2Config {
    fn default() -> Self {
        Self {
            exposure_ev: (-0.1, 0.9),
            white_balance: 0.08,
            defocus_px: (0.3, 1.6),
            background_defocus_px: (0.0, 3.5),
            motion_probability: 0.25,
            motion_px: (1.0, 6.0),
            noise: (1.0, 4.0),
            jpeg_probability: 0.5,
            jpeg_quality: (35, 85),
            glare: (0.0, 0.0),
        }
    }
}

/// Which fruit get a label.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct LabelRules {
    /// Least fraction of the fruit (unoccluded) lying inside the image: a crop drops the
    /// fruit its border cuts mostly away.
    pub min_in_image: f64,
    /// Least visible fraction of the part inside the image (occlusion by leaves and fruit).
    pub min_visible: f64,
    /// Least box side, pixels.
    pub min_box_px: f64,
    /// What a label's box covers (the rules above still decide which fruit get one).
    pub extent: BoxExtent,
}

/// What a fruit's label box covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum BoxExtent {
    /// The fruit's visible pixels (v2's first datasets).
    #[default]
    Visible,
    /// The whole fruit as if unoccluded, clipped to the image: how people box a fruit they
    /// can see part of (OrangeFruitNet's photos box a half-hidden orange whole).
    Whole,
}

impl std::str::FromStr for BoxExtent {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "visible" => Ok(Self::Visible),
            "whole" => Ok(Self::Whole),
            other => Err(format!(
                "unknown box extent '{other}' (use visible or whole)"
            )),
        }
    }
}

impl Default for LabelRules {
    fn default() -> Self {
        Self {
            min_in_image: 0.4,
            min_visible: 0.2,
            // Slivers under 10 px are not what a person boxes (real photos: 15 px and up).
            min_box_px: 10.0,
            extent: BoxExtent::Visible,
        }
    }
}

/// What to generate.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SynthV2Options {
    /// Panoramas (whole sensor images) to render.
    pub panoramas: usize,
    /// Crops to render.
    pub crops: usize,
    /// Seed of the whole dataset.
    pub seed: u64,
    /// Sensor sizes, (width, height): each scene draws one.
    pub panorama_sizes: Vec<(u32, u32)>,
    /// Side of a square crop, pixels.
    pub crop_size: u32,
    /// Crops cut from one scene (the rest of its sensor is never rendered).
    pub crops_per_scene: usize,
    /// Fraction of crop scenes (or panoramas, when there are no crops) in val.txt.
    pub val_fraction: f64,
    /// Fraction in test.txt.
    pub test_fraction: f64,
    /// JPEG quality of the written images, 1..=100.
    pub jpeg_quality: u8,
    /// Also write `depth/*.png` (16-bit mm; 0 = sky, 65535 = 65.5 m or farther).
    pub write_depth: bool,
    /// The scenes.
    pub scene: SceneV2Config,
    /// The camera's effects.
    pub camera: CameraV2Config,
    /// Which fruit are labelled.
    pub labels: LabelRules,
}

impl Default for SynthV2Options {
    fn default() -> Self {
        Self {
            panoramas: 0,
            crops: 2000,
            seed: 0,
            panorama_sizes: vec![(4032, 3024), (6048, 3024)],
            crop_size: 640,
            crops_per_scene: 4,
            val_fraction: 0.1,
            test_fraction: 0.0,
            jpeg_quality: 92,
            write_depth: false,
            scene: SceneV2Config::default(),
            camera: CameraV2Config::default(),
            labels: LabelRules::default(),
        }
    }
}

impl SynthV2Options {
    /// The v3 orchard: v2 with whole-fruit boxes, windfalls on the ground, backlit views and
    /// lens glare, the three things the real photos' false positives and misses pointed at
    /// (`benches/citrus/README.md`, sessions 13 and 19). v2's images are unchanged by it.
    pub fn v3() -> Self {
        let mut o = Self::default();
        o.scene.fallen_fruit = (0, 12);
        o.scene.backlight_probability = 0.3;
        o.camera.glare = (0.1, 1.0);
        o.labels.extent = BoxExtent::Whole;
        o
    }

    /// "v3" when any of v3's additions is on, else "v2" (the name data.yaml records).
    pub fn generation(&self) -> &'static str {
        let (s, c) = (&self.scene, &self.camera);
        if s.fallen_fruit.1 > 0 || s.backlight_probability > 0.0 || c.glare.1 > 0.0 {
            "v3"
        } else {
            "v2"
        }
    }
}

/// Most panoramas or crops of one dataset.
pub const MAX_V2_IMAGES: u64 = 1_000_000;

/// Largest sensor side, pixels (a 12288x6144 panorama is 75 MP, about 1.5 GB in flight).
pub const MAX_V2_SIDE: u64 = 12_288;

fn check_range(name: &str, r: (f64, f64), lo: f64, hi: f64) -> Result<(), BoundsError> {
    float_in(name, r.0, lo, hi)?;
    float_in(name, r.1, lo, hi)?;
    rule(
        name,
        r.0 <= r.1,
        format!("min {} must not exceed max {}", r.0, r.1),
    )
}

fn check_count(name: &str, r: (usize, usize), max: u64) -> Result<(), BoundsError> {
    in_range(name, r.1 as u64, 0, max)?;
    rule(
        name,
        r.0 <= r.1,
        format!("min {} must not exceed max {}", r.0, r.1),
    )
}

impl SynthV2Options {
    /// Checks every setting against its bounds, naming the field: floats finite and in
    /// range, `min <= max` for each range, counts and sizes bounded, crops inside a sensor.
    pub fn validate(&self) -> Result<(), BoundsError> {
        in_range("panoramas", self.panoramas as u64, 0, MAX_V2_IMAGES)?;
        in_range("crops", self.crops as u64, 0, MAX_V2_IMAGES)?;
        rule(
            "panoramas",
            self.panoramas + self.crops > 0,
            "a dataset needs at least one panorama or crop",
        )?;
        in_range("panorama_sizes", self.panorama_sizes.len() as u64, 1, 64)?;
        for &(w, h) in &self.panorama_sizes {
            in_range("panorama_sizes.width", w as u64, 16, MAX_V2_SIDE)?;
            in_range("panorama_sizes.height", h as u64, 16, MAX_V2_SIDE)?;
            rule(
                "crop_size",
                self.crops == 0 || (self.crop_size <= w && self.crop_size <= h),
                format!(
                    "a {0}x{0} crop must fit in every sensor ({w}x{h})",
                    self.crop_size
                ),
            )?;
        }
        in_range("crop_size", self.crop_size as u64, 16, MAX_V2_SIDE)?;
        in_range("crops_per_scene", self.crops_per_scene as u64, 1, 256)?;
        float_in("val_fraction", self.val_fraction, 0.0, 1.0)?;
        float_in("test_fraction", self.test_fraction, 0.0, 1.0)?;
        rule(
            "test_fraction",
            self.val_fraction + self.test_fraction <= 1.0,
            "val_fraction + test_fraction must not exceed 1",
        )?;
        in_range("jpeg_quality", self.jpeg_quality, 1, 100)?;
        let s = &self.scene;
        check_range("scene.distance_m", s.distance_m, 0.3, 50.0)?;
        check_range("scene.fov_deg", s.fov_deg, 10.0, 120.0)?;
        check_range("scene.fruit_diameter_mm", s.fruit_diameter_mm, 10.0, 300.0)?;
        check_range("scene.leaf_layers", s.leaf_layers, 0.0, 10.0)?;
        check_range("scene.sun_elevation_deg", s.sun_elevation_deg, 5.0, 90.0)?;
        for (name, v) in [
            ("scene.drone_probability", s.drone_probability),
            ("scene.alley_probability", s.alley_probability),
            ("scene.green_tree_probability", s.green_tree_probability),
            ("scene.overcast_probability", s.overcast_probability),
            ("scene.backlight_probability", s.backlight_probability),
            ("scene.pale_leaf_fraction", s.pale_leaf_fraction),
        ] {
            float_in(name, v, 0.0, 1.0)?;
        }
        rule(
            "scene.alley_probability",
            s.drone_probability + s.alley_probability <= 1.0,
            "drone_probability + alley_probability must not exceed 1",
        )?;
        float_in("scene.shell_depth_m", s.shell_depth_m, 0.0, 2.0)?;
        check_count("scene.fallen_fruit", s.fallen_fruit, 500)?;
        check_count("scene.fruit_per_tree", s.fruit_per_tree, 2000)?;
        in_range(
            "scene.max_leaves_per_tree",
            s.max_leaves_per_tree as u64,
            0,
            1_000_000,
        )?;
        let c = &self.camera;
        check_range("camera.exposure_ev", c.exposure_ev, -4.0, 4.0)?;
        float_in("camera.white_balance", c.white_balance, 0.0, 0.5)?;
        check_range("camera.defocus_px", c.defocus_px, 0.0, 20.0)?;
        check_range(
            "camera.background_defocus_px",
            c.background_defocus_px,
            0.0,
            40.0,
        )?;
        check_range("camera.motion_px", c.motion_px, 0.0, 50.0)?;
        check_range("camera.noise", c.noise, 0.0, 64.0)?;
        check_range("camera.glare", c.glare, 0.0, 4.0)?;
        float_in("camera.motion_probability", c.motion_probability, 0.0, 1.0)?;
        float_in("camera.jpeg_probability", c.jpeg_probability, 0.0, 1.0)?;
        let (q0, q1) = c.jpeg_quality;
        in_range("camera.jpeg_quality", q0, 1, 100)?;
        in_range("camera.jpeg_quality", q1, 1, 100)?;
        rule(
            "camera.jpeg_quality",
            q0 <= q1,
            format!("min {q0} must not exceed max {q1}"),
        )?;
        let l = &self.labels;
        float_in("labels.min_in_image", l.min_in_image, 0.0, 1.0)?;
        float_in("labels.min_visible", l.min_visible, 0.0, 1.0)?;
        float_in("labels.min_box_px", l.min_box_px, 0.0, MAX_V2_SIDE as f64)?;
        Ok(())
    }
}

/// Draws the layout of scene `seed` with one of the sensor sizes.
pub fn scene_layout(opts: &SynthV2Options, seed: u64) -> Layout {
    let mut rng = rng_for(seed, &[0x1A40]);
    let (w, h) = opts.panorama_sizes[rng.random_range(0..opts.panorama_sizes.len())];
    scene::layout(&opts.scene, [w, h], &mut rng)
}

/// Renders `cam` (a window of `lay`'s sensor) of scene `seed`.
pub fn render(opts: &SynthV2Options, lay: &Layout, cam: &Camera, seed: u64) -> View {
    let fx = Effects::draw(&opts.camera, seed, write::focus_distance(lay));
    render::render_view(lay, cam, &opts.scene, &opts.labels, &fx)
}
