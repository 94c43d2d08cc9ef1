//! labelme JSON (one file per image: `imagePath` relative to the file's folder,
//! `imageWidth`/`imageHeight`, `shapes` with `label`, `points` and `shape_type`): read with
//! the checks of the other readers. Rectangles (two corners, in either order) and polygons
//! (their bounding box, as ultralytics makes boxes of segments) are boxes; other shapes
//! (points, lines, circles, masks) are left out and counted in a note.

use crate::corners::corner_outcome;
use crate::error::{DatasetError, json_kind};
use crate::imageio::{ImageLimits, check_image_with};
use crate::label::{BoxOutcome, Label, LabelCheck, MAX_LABEL_BOXES};
use crate::report::{Action, CheckReport, Issue};
use crate::sample::{Dataset, Sample};
use crate::textfile::read_bytes_within;
use rayon::prelude::*;
use serde_json::{Map, Value};
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// Largest labelme file read: `imageData` may hold the whole image in base64 (a 24 MP JPEG
/// is about 16 MB of it), so the bound sits well above that and far below memory.
pub const MAX_LABELME_BYTES: u64 = 256 << 20;

/// One labelme file as read: where its image is, the size it states, its shapes.
#[derive(Debug)]
struct LabelmeFile {
    image: PathBuf,
    size: Option<(u32, u32)>,
    shapes: Vec<Value>,
}

/// A parsed file, or the line (when the JSON has one) and text of what is wrong with it.
type Parsed = Result<LabelmeFile, (Option<usize>, String)>;

/// One shape read: a box, a shape of another type (left out), or a broken one.
enum ShapeRead {
    Box { label: String, corners: [f64; 4] },
    Other(String),
    Bad(String),
}

/// `o[key]` as an image side (a whole number from 1), `None` when absent or null.
fn side(o: &Map<String, Value>, key: &str) -> Result<Option<u32>, String> {
    match o.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v
            .as_u64()
            .filter(|&n| n >= 1)
            .and_then(|n| u32::try_from(n).ok())
            .map(Some)
            .ok_or_else(|| {
                format!(
                    "`{key}` must be a whole number from 1, found {} {v}",
                    json_kind(v)
                )
            }),
    }
}

/// Parses one file's text; `dir` is its folder (which `imagePath` is relative to).
fn parse_text(text: &str, file: &Path, dir: &Path) -> Parsed {
    let doc: Value =
        serde_json::from_str(text).map_err(|e| match DatasetError::json(file, &e) {
            DatasetError::Syntax { line, message, .. } => {
                (line, format!("invalid JSON: {message}"))
            }
            other => (None, other.to_string()),
        })?;
    let not_labelme = |m: String| (None, format!("not a labelme file: {m}"));
    let Value::Object(top) = &doc else {
        return Err(not_labelme(format!(
            "expected an object with `shapes` and `imagePath`, found {}",
            json_kind(&doc)
        )));
    };
    let image = match top.get("imagePath") {
        Some(Value::String(s)) if !s.trim().is_empty() => s.clone(),
        None | Some(Value::Null) => return Err(not_labelme("missing `imagePath`".into())),
        Some(v) => {
            return Err(not_labelme(format!(
                "`imagePath` must be a file name, found {} {v}",
                json_kind(v)
            )));
        }
    };
    // labelme on Windows writes `..\\images\\a.jpg`.
    let image = if cfg!(windows) {
        image
    } else {
        image.replace('\\', "/")
    };
    let shapes = match top.get("shapes") {
        None | Some(Value::Null) => Vec::new(),
        Some(Value::Array(a)) => a.clone(),
        Some(v) => {
            return Err(not_labelme(format!(
                "`shapes` must be a list, found {}",
                json_kind(v)
            )));
        }
    };
    if shapes.len() > MAX_LABEL_BOXES {
        return Err((
            None,
            format!(
                "{} shapes, over {MAX_LABEL_BOXES}, the most a label file may hold",
                shapes.len()
            ),
        ));
    }
    let w = side(top, "imageWidth").map_err(not_labelme)?;
    let h = side(top, "imageHeight").map_err(not_labelme)?;
    Ok(LabelmeFile {
        image: dir.join(image),
        size: w.zip(h),
        shapes,
    })
}

/// Reads and parses every file in parallel; a file that cannot be read is an error of its
/// own sample, like a broken one.
fn parse_files(files: &[PathBuf], dir: &Path) -> Vec<(PathBuf, Parsed)> {
    files
        .par_iter()
        .map(|f| {
            let r = match read_bytes_within(f, MAX_LABELME_BYTES) {
                Ok(b) => parse_text(&String::from_utf8_lossy(&b), f, dir),
                Err(DatasetError::Read { err, .. }) => Err((None, format!("cannot read: {err}"))),
                Err(DatasetError::Invalid { message, .. }) => Err((None, message)),
                Err(e) => Err((None, e.to_string())),
            };
            (f.clone(), r)
        })
        .collect()
}

/// Reads one shape: labelme's default `shape_type` is `polygon`; a rectangle has two
/// corners in either order, a polygon three points or more.
fn read_shape(v: &Value) -> ShapeRead {
    let Value::Object(o) = v else {
        return ShapeRead::Bad(format!("must be an object, found {}", json_kind(v)));
    };
    let kind = match o.get("shape_type") {
        None | Some(Value::Null) => "polygon",
        Some(Value::String(s)) => s.as_str(),
        Some(v) => return ShapeRead::Bad(format!("`shape_type` {v} is not a name")),
    };
    let need = match kind {
        "rectangle" => 2..=2,
        "polygon" => 3..=usize::MAX,
        other => return ShapeRead::Other(other.to_string()),
    };
    let label = match o.get("label") {
        Some(Value::String(s)) => s.clone(),
        None | Some(Value::Null) => return ShapeRead::Bad("missing `label`".into()),
        Some(v) => return ShapeRead::Bad(format!("`label` must be a string, found {v}")),
    };
    let points: Option<Vec<[f64; 2]>> = o.get("points").and_then(Value::as_array).and_then(|a| {
        a.iter()
            .map(|p| match p.as_array().map(Vec::as_slice) {
                Some([x, y]) => x
                    .as_f64()
                    .zip(y.as_f64())
                    .filter(|(x, y)| x.is_finite() && y.is_finite())
                    .map(|(x, y)| [x, y]),
                _ => None,
            })
            .collect()
    });
    let Some(points) = points.filter(|p| need.contains(&p.len())) else {
        return ShapeRead::Bad(format!(
            "a {kind} needs `points` of {} finite [x, y] pairs, found {}",
            if kind == "rectangle" {
                "2"
            } else {
                "3 or more"
            },
            o.get("points").map_or("none".to_string(), Value::to_string)
        ));
    };
    let mut c = [
        f64::INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::NEG_INFINITY,
    ];
    for [x, y] in points {
        c = [c[0].min(x), c[1].min(y), c[2].max(x), c[3].max(y)];
    }
    ShapeRead::Box { label, corners: c }
}

/// The classes: `class_names` when given, else every box label found, sorted by name.
fn class_list(class_names: Option<&[String]>, parsed: &[(PathBuf, Parsed)]) -> Vec<String> {
    if let Some(n) = class_names {
        return n.to_vec();
    }
    let set: BTreeSet<String> = parsed
        .iter()
        .filter_map(|(_, r)| r.as_ref().ok())
        .flat_map(|f| f.shapes.iter())
        .filter_map(|s| match read_shape(s) {
            ShapeRead::Box { label, .. } => Some(label),
            _ => None,
        })
        .collect();
    set.into_iter().collect()
}

/// One file checked: its sample (`None`: skipped), issues, whether a box was repaired, and
/// the types of the shapes left out.
struct FileCheck {
    sample: Option<Sample>,
    issues: Vec<Issue>,
    fixed: bool,
    others: Vec<String>,
}

/// Checks one parsed file: its image (decodable, of the size the file states), then its
/// shapes against the classes.
fn check_file(
    file: &Path,
    f: &LabelmeFile,
    names: &[String],
    limits: &ImageLimits,
    check: &LabelCheck,
) -> FileCheck {
    let mut out = FileCheck {
        sample: None,
        issues: Vec::new(),
        fixed: false,
        others: Vec::new(),
    };
    let iss = &mut out.issues;
    let Some((w, h)) = check_image_with(&f.image, false, limits, iss) else {
        return out;
    };
    if let Some((sw, sh)) = f.size
        && (sw, sh) != (w, h)
    {
        // The points are in the stated size's pixels: another real size makes them unreliable.
        iss.push(Issue::new(
            file,
            None,
            format!(
                "imageWidth x imageHeight say {sw}x{sh} but {} is {w}x{h}",
                f.image.display()
            ),
            Action::Skipped,
        ));
        return out;
    }
    let (mut reject, mut fixed) = (false, false);
    let mut labels: Vec<Label> = Vec::new();
    for (k, s) in f.shapes.iter().enumerate() {
        let at = format!("shapes[{k}]");
        let mut push = |m: String, a| iss.push(Issue::new(file, None, format!("{at}: {m}"), a));
        let verdict = match read_shape(s) {
            ShapeRead::Other(kind) => {
                out.others.push(kind);
                continue;
            }
            ShapeRead::Bad(m) => {
                push(m, Action::Skipped);
                BoxOutcome::Rejected
            }
            ShapeRead::Box { label, corners } => match names.iter().position(|n| *n == label) {
                None => {
                    push(format!("label {label:?} not in {names:?}"), Action::Skipped);
                    BoxOutcome::Rejected
                }
                Some(class) => corner_outcome(class, corners, (w, h), check, "box", &mut push),
            },
        };
        let Some(l) = verdict.apply(&mut fixed, &mut reject) else {
            continue;
        };
        if labels.contains(&l) {
            push("duplicate box removed".into(), Action::Fixed);
            fixed = true;
            continue;
        }
        labels.push(l);
    }
    out.fixed = fixed && !reject;
    out.sample = (!reject).then(|| Sample {
        image: f.image.clone(),
        width: w,
        height: h,
        labels,
    });
    out
}

/// Counts one checked file into `report` and keeps its sample.
fn tally(report: &mut CheckReport, samples: &mut Vec<Sample>, c: FileCheck) {
    report.images += 1;
    report.issues.extend(c.issues);
    let Some(s) = c.sample else {
        report.skipped += 1;
        return;
    };
    report.kept += 1;
    report.fixed += c.fixed as usize;
    report.boxes += s.labels.len();
    if s.labels.is_empty() {
        report.backgrounds += 1;
    } else {
        report.labelled += 1;
    }
    samples.push(s);
}

/// The `*.json` files directly in `dir`, sorted; none is an error.
fn json_files(dir: &Path) -> Result<Vec<PathBuf>, DatasetError> {
    let mut files: Vec<PathBuf> = std::fs::read_dir(dir)
        .map_err(|e| DatasetError::read(dir, e))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.extension()
                .is_some_and(|e| e.eq_ignore_ascii_case("json"))
        })
        .collect();
    files.sort();
    if files.is_empty() {
        return Err(DatasetError::invalid(dir, "no .json files in this folder"));
    }
    Ok(files)
}

/// Reads every `*.json` directly in `dir` as a labelme file (its image at `imagePath`,
/// relative to `dir`). Classes are the box labels found, sorted by name, unless
/// `class_names` is given: then those are the classes in that order and any other label
/// skips its sample (never a silent class 0). A file that cannot be read, is not JSON (its
/// line named) or not labelme-shaped skips its sample, as does an image whose size differs
/// from `imageWidth` x `imageHeight`. Errors only when `dir` cannot be listed or holds no
/// JSON file.
pub fn read_labelme(
    dir: &Path,
    class_names: Option<&[String]>,
    check: &LabelCheck,
) -> Result<(Dataset, CheckReport), DatasetError> {
    let files = json_files(dir)?;
    let limits = ImageLimits::from_env()?;
    let parsed = parse_files(&files, dir);
    let names = class_list(class_names, &parsed);
    let checked: Vec<FileCheck> = parsed
        .par_iter()
        .map(|(file, r)| match r {
            Ok(f) => check_file(file, f, &names, &limits, check),
            Err((line, msg)) => FileCheck {
                sample: None,
                issues: vec![Issue::new(file, *line, msg.clone(), Action::Skipped)],
                fixed: false,
                others: Vec::new(),
            },
        })
        .collect();
    let mut report = CheckReport {
        split: dir.display().to_string(),
        ..Default::default()
    };
    let mut samples = Vec::new();
    let mut others: BTreeMap<String, usize> = BTreeMap::new();
    for c in checked {
        for o in &c.others {
            *others.entry(o.clone()).or_default() += 1;
        }
        tally(&mut report, &mut samples, c);
    }
    if !others.is_empty() {
        let listed: Vec<String> = others.iter().map(|(k, n)| format!("{n} {k}")).collect();
        report.notes.push(format!(
            "shapes other than rectangles and polygons left out: {}",
            listed.join(", ")
        ));
    }
    Ok((
        Dataset {
            split: "train".into(),
            root: dir.to_path_buf(),
            class_names: names,
            samples,
        },
        report,
    ))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imageio::save_rgb;
    use image::RgbImage;

    #[test]
    fn reads_rectangles_polygons_and_reports_the_rest() {
        let d = crate::testutil::tmpdir("labelme");
        let img = d.join("img");
        std::fs::create_dir_all(&img).unwrap();
        save_rgb(&RgbImage::new(200, 100), &img.join("a.jpg"), 90).unwrap();
        let ann = d.join("ann");
        std::fs::create_dir_all(&ann).unwrap();
        std::fs::write(
            ann.join("a.json"),
            r#"{"imagePath": "..\\img\\a.jpg", "imageWidth": 200, "imageHeight": 100, "shapes": [
                {"label": "orange", "points": [[60, 50], [10, 20]], "shape_type": "rectangle"},
                {"label": "leaf", "points": [[0, 0], [20, 0], [10, 30]]},
                {"label": "orange", "points": [[5, 5]], "shape_type": "point"},
                {"label": "orange", "points": [[10, 20], [60, 50]], "shape_type": "rectangle"}]}"#,
        )
        .unwrap();
        std::fs::write(
            ann.join("b.json"),
            "{\"imagePath\": \"../img/a.jpg\",\n \"shapes\": [",
        )
        .unwrap();
        let (ds, r) = read_labelme(&ann, None, &LabelCheck::default()).unwrap();
        assert_eq!(ds.class_names, vec!["leaf", "orange"]);
        assert_eq!((r.images, r.kept, r.skipped, r.fixed), (2, 1, 1, 1), "{r}");
        let text = r.to_string();
        for want in [
            "a.json: shapes[3]: duplicate box removed (fixed)",
            "b.json:2: invalid JSON: EOF while parsing",
            "note: shapes other than rectangles and polygons left out: 1 point",
        ] {
            assert!(text.contains(want), "{want}: {text}");
        }
        let l = &ds.samples[0].labels;
        assert_eq!(l[0].class, 1);
        let b = l[0].xyxy();
        assert!(
            (b[0] - 0.05).abs() < 1e-6 && (b[3] - 0.5).abs() < 1e-6,
            "{b:?}"
        );
        let p = l[1].xyxy();
        assert!(
            (p[2] - 0.1).abs() < 1e-6 && (p[3] - 0.3).abs() < 1e-6,
            "{p:?}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
