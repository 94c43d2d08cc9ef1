//! Writes a v2 dataset: panoramas and crops rendered in parallel, each from its own seed
//! (so the bytes depend only on the options), with labels, truth, optional depth, the list
//! files and `data.yaml` the way v1's writer lays them out.

use super::canopy::tree_on_screen;
use super::fruit::{FruitPlaced, place_fruit};
use super::render::{FruitTruthV2, View};
use super::scene::{Camera, Layout, ViewKind};
use super::{BoxExtent, SynthV2Options, render, scene_layout};
use crate::config::write_data_yaml;
use crate::imageio::save_rgb;
use crate::label::{Label, format_labels};
use crate::rng::{derive_seed, rng_for};
use crate::synth::SynthError;
use citrus_core::camera::Intrinsics;
use image::{ImageBuffer, Luma};
use rand::Rng;
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Seed streams of panoramas and crop scenes.
const PANO: u64 = 0x9A40;
const CROP: u64 = 0xC209;

/// Per-image truth file (`truth/NAME.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TruthV2 {
    /// The image, relative to the dataset folder.
    pub image: String,
    /// The depth map (16-bit PNG, mm, 0 = sky), when written.
    pub depth: Option<String>,
    /// Seed of the scene ([`scene_layout`]) the image shows.
    pub scene_seed: u64,
    /// Ground, alley or drone view.
    pub view: ViewKind,
    /// Whole sensor of the scene's camera, pixels.
    pub sensor: [u32; 2],
    /// The window of the sensor this image is: left, top, width, height.
    pub window: [u32; 4],
    /// Pinhole intrinsics of this image (principal point moved by the window).
    pub intrinsics: Intrinsics,
    /// Direction towards the sun, camera frame.
    pub sun_dir: [f32; 3],
    /// Every fruit reaching the image, labelled or not.
    pub fruits: Vec<FruitTruthV2>,
}

/// What was written.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SynthV2Summary {
    /// The data.yaml written (train/val/test: the crops, or the panoramas without crops).
    pub yaml: PathBuf,
    /// `panoramas.yaml` (split `test` = every panorama), when panoramas were written.
    pub panorama_yaml: Option<PathBuf>,
    /// Panoramas written.
    pub panoramas: usize,
    /// Crops written.
    pub crops: usize,
    /// Images in train.txt, val.txt, test.txt.
    pub train: usize,
    /// Images in val.txt.
    pub val: usize,
    /// Images in test.txt.
    pub test: usize,
    /// Fruit reaching the images (a fruit in two crops counts twice).
    pub fruits: usize,
    /// Of those, labelled.
    pub labelled: usize,
}

/// Where the camera focused: the front of the nearest crown in view, metres.
pub(super) fn focus_distance(lay: &Layout) -> f32 {
    let cam = &lay.camera;
    lay.trees
        .iter()
        .filter(|t| tree_on_screen(t, cam).is_some())
        .map(|t| cam.to_cam(t.center)[2] - t.radii[2])
        .fold(f32::INFINITY, f32::min)
        .clamp(0.4, 30.0)
}

/// Windows of `crop`-pixel squares for `k` crops of a scene: most around a fruit of the
/// sensor (so crops show fruit like tiles of a tree photo do), some anywhere.
fn crop_windows(lay: &Layout, opts: &SynthV2Options, seed: u64, k: usize) -> Vec<[u32; 4]> {
    let cam = &lay.camera;
    let mut placed: Vec<FruitPlaced> = Vec::new();
    for (i, t) in lay.trees.iter().enumerate() {
        if tree_on_screen(t, cam).is_some() {
            place_fruit(&mut placed, t, i, cam, &opts.scene);
        }
    }
    let [sw, sh] = cam.sensor;
    // Screen position and radius (px) of every fruit on the sensor.
    let targets: Vec<[f32; 3]> = placed
        .iter()
        .filter_map(|p| {
            let c = cam.to_cam(p.center);
            let uv = cam.project_cam(c)?;
            Some([uv[0], uv[1], cam.f * p.radius / c[2]])
        })
        .filter(|t| t[0] >= 0.0 && t[1] >= 0.0 && t[0] < sw as f32 && t[1] < sh as f32)
        .collect();
    let c = opts.crop_size;
    let mut rng = rng_for(seed, &[0xC0]);
    (0..k)
        .map(|_| {
            let (x, y) = if !targets.is_empty() && rng.random::<f64>() < 0.85 {
                // Best of three by size on screen: near fruit are favoured (the real photos
                // are close views), far rows still appear.
                let t = (0..3)
                    .map(|_| targets[rng.random_range(0..targets.len())])
                    .max_by(|a, b| a[2].total_cmp(&b[2]))
                    .expect("three candidates");
                let j = c as f32 * 0.35;
                (
                    t[0] + rng.random_range(-j..=j) - c as f32 / 2.0,
                    t[1] + rng.random_range(-j..=j) - c as f32 / 2.0,
                )
            } else {
                (
                    rng.random_range(0.0..=(sw - c) as f32),
                    rng.random_range(0.0..=(sh - c) as f32),
                )
            };
            [
                x.clamp(0.0, (sw - c) as f32) as u32,
                y.clamp(0.0, (sh - c) as f32) as u32,
                c,
                c,
            ]
        })
        .collect()
}

/// YOLO labels of a view's labelled fruit, boxes covering `extent`.
pub fn view_labels(v: &View, extent: BoxExtent) -> Vec<Label> {
    let (w, h) = (v.rgb.width() as f32, v.rgb.height() as f32);
    v.fruits
        .iter()
        .filter(|f| f.labelled)
        .filter_map(|f| match extent {
            BoxExtent::Visible => f.bbox,
            BoxExtent::Whole => f.whole_bbox,
        })
        .map(|b| Label::from_xyxy(0, [b[0] / w, b[1] / h, b[2] / w, b[3] / h]))
        .collect()
}

/// Writes one image with its label, truth and depth files; returns (fruit, labelled).
fn write_image(
    out: &Path,
    name: &str,
    opts: &SynthV2Options,
    lay: &Layout,
    cam: &Camera,
    scene_seed: u64,
    view: &View,
) -> Result<(usize, usize), SynthError> {
    let img = format!("images/{name}.jpg");
    save_rgb(&view.rgb, &out.join(&img), opts.jpeg_quality)?;
    let labels = view_labels(view, opts.labels.extent);
    let lp = out.join(format!("labels/{name}.txt"));
    std::fs::write(&lp, format_labels(&labels)).map_err(SynthError::write(lp.clone()))?;
    let depth = if opts.write_depth {
        let rel = format!("depth/{name}.png");
        let mm: Vec<u16> = view
            .depth
            .iter()
            .map(|&z| {
                if z.is_finite() {
                    (z * 1000.0).round().clamp(1.0, 65535.0) as u16
                } else {
                    0
                }
            })
            .collect();
        let (w, h) = cam.size();
        let path = out.join(&rel);
        let d: ImageBuffer<Luma<u16>, Vec<u16>> = ImageBuffer::from_raw(w as u32, h as u32, mm)
            .ok_or_else(|| SynthError::DepthSize {
                path: path.clone(),
                size: [w, h],
            })?;
        d.save(&path)
            .map_err(|source| SynthError::Depth { path, source })?;
        Some(rel)
    } else {
        None
    };
    let [x0, y0, w, h] = cam.window;
    let truth = TruthV2 {
        image: img,
        depth,
        scene_seed,
        view: lay.view,
        sensor: cam.sensor,
        window: cam.window,
        intrinsics: Intrinsics {
            width: w,
            height: h,
            fx: cam.f as f64,
            fy: cam.f as f64,
            cx: cam.cx as f64 - x0 as f64,
            cy: cam.cy as f64 - y0 as f64,
            depth_scale: 0.001,
        },
        sun_dir: cam.dir_to_cam(lay.sun.dir),
        fruits: view.fruits.clone(),
    };
    let tp = out.join(format!("truth/{name}.json"));
    std::fs::write(&tp, serde_json::to_string_pretty(&truth)?)
        .map_err(SynthError::write(tp.clone()))?;
    Ok((view.fruits.len(), labels.len()))
}

/// One unit of parallel work.
enum Job {
    Panorama(usize),
    Crops(usize),
}

/// What a job wrote: its image names (relative to the dataset), fruit and labelled fruit.
type Written = (Vec<String>, usize, usize);

/// Writes the dataset of `opts` under `out` (see the module docs for the layout). Scenes
/// render in parallel, each from a seed of its own, so the output depends only on `opts`.
pub fn generate(out: &Path, opts: &SynthV2Options) -> Result<SynthV2Summary, SynthError> {
    opts.validate().map_err(|source| SynthError::Settings {
        what: "synth v2 settings",
        source,
    })?;
    create_dirs(out, opts)?;
    let k = opts.crops_per_scene;
    let crop_scenes = opts.crops.div_ceil(k);
    let jobs: Vec<Job> = (0..opts.panoramas)
        .map(Job::Panorama)
        .chain((0..crop_scenes).map(Job::Crops))
        .collect();
    let done: Vec<Written> = jobs
        .par_iter()
        .map(|job| run_job(out, opts, job))
        .collect::<Result<_, SynthError>>()?;
    let (panos, crops) = done.split_at(opts.panoramas);
    // Splits by scene, so crops of one scene never straddle train and val.
    let units = if crops.is_empty() { panos } else { crops };
    let counts = write_split_lists(out, opts, units)?;
    let names = ["orange".to_string()];
    let what = format!(
        "{} panoramas, {} crops of {2}x{2}, seed {3}",
        opts.panoramas, opts.crops, opts.crop_size, opts.seed
    );
    let yaml = out.join("data.yaml");
    write_data_yaml(
        &yaml,
        &[
            ("train", "train.txt"),
            ("val", "val.txt"),
            ("test", "test.txt"),
        ],
        &names,
        &format!(
            "Synthetic citrus orchard {} (citrus-data synth --generator {0}): {what}.\nSplits hold {}; 3D fruit truth (camera frame, mm) in truth/.",
            opts.generation(),
            if crops.is_empty() {
                "the panoramas"
            } else {
                "the crops, by scene"
            }
        ),
    )?;
    let panorama_yaml = if panos.is_empty() {
        None
    } else {
        Some(write_panorama_yaml(out, panos, &names, &what)?)
    };
    Ok(SynthV2Summary {
        yaml,
        panorama_yaml,
        panoramas: opts.panoramas,
        crops: opts.crops,
        train: counts[0],
        val: counts[1],
        test: counts[2],
        fruits: done.iter().map(|d| d.1).sum(),
        labelled: done.iter().map(|d| d.2).sum(),
    })
}

/// The folders of the dataset: images, labels, truth and (when written) depth.
fn create_dirs(out: &Path, opts: &SynthV2Options) -> Result<(), SynthError> {
    let mut dirs = vec!["images", "labels", "truth"];
    if opts.write_depth {
        dirs.push("depth");
    }
    for d in dirs {
        std::fs::create_dir_all(out.join(d)).map_err(SynthError::create_dir(out.join(d)))?;
    }
    Ok(())
}

/// Renders and writes one job: panorama `i` of the whole sensor, or the crops of crop
/// scene `s` (each crop a window of the scene's sensor, with a seed of its own).
fn run_job(out: &Path, opts: &SynthV2Options, job: &Job) -> Result<Written, SynthError> {
    let (mut names, mut nf, mut nl) = (Vec::new(), 0, 0);
    match *job {
        Job::Panorama(i) => {
            let seed = derive_seed(opts.seed, &[PANO, i as u64]);
            let lay = scene_layout(opts, seed);
            let view = render(opts, &lay, &lay.camera, seed);
            let name = format!("pano_{i:06}");
            let (f, l) = write_image(out, &name, opts, &lay, &lay.camera, seed, &view)?;
            names.push(format!("images/{name}.jpg"));
            (nf, nl) = (f, l);
        }
        Job::Crops(s) => {
            let k = opts.crops_per_scene;
            let seed = derive_seed(opts.seed, &[CROP, s as u64]);
            let lay = scene_layout(opts, seed);
            let n = k.min(opts.crops - s * k);
            for (j, win) in crop_windows(&lay, opts, seed, n).into_iter().enumerate() {
                let cam = lay.camera.with_window(win);
                let view = render(opts, &lay, &cam, derive_seed(seed, &[j as u64]));
                let name = format!("crop_{:06}", s * k + j);
                let (f, l) = write_image(out, &name, opts, &lay, &cam, seed, &view)?;
                names.push(format!("images/{name}.jpg"));
                nf += f;
                nl += l;
            }
        }
    }
    Ok((names, nf, nl))
}

/// Splits `units` (whole scenes) into train, val and test by the options' fractions and
/// writes `train.txt`, `val.txt`, `test.txt`; returns the images in each.
fn write_split_lists(
    out: &Path,
    opts: &SynthV2Options,
    units: &[Written],
) -> Result<[usize; 3], SynthError> {
    let n = units.len();
    let n_val = (n as f64 * opts.val_fraction).round() as usize;
    let n_test = ((n as f64 * opts.test_fraction).round() as usize).min(n - n_val);
    let n_train = n - n_val - n_test;
    let list = |r: std::ops::Range<usize>| -> (String, usize) {
        let names: Vec<&String> = units[r].iter().flat_map(|u| u.0.iter()).collect();
        (
            names.iter().map(|s| format!("{s}\n")).collect(),
            names.len(),
        )
    };
    let mut counts = [0usize; 3];
    for (c, (file, r)) in [
        ("train.txt", 0..n_train),
        ("val.txt", n_train..n_train + n_val),
        ("test.txt", n_train + n_val..n),
    ]
    .into_iter()
    .enumerate()
    {
        let (text, len) = list(r);
        counts[c] = len;
        std::fs::write(out.join(file), text).map_err(SynthError::write(out.join(file)))?;
    }
    Ok(counts)
}

/// `panoramas.txt` (every panorama) and `panoramas.yaml` (its one split, `test`), for
/// tiled evaluation; returns the yaml's path.
fn write_panorama_yaml(
    out: &Path,
    panos: &[Written],
    names: &[String],
    what: &str,
) -> Result<PathBuf, SynthError> {
    let text: String = panos
        .iter()
        .flat_map(|u| u.0.iter())
        .map(|s| format!("{s}\n"))
        .collect();
    let list = out.join("panoramas.txt");
    std::fs::write(&list, text).map_err(SynthError::write(list.clone()))?;
    let p = out.join("panoramas.yaml");
    write_data_yaml(
        &p,
        &[("test", "panoramas.txt")],
        names,
        &format!(
            "The whole-sensor panoramas of the v2 synthetic orchard ({what}), for tiled evaluation."
        ),
    )?;
    Ok(p)
}
