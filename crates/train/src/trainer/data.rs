//! The trainer's data: the run's dataset (the built-in synthetic orchard or a yaml), its
//! splits, and the anchors' fit to the training boxes.

use std::path::{Path, PathBuf};

use citrus_data::{DataConfig, Dataset};

use crate::config::RunConfig;
use crate::error::Error;
use citrus_core::fs::write_atomic;

/// The dataset of a run: the built-in synthetic orchard (generated on first use) or a yaml.
pub fn resolve_data(cfg: &RunConfig) -> Result<PathBuf, Error> {
    let t = &cfg.train;
    if t.data != "synthetic" {
        return Ok(PathBuf::from(&t.data));
    }
    let s = &t.synth;
    let yaml = s.dir.join("data.yaml");
    let stamp = s.dir.join("synth.json");
    let want = serde_json::to_string(s)?;
    if yaml.exists() && std::fs::read_to_string(&stamp).ok().as_deref() == Some(want.as_str()) {
        return Ok(yaml);
    }
    eprintln!(
        "Generating the synthetic orchard: {} images (seed {}) in {}",
        s.images,
        s.seed,
        s.dir.display()
    );
    if s.dir.exists() {
        std::fs::remove_dir_all(&s.dir).map_err(|source| Error::Clear {
            path: s.dir.clone(),
            source,
        })?;
    }
    let summary = citrus_data::synth::write_dataset(
        &s.dir,
        &citrus_data::synth::SynthOptions {
            images: s.images,
            seed: s.seed,
            val_fraction: s.val_fraction,
            test_fraction: s.test_fraction,
            ..Default::default()
        },
    )?;
    eprintln!(
        "  {} train / {} val / {} test images, {} labelled fruit",
        summary.train, summary.val, summary.test, summary.labelled
    );
    write_atomic(&stamp, want.as_bytes())?;
    Ok(yaml)
}

/// Skipped samples named when a split loads; the rest are counted.
const SKIPPED_SHOWN: usize = 10;

/// One split of the dataset, refusing an empty one.
pub fn load_split(yaml: &Path, split: &str) -> Result<Dataset, Error> {
    let dc = DataConfig::from_yaml(yaml)?;
    let (ds, report) = dc.split(split)?;
    // A sample left out is named with its reason (the first few), not only counted.
    let skipped: Vec<_> = report
        .issues
        .iter()
        .filter(|i| i.action == citrus_data::report::Action::Skipped)
        .collect();
    for issue in skipped.iter().take(SKIPPED_SHOWN) {
        eprintln!("  {issue}");
    }
    if skipped.len() > SKIPPED_SHOWN {
        eprintln!(
            "  ... and {} more skipped (`dataset check` lists them all)",
            skipped.len() - SKIPPED_SHOWN
        );
    }
    eprintln!("{split}: {}", report.summary());
    if ds.is_empty() {
        return Err(Error::EmptySplit {
            split: split.to_string(),
            yaml: yaml.to_path_buf(),
        });
    }
    Ok(ds)
}

/// The held-out test split, when the dataset has a non-empty one.
pub fn test_split(yaml: &Path) -> Result<Option<Dataset>, Error> {
    let dc = DataConfig::from_yaml(yaml)?;
    Ok(match dc.split_names().contains(&"test") {
        true => Some(dc.split("test")?.0).filter(|ds| !ds.is_empty()),
        false => None,
    })
}

/// Replaces the anchors with k-means++ ones when the config's cannot reach the training boxes
/// (best possible recall under 0.98, YOLOv5's check_anchors).
pub fn autoanchor(cfg: &mut RunConfig, train: &Dataset) {
    let current: Vec<[f32; 2]> = cfg.model.anchors.iter().flatten().copied().collect();
    let opts = citrus_data::anchors::KMeansOptions {
        seed: cfg.train.seed,
        ..Default::default()
    };
    let (now, new) =
        citrus_data::anchors::auto_anchors(train, cfg.train.imgsz as u32, &current, &opts);
    match new {
        None => eprintln!(
            "autoanchor: anchors fit (BPR {:.3}, avg IoU {:.3})",
            now.bpr, now.avg_iou
        ),
        Some(new) => {
            eprintln!(
                "autoanchor: BPR {:.3} -> {:.3}, avg IoU {:.3} -> {:.3} with k-means++ anchors {:?}",
                now.bpr, new.bpr, now.avg_iou, new.avg_iou, new.anchors
            );
            cfg.model.anchors = new.anchors.chunks(3).map(|c| [c[0], c[1], c[2]]).collect();
        }
    }
}
