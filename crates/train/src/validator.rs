//! Validation: run a model over a loader without augmentation, through the inference layer's
//! [`predict_tensor`] (decode, NMS, boxes mapped back to the original images), and accumulate
//! the metrics (ultralytics' validator).

use std::time::Instant;

use burn::prelude::*;
use citrus_data::{Dataset, Loader};
use citrus_infer::{PredictConfig, Timings, predict_tensor};
use citrus_model::Detector;

use crate::metrics::{EvalConfig, Evaluator, GroundTruth, Summary};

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
    let ds = loader.dataset();
    let mut ev = Evaluator::with_config(ds.class_names.clone(), EvalConfig::default());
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
        }
        t_pre = Instant::now();
    }
    (ev.summary(), t.per_image())
}
