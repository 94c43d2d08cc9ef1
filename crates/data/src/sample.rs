//! The in-memory dataset types every reader produces and every consumer reads: a [`Sample`]
//! (one image and its boxes) and a [`Dataset`] (a checked split). They sit at the bottom of
//! the crate so that the readers (YOLO, COCO, VOC), the cache and the loader all depend on
//! them and never on each other.

use crate::label::Label;
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// One image and its boxes. `width`/`height` are the image size in pixels as shown (EXIF
/// orientation applied), read from the header at check time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    /// The image file.
    pub image: PathBuf,
    /// Width in pixels, as shown.
    pub width: u32,
    /// Height in pixels, as shown.
    pub height: u32,
    /// Its boxes, normalised to the image size.
    pub labels: Vec<Label>,
}

/// A checked split: every sample's image was readable and its labels valid (or repaired).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dataset {
    /// Split name ("train", "val", ...).
    pub split: String,
    /// Dataset root (the yaml's `path`), where converted or derived files are anchored.
    pub root: PathBuf,
    /// Class names, index = class id.
    pub class_names: Vec<String>,
    /// The samples, in the order the split lists them.
    pub samples: Vec<Sample>,
}

impl Dataset {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// True when the split kept no sample.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// Number of classes (`class_names.len()`).
    pub fn num_classes(&self) -> usize {
        self.class_names.len()
    }

    /// Boxes over all samples.
    pub fn num_boxes(&self) -> usize {
        self.samples.iter().map(|s| s.labels.len()).sum()
    }

    /// The samples at `indices` (in that order), same classes. Indices past the end are
    /// left out rather than panicking.
    pub fn subset(&self, indices: &[usize]) -> Dataset {
        Dataset {
            split: self.split.clone(),
            root: self.root.clone(),
            class_names: self.class_names.clone(),
            samples: indices
                .iter()
                .filter_map(|&i| self.samples.get(i).cloned())
                .collect(),
        }
    }
}
