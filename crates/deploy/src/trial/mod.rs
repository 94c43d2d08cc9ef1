//! A simulated field trial: scenes (RGB, aligned depth, true fruit) go through detection,
//! localization, hand-eye, IK, ordering and picking with the simulated arm and claw, under
//! the error model of `SimulationConfig` (detector misses for occluded fruit and box jitter,
//! the depth map's own noise and holes, hand-eye calibration error, joint offsets and noise,
//! fruit out of reach or out of the claw's range, slips and missed stems).
//!
//! The world knows the truth: a grasp succeeds only if the fruit's true centre is inside
//! the claw's capture zone at the true flange pose. Rates are over the target fruit (those
//! visible enough to be labelled): positioning success = the claw enveloped the fruit,
//! picking success = the fruit ended in the basket.
//!
//! - `citrus_robot::perception` (not here: `deploy run` needs it too): the [`Frame`], the
//!   [`FruitDetector`] trait, the ground-truth detector and the matching of detections to
//!   the truth;
//! - `world`: the simulated world, arm and claw;
//! - [`report`]: records, localization statistics, the [`TrialReport`];
//! - here: the loop, one scene at a time in named steps: perceive (detect and match),
//!   localize, order, pick, record.

use citrus_core::bounds::{self, BoundsError};
use nalgebra::{Isometry3, Point3};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use std::collections::BTreeMap;
use std::time::Instant;

use citrus_robot::arm::Arm;
use citrus_robot::config::Robot;
use citrus_robot::field::memory::{Decision, PickMemory, PickMemoryConfig};
use citrus_robot::localization::{FruitLocation, localize};
use citrus_robot::order::{Candidate, PickOrder, order};
use citrus_robot::pick::{PickOutcome, execute_pick, move_to, plan_pick};

mod error;
pub mod report;
mod world;

#[cfg(test)]
pub(crate) mod test_scene;
#[cfg(test)]
mod tests;

use crate::scenes::FrameError;
use citrus_robot::perception::{Frame, FruitBox, FruitDetector, match_detections};
pub use error::TrialError;
pub use report::{
    Axes, FruitOutcome, FruitRecord, LocalizationStats, PAPER, PaperFigures, TrialReport,
    localization_stats,
};

use world::{FruitState, Rig};

/// Most target fruit one trial may ask for.
pub const MAX_TRIAL_FRUITS: usize = 100_000;
/// Most scenes one trial may render.
pub const MAX_TRIAL_SCENES: usize = 100_000;

/// Trial parameters.
#[derive(Debug, Clone, Copy)]
pub struct TrialOptions {
    /// Seed of everything random in the trial (scenes, errors, detector).
    pub seed: u64,
    /// Target fruit to attempt in total.
    pub n_fruits: usize,
    /// Give up after this many scenes even if fewer targets were seen.
    pub max_scenes: usize,
}

impl TrialOptions {
    /// Both counts at least 1 and at most [`MAX_TRIAL_FRUITS`] / [`MAX_TRIAL_SCENES`].
    pub fn validate(&self) -> Result<(), BoundsError> {
        bounds::in_range("n_fruits", self.n_fruits, 1, MAX_TRIAL_FRUITS)?;
        bounds::in_range("max_scenes", self.max_scenes, 1, MAX_TRIAL_SCENES)?;
        Ok(())
    }
}

/// The attempts of one scene's picks.
#[derive(Debug, Clone, Copy, Default)]
struct Tally {
    /// Picks attempted.
    attempts: usize,
    /// Of these, at a fruit already picked (by the truth).
    double_attempts: usize,
    /// Candidates the pick memory skipped as a fruit already picked.
    skipped: usize,
}

/// What the robot made of one frame, before it moves.
struct Perception {
    /// Detections, in the detector's order.
    dets: Vec<FruitBox>,
    /// `matched[det]`: the target fruit that detection is.
    matched: Vec<Option<usize>>,
    /// `locs[det]`: the localized fruit, or why not.
    locs: Vec<Result<FruitLocation, String>>,
    /// The localized detections with their grasp joints (base frame).
    cands: Vec<Candidate>,
    /// Why a candidate has no grasp joints.
    unreachable_reason: BTreeMap<usize, String>,
    /// The pick order over `cands`.
    order: PickOrder,
}

/// One scene of the trial.
struct Scene<'a> {
    robot: &'a Robot,
    index: usize,
    frame: Frame,
    /// `targets[t]`: fruit t is visible enough to label and within the requested count.
    targets: Vec<bool>,
}

impl Scene<'_> {
    /// Detects and matches the detections to the targets.
    fn perceive(
        &self,
        detector: &mut dyn FruitDetector,
    ) -> Result<(Vec<FruitBox>, Vec<Option<usize>>), TrialError> {
        let dets = detector.detect(&self.frame)?;
        let matched = match_detections(&dets, &self.frame.truth, &self.targets, 0.5);
        Ok((dets, matched))
    }

    /// Localizes every detection in the camera frame.
    fn localize(&self, dets: &[FruitBox]) -> Vec<Result<FruitLocation, String>> {
        let r = self.robot;
        dets.iter()
            .map(|d| {
                localize(
                    d.bbox,
                    &self.frame.depth,
                    &r.intrinsics,
                    &r.cfg.localization,
                )
                .map_err(|e| e.to_string())
            })
            .collect()
    }

    /// The localized fruit in the base frame with their grasp joints from where the arm
    /// is, and the pick order over them.
    fn order(
        &self,
        locs: &[Result<FruitLocation, String>],
        est_cam: &Isometry3<f64>,
        here: &citrus_robot::joints::Joints,
    ) -> (Vec<Candidate>, BTreeMap<usize, String>, PickOrder) {
        let r = self.robot;
        let mut cands = Vec::new();
        let mut unreachable_reason = BTreeMap::new();
        for (d, loc) in locs.iter().enumerate() {
            if let Ok(l) = loc {
                let p = (est_cam * Point3::from(l.centre() * 1e-3)).coords;
                let q = match plan_pick(&r.kin, &r.pick, &p, here) {
                    Ok(plan) => Some(plan.grasp_joints()),
                    Err(e) => {
                        unreachable_reason.insert(d, e.to_string());
                        None
                    }
                };
                cands.push(Candidate {
                    id: d,
                    position: p,
                    grasp_joints: q,
                });
            }
        }
        let pick_order = order(&cands, here, r.cfg.order, &r.kin.limits);
        (cands, unreachable_reason, pick_order)
    }

    /// Picks in order, replanning each from the measured joints, with `deploy run`'s pick
    /// memory (a candidate within its radius of a fruit picked in this scene is that fruit
    /// again, a second box on it: skipped). Returns each attempted detection's outcome and
    /// the tally of attempts.
    fn pick(
        &self,
        rig: &mut Rig,
        p: &Perception,
    ) -> Result<(BTreeMap<usize, (FruitOutcome, Option<String>)>, Tally), TrialError> {
        let r = self.robot;
        let mut tally = Tally::default();
        let mut attempt = BTreeMap::new();
        let mut memory = PickMemory::new(PickMemoryConfig::default());
        // Targets picked so far, by the truth: what a double attempt is measured against.
        let mut picked: Vec<usize> = Vec::new();
        for &d in &p.order.sequence {
            let Some(c) = p.cands.iter().find(|c| c.id == d) else {
                continue; // the order only holds candidates' ids
            };
            if memory.decide(&c.position) != Decision::Attempt {
                tally.skipped += 1;
                continue;
            }
            let plan = match plan_pick(&r.kin, &r.pick, &c.position, &rig.arm.joints()) {
                Ok(p) => p,
                Err(e) => {
                    attempt.insert(d, (FruitOutcome::Unreachable, Some(e.to_string())));
                    continue;
                }
            };
            tally.attempts += 1;
            if self.is_picked_fruit(p, d, &picked) {
                tally.double_attempts += 1;
            }
            let res = match execute_pick(&mut rig.arm, &mut rig.claw, &r.kin, &r.pick, &plan) {
                Ok(PickOutcome::Picked { .. }) => (FruitOutcome::Picked, None),
                Ok(PickOutcome::GraspFailed { reason }) => {
                    (FruitOutcome::GraspFailed, Some(reason))
                }
                Ok(PickOutcome::Dropped) => (
                    FruitOutcome::Dropped,
                    Some("fruit lost before the basket".into()),
                ),
                Err(e) => {
                    // A fault stops this pick; recover by going back to the basket pose.
                    let reason = format!("fault: {e}");
                    let _ = rig.claw.release();
                    move_to(&mut rig.arm, &r.kin, &r.pick, &r.pick.basket_joints)?;
                    (FruitOutcome::GraspFailed, Some(reason))
                }
            };
            let got = res.0 == FruitOutcome::Picked;
            memory.record(&c.position, self.index, got);
            if let (true, Some(t)) = (got, p.matched[d]) {
                picked.push(t);
            }
            attempt.insert(d, res);
        }
        for d in &p.order.unreachable {
            attempt.insert(
                *d,
                (
                    FruitOutcome::Unreachable,
                    p.unreachable_reason.get(d).cloned(),
                ),
            );
        }
        Ok((attempt, tally))
    }

    /// Whether detection `d` is a fruit of `picked` (targets, by the truth): its match, or
    /// for a detection matching no target, a box overlapping a picked fruit's (IoU 0.3).
    fn is_picked_fruit(&self, p: &Perception, d: usize, picked: &[usize]) -> bool {
        match p.matched[d] {
            Some(t) => picked.contains(&t),
            None => picked.iter().any(|&t| {
                self.frame
                    .true_box(t)
                    .is_some_and(|b| citrus_core::geometry::iou(&p.dets[d].bbox, &b) >= 0.3)
            }),
        }
    }

    /// One record per target; the world has the last word on what was picked.
    fn record(
        &self,
        rig: &Rig,
        p: &Perception,
        attempt: &BTreeMap<usize, (FruitOutcome, Option<String>)>,
    ) -> Vec<FruitRecord> {
        let w = rig.world.borrow();
        let mut out = Vec::new();
        for (t, tf) in self.frame.truth.iter().enumerate() {
            if !self.targets[t] {
                continue;
            }
            let det = p.matched.iter().position(|m| *m == Some(t));
            let wf = &w.fruits[t];
            let mut rec = FruitRecord {
                scene: self.index,
                index: t,
                outcome: FruitOutcome::NotDetected,
                reason: None,
                visible_fraction: tf.visible_fraction,
                true_centre_mm: tf.center_mm,
                true_diameter_mm: 2.0 * tf.radius_mm,
                estimated_centre_mm: None,
                estimated_diameter_mm: None,
                positioned: wf.positioned,
            };
            if let Some(d) = det {
                match &p.locs[d] {
                    Err(e) => {
                        rec.outcome = FruitOutcome::Unlocalizable;
                        rec.reason = Some(e.clone());
                    }
                    Ok(l) => {
                        rec.estimated_centre_mm = Some(l.centre_mm);
                        rec.estimated_diameter_mm = Some(2.0 * l.radius_mm);
                        let (o, r) = attempt
                            .get(&d)
                            .cloned()
                            .unwrap_or((FruitOutcome::Unreachable, None));
                        rec.outcome = o;
                        rec.reason = r;
                    }
                }
            }
            if wf.state == FruitState::InBasket {
                rec.outcome = FruitOutcome::Picked;
                rec.reason = None;
            } else if rec.outcome == FruitOutcome::Picked {
                rec.outcome = FruitOutcome::GraspFailed;
                rec.reason = Some("the claw took a neighbouring fruit".into());
            }
            out.push(rec);
        }
        out
    }
}

/// Marks the fruit visible enough to label as targets, up to `left` of them.
fn choose_targets(frame: &Frame, min_visible_fraction: f64, mut left: usize) -> Vec<bool> {
    frame
        .truth
        .iter()
        .map(|f| {
            let visible = f.bbox.is_some() && f.visible_fraction >= min_visible_fraction;
            if visible && left > 0 {
                left -= 1;
                true
            } else {
                false
            }
        })
        .collect()
}

/// Runs a trial. `render(scene_index, scene_seed)` produces a frame.
pub fn run_trial(
    robot: &Robot,
    opts: &TrialOptions,
    detector: &mut dyn FruitDetector,
    render: &mut dyn FnMut(usize, u64) -> Result<Frame, FrameError>,
) -> Result<TrialReport, TrialError> {
    opts.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    let mut rig = Rig::new(robot, &mut rng)?;

    let mut records: Vec<FruitRecord> = Vec::new();
    let (mut perception_s, mut render_s) = (0.0, 0.0);
    let mut false_positives = 0usize;
    let (mut attempts, mut double_attempts, mut skipped_as_picked) = (0usize, 0usize, 0usize);
    let mut frames = 0usize;
    let mut index = 0usize;
    while records.len() < opts.n_fruits && index < opts.max_scenes {
        let t0 = Instant::now();
        let frame = render(
            index,
            opts.seed.wrapping_mul(1_000_003).wrapping_add(index as u64),
        )?;
        render_s += t0.elapsed().as_secs_f64();
        frames += 1;
        if frame.depth.width() != robot.intrinsics.width
            || frame.depth.height() != robot.intrinsics.height
        {
            return Err(TrialError::SceneSize {
                width: frame.depth.width(),
                height: frame.depth.height(),
                camera_width: robot.intrinsics.width,
                camera_height: robot.intrinsics.height,
            });
        }
        let targets = choose_targets(
            &frame,
            robot.cfg.simulation.min_visible_fraction,
            opts.n_fruits - records.len(),
        );
        let (true_cam, est_cam) = rig.camera_poses(robot);
        rig.place_fruit(&frame.truth, &true_cam);
        let scene = Scene {
            robot,
            index,
            frame,
            targets,
        };

        let t1 = Instant::now();
        let (dets, matched) = scene.perceive(detector)?;
        let locs = scene.localize(&dets);
        let (cands, unreachable_reason, order) = scene.order(&locs, &est_cam, &rig.arm.joints());
        let p = Perception {
            dets,
            matched,
            locs,
            cands,
            unreachable_reason,
            order,
        };
        perception_s += t1.elapsed().as_secs_f64();

        let (attempt, tally) = scene.pick(&mut rig, &p)?;
        attempts += tally.attempts;
        double_attempts += tally.double_attempts;
        skipped_as_picked += tally.skipped;
        false_positives += p.matched.iter().filter(|m| m.is_none()).count();
        debug_assert_eq!(p.matched.len(), p.dets.len());
        records.extend(scene.record(&rig, &p, &attempt));
        index += 1;
    }

    let n = records.len();
    let rate = |f: &dyn Fn(&FruitRecord) -> bool| {
        if n == 0 {
            0.0
        } else {
            records.iter().filter(|r| f(r)).count() as f64 / n as f64
        }
    };
    let positioning = rate(&|r| r.positioned);
    let picking = rate(&|r| r.outcome == FruitOutcome::Picked);
    let mut outcomes = BTreeMap::new();
    for o in FruitOutcome::ALL {
        outcomes.insert(
            o.key().to_string(),
            records.iter().filter(|r| r.outcome == o).count(),
        );
    }
    let robot_time_s = rig.robot_time_s();
    let per_s = |count: usize, s: f64| if s > 0.0 { count as f64 / s } else { 0.0 };
    Ok(TrialReport {
        seed: opts.seed,
        detector: detector.name(),
        scenes: index,
        n_fruits: n,
        positioning_success_rate: positioning,
        picking_success_rate: picking,
        outcomes,
        localization: localization_stats(&records, 50.0),
        false_positives,
        fps: per_s(frames, perception_s),
        render_fps: per_s(frames, render_s),
        robot_time_s,
        mean_cycle_time_s: if attempts > 0 {
            robot_time_s / attempts as f64
        } else {
            0.0
        },
        attempts,
        double_attempts,
        skipped_as_picked,
        hand_eye_error: rig.hand_eye_error,
        paper: PAPER,
        fruits: records,
    })
}
