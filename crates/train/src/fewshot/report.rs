//! What a few-shot study reports: each fold, the pooled evaluation and the learning curve,
//! as JSON (serde) and Markdown tables.

use std::path::PathBuf;

use citrus_infer::TileConfig;
use citrus_metrics::Summary;

use crate::ablation::Stat;
use serde::Serialize;

/// The result of one fold (one run of the protocol).
#[derive(Debug, Clone, Serialize)]
pub struct Fold {
    /// The held-out photo (K-shot: the held-out photos, comma-separated).
    pub photo: String,
    /// Photos trained on (K).
    pub shots: usize,
    /// Draw number within its K (leave-one-out: the held-out photo's index).
    pub draw: usize,
    /// The photos trained on, by file name.
    pub trained_on: Vec<String>,
    /// The photos evaluated, by file name.
    pub held_out: Vec<String>,
    /// Boxes of the held-out photos.
    pub boxes: usize,
    /// Training tiles cut from the other photos.
    pub train_tiles: usize,
    /// Weights evaluated (the run's last epoch).
    pub weights: PathBuf,
    /// Metrics on this run's held-out photos together.
    pub summary: Summary,
    /// Seconds this session trained the fold (0 when it was already done).
    pub train_seconds: f64,
    /// Tile sides its training photos were cut at (photo pixels).
    pub train_sides: Vec<u32>,
    /// How its held-out photos were detected (recorded in its checkpoints).
    pub tiling: TileConfig,
    /// With `[fewshot] fruit_px`: the median labelled fruit side of its training photos, in
    /// photo pixels, that set `train_sides` and `tiling`.
    pub median_fruit_px: Option<f64>,
    /// With `[fewshot] match_convention`: both label conventions as the start model saw them
    /// and the scale the mix's boxes were drawn at.
    pub convention: Option<super::Convention>,
}

/// One point of the learning curve: every draw with K labelled photos.
#[derive(Debug, Clone, Serialize)]
pub struct CurvePoint {
    /// Photos trained on.
    pub shots: usize,
    /// Runs (draws) behind this point.
    pub draws: usize,
    /// mAP50 of each draw's held-out photos, over the draws.
    pub map50: Stat,
    /// mAP50-95, over the draws.
    pub map50_95: Stat,
    /// Precision, over the draws.
    pub precision: Stat,
    /// Recall, over the draws.
    pub recall: Stat,
    /// Every held-out photo of every draw of this K in one evaluation.
    pub pooled: Summary,
    /// Mean seconds a draw trained in this session (0 for reused runs).
    pub train_seconds: f64,
}

/// The whole protocol's result.
#[derive(Debug, Clone, Serialize)]
pub struct FewShotReport {
    /// `leave-one-out` or `k-shot`.
    pub protocol: String,
    /// Folds, in photo order (K-shot: by K, then draw).
    pub folds: Vec<Fold>,
    /// All held-out photos of every fold evaluated together (each by a model that did not
    /// see it; K-shot: a photo counts once per draw that held it out).
    pub pooled: Summary,
    /// The learning curve, one point per K (leave-one-out: one point, K = photos - 1).
    pub curve: Vec<CurvePoint>,
    /// The tiling the held-out photos were detected with.
    pub tiling: TileConfig,
    /// Whether each tile was also detected mirrored.
    pub augment: bool,
    /// Seconds, all folds.
    pub seconds: f64,
}

/// The curve point of K from its folds and its pooled summary.
pub(super) fn curve_point(k: usize, folds: &[Fold], pooled: Summary) -> CurvePoint {
    let of_k: Vec<&Fold> = folds.iter().filter(|f| f.shots == k).collect();
    let spread =
        |f: fn(&Summary) -> f64| Stat::of(&of_k.iter().map(|x| f(&x.summary)).collect::<Vec<_>>());
    CurvePoint {
        shots: k,
        draws: of_k.len(),
        map50: spread(|s| s.map50),
        map50_95: spread(|s| s.map50_95),
        precision: spread(|s| s.precision),
        recall: spread(|s| s.recall),
        pooled,
        train_seconds: of_k.iter().map(|f| f.train_seconds).sum::<f64>() / of_k.len().max(1) as f64,
    }
}

impl FewShotReport {
    /// Markdown: leave-one-out, one row per fold then the pooled figures; K-shot, one row
    /// per draw, the pooled figures, then the learning curve.
    pub fn markdown(&self) -> String {
        if self.protocol == "k-shot" {
            return self.kshot_markdown();
        }
        let mut s = String::from(
            "| held-out photo | boxes | train tiles | P | R | mAP50 | mAP50-95 |\n\
             | --- | --- | --- | --- | --- | --- | --- |\n",
        );
        for f in &self.folds {
            let m = &f.summary;
            s += &format!(
                "| {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
                f.photo, f.boxes, f.train_tiles, m.precision, m.recall, m.map50, m.map50_95
            );
        }
        let p = &self.pooled;
        s += &format!(
            "| **pooled ({} photos)** | {} | | {:.3} | {:.3} | **{:.3}** | **{:.3}** |\n",
            p.images, p.instances, p.precision, p.recall, p.map50, p.map50_95
        );
        s
    }

    /// The K-shot tables: the draws, then the curve (mean +- std over draws).
    fn kshot_markdown(&self) -> String {
        let mut s = String::from(
            "| K | draw | trained on | tile | mix boxes x | held-out photos | boxes | P | R | mAP50 | mAP50-95 |\n\
             | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n",
        );
        for f in &self.folds {
            let m = &f.summary;
            s += &format!(
                "| {} | {} | {} | {} | {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
                f.shots,
                f.draw,
                f.trained_on.join(", "),
                f.tiling.tile,
                f.convention
                    .map_or("-".into(), |c| format!("{:.3}", c.scale)),
                f.held_out.len(),
                f.boxes,
                m.precision,
                m.recall,
                m.map50,
                m.map50_95
            );
        }
        let p = &self.pooled;
        s += &format!(
            "| **pooled ({} held-out photos)** | | | | | | {} | {:.3} | {:.3} | **{:.3}** | **{:.3}** |\n",
            p.images, p.instances, p.precision, p.recall, p.map50, p.map50_95
        );
        s += "\nLearning curve (mean +- sample std over draws; pooled: every held-out photo of \
              every draw of that K in one evaluation):\n\n\
              | K | draws | mAP50 | mAP50-95 | P | R | pooled mAP50 | pooled mAP50-95 | train s |\n\
              | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n";
        let pm = |x: &Stat| format!("{:.3} +- {:.3}", x.mean, x.std);
        for c in &self.curve {
            s += &format!(
                "| {} | {} | {} | {} | {} | {} | {:.3} | {:.3} | {:.0} |\n",
                c.shots,
                c.draws,
                pm(&c.map50),
                pm(&c.map50_95),
                pm(&c.precision),
                pm(&c.recall),
                c.pooled.map50,
                c.pooled.map50_95,
                c.train_seconds
            );
        }
        s
    }
}
