//! Sequences with identities: one v2 ground scene (a row of trees) seen by a camera that
//! moves along the row at a fixed distance, a constant step per frame (or stop and go), with
//! a small seeded sway in position and yaw, so the same fruit appear in many frames, enter on
//! one side and leave on the other. The sway is smooth in time ([`Sway`]): a walking or
//! driven camera shakes at a few hertz, so its shake between two frames shrinks as the frame
//! rate grows, as a real camera's does.
//!
//! [`generate_sequence`] writes, under one folder:
//! - `images/000001.jpg ...` (frames from 1) and `depth/000001.png ...` (aligned, 16-bit mm,
//!   0 = sky, as v2's `depth/` is written);
//! - `poses.json` ([`SequencePoses`]): per frame the camera-to-world rotation and translation
//!   (metres) and the intrinsics;
//! - `gt/gt.txt`: MOT Challenge rows `frame,id,x,y,w,h,1,1,visibility` (frames from 1; the
//!   box of the fruit's visible pixels, top-left corner and size in pixels, pixel edges from
//!   0; visibility as v2's truth has it: visible pixels over the pixels the fruit would
//!   cover unoccluded, what lies outside the image counted as hidden), a fruit left out of a
//!   frame where fewer than [`SequenceOptions::min_visible_px`] of its pixels show;
//! - `gt/fruits.csv`: `id,x,y,z,radius,frames` (world metres; `frames`: rows of gt.txt);
//! - `README.txt`: seed, frames, speed and the conventions.
//!
//! Poses: `p_world = R * p_cam + t`, the camera frame [`citrus_core::camera`]'s (x right,
//! y down, z forward, the frame depth is measured along), the world frame X along the row in
//! the direction of travel, Y up (ground at 0), Z across the row from the row towards the
//! camera's path (right-handed; v2's scene frame with its Z turned round, since v2's own
//! X-Y-Z with that camera frame is left-handed).
//!
//! Identities come from the render's z-buffer: every fruit is drawn with its id into the
//! per-pixel id buffer, and its visible pixels, box and visible fraction are read from that
//! buffer with the same [`crate::synth::draw`] and [`super::fruit`] code as a v2 image's
//! truth. v2's [`super::render`] places each tree's fruit on the side facing *its* camera,
//! so a moving camera would move the fruit; here they are placed once per tree from a camera
//! on the path in front of it and drawn from every frame's camera. The leaf clusters are
//! placed by v2's canopy code from each frame's camera: those facing the path stay put, some
//! at a crown's edge are drawn again elsewhere as the view turns.

use super::camera::{Effects, develop, glare};
use super::canopy::{draw_tree, tree_on_screen};
use super::fruit::{Footprint, FruitPlaced, draw_fruit, place_fallen, place_fruit};
use super::render::Frame;
use super::scene::{Camera, Layout, Tree, layout, range};
use super::sky::draw_background;
use super::sway::Sway;
use super::{SceneV2Config, SynthV2Options};
use crate::imageio::save_rgb;
use crate::rng::{derive_seed, rng_for};
use crate::synth::SynthError;
use crate::synth::draw::visible_pixels;
use citrus_core::BoundsError;
use citrus_core::bounds::{float_in, in_range, rule};
use citrus_core::camera::Intrinsics;
use image::{ImageBuffer, Luma};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Most frames of one sequence.
pub const MAX_SEQUENCE_FRAMES: u64 = 100_000;

/// Seed streams of the sequence's scene, path and camera effects.
const SCENE: u64 = 0x5E0A;
const PATH: u64 = 0x5E0B;
const EFFECTS: u64 = 0x5E0C;

/// What a row sequence is.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SequenceOptions {
    /// Frames to render (numbered from 1).
    pub frames: usize,
    /// Frame size, pixels (width, height).
    pub size: (u32, u32),
    /// How far the camera moves between two frames while moving, metres (walking speed,
    /// 1 m/s at 4 frames/s: 0.25).
    pub step_m: f64,
    /// Frame rate the README and poses record (the step is what the renderer uses).
    pub fps: f64,
    /// Stop and go: after every `stop_every` moving steps the camera stands still for
    /// `stop_frames` frames (0 = it never stops).
    pub stop_every: usize,
    /// Frames of each stop.
    pub stop_frames: usize,
    /// Sway of the camera's position, metres: within +-this on each axis.
    pub jitter_m: f64,
    /// Sway of the camera's yaw, degrees: within +-this.
    pub jitter_yaw_deg: f64,
    /// Highest frequency of the sway, Hz (each axis sums three sways drawn in
    /// 0.2..=this): between two frames the camera moves by at most
    /// `2 pi jitter_hz jitter / fps`.
    pub jitter_hz: f64,
    /// Distance from the path to the front of the row, metres, drawn per sequence.
    pub distance_m: (f64, f64),
    /// Least visible pixels of a fruit in a frame for a row in `gt.txt`.
    pub min_visible_px: usize,
    /// Walk the row and come back the same way (the camera still facing the row): every
    /// fruit leaves the view and comes back into it.
    pub back: bool,
}

impl Default for SequenceOptions {
    fn default() -> Self {
        Self {
            frames: 60,
            size: (1280, 720),
            step_m: 0.25,
            fps: 4.0,
            stop_every: 0,
            stop_frames: 4,
            jitter_m: 0.02,
            jitter_yaw_deg: 1.0,
            jitter_hz: 1.0,
            distance_m: (1.5, 2.5),
            min_visible_px: 30,
            back: false,
        }
    }
}

impl SequenceOptions {
    /// Checks every setting against its bounds, naming the field.
    pub fn validate(&self) -> Result<(), BoundsError> {
        in_range("frames", self.frames as u64, 1, MAX_SEQUENCE_FRAMES)?;
        in_range("size.width", self.size.0 as u64, 16, super::MAX_V2_SIDE)?;
        in_range("size.height", self.size.1 as u64, 16, super::MAX_V2_SIDE)?;
        float_in("step_m", self.step_m, 0.0, 5.0)?;
        float_in("fps", self.fps, 0.01, 1000.0)?;
        in_range("stop_every", self.stop_every as u64, 0, MAX_SEQUENCE_FRAMES)?;
        in_range(
            "stop_frames",
            self.stop_frames as u64,
            0,
            MAX_SEQUENCE_FRAMES,
        )?;
        float_in("jitter_m", self.jitter_m, 0.0, 0.5)?;
        float_in("jitter_yaw_deg", self.jitter_yaw_deg, 0.0, 20.0)?;
        float_in("jitter_hz", self.jitter_hz, 0.2, 50.0)?;
        float_in("distance_m", self.distance_m.0, 0.3, 20.0)?;
        float_in("distance_m", self.distance_m.1, 0.3, 20.0)?;
        rule(
            "distance_m",
            self.distance_m.0 <= self.distance_m.1,
            format!(
                "min {} must not exceed max {}",
                self.distance_m.0, self.distance_m.1
            ),
        )?;
        in_range("min_visible_px", self.min_visible_px as u64, 1, 1 << 24)?;
        Ok(())
    }

    /// Where the camera is along the row at frame `k` (from 0), metres from the start: the
    /// distance travelled, or with `back` out for the first half of the frames and back for
    /// the rest.
    pub fn along(&self, k: usize) -> f64 {
        let turn = self.frames / 2;
        if self.back && k > turn {
            self.travelled((2 * turn).saturating_sub(k))
        } else {
            self.travelled(k)
        }
    }

    /// The farthest the camera gets along the row, metres.
    pub fn reach(&self) -> f64 {
        (0..self.frames).map(|k| self.along(k)).fold(0.0, f64::max)
    }

    /// Metres moved before frame `k` (from 0): a step before every frame but those of a stop.
    pub fn travelled(&self, k: usize) -> f64 {
        let moves = if self.stop_every == 0 {
            k
        } else {
            let cycle = self.stop_every + self.stop_frames;
            let (full, rest) = (k / cycle, k % cycle);
            full * self.stop_every + rest.min(self.stop_every)
        };
        moves as f64 * self.step_m
    }
}

/// The camera of one frame: camera-to-world rotation (row-major) and translation, metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FramePose {
    /// The frame, from 1.
    pub frame: usize,
    /// Its image, relative to the sequence folder.
    pub image: String,
    /// Its depth map (16-bit PNG, mm, 0 = sky).
    pub depth: String,
    /// `R` of `p_world = R * p_cam + t`, row-major; its columns are the camera's x (right),
    /// y (down) and z (forward) axes in the world.
    pub rotation: [[f64; 3]; 3],
    /// `t`: the camera's centre in the world, metres.
    pub translation: [f64; 3],
    /// Pinhole intrinsics of the frame (the same in every frame).
    pub intrinsics: Intrinsics,
}

/// `poses.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequencePoses {
    /// The pose convention, in words.
    pub convention: String,
    /// Frames per second the sequence stands for.
    pub fps: f64,
    /// Metres per moving frame.
    pub step_m: f64,
    /// The intrinsics of every frame.
    pub intrinsics: Intrinsics,
    /// One pose per frame, in frame order.
    pub frames: Vec<FramePose>,
}

/// One row of `gt/gt.txt`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GtRow {
    /// The frame, from 1.
    pub frame: usize,
    /// The fruit's id (from 1), the same in every frame.
    pub id: usize,
    /// Box of the visible pixels `[x1, y1, x2, y2]`, pixel edges.
    pub bbox: [f32; 4],
    /// Visible fraction in 0..=1.
    pub visibility: f64,
}

impl GtRow {
    /// The MOT Challenge line `frame,id,x,y,w,h,1,1,visibility` (no newline).
    pub fn mot_line(&self) -> String {
        let [x1, y1, x2, y2] = self.bbox.map(|v| v as i64);
        format!(
            "{},{},{x1},{y1},{},{},1,1,{:.4}",
            self.frame,
            self.id,
            x2 - x1,
            y2 - y1,
            self.visibility
        )
    }
}

/// What a sequence holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SequenceSummary {
    /// Frames written.
    pub frames: usize,
    /// Fruit placed on the trees the path sees (the rows of fruits.csv).
    pub fruits: usize,
    /// Distinct ids in gt.txt.
    pub ids: usize,
    /// Rows of gt.txt.
    pub boxes: usize,
    /// Metres from the first camera position to the last (jitter aside).
    pub path_m: f64,
    /// Mean distance from the path to the front of the row's crowns, metres.
    pub distance_m: f64,
}

impl SequenceSummary {
    /// Mean fruit visible per frame.
    pub fn mean_per_frame(&self) -> f64 {
        self.boxes as f64 / self.frames.max(1) as f64
    }

    /// Mean frames an id is in gt.txt.
    pub fn mean_track_length(&self) -> f64 {
        self.boxes as f64 / self.ids.max(1) as f64
    }
}

/// A sequence's fixed world: the layout, the trees any frame sees and their fruit.
struct SeqScene {
    lay: Layout,
    cfg: SceneV2Config,
    /// Indices of the trees on screen in some frame, ascending.
    trees: Vec<usize>,
    /// Every fruit: those hanging (ids 1..=hanging) first, then the windfalls.
    placed: Vec<FruitPlaced>,
    hanging: usize,
    light_seed: u64,
}

/// The cameras of the path, one per frame, and the mean distance to the row's front.
fn path(seq: &SequenceOptions, v2: &SynthV2Options) -> (Layout, SceneV2Config, Vec<Camera>, f64) {
    let mut cfg = v2.scene.clone();
    // A ground view in front of the row, at the sequence's distance.
    cfg.drone_probability = 0.0;
    cfg.alley_probability = 0.0;
    cfg.distance_m = seq.distance_m;
    let sensor = [seq.size.0, seq.size.1];
    let mut lay = layout(&cfg, sensor, &mut rng_for(v2.seed, &[SCENE]));
    let base = lay.camera;
    let mut rng = rng_for(v2.seed, &[PATH]);
    let pitch = range(&mut rng, (-0.08, 0.12));
    let total = seq.reach();
    let x0 = -total as f32 / 2.0;
    let (j, jy) = (seq.jitter_m as f32, seq.jitter_yaw_deg.to_radians() as f32);
    let sway: [Sway; 4] = std::array::from_fn(|_| Sway::new(&mut rng, seq.jitter_hz));
    let cams: Vec<Camera> = (0..seq.frames)
        .map(|k| {
            let t = k as f64 / seq.fps;
            let x = x0 + seq.along(k) as f32;
            let pos = [
                x + j * sway[0].at(t),
                base.pos[1] + j * sway[1].at(t),
                j * sway[2].at(t),
            ];
            Camera::new(pos, jy * sway[3].at(t), pitch, base.f, sensor)
        })
        .collect();
    lay.camera = cams[0];
    // The first row: the trees nearest the path; its front from the trees along the path.
    let near = lay
        .trees
        .iter()
        .map(|t| t.center[2])
        .fold(f32::INFINITY, f32::min);
    let front: Vec<f32> = lay
        .trees
        .iter()
        .filter(|t| t.center[2] < near + 1.0 && (t.center[0] - x0).abs() <= total as f32 + 4.0)
        .map(|t| t.center[2] - t.radii[2])
        .collect();
    let dist = front.iter().sum::<f32>() as f64 / front.len().max(1) as f64;
    (lay, cfg, cams, dist)
}

/// True when some of tree `t` can be in `cam`'s frame: on screen by v2's culling (which
/// keeps every tree crossing the near plane, however far to the side) and its crown's span
/// along the row within the frame's width at the back of the crown (a margin kept).
fn tree_seen(t: &Tree, cam: &Camera) -> bool {
    let half = (cam.window[2] as f32 / 2.0 + 2.0) / cam.f;
    let reach = half * (t.center[2] + t.radii[2] * 1.5 - cam.pos[2]).max(0.0);
    tree_on_screen(t, cam).is_some() && (t.center[0] - cam.pos[0]).abs() < reach + t.radii[0] * 1.5
}

/// Places the fruit of every tree a frame sees, each tree's from a camera on the path in
/// front of it (so the fruit hang on the side the path passes).
fn scene(lay: Layout, cfg: SceneV2Config, cams: &[Camera]) -> SeqScene {
    let trees: Vec<usize> = (0..lay.trees.len())
        .filter(|&i| cams.iter().any(|c| tree_seen(&lay.trees[i], c)))
        .collect();
    let base = cams[0];
    let mut placed = Vec::new();
    for &i in &trees {
        let t = &lay.trees[i];
        let at = [t.center[0], base.pos[1], 0.0];
        let anchor = Camera::new(at, 0.0, 0.0, base.f, base.sensor);
        place_fruit(&mut placed, t, i, &anchor, &cfg);
    }
    let hanging = placed.len();
    for &i in &trees {
        place_fallen(&mut placed, &lay.trees[i], i, &cfg);
    }
    let light_seed = derive_seed(lay.seed, &[0x5F1]);
    SeqScene {
        lay,
        cfg,
        trees,
        placed,
        hanging,
        light_seed,
    }
}

/// One rendered frame: the image, depth (camera z, metres) and its gt rows.
struct Rendered {
    rgb: image::RgbImage,
    depth: Vec<f32>,
    rows: Vec<GtRow>,
}

/// Renders frame `k` (from 0) as v2's renderer does (background, trees in view, fruit,
/// camera effects) with the sequence's fixed fruit; its truth from the id buffer.
fn render_frame(s: &SeqScene, cam: &Camera, fx: &Effects, k: usize, min_px: usize) -> Rendered {
    let (w, h) = cam.size();
    let mut fr = Frame::new(w, h);
    let lay = &s.lay;
    draw_background(&mut fr, cam, lay);
    for &i in &s.trees {
        let t = &lay.trees[i];
        if tree_on_screen(t, cam).is_some() {
            draw_tree(&mut fr, cam, t, i, &lay.sun, &s.cfg, s.light_seed);
        }
    }
    let totals: Vec<Footprint> = s
        .placed
        .iter()
        .enumerate()
        .map(|(id, p)| {
            let t = &lay.trees[p.tree];
            draw_fruit(&mut fr, cam, p, t, &lay.sun, s.light_seed, id as i32)
        })
        .collect();
    let (vis, boxes) = visible_pixels(&fr.id, w, s.placed.len());
    let rows = (0..s.hanging)
        .filter(|&i| vis[i] >= min_px && totals[i].total > 0)
        .map(|i| GtRow {
            frame: k + 1,
            id: i + 1,
            bbox: boxes[i],
            visibility: ((vis[i] as f64 / totals[i].total as f64).min(1.0) * 1e4).round() / 1e4,
        })
        .collect();
    let mut fx = fx.clone();
    fx.seed = derive_seed(fx.seed, &[k as u64]);
    if fx.glare > 0.0 {
        glare(&mut fr, cam, lay, fx.glare);
    }
    let rgb = develop(&fr, &fx, cam.sensor, [0, 0]);
    Rendered {
        rgb,
        depth: fr.z,
        rows,
    }
}

/// A v2-frame point (X along the row, Y up, Z towards the row) in the sequence's world
/// frame (Z turned round: right-handed with the camera frame).
fn world(p: [f32; 3]) -> [f64; 3] {
    [p[0] as f64, p[1] as f64, -p[2] as f64]
}

/// The pose of `cam` in the sequence's world frame.
fn pose(cam: &Camera, frame: usize, intrinsics: &Intrinsics) -> FramePose {
    let axes =
        [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]].map(|a| world(cam.dir_to_world(a)));
    let mut rotation = [[0.0; 3]; 3];
    for (r, row) in rotation.iter_mut().enumerate() {
        for (c, v) in row.iter_mut().enumerate() {
            *v = (axes[c][r] * 1e9).round() / 1e9;
        }
    }
    FramePose {
        frame,
        image: format!("images/{frame:06}.jpg"),
        depth: format!("depth/{frame:06}.png"),
        rotation,
        translation: world(cam.pos).map(|v| (v * 1e9).round() / 1e9),
        intrinsics: *intrinsics,
    }
}

/// Writes a depth map as v2's `--depth` does: 16-bit PNG, mm, 0 = sky, 65535 = 65.5 m or
/// farther.
fn write_depth(path: &Path, depth: &[f32], w: u32, h: u32) -> Result<(), SynthError> {
    let mm: Vec<u16> = depth
        .iter()
        .map(|&z| {
            if z.is_finite() {
                (z * 1000.0).round().clamp(1.0, 65535.0) as u16
            } else {
                0
            }
        })
        .collect();
    let d: ImageBuffer<Luma<u16>, Vec<u16>> =
        ImageBuffer::from_raw(w, h, mm).ok_or_else(|| SynthError::DepthSize {
            path: path.to_path_buf(),
            size: [w as usize, h as usize],
        })?;
    d.save(path).map_err(|source| SynthError::Depth {
        path: path.to_path_buf(),
        source,
    })
}

fn write_text(path: &Path, text: &str) -> Result<(), SynthError> {
    std::fs::write(path, text).map_err(SynthError::write(path.to_path_buf()))
}

/// Writes the row sequence of `seq` under `out` (see the module docs), its scene, sun,
/// fruit and camera effects drawn from `v2`'s scene and camera settings and seed (`v2`'s
/// counts and sizes are not used). Frames render in parallel; the output depends only on
/// the options.
pub fn generate_sequence(
    out: &Path,
    seq: &SequenceOptions,
    v2: &SynthV2Options,
) -> Result<SequenceSummary, SynthError> {
    let settings = |source| SynthError::Settings {
        what: "sequence settings",
        source,
    };
    seq.validate().map_err(settings)?;
    let mut check = v2.clone();
    (check.panoramas, check.crops, check.panorama_sizes) = (1, 0, vec![seq.size]);
    check.validate().map_err(|source| SynthError::Settings {
        what: "synth v2 settings",
        source,
    })?;
    for d in ["images", "depth", "gt"] {
        std::fs::create_dir_all(out.join(d)).map_err(SynthError::create_dir(out.join(d)))?;
    }
    let (lay, cfg, cams, distance_m) = path(seq, v2);
    let s = scene(lay, cfg, &cams);
    let fx = Effects::draw(
        &v2.camera,
        derive_seed(v2.seed, &[EFFECTS]),
        distance_m as f32,
    );
    let (w, h) = seq.size;
    let intrinsics = Intrinsics {
        width: w,
        height: h,
        fx: s.lay.camera.f as f64,
        fy: s.lay.camera.f as f64,
        cx: s.lay.camera.cx as f64,
        cy: s.lay.camera.cy as f64,
        depth_scale: 0.001,
    };
    let rows: Vec<Vec<GtRow>> = cams
        .par_iter()
        .enumerate()
        .map(|(k, cam)| {
            let r = render_frame(&s, cam, &fx, k, seq.min_visible_px);
            let name = format!("{:06}", k + 1);
            save_rgb(
                &r.rgb,
                &out.join(format!("images/{name}.jpg")),
                v2.jpeg_quality,
            )?;
            write_depth(&out.join(format!("depth/{name}.png")), &r.depth, w, h)?;
            Ok(r.rows)
        })
        .collect::<Result<_, SynthError>>()?;
    let rows: Vec<GtRow> = rows.into_iter().flatten().collect();
    let poses = SequencePoses {
        convention: "p_world = R * p_cam + t (R row-major, t metres). Camera frame: x right, \
                     y down, z forward (depth is z). World frame: X along the row in the \
                     direction of travel, Y up (ground at 0), Z across the row from the row \
                     towards the camera's path (right-handed)."
            .to_string(),
        fps: seq.fps,
        step_m: seq.step_m,
        intrinsics,
        frames: cams
            .iter()
            .enumerate()
            .map(|(k, c)| pose(c, k + 1, &intrinsics))
            .collect(),
    };
    write_text(
        &out.join("poses.json"),
        &serde_json::to_string_pretty(&poses)?,
    )?;
    let gt: String = rows.iter().map(|r| r.mot_line() + "\n").collect();
    write_text(&out.join("gt/gt.txt"), &gt)?;
    let mut frames_of = vec![0usize; s.hanging];
    for r in &rows {
        frames_of[r.id - 1] += 1;
    }
    let mut csv = String::from("id,x,y,z,radius,frames\n");
    for (i, p) in s.placed[..s.hanging].iter().enumerate() {
        let [x, y, z] = world(p.center);
        csv += &format!(
            "{},{x:.4},{y:.4},{z:.4},{:.4},{}\n",
            i + 1,
            p.radius,
            frames_of[i]
        );
    }
    write_text(&out.join("gt/fruits.csv"), &csv)?;
    let summary = SequenceSummary {
        frames: seq.frames,
        fruits: s.hanging,
        ids: frames_of.iter().filter(|&&n| n > 0).count(),
        boxes: rows.len(),
        path_m: seq.reach(),
        distance_m: (distance_m * 1000.0).round() / 1000.0,
    };
    write_text(&out.join("README.txt"), &readme(seq, v2, &summary))?;
    Ok(summary)
}

/// `README.txt`: what the sequence is and how its files read.
fn readme(seq: &SequenceOptions, v2: &SynthV2Options, s: &SequenceSummary) -> String {
    let stops = if seq.stop_every == 0 {
        "none (constant speed)".to_string()
    } else {
        format!(
            "after every {} moving frames, {} frames standing still",
            seq.stop_every, seq.stop_frames
        )
    };
    format!(
        "Synthetic citrus row sequence (citrus-data, orchard {gen}, `dataset synth --generator \
         {gen} --sequence row`).\n\
         seed: {seed}\nframes: {frames} ({w}x{h})\n\
         speed: {step} m per moving frame at {fps} frames/s = {mps:.2} m/s\nstops: {stops}\n\
         route: {way}\n\
         sway: within +-{jm} m in position, +-{jy} deg in yaw, smooth, up to {jhz} Hz\n\
         path: {path:.2} m along the row, {dist:.2} m from the front of the crowns\n\
         fruit: {fruits} on the trees in view, {ids} of them in gt.txt, {boxes} boxes \
         ({per:.1} per frame, {len:.1} frames per id)\n\n\
         images/NNNNNN.jpg, depth/NNNNNN.png (16-bit, mm, 0 = sky): frames from 1.\n\
         gt/gt.txt: frame,id,x,y,w,h,1,1,visibility (MOT Challenge; box of the visible pixels, \
         top-left and size in pixels; visibility = visible pixels / pixels of the unoccluded \
         fruit; a fruit with fewer than {minpx} visible pixels is left out of that frame).\n\
         gt/fruits.csv: id,x,y,z,radius,frames (world metres; frames = its rows in gt.txt).\n\
         poses.json: per frame R, t with p_world = R * p_cam + t; camera x right, y down, \
         z forward; world X along the row (direction of travel), Y up, Z from the row towards \
         the path (right-handed); intrinsics fx fy cx cy in pixels.\n",
        gen = v2.generation(),
        seed = v2.seed,
        frames = s.frames,
        w = seq.size.0,
        h = seq.size.1,
        step = seq.step_m,
        fps = seq.fps,
        mps = seq.step_m * seq.fps,
        way = if seq.back {
            "along the row and back the same way (turning after half the frames)"
        } else {
            "along the row, one way"
        },
        jm = seq.jitter_m,
        jy = seq.jitter_yaw_deg,
        jhz = seq.jitter_hz,
        path = s.path_m,
        dist = s.distance_m,
        fruits = s.fruits,
        ids = s.ids,
        boxes = s.boxes,
        per = s.mean_per_frame(),
        len = s.mean_track_length(),
        minpx = seq.min_visible_px,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stops_hold_the_camera_still() {
        let mut o = SequenceOptions {
            stop_every: 3,
            stop_frames: 2,
            step_m: 1.0,
            ..Default::default()
        };
        let t: Vec<f64> = (0..9).map(|k| o.travelled(k)).collect();
        assert_eq!(t, [0.0, 1.0, 2.0, 3.0, 3.0, 3.0, 4.0, 5.0, 6.0]);
        o.stop_every = 0;
        assert_eq!(o.travelled(7), 7.0);
        let b = SequenceOptions {
            frames: 8,
            step_m: 1.0,
            back: true,
            ..SequenceOptions::default()
        };
        let a: Vec<f64> = (0..8).map(|k| b.along(k)).collect();
        assert_eq!(a, [0.0, 1.0, 2.0, 3.0, 4.0, 3.0, 2.0, 1.0]);
        assert_eq!(b.reach(), 4.0);
        o.frames = 0;
        assert!(o.validate().unwrap_err().to_string().starts_with("frames"));
    }

    #[test]
    fn poses_are_rotations_and_map_camera_points_to_the_world() {
        let cam = Camera::new([0.5, 1.4, 0.1], 0.05, 0.1, 700.0, [320, 240]);
        let i = Intrinsics {
            width: 320,
            height: 240,
            fx: 700.0,
            fy: 700.0,
            cx: 160.0,
            cy: 120.0,
            depth_scale: 0.001,
        };
        let p = pose(&cam, 1, &i);
        let r = p.rotation;
        let det = r[0][0] * (r[1][1] * r[2][2] - r[1][2] * r[2][1])
            - r[0][1] * (r[1][0] * r[2][2] - r[1][2] * r[2][0])
            + r[0][2] * (r[1][0] * r[2][1] - r[1][1] * r[2][0]);
        assert!((det - 1.0).abs() < 1e-6, "det {det}");
        let q = [0.3f32, 1.1, 2.5];
        let c = cam.to_cam(q);
        let back: Vec<f64> = (0..3)
            .map(|a| (0..3).map(|b| r[a][b] * c[b] as f64).sum::<f64>() + p.translation[a])
            .collect();
        let want = world(q);
        for a in 0..3 {
            assert!((back[a] - want[a]).abs() < 1e-5, "{back:?} vs {want:?}");
        }
    }
}
