//! A checked dataset split in memory (image paths, sizes and labels), and the loading of a YOLO
//! split: resolve the image list, check every sample in parallel, report, cache.

use crate::cache;
use crate::imageio::{check_image, is_image_path};
use crate::label::{Label, LabelCheck, label_path_for, parse_labels};
use crate::report::{Action, CheckReport, Issue};
use anyhow::{Context, Result, bail};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// One image and its boxes. `width`/`height` are the image size in pixels as shown (EXIF
/// orientation applied), read from the header at check time.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sample {
    pub image: PathBuf,
    pub width: u32,
    pub height: u32,
    pub labels: Vec<Label>,
}

/// A checked split: every sample's image was readable and its labels valid (or repaired).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Dataset {
    /// Split name ("train", "val", ...).
    pub split: String,
    /// Dataset root (the yaml's `path`), where converted or derived files are anchored.
    pub root: PathBuf,
    pub class_names: Vec<String>,
    pub samples: Vec<Sample>,
}

impl Dataset {
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    pub fn num_classes(&self) -> usize {
        self.class_names.len()
    }

    pub fn num_boxes(&self) -> usize {
        self.samples.iter().map(|s| s.labels.len()).sum()
    }

    /// The samples at `indices` (in that order), same classes.
    pub fn subset(&self, indices: &[usize]) -> Dataset {
        Dataset {
            samples: indices.iter().map(|&i| self.samples[i].clone()).collect(),
            ..self.clone_empty()
        }
    }

    fn clone_empty(&self) -> Dataset {
        Dataset {
            split: self.split.clone(),
            root: self.root.clone(),
            class_names: self.class_names.clone(),
            samples: Vec::new(),
        }
    }
}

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
    pub check: LabelCheck,
    /// Decode every image instead of only checking headers and end markers (slow).
    pub full_decode: bool,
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

/// Checks one image and its label file.
pub(crate) fn verify_sample(image: &Path, nc: usize, opts: &LoadOptions) -> Verified {
    let mut issues = Vec::new();
    let mut v = Verified {
        image: image.to_path_buf(),
        size: (0, 0),
        labels: Vec::new(),
        status: Status::Skipped,
        fixed: false,
        issues: Vec::new(),
    };
    let Some((w, h)) = check_image(image, opts.full_decode, &mut issues) else {
        v.issues = issues;
        return v;
    };
    v.size = (w, h);
    let label_path = label_path_for(image);
    match std::fs::read(&label_path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => v.status = Status::Background,
        Err(e) => issues.push(Issue::new(
            &label_path,
            None,
            format!("unreadable label file: {e}"),
            Action::Skipped,
        )),
        Ok(bytes) => {
            let text = String::from_utf8_lossy(&bytes);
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
) -> Result<Vec<Entry>> {
    let mut out = Vec::new();
    for src in sources {
        if src.is_dir() {
            let mut found = Vec::new();
            walk_images(src, &mut found)
                .with_context(|| format!("cannot list {}", src.display()))?;
            found.sort();
            if found.is_empty() {
                bail!("no .jpg/.png images under {}", src.display());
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
            let text = std::fs::read(src)
                .with_context(|| format!("cannot read list file {}", src.display()))?;
            let text = String::from_utf8_lossy(&text);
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
                    issues.push(Issue::new(
                        src,
                        Some(i + 1),
                        format!("image {} not found", image.display()),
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
            bail!("split source {} not found", src.display());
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

fn walk_images(dir: &Path, out: &mut Vec<PathBuf>) -> std::io::Result<()> {
    for entry in std::fs::read_dir(dir)? {
        let p = entry?.path();
        if p.is_dir() {
            walk_images(&p, out)?;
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
) -> Result<(Dataset, CheckReport)> {
    if class_names.is_empty() {
        bail!("no class names");
    }
    let mut list_issues = Vec::new();
    let entries = resolve_entries(sources, root, &mut list_issues)?;
    let images: Vec<PathBuf> = entries.iter().map(|e| e.image.clone()).collect();
    let mut notes = Vec::new();
    let nc = class_names.len();
    let key = cache::cache_key(&images, nc, opts);
    let cached = cache::load(split, &images, key, &opts.cache, &mut notes);
    let from_cache = cached.is_some();
    let verified = match cached {
        Some(v) => v,
        None => {
            let v: Vec<Verified> = images
                .par_iter()
                .map(|p| verify_sample(p, nc, opts))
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

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::config::DataConfig;
    use crate::imageio::save_rgb;
    use image::RgbImage;

    pub(crate) fn tmpdir(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("citrus-data-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    /// Real datasets live beside the repo; `None` (with a printed reason) when absent.
    pub(crate) fn shared_dataset(name: &str) -> Option<PathBuf> {
        let p = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../../shared/datasets")
            .join(name)
            .join("data.yaml");
        if p.is_file() {
            Some(p)
        } else {
            println!("SKIPPED: real dataset {} not present", p.display());
            None
        }
    }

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
