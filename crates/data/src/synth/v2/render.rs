//! Renders one view of a v2 layout: background (sky, clouds, distant trees, ground with
//! grass and tree shadows), then every tree in view with its fruit, through one z-buffer
//! with a fruit id per pixel; the truth of each fruit (visible fraction, box of its visible
//! pixels) is read from that buffer, then the camera effects turn light into 8-bit colour.

use super::fruit::{FruitPlaced, draw_fruit, place_fallen, place_fruit};
use super::noise::fbm;
use super::scene::{Camera, Layout, Sun, Tree, dot, norm};
use super::{SceneV2Config, camera, canopy, sky};
use crate::rng::derive_seed;
use crate::synth::draw::hsv;
use image::RgbImage;
use serde::{Deserialize, Serialize};

/// Linear light, depth (camera z, metres) and fruit id of every pixel of the window.
pub(super) struct Frame {
    pub(super) w: usize,
    pub(super) h: usize,
    pub(super) rgb: Vec<[f32; 3]>,
    pub(super) z: Vec<f32>,
    pub(super) id: Vec<i32>,
}

impl Frame {
    pub(super) fn new(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            rgb: vec![[0.0; 3]; w * h],
            z: vec![f32::INFINITY; w * h],
            id: vec![-1; w * h],
        }
    }

    /// Writes a surface sample if it is nearer than what the pixel holds.
    #[inline]
    pub(super) fn put(&mut self, x: usize, y: usize, z: f32, c: [f32; 3], id: i32) {
        let i = y * self.w + x;
        if z < self.z[i] {
            self.z[i] = z;
            self.rgb[i] = c;
            self.id[i] = id;
        }
    }
}

/// sRGB-space HSV (degrees, 0..1, 0..1) to linear RGB.
pub(super) fn linear_hsv(h: f32, s: f32, v: f32) -> [f32; 3] {
    let c = hsv(h as f64, s as f64, v as f64);
    [c[0].powf(2.2), c[1].powf(2.2), c[2].powf(2.2)]
}

/// How much direct sun reaches `p` inside tree `t` (0..1): the sun ray crosses `chord`
/// metres of foliage, so a gap is found with probability `exp(-extinction * chord)`; which
/// points find one is a noise field over the plane across the sun, so neighbouring leaves
/// and fruit share sunflecks and leaf shadows.
pub(super) fn sunlit(t: &Tree, p: [f32; 3], sun: &Sun, seed: u64) -> f32 {
    let chord = t.chord(p, sun.dir);
    if chord <= 0.0 {
        return 1.0;
    }
    let prob = (-sun.extinction * chord).exp();
    gap(p, sun, seed, prob)
}

/// The sunfleck field: 1 where a point with gap probability `prob` is lit.
pub(super) fn gap(p: [f32; 3], sun: &Sun, seed: u64, prob: f32) -> f32 {
    let a1 = norm([sun.dir[2], 0.0, -sun.dir[0]]);
    let a2 = [
        sun.dir[1] * a1[2],
        sun.dir[2] * a1[0] - sun.dir[0] * a1[2],
        -sun.dir[1] * a1[0],
    ];
    let n = fbm(seed, dot(p, a1), dot(p, a2), 0.11);
    ((prob - n) * 7.0 + 0.5).clamp(0.0, 1.0)
}

/// Truth of one fruit in one rendered image.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FruitTruthV2 {
    /// Centre in the camera frame, mm ([`citrus_core::camera`] convention).
    pub center_mm: [f64; 3],
    /// Equatorial radius, mm.
    pub radius_mm: f64,
    /// Ripeness, 0 = green, 1 = deep orange.
    pub ripeness: f64,
    /// Visible pixels over the pixels the fruit would cover unoccluded, the part outside the
    /// image counted as hidden.
    pub visible_fraction: f64,
    /// Fraction of the unoccluded fruit that lies inside the image.
    pub in_image_fraction: f64,
    /// Box of the visible pixels `[x1, y1, x2, y2]` (pixel edges), `None` if none visible.
    pub bbox: Option<[f32; 4]>,
    /// Box of the whole fruit as if unoccluded, clipped to the image (pixel edges).
    #[serde(default)]
    pub whole_bbox: Option<[f32; 4]>,
    /// True when it is labelled (visible enough, inside enough, big enough, on the tree).
    pub labelled: bool,
    /// A windfall lying on the ground (never labelled).
    #[serde(default)]
    pub on_ground: bool,
}

/// A rendered view: the image and the truth of every fruit that reaches it.
pub struct View {
    /// The 8-bit image, camera effects applied.
    pub rgb: RgbImage,
    /// Camera-frame depth of every pixel, metres (infinite where sky).
    pub depth: Vec<f32>,
    /// Fruit truth.
    pub fruits: Vec<FruitTruthV2>,
    /// Per pixel, the index in `fruits` of the fruit it shows, or -1.
    pub ids: Vec<i32>,
}

/// Renders `cam`'s window of `lay` with the effects of `fx`.
pub(super) fn render_view(
    lay: &Layout,
    cam: &Camera,
    cfg: &SceneV2Config,
    labels: &super::LabelRules,
    fx: &camera::Effects,
) -> View {
    let (w, h) = cam.size();
    let mut fr = Frame::new(w, h);
    sky::draw_background(&mut fr, cam, lay);
    let light_seed = derive_seed(lay.seed, &[0x5F1]);
    let mut placed: Vec<FruitPlaced> = Vec::new();
    let in_view: Vec<(usize, &Tree)> = lay
        .trees
        .iter()
        .enumerate()
        .filter(|(_, t)| canopy::tree_on_screen(t, cam).is_some())
        .collect();
    for &(i, t) in &in_view {
        canopy::draw_tree(&mut fr, cam, t, i, &lay.sun, cfg, light_seed);
        place_fruit(&mut placed, t, i, cam, cfg);
    }
    // Windfalls after every hanging fruit, so those keep their indices.
    for &(i, t) in &in_view {
        place_fallen(&mut placed, t, i, cfg);
    }
    let mut totals = Vec::with_capacity(placed.len());
    for (k, p) in placed.iter().enumerate() {
        let t = &lay.trees[p.tree];
        totals.push(draw_fruit(
            &mut fr, cam, p, t, &lay.sun, light_seed, k as i32,
        ));
    }
    let (vis, boxes) = crate::synth::draw::visible_pixels(&fr.id, w, placed.len());
    let mut fruits = Vec::new();
    // Placed index -> truth index (fruit outside the window have no truth).
    let mut index = vec![-1i32; placed.len()];
    for (i, p) in placed.iter().enumerate() {
        let super::fruit::Footprint {
            total,
            inside,
            bbox: whole_bbox,
        } = totals[i];
        if inside == 0 || total == 0 {
            continue;
        }
        index[i] = fruits.len() as i32;
        let frac = vis[i] as f64 / total as f64;
        let in_image = inside as f64 / total as f64;
        let bbox = (vis[i] > 0).then_some(boxes[i]);
        let labelled = !p.on_ground
            && bbox.is_some_and(|b| {
                in_image >= labels.min_in_image
                    && vis[i] as f64 / inside as f64 >= labels.min_visible
                    && ((b[2] - b[0]) as f64) >= labels.min_box_px
                    && ((b[3] - b[1]) as f64) >= labels.min_box_px
            });
        let c = cam.to_cam(p.center);
        fruits.push(FruitTruthV2 {
            center_mm: c.map(|v| (v as f64 * 1000.0 * 10.0).round() / 10.0),
            radius_mm: (p.radius as f64 * 10000.0).round() / 10.0,
            ripeness: (p.ripeness as f64 * 1000.0).round() / 1000.0,
            visible_fraction: (frac * 1e4).round() / 1e4,
            in_image_fraction: (in_image * 1e4).round() / 1e4,
            bbox,
            whole_bbox: whole_bbox.filter(|_| bbox.is_some()),
            labelled,
            on_ground: p.on_ground,
        });
    }
    if fx.glare > 0.0 {
        camera::glare(&mut fr, cam, lay, fx.glare);
    }
    let rgb = camera::develop(&fr, fx, cam.sensor, [cam.window[0], cam.window[1]]);
    let ids = fr
        .id
        .iter()
        .map(|&i| if i >= 0 { index[i as usize] } else { -1 })
        .collect();
    View {
        rgb,
        depth: fr.z,
        fruits,
        ids,
    }
}

/// A clear-sky sun for tests.
#[cfg(test)]
pub(super) fn sun_for_tests() -> Sun {
    Sun {
        dir: norm([0.3, 0.8, -0.4]),
        intensity: 1.0,
        ambient: 0.25,
        extinction: 6.0,
        tint: [1.0; 3],
        overcast: false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn deep_points_are_lit_less_often() {
        let t = Tree {
            center: [0.0, 2.0, 0.0],
            radii: [1.5, 1.5, 1.5],
            trunk_r: 0.1,
            seed: 3,
            lumpiness: 0.0,
        };
        let sun = sun_for_tests();
        let mean = |off: f32| {
            let mut s = 0.0;
            for i in 0..400 {
                let p = [
                    (i % 20) as f32 * 0.05 - 0.5,
                    2.0 - sun.dir[1] * off,
                    (i / 20) as f32 * 0.05 - 0.5,
                ];
                let p = [p[0] - sun.dir[0] * off, p[1], p[2] - sun.dir[2] * off];
                s += sunlit(&t, p, &sun, 9);
            }
            s / 400.0
        };
        // Towards the sun side (off < 0) more light than at the centre or beyond.
        let (near, mid) = (mean(-1.2), mean(0.0));
        assert!(near > mid + 0.2, "{near} vs {mid}");
        assert!(sunlit(&t, [0.0, 10.0, 0.0], &sun, 9) == 1.0);
    }
}
