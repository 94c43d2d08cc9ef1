//! The COCO-files job: a results file against a ground-truth file, as pycocotools'
//! `COCOeval` (bbox). The one implementation behind both `coco_eval` (this crate, no Burn)
//! and `eval --coco-gt --coco-dt` (citrus-train), so their output cannot drift.

use std::io::Write;
use std::path::Path;

use citrus_core::fs::{check_output, write_atomic};

use crate::MetricsError;
use crate::coco::{CocoEval, CocoParams};
use crate::coco_json::load_dataset;

/// Loads `gt` and `dt`, writes their warnings and a one-line count to `log`, evaluates with
/// pycocotools' default parameters, prints its 12-line summary table to `out` and, with
/// `json`, writes the 12 numbers there (pycocotools' key order; the folder is created).
///
/// `json` is checked before anything is read: it must not be `gt` or `dt` and, if it
/// exists, must be a regular file. The file is replaced atomically.
pub fn evaluate_coco_files(
    gt: &Path,
    dt: &Path,
    json: Option<&Path>,
    out: &mut dyn Write,
    log: &mut dyn Write,
) -> Result<CocoEval, MetricsError> {
    if let Some(json) = json {
        check_output(json, &[gt, dt])?;
    }
    let ds = load_dataset(gt, dt)?;
    for w in &ds.warnings {
        writeln!(log, "warning: {w}").map_err(MetricsError::Output)?;
    }
    let n_gt: usize = ds.images.iter().map(|i| i.gts.len()).sum();
    let n_dt: usize = ds.images.iter().map(|i| i.dts.len()).sum();
    writeln!(
        log,
        "{} images, {} categories, {n_gt} annotations, {n_dt} detections",
        ds.images.len(),
        ds.category_ids.len()
    )
    .map_err(MetricsError::Output)?;
    let params = CocoParams::default();
    let ev = ds.evaluate(&params);
    write!(out, "{}", ev.stats.table(&params)).map_err(MetricsError::Output)?;
    out.flush().map_err(MetricsError::Output)?;
    if let Some(json) = json {
        if let Some(dir) = json.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|source| MetricsError::CreateDir {
                path: dir.to_path_buf(),
                source,
            })?;
        }
        let text =
            serde_json::to_string_pretty(&ev.stats).map_err(|source| MetricsError::Json {
                what: "the COCO summary",
                source,
            })? + "\n";
        write_atomic(json, text.as_bytes())?;
    }
    Ok(ev)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(tag: &str) -> std::path::PathBuf {
        let d =
            std::env::temp_dir().join(format!("citrus-coco-files-{tag}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    const GT: &str = r#"{"images": [{"id": 1}],
        "annotations": [{"id": 1, "image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "area": 100, "iscrowd": 0}],
        "categories": [{"id": 1, "name": "orange"}]}"#;
    const DT: &str = r#"[{"image_id": 1, "category_id": 1, "bbox": [0, 0, 10, 10], "score": 0.9}]"#;

    #[test]
    fn prints_table_and_writes_json() {
        let d = tmp("ok");
        let (gt, dt) = (d.join("gt.json"), d.join("dt.json"));
        std::fs::write(&gt, GT).unwrap();
        std::fs::write(&dt, DT).unwrap();
        let json = d.join("sub/out.json");
        let (mut out, mut log) = (Vec::new(), Vec::new());
        let ev = evaluate_coco_files(&gt, &dt, Some(&json), &mut out, &mut log).unwrap();
        assert!((ev.stats.ap - 1.0).abs() < 1e-12, "{}", ev.stats.ap);
        let out = String::from_utf8(out).unwrap();
        assert_eq!(out.lines().count(), 12);
        assert!(out.lines().next().unwrap().ends_with(" = 1.000"), "{out}");
        let log = String::from_utf8(log).unwrap();
        assert_eq!(log, "1 images, 1 categories, 1 annotations, 1 detections\n");
        let back: crate::CocoStats =
            serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
        // serde_json's default parser is not exactly round-trip: compare to 1e-12.
        for (a, b) in back.to_array().iter().zip(ev.stats.to_array()) {
            assert!((a - b).abs() < 1e-12, "{a} vs {b}");
        }
    }

    #[test]
    fn refuses_json_over_an_input_before_reading() {
        let d = tmp("same");
        let (gt, dt) = (d.join("gt.json"), d.join("dt.json"));
        std::fs::write(&gt, GT).unwrap();
        std::fs::write(&dt, DT).unwrap();
        let e = evaluate_coco_files(&gt, &dt, Some(&dt), &mut Vec::new(), &mut Vec::new())
            .unwrap_err()
            .to_string();
        assert!(e.contains("refusing to overwrite"), "{e}");
        assert_eq!(std::fs::read_to_string(&dt).unwrap(), DT);
    }
}
