//! Loading a YOLO split: resolve the image list (folders, list files, single images), check
//! every sample in parallel (or take the results from the label cache), report.
//!
//! The dataset types live in [`crate::sample`] and the per-sample check in [`crate::check`];
//! both are re-exported here so `citrus_data::dataset::{Dataset, LoadOptions, ...}` keep working.

use crate::cache;
use crate::check::{Status, Verified, assemble, verify_sample};
use crate::error::DatasetError;
use crate::imageio::{ImageLimits, is_image_path};
use crate::report::{Action, CheckReport, Issue};
use crate::textfile::read_text;
use rayon::prelude::*;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

pub use crate::check::{CacheMode, LoadOptions};
pub use crate::sample::{Dataset, Sample};

/// One image entry of a split and where it was listed (list file and 1-based line).
#[derive(Debug, Clone)]
struct Entry {
    image: PathBuf,
    listed_at: Option<(PathBuf, usize)>,
}

/// Resolves a split's sources (folders, list files, single images) to image entries.
/// A missing source is an error; a missing image named by a list file is an issue.
fn resolve_entries(
    sources: &[PathBuf],
    root: &Path,
    issues: &mut Vec<Issue>,
) -> Result<Vec<Entry>, DatasetError> {
    let mut out = Vec::new();
    for src in sources {
        if src.is_dir() {
            let mut found = Vec::new();
            walk_images(src, &mut found).map_err(|e| DatasetError::read(src, e))?;
            found.sort();
            if found.is_empty() {
                return Err(DatasetError::NoImages { path: src.clone() });
            }
            out.extend(found.into_iter().map(|image| Entry {
                image,
                listed_at: None,
            }));
        } else if src.is_file() && is_image_path(src) {
            out.push(Entry {
                image: src.clone(),
                listed_at: None,
            });
        } else if src.is_file() {
            let text = read_text(src)?;
            let list_dir = src.parent().unwrap_or(Path::new("."));
            for (i, line) in text.lines().enumerate() {
                let entry = line.trim();
                if entry.is_empty() || entry.starts_with('#') {
                    continue;
                }
                let p = PathBuf::from(entry);
                // Entries are relative to the dataset root; a list kept elsewhere may name
                // paths relative to itself, so that is tried second.
                let image = if p.is_absolute() {
                    p
                } else {
                    let a = root.join(&p);
                    let b = list_dir.join(&p);
                    if !a.exists() && b.exists() { b } else { a }
                };
                if !image.is_file() {
                    let what = if image.exists() {
                        "is not a regular file"
                    } else {
                        "not found"
                    };
                    issues.push(Issue::new(
                        src,
                        Some(i + 1),
                        format!("image {} {what}", image.display()),
                        Action::Skipped,
                    ));
                    continue;
                }
                out.push(Entry {
                    image,
                    listed_at: Some((src.clone(), i + 1)),
                });
            }
        } else {
            return Err(DatasetError::SourceMissing { path: src.clone() });
        }
    }
    // The same image twice would be trained on twice per epoch and counted twice in mAP.
    let mut seen: HashMap<PathBuf, Option<(PathBuf, usize)>> = HashMap::new();
    let mut unique = Vec::with_capacity(out.len());
    for e in out {
        let key = e.image.clone();
        if let Some(first) = seen.get(&key) {
            let (file, line) = e
                .listed_at
                .clone()
                .map(|(f, l)| (f, Some(l)))
                .unwrap_or((e.image.clone(), None));
            let where_first = first
                .as_ref()
                .map(|(f, l)| format!(" (first at {}:{l})", f.display()))
                .unwrap_or_default();
            issues.push(Issue::new(
                file,
                line,
                format!(
                    "image {} listed twice{where_first}, kept once",
                    key.display()
                ),
                Action::Warned,
            ));
            continue;
        }
        seen.insert(key, e.listed_at.clone());
        unique.push(e);
    }
    Ok(unique)
}

/// Every image below `dir`. Symlinked folders are followed, each real folder once, so a
/// link loop (`images/again -> ..`) cannot recurse forever.
fn walk_images(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    let mut seen = std::collections::HashSet::new();
    walk(dir, out, &mut seen)
}

fn walk(
    dir: &Path,
    out: &mut Vec<PathBuf>,
    seen: &mut std::collections::HashSet<PathBuf>,
) -> std::io::Result<()> {
    if !seen.insert(std::fs::canonicalize(dir)?) {
        return Ok(());
    }
    for entry in std::fs::read_dir(dir)? {
        let p = entry?.path();
        if p.is_dir() {
            walk(&p, out, seen)?;
        } else if is_image_path(&p) {
            out.push(p);
        }
    }
    Ok(())
}

/// Loads one YOLO split: resolve `sources`, check each sample (in parallel, or from the label
/// cache when no file changed), and report. Errors only for problems of the split as a whole
/// (a missing folder or list file); per-sample problems go to the report.
pub fn load_yolo_split(
    split: &str,
    sources: &[PathBuf],
    root: &Path,
    class_names: &[String],
    opts: &LoadOptions,
) -> Result<(Dataset, CheckReport), DatasetError> {
    if class_names.is_empty() {
        return Err(DatasetError::invalid(root, "no class names"));
    }
    // Resolved once: a bad limit setting is one error, not one issue per image.
    let limits = ImageLimits::from_env()?;
    let mut list_issues = Vec::new();
    let entries = resolve_entries(sources, root, &mut list_issues)?;
    let images: Vec<PathBuf> = entries.iter().map(|e| e.image.clone()).collect();
    let mut notes = Vec::new();
    let nc = class_names.len();
    let key = cache::cache_key(&images, nc, opts, &limits);
    let cached = cache::load(split, &images, key, &opts.cache, &mut notes);
    let from_cache = cached.is_some();
    let verified = match cached {
        Some(v) => v,
        None => {
            let v: Vec<Verified> = images
                .par_iter()
                .map(|p| verify_sample(p, nc, opts, &limits))
                .collect();
            cache::store(split, &images, key, &v, &opts.cache, &mut notes);
            v
        }
    };
    let mut report = assemble(split, list_issues, verified.iter());
    report.notes = notes;
    report.from_cache = from_cache;
    let samples = verified
        .into_iter()
        .filter(|v| v.status != Status::Skipped)
        .map(|v| Sample {
            image: v.image,
            width: v.size.0,
            height: v.size.1,
            labels: v.labels,
        })
        .collect();
    let ds = Dataset {
        split: split.to_string(),
        root: root.to_path_buf(),
        class_names: class_names.to_vec(),
        samples,
    };
    Ok((ds, report))
}
