//! Batches for training and validation: decode, augment (or letterbox only), pack into a
//! `[B, 3, H, W]` f32 tensor in 0..1, in parallel (rayon) and prefetched on a background
//! thread. Deterministic: each sample's RNG comes from (seed, epoch, dataset index), the
//! shuffle from (seed, epoch), so threads and timing never change a batch.

use crate::augment::{AugSample, AugmentConfig, AugmentError, Augmenter, PixBox};
use crate::dataset::Dataset;
use crate::imageio::open_rgb;
use crate::imgops::resize_long_side;
use crate::letterbox::Letterbox;
use crate::rng::{rng_for, shuffle};
use citrus_core::bounds::{BoundsError, MAX_IMGSZ, in_range};
use image::{Rgb, RgbImage};
use rayon::prelude::*;
use std::path::PathBuf;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, sync_channel};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;

/// Largest batch a loader makes (4096 images of 640 px are 20 GB of floats).
pub const MAX_BATCH: usize = 4096;

/// Why a [`Loader`] was refused.
#[derive(Debug, thiserror::Error)]
pub enum LoaderError {
    /// An augmentation setting out of range.
    #[error(transparent)]
    Augment(#[from] AugmentError),
    /// `imgsz` or the batch size out of bounds.
    #[error(transparent)]
    Bounds(#[from] BoundsError),
    /// The split has no sample to batch.
    #[error("dataset split `{split}` has no samples")]
    Empty {
        /// The split's name.
        split: String,
    },
}

/// One box of a batch: which image, class, centre and size normalised to the batch image size.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Target {
    /// Index of the image in the batch.
    pub batch_index: usize,
    /// Class id.
    pub class: usize,
    /// Centre x, by the batch image width.
    pub cx: f32,
    /// Centre y, by the batch image height.
    pub cy: f32,
    /// Width, by the batch image width.
    pub w: f32,
    /// Height, by the batch image height.
    pub h: f32,
}

/// A batch of `batch_size` images of `height` x `width`.
#[derive(Debug, Clone, PartialEq)]
pub struct Batch {
    /// `[batch_size, 3, height, width]` row-major, RGB, 0..1.
    pub images: Vec<f32>,
    /// Images in the batch (the last batch of an epoch may be smaller).
    pub batch_size: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Image width, pixels.
    pub width: usize,
    /// Every box of the batch.
    pub targets: Vec<Target>,
    /// Image file of each batch entry.
    pub paths: Vec<PathBuf>,
    /// Dataset index of each batch entry.
    pub indices: Vec<usize>,
    /// Validation mode: how each original image was letterboxed, so that predicted boxes map
    /// back to original pixels (`Letterbox::to_original`). Empty in training mode.
    pub letterboxes: Vec<Letterbox>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Mode {
    Train,
    Val,
}

struct Inner {
    dataset: Dataset,
    augmenter: Augmenter,
    imgsz: u32,
    batch_size: usize,
    seed: u64,
    shuffle: bool,
    mode: Mode,
    prefetch: usize,
    /// Decoded images at long side `imgsz`, filled on first use when RAM caching is on.
    ram: Option<Vec<OnceLock<Arc<AugSample>>>>,
    failures: AtomicUsize,
}

/// Makes batches of a dataset. Cheap to clone (shared state).
#[derive(Clone)]
pub struct Loader {
    inner: Arc<Inner>,
}

impl Loader {
    /// A training loader: full augmentation from `augment`, `imgsz` x `imgsz` images.
    pub fn new(
        dataset: Dataset,
        augment: AugmentConfig,
        imgsz: u32,
        batch_size: usize,
        seed: u64,
        shuffle: bool,
    ) -> Result<Self, LoaderError> {
        augment.validate()?;
        Self::build(
            dataset,
            augment,
            imgsz,
            batch_size,
            seed,
            shuffle,
            Mode::Train,
        )
    }

    /// A validation loader: no augmentation, letterbox only, dataset order, and each batch
    /// keeps the letterbox of its images.
    pub fn validation(
        dataset: Dataset,
        imgsz: u32,
        batch_size: usize,
    ) -> Result<Self, LoaderError> {
        Self::build(
            dataset,
            AugmentConfig::none(),
            imgsz,
            batch_size,
            0,
            false,
            Mode::Val,
        )
    }

    fn build(
        dataset: Dataset,
        augment: AugmentConfig,
        imgsz: u32,
        batch_size: usize,
        seed: u64,
        shuffle: bool,
        mode: Mode,
    ) -> Result<Self, LoaderError> {
        // A batch is batch_size * 3 * imgsz^2 floats: both bounded so it cannot overflow.
        in_range("imgsz", imgsz as u64, 32, MAX_IMGSZ)?;
        in_range("batch", batch_size, 1, MAX_BATCH)?;
        if dataset.is_empty() {
            return Err(LoaderError::Empty {
                split: dataset.split.clone(),
            });
        }
        let augmenter = Augmenter::new(augment, imgsz);
        let inner = Inner {
            dataset,
            augmenter,
            imgsz,
            batch_size,
            seed,
            shuffle,
            mode,
            prefetch: 2,
            ram: None,
            failures: AtomicUsize::new(0),
        };
        Ok(Self {
            inner: Arc::new(inner),
        })
    }

    fn inner_mut(&mut self) -> &mut Inner {
        // Settings change only before the first epoch is taken; a loader shared by then is
        // rebuilt, which costs nothing but the (empty) RAM cache.
        if Arc::get_mut(&mut self.inner).is_none() {
            let i = &self.inner;
            let copy = Inner {
                dataset: i.dataset.clone(),
                augmenter: Augmenter::new(i.augmenter.cfg().clone(), i.imgsz),
                imgsz: i.imgsz,
                batch_size: i.batch_size,
                seed: i.seed,
                shuffle: i.shuffle,
                mode: i.mode,
                prefetch: i.prefetch,
                ram: i
                    .ram
                    .as_ref()
                    .map(|r| (0..r.len()).map(|_| OnceLock::new()).collect()),
                failures: AtomicUsize::new(0),
            };
            self.inner = Arc::new(copy);
        }
        Arc::get_mut(&mut self.inner).expect("unique after rebuild")
    }

    /// Keep decoded images in memory (at long side `imgsz`: 1.2 MB each at 640) so later
    /// epochs skip JPEG decoding, like ultralytics' `cache=ram`.
    pub fn with_ram_cache(mut self, on: bool) -> Self {
        let n = self.inner.dataset.len();
        self.inner_mut().ram = on.then(|| (0..n).map(|_| OnceLock::new()).collect());
        self
    }

    /// Batches built ahead of the consumer (0: build on demand in `next`).
    pub fn with_prefetch(mut self, batches: usize) -> Self {
        self.inner_mut().prefetch = batches;
        self
    }

    /// New augmentation settings (e.g. mosaic off for the last epochs, ultralytics' close_mosaic).
    pub fn set_augment(&mut self, augment: AugmentConfig) -> Result<(), LoaderError> {
        augment.validate()?;
        let imgsz = self.inner.imgsz;
        self.inner_mut().augmenter = Augmenter::new(augment, imgsz);
        Ok(())
    }

    /// The augmentation settings in use.
    pub fn augment(&self) -> &AugmentConfig {
        self.inner.augmenter.cfg()
    }

    /// The dataset it draws from.
    pub fn dataset(&self) -> &Dataset {
        &self.inner.dataset
    }

    /// Side of the square batch images, pixels.
    pub fn imgsz(&self) -> u32 {
        self.inner.imgsz
    }

    /// Images per batch.
    pub fn batch_size(&self) -> usize {
        self.inner.batch_size
    }

    /// Batches per epoch (the last may be smaller).
    pub fn len(&self) -> usize {
        self.inner.dataset.len().div_ceil(self.inner.batch_size)
    }

    /// True when there is no batch (never, for a loader that was built).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Images that failed to decode so far (each replaced by a grey image without boxes and
    /// reported once on stderr).
    pub fn failures(&self) -> usize {
        self.inner.failures.load(Ordering::Relaxed)
    }

    /// Dataset indices of `epoch` in batch order.
    pub fn order(&self, epoch: usize) -> Vec<usize> {
        self.inner.order(epoch)
    }

    /// Batch `b` of `epoch`, built now (in parallel over its samples).
    pub fn batch(&self, epoch: usize, b: usize) -> Batch {
        let order = self.inner.order(epoch);
        self.inner.make_batch(epoch, &order, b)
    }

    /// The batches of `epoch`, built in parallel and prefetched on a background thread.
    /// Dropping the iterator early stops the thread.
    pub fn epoch(&self, epoch: usize) -> EpochIter {
        let inner = self.inner.clone();
        let n = self.len();
        if inner.prefetch == 0 {
            return EpochIter {
                rx: None,
                handle: None,
                sync: Some((inner.clone(), inner.order(epoch), epoch, 0, n)),
            };
        }
        let (tx, rx) = sync_channel(inner.prefetch);
        let handle = std::thread::Builder::new()
            .name("citrus-loader".into())
            .spawn(move || {
                let order = inner.order(epoch);
                for b in 0..n {
                    if tx.send(inner.make_batch(epoch, &order, b)).is_err() {
                        break;
                    }
                }
            })
            .ok();
        match handle {
            Some(h) => EpochIter {
                rx: Some(rx),
                handle: Some(h),
                sync: None,
            },
            // No thread to be had: build on demand instead.
            None => EpochIter {
                rx: None,
                handle: None,
                sync: Some((self.inner.clone(), self.inner.order(epoch), epoch, 0, n)),
            },
        }
    }
}

/// Iterator over one epoch's batches.
pub struct EpochIter {
    rx: Option<Receiver<Batch>>,
    handle: Option<JoinHandle<()>>,
    sync: Option<(Arc<Inner>, Vec<usize>, usize, usize, usize)>,
}

impl Iterator for EpochIter {
    type Item = Batch;
    fn next(&mut self) -> Option<Batch> {
        if let Some((inner, order, epoch, b, n)) = &mut self.sync {
            if *b >= *n {
                return None;
            }
            *b += 1;
            return Some(inner.make_batch(*epoch, order, *b - 1));
        }
        match self.rx.as_ref()?.recv() {
            Ok(b) => Some(b),
            Err(_) => {
                self.rx = None;
                // The producer ended: normally, or by a panic that must not pass silently.
                if let Some(h) = self.handle.take()
                    && let Err(p) = h.join()
                {
                    std::panic::resume_unwind(p);
                }
                None
            }
        }
    }
}

impl Drop for EpochIter {
    fn drop(&mut self) {
        self.rx = None; // unblocks the producer's send
        if let Some(h) = self.handle.take() {
            let _ = h.join();
        }
    }
}

impl Inner {
    fn order(&self, epoch: usize) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.dataset.len()).collect();
        if self.shuffle && self.mode == Mode::Train {
            shuffle(
                &mut order,
                &mut rng_for(self.seed, &[epoch as u64, u64::MAX]),
            );
        }
        order
    }

    /// Sample `i` decoded at full size; a grey stand-in without boxes (reported once on
    /// stderr) when the file no longer decodes.
    fn decode(&self, i: usize) -> AugSample {
        let s = &self.dataset.samples[i];
        match open_rgb(&s.image) {
            Ok(img) => AugSample::from_labels(img, &s.labels),
            Err(e) => {
                self.failures.fetch_add(1, Ordering::Relaxed);
                eprintln!("warning: {e}; using a blank image without boxes");
                AugSample {
                    image: RgbImage::from_pixel(s.width.max(1), s.height.max(1), Rgb([114; 3])),
                    boxes: Vec::new(),
                }
            }
        }
    }

    /// Sample `i` resized so its long side is `imgsz`, with its boxes.
    fn load_resized(&self, i: usize) -> AugSample {
        let make = || {
            let s = self.decode(i);
            if s.image.width().max(s.image.height()) == self.imgsz {
                return Arc::new(s); // already at size: no copy
            }
            let (image, r) = resize_long_side(&s.image, self.imgsz);
            let boxes = s
                .boxes
                .iter()
                .map(|b| PixBox {
                    class: b.class,
                    b: b.b.map(|v| v * r),
                })
                .collect();
            Arc::new(AugSample { image, boxes })
        };
        match &self.ram {
            Some(cache) => cache[i].get_or_init(make).as_ref().clone(),
            None => Arc::unwrap_or_clone(make()),
        }
    }

    fn make_batch(&self, epoch: usize, order: &[usize], b: usize) -> Batch {
        let s = self.imgsz as usize;
        let plane = s * s;
        let idx: Vec<usize> = order
            .iter()
            .skip(b * self.batch_size)
            .take(self.batch_size)
            .copied()
            .collect();
        let mut images = vec![0f32; idx.len() * 3 * plane];
        let n = self.dataset.len();
        let per: Vec<(AugSample, Option<Letterbox>)> = images
            .par_chunks_mut(3 * plane)
            .zip(idx.par_iter())
            .map(|(chunk, &i)| {
                let (sample, lb) = match self.mode {
                    Mode::Train => {
                        let mut rng = rng_for(self.seed, &[epoch as u64, i as u64]);
                        let load = |j: usize| self.load_resized(j);
                        (self.augmenter.train(i, n, &load, &mut rng), None)
                    }
                    Mode::Val => {
                        let (out, lb) = self.augmenter.validation(self.decode(i));
                        (out, Some(lb))
                    }
                };
                to_chw(&sample.image, chunk);
                (
                    AugSample {
                        image: RgbImage::new(0, 0),
                        boxes: sample.boxes,
                    },
                    lb,
                )
            })
            .collect();
        let mut targets = Vec::new();
        let mut letterboxes = Vec::new();
        for (bi, (sample, lb)) in per.into_iter().enumerate() {
            let sz = self.imgsz as f32;
            for p in sample.boxes {
                targets.push(Target {
                    batch_index: bi,
                    class: p.class,
                    cx: (p.b[0] + p.b[2]) / 2.0 / sz,
                    cy: (p.b[1] + p.b[3]) / 2.0 / sz,
                    w: (p.b[2] - p.b[0]) / sz,
                    h: (p.b[3] - p.b[1]) / sz,
                });
            }
            letterboxes.extend(lb);
        }
        Batch {
            images,
            batch_size: idx.len(),
            height: s,
            width: s,
            targets,
            paths: idx
                .iter()
                .map(|&i| self.dataset.samples[i].image.clone())
                .collect(),
            indices: idx,
            letterboxes,
        }
    }
}

/// HWC u8 to CHW f32 in 0..1.
fn to_chw(img: &RgbImage, out: &mut [f32]) {
    let plane = (img.width() * img.height()) as usize;
    let (r, rest) = out.split_at_mut(plane);
    let (g, b) = rest.split_at_mut(plane);
    for (k, px) in img.as_raw().chunks_exact(3).enumerate() {
        r[k] = px[0] as f32 * (1.0 / 255.0);
        g[k] = px[1] as f32 * (1.0 / 255.0);
        b[k] = px[2] as f32 * (1.0 / 255.0);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dataset::Sample;
    use crate::imageio::save_rgb;
    use crate::label::Label;

    /// `n` images with one red square each, written as PNG.
    fn square_dataset(name: &str, n: usize) -> (Dataset, PathBuf) {
        let d = crate::testutil::tmpdir(name);
        let mut samples = Vec::new();
        for i in 0..n {
            let (w, h) = if i % 2 == 0 { (200, 150) } else { (120, 160) };
            let mut img = RgbImage::from_pixel(w, h, Rgb([60, 140, 60]));
            let (x0, y0) = (10 + i as u32 * 7 % 50, 20 + i as u32 * 3 % 40);
            for y in y0..y0 + 40 {
                for x in x0..x0 + 50 {
                    img.put_pixel(x, y, Rgb([250, 10, 10]));
                }
            }
            let p = d.join(format!("{i}.png"));
            save_rgb(&img, &p, 90).unwrap();
            let l = Label::from_xyxy(
                0,
                [
                    x0 as f32 / w as f32,
                    y0 as f32 / h as f32,
                    (x0 + 50) as f32 / w as f32,
                    (y0 + 40) as f32 / h as f32,
                ],
            );
            samples.push(Sample {
                image: p,
                width: w,
                height: h,
                labels: vec![l],
            });
        }
        (
            Dataset {
                split: "train".into(),
                root: d.clone(),
                class_names: vec!["red".into()],
                samples,
            },
            d,
        )
    }

    #[test]
    fn batches_have_the_documented_layout() {
        let (ds, d) = square_dataset("layout", 5);
        let loader = Loader::new(ds, AugmentConfig::default(), 64, 2, 3, true).unwrap();
        assert_eq!(loader.len(), 3);
        let batches: Vec<Batch> = loader.epoch(0).collect();
        assert_eq!(batches.len(), 3);
        assert_eq!(
            batches.iter().map(|b| b.batch_size).collect::<Vec<_>>(),
            vec![2, 2, 1]
        );
        let mut seen: Vec<usize> = batches.iter().flat_map(|b| b.indices.clone()).collect();
        seen.sort();
        assert_eq!(seen, vec![0, 1, 2, 3, 4], "each sample once per epoch");
        for b in &batches {
            assert_eq!(b.images.len(), b.batch_size * 3 * 64 * 64);
            assert_eq!((b.height, b.width), (64, 64));
            assert!(b.images.iter().all(|v| (0.0..=1.0).contains(v)));
            assert!(b.letterboxes.is_empty());
            for t in &b.targets {
                assert!(t.batch_index < b.batch_size);
                assert!(
                    t.w > 0.0
                        && t.h > 0.0
                        && t.cx - t.w / 2.0 >= -1e-5
                        && t.cx + t.w / 2.0 <= 1.0 + 1e-5,
                    "{t:?}"
                );
            }
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn same_seed_same_batches_regardless_of_threads_and_prefetch() {
        let (ds, d) = square_dataset("determinism", 6);
        let cfg = AugmentConfig {
            mixup: 0.3,
            ..AugmentConfig::default()
        };
        let a = Loader::new(ds.clone(), cfg.clone(), 64, 3, 11, true).unwrap();
        let b = Loader::new(ds.clone(), cfg.clone(), 64, 3, 11, true)
            .unwrap()
            .with_prefetch(0)
            .with_ram_cache(true);
        let ea: Vec<Batch> = a.epoch(2).collect();
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(1)
            .build()
            .unwrap();
        let eb: Vec<Batch> = pool.install(|| b.epoch(2).collect());
        assert_eq!(ea, eb, "byte for byte");
        // Another epoch or seed differs.
        let e3: Vec<Batch> = a.epoch(3).collect();
        assert_ne!(ea, e3);
        let c = Loader::new(ds, cfg, 64, 3, 12, true).unwrap();
        assert_ne!(ea, c.epoch(2).collect::<Vec<_>>());
        // Dropping an epoch early does not hang.
        let mut it = a.epoch(0);
        assert!(it.next().is_some());
        drop(it);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn validation_letterboxes_and_maps_back() {
        let (ds, d) = square_dataset("val", 3);
        let loader = Loader::validation(ds.clone(), 96, 2).unwrap();
        let batches: Vec<Batch> = loader.epoch(0).collect();
        assert_eq!(batches[0].indices, vec![0, 1]);
        for b in &batches {
            assert_eq!(b.letterboxes.len(), b.batch_size);
            for t in &b.targets {
                let lb = b.letterboxes[t.batch_index];
                let s = 96.0;
                let px = [
                    (t.cx - t.w / 2.0) * s,
                    (t.cy - t.h / 2.0) * s,
                    (t.cx + t.w / 2.0) * s,
                    (t.cy + t.h / 2.0) * s,
                ];
                let back = lb.to_original(px);
                let orig = &ds.samples[b.indices[t.batch_index]];
                let [x1, y1, x2, y2] = orig.labels[0].xyxy();
                let want = [
                    x1 * orig.width as f32,
                    y1 * orig.height as f32,
                    x2 * orig.width as f32,
                    y2 * orig.height as f32,
                ];
                for k in 0..4 {
                    assert!((back[k] - want[k]).abs() < 0.01, "{back:?} vs {want:?}");
                }
            }
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn unreadable_image_becomes_blank_not_a_panic() {
        let (ds, d) = square_dataset("broken", 2);
        std::fs::write(&ds.samples[1].image, b"broken").unwrap();
        let loader = Loader::new(ds, AugmentConfig::none(), 64, 2, 0, false).unwrap();
        let b = loader.batch(0, 0);
        assert_eq!(b.batch_size, 2);
        assert!(loader.failures() >= 1);
        assert!(
            b.targets.iter().all(|t| t.batch_index == 0),
            "{:?}",
            b.targets
        );
        assert!(Loader::new(Dataset::default(), AugmentConfig::none(), 64, 2, 0, false).is_err());
        let _ = std::fs::remove_dir_all(&d);
    }
}
