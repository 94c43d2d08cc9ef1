//! `predict`: run trained weights on images and write one JSON per image (and, with
//! `--draw`, the image with its boxes).
//!
//!     predict --weights runs/x/weights/best.safetensors --source photos/ --draw
//!     predict --weights W --source big.jpg --tile 640 --overlap 0.2 --merge nmm --match ios
//!     predict --weights W --source photos/ --save-labels prelabels/ --format cvat
//!     predict --track --source seq/images --weights W --save-dir D [--min-hits 3]
//!     predict --track --source seq/images --poses seq/poses.json --weights W --save-dir D
//!
//! `--save-labels` writes the boxes as pre-labels an annotation tool imports (YOLO, COCO
//! with scores, Pascal VOC, labelme, CVAT for images 1.1; `citrus_data::prelabels`), so a
//! grower corrects boxes instead of drawing every fruit; `dataset convert` and `dataset
//! check` read them back with the same boxes.
//!
//! `--track` takes the images as the frames of one sequence (a folder in file-name order,
//! a list in its order), tracks the fruit through them (`citrus_track`'s ByteTrack,
//! `citrus_infer::track`) and writes, instead of one JSON per image, `D/tracks.txt` (MOT
//! Challenge rows `frame,id,x,y,w,h,score,-1,-1,-1`, pixels, top-left corner and size),
//! `D/count.json` (`tracks`, `counted`: tracks seen in `--min-hits` frames or more, `frames`,
//! `min_hits`, ...), `D/tracks.json` (each track's first and last frame, best box, ...) and
//! `D/detections.txt` (the tracker's input, MOT detections `frame,-1,x,y,w,h,score,...`, to
//! feed another tracker the same boxes); with `--draw` each frame with its tracks' ids. A frame that cannot be read stops it.
//! `--poses` (a sequence's `poses.json`: per frame the camera pose and its aligned depth map)
//! places every box in the world (median depth and the radius formula, as the robot does),
//! so the tracker pairs a fruit by where it is as well as by its box (its 3D term).
//!
//! Boxes are xyxy in the original image's pixels. An unreadable image is reported and
//! skipped (but with `--track`); the run fails only if no image could be processed.

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::{Context, Result, bail};
use clap::Parser;
use serde::Serialize;

use citrus_core::fs::{check_output, write_atomic};
use citrus_core::{Detection, cli};
use citrus_data::DataConfig;
use citrus_data::imageio::{open_rgb, save_rgb};
use citrus_data::prelabels::{
    LabelFormat, PreLabel, check_prelabels_dir, write_prelabels_with_inputs,
};
use citrus_infer::cli::TileArgs;
use citrus_infer::draw::draw_detections;
use citrus_infer::sources::image_paths;
use citrus_infer::track::world::SequenceWorld;
use citrus_infer::track::{FrameCallbackError, TrackedFrame, read_tracker_config, track_sequence};
use citrus_infer::{PredictConfig, Predictor, TileConfig, Timings, detect_tiled};
use citrus_track::TrackerConfig;

// Large freed blocks reused between forward passes (see `CachingAlloc::for_inference`).
#[global_allocator]
static ALLOC: citrus_model::alloc::CachingAlloc =
    citrus_model::alloc::CachingAlloc::for_inference();

#[derive(Parser, Debug)]
#[command(
    name = "predict",
    about = "Detect fruit in images with trained weights"
)]
struct Args {
    /// Weights (SafeTensors written by `train`, the model config inside).
    #[arg(long)]
    weights: PathBuf,
    /// An image, a folder of images, or a .txt list of image paths.
    #[arg(long)]
    source: PathBuf,
    /// Minimum score of a box.
    #[arg(long, default_value_t = 0.25)]
    conf: f32,
    /// NMS IoU threshold.
    #[arg(long, default_value_t = 0.45)]
    iou: f32,
    /// Model input side, a multiple of the model's stride (default: the size the weights were
    /// trained at, else 640).
    #[arg(long)]
    imgsz: Option<u32>,
    #[arg(long, default_value_t = 300)]
    max_det: usize,
    /// Test-time augmentation: also detect each image (each tile) mirrored left-right.
    #[arg(long)]
    augment: bool,
    /// Where the JSON (and drawn images) go.
    #[arg(long, default_value = "runs/predict")]
    save_dir: PathBuf,
    /// Also write each image with its boxes drawn (PNG for PNG sources, else JPEG).
    #[arg(long)]
    draw: bool,
    /// Class names, comma-separated (default: from the weights, else class0, class1, ...).
    #[arg(long, value_delimiter = ',', conflicts_with = "data")]
    names: Option<Vec<String>>,
    /// Take the class names from this data.yaml.
    #[arg(long)]
    data: Option<PathBuf>,
    /// Backend: flex (CPU), or ndarray/wgpu/cuda when compiled in.
    #[arg(long)]
    device: Option<String>,
    /// Arithmetic of the convolutions: fp32, or bf16 (operands rounded to bf16, f32
    /// accumulation; CPU only).
    #[arg(long, default_value = "fp32")]
    precision: citrus_model::precision::Precision,
    /// Also write the detections as pre-labels for an annotation tool into this folder
    /// (written once every image is done; the images' file stems must be distinct).
    #[arg(long)]
    save_labels: Option<PathBuf>,
    /// Format of `--save-labels`: yolo, coco, voc, labelme or cvat.
    #[arg(long, default_value = "yolo", requires = "save_labels")]
    format: LabelFormat,
    /// Track the fruit through the images as the frames of one sequence (a folder in
    /// file-name order): `tracks.txt` (MOT rows), `count.json` and `tracks.json` in
    /// `--save-dir` instead of one JSON per image.
    #[arg(long, conflicts_with = "save_labels")]
    track: bool,
    /// The tracker's settings: a TOML table of the `citrus_track::TrackerConfig` fields it
    /// changes (default ByteTrack's, ultralytics' bytetrack.yaml).
    #[arg(long, requires = "track")]
    track_config: Option<PathBuf>,
    /// A track counts as one fruit (`counted` in count.json) when seen in at least this
    /// many frames.
    #[arg(long, default_value_t = 3, requires = "track")]
    min_hits: u32,
    /// The sequence's camera poses and aligned depth (`poses.json` as `dataset synth
    /// --sequence row` writes it): each box gets its world position, used by the tracker's
    /// 3D term (`[three_d]` of `--track-config`).
    #[arg(long, requires = "track")]
    poses: Option<PathBuf>,
    #[command(flatten)]
    tiles: TileArgs,
}

#[derive(Serialize)]
struct BoxOut<'a> {
    bbox: [f32; 4],
    score: f32,
    class: usize,
    name: &'a str,
}

#[derive(Serialize)]
struct ImageOut<'a> {
    image: String,
    width: u32,
    height: u32,
    model: &'a str,
    weights: String,
    imgsz: u32,
    conf: f32,
    iou: f32,
    tiling: Option<TileConfig>,
    /// Tiles detected (1 without tiling).
    tiles: usize,
    /// Boxes before merging (tiling only).
    raw_boxes: Option<usize>,
    detections: Vec<BoxOut<'a>>,
    /// This image: model time split, and the whole of it (decode to JSON) as `total_ms`.
    timings_ms: Timings,
    total_ms: f64,
}

/// A file name for `path`'s outputs, unique within this run (list files may repeat stems).
fn unique_stem(path: &Path, used: &mut HashSet<String>) -> String {
    let stem = path
        .file_stem()
        .map_or("image".to_string(), |s| s.to_string_lossy().to_string());
    let mut name = stem.clone();
    let mut k = 2;
    while !used.insert(name.clone()) {
        name = format!("{stem}_{k}");
        k += 1;
    }
    name
}

/// The predictor the flags ask for, the tiling (`--tile`, or the checkpoint's with `auto`)
/// and the input side (`--imgsz`, else the side the weights were trained at, else 640).
fn load_predictor(args: &Args) -> Result<(Predictor, Option<TileConfig>, u32)> {
    let imgsz = args
        .imgsz
        .or_else(|| citrus_model::checkpoint::trained_imgsz(&args.weights))
        .unwrap_or(640);
    let tile = args.tiles.config(&args.weights).map_err(cli::usage)?;
    let device = citrus_model::device::device(args.device.as_deref())?;
    citrus_model::precision::set_for(args.precision, &device).map_err(cli::usage)?;
    let cfg = PredictConfig {
        imgsz,
        conf: args.conf,
        iou: args.iou,
        max_det: args.max_det,
        augment: args.augment,
    };
    let stride = citrus_model::checkpoint::read_config(&args.weights)?.max_stride() as u32;
    cfg.validate(stride).map_err(cli::usage)?;
    let mut p = Predictor::load(&args.weights, cfg, device)?;
    if let Some(names) = args.names.clone() {
        p = p.with_names(names)?;
    } else if let Some(yaml) = &args.data {
        let names = DataConfig::from_yaml(yaml)?.class_names;
        p = p
            .with_names(names)
            .with_context(|| yaml.display().to_string())?;
    }
    Ok((p, tile, imgsz))
}

/// With `--save-labels`, refuses before any work a source whose images share a file stem
/// (pre-label files are named by stem; a clash found after detecting would waste the run),
/// and labelme files in `--save-dir`, where they would replace the per-image JSON.
fn check_save_labels(args: &Args, paths: &[PathBuf]) -> Result<()> {
    let Some(dir) = &args.save_labels else {
        return Ok(());
    };
    let same = |a: &Path, b: &Path| match (a.canonicalize(), b.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => a == b,
    };
    if args.format == LabelFormat::Labelme && same(dir, &args.save_dir) {
        return Err(cli::usage(format!(
            "--save-labels {} --format labelme would write STEM.json over the detections \
             --save-dir writes there; give another folder",
            dir.display()
        )));
    }
    let mut seen = std::collections::HashMap::new();
    for p in paths {
        let stem = p.file_stem().map(|s| s.to_string_lossy().into_owned());
        if let Some(first) = seen.insert(stem, p) {
            return Err(cli::usage(format!(
                "--save-labels names label files by image stem, and {} and {} share one; \
                 rename one or predict them separately",
                first.display(),
                p.display()
            )));
        }
    }
    Ok(())
}

/// The drawing of image `path` in `--save-dir`: PNG stays PNG (lossless sources, e.g. the
/// synthetic orchard), the rest JPEG.
fn drawn_path(save_dir: &Path, path: &Path, stem: &str) -> PathBuf {
    let png = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("png"));
    save_dir.join(format!("{stem}.{}", if png { "png" } else { "jpg" }))
}

fn run(args: Args) -> Result<()> {
    // A bad tracker config is refused before the model is loaded.
    let track_cfg = match &args.track_config {
        Some(path) => Some(read_tracker_config(path).map_err(cli::usage)?),
        None => args.track.then(TrackerConfig::default),
    };
    let world = match &args.poses {
        Some(path) => Some(SequenceWorld::open(path).map_err(cli::usage)?),
        None => None,
    };
    let (mut p, tile, imgsz) = load_predictor(&args)?;
    let paths = image_paths(&args.source)?;
    if let Some(cfg) = track_cfg {
        return run_track(&args, &mut p, tile, &paths, cfg, world.as_ref());
    }
    check_save_labels(&args, &paths)?;
    // What the pre-labels read: never written over, and every file they would write checked
    // against the folder before the model runs (a refusal after detecting wastes the run).
    let inputs: Vec<&Path> = [Some(args.weights.as_path()), args.data.as_deref()]
        .into_iter()
        .flatten()
        .collect();
    if let Some(dir) = &args.save_labels {
        check_prelabels_dir(dir, args.format, &paths, p.names(), &inputs)?;
    }
    std::fs::create_dir_all(&args.save_dir)
        .with_context(|| format!("cannot create {}", args.save_dir.display()))?;
    let mut used = HashSet::new();
    let (mut done, mut failed, mut boxes) = (0usize, Vec::new(), 0usize);
    let mut prelabels = Vec::new();
    let t_run = Instant::now();
    for path in &paths {
        match predict_one(&args, &mut p, tile, imgsz, path, &mut used)? {
            Some(label) => {
                done += 1;
                boxes += label.boxes.len();
                if args.save_labels.is_some() {
                    prelabels.push(label);
                }
            }
            None => failed.push(path.clone()),
        }
    }
    if let Some(dir) = &args.save_labels
        && done > 0
    {
        let files = write_prelabels_with_inputs(dir, args.format, &prelabels, p.names(), &inputs)?;
        println!(
            "pre-labels ({}): {} files in {}",
            args.format,
            files.len(),
            dir.display()
        );
    }
    println!(
        "{done} images, {boxes} boxes, {:.2} s; results in {}{}",
        t_run.elapsed().as_secs_f64(),
        args.save_dir.display(),
        if failed.is_empty() {
            String::new()
        } else {
            format!("; {} skipped (see above)", failed.len())
        }
    );
    if done == 0 {
        bail!("no image of {} could be read", args.source.display());
    }
    Ok(())
}

/// One image: detected (whole or in tiles), drawn with `--draw`, its JSON written, one
/// line printed. Returns the image with its boxes, or `None` when it could not be read
/// (reported and skipped).
fn predict_one(
    args: &Args,
    p: &mut Predictor,
    tile: Option<TileConfig>,
    imgsz: u32,
    path: &Path,
    used: &mut HashSet<String>,
) -> Result<Option<PreLabel>> {
    let t0 = Instant::now();
    let img = match open_rgb(path) {
        Ok(img) if img.width() > 0 && img.height() > 0 => img,
        Ok(_) => {
            eprintln!("skipped {}: empty image", path.display());
            return Ok(None);
        }
        Err(e) => {
            eprintln!("skipped: {e:#}");
            return Ok(None);
        }
    };
    let before = p.timings();
    let (dets, tiles, raw) = match &tile {
        Some(t) => {
            let r = detect_tiled(p, &img, t)?;
            (r.detections, r.tiles, Some(r.raw.len()))
        }
        None => (p.predict(&img)?, 1, None),
    };
    let t = Timings {
        images: 1,
        ..p.timings().since(&before)
    };
    let stem = unique_stem(path, used);
    if args.draw {
        let mut canvas = img.clone();
        draw_detections(&mut canvas, &dets, p.names());
        save_rgb(&canvas, &drawn_path(&args.save_dir, path, &stem), 90)?;
    }
    let out = ImageOut {
        image: path.display().to_string(),
        width: img.width(),
        height: img.height(),
        model: &p.model().config.name,
        weights: args.weights.display().to_string(),
        imgsz,
        conf: args.conf,
        iou: args.iou,
        tiling: tile,
        tiles,
        raw_boxes: raw,
        detections: dets
            .iter()
            .map(|d| BoxOut {
                bbox: d.bbox,
                score: d.score,
                class: d.class,
                name: p.name(d.class),
            })
            .collect(),
        timings_ms: t,
        total_ms: t0.elapsed().as_secs_f64() * 1e3,
    };
    let json_path = args.save_dir.join(format!("{stem}.json"));
    // Atomic: an interrupted run leaves no truncated JSON beside the finished ones.
    citrus_core::fs::write_atomic(
        &json_path,
        (serde_json::to_string_pretty(&out)? + "\n").as_bytes(),
    )?;
    println!(
        "{}: {}x{}, {} boxes{}, {:.1} ms (pre {:.1}, model {:.1}, nms {:.1})",
        path.display(),
        img.width(),
        img.height(),
        dets.len(),
        if tiles > 1 {
            format!(" from {tiles} tiles")
        } else {
            String::new()
        },
        out.total_ms,
        t.preprocess_ms,
        t.inference_ms,
        t.nms_ms
    );
    Ok(Some(PreLabel {
        image: path.to_path_buf(),
        width: img.width(),
        height: img.height(),
        boxes: dets,
    }))
}

/// `--track`: the images tracked as one sequence, the three files written (atomically)
/// once every frame is done.
fn run_track(
    args: &Args,
    p: &mut Predictor,
    tile: Option<TileConfig>,
    paths: &[PathBuf],
    cfg: TrackerConfig,
    world: Option<&SequenceWorld>,
) -> Result<()> {
    std::fs::create_dir_all(&args.save_dir)
        .with_context(|| format!("cannot create {}", args.save_dir.display()))?;
    let outs = ["tracks.txt", "count.json", "tracks.json", "detections.txt"]
        .map(|n| args.save_dir.join(n));
    let inputs: Vec<&Path> = paths.iter().map(PathBuf::as_path).collect();
    for out in &outs {
        check_output(out, &inputs)?;
    }
    let names = p.names().to_vec();
    let name = |c: usize| names.get(c).cloned().unwrap_or_else(|| format!("class{c}"));
    let (n, t_run, mut used) = (paths.len(), Instant::now(), HashSet::new());
    let run = track_sequence(p, tile.as_ref(), paths, cfg.clone(), world, |f| {
        println!(
            "frame {}/{n} {}: {} boxes, {} tracked",
            f.frame,
            f.path.display(),
            f.detections.len(),
            f.tracks.len()
        );
        if args.draw {
            draw_tracks(&args.save_dir, &names, f, &mut used)?;
        }
        Ok(())
    })?;
    let counts = run.count_report(args.min_hits);
    write_atomic(&outs[0], run.mot_text().as_bytes())?;
    write_atomic(&outs[1], json_text(&counts)?.as_bytes())?;
    write_atomic(
        &outs[2],
        json_text(&run.tracks_report(&cfg, name))?.as_bytes(),
    )?;
    write_atomic(&outs[3], run.det_text().as_bytes())?;
    println!(
        "{} frames, {} boxes, {} tracks, {} counted (seen in {}+ frames), {:.2} s; results in {}",
        run.frames,
        run.detections,
        counts.tracks,
        counts.counted,
        args.min_hits,
        t_run.elapsed().as_secs_f64(),
        args.save_dir.display()
    );
    Ok(())
}

/// Pretty JSON with a final newline (f32 fields as f32: `0.1`, not `0.10000000149011612`).
fn json_text(v: &impl Serialize) -> serde_json::Result<String> {
    serde_json::to_string_pretty(v).map(|s| s + "\n")
}

/// `--track --draw`: frame `f` with its tracks' boxes, each labelled `name #id score` and
/// coloured by id.
fn draw_tracks(
    save_dir: &Path,
    names: &[String],
    f: &TrackedFrame<'_>,
    used: &mut HashSet<String>,
) -> Result<(), FrameCallbackError> {
    // `draw_detections` colours a box by `class % 8` (its palette) and labels it
    // `labels[class]`: track k of the frame takes class `8 k + id % 8`, so its colour
    // follows its id and its label is its own.
    const COLOURS: usize = 8;
    let mut labels = vec![String::new(); f.tracks.len() * COLOURS];
    let mut boxes = Vec::with_capacity(f.tracks.len());
    for (k, t) in f.tracks.iter().enumerate() {
        let class = k * COLOURS + (t.id % COLOURS as u64) as usize;
        let name = names.get(t.class).map_or("?", String::as_str);
        labels[class] = format!("{name} #{}", t.id);
        boxes.push(Detection {
            bbox: t.bbox,
            score: t.score,
            class,
        });
    }
    let mut canvas = f.image.clone();
    draw_detections(&mut canvas, &boxes, &labels);
    let out = drawn_path(save_dir, f.path, &unique_stem(f.path, used));
    check_output(&out, &[f.path])?;
    save_rgb(&canvas, &out, 90)?;
    Ok(())
}

fn main() -> ExitCode {
    cli::run(|| run(Args::parse()))
}
