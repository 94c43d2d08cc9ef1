//! How one sample is checked and how a split's report is put together: the options of a
//! load ([`LoadOptions`], [`CacheMode`]) and the per-sample verdict (`Verified`) that the
//! label cache stores. Shared by `dataset` (which runs the checks) and `cache` (which stores
//! their results), so neither depends on the other's internals.

use crate::error::DatasetError;
use crate::imageio::{ImageLimits, check_image_with};
use crate::label::{Label, LabelCheck, MAX_LABEL_BYTES, label_path_for, parse_labels};
use crate::report::{Action, CheckReport, Issue};
use crate::textfile::read_text_within;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Where the label cache goes.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub enum CacheMode {
    /// Beside the labels folder when writable, else the user cache dir
    /// (`$CITRUS_CACHE_DIR`, `$XDG_CACHE_HOME/citrus`, `~/.cache/citrus`), else none.
    #[default]
    Auto,
    /// No cache: check every file on every load.
    Off,
    /// Only this folder.
    Dir(PathBuf),
}

/// How a split is loaded.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct LoadOptions {
    /// Label tolerances (clipping, minimum size).
    pub check: LabelCheck,
    /// Decode every image instead of only checking headers and end markers (slow).
    pub full_decode: bool,
    /// Where the label cache goes.
    pub cache: CacheMode,
}

/// How one sample came out of the check.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) enum Status {
    Labelled,
    Background,
    Empty,
    Skipped,
}

/// The check result of one image entry, which is also what the cache stores.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub(crate) struct Verified {
    pub image: PathBuf,
    pub size: (u32, u32),
    pub labels: Vec<Label>,
    pub status: Status,
    pub fixed: bool,
    pub issues: Vec<Issue>,
}

/// Checks one image (through the decode guard, under `limits`) and its label file.
pub(crate) fn verify_sample(
    image: &Path,
    nc: usize,
    opts: &LoadOptions,
    limits: &ImageLimits,
) -> Verified {
    let mut issues = Vec::new();
    let mut v = Verified {
        image: image.to_path_buf(),
        size: (0, 0),
        labels: Vec::new(),
        status: Status::Skipped,
        fixed: false,
        issues: Vec::new(),
    };
    let Some((w, h)) = check_image_with(image, opts.full_decode, limits, &mut issues) else {
        v.issues = issues;
        return v;
    };
    v.size = (w, h);
    let label_path = label_path_for(image);
    match read_text_within(&label_path, MAX_LABEL_BYTES) {
        Err(DatasetError::Read { err, .. }) if err.kind() == std::io::ErrorKind::NotFound => {
            v.status = Status::Background
        }
        Err(e) => issues.push(Issue::new(
            &label_path,
            None,
            format!("unreadable label file: {}", reason(&e)),
            Action::Skipped,
        )),
        Ok(text) => {
            let parsed = parse_labels(&text, &label_path, nc, w, h, &opts.check, &mut issues);
            if !parsed.reject {
                v.fixed = parsed.fixed;
                v.status = if parsed.labels.is_empty() {
                    Status::Empty
                } else {
                    Status::Labelled
                };
                v.labels = parsed.labels;
            }
        }
    }
    v.issues = issues;
    v
}

/// The message of a file error without the file name (the issue names it).
fn reason(e: &DatasetError) -> String {
    match e {
        DatasetError::Read { err, .. } => err.to_string(),
        DatasetError::Invalid { message, .. } => message.clone(),
        other => other.to_string(),
    }
}

/// Builds the report of a split from its per-sample results. `prior` are issues found before
/// the samples were checked (list files); a list entry whose image is missing counts as an
/// image entry that was skipped.
pub(crate) fn assemble<'a>(
    split: &str,
    prior: Vec<Issue>,
    verified: impl Iterator<Item = &'a Verified>,
) -> CheckReport {
    let mut r = CheckReport {
        split: split.to_string(),
        ..Default::default()
    };
    let missing = prior.iter().filter(|i| i.action == Action::Skipped).count();
    r.images += missing;
    r.skipped += missing;
    r.issues = prior;
    for v in verified {
        r.images += 1;
        match v.status {
            Status::Labelled => r.labelled += 1,
            Status::Background => r.backgrounds += 1,
            Status::Empty => r.empty += 1,
            Status::Skipped => r.skipped += 1,
        }
        if v.status != Status::Skipped {
            r.kept += 1;
            r.boxes += v.labels.len();
            if v.fixed {
                r.fixed += 1;
            }
        }
        r.issues.extend(v.issues.iter().cloned());
    }
    r
}
