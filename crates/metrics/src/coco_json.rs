//! Loading COCO ground truth (`instances_*.json`) and COCO results-format
//! detections into the structures of [`super::coco`], with the conventions of
//! pycocotools' `COCO` and `COCO.loadRes`:
//! - images are evaluated in sorted id order, categories in sorted id order;
//! - duplicate image / category ids collapse (pycocotools keys dicts by id);
//! - a gt's area range uses its `area` field, a detection's uses bbox `w * h`;
//! - `iscrowd` is truthy-tested, detections are never crowd.
//!
//! Stricter than pycocotools (which crashes or silently drops these): unknown
//! image or category ids, negative or non-finite sizes and non-finite scores are
//! errors naming the file and the entry. A gt without `area` (pycocotools raises
//! KeyError) falls back to its bbox `w * h`. Files are read through
//! [`citrus_core::fs::read_input`]: a FIFO, device or folder is refused before it is opened,
//! so `--coco-gt /some/fifo` fails instead of blocking.

use std::collections::HashMap;
use std::fmt;
use std::path::{Path, PathBuf};

use citrus_core::fs::{FsError, read_input};
use serde::Deserialize;
use serde_json::Value;

use crate::coco::{CocoDt, CocoEval, CocoGt, CocoImage, CocoParams, evaluate};

/// Largest COCO JSON file read: COCO's own `instances_train2017.json` is 448 MB, and
/// serde_json holds a file in memory a few times over while parsing it.
pub const MAX_COCO_JSON_BYTES: u64 = 1 << 30;

/// Why a COCO JSON pair could not be loaded; every variant names the file.
#[derive(Debug, thiserror::Error)]
pub enum CocoJsonError {
    /// The file was refused (not a regular file, over [`MAX_COCO_JSON_BYTES`]) or could not
    /// be read; the [`FsError`] names it.
    #[error(transparent)]
    Read(#[from] FsError),
    /// The file is not JSON of the expected shape.
    #[error("{}: not a valid COCO {what} file: {source}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// Which kind of file was expected, with its shape (ground truth or results).
        what: &'static str,
        /// The JSON error, with its line and column.
        source: serde_json::Error,
    },
    /// The JSON parsed but an entry is unusable (unknown id, bad bbox, non-finite score).
    #[error("{}: {msg}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong, naming the entry.
        msg: String,
    },
}

/// COCO image id: integers in COCO itself, strings in some converted datasets.
#[derive(Clone, Debug, PartialEq, Eq, Hash, PartialOrd, Ord, Deserialize)]
#[serde(untagged)]
pub enum ImageId {
    /// An integer id (COCO's own files).
    Int(i64),
    /// A string id (some converted datasets).
    Str(String),
}

impl fmt::Display for ImageId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ImageId::Int(i) => write!(f, "{i}"),
            ImageId::Str(s) => write!(f, "{s:?}"),
        }
    }
}

#[derive(Deserialize)]
struct GtFile {
    images: Vec<GtImage>,
    #[serde(default)]
    annotations: Vec<GtAnn>,
    categories: Vec<GtCat>,
}

#[derive(Deserialize)]
struct GtImage {
    id: ImageId,
}

#[derive(Deserialize)]
struct GtCat {
    id: i64,
    #[serde(default)]
    name: Option<String>,
}

#[derive(Deserialize)]
struct GtAnn {
    #[serde(default)]
    id: Option<Value>,
    image_id: ImageId,
    category_id: i64,
    bbox: Vec<f64>,
    #[serde(default)]
    area: Option<f64>,
    #[serde(default)]
    iscrowd: Option<Value>,
}

#[derive(Deserialize)]
struct DtAnn {
    image_id: ImageId,
    category_id: i64,
    bbox: Vec<f64>,
    score: f64,
}

/// COCO ground truth and detections ready for [`evaluate`].
#[derive(Clone, Debug)]
pub struct CocoDataset {
    /// Image ids in evaluation (sorted) order; `images[i]` belongs to `image_ids[i]`.
    pub image_ids: Vec<ImageId>,
    /// Category ids, sorted; category index k is `category_ids[k]`.
    pub category_ids: Vec<i64>,
    /// Category names in the same order (the id as text when a category has no name).
    pub category_names: Vec<String>,
    /// Ground truth and detections per image, in `image_ids` order.
    pub images: Vec<CocoImage>,
    /// Human-readable notes about quirks in the input (printed by the CLI).
    pub warnings: Vec<String>,
}

impl CocoDataset {
    /// COCO evaluation of the whole dataset with `params`.
    pub fn evaluate(&self, params: &CocoParams) -> CocoEval {
        evaluate(&self.images, self.category_ids.len(), params)
    }
}

/// A [`CocoJsonError::Invalid`] naming `path`.
fn invalid(path: &Path, msg: String) -> CocoJsonError {
    CocoJsonError::Invalid {
        path: path.to_path_buf(),
        msg,
    }
}

/// Check a COCO `[x, y, w, h]`.
fn check_bbox(path: &Path, what: &str, bbox: &[f64]) -> Result<[f64; 4], CocoJsonError> {
    let b: [f64; 4] = bbox.try_into().map_err(|_| {
        invalid(
            path,
            format!(
                "{what}: bbox must have 4 numbers [x, y, w, h], got {}",
                bbox.len()
            ),
        )
    })?;
    if b.iter().any(|v| !v.is_finite()) {
        return Err(invalid(path, format!("{what}: bbox {b:?} is not finite")));
    }
    if b[2] < 0.0 || b[3] < 0.0 {
        return Err(invalid(
            path,
            format!("{what}: bbox {b:?} has a negative width or height"),
        ));
    }
    Ok(b)
}

/// Python truthiness of a JSON `iscrowd` value (0/1, true/false).
fn truthy(v: &Value) -> bool {
    match v {
        Value::Null => false,
        Value::Bool(b) => *b,
        Value::Number(n) => n.as_f64().is_some_and(|x| x != 0.0),
        Value::String(s) => !s.is_empty(),
        Value::Array(a) => !a.is_empty(),
        Value::Object(o) => !o.is_empty(),
    }
}

/// Load ground truth from `gt_text` (named `gt_path` in errors) and detections
/// from `dt_text` (named `dt_path`); both are JSON bytes (UTF-8, as JSON requires).
pub fn parse_dataset(
    gt_path: &Path,
    gt_text: &[u8],
    dt_path: &Path,
    dt_text: &[u8],
) -> Result<CocoDataset, CocoJsonError> {
    let gt: GtFile = parse_json(
        gt_path,
        gt_text,
        "ground-truth (object with images, annotations, categories)",
    )?;
    let dts: Vec<DtAnn> = parse_json(
        dt_path,
        dt_text,
        "results (list of {image_id, category_id, bbox, score})",
    )?;
    let image_ids = sorted_image_ids(gt_path, &gt.images)?;
    let cats = sorted_categories(&gt.categories);
    let index = IdIndex::new(&image_ids, &cats);

    let mut images = vec![CocoImage::default(); image_ids.len()];
    let mut warnings = Vec::new();
    let id_zero = add_ground_truth(gt_path, &gt.annotations, &index, &mut images)?;
    if id_zero > 0 {
        warnings.push(format!(
            "{}: {id_zero} annotation(s) have id 0; pycocotools would count detections matched \
             to them as false positives (it tests the matched id against 0); citrus does not",
            gt_path.display()
        ));
    }
    add_detections(gt_path, dt_path, &dts, &index, &mut images)?;

    Ok(CocoDataset {
        image_ids,
        category_ids: cats.iter().map(|c| c.0).collect(),
        category_names: cats.into_iter().map(|c| c.1).collect(),
        images,
        warnings,
    })
}

/// Deserialize one file's JSON; `what` names the expected kind of file and its
/// shape in the error.
fn parse_json<T: serde::de::DeserializeOwned>(
    path: &Path,
    text: &[u8],
    what: &'static str,
) -> Result<T, CocoJsonError> {
    serde_json::from_slice(text).map_err(|source| CocoJsonError::Parse {
        path: path.to_path_buf(),
        what,
        source,
    })
}

/// The ground truth's image ids, sorted and without duplicates (pycocotools'
/// evaluation order); an error if integers and strings are mixed.
fn sorted_image_ids(gt_path: &Path, images: &[GtImage]) -> Result<Vec<ImageId>, CocoJsonError> {
    let mut image_ids: Vec<ImageId> = images.iter().map(|i| i.id.clone()).collect();
    image_ids.sort();
    image_ids.dedup();
    if matches!(image_ids.first(), Some(ImageId::Int(_)))
        && matches!(image_ids.last(), Some(ImageId::Str(_)))
    {
        return Err(invalid(
            gt_path,
            "image ids mix integers and strings (pycocotools cannot sort them either)".into(),
        ));
    }
    Ok(image_ids)
}

/// `(id, name)` of the categories sorted by id, the first of each id kept; a
/// category without a name is named by its id.
fn sorted_categories(categories: &[GtCat]) -> Vec<(i64, String)> {
    let mut cats: Vec<(i64, String)> = categories
        .iter()
        .map(|c| (c.id, c.name.clone().unwrap_or_else(|| c.id.to_string())))
        .collect();
    cats.sort_by_key(|c| c.0);
    cats.dedup_by_key(|c| c.0);
    cats
}

/// Image ids and category ids to their positions in evaluation order.
struct IdIndex<'a> {
    /// Image id to its index in `CocoDataset::images`.
    images: HashMap<&'a ImageId, usize>,
    /// Category id to its category index.
    categories: HashMap<i64, usize>,
}

impl<'a> IdIndex<'a> {
    /// Index the sorted `image_ids` and categories.
    fn new(image_ids: &'a [ImageId], cats: &[(i64, String)]) -> Self {
        Self {
            images: image_ids
                .iter()
                .enumerate()
                .map(|(i, id)| (id, i))
                .collect(),
            categories: cats.iter().enumerate().map(|(i, c)| (c.0, i)).collect(),
        }
    }
}

/// Check each gt annotation and add it to its image, in file order; returns how
/// many have `id` 0 (the caller warns about them).
fn add_ground_truth(
    gt_path: &Path,
    annotations: &[GtAnn],
    index: &IdIndex<'_>,
    images: &mut [CocoImage],
) -> Result<usize, CocoJsonError> {
    let mut id_zero = 0usize;
    for (n, ann) in annotations.iter().enumerate() {
        let what = format!("annotations[{n}]");
        let &img = index.images.get(&ann.image_id).ok_or_else(|| {
            invalid(
                gt_path,
                format!("{what}: image_id {} is not in \"images\"", ann.image_id),
            )
        })?;
        let &category = index.categories.get(&ann.category_id).ok_or_else(|| {
            invalid(
                gt_path,
                format!(
                    "{what}: category_id {} is not in \"categories\"",
                    ann.category_id
                ),
            )
        })?;
        let bbox = check_bbox(gt_path, &what, &ann.bbox)?;
        let area = ann.area.unwrap_or(bbox[2] * bbox[3]);
        if !area.is_finite() || area < 0.0 {
            return Err(invalid(
                gt_path,
                format!("{what}: area {area} must be finite and >= 0"),
            ));
        }
        if ann.id.as_ref().and_then(Value::as_i64) == Some(0) {
            id_zero += 1;
        }
        images[img].gts.push(CocoGt {
            category,
            bbox,
            area,
            iscrowd: ann.iscrowd.as_ref().is_some_and(truthy),
        });
    }
    Ok(id_zero)
}

/// Check each detection (errors name `dt_path`, and `gt_path` for unknown ids)
/// and add it to its image, in file order, with area `w * h` as `loadRes` sets it.
fn add_detections(
    gt_path: &Path,
    dt_path: &Path,
    dts: &[DtAnn],
    index: &IdIndex<'_>,
    images: &mut [CocoImage],
) -> Result<(), CocoJsonError> {
    for (n, d) in dts.iter().enumerate() {
        let what = format!("detection [{n}]");
        let &img = index.images.get(&d.image_id).ok_or_else(|| {
            invalid(
                dt_path,
                format!(
                    "{what}: image_id {} is not an image of the ground truth {}",
                    d.image_id,
                    gt_path.display()
                ),
            )
        })?;
        let &category = index.categories.get(&d.category_id).ok_or_else(|| {
            invalid(
                dt_path,
                format!(
                    "{what}: category_id {} is not a category of the ground truth {}",
                    d.category_id,
                    gt_path.display()
                ),
            )
        })?;
        let bbox = check_bbox(dt_path, &what, &d.bbox)?;
        if !d.score.is_finite() {
            return Err(invalid(dt_path, format!("{what}: score is not finite")));
        }
        images[img].dts.push(CocoDt {
            category,
            bbox,
            area: bbox[2] * bbox[3],
            score: d.score,
        });
    }
    Ok(())
}

/// Read and validate a COCO ground-truth file and a results file (regular files of at most
/// [`MAX_COCO_JSON_BYTES`]).
pub fn load_dataset(gt_path: &Path, dt_path: &Path) -> Result<CocoDataset, CocoJsonError> {
    let gt_text = read_input(gt_path, MAX_COCO_JSON_BYTES)?;
    let dt_text = read_input(dt_path, MAX_COCO_JSON_BYTES)?;
    parse_dataset(gt_path, &gt_text, dt_path, &dt_text)
}

/// Evaluate a results file against a ground-truth file with default parameters.
pub fn evaluate_files(gt_path: &Path, dt_path: &Path) -> Result<CocoEval, CocoJsonError> {
    Ok(load_dataset(gt_path, dt_path)?.evaluate(&CocoParams::default()))
}

#[cfg(test)]
mod tests {
    use super::*;

    const GT: &str = r#"{
        "images": [{"id": 2}, {"id": 1}],
        "annotations": [
            {"id": 1, "image_id": 1, "category_id": 7, "bbox": [0, 0, 10, 10], "area": 100, "iscrowd": 0},
            {"id": 2, "image_id": 2, "category_id": 3, "bbox": [0, 0, 50, 50], "area": 2000, "iscrowd": 1}
        ],
        "categories": [{"id": 7, "name": "orange"}, {"id": 3, "name": "lemon"}]
    }"#;

    fn parse(gt: &str, dt: &str) -> Result<CocoDataset, CocoJsonError> {
        parse_dataset(
            Path::new("gt.json"),
            gt.as_bytes(),
            Path::new("dt.json"),
            dt.as_bytes(),
        )
    }

    #[test]
    fn sorts_ids_and_maps_categories() {
        let ds = parse(
            GT,
            r#"[{"image_id": 1, "category_id": 7, "bbox": [0, 0, 10, 10], "score": 0.5}]"#,
        )
        .unwrap();
        assert_eq!(ds.image_ids, vec![ImageId::Int(1), ImageId::Int(2)]);
        assert_eq!(ds.category_ids, vec![3, 7]);
        assert_eq!(ds.category_names, vec!["lemon", "orange"]);
        assert_eq!(ds.images[0].gts[0].category, 1);
        assert!(ds.images[1].gts[0].iscrowd);
        // The gt area field is used as is, not recomputed from the bbox.
        assert_eq!(ds.images[1].gts[0].area, 2000.0);
        assert_eq!(ds.images[0].dts[0].area, 100.0);
        let ev = ds.evaluate(&CocoParams::default());
        assert!((ev.stats.ap - 1.0).abs() < 1e-9);
    }

    #[test]
    fn errors_name_the_file_and_entry() {
        let e = parse(
            GT,
            r#"[{"image_id": 9, "category_id": 7, "bbox": [0,0,1,1], "score": 1}]"#,
        )
        .unwrap_err()
        .to_string();
        assert!(e.starts_with("dt.json:") && e.contains("image_id 9"), "{e}");
        let e = parse(
            GT,
            r#"[{"image_id": 1, "category_id": 5, "bbox": [0,0,1,1], "score": 1}]"#,
        )
        .unwrap_err()
        .to_string();
        assert!(
            e.starts_with("dt.json:") && e.contains("category_id 5"),
            "{e}"
        );
        let e = parse(
            GT,
            r#"[{"image_id": 1, "category_id": 7, "bbox": [0,0,-1,1], "score": 1}]"#,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("negative"), "{e}");
        let e = parse(
            GT,
            r#"[{"image_id": 1, "category_id": 7, "bbox": [0,0,1], "score": 1}]"#,
        )
        .unwrap_err()
        .to_string();
        assert!(e.contains("4 numbers"), "{e}");
        let e = parse("{not json", "[]").unwrap_err().to_string();
        assert!(
            e.starts_with("gt.json: not a valid COCO ground-truth"),
            "{e}"
        );
        let e = parse(GT, r#"{"image_id": 1}"#).unwrap_err().to_string();
        assert!(e.starts_with("dt.json: not a valid COCO results"), "{e}");
        let bad_gt = GT.replace("\"image_id\": 2,", "\"image_id\": 5,");
        let e = parse(&bad_gt, "[]").unwrap_err().to_string();
        assert!(
            e.starts_with("gt.json:") && e.contains("annotations[1]"),
            "{e}"
        );
        let bad_gt = GT.replace("\"area\": 100", "\"area\": -4");
        assert!(
            parse(&bad_gt, "[]")
                .unwrap_err()
                .to_string()
                .contains("area")
        );
    }

    #[test]
    fn string_image_ids_and_id_zero_warning() {
        let gt = r#"{"images": [{"id": "b"}, {"id": "a"}],
            "annotations": [{"id": 0, "image_id": "a", "category_id": 1, "bbox": [0,0,5,5], "area": 25, "iscrowd": false}],
            "categories": [{"id": 1}]}"#;
        let ds = parse(gt, "[]").unwrap();
        assert_eq!(
            ds.image_ids,
            vec![ImageId::Str("a".into()), ImageId::Str("b".into())]
        );
        assert_eq!(ds.images[0].gts.len(), 1);
        assert_eq!(ds.warnings.len(), 1);
        let mixed = r#"{"images": [{"id": "b"}, {"id": 1}], "categories": []}"#;
        assert!(parse(mixed, "[]").is_err());
    }
}
