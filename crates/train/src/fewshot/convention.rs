//! The grower's labelling convention, taught to the mix too (`[fewshot] match_convention`).
//!
//! Every grower draws boxes their own way: the held-back drone grove's labels are 1.32x the
//! side of the fruit the detector finds. The source images mixed in beside a grower's few
//! photos keep the model from forgetting, but their labels follow the source's convention,
//! so they also pull every box back to it: with 240 applebbch81 images beside three photos
//! relabelled 1.32x, the fine-tuned boxes stay 1.18x too small (benches/citrus/
//! kshot-curves.md). Here the start model measures both conventions (the median label side
//! over matched prediction side, as `metrics.json`'s `box_ratio_median`) on the run's
//! labelled photos and on the mix images, and the mix's boxes are scaled about their centres
//! by the quotient, so all the run's labels draw fruit the grower's way.

use std::path::{Path, PathBuf};

use citrus_core::geometry::{clip, xywh_to_xyxy};
use citrus_data::label::format_labels;
use citrus_data::{Dataset, Label, open_rgb};
use citrus_infer::{Predictor, TileConfig};
use citrus_metrics::{EvalConfig, Evaluator};
use serde::{Deserialize, Serialize};

use super::{FewShotError, Mix};
use crate::validator::{ground_truth, validate_tiled};

/// Fewer matches than this on either side leave the mix as it is: a median of a handful of
/// boxes is noise.
pub const MIN_MATCHES: usize = 8;

/// The scale applied to the mix's boxes is kept within `1 / MAX_SCALE ..= MAX_SCALE`: a
/// larger measured shift is more likely a failed detection than a convention.
pub const MAX_SCALE: f64 = 2.0;

/// Both conventions as the start model saw them, and what was done to the mix.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Convention {
    /// Median label side / prediction side on the run's labelled photos (matches at IoU 0.3).
    pub grower_ratio: Option<f64>,
    /// Its matches.
    pub grower_matches: usize,
    /// The same on the mix images.
    pub source_ratio: Option<f64>,
    /// Its matches.
    pub source_matches: usize,
    /// `grower_ratio / source_ratio` within [`MAX_SCALE`]: every mix box's side was scaled by
    /// this about its centre; 1 when either side had fewer than [`MIN_MATCHES`] matches.
    pub scale: f64,
}

impl Convention {
    /// Measures both conventions with `p` (the start model): the photos `train` of `photos`
    /// detected with `tiling` (as the run's held-out photos will be), each mix image whole.
    pub fn measure(
        p: &mut Predictor,
        photos: &Dataset,
        train: &[usize],
        tiling: &TileConfig,
        mix: &Mix,
    ) -> Result<Self, FewShotError> {
        let names = photos.class_names.clone();
        let mut grower = Evaluator::with_config(names.clone(), EvalConfig::default());
        validate_tiled(p, photos, train, tiling, 300, &mut [&mut grower])?;
        let g = grower.summary().explain;

        let source_ds = Dataset {
            samples: mix.samples.clone(),
            class_names: names.clone(),
            ..Dataset::default()
        };
        let mut source = Evaluator::with_config(names, EvalConfig::default());
        for (i, s) in source_ds.samples.iter().enumerate() {
            // A mix image that no longer decodes is trained on as the loader decides; here it
            // only gives no match.
            let Ok(img) = open_rgb(&s.image) else {
                continue;
            };
            let dets = p.predict(&img)?;
            source.add_image(&dets, &ground_truth(&source_ds, i));
        }
        let s = source.summary().explain;
        let scale = match (g.box_ratio_median, s.box_ratio_median) {
            (Some(gr), Some(sr))
                if g.matched30 >= MIN_MATCHES && s.matched30 >= MIN_MATCHES && sr > 0.0 =>
            {
                (gr / sr).clamp(1.0 / MAX_SCALE, MAX_SCALE)
            }
            _ => 1.0,
        };
        Ok(Self {
            grower_ratio: g.box_ratio_median,
            grower_matches: g.matched30,
            source_ratio: s.box_ratio_median,
            source_matches: s.matched30,
            scale,
        })
    }
}

/// A label's side scaled by `scale` about its centre, its corners clipped to the image;
/// `None` when nothing of it is left.
pub fn scaled(l: &Label, scale: f32) -> Option<Label> {
    let b = clip(
        &xywh_to_xyxy(&[l.cx, l.cy, l.w * scale, l.h * scale]),
        1.0,
        1.0,
    );
    (b[2] > b[0] && b[3] > b[1]).then(|| Label::from_xyxy(l.class, b))
}

/// The mix's images under `out/images/` (each a link to the source image, named
/// `<NNNNN>_<name>` so two sources' names never collide) with their boxes scaled by `scale`
/// in `out/labels/`. Returns the images' absolute paths, in the mix's order.
pub fn write_scaled_mix(mix: &Mix, scale: f64, out: &Path) -> Result<Vec<PathBuf>, FewShotError> {
    let (images, labels) = (out.join("images"), out.join("labels"));
    for d in [&images, &labels] {
        std::fs::create_dir_all(d).map_err(|source| FewShotError::MixCopy {
            path: d.clone(),
            source,
        })?;
    }
    let mut paths = Vec::with_capacity(mix.samples.len());
    for (i, s) in mix.samples.iter().enumerate() {
        let name = s
            .image
            .file_name()
            .map_or_else(|| "image".into(), |n| n.to_string_lossy().into_owned());
        let image = images.join(format!("{i:05}_{name}"));
        link_or_copy(&s.image, &image)?;
        let boxes: Vec<Label> = s
            .labels
            .iter()
            .filter_map(|l| scaled(l, scale as f32))
            .collect();
        let label = citrus_data::label::label_path_for(&image);
        citrus_core::fs::write_atomic(&label, format_labels(&boxes).as_bytes())?;
        // Listed absolute, as the sources' own images: relative lines of a list are the
        // tiles, read from the list's folder.
        paths.push(std::path::absolute(&image).unwrap_or(image));
    }
    Ok(paths)
}

/// `to` made to show `from`'s bytes: a symbolic link where the platform has them, else a
/// copy. An existing `to` (a run cut before and interrupted) is replaced.
fn link_or_copy(from: &Path, to: &Path) -> Result<(), FewShotError> {
    let err = |source| FewShotError::MixCopy {
        path: to.to_path_buf(),
        source,
    };
    if std::fs::symlink_metadata(to).is_ok() {
        std::fs::remove_file(to).map_err(err)?;
    }
    #[cfg(unix)]
    let made = std::os::unix::fs::symlink(from, to);
    #[cfg(not(unix))]
    let made = std::fs::copy(from, to).map(|_| ());
    made.map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;
    use citrus_data::Sample;

    #[test]
    fn a_box_is_scaled_about_its_centre_and_clipped_to_the_image() {
        let l = Label {
            class: 0,
            cx: 0.5,
            cy: 0.5,
            w: 0.2,
            h: 0.1,
        };
        let s = scaled(&l, 1.5).unwrap();
        assert!((s.cx - 0.5).abs() < 1e-6 && (s.cy - 0.5).abs() < 1e-6);
        assert!((s.w - 0.3).abs() < 1e-6 && (s.h - 0.15).abs() < 1e-6);
        // At the left border the scaled box loses what falls outside: x from 0 to 0.1.
        let edge = Label { cx: 0.05, ..l };
        let s = scaled(&edge, 1.5).unwrap();
        assert!(s.xyxy()[0].abs() < 1e-6);
        assert!((s.xyxy()[2] - 0.2).abs() < 1e-6, "{:?}", s.xyxy());
        // Shrunk, it stays inside.
        let s = scaled(&edge, 0.5).unwrap();
        assert!((s.w - 0.1).abs() < 1e-6);
    }

    #[test]
    fn a_scaled_mix_links_every_image_and_writes_its_scaled_labels() {
        let root = std::env::temp_dir().join(format!("citrus-convention-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&root);
        let src = root.join("src/images");
        std::fs::create_dir_all(&src).unwrap();
        let image = src.join("a.jpg");
        std::fs::write(&image, b"not decoded here").unwrap();
        let l = Label {
            class: 0,
            cx: 0.5,
            cy: 0.5,
            w: 0.2,
            h: 0.2,
        };
        let sample = Sample {
            image: image.clone(),
            width: 64,
            height: 64,
            labels: vec![l],
        };
        let mix = Mix {
            samples: vec![sample.clone(), sample],
            tile_repeat: 1,
            per_source: vec![2],
        };
        let out = root.join("mix");
        let paths = write_scaled_mix(&mix, 1.25, &out).unwrap();
        assert_eq!(paths.len(), 2);
        assert_ne!(
            paths[0], paths[1],
            "same names from two sources must not collide"
        );
        assert_eq!(std::fs::read(&paths[1]).unwrap(), b"not decoded here");
        let text = std::fs::read_to_string(out.join("labels/00001_a.txt")).unwrap();
        let want = scaled(&l, 1.25).unwrap();
        assert_eq!(text.trim(), want.to_row());
        assert!(text.contains("0.250000"), "{text}");
        // Written again over an interrupted cut: replaced, not an error.
        write_scaled_mix(&mix, 1.25, &out).unwrap();
        std::fs::remove_dir_all(&root).unwrap();
    }
}
