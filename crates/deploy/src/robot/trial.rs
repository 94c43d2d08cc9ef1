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

use anyhow::Result;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use std::cell::RefCell;
use std::collections::BTreeMap;
use std::rc::Rc;
use std::time::Instant;

use super::arm::{Arm, ArmError, Joints, SimArm, gaussian};
use super::claw::{ClawController, ClawError, ClawHardware, SimClaw, Stepper};
use super::config::Robot;
use super::handeye::HandEyeMode;
use super::localization::{DepthImage, FruitLocation, localize};
use super::order::{Candidate, order};
use super::pick::{PickOutcome, execute_pick, plan_pick, tcp_position};
use super::trajectory::JointMove;

/// A fruit as the renderer knows it (camera frame, mm).
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct TrueFruit {
    pub centre_mm: [f64; 3],
    pub radius_mm: f64,
    /// Box of the visible part (xa, ya, xb, yb), px; `None` if fully hidden.
    pub visible_box: Option<[f64; 4]>,
    /// Visible fraction of the fruit's silhouette, 0..1.
    pub visible_fraction: f64,
}

/// One camera frame and its truth.
#[derive(Debug, Clone)]
pub struct Frame {
    pub width: u32,
    pub height: u32,
    /// Interleaved RGB8, row-major (may be empty for depth-only tests).
    pub rgb: Vec<u8>,
    pub depth: DepthImage,
    pub truth: Vec<TrueFruit>,
}

/// A detection, pixels.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Detection {
    pub bbox: [f64; 4],
    pub score: f64,
}

/// A fruit detector. Neural detectors use `frame.rgb`; the ground-truth one reads `frame.truth`.
pub trait Detector {
    fn name(&self) -> String;
    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>>;
}

/// Detections from the true visible boxes, with misses (more for occluded fruit) and jitter.
pub struct GroundTruthDetector {
    pub miss_rate: f64,
    pub miss_rate_occluded: f64,
    pub occlusion_threshold: f64,
    pub min_visible_fraction: f64,
    pub box_jitter_px: f64,
    rng: ChaCha8Rng,
}

impl GroundTruthDetector {
    pub fn new(sim: &super::config::SimulationConfig, seed: u64) -> Self {
        GroundTruthDetector {
            miss_rate: sim.miss_rate,
            miss_rate_occluded: sim.miss_rate_occluded,
            occlusion_threshold: sim.occlusion_threshold,
            min_visible_fraction: sim.min_visible_fraction,
            box_jitter_px: sim.box_jitter_px,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
}

impl Detector for GroundTruthDetector {
    fn name(&self) -> String {
        format!(
            "ground_truth(miss {:.2}, occluded miss {:.2})",
            self.miss_rate, self.miss_rate_occluded
        )
    }
    fn detect(&mut self, frame: &Frame) -> Result<Vec<Detection>> {
        let mut out = Vec::new();
        for f in &frame.truth {
            let Some(b) = f.visible_box else { continue };
            if f.visible_fraction < self.min_visible_fraction {
                continue;
            }
            let miss = if f.visible_fraction < self.occlusion_threshold {
                self.miss_rate_occluded
            } else {
                self.miss_rate
            };
            if self.rng.random::<f64>() < miss {
                continue;
            }
            let mut j = [0.0; 4];
            for (k, v) in j.iter_mut().enumerate() {
                *v = b[k] + self.box_jitter_px * gaussian(&mut self.rng);
            }
            let (w, h) = (frame.width as f64, frame.height as f64);
            let bbox = [
                j[0].clamp(0.0, w),
                j[1].clamp(0.0, h),
                j[2].clamp(0.0, w),
                j[3].clamp(0.0, h),
            ];
            if bbox[2] > bbox[0] + 1.0 && bbox[3] > bbox[1] + 1.0 {
                out.push(Detection {
                    bbox,
                    score: 0.5 + 0.5 * f.visible_fraction,
                });
            }
        }
        Ok(out)
    }
}

pub fn iou(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let iw = (a[2].min(b[2]) - a[0].max(b[0])).max(0.0);
    let ih = (a[3].min(b[3]) - a[1].max(b[1])).max(0.0);
    let inter = iw * ih;
    let ua = (a[2] - a[0]) * (a[3] - a[1]) + (b[2] - b[0]) * (b[3] - b[1]) - inter;
    if ua > 0.0 { inter / ua } else { 0.0 }
}

/// Greedy one-to-one matching by IoU >= `thr`: `result[det] = Some(truth index)`.
pub fn match_detections(
    dets: &[Detection],
    truth: &[TrueFruit],
    targets: &[bool],
    thr: f64,
) -> Vec<Option<usize>> {
    let mut pairs = Vec::new();
    for (d, det) in dets.iter().enumerate() {
        for (t, tf) in truth.iter().enumerate() {
            if let Some(b) = tf.visible_box {
                let v = iou(&det.bbox, &b);
                if v >= thr && targets[t] {
                    pairs.push((v, d, t));
                }
            }
        }
    }
    pairs.sort_by(|a, b| b.0.total_cmp(&a.0));
    let mut out = vec![None; dets.len()];
    let mut used = vec![false; truth.len()];
    for (_, d, t) in pairs {
        if out[d].is_none() && !used[t] {
            out[d] = Some(t);
            used[t] = true;
        }
    }
    out
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum FruitOutcome {
    Picked,
    NotDetected,
    Unlocalizable,
    Unreachable,
    GraspFailed,
    Dropped,
}

impl FruitOutcome {
    pub const ALL: [FruitOutcome; 6] = [
        FruitOutcome::Picked,
        FruitOutcome::NotDetected,
        FruitOutcome::Unlocalizable,
        FruitOutcome::Unreachable,
        FruitOutcome::GraspFailed,
        FruitOutcome::Dropped,
    ];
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
    pub scene: usize,
    pub index: usize,
    pub outcome: FruitOutcome,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    pub visible_fraction: f64,
    pub true_centre_mm: [f64; 3],
    pub true_diameter_mm: f64,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimated_centre_mm: Option<[f64; 3]>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub estimated_diameter_mm: Option<f64>,
    /// The claw enveloped this fruit (positioning success).
    pub positioned: bool,
}

#[derive(Debug, Clone, Copy, Serialize, Default)]
pub struct Axes {
    pub x: f64,
    pub y: f64,
    pub z: f64,
}

/// Localization accuracy over the detected, localized targets (camera frame).
#[derive(Debug, Clone, Serialize, Default)]
pub struct LocalizationStats {
    pub localized: usize,
    pub mae_mm: Axes,
    /// Mean of |error| / |true coordinate| per axis, over the fruit whose true coordinate on
    /// that axis is at least `mape_floor_mm` from zero (a percentage of a near-zero coordinate
    /// means nothing); `mape_counts` says how many.
    pub mape_pct: Axes,
    pub mape_counts: [usize; 3],
    pub mape_floor_mm: f64,
    pub rmse_3d_mm: f64,
    pub diameter_mae_mm: f64,
}

/// The picking-robot paper's field results (CA-YOLOv7 robot), for comparison.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct PaperFigures {
    pub positioning_success_rate: f64,
    pub picking_success_rate: f64,
    pub deviation_pct: Axes,
}

pub const PAPER: PaperFigures = PaperFigures {
    positioning_success_rate: 0.8715,
    picking_success_rate: 0.824,
    deviation_pct: Axes {
        x: 1.02,
        y: 1.57,
        z: 2.02,
    },
};

#[derive(Debug, Clone, Serialize)]
pub struct TrialReport {
    pub seed: u64,
    pub detector: String,
    pub scenes: usize,
    pub n_fruits: usize,
    pub positioning_success_rate: f64,
    pub picking_success_rate: f64,
    pub outcomes: BTreeMap<String, usize>,
    pub localization: LocalizationStats,
    /// Detections matching no target fruit (each was attempted like a real one).
    pub false_positives: usize,
    /// Perception frames per second (detect + localize + transform + IK and ordering).
    pub fps: f64,
    /// Scene rendering frames per second (the simulator's own cost, not the robot's).
    pub render_fps: f64,
    /// Simulated robot time (arm and claw motion), s, and per attempted pick.
    pub robot_time_s: f64,
    pub mean_cycle_time_s: f64,
    pub attempts: usize,
    /// Hand-eye calibration error drawn for this trial: degrees and mm.
    pub hand_eye_error: [f64; 2],
    pub paper: PaperFigures,
    pub fruits: Vec<FruitRecord>,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum FruitState {
    OnTree,
    Held { cut: bool, doomed: bool },
    InBasket,
    OnGround,
}

struct WorldFruit {
    centre: Vector3<f64>,
    radius_mm: f64,
    state: FruitState,
    positioned: bool,
}

/// The simulated world shared by the arm and the claw.
struct World {
    fruits: Vec<WorldFruit>,
    flange: Isometry3<f64>,
    held: Option<usize>,
    capture_tried: bool,
    tcp_offset: f64,
    open_diameter_mm: f64,
    basket_flange: Isometry3<f64>,
    sim: super::config::SimulationConfig,
    rng: ChaCha8Rng,
}

impl World {
    /// Decides which fruit (if any) is between the fingers as they start to close.
    fn try_capture(&mut self) {
        let tcp = tcp_position(&self.flange, self.tcp_offset);
        let approach = self.flange.rotation * Vector3::z();
        let s = &self.sim;
        let mut best: Option<(f64, usize, f64, f64)> = None;
        for (i, f) in self.fruits.iter().enumerate() {
            if f.state != FruitState::OnTree {
                continue;
            }
            let d = (f.centre - tcp) * 1e3;
            let ea = d.dot(&approach);
            let el = (d - ea * approach).norm();
            let lat = self.open_diameter_mm / 2.0 - f.radius_mm + s.capture_margin_mm;
            if lat > 0.0
                && el <= lat
                && ea <= s.axial_tolerance_far_mm
                && ea >= -s.axial_tolerance_near_mm
            {
                let dist = d.norm();
                if best.is_none_or(|b| dist < b.0) {
                    best = Some((
                        dist,
                        i,
                        el / lat,
                        ea.max(0.0) / s.axial_tolerance_far_mm.max(1e-9),
                    ));
                }
            }
        }
        if let Some((_, i, lat_frac, ax_frac)) = best {
            let p = (s.slip_probability
                + s.off_centre_slip * (lat_frac * lat_frac + ax_frac * ax_frac)
                + s.stem_cut_failure)
                .min(1.0);
            let doomed = self.rng.random::<f64>() < p;
            self.fruits[i].state = FruitState::Held { cut: false, doomed };
            self.fruits[i].positioned = true;
            self.held = Some(i);
        }
    }

    fn held_diameter(&self) -> Option<f64> {
        self.held.map(|i| 2.0 * self.fruits[i].radius_mm)
    }

    fn release(&mut self) {
        if let Some(i) = self.held.take() {
            let at_basket =
                (self.flange.translation.vector - self.basket_flange.translation.vector).norm()
                    < 0.05;
            self.fruits[i].state = match self.fruits[i].state {
                FruitState::Held { cut: true, .. } if at_basket => FruitState::InBasket,
                FruitState::Held { cut: true, .. } => FruitState::OnGround,
                _ => FruitState::OnTree,
            };
        }
        self.capture_tried = false;
    }

    /// The arm moved: a held fruit's stem is cut by the first move (the wrist turn); a
    /// doomed fruit leaves the fingers then.
    fn arm_moved(&mut self, flange: Isometry3<f64>) {
        self.flange = flange;
        if let Some(i) = self.held {
            if let FruitState::Held { doomed, .. } = self.fruits[i].state {
                if doomed {
                    self.fruits[i].state = FruitState::OnGround;
                    self.held = None;
                } else {
                    self.fruits[i].state = FruitState::Held { cut: true, doomed };
                }
            }
        }
    }
}

struct WorldArm {
    arm: SimArm,
    world: Rc<RefCell<World>>,
}

impl Arm for WorldArm {
    fn joints(&self) -> Joints {
        self.arm.joints()
    }
    fn execute(&mut self, mv: &JointMove) -> Result<(), ArmError> {
        self.arm.execute(mv)?;
        self.world.borrow_mut().arm_moved(self.arm.flange_pose());
        Ok(())
    }
}

struct WorldClaw {
    claw: SimClaw,
    world: Rc<RefCell<World>>,
}

impl Stepper for WorldClaw {
    fn position(&self) -> i64 {
        self.claw.position()
    }
    fn move_to(&mut self, target: i64, speed: f64) -> Result<(), ClawError> {
        let before = self.claw.position();
        self.claw.move_to(target, speed)?;
        let mut w = self.world.borrow_mut();
        if target > before && w.held.is_none() && !w.capture_tried {
            w.capture_tried = true;
            w.try_capture();
        } else if target == 0 {
            w.release();
        }
        Ok(())
    }
}

impl ClawHardware for WorldClaw {
    fn contact_force(&mut self) -> Result<f64, ClawError> {
        self.claw.fruit_diameter_mm = self.world.borrow().held_diameter();
        self.claw.contact_force()
    }
}

/// Trial parameters.
#[derive(Debug, Clone, Copy)]
pub struct TrialOptions {
    pub seed: u64,
    pub n_fruits: usize,
    /// Give up after this many scenes even if fewer targets were seen.
    pub max_scenes: usize,
}

/// Runs a trial. `render(scene_index, scene_seed)` produces a frame.
pub fn run_trial(
    robot: &Robot,
    opts: &TrialOptions,
    detector: &mut dyn Detector,
    render: &mut dyn FnMut(usize, u64) -> Result<Frame>,
) -> Result<TrialReport> {
    let sim = robot.cfg.simulation.clone();
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    // This robot's calibration errors, fixed for the trial.
    let rot_err = UnitQuaternion::from_scaled_axis(
        Vector3::new(gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng))
            * sim.hand_eye_rot_error_deg.to_radians(),
    );
    let trans_err = Vector3::new(gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng))
        * sim.hand_eye_trans_error_mm
        * 1e-3;
    let true_mount =
        Isometry3::from_parts(Translation3::from(trans_err), rot_err) * robot.hand_eye.transform;
    let hand_eye_error = [
        true_mount
            .rotation
            .angle_to(&robot.hand_eye.transform.rotation)
            .to_degrees(),
        (true_mount.translation.vector - robot.hand_eye.transform.translation.vector).norm() * 1e3,
    ];
    let mut offsets = [0.0; 6];
    for o in offsets.iter_mut() {
        *o = sim.joint_offset_rad * gaussian(&mut rng);
    }
    let start = robot.cfg.arm.home_joints;
    let mut arm_sim = SimArm::new(
        robot.kin.clone(),
        start,
        offsets,
        sim.joint_noise_rad,
        rng.random(),
    )?;
    arm_sim.min_flange_z = robot.pick.min_flange_z;
    // The offsets shift the true pose; the encoders read `start`.
    let basket_flange = robot.kin.fk(&robot.pick.basket_joints);
    let world = Rc::new(RefCell::new(World {
        fruits: Vec::new(),
        flange: arm_sim.flange_pose(),
        held: None,
        capture_tried: false,
        tcp_offset: robot.pick.grasp.tcp_offset,
        open_diameter_mm: robot.cfg.claw.open_diameter_mm,
        basket_flange,
        sim: sim.clone(),
        rng: ChaCha8Rng::seed_from_u64(rng.random()),
    }));
    let mut arm = WorldArm {
        arm: arm_sim,
        world: world.clone(),
    };
    let mut claw = ClawController::new(
        WorldClaw {
            claw: SimClaw::new(robot.cfg.claw, rng.random()),
            world: world.clone(),
        },
        robot.cfg.claw,
    )?;

    let mut records: Vec<FruitRecord> = Vec::new();
    let (mut perception_s, mut render_s) = (0.0, 0.0);
    let mut false_positives = 0usize;
    let mut attempts = 0usize;
    let mut frames = 0usize;
    let mut scene = 0usize;
    while records.len() < opts.n_fruits && scene < opts.max_scenes {
        let t0 = Instant::now();
        let frame = render(
            scene,
            opts.seed.wrapping_mul(1_000_003).wrapping_add(scene as u64),
        )?;
        render_s += t0.elapsed().as_secs_f64();
        frames += 1;
        anyhow::ensure!(
            frame.depth.width() == robot.intrinsics.width
                && frame.depth.height() == robot.intrinsics.height,
            "scene is {}x{} but the camera is {}x{}",
            frame.depth.width(),
            frame.depth.height(),
            robot.intrinsics.width,
            robot.intrinsics.height
        );
        // Targets: visible enough to label, up to the requested count.
        let mut targets: Vec<bool> = frame
            .truth
            .iter()
            .map(|f| f.visible_box.is_some() && f.visible_fraction >= sim.min_visible_fraction)
            .collect();
        let mut left = opts.n_fruits - records.len();
        for t in targets.iter_mut() {
            if *t {
                if left == 0 {
                    *t = false;
                } else {
                    left -= 1;
                }
            }
        }
        // The true camera pose now (eye-in-hand moves with the true flange).
        let (true_cam, est_cam) = match robot.hand_eye.mode {
            HandEyeMode::EyeToHand => (true_mount, robot.hand_eye.transform),
            HandEyeMode::EyeInHand => (
                arm.arm.flange_pose() * true_mount,
                robot.kin.fk(&arm.joints()) * robot.hand_eye.transform,
            ),
        };
        {
            let mut w = world.borrow_mut();
            w.fruits = frame
                .truth
                .iter()
                .map(|f| WorldFruit {
                    centre: (true_cam * Point3::from(Vector3::from(f.centre_mm) * 1e-3)).coords,
                    radius_mm: f.radius_mm,
                    state: FruitState::OnTree,
                    positioned: false,
                })
                .collect();
        }

        let t1 = Instant::now();
        let dets = detector.detect(&frame)?;
        let matched = match_detections(&dets, &frame.truth, &targets, 0.5);
        let locs: Vec<Result<FruitLocation, String>> = dets
            .iter()
            .map(|d| {
                localize(
                    d.bbox,
                    &frame.depth,
                    &robot.intrinsics,
                    &robot.cfg.localization,
                )
                .map_err(|e| e.to_string())
            })
            .collect();
        // Candidates with their grasp joints from where the arm is.
        let here = arm.joints();
        let mut cands = Vec::new();
        let mut unreachable_reason: BTreeMap<usize, String> = BTreeMap::new();
        for (d, loc) in locs.iter().enumerate() {
            if let Ok(l) = loc {
                let p = (est_cam * Point3::from(l.centre() * 1e-3)).coords;
                let q = match plan_pick(&robot.kin, &robot.pick, &p, &here) {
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
        let pick_order = order(&cands, &here, robot.cfg.order, &robot.kin.limits);
        perception_s += t1.elapsed().as_secs_f64();

        // Pick in order, replanning each from the measured joints.
        let mut attempt: BTreeMap<usize, (FruitOutcome, Option<String>)> = BTreeMap::new();
        for &d in &pick_order.sequence {
            let p = cands.iter().find(|c| c.id == d).unwrap().position;
            let plan = match plan_pick(&robot.kin, &robot.pick, &p, &arm.joints()) {
                Ok(p) => p,
                Err(e) => {
                    attempt.insert(d, (FruitOutcome::Unreachable, Some(e.to_string())));
                    continue;
                }
            };
            attempts += 1;
            let r = match execute_pick(&mut arm, &mut claw, &robot.kin, &robot.pick, &plan) {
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
                    let _ = claw.release();
                    super::pick::move_to(
                        &mut arm,
                        &robot.kin,
                        &robot.pick,
                        &robot.pick.basket_joints,
                    )?;
                    (FruitOutcome::GraspFailed, Some(reason))
                }
            };
            attempt.insert(d, r);
        }
        for d in &pick_order.unreachable {
            attempt.insert(
                *d,
                (
                    FruitOutcome::Unreachable,
                    unreachable_reason.get(d).cloned(),
                ),
            );
        }
        false_positives += matched.iter().filter(|m| m.is_none()).count();

        // One record per target.
        let w = world.borrow();
        for (t, tf) in frame.truth.iter().enumerate() {
            if !targets[t] {
                continue;
            }
            let det = matched.iter().position(|m| *m == Some(t));
            let wf = &w.fruits[t];
            let mut rec = FruitRecord {
                scene,
                index: t,
                outcome: FruitOutcome::NotDetected,
                reason: None,
                visible_fraction: tf.visible_fraction,
                true_centre_mm: tf.centre_mm,
                true_diameter_mm: 2.0 * tf.radius_mm,
                estimated_centre_mm: None,
                estimated_diameter_mm: None,
                positioned: wf.positioned,
            };
            if let Some(d) = det {
                match &locs[d] {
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
            // The world has the last word: a fruit is picked iff it is in the basket.
            if wf.state == FruitState::InBasket {
                rec.outcome = FruitOutcome::Picked;
                rec.reason = None;
            } else if rec.outcome == FruitOutcome::Picked {
                rec.outcome = FruitOutcome::GraspFailed;
                rec.reason = Some("the claw took a neighbouring fruit".into());
            }
            records.push(rec);
        }
        scene += 1;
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
    let robot_time_s = arm.arm.elapsed_s + claw.hw.claw.elapsed_s;
    Ok(TrialReport {
        seed: opts.seed,
        detector: detector.name(),
        scenes: scene,
        n_fruits: n,
        positioning_success_rate: positioning,
        picking_success_rate: picking,
        outcomes,
        localization: localization_stats(&records, 50.0),
        false_positives,
        fps: if perception_s > 0.0 {
            frames as f64 / perception_s
        } else {
            0.0
        },
        render_fps: if render_s > 0.0 {
            frames as f64 / render_s
        } else {
            0.0
        },
        robot_time_s,
        mean_cycle_time_s: if attempts > 0 {
            robot_time_s / attempts as f64
        } else {
            0.0
        },
        attempts,
        hand_eye_error,
        paper: PAPER,
        fruits: records,
    })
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
        s += &format!(
            "{:<28}{:>11.2}%{:>11.2}%\n",
            "positioning success",
            100.0 * self.positioning_success_rate,
            100.0 * self.paper.positioning_success_rate
        );
        s += &format!(
            "{:<28}{:>11.2}%{:>11.2}%\n",
            "picking success",
            100.0 * self.picking_success_rate,
            100.0 * self.paper.picking_success_rate
        );
        for (name, ours, paper, mae) in [
            ("X", l.mape_pct.x, self.paper.deviation_pct.x, l.mae_mm.x),
            ("Y", l.mape_pct.y, self.paper.deviation_pct.y, l.mae_mm.y),
            ("Z", l.mape_pct.z, self.paper.deviation_pct.z, l.mae_mm.z),
        ] {
            s += &format!(
                "{:<28}{:>11.2}%{:>11.2}%   (MAE {:.1} mm)\n",
                format!("deviation {name} (MAPE)"),
                ours,
                paper,
                mae
            );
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
pub(crate) mod tests {
    use super::super::config::RobotConfig;
    use super::*;
    use citrus_data::camera::Intrinsics;

    /// A minimal test-only scene: spheres (camera frame, mm) ray-cast into a depth map with
    /// Z^2-growing noise and random holes, a leaf plane in front of some of them (hole
    /// pixels, as the D435i gives through foliage edges), and visible boxes/fractions.
    pub(crate) fn test_scene(
        k: &Intrinsics,
        spheres: &[([f64; 3], f64)],
        occluders: &[[f64; 4]],
        seed: u64,
    ) -> Frame {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (w, h) = (k.width as usize, k.height as usize);
        let mut depth = vec![0u16; w * h];
        let mut owner = vec![usize::MAX; w * h];
        let mut full = vec![0usize; spheres.len()];
        for v in 0..h {
            for u in 0..w {
                let ray = Vector3::new(
                    (u as f64 + 0.5 - k.cx) / k.fx,
                    (v as f64 + 0.5 - k.cy) / k.fy,
                    1.0,
                );
                let mut best = (f64::INFINITY, usize::MAX);
                for (i, (c, r)) in spheres.iter().enumerate() {
                    let c = Vector3::from(*c);
                    let b = -2.0 * ray.dot(&c);
                    let disc = b * b - 4.0 * ray.norm_squared() * (c.norm_squared() - r * r);
                    if disc >= 0.0 {
                        full[i] += 1;
                        let t = (-b - disc.sqrt()) / (2.0 * ray.norm_squared());
                        if t < best.0 {
                            best = (t, i);
                        }
                    }
                }
                let occluded = occluders.iter().any(|o| {
                    u as f64 >= o[0] && u as f64 <= o[2] && v as f64 >= o[1] && v as f64 <= o[3]
                });
                let idx = v * w + u;
                if occluded {
                    depth[idx] = 400; // a leaf 0.4 m away
                } else if best.0.is_finite() {
                    owner[idx] = best.1;
                    let z = best.0;
                    let noise = 0.002 * (z / 1000.0).powi(2) * 1000.0 * gaussian(&mut rng);
                    if rng.random::<f64>() > 0.03 {
                        depth[idx] = (z + noise).round().max(0.0) as u16;
                    }
                } else if rng.random::<f64>() > 0.2 {
                    depth[idx] = 2500;
                }
            }
        }
        let mut truth = Vec::new();
        for (i, (c, r)) in spheres.iter().enumerate() {
            let (mut xa, mut ya, mut xb, mut yb, mut n) =
                (f64::MAX, f64::MAX, f64::MIN, f64::MIN, 0usize);
            for v in 0..h {
                for u in 0..w {
                    if owner[v * w + u] == i {
                        n += 1;
                        xa = xa.min(u as f64);
                        ya = ya.min(v as f64);
                        xb = xb.max(u as f64 + 1.0);
                        yb = yb.max(v as f64 + 1.0);
                    }
                }
            }
            truth.push(TrueFruit {
                centre_mm: *c,
                radius_mm: *r,
                visible_box: (n > 0).then_some([xa, ya, xb, yb]),
                visible_fraction: if full[i] > 0 {
                    n as f64 / full[i] as f64
                } else {
                    0.0
                },
            });
        }
        Frame {
            width: k.width,
            height: k.height,
            rgb: Vec::new(),
            depth: DepthImage::new(k.width, k.height, depth).unwrap(),
            truth,
        }
    }

    fn robot(cfg: RobotConfig) -> Robot {
        cfg.build().unwrap()
    }

    /// Fruit in front of the default camera (0.62 m up, looking along base +X) at
    /// camera-frame (X right, Y down, Z forward), mm.
    fn reachable_scene(seed: u64) -> Vec<([f64; 3], f64)> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..4)
            .map(|i| {
                let x = -150.0 + 100.0 * i as f64 + rng.random_range(-20.0..20.0);
                (
                    [
                        x,
                        rng.random_range(-150.0..100.0),
                        rng.random_range(620.0..760.0),
                    ],
                    rng.random_range(28.0..38.0),
                )
            })
            .collect()
    }

    #[test]
    fn perfect_world_picks_every_reachable_fruit() {
        let mut cfg = RobotConfig::default();
        let s = &mut cfg.simulation;
        (
            s.joint_noise_rad,
            s.joint_offset_rad,
            s.hand_eye_rot_error_deg,
            s.hand_eye_trans_error_mm,
        ) = (0.0, 0.0, 0.0, 0.0);
        (s.miss_rate, s.miss_rate_occluded, s.box_jitter_px) = (0.0, 0.0, 0.0);
        (s.slip_probability, s.stem_cut_failure, s.off_centre_slip) = (0.0, 0.0, 0.0);
        let r = robot(cfg);
        let k = r.intrinsics;
        let mut det = GroundTruthDetector::new(&r.cfg.simulation, 1);
        let opts = TrialOptions {
            seed: 1,
            n_fruits: 12,
            max_scenes: 10,
        };
        let rep = run_trial(&r, &opts, &mut det, &mut |i, s| {
            Ok(test_scene(&k, &reachable_scene(i as u64 + 10), &[], s))
        })
        .unwrap();
        assert_eq!(rep.n_fruits, 12);
        assert_eq!(
            rep.outcomes["picked"],
            12,
            "{}\n{}",
            rep.summary(),
            serde_json::to_string(&rep.fruits).unwrap()
        );
        assert_eq!(rep.picking_success_rate, 1.0);
        assert_eq!(rep.positioning_success_rate, 1.0);
        // Localization from the noisy depth map is within a few percent.
        let l = &rep.localization;
        assert!(
            l.mape_pct.z < 4.0 && l.mape_pct.x < 4.0 && l.mape_pct.y < 6.0,
            "{l:?}"
        );
        assert!(rep.fps > 0.0 && rep.robot_time_s > 0.0);
    }

    #[test]
    fn each_failure_mode_is_reported() {
        let mut cfg = RobotConfig::default();
        let s = &mut cfg.simulation;
        (
            s.joint_noise_rad,
            s.joint_offset_rad,
            s.hand_eye_rot_error_deg,
            s.hand_eye_trans_error_mm,
        ) = (0.0, 0.0, 0.0, 0.0);
        (s.miss_rate, s.miss_rate_occluded, s.box_jitter_px) = (0.0, 1.0, 0.0);
        (s.slip_probability, s.stem_cut_failure, s.off_centre_slip) = (0.0, 0.0, 0.0);
        let r = robot(cfg);
        let k = r.intrinsics;
        let spheres = vec![
            ([-150.0, -50.0, 600.0], 33.0), // picked
            ([0.0, -60.0, 1400.0], 35.0),   // out of reach
            ([150.0, -50.0, 600.0], 22.0),  // 44 mm: out of the claw's range
            ([20.0, 120.0, 560.0], 34.0),   // mostly behind a leaf: not detected
        ];
        // Leaf covering most of the fourth fruit.
        let uv = k.project([20.0, 120.0, 560.0]).unwrap();
        let leaf = [uv[0] - 45.0, uv[1] - 45.0, uv[0] + 8.0, uv[1] + 45.0];
        let mut det = GroundTruthDetector::new(&r.cfg.simulation, 1);
        let opts = TrialOptions {
            seed: 3,
            n_fruits: 4,
            max_scenes: 1,
        };
        let rep = run_trial(&r, &opts, &mut det, &mut |_, s| {
            Ok(test_scene(&k, &spheres, &[leaf], s))
        })
        .unwrap();
        let o: Vec<FruitOutcome> = rep.fruits.iter().map(|f| f.outcome).collect();
        assert_eq!(
            o,
            vec![
                FruitOutcome::Picked,
                FruitOutcome::Unreachable,
                FruitOutcome::GraspFailed,
                FruitOutcome::NotDetected
            ],
            "{}",
            serde_json::to_string_pretty(&rep.fruits).unwrap()
        );
        assert!(
            rep.fruits[2].positioned,
            "the small fruit was enveloped, then rejected by diameter"
        );
        assert!(
            rep.fruits[2]
                .reason
                .as_deref()
                .unwrap()
                .contains("outside the claw")
        );
    }

    #[test]
    fn holes_make_fruit_unlocalizable() {
        let r = robot(RobotConfig::default());
        let k = r.intrinsics;
        let mut det = GroundTruthDetector::new(
            &RobotConfig {
                simulation: Default::default(),
                ..r.cfg.clone()
            }
            .simulation,
            1,
        );
        det.miss_rate = 0.0;
        let opts = TrialOptions {
            seed: 4,
            n_fruits: 1,
            max_scenes: 1,
        };
        let rep = run_trial(&r, &opts, &mut det, &mut |_, s| {
            let mut f = test_scene(&k, &[([0.0, 0.0, 600.0], 33.0)], &[], s);
            f.depth =
                DepthImage::new(k.width, k.height, vec![0; (k.width * k.height) as usize]).unwrap();
            Ok(f)
        })
        .unwrap();
        assert_eq!(rep.fruits[0].outcome, FruitOutcome::Unlocalizable);
        assert!(rep.fruits[0].estimated_centre_mm.is_none());
    }

    #[test]
    fn realistic_errors_lower_the_rates_and_the_report_serializes() {
        let r = robot(RobotConfig::default());
        let k = r.intrinsics;
        for seed in [1, 2] {
            // A leaf strip hides part of some fruit, so occlusion misses happen too.
            let mut det = GroundTruthDetector::new(&r.cfg.simulation, seed);
            let opts = TrialOptions {
                seed,
                n_fruits: 60,
                max_scenes: 30,
            };
            let rep = run_trial(&r, &opts, &mut det, &mut |i, s| {
                let sc = reachable_scene(100 * seed + i as u64);
                Ok(test_scene(&k, &sc, &[[300.0, 0.0, 340.0, 480.0]], s))
            })
            .unwrap();
            eprintln!("{}", rep.summary());
            assert_eq!(rep.n_fruits, 60);
            let p = rep.picking_success_rate;
            assert!(p < 1.0 && p > 0.5, "{}", rep.summary());
        }
        let mut det = GroundTruthDetector::new(&r.cfg.simulation, 2);
        let opts = TrialOptions {
            seed: 5,
            n_fruits: 40,
            max_scenes: 20,
        };
        let rep = run_trial(&r, &opts, &mut det, &mut |i, s| {
            Ok(test_scene(&k, &reachable_scene(i as u64), &[], s))
        })
        .unwrap();
        assert_eq!(rep.n_fruits, 40);
        assert!(rep.picking_success_rate <= rep.positioning_success_rate);
        assert!(rep.picking_success_rate > 0.5, "{}", rep.summary());
        let total: usize = rep.outcomes.values().sum();
        assert_eq!(total, 40);
        let json = serde_json::to_value(&rep).unwrap();
        for key in [
            "positioning_success_rate",
            "picking_success_rate",
            "localization",
            "fruits",
            "fps",
        ] {
            assert!(json.get(key).is_some(), "{key}");
        }
        assert!(json["localization"]["mape_pct"]["z"].is_number());
        assert!(rep.summary().contains("87.15%"));
    }

    #[test]
    fn matching_is_one_to_one() {
        let t = |b: [f64; 4]| TrueFruit {
            centre_mm: [0.0; 3],
            radius_mm: 30.0,
            visible_box: Some(b),
            visible_fraction: 1.0,
        };
        let truth = vec![t([0.0, 0.0, 10.0, 10.0]), t([5.0, 0.0, 15.0, 10.0])];
        let dets = vec![
            Detection {
                bbox: [5.0, 0.0, 15.0, 10.0],
                score: 0.9,
            },
            Detection {
                bbox: [0.5, 0.0, 10.5, 10.0],
                score: 0.9,
            },
            Detection {
                bbox: [100.0, 0.0, 110.0, 10.0],
                score: 0.9,
            },
        ];
        assert_eq!(
            match_detections(&dets, &truth, &[true, true], 0.5),
            vec![Some(1), Some(0), None]
        );
        assert!((iou(&[0.0, 0.0, 10.0, 10.0], &[5.0, 0.0, 15.0, 10.0]) - 1.0 / 3.0).abs() < 1e-12);
    }
}
