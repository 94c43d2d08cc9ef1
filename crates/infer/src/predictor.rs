//! The trained detector on plain images: letterbox to the model's input size, forward,
//! decode, class-aware NMS, and boxes mapped back to the original image's pixels. Validation
//! runs the same steps on batches the loader has already letterboxed ([`predict_tensor`]).

use std::path::Path;
use std::time::Instant;

use burn::prelude::*;
use citrus_core::Detection;
use citrus_core::bounds::{self, MAX_IMGSZ};
use citrus_core::geometry::mirror_x;
use citrus_data::letterbox::{Letterbox, letterbox};
use citrus_model::{Detector, checkpoint, decode, nms};
use image::RgbImage;
use serde::{Deserialize, Serialize};

use crate::error::InferError;
use crate::tiling::ImageDetector;

/// Grey of the letterbox padding, as in training (YOLO's 114).
const PAD: u8 = 114;

/// Checkpoint metadata key that may hold the class names as a JSON list.
pub use citrus_model::checkpoint::NAMES_KEY;

/// Thresholds and size of a prediction: the one set of settings of predict, eval, validation
/// during training and the robot's detector.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PredictConfig {
    /// Square input side in pixels, a multiple of the model's largest stride.
    pub imgsz: u32,
    /// Minimum score `obj * p(class)` of a box.
    pub conf: f32,
    /// NMS IoU threshold (per class).
    pub iou: f32,
    /// At most this many boxes per image.
    pub max_det: usize,
    /// Test-time augmentation: each image is also seen mirrored left-right and both views'
    /// boxes go through one NMS (ultralytics' `augment`, its flip only: its downscaled views
    /// lose the small fruit). Twice the forward work.
    #[serde(default)]
    pub augment: bool,
}

impl Default for PredictConfig {
    /// ultralytics' predict defaults.
    fn default() -> Self {
        Self {
            imgsz: 640,
            conf: 0.25,
            iou: 0.45,
            max_det: 300,
            augment: false,
        }
    }
}

impl PredictConfig {
    /// ultralytics' validation thresholds (conf 0.001 so the PR curve is complete, IoU 0.6,
    /// 300 boxes) at `imgsz`.
    pub fn val(imgsz: u32) -> Self {
        Self {
            imgsz,
            conf: 0.001,
            iou: 0.6,
            max_det: 300,
            augment: false,
        }
    }

    /// Checks the thresholds (in `0..=1`), the box count (1 to 100,000) and that `imgsz` is a
    /// positive multiple of `stride` no larger than `MAX_IMGSZ`.
    pub fn validate(&self, stride: u32) -> Result<(), InferError> {
        bounds::in_range("imgsz", u64::from(self.imgsz), 1, MAX_IMGSZ)?;
        if !self.imgsz.is_multiple_of(stride) {
            return Err(InferError::Stride {
                imgsz: self.imgsz,
                stride,
            });
        }
        bounds::float_in("conf", f64::from(self.conf), 0.0, 1.0)?;
        bounds::float_in("iou", f64::from(self.iou), 0.0, 1.0)?;
        bounds::in_range("max_det", self.max_det, 1, 100_000)?;
        Ok(())
    }
}

/// Time spent, summed over `images` images, milliseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct Timings {
    /// Images these times are summed over.
    pub images: usize,
    /// Letterbox and conversion to the input tensor.
    pub preprocess_ms: f64,
    /// Forward pass and decoding of the head maps.
    pub inference_ms: f64,
    /// NMS and mapping back to the original pixels.
    pub nms_ms: f64,
}

impl Timings {
    /// Mean per image (the counts of `self` divided by `images`).
    pub fn per_image(&self) -> Timings {
        let n = self.images.max(1) as f64;
        Timings {
            images: self.images,
            preprocess_ms: self.preprocess_ms / n,
            inference_ms: self.inference_ms / n,
            nms_ms: self.nms_ms / n,
        }
    }

    /// Sum of the three stages.
    pub fn total_ms(&self) -> f64 {
        self.preprocess_ms + self.inference_ms + self.nms_ms
    }

    /// What was spent since `before` (a copy taken earlier).
    pub fn since(&self, before: &Timings) -> Timings {
        Timings {
            images: self.images - before.images,
            preprocess_ms: self.preprocess_ms - before.preprocess_ms,
            inference_ms: self.inference_ms - before.inference_ms,
            nms_ms: self.nms_ms - before.nms_ms,
        }
    }
}

/// Detections for an input batch `[B, 3, H, W]` already letterboxed (the loader's, in
/// validation): forward (with `cfg.augment`, of the batch and its mirror image as one batch),
/// decode at `cfg.conf`, NMS per image, boxes mapped back through each image's letterbox
/// (kept in input pixels where none is given). Adds the forward and NMS times, and `B`
/// images, to `t`.
pub fn predict_tensor(
    model: &Detector,
    x: Tensor<4>,
    letterboxes: &[Letterbox],
    cfg: &PredictConfig,
    t: &mut Timings,
) -> Vec<Vec<Detection>> {
    let t0 = Instant::now();
    let [batch, _, _, width] = x.dims();
    let x = if cfg.augment {
        Tensor::cat(vec![x.clone(), x.flip([3])], 0)
    } else {
        x
    };
    let maps = model.forward(x);
    // The config's decoding (darknet's for imported yolov4 weights, YOLOv5's otherwise).
    let how = decode::LevelDecode::per_level(&model.config);
    let mut cands = decode::decode_with(maps, &model.spec(), &how, cfg.conf);
    if cfg.augment {
        cands = join_mirrored(cands, batch, width as f32);
    }
    let t1 = Instant::now();
    let out = cands
        .iter()
        .enumerate()
        .map(|(i, c)| match letterboxes.get(i) {
            Some(lb) => postprocess(c, lb, cfg.iou, cfg.max_det),
            None => nms::nms(c, cfg.iou, cfg.max_det),
        })
        .collect();
    t.images += cands.len();
    t.inference_ms += (t1 - t0).as_secs_f64() * 1e3;
    t.nms_ms += t1.elapsed().as_secs_f64() * 1e3;
    out
}

/// A loaded model with its thresholds, class names and accumulated timings.
pub struct Predictor {
    model: Detector,
    device: Device,
    cfg: PredictConfig,
    /// Class names, index = class id (`class0`, ... unless the checkpoint or the caller says).
    names: Vec<String>,
    timings: Timings,
}

impl Predictor {
    /// Wraps a model (random init for benchmarks, or loaded elsewhere); `cfg` is checked
    /// against the model's stride.
    pub fn new(model: Detector, cfg: PredictConfig, device: Device) -> Result<Self, InferError> {
        cfg.validate(model.max_stride() as u32)?;
        let names = (0..model.config.num_classes)
            .map(|i| format!("class{i}"))
            .collect();
        Ok(Self {
            model,
            device,
            cfg,
            names,
            timings: Timings::default(),
        })
    }

    /// Loads a checkpoint written by `citrus_model::checkpoint::save` (class names from its
    /// metadata when present).
    pub fn load(weights: &Path, cfg: PredictConfig, device: Device) -> Result<Self, InferError> {
        let model = checkpoint::load(weights, &device)?;
        let mut p = Self::new(model, cfg, device)?;
        let meta = checkpoint::read_metadata(weights)?;
        if let Some(json) = meta.get(NAMES_KEY) {
            let names: Vec<String> =
                serde_json::from_str(json).map_err(|source| InferError::NamesNotJson {
                    path: weights.to_path_buf(),
                    source,
                })?;
            p = p
                .with_names(names)
                .map_err(|e| InferError::CheckpointNames {
                    path: weights.to_path_buf(),
                    source: Box::new(e),
                })?;
        }
        Ok(p)
    }

    /// Sets the class names; there must be one per model class.
    pub fn with_names(mut self, names: Vec<String>) -> Result<Self, InferError> {
        let classes = self.model.config.num_classes;
        if names.len() != classes {
            return Err(InferError::NameCount { names, classes });
        }
        self.names = names;
        Ok(self)
    }

    /// The network.
    pub fn model(&self) -> &Detector {
        &self.model
    }

    /// Where it runs.
    pub fn device(&self) -> &Device {
        &self.device
    }

    /// Its size and thresholds.
    pub fn config(&self) -> &PredictConfig {
        &self.cfg
    }

    /// Class names, index = class id.
    pub fn names(&self) -> &[String] {
        &self.names
    }

    /// The name of a class (`?` when out of range).
    pub fn name(&self, class: usize) -> &str {
        self.names.get(class).map_or("?", String::as_str)
    }

    /// Time spent so far, summed over the images predicted.
    pub fn timings(&self) -> Timings {
        self.timings
    }

    /// Starts the timings afresh (benchmarks time one stage at a time).
    pub fn reset_timings(&mut self) {
        self.timings = Timings::default();
    }

    /// Detects one image; boxes xyxy in its pixels, best first.
    pub fn predict(&mut self, img: &RgbImage) -> Result<Vec<Detection>, InferError> {
        Ok(self.predict_batch(std::slice::from_ref(img))?.remove(0))
    }

    /// Detects images as one batch: each is letterboxed to `imgsz` (grey 114 padding) into
    /// an input `[B, 3, imgsz, imgsz]` of RGB in 0..1, as in training; the head maps
    /// `[B, 3 * (5 + nc), imgsz / s, imgsz / s]` are decoded at `conf`, NMS-ed per image and
    /// mapped back through each image's letterbox. Returns per image its boxes, best first.
    pub fn predict_batch(&mut self, imgs: &[RgbImage]) -> Result<Vec<Vec<Detection>>, InferError> {
        if imgs.is_empty() {
            return Ok(vec![]);
        }
        if let Some(img) = imgs.iter().find(|i| i.width() == 0 || i.height() == 0) {
            return Err(InferError::EmptyImage {
                width: img.width(),
                height: img.height(),
            });
        }
        let t0 = Instant::now();
        let s = self.cfg.imgsz as usize;
        let plane = s * s;
        let mut data = vec![0f32; imgs.len() * 3 * plane];
        let mut boxes = Vec::with_capacity(imgs.len());
        for (img, chunk) in imgs.iter().zip(data.chunks_mut(3 * plane)) {
            let (lb_img, lb) = letterbox(img, self.cfg.imgsz, PAD);
            to_chw(&lb_img, chunk);
            boxes.push(lb);
        }
        let x = Tensor::<4>::from_data(TensorData::new(data, [imgs.len(), 3, s, s]), &self.device);
        self.timings.preprocess_ms += t0.elapsed().as_secs_f64() * 1e3;
        Ok(predict_tensor(
            &self.model,
            x,
            &boxes,
            &self.cfg,
            &mut self.timings,
        ))
    }
}

impl ImageDetector for Predictor {
    fn detect(&mut self, img: &RgbImage) -> Result<Vec<Detection>, InferError> {
        self.predict(img)
    }
    fn detect_many(&mut self, imgs: &[RgbImage]) -> Result<Vec<Vec<Detection>>, InferError> {
        self.predict_batch(imgs)
    }
}

/// NMS on the candidates of one letterboxed image, then boxes mapped to the original
/// image's pixels (clipped to it). Boxes that end up empty after clipping (wholly in the
/// padding) are dropped.
pub fn postprocess(
    cands: &[Detection],
    lb: &Letterbox,
    iou: f32,
    max_det: usize,
) -> Vec<Detection> {
    nms::nms(cands, iou, max_det)
        .into_iter()
        .map(|d| Detection {
            bbox: lb.to_original(d.bbox),
            ..d
        })
        .filter(|d| d.bbox[2] > d.bbox[0] && d.bbox[3] > d.bbox[1])
        .collect()
}

/// Candidates of a batch of `batch` images followed by their mirror images (`width` wide):
/// each mirror's boxes, mirrored back, join its image's.
fn join_mirrored(mut cands: Vec<Vec<Detection>>, batch: usize, width: f32) -> Vec<Vec<Detection>> {
    let mirrored = cands.split_off(batch);
    for (c, m) in cands.iter_mut().zip(mirrored) {
        c.extend(m.into_iter().map(|d| Detection {
            bbox: mirror_x(&d.bbox, width),
            ..d
        }));
    }
    cands
}

/// HWC u8 to CHW f32 in 0..1 (as the training loader).
fn to_chw(img: &RgbImage, out: &mut [f32]) {
    let plane = (img.width() * img.height()) as usize;
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for (k, px) in img.pixels().enumerate() {
        r[k] = px[0] as f32 * (1.0 / 255.0);
        g[k] = px[1] as f32 * (1.0 / 255.0);
        b[k] = px[2] as f32 * (1.0 / 255.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use citrus_model::ModelConfig;

    /// A box found on the letterboxed image comes back at its place in the original.
    #[test]
    fn boxes_map_back_to_original_pixels() {
        // 1280x720 into 640: ratio 0.5, 360 px tall, 140 px grey above and below.
        let (_, lb) = letterbox(&RgbImage::new(1280, 720), 640, PAD);
        assert_eq!((lb.ratio, lb.pad_x, lb.pad_y), (0.5, 0.0, 140.0));
        let orig = [200.0, 100.0, 400.0, 300.0];
        let on_input = lb.to_letterboxed(orig);
        assert_eq!(on_input, [100.0, 190.0, 200.0, 290.0]);
        let cands = [
            Detection {
                bbox: on_input,
                score: 0.9,
                class: 0,
            },
            // Same fruit, lower score: suppressed.
            Detection {
                bbox: [101.0, 190.0, 201.0, 291.0],
                score: 0.5,
                class: 0,
            },
            // Wholly in the top padding: nothing of it is in the image.
            Detection {
                bbox: [10.0, 10.0, 50.0, 100.0],
                score: 0.8,
                class: 0,
            },
        ];
        let out = postprocess(&cands, &lb, 0.45, 300);
        assert_eq!(out.len(), 1, "{out:?}");
        assert_eq!(out[0].bbox, orig);
        assert_eq!(out[0].score, 0.9);
    }

    fn tiny() -> Predictor {
        let text = std::fs::read_to_string(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/ac-yolo-n.toml"),
        )
        .unwrap();
        let cfg = ModelConfig::from_toml(&text).unwrap();
        let device = Device::default();
        let model = Detector::new(&cfg, &device);
        let pc = PredictConfig {
            imgsz: 64,
            conf: 0.0,
            iou: 0.45,
            max_det: 50,
            augment: false,
        };
        Predictor::new(model, pc, device).unwrap()
    }

    /// End to end with a random model: boxes inside the original image, best first, at most
    /// `max_det`, and timings counted.
    #[test]
    fn random_model_gives_boxes_inside_the_image() {
        let mut p = tiny();
        let img = RgbImage::from_fn(100, 60, |x, y| image::Rgb([x as u8, y as u8, 90]));
        let batch = p.predict_batch(&[img.clone(), img.clone()]).unwrap();
        assert_eq!(batch.len(), 2);
        assert_eq!(batch[0], batch[1]);
        let d = &batch[0];
        assert!(!d.is_empty() && d.len() <= 50);
        for x in d {
            let b = x.bbox;
            assert!(
                b[0] >= 0.0 && b[1] >= 0.0 && b[2] <= 100.0 && b[3] <= 60.0,
                "{b:?}"
            );
            assert!(b[2] > b[0] && b[3] > b[1]);
        }
        assert!(d.windows(2).all(|w| w[0].score >= w[1].score));
        assert_eq!(p.timings().images, 2);
        assert!(p.timings().inference_ms > 0.0);
        assert_eq!(p.name(0), "class0");
    }

    /// The mirrored half of a batch's candidates comes back mirrored onto its own image.
    #[test]
    fn mirrored_views_join_their_image() {
        let d = |bbox: [f32; 4], score: f32| Detection {
            bbox,
            score,
            class: 0,
        };
        // Batch of 2 seen with its mirror: candidates of images 0, 1, mirror 0, mirror 1.
        let cands = vec![
            vec![d([1.0, 2.0, 5.0, 6.0], 0.9)],
            vec![],
            vec![d([50.0, 2.0, 60.0, 6.0], 0.8)],
            vec![d([0.0, 10.0, 4.0, 20.0], 0.7)],
        ];
        let joined = join_mirrored(cands, 2, 64.0);
        assert_eq!(
            joined,
            vec![
                vec![d([1.0, 2.0, 5.0, 6.0], 0.9), d([4.0, 2.0, 14.0, 6.0], 0.8)],
                vec![d([60.0, 10.0, 64.0, 20.0], 0.7)],
            ]
        );
    }

    /// With the mirrored view, detecting an image, or detecting its mirror and mirroring the
    /// boxes back, is the same (both see the same two views): a trained model (a random one
    /// scores every box alike), a few red discs.
    #[test]
    fn augment_is_mirror_symmetric() {
        let w = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../checkpoints/ac-yolo-n-applebbch81.safetensors");
        let pc = PredictConfig {
            imgsz: 128,
            conf: 0.01,
            augment: true,
            ..PredictConfig::default()
        };
        let mut p = Predictor::load(&w, pc, Device::default()).unwrap();
        let discs = [
            (30.0f32, 40.0f32, 12.0f32),
            (90.0, 70.0, 16.0),
            (60.0, 105.0, 9.0),
        ];
        let img = RgbImage::from_fn(128, 128, |x, y| {
            let inside = discs
                .iter()
                .any(|&(cx, cy, r)| (x as f32 - cx).powi(2) + (y as f32 - cy).powi(2) < r * r);
            if inside {
                image::Rgb([200, 30, 40])
            } else {
                image::Rgb([60, (90 + (x + 2 * y) % 40) as u8, 40])
            }
        });
        let a = p.predict(&img).unwrap();
        let b = p.predict(&image::imageops::flip_horizontal(&img)).unwrap();
        assert_eq!(p.timings().images, 2);
        assert!(a.iter().any(|d| d.score > 0.25), "{a:?}");
        let key = |d: &Detection| {
            let q = |v: f32, s: f32| (v * s).round() as i64;
            (q(d.score, 1e4), d.bbox.map(|v| q(v, 10.0)))
        };
        let mut a: Vec<_> = a.iter().map(key).collect();
        let mut b: Vec<_> = b
            .iter()
            .map(|d| {
                key(&Detection {
                    bbox: mirror_x(&d.bbox, 128.0),
                    ..*d
                })
            })
            .collect();
        a.sort();
        b.sort();
        assert_eq!(a, b);
    }

    #[test]
    fn bad_sizes_and_names_are_errors() {
        let p = tiny();
        let model = p.model().clone();
        let bad = PredictConfig {
            imgsz: 100,
            ..*p.config()
        };
        let e = Predictor::new(model.clone(), bad, Device::default())
            .err()
            .unwrap();
        assert!(
            matches!(
                e,
                InferError::Stride {
                    imgsz: 100,
                    stride: 16
                }
            ),
            "{e}"
        );
        assert!(
            e.to_string().contains("multiple of the model's stride 16"),
            "{e}"
        );
        let e = p.with_names(vec!["a".into(), "b".into()]).err().unwrap();
        assert!(matches!(e, InferError::NameCount { classes: 1, .. }), "{e}");
        assert!(e.to_string().contains("for a model of 1 classes"), "{e}");
        let mut p = Predictor::new(
            model,
            PredictConfig {
                imgsz: 64,
                ..Default::default()
            },
            Device::default(),
        )
        .unwrap();
        assert!(matches!(
            p.predict(&RgbImage::new(0, 5)),
            Err(InferError::EmptyImage {
                width: 0,
                height: 5
            })
        ));
        let e = Predictor::load(
            Path::new("/nonexistent/w.safetensors"),
            *p.config(),
            Device::default(),
        )
        .err()
        .unwrap();
        assert!(matches!(e, InferError::Checkpoint(_)), "{e:?}");
        assert!(e.to_string().contains("/nonexistent/w.safetensors"), "{e}");
    }

    /// Class names in a checkpoint's metadata that are not JSON, or not one per class: errors
    /// naming the file.
    #[test]
    fn bad_names_in_a_checkpoint_name_the_file() {
        let d = std::env::temp_dir().join(format!("citrus-infer-names-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        let model = tiny().model().clone();
        let pc = PredictConfig {
            imgsz: 64,
            ..Default::default()
        };
        let w = d.join("not-json.safetensors");
        checkpoint::save(&model, &w, &[(NAMES_KEY, "orange".to_string())]).unwrap();
        let e = Predictor::load(&w, pc, Device::default()).err().unwrap();
        assert!(matches!(e, InferError::NamesNotJson { .. }), "{e:?}");
        assert!(
            e.to_string().contains("not-json.safetensors")
                && e.to_string().contains("not a JSON list of strings"),
            "{e}"
        );
        let w = d.join("two-names.safetensors");
        checkpoint::save(&model, &w, &[(NAMES_KEY, r#"["a","b"]"#.to_string())]).unwrap();
        let e = Predictor::load(&w, pc, Device::default()).err().unwrap();
        assert_eq!(
            e.to_string(),
            format!(
                "{}: 2 class names (a, b) for a model of 1 classes",
                w.display()
            )
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
