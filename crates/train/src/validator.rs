//! Validation: run a model over a loader without augmentation, through the inference layer's
//! [`predict_tensor`] (decode, NMS, boxes mapped back to the original images), and accumulate
//! the metrics (ultralytics' validator); or detect whole photos in tiles merged back
//! ([`validate_tiled`], the panorama mode).

use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::prelude::*;
use citrus_data::imageio::open_rgb;
use citrus_data::{Dataset, Loader};
use citrus_infer::{PredictConfig, Predictor, TileConfig, Timings, detect_tiled, predict_tensor};
use citrus_metrics::{EvalConfig, Evaluator, GroundTruth, Summary};
use citrus_model::Detector;

use crate::error::Error;

/// Ground truth of a sample in original-image pixels.
pub fn ground_truth(ds: &Dataset, index: usize) -> Vec<GroundTruth> {
    let s = &ds.samples[index];
    let (w, h) = (s.width as f32, s.height as f32);
    s.labels
        .iter()
        .map(|l| {
            let b = l.xyxy();
            GroundTruth {
                bbox: [b[0] * w, b[1] * h, b[2] * w, b[3] * h],
                class: l.class,
            }
        })
        .collect()
}

/// Evaluates `model` on every batch of a validation loader with the thresholds of `cfg`
/// (its `imgsz` is the loader's). Returns the metrics and the mean timings per image.
pub fn validate(
    model: &Detector,
    loader: &Loader,
    cfg: PredictConfig,
    device: &Device,
) -> (Summary, Timings) {
    let (ev, _, t) = validate_with(model, loader, cfg, device);
    (ev.summary(), t)
}

/// [`validate`], returning the evaluator itself and the dataset index of each image it
/// holds (in the order it holds them), for a report's [`write_contact_sheet`].
pub fn validate_with(
    model: &Detector,
    loader: &Loader,
    cfg: PredictConfig,
    device: &Device,
) -> (Evaluator, Vec<usize>, Timings) {
    let ds = loader.dataset();
    let mut ev = Evaluator::with_config(ds.class_names.clone(), EvalConfig::default());
    let mut order = Vec::with_capacity(ds.len());
    let mut t = Timings::default();
    let mut t_pre = Instant::now();
    for batch in loader.epoch(0) {
        let x = Tensor::<4>::from_data(
            TensorData::new(
                batch.images,
                [batch.batch_size, 3, batch.height, batch.width],
            ),
            device,
        );
        t.preprocess_ms += t_pre.elapsed().as_secs_f64() * 1e3;
        let dets = predict_tensor(model, x, &batch.letterboxes, &cfg, &mut t);
        for (k, d) in dets.iter().enumerate() {
            ev.add_image(d, &ground_truth(ds, batch.indices[k]));
            order.push(batch.indices[k]);
        }
        t_pre = Instant::now();
    }
    (ev, order, t.per_image())
}

/// Crops per section of a report's contact sheet.
const SHEET_CROPS: usize = 24;

/// `dir/contact_sheet.png`: the most confident predictions no label matches and the
/// largest labels no prediction matches (IoU 0.3), cut from their images, so a person sees at
/// a glance whether the model misses fruit, draws them another size, or finds fruit nobody
/// labelled. `samples[i]` is the index in `ds` of the evaluator's image `i`. An image that no
/// longer decodes is drawn as unavailable, not an error.
pub fn write_contact_sheet(
    dir: &Path,
    ev: &Evaluator,
    samples: &[usize],
    ds: &Dataset,
) -> Result<PathBuf, Error> {
    let worst = ev.worst(SHEET_CROPS);
    let path = dir.join("contact_sheet.png");
    let mut load = |i: usize| {
        let s = ds.samples.get(*samples.get(i)?)?;
        open_rgb(&s.image).ok()
    };
    citrus_metrics::write_contact_sheet(&path, &worst, &mut load, &ds.class_names)?;
    Ok(path)
}

/// What [`validate_tiled`] measured besides the metrics.
#[derive(Debug, Clone)]
pub struct TiledRun {
    /// Time per image (decode, the model's stages summed over its tiles, merge, total) and
    /// tiles per image, as JSON for the report.
    pub timings: serde_json::Value,
    /// The tiling settings and box counts, as JSON for the report.
    pub tiling: serde_json::Value,
    /// Images evaluated.
    pub images: usize,
    /// The dataset index of each image added to the evaluator, in its order (an unreadable
    /// image is left out).
    pub evaluated: Vec<usize>,
}

/// Detects the images `indices` of `ds` in tiles merged back into whole images
/// (`citrus_infer::detect_tiled`) and adds them to every evaluator of `evs` (detected once:
/// a few-shot fold scores its photos alone and into the pooled evaluations at the same time),
/// so several calls (the folds of a leave-one-out protocol) can pool their images into one
/// evaluation. An image that cannot be decoded is left out and said; none readable at all is
/// an error.
pub fn validate_tiled(
    p: &mut Predictor,
    ds: &Dataset,
    indices: &[usize],
    t: &TileConfig,
    max_det: usize,
    evs: &mut [&mut Evaluator],
) -> Result<TiledRun, Error> {
    p.reset_timings();
    let (mut decode_ms, mut whole_ms, mut tiles, mut raw, mut skipped) =
        (0.0, 0.0, 0usize, 0usize, 0usize);
    let mut evaluated = Vec::with_capacity(indices.len());
    for (k, &i) in indices.iter().enumerate() {
        let path = &ds.samples[i].image;
        let t0 = Instant::now();
        let img = match open_rgb(path) {
            Ok(img) => img,
            Err(e) => {
                // The split was checked on load; an image that still fails is left out
                // (and said), not counted as an image with no detections.
                eprintln!("skipped: {e:#}");
                skipped += 1;
                continue;
            }
        };
        let t1 = Instant::now();
        let r = detect_tiled(p, &img, t)?;
        whole_ms += t1.elapsed().as_secs_f64() * 1e3;
        decode_ms += (t1 - t0).as_secs_f64() * 1e3;
        tiles += r.tiles;
        raw += r.raw.len();
        let dets = &r.detections[..r.detections.len().min(max_det)];
        let gt = ground_truth(ds, i);
        for ev in evs.iter_mut() {
            ev.add_image(dets, &gt);
        }
        evaluated.push(i);
        eprintln!(
            "{}/{}: {} tiles, {} boxes merged into {}",
            k + 1,
            indices.len(),
            r.tiles,
            r.raw.len(),
            r.detections.len()
        );
    }
    let n = evaluated.len();
    if n == 0 {
        return Err(Error::NoImageRead {
            split: ds.split.clone(),
        });
    }
    let per = |v: f64| v / n as f64;
    let model = p.timings();
    let model_ms = model.total_ms();
    let timings = serde_json::json!({
        "image_decode_ms": per(decode_ms),
        "preprocess_ms": per(model.preprocess_ms),
        "inference_ms": per(model.inference_ms),
        "nms_ms": per(model.nms_ms),
        "merge_ms": per(whole_ms - model_ms).max(0.0),
        "total_ms": per(whole_ms),
        "tiles_per_image": tiles as f64 / n as f64,
        "ms_per_tile": model_ms / model.images.max(1) as f64,
    });
    let tiling = serde_json::json!({
        "config": t,
        "raw_boxes": raw,
        "skipped_images": skipped,
    });
    Ok(TiledRun {
        timings,
        tiling,
        images: n,
        evaluated,
    })
}
