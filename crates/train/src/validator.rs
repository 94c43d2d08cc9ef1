//! Validation: run a model over a loader without augmentation, decode, NMS, map boxes back to
//! the original images, and accumulate the metrics (ultralytics' validator).

use std::time::Instant;

use burn::prelude::*;
use citrus_data::{Dataset, Loader};
use citrus_model::{Detector, decode, nms};

use crate::metrics::{Detection, EvalConfig, Evaluator, GroundTruth, Summary};

/// Thresholds of a validation pass.
#[derive(Debug, Clone, Copy)]
pub struct ValSettings {
    pub conf: f32,
    pub iou: f32,
    pub max_det: usize,
}

impl Default for ValSettings {
    fn default() -> Self {
        // ultralytics' val: a low confidence so the PR curve is complete.
        Self {
            conf: 0.001,
            iou: 0.6,
            max_det: 300,
        }
    }
}

/// Per-image timings, milliseconds.
#[derive(Debug, Clone, Copy, Default, serde::Serialize)]
pub struct Timings {
    pub preprocess_ms: f64,
    pub inference_ms: f64,
    pub nms_ms: f64,
}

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

/// Predictions for a batch tensor, mapped to original pixels with each image's letterbox.
pub fn predict_batch(
    model: &Detector,
    x: Tensor<4>,
    letterboxes: &[citrus_data::Letterbox],
    s: ValSettings,
    t: &mut Timings,
) -> Vec<Vec<Detection>> {
    let t0 = Instant::now();
    let maps = model.forward(x);
    let cands = decode::decode(maps, &model.spec(), s.conf);
    let t1 = Instant::now();
    let out = cands
        .iter()
        .enumerate()
        .map(|(i, c)| {
            nms::nms(c, s.iou, s.max_det)
                .into_iter()
                .map(|d| Detection {
                    bbox: letterboxes
                        .get(i)
                        .map_or(d.bbox, |lb| lb.to_original(d.bbox)),
                    ..d
                })
                .collect()
        })
        .collect();
    t.inference_ms += (t1 - t0).as_secs_f64() * 1e3;
    t.nms_ms += t1.elapsed().as_secs_f64() * 1e3;
    out
}

/// Evaluates `model` on every batch of a validation loader.
pub fn validate(
    model: &Detector,
    loader: &Loader,
    s: ValSettings,
    device: &Device,
) -> (Summary, Timings) {
    let ds = loader.dataset();
    let mut ev = Evaluator::with_config(ds.class_names.clone(), EvalConfig::default());
    let mut t = Timings::default();
    let mut n = 0usize;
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
        let dets = predict_batch(model, x, &batch.letterboxes, s, &mut t);
        for (k, d) in dets.iter().enumerate() {
            ev.add_image(d, &ground_truth(ds, batch.indices[k]));
        }
        n += batch.batch_size;
        t_pre = Instant::now();
    }
    let n = n.max(1) as f64;
    let per_image = Timings {
        preprocess_ms: t.preprocess_ms / n,
        inference_ms: t.inference_ms / n,
        nms_ms: t.nms_ms / n,
    };
    (ev.summary(), per_image)
}
