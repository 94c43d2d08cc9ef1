//! The trial's results: one [`FruitRecord`] per target fruit, the localization accuracy
//! over them, and the [`TrialReport`] with the paper's figures beside ours.

use serde::Serialize;
use std::collections::BTreeMap;

/// What became of one target fruit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FruitOutcome {
    /// In the basket.
    Picked,
    /// No detection matched it.
    NotDetected,
    /// Detected, but no valid depth (or box) to localize it from.
    Unlocalizable,
    /// Localized, but no grasp within the joint, floor or claw limits.
    Unreachable,
    /// The claw missed it, rejected it or faulted.
    GraspFailed,
    /// Lost between the tree and the basket.
    Dropped,
}

impl FruitOutcome {
    /// Every outcome, in report order.
    pub const ALL: [FruitOutcome; 6] = [
        FruitOutcome::Picked,
        FruitOutcome::NotDetected,
        FruitOutcome::Unlocalizable,
        FruitOutcome::Unreachable,
        FruitOutcome::GraspFailed,
        FruitOutcome::Dropped,
    ];

    /// The outcome's key in the report (as serialized).
    pub fn key(&self) -> &'static str {
        match self {
            FruitOutcome::Picked => "picked",
            FruitOutcome::NotDetected => "not_detected",
            FruitOutcome::Unlocalizable => "unlocalizable",
            FruitOutcome::Unreachable => "unreachable",
            FruitOutcome::GraspFailed => "grasp_failed",
            FruitOutcome::Dropped => "dropped",
        }
    }
}

/// One target fruit's fate.
#[derive(Debug, Clone, Serialize)]
pub struct FruitRecord {
    /// Scene index.
    pub scene: usize,
    /// The fruit's index in the scene's truth.
    pub index: usize,
    /// What became of it.
    pub outcome: FruitOutcome,
    /// Why, for the failures that have a reason.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// Visible fraction of its silhouette, 0..=1.
    pub visible_fraction: f64,
    /// True centre, camera frame, mm.
    pub true_centre_mm: [f64; 3],
    /// True diameter, mm.
    pub true_diameter_mm: f64,
    /// Localized centre, camera frame, mm (when detected and localized).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimated_centre_mm: Option<[f64; 3]>,
    /// Diameter from the box width, mm (when localized).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimated_diameter_mm: Option<f64>,
    /// The claw enveloped this fruit (positioning success).
    pub positioned: bool,
}

/// One value per camera axis.
#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct Axes {
    /// X (right).
    pub x: f64,
    /// Y (down).
    pub y: f64,
    /// Z (forward).
    pub z: f64,
}

/// Localization accuracy over the detected, localized targets (camera frame).
#[derive(Debug, Clone, Serialize, Default)]
pub struct LocalizationStats {
    /// Targets localized (the MAE and RMSE are over these).
    pub localized: usize,
    /// Mean absolute error per axis, mm (0 when nothing was localized).
    pub mae_mm: Axes,
    /// Mean of |error| / |true coordinate| per axis, over the fruit whose true coordinate on
    /// that axis is at least `mape_floor_mm` from zero (a percentage of a near-zero coordinate
    /// means nothing); `mape_counts` says how many (0 when none: the value is then 0 and
    /// means "no data").
    pub mape_pct: Axes,
    /// Fruit behind each axis's MAPE.
    pub mape_counts: [usize; 3],
    /// Smallest |true coordinate| that enters the MAPE, mm.
    pub mape_floor_mm: f64,
    /// RMS of the 3D error, mm.
    pub rmse_3d_mm: f64,
    /// Mean absolute diameter error, mm.
    pub diameter_mae_mm: f64,
}

/// The picking-robot paper's field results (CA-YOLOv7 robot), for comparison.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PaperFigures {
    /// Positioning success rate, 0..=1.
    pub positioning_success_rate: f64,
    /// Picking success rate, 0..=1.
    pub picking_success_rate: f64,
    /// Mean localization deviation per axis, percent.
    pub deviation_pct: Axes,
}

/// The paper's figures: positioning 87.15 %, picking 82.4 %, deviations 1.02 / 1.57 / 2.02 %.
pub const PAPER: PaperFigures = PaperFigures {
    positioning_success_rate: 0.8715,
    picking_success_rate: 0.824,
    deviation_pct: Axes {
        x: 1.02,
        y: 1.57,
        z: 2.02,
    },
};

/// A whole trial's results.
#[derive(Debug, Clone, Serialize)]
pub struct TrialReport {
    /// The trial's seed.
    pub seed: u64,
    /// The detector's name.
    pub detector: String,
    /// Scenes rendered.
    pub scenes: usize,
    /// Target fruit seen (the rates are over these).
    pub n_fruits: usize,
    /// Fraction of targets the claw enveloped (0 when there were none).
    pub positioning_success_rate: f64,
    /// Fraction of targets in the basket (0 when there were none).
    pub picking_success_rate: f64,
    /// Count per [`FruitOutcome::key`].
    pub outcomes: BTreeMap<String, usize>,
    /// Localization accuracy.
    pub localization: LocalizationStats,
    /// Detections matching no target fruit (each was attempted like a real one).
    pub false_positives: usize,
    /// Perception frames per second (detect + localize + transform + IK and ordering).
    pub fps: f64,
    /// Scene rendering frames per second (the simulator's own cost, not the robot's).
    pub render_fps: f64,
    /// Simulated robot time (arm and claw motion), s.
    pub robot_time_s: f64,
    /// Simulated robot time per attempted pick, s.
    pub mean_cycle_time_s: f64,
    /// Picks attempted.
    pub attempts: usize,
    /// Of these, at a fruit already picked (by the truth): 0 is the goal.
    pub double_attempts: usize,
    /// Candidates not attempted because the pick memory knew them as a fruit already
    /// picked (a second box on it).
    pub skipped_as_picked: usize,
    /// Hand-eye calibration error drawn for this trial: degrees and mm.
    pub hand_eye_error: [f64; 2],
    /// The paper's figures.
    pub paper: PaperFigures,
    /// One record per target fruit.
    pub fruits: Vec<FruitRecord>,
}

/// Per-axis MAE and MAPE over the localized records.
pub fn localization_stats(records: &[FruitRecord], mape_floor_mm: f64) -> LocalizationStats {
    let mut s = LocalizationStats {
        mape_floor_mm,
        ..Default::default()
    };
    let mut abs = [0.0; 3];
    let mut pct = [0.0; 3];
    let mut sq = 0.0;
    let mut dia = 0.0;
    for r in records {
        let Some(e) = r.estimated_centre_mm else {
            continue;
        };
        s.localized += 1;
        for i in 0..3 {
            let err = (e[i] - r.true_centre_mm[i]).abs();
            abs[i] += err;
            sq += err * err;
            if r.true_centre_mm[i].abs() >= mape_floor_mm {
                pct[i] += 100.0 * err / r.true_centre_mm[i].abs();
                s.mape_counts[i] += 1;
            }
        }
        dia += (r.estimated_diameter_mm.unwrap_or(0.0) - r.true_diameter_mm).abs();
    }
    if s.localized > 0 {
        let n = s.localized as f64;
        s.mae_mm = Axes {
            x: abs[0] / n,
            y: abs[1] / n,
            z: abs[2] / n,
        };
        s.rmse_3d_mm = (sq / n).sqrt();
        s.diameter_mae_mm = dia / n;
    }
    let m = |i: usize| {
        if s.mape_counts[i] > 0 {
            pct[i] / s.mape_counts[i] as f64
        } else {
            0.0
        }
    };
    s.mape_pct = Axes {
        x: m(0),
        y: m(1),
        z: m(2),
    };
    s
}

/// "no data" in the place of a percentage computed over nothing (a 0.00 % there would read
/// as a perfect result).
const NO_DATA: &str = "no data";

impl TrialReport {
    /// Human-readable summary with the paper's figures beside ours.
    pub fn summary(&self) -> String {
        let l = &self.localization;
        let mut s = String::new();
        s += &format!(
            "simulated field trial: seed {}, {} scenes, {} target fruit, detector {}\n",
            self.seed, self.scenes, self.n_fruits, self.detector
        );
        s += &format!("{:<28}{:>12}{:>12}\n", "", "ours", "paper");
        for (name, ours, paper) in [
            (
                "positioning success",
                self.positioning_success_rate,
                self.paper.positioning_success_rate,
            ),
            (
                "picking success",
                self.picking_success_rate,
                self.paper.picking_success_rate,
            ),
        ] {
            let ours = if self.n_fruits > 0 {
                format!("{:>11.2}%", 100.0 * ours)
            } else {
                format!("{NO_DATA:>12}")
            };
            s += &format!("{name:<28}{ours}{:>11.2}%\n", 100.0 * paper);
        }
        for (i, (name, ours, paper, mae)) in [
            ("X", l.mape_pct.x, self.paper.deviation_pct.x, l.mae_mm.x),
            ("Y", l.mape_pct.y, self.paper.deviation_pct.y, l.mae_mm.y),
            ("Z", l.mape_pct.z, self.paper.deviation_pct.z, l.mae_mm.z),
        ]
        .into_iter()
        .enumerate()
        {
            let label = format!("deviation {name} (MAPE)");
            if l.mape_counts[i] > 0 {
                s += &format!("{label:<28}{ours:>11.2}%{paper:>11.2}%   (MAE {mae:.1} mm)\n");
            } else {
                s += &format!(
                    "{label:<28}{NO_DATA:>12}{paper:>11.2}%   (no fruit localized {} mm or more off axis {name})\n",
                    l.mape_floor_mm
                );
            }
        }
        s += "outcomes:";
        for (k, v) in &self.outcomes {
            s += &format!(" {k} {v}");
        }
        s += &format!(
            "\nlocalized {} (3D RMSE {:.1} mm, diameter MAE {:.1} mm), false positives {}\n",
            l.localized, l.rmse_3d_mm, l.diameter_mae_mm, self.false_positives
        );
        s += &format!(
            "perception {:.1} fps, render {:.1} fps, robot time {:.1} s over {} picks ({:.1} s per pick)\n",
            self.fps, self.render_fps, self.robot_time_s, self.attempts, self.mean_cycle_time_s
        );
        s += &format!(
            "hand-eye error drawn: {:.2} deg, {:.1} mm\n",
            self.hand_eye_error[0], self.hand_eye_error[1]
        );
        s
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(truth: [f64; 3], est: Option<[f64; 3]>) -> FruitRecord {
        FruitRecord {
            scene: 0,
            index: 0,
            outcome: FruitOutcome::Picked,
            reason: None,
            visible_fraction: 1.0,
            true_centre_mm: truth,
            true_diameter_mm: 60.0,
            estimated_centre_mm: est,
            estimated_diameter_mm: est.map(|_| 62.0),
            positioned: true,
        }
    }

    #[test]
    fn stats_closed_form() {
        let recs = [
            record([100.0, -200.0, 700.0], Some([102.0, -196.0, 707.0])),
            // X and Y within the floor of zero: left out of those axes' MAPE only.
            record([10.0, 20.0, 800.0], Some([13.0, 20.0, 792.0])),
            record([0.0, 0.0, 600.0], None),
        ];
        let s = localization_stats(&recs, 50.0);
        assert_eq!(s.localized, 2);
        assert_eq!(s.mape_counts, [1, 1, 2]);
        assert_eq!(s.mae_mm.x, 2.5);
        assert_eq!(s.mae_mm.z, 7.5);
        assert_eq!(s.mape_pct.x, 2.0);
        assert_eq!(s.mape_pct.y, 2.0);
        assert_eq!(
            s.mape_pct.z,
            (100.0 * 7.0 / 700.0 + 100.0 * 8.0 / 800.0) / 2.0
        );
        assert_eq!(s.diameter_mae_mm, 2.0);
        let sq: f64 = 4.0 + 16.0 + 49.0 + 9.0 + 64.0;
        assert_eq!(s.rmse_3d_mm, (sq / 2.0).sqrt());
    }

    #[test]
    fn summary_says_no_data_instead_of_zero_percent() {
        let rep = TrialReport {
            seed: 1,
            detector: "d".into(),
            scenes: 0,
            n_fruits: 0,
            positioning_success_rate: 0.0,
            picking_success_rate: 0.0,
            outcomes: BTreeMap::new(),
            localization: localization_stats(&[], 50.0),
            false_positives: 0,
            fps: 0.0,
            render_fps: 0.0,
            robot_time_s: 0.0,
            mean_cycle_time_s: 0.0,
            attempts: 0,
            double_attempts: 0,
            skipped_as_picked: 0,
            hand_eye_error: [0.0; 2],
            paper: PAPER,
            fruits: Vec::new(),
        };
        let s = rep.summary();
        assert!(!s.contains("0.00%"), "{s}");
        assert_eq!(s.matches("no data").count(), 5, "{s}");
        // The paper's column is still there.
        assert!(s.contains("87.15%") && s.contains("2.02%"), "{s}");
    }
}
