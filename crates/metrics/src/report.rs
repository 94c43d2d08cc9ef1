//! Validation report: `metrics.json`, `metrics.txt`, and the ultralytics-style
//! plots `PR_curve.png`, `F1_curve.png`, `P_curve.png`, `R_curve.png`,
//! `confusion_matrix.png`.

use std::fmt::Write as _;
use std::path::Path;

use serde_json::Value;

use crate::ap::{ConfidenceCurves, smooth};
use crate::coco::CocoParams;
use crate::plots::{self, Legend, Line, LinePlot, PALETTE, RGBColor};
use crate::{MetricsError, Summary};

/// ultralytics stops drawing per-class lines (draws them grey) from 21 classes.
const MAX_LEGEND_CLASSES: usize = 20;

/// The readable table written to `metrics.txt` (and printed by validators):
/// ultralytics' per-class table, the block of [`crate::Explain::text`] (why the figure is
/// what it is), then pycocotools' summary.
pub fn format_table(summary: &Summary) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "{:>20} {:>8} {:>10} {:>8} {:>8} {:>8} {:>8} {:>10}",
        "Class", "Images", "Instances", "P", "R", "F1", "mAP50", "mAP50-95"
    );
    let _ = writeln!(
        s,
        "{:>20} {:>8} {:>10} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>10.3}",
        "all",
        summary.images,
        summary.instances,
        summary.precision,
        summary.recall,
        summary.f1,
        summary.map50,
        summary.map50_95
    );
    for c in summary.per_class.iter().filter(|c| c.instances > 0) {
        let _ = writeln!(
            s,
            "{:>20} {:>8} {:>10} {:>8.3} {:>8.3} {:>8.3} {:>8.3} {:>10.3}",
            c.name, c.images, c.instances, c.precision, c.recall, c.f1, c.ap50, c.ap50_95
        );
    }
    let _ = writeln!(
        s,
        "\nbest-F1 confidence {:.3}, fitness {:.5}",
        summary.best_conf,
        summary.fitness()
    );
    if summary.invalid_detections > 0 {
        let _ = writeln!(
            s,
            "{} detections dropped: non-finite score or box",
            summary.invalid_detections
        );
    }
    let _ = writeln!(s, "\n{}", summary.explain.text(summary.map50));
    let _ = writeln!(s, "COCO (pycocotools summarize):");
    s.push_str(&summary.coco.table(&CocoParams::default()));
    s
}

#[derive(serde::Serialize)]
struct MetricsFile<'a> {
    #[serde(flatten)]
    summary: &'a Summary,
    fitness: f64,
    #[serde(flatten)]
    extra: &'a serde_json::Map<String, Value>,
}

/// `metrics.json`: the summary (without curves) in field order, `fitness`, then
/// the fields of `extra` (a JSON object, or null).
pub fn metrics_json(summary: &Summary, extra: &Value) -> Result<String, MetricsError> {
    let empty = serde_json::Map::new();
    let extra = match extra {
        Value::Null => &empty,
        Value::Object(m) => m,
        other => {
            return Err(MetricsError::ExtraFields(format!(
                "extra report fields must be a JSON object, got {other}"
            )));
        }
    };
    let json = |source| MetricsError::Json {
        what: "the metrics",
        source,
    };
    let own = serde_json::to_value(summary).map_err(json)?;
    if let Some(k) = extra
        .keys()
        .find(|k| k.as_str() == "fitness" || own.get(k.as_str()).is_some())
    {
        return Err(MetricsError::ExtraFields(format!(
            "extra report field `{k}` would overwrite a metric of the same name"
        )));
    }
    let file = MetricsFile {
        summary,
        fitness: summary.fitness(),
        extra,
    };
    Ok(serde_json::to_string_pretty(&file).map_err(json)? + "\n")
}

/// Colour of the `i`-th per-class line of a plot when `n` classes have gt: the
/// palette in turn, or grey for all of them beyond [`MAX_LEGEND_CLASSES`].
fn class_color(i: usize, n: usize) -> RGBColor {
    if n > MAX_LEGEND_CLASSES {
        RGBColor(150, 150, 150)
    } else {
        PALETTE[i % PALETTE.len()]
    }
}

/// Write the report files into `dir` (created if missing): `metrics.json` and
/// `metrics.txt`, then the PR curve, the three confidence curves and the
/// confusion matrix, in that order (the first error stops it).
pub fn write_report(
    dir: impl AsRef<Path>,
    summary: &Summary,
    extra: &Value,
) -> Result<(), MetricsError> {
    let dir = dir.as_ref();
    std::fs::create_dir_all(dir).map_err(|source| MetricsError::CreateDir {
        path: dir.to_path_buf(),
        source,
    })?;
    write_text_files(dir, summary, extra)?;
    let legend = ClassLegend::new(summary);
    write_pr_curve(dir, summary, &legend)?;
    write_confidence_curves(dir, summary, &legend)?;
    write_confusion_matrix(dir, summary)
}

/// `metrics.json` (see [`metrics_json`]) and `metrics.txt` (see [`format_table`]).
fn write_text_files(dir: &Path, summary: &Summary, extra: &Value) -> Result<(), MetricsError> {
    let json = metrics_json(summary, extra)?;
    for (name, text) in [
        ("metrics.json", json),
        ("metrics.txt", format_table(summary)),
    ] {
        let path = dir.join(name);
        std::fs::write(&path, text).map_err(|source| MetricsError::Write { path, source })?;
    }
    Ok(())
}

/// How per-class lines are drawn, as ultralytics does: coloured and named in the
/// legend up to [`MAX_LEGEND_CLASSES`] classes with gt, grey and unnamed beyond.
struct ClassLegend<'a> {
    /// Class names, index = class.
    names: &'a [String],
    /// Number of classes with gt (the per-class lines of the confidence curves).
    n_with: usize,
    /// Whether per-class lines get a legend entry.
    per_class: bool,
}

impl<'a> ClassLegend<'a> {
    /// The legend rules for `summary`'s classes.
    fn new(summary: &'a Summary) -> Self {
        let n_with = summary.curves.confidence.classes_with_gt.len();
        Self {
            names: &summary.names,
            n_with,
            per_class: n_with <= MAX_LEGEND_CLASSES,
        }
    }

    /// The legend entry of class `c`: `label(name)`, or empty beyond the limit.
    fn label(&self, c: usize, label: impl FnOnce(&str) -> String) -> String {
        if self.per_class {
            label(self.names[c].as_str())
        } else {
            String::new()
        }
    }

    /// A thin per-class line, the `i`-th drawn on its plot.
    fn class_line(&self, i: usize, name: String, points: Vec<(f64, f64)>) -> Line {
        Line {
            name,
            points,
            color: class_color(i, self.n_with),
            width: 1,
        }
    }
}

/// The thick blue "all classes" line drawn over the per-class ones.
fn mean_line(name: String, points: Vec<(f64, f64)>) -> Line {
    Line {
        name,
        points,
        color: RGBColor(0, 0, 255),
        width: 3,
    }
}

/// `PR_curve.png`: COCO interpolated precision at IoU 0.5 (the curve AP50
/// integrates) per class with gt, and its mean over those classes.
fn write_pr_curve(
    dir: &Path,
    summary: &Summary,
    legend: &ClassLegend<'_>,
) -> Result<(), MetricsError> {
    let rt = &summary.curves.recall_thrs;
    let mut lines = Vec::new();
    let mut mean = vec![0.0; rt.len()];
    let mut n_pr = 0usize;
    for (c, pr) in summary.curves.pr50.iter().enumerate() {
        let Some(pr) = pr else { continue };
        for (m, v) in mean.iter_mut().zip(pr) {
            *m += v;
        }
        n_pr += 1;
        let label = legend.label(c, |name| {
            format!("{} {:.3}", name, summary.per_class[c].ap50)
        });
        let points = rt.iter().copied().zip(pr.iter().copied()).collect();
        lines.push(legend.class_line(lines.len(), label, points));
    }
    if n_pr > 0 {
        mean.iter_mut().for_each(|v| *v /= n_pr as f64);
        lines.push(mean_line(
            format!("all classes {:.3} mAP@0.5", summary.map50),
            rt.iter().copied().zip(mean).collect(),
        ));
    }
    let spec = LinePlot {
        x_range: Some((0.0, 1.0)),
        y_range: Some((0.0, 1.01)),
        legend: Legend::LowerLeft,
        ..LinePlot::new("Precision-Recall Curve", "Recall", "Precision")
    };
    plots::line_plot_with(dir.join("PR_curve.png"), &spec, &lines)
}

/// `F1_curve.png`, `P_curve.png` and `R_curve.png`: the curves over confidence.
fn write_confidence_curves(
    dir: &Path,
    summary: &Summary,
    legend: &ClassLegend<'_>,
) -> Result<(), MetricsError> {
    let cc = &summary.curves.confidence;
    for (file, title, ylabel, curves) in [
        ("F1_curve.png", "F1-Confidence Curve", "F1", &cc.f1),
        (
            "P_curve.png",
            "Precision-Confidence Curve",
            "Precision",
            &cc.precision,
        ),
        (
            "R_curve.png",
            "Recall-Confidence Curve",
            "Recall",
            &cc.recall,
        ),
    ] {
        let lines = confidence_lines(cc, curves, legend);
        let spec = LinePlot {
            x_range: Some((0.0, 1.0)),
            y_range: Some((0.0, 1.01)),
            legend: if ylabel == "Recall" {
                Legend::LowerLeft
            } else {
                Legend::LowerRight
            },
            ..LinePlot::new(title, "Confidence", ylabel)
        };
        plots::line_plot_with(dir.join(file), &spec, &lines)?;
    }
    Ok(())
}

/// The lines of one confidence plot: `curves[c]` for each class with gt, then
/// the smoothed class mean as ultralytics draws it, labelled with its maximum
/// and the confidence where it is reached (the first, on ties).
fn confidence_lines(
    cc: &ConfidenceCurves,
    curves: &[Vec<f64>],
    legend: &ClassLegend<'_>,
) -> Vec<Line> {
    let conf = &cc.conf;
    let mut lines = Vec::new();
    for &c in &cc.classes_with_gt {
        let points = conf
            .iter()
            .copied()
            .zip(curves[c].iter().copied())
            .collect();
        lines.push(legend.class_line(lines.len(), legend.label(c, str::to_string), points));
    }
    if legend.n_with > 0 {
        let y = smooth(&cc.mean_curve(curves), 0.05);
        let (mut bi, mut bv) = (0usize, f64::NEG_INFINITY);
        for (i, &v) in y.iter().enumerate() {
            if v > bv {
                (bi, bv) = (i, v);
            }
        }
        lines.push(mean_line(
            format!("all classes {:.2} at {:.3}", bv, conf[bi]),
            conf.iter().copied().zip(y).collect(),
        ));
    }
    lines
}

/// `confusion_matrix.png`: the matrix normalized per true class, with the class
/// names and "background" as labels.
fn write_confusion_matrix(dir: &Path, summary: &Summary) -> Result<(), MetricsError> {
    let mut labels: Vec<String> = summary.names.clone();
    labels.push("background".into());
    plots::confusion_matrix_plot(
        dir.join("confusion_matrix.png"),
        &format!(
            "Confusion Matrix Normalized (conf {}, IoU {})",
            summary.confusion.conf, summary.confusion.iou_thres
        ),
        &summary.confusion.normalized(),
        &labels,
    )
}
