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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::DataConfig;
    use crate::testutil::{shared_dataset, tmpdir};
    use crate::imageio::save_rgb;
    use image::RgbImage;

    /// A small dataset with one problem of each kind; returns the yaml path.
    fn broken_dataset(d: &Path) -> PathBuf {
        std::fs::create_dir_all(d.join("images")).unwrap();
        std::fs::create_dir_all(d.join("labels")).unwrap();
        let img = RgbImage::from_pixel(64, 64, image::Rgb([10, 200, 30]));
        let rows: &[(&str, Option<&str>)] = &[
            ("ok", Some("0 0.5 0.5 0.2 0.2\n1 0.2 0.2 0.1 0.1\n")),
            ("background", None),
            ("empty", Some("\n")),
            ("fields", Some("0 0.5 0.5 0.2\n")),
            ("nan", Some("0 0.5 x 0.2 0.2\n")),
            ("class", Some("7 0.5 0.5 0.2 0.2\n")),
            ("far", Some("0 1.5 0.5 0.2 0.2\n")),
            ("clip", Some("0 0.95 0.5 0.11 0.2\n")),
            ("zero", Some("0 0.5 0.5 0.0 0.2\n0 0.3 0.3 0.1 0.1\n")),
            ("dup", Some("0 0.5 0.5 0.2 0.2\n0 0.5 0.5 0.2 0.2\n")),
        ];
        let mut list = String::new();
        for (name, label) in rows {
            save_rgb(&img, &d.join(format!("images/{name}.png")), 90).unwrap();
            if let Some(l) = label {
                std::fs::write(d.join(format!("labels/{name}.txt")), l).unwrap();
            }
            list.push_str(&format!("images/{name}.png\n"));
        }
        std::fs::write(d.join("images/corrupt.jpg"), b"\xFF\xD8garbage").unwrap();
        list.push_str("images/corrupt.jpg\nimages/missing.jpg\nimages/ok.png\n");
        std::fs::write(d.join("train.txt"), list).unwrap();
        std::fs::write(
            d.join("data.yaml"),
            "path: .\ntrain: train.txt\nval: images\nnames: [a, b]\n",
        )
        .unwrap();
        d.join("data.yaml")
    }

    #[test]
    fn check_reports_every_problem_and_keeps_the_rest() {
        let d = tmpdir("broken");
        let yaml = broken_dataset(&d);
        let cfg = DataConfig::from_yaml(&yaml).unwrap();
        let opts = LoadOptions {
            cache: CacheMode::Off,
            ..Default::default()
        };
        let (ds, r) = cfg.split_with("train", &opts).unwrap();
        println!("{r}");
        // 10 png + corrupt + missing (duplicate ok.png is not counted again)
        assert_eq!(r.images, 12, "{r}");
        assert_eq!(
            r.skipped, 6,
            "fields, nan, class, far, corrupt, missing: {r}"
        );
        assert_eq!(r.kept, 6);
        assert_eq!(ds.len(), 6);
        assert_eq!(r.backgrounds, 1);
        assert_eq!(r.empty, 1);
        assert_eq!(r.fixed, 3, "clip, zero, dup");
        assert_eq!(r.boxes, 2 + 1 + 1 + 1);
        let text = r.to_string();
        for want in [
            "labels/fields.txt:1: expected 5 fields",
            "labels/nan.txt:1:",
            "labels/class.txt:1: class id 7 out of range",
            "labels/far.txt:1:",
            "labels/clip.txt:1:",
            "labels/zero.txt:1: zero-size",
            "labels/dup.txt:2: duplicate of line 1",
            "images/corrupt.jpg:",
            "train.txt:12: image",
            "train.txt:13: image",
        ] {
            assert!(text.contains(want), "missing {want:?} in\n{text}");
        }
        // The folder split finds the same 11 files (sorted), no list issues.
        let (ds2, r2) = cfg.split_with("val", &opts).unwrap();
        assert_eq!(r2.images, 11);
        assert_eq!(ds2.len(), 6);
        assert!(cfg.split("test").is_err());
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn cache_hit_gives_same_result_and_sees_changes() {
        let d = tmpdir("cache");
        let yaml = broken_dataset(&d);
        let cfg = DataConfig::from_yaml(&yaml).unwrap();
        let cache_dir = d.join("cache");
        let opts = LoadOptions {
            cache: CacheMode::Dir(cache_dir.clone()),
            ..Default::default()
        };
        let (ds1, r1) = cfg.split_with("train", &opts).unwrap();
        assert!(!r1.from_cache);
        let (ds2, r2) = cfg.split_with("train", &opts).unwrap();
        assert!(r2.from_cache, "{:?}", r2.notes);
        assert_eq!(ds1, ds2);
        assert_eq!(r1.issues, r2.issues);
        assert_eq!(
            r1.summary().replace(" (from cache)", ""),
            r2.summary().replace(" (from cache)", "")
        );
        // Editing a label file (size changes) invalidates the cache.
        std::fs::write(d.join("labels/fields.txt"), "0 0.5 0.5 0.2 0.2\n").unwrap();
        let (ds3, r3) = cfg.split_with("train", &opts).unwrap();
        assert!(!r3.from_cache);
        assert_eq!(ds3.len(), ds1.len() + 1);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn missing_split_source_is_an_error_naming_it() {
        let d = tmpdir("nosrc");
        std::fs::write(d.join("data.yaml"), "train: nothere.txt\nnames: [a]\n").unwrap();
        let e = DataConfig::from_yaml(d.join("data.yaml"))
            .unwrap()
            .split("train")
            .unwrap_err();
        let msg = format!("{e:#}");
        assert!(
            msg.contains("nothere.txt") && msg.contains("data.yaml"),
            "{msg}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn applebbch81_loads_as_it_is() {
        let Some(yaml) = shared_dataset("applebbch81") else {
            return;
        };
        let cfg = DataConfig::from_yaml(&yaml).unwrap();
        assert_eq!(cfg.class_names, vec!["apple"]);
        let opts = LoadOptions {
            cache: CacheMode::Off,
            ..Default::default()
        };
        let mut total = 0;
        for (split, n) in [("train", 1284), ("val", 192), ("test", 181)] {
            let (ds, r) = cfg.split_with(split, &opts).unwrap();
            println!("{}", r.summary());
            assert_eq!(r.images, n);
            assert_eq!(r.skipped, 0, "{r}");
            assert!(ds.num_boxes() > ds.len(), "{}", r.summary());
            assert!(ds.samples.iter().all(|s| s.width == 640 && s.height == 640));
            total += ds.len();
        }
        assert_eq!(total, 1657);
    }

    #[test]
    fn orangefruitnet_samples_load() {
        let Some(yaml) = shared_dataset("orangefruitnet-samples") else {
            return;
        };
        let cfg = DataConfig::from_yaml(&yaml).unwrap();
        let (ds, r) = cfg
            .split_with(
                "test",
                &LoadOptions {
                    cache: CacheMode::Off,
                    full_decode: true,
                    ..Default::default()
                },
            )
            .unwrap();
        println!("{r}");
        assert_eq!(ds.len(), 5);
        assert_eq!(ds.num_boxes(), 132);
        assert!(ds.samples.iter().all(|s| s.width == 4032));
    }
}
