//! COCO detection JSON (`images`, `annotations` with `bbox` = [x, y, w, h] in pixels,
//! `categories`): read with the same checks as YOLO labels, and write.

use crate::error::{DatasetError, json_kind};
use crate::imageio::{ImageLimits, check_image_with};
use crate::label::{BoxCheck, BoxOutcome, Label, LabelCheck, check_box};
use crate::report::{Action, CheckReport, Issue};
use crate::sample::{Dataset, Sample};
use crate::textfile::read_text;
use rayon::prelude::*;
use serde::Serialize;
use serde_json::{Map, Value};
use std::collections::{BTreeMap, HashMap};
use std::path::Path;

/// A COCO file as written (reading goes through [`parse_coco`], which checks each field by
/// hand so that a wrong entry is named in words, not by serde's line and column).
#[derive(Debug, Serialize)]
struct CocoFile {
    images: Vec<CocoImage>,
    annotations: Vec<CocoAnnotation>,
    categories: Vec<CocoCategory>,
}

#[derive(Debug, Serialize)]
struct CocoImage {
    id: u64,
    file_name: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    width: Option<u32>,
    #[serde(skip_serializing_if = "Option::is_none")]
    height: Option<u32>,
}

#[derive(Debug, Serialize)]
struct CocoAnnotation {
    /// Optional on read (some exporters leave it out); always written.
    id: Option<u64>,
    image_id: u64,
    category_id: u64,
    /// Kept as JSON values so a malformed box is an issue of that annotation, not of the file.
    bbox: Vec<Value>,
    iscrowd: u8,
    #[serde(skip_serializing_if = "Option::is_none")]
    area: Option<f64>,
}

#[derive(Debug, Serialize)]
struct CocoCategory {
    id: u64,
    name: String,
}

/// `o[key]` as a whole number `>= 0`; `None` when absent (or null).
fn opt_u64(o: &Map<String, Value>, key: &str, at: &str) -> Result<Option<u64>, String> {
    match o.get(key) {
        None | Some(Value::Null) => Ok(None),
        Some(v) => v.as_u64().map(Some).ok_or_else(|| {
            format!(
                "{at}: `{key}` must be a whole number from 0, found {}",
                shown(v)
            )
        }),
    }
}

fn req_u64(o: &Map<String, Value>, key: &str, at: &str) -> Result<u64, String> {
    opt_u64(o, key, at)?.ok_or_else(|| format!("{at}: missing `{key}`"))
}

fn req_str(o: &Map<String, Value>, key: &str, at: &str) -> Result<String, String> {
    match o.get(key) {
        Some(Value::String(s)) => Ok(s.clone()),
        None | Some(Value::Null) => Err(format!("{at}: missing `{key}`")),
        Some(v) => Err(format!(
            "{at}: `{key}` must be a string, found {}",
            shown(v)
        )),
    }
}

/// A JSON value in a message: its text when short, else its kind.
fn shown(v: &Value) -> String {
    let t = v.to_string();
    if t.len() <= 40 {
        format!("{} {t}", json_kind(v))
    } else {
        json_kind(v).to_string()
    }
}

/// One object of a COCO list and where it is (`images[3]`).
type Entry<'a> = (String, &'a Map<String, Value>);

/// `id` not seen before among `first` (which records where each id was first seen).
fn unique(first: &mut HashMap<u64, String>, id: u64, at: &str, what: &str) -> Result<(), String> {
    match first.insert(id, at.to_string()) {
        Some(before) => Err(format!(
            "{at} has {what} id {id}, the same as {before}: ids must be unique"
        )),
        None => Ok(()),
    }
}

/// Checks the shape of a COCO file and that the ids of images, annotations and categories
/// are unique (a repeated id makes "which box belongs where" ambiguous).
fn parse_coco(text: &str, json: &Path) -> Result<CocoFile, DatasetError> {
    let bad = |m: String| DatasetError::invalid(json, m);
    let doc: Value = serde_json::from_str(text).map_err(|e| DatasetError::json(json, &e))?;
    let Value::Object(top) = &doc else {
        return Err(bad(format!(
            "expected a COCO object with `images`, `annotations` and `categories`, found {}",
            json_kind(&doc)
        )));
    };
    let list = |key: &str, what: &str| -> Result<Vec<Entry<'_>>, DatasetError> {
        let items: &[Value] = match top.get(key) {
            None | Some(Value::Null) => &[],
            Some(Value::Array(a)) => a,
            Some(other) => {
                return Err(bad(format!(
                    "`{key}` must be a list of {what}, found {}",
                    shown(other)
                )));
            }
        };
        items
            .iter()
            .enumerate()
            .map(|(i, v)| {
                let at = format!("{key}[{i}]");
                match v {
                    Value::Object(o) => Ok((at, o)),
                    other => Err(bad(format!(
                        "{at} must be an object, found {}",
                        shown(other)
                    ))),
                }
            })
            .collect()
    };
    let mut out = CocoFile {
        images: Vec::new(),
        annotations: Vec::new(),
        categories: Vec::new(),
    };
    let mut first: HashMap<u64, String> = HashMap::new();
    for (at, o) in list("images", "image entries")? {
        let id = req_u64(o, "id", &at).map_err(bad)?;
        unique(&mut first, id, &at, "image").map_err(bad)?;
        let dim = |k: &str| -> Result<Option<u32>, DatasetError> {
            opt_u64(o, k, &at)
                .map_err(bad)?
                .map(|v| {
                    u32::try_from(v)
                        .map_err(|_| bad(format!("{at}: `{k}` = {v} is not an image size")))
                })
                .transpose()
        };
        out.images.push(CocoImage {
            id,
            file_name: req_str(o, "file_name", &at).map_err(bad)?,
            width: dim("width")?,
            height: dim("height")?,
        });
    }
    first.clear();
    for (at, o) in list("annotations", "annotation entries")? {
        let id = opt_u64(o, "id", &at).map_err(bad)?;
        if let Some(id) = id {
            unique(&mut first, id, &at, "annotation").map_err(bad)?;
        }
        let bbox = match o.get("bbox") {
            Some(Value::Array(b)) => b.clone(),
            None | Some(Value::Null) => return Err(bad(format!("{at}: missing `bbox`"))),
            Some(v) => {
                return Err(bad(format!(
                    "{at}: `bbox` must be a list [x, y, w, h], found {}",
                    shown(v)
                )));
            }
        };
        let iscrowd = match o.get("iscrowd") {
            None | Some(Value::Null) => 0,
            Some(Value::Bool(b)) => *b as u8,
            Some(v) => match v.as_u64() {
                Some(c @ (0 | 1)) => c as u8,
                _ => {
                    return Err(bad(format!(
                        "{at}: `iscrowd` must be 0 or 1, found {}",
                        shown(v)
                    )));
                }
            },
        };
        out.annotations.push(CocoAnnotation {
            id,
            image_id: req_u64(o, "image_id", &at).map_err(bad)?,
            category_id: req_u64(o, "category_id", &at).map_err(bad)?,
            bbox,
            iscrowd,
            area: None,
        });
    }
    first.clear();
    for (at, o) in list("categories", "category entries")? {
        let id = req_u64(o, "id", &at).map_err(bad)?;
        unique(&mut first, id, &at, "category").map_err(bad)?;
        out.categories.push(CocoCategory {
            id,
            name: req_str(o, "name", &at).map_err(bad)?,
        });
    }
    Ok(out)
}

/// Classes in order of their category ids: category id to class, and the class names.
fn class_table(coco: &CocoFile) -> (HashMap<u64, usize>, Vec<String>) {
    let mut cats: Vec<&CocoCategory> = coco.categories.iter().collect();
    cats.sort_by_key(|c| c.id);
    let class_of: HashMap<u64, usize> = cats.iter().enumerate().map(|(i, c)| (c.id, i)).collect();
    let class_names: Vec<String> = cats.iter().map(|c| c.name.clone()).collect();
    (class_of, class_names)
}

/// Annotations (with their index) by image id. One naming an unknown image is dropped with
/// an issue; crowd annotations are left out and counted in a note.
fn group_annotations<'a>(
    json: &Path,
    coco: &'a CocoFile,
    issues: &mut Vec<Issue>,
    notes: &mut Vec<String>,
) -> BTreeMap<u64, Vec<(usize, &'a CocoAnnotation)>> {
    let mut by_image: BTreeMap<u64, Vec<(usize, &CocoAnnotation)>> = BTreeMap::new();
    let image_ids: HashMap<u64, usize> = coco
        .images
        .iter()
        .enumerate()
        .map(|(i, im)| (im.id, i))
        .collect();
    let mut crowd = 0;
    for (k, a) in coco.annotations.iter().enumerate() {
        if !image_ids.contains_key(&a.image_id) {
            issues.push(Issue::new(
                json,
                None,
                format!(
                    "annotations[{k}]{}: unknown image_id {}, dropped",
                    id_note(a.id),
                    a.image_id
                ),
                Action::Fixed,
            ));
            continue;
        }
        if a.iscrowd != 0 {
            crowd += 1;
            continue;
        }
        by_image.entry(a.image_id).or_default().push((k, a));
    }
    if crowd > 0 {
        notes.push(format!("{crowd} crowd annotations left out"));
    }
    by_image
}

/// What every image is checked with.
struct ImageContext<'a> {
    json: &'a Path,
    images_dir: &'a Path,
    limits: &'a ImageLimits,
    class_of: &'a HashMap<u64, usize>,
    check: &'a LabelCheck,
}

/// One image checked: its sample (`None`: skipped), its issues, and whether a box was repaired.
type ImageCheck = (Option<Sample>, Vec<Issue>, bool);

/// Checks one image entry: the file (decodable, of the annotated size), then each of its
/// annotations `anns`.
fn check_image(im: &CocoImage, anns: &[(usize, &CocoAnnotation)], cx: &ImageContext) -> ImageCheck {
    let json = cx.json;
    let mut iss = Vec::new();
    let path = cx.images_dir.join(&im.file_name);
    let Some((w, h)) = check_image_with(&path, false, cx.limits, &mut iss) else {
        return (None, iss, false);
    };
    if let (Some(cw), Some(ch)) = (im.width, im.height)
        && (cw, ch) != (w, h)
    {
        // Boxes are in the annotated size's pixels: a different real size makes them unreliable.
        iss.push(Issue::new(
            json,
            None,
            format!(
                "images id {}: annotated as {cw}x{ch} but {} is {w}x{h}",
                im.id,
                path.display()
            ),
            Action::Skipped,
        ));
        return (None, iss, false);
    }
    let mut labels: Vec<Label> = Vec::new();
    let (mut reject, mut fixed) = (false, false);
    for (k, a) in anns {
        let at = format!("annotations[{k}]{}", id_note(a.id));
        let verdict = annotation_label(&at, a, (w, h), cx, &mut iss);
        let Some(l) = verdict.apply(&mut fixed, &mut reject) else {
            continue;
        };
        if labels.contains(&l) {
            iss.push(Issue::new(
                json,
                None,
                format!("{at}: duplicate box removed"),
                Action::Fixed,
            ));
            fixed = true;
            continue;
        }
        labels.push(l);
    }
    if reject {
        return (None, iss, false);
    }
    (
        Some(Sample {
            image: path,
            width: w,
            height: h,
            labels,
        }),
        iss,
        fixed,
    )
}

/// Checks one annotation (`at` names it) of a `w` x `h` image: its category, then its bbox;
/// every problem is pushed to `iss`.
fn annotation_label(
    at: &str,
    a: &CocoAnnotation,
    (w, h): (u32, u32),
    cx: &ImageContext,
    iss: &mut Vec<Issue>,
) -> BoxOutcome {
    let issue = |msg: String, action| Issue::new(cx.json, None, msg, action);
    let Some(&class) = cx.class_of.get(&a.category_id) else {
        iss.push(issue(
            format!("{at}: category_id {} not in categories", a.category_id),
            Action::Skipped,
        ));
        return BoxOutcome::Rejected;
    };
    let nums: Vec<f64> = a
        .bbox
        .iter()
        .filter_map(|v| v.as_f64())
        .filter(|v| v.is_finite())
        .collect();
    if a.bbox.len() != 4 || nums.len() != 4 {
        iss.push(issue(
            format!(
                "{at}: bbox must be 4 finite numbers [x, y, w, h], found {:?}",
                a.bbox
            ),
            Action::Skipped,
        ));
        return BoxOutcome::Rejected;
    }
    let (x, y, bw, bh) = (nums[0], nums[1], nums[2], nums[3]);
    if bw < 0.0 || bh < 0.0 {
        iss.push(issue(
            format!(
                "{at}: bbox {nums:?} has a negative width or height \
                 (COCO boxes are [x, y, width, height])"
            ),
            Action::Skipped,
        ));
        return BoxOutcome::Rejected;
    }
    if bw == 0.0 || bh == 0.0 {
        iss.push(issue(
            format!("{at}: zero-size bbox dropped"),
            Action::Fixed,
        ));
        return BoxOutcome::Dropped;
    }
    let b = [
        (x / w as f64) as f32,
        (y / h as f64) as f32,
        ((x + bw) / w as f64) as f32,
        ((y + bh) / h as f64) as f32,
    ];
    match check_box(b, w, h, cx.check) {
        BoxCheck::Ok(b) => BoxOutcome::Kept(Label::from_xyxy(class, b)),
        BoxCheck::Clipped(b) => {
            iss.push(issue(
                format!("{at}: bbox slightly outside the image, clipped"),
                Action::Fixed,
            ));
            BoxOutcome::Clipped(Label::from_xyxy(class, b))
        }
        BoxCheck::Far(_) => {
            iss.push(issue(
                format!("{at}: bbox {:?} far outside the {w}x{h} image", nums),
                Action::Skipped,
            ));
            BoxOutcome::Rejected
        }
        BoxCheck::TooSmall(wp, hp) => {
            iss.push(issue(
                format!("{at}: bbox {wp:.2} x {hp:.2} px dropped as zero-size"),
                Action::Fixed,
            ));
            BoxOutcome::Dropped
        }
    }
}

/// Counts the checked images into `report`, in image order, and returns the samples kept.
fn tally(report: &mut CheckReport, results: Vec<ImageCheck>) -> Vec<Sample> {
    let mut samples = Vec::new();
    for (s, iss, fixed) in results {
        report.images += 1;
        report.issues.extend(iss);
        match s {
            None => report.skipped += 1,
            Some(s) => {
                report.kept += 1;
                report.fixed += fixed as usize;
                if s.labels.is_empty() {
                    report.backgrounds += 1;
                } else {
                    report.labelled += 1;
                }
                report.boxes += s.labels.len();
                samples.push(s);
            }
        }
    }
    samples
}

/// Reads a COCO JSON whose `file_name`s are relative to `images_dir`. Categories become
/// classes in order of their ids. Per-annotation problems are issues naming the annotation's
/// index and id (JSON has no useful line per entry); crowd annotations are left out as
/// ultralytics does. Errors when the file is unreadable, not JSON (with its line and
/// column), not COCO-shaped (naming the entry and field) or repeats an id.
pub fn read_coco(
    json: &Path,
    images_dir: &Path,
    check: &LabelCheck,
) -> Result<(Dataset, CheckReport), DatasetError> {
    let text = read_text(json)?;
    let coco = parse_coco(&text, json)?;
    let limits = ImageLimits::from_env()?;
    let (class_of, class_names) = class_table(&coco);
    let mut issues = Vec::new();
    let mut notes = Vec::new();
    let by_image = group_annotations(json, &coco, &mut issues, &mut notes);
    let cx = ImageContext {
        json,
        images_dir,
        limits: &limits,
        class_of: &class_of,
        check,
    };
    let results: Vec<ImageCheck> = coco
        .images
        .par_iter()
        .map(|im| {
            let anns = by_image.get(&im.id).map(|v| v.as_slice()).unwrap_or(&[]);
            check_image(im, anns, &cx)
        })
        .collect();
    let mut report = CheckReport {
        split: json.display().to_string(),
        notes,
        ..Default::default()
    };
    report.issues = issues;
    let samples = tally(&mut report, results);
    let root = images_dir.to_path_buf();
    Ok((
        Dataset {
            split: "train".into(),
            root,
            class_names,
            samples,
        },
        report,
    ))
}

fn id_note(id: Option<u64>) -> String {
    id.map(|i| format!(" (id {i})")).unwrap_or_default()
}

/// Writes `ds` as COCO JSON; `file_names[i]` is sample i's `file_name` (relative to the
/// image folder the JSON will be read with). Category ids are class + 1 (COCO starts at 1).
pub fn write_coco(ds: &Dataset, file_names: &[String], json: &Path) -> Result<(), DatasetError> {
    let mut coco = CocoFile {
        images: Vec::new(),
        annotations: Vec::new(),
        categories: Vec::new(),
    };
    for (i, n) in ds.class_names.iter().enumerate() {
        coco.categories.push(CocoCategory {
            id: i as u64 + 1,
            name: n.clone(),
        });
    }
    let mut ann_id = 1;
    for (i, (s, name)) in ds.samples.iter().zip(file_names).enumerate() {
        let id = i as u64 + 1;
        coco.images.push(CocoImage {
            id,
            file_name: name.clone(),
            width: Some(s.width),
            height: Some(s.height),
        });
        for l in &s.labels {
            let [x1, y1, x2, y2] = l.xyxy();
            let (w, h) = (s.width as f64, s.height as f64);
            let b = [
                x1 as f64 * w,
                y1 as f64 * h,
                (x2 - x1) as f64 * w,
                (y2 - y1) as f64 * h,
            ];
            let r = |v: f64| (v * 100.0).round() / 100.0;
            coco.annotations.push(CocoAnnotation {
                id: Some(ann_id),
                image_id: id,
                category_id: l.class as u64 + 1,
                bbox: b.iter().map(|&v| serde_json::json!(r(v))).collect(),
                iscrowd: 0,
                area: Some(r(b[2] * b[3])),
            });
            ann_id += 1;
        }
    }
    let text = serde_json::to_string(&coco).map_err(|e| DatasetError::write(json, e))?;
    std::fs::write(json, text).map_err(|e| DatasetError::write(json, e))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::imageio::save_rgb;
    use image::RgbImage;

    #[test]
    fn reads_checks_and_round_trips() {
        let d = crate::testutil::tmpdir("coco");
        for n in ["a.png", "b.png", "c.png"] {
            save_rgb(&RgbImage::new(100, 50), &d.join(n), 90).unwrap();
        }
        let json = d.join("ann.json");
        std::fs::write(
            &json,
            r#"{"images": [{"id": 1, "file_name": "a.png", "width": 100, "height": 50},
                          {"id": 2, "file_name": "b.png"}, {"id": 3, "file_name": "c.png", "width": 99, "height": 50},
                          {"id": 4, "file_name": "missing.png"}],
               "categories": [{"id": 7, "name": "orange"}, {"id": 3, "name": "apple"}],
               "annotations": [{"id": 1, "image_id": 1, "category_id": 7, "bbox": [10, 10, 20, 10]},
                               {"id": 2, "image_id": 1, "category_id": 3, "bbox": [90, 40, 10.5, 10]},
                               {"id": 3, "image_id": 2, "category_id": 9, "bbox": [1, 1, 2, 2]},
                               {"id": 4, "image_id": 9, "category_id": 3, "bbox": [1, 1, 2, 2]},
                               {"id": 5, "image_id": 1, "category_id": 3, "bbox": [1, 1, 2, 2], "iscrowd": 1}]}"#,
        )
        .unwrap();
        let (ds, r) = read_coco(&json, &d, &LabelCheck::default()).unwrap();
        println!("{r}");
        assert_eq!(
            ds.class_names,
            vec!["apple", "orange"],
            "ordered by category id"
        );
        assert_eq!((r.images, r.kept, r.skipped, r.fixed), (4, 1, 3, 1));
        let a = &ds.samples[0];
        assert_eq!(a.labels.len(), 2);
        assert_eq!(a.labels[0].class, 1);
        assert!((a.labels[0].cx - 0.2).abs() < 1e-6 && (a.labels[0].w - 0.2).abs() < 1e-6);
        let text = r.to_string();
        for want in [
            "category_id 9",
            "unknown image_id 9",
            "annotated as 99x50",
            "missing.png",
            "clipped",
            "1 crowd",
        ] {
            assert!(text.contains(want), "{want}: {text}");
        }
        // Write and read back.
        let out = d.join("out.json");
        write_coco(&ds, &["a.png".to_string()], &out).unwrap();
        let (back, r2) = read_coco(&out, &d, &LabelCheck::default()).unwrap();
        assert!(r2.issues.is_empty(), "{r2}");
        assert_eq!(back.class_names, ds.class_names);
        for (x, y) in back.samples[0].labels.iter().zip(&ds.samples[0].labels) {
            assert_eq!(x.class, y.class);
            assert!((x.cx - y.cx).abs() < 1e-3 && (x.w - y.w).abs() < 1e-3);
        }
        // Not COCO at all: errors naming the file and, in words, what is wrong.
        for (text, want) in [
            (
                "{\"images\": 5}",
                "`images` must be a list of image entries, found a number 5",
            ),
            (
                "{\"images\": [{\"id\": 1}]}",
                "images[0]: missing `file_name`",
            ),
            (
                "{\"images\": [{\"id\": -1, \"file_name\": \"a\"}]}",
                "images[0]: `id` must be a whole number",
            ),
            ("[1, 2]", "expected a COCO object"),
            ("{\"images\": [", "out.json:1:12: invalid JSON"),
            (
                "{\"annotations\": [{\"id\": 3, \"image_id\": 1, \"category_id\": 1, \"bbox\": [1, 1, 2, 2]}, \
                  {\"id\": 3, \"image_id\": 1, \"category_id\": 1, \"bbox\": [5, 5, 2, 2]}]}",
                "annotations[1] has annotation id 3, the same as annotations[0]",
            ),
        ] {
            std::fs::write(&out, text).unwrap();
            let e = read_coco(&out, &d, &LabelCheck::default())
                .unwrap_err()
                .to_string();
            assert!(e.contains("out.json") && e.contains(want), "{text}: {e}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }
}
