//! The field loop of `deploy run`: for each camera frame, perceive (detect), localize
//! (camera frame), order (base frame, through the hand-eye mount at the arm's measured pose),
//! then per fruit in order plan, pick and record: one [`FruitLine`] per fruit with the
//! stage timings. Over any [`Arm`] (the simulated arm, or [`aubo_arm::AuboArm`] over the
//! controller) and any claw hardware (simulated, or the serial claw).
//!
//! A failed link (arm or claw) stops the loop at once: the fruit being picked gets its line
//! (outcome `link_lost`) and nothing is commanded after it. `dry_run` plans every pick from
//! the arm's measured joints and records it (`planned`) without moving anything. The
//! [`RunOptions::stop`] flag (SIGINT in `deploy run`) ends the loop before the next frame or
//! pick; the AUBO arm also watches it during a move and stops the arm at once.

pub mod aubo_arm;
pub mod memory;

use nalgebra::{Point3, Vector3};
use serde::Serialize;
use std::collections::BTreeMap;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use super::arm::{Arm, ArmError};
use super::claw::{ClawController, ClawError, ClawHardware, Stepper};
use super::config::Robot;
use super::joints::Joints;
use super::localization::{FruitLocation, LocalizationError, localize};
use super::order::{Candidate, order};
use super::perception::{DetectError, Frame, FruitBox, FruitDetector};
use super::pick::{PickError, PickOutcome, PickPlan, execute_pick, move_to, plan_pick};
use memory::{Decision, PickMemory, PickMemoryConfig};

/// Milliseconds spent in each stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct StageTimes {
    /// Detection on the frame.
    pub perceive_ms: f64,
    /// Depth lookup and radius of every detection.
    pub localize_ms: f64,
    /// Base-frame positions, grasp joints and the pick order.
    pub order_ms: f64,
    /// This fruit's plan and pick (arm and claw time included).
    pub pick_ms: f64,
}

/// One fruit's line of the run log.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct FruitLine {
    /// Frame index in the source.
    pub frame: usize,
    /// Detection index in the frame.
    pub detection: usize,
    /// Detected box, px.
    pub bbox: [f64; 4],
    /// Detector score.
    pub score: f64,
    /// Estimated centre, camera frame, mm (`None`: not localized).
    pub camera_mm: Option<[f64; 3]>,
    /// Estimated centre, base frame, m.
    pub base_m: Option<[f64; 3]>,
    /// Estimated diameter, mm.
    pub diameter_mm: Option<f64>,
    /// `picked`, `grasp_failed`, `dropped`, `fault`, `unreachable`, `unlocalizable`,
    /// `planned` (dry run), `link_lost` or `interrupted`.
    pub outcome: &'static str,
    /// Why, where the outcome has a reason.
    pub reason: Option<String>,
    /// Planned robot time of the pick, s.
    pub plan_s: Option<f64>,
    /// Stage timings (the frame's stages are shared by its fruit).
    pub timings: StageTimes,
}

impl StageTimes {
    /// Adds a frame's perceive, localize and order times (a fruit's pick time is added
    /// with its line).
    fn add_frame(&mut self, st: &StageTimes) {
        self.perceive_ms += st.perceive_ms;
        self.localize_ms += st.localize_ms;
        self.order_ms += st.order_ms;
    }
}

/// Options of a run.
#[derive(Debug, Clone, Default)]
pub struct RunOptions {
    /// Plan and record without moving the arm or the claw.
    pub dry_run: bool,
    /// Set (by a signal handler) to stop: checked before every frame and every pick.
    pub stop: Option<Arc<AtomicBool>>,
    /// What the loop remembers of its attempts across frames (on by default: a picked
    /// fruit is not targeted again, a missed one is retried a bounded number of times).
    pub pick_memory: PickMemoryConfig,
}

impl RunOptions {
    fn stopped(&self) -> bool {
        self.stop.as_ref().is_some_and(|f| f.load(Ordering::SeqCst))
    }
}

/// What a run did.
#[derive(Debug, Clone, Default, Serialize)]
pub struct RunSummary {
    /// Frames processed.
    pub frames: usize,
    /// Fruit lines written.
    pub fruits: usize,
    /// Fruit picked.
    pub picked: usize,
    /// Attempts at a fruit attempted before (one retry of a missed grasp is one).
    pub repeat_attempts: usize,
    /// Attempts at a fruit already picked (0 with the pick memory on).
    pub double_attempts: usize,
    /// Candidates not attempted: remembered as picked, or given up on.
    pub skipped: usize,
    /// Perception rate: frames over the time of perceive + localize + order, per s.
    pub perception_fps: f64,
    /// Stage totals, ms.
    pub totals: StageTimes,
}

/// An error of the caller's frame source (a recording reader, a test's frames): its own
/// type, boxed, because the sources live in other crates (`citrus-deploy` reads recordings
/// and renders scenes) whose error types this crate cannot name. The box keeps the error and
/// its causes as they were.
pub type FrameSourceError = Box<dyn std::error::Error + Send + Sync>;

/// Why a run stopped early.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// A frame could not be read.
    #[error("frame {frame}: {}", chain(source.as_ref()))]
    Frame {
        /// Frame index.
        frame: usize,
        /// The frame source's error.
        source: FrameSourceError,
    },
    /// The detector failed.
    #[error("frame {frame}: detector: {}", chain(source))]
    Detect {
        /// Frame index.
        frame: usize,
        /// The detector's error.
        source: DetectError,
    },
    /// The arm or claw link failed: the loop stopped, nothing commanded after.
    #[error(
        "frame {frame}, detection {detection}: {detail}; the loop stopped, nothing commanded after it"
    )]
    LinkLost {
        /// Frame index.
        frame: usize,
        /// Detection index.
        detection: usize,
        /// The failure.
        detail: String,
    },
    /// The operator stopped the run (the arm was stopped first where it was moving).
    #[error("interrupted by the operator at frame {frame}; nothing commanded after it")]
    Interrupted {
        /// Frame index.
        frame: usize,
    },
    /// Writing a line failed.
    #[error("cannot write the run log: {0}")]
    Log(#[source] std::io::Error),
}

/// An error and its causes on one line, `error: cause: root cause`: the message of a
/// [`RunError`] quotes its cause whole.
fn chain(e: &(dyn std::error::Error + 'static)) -> String {
    let mut s = e.to_string();
    let mut cause = e.source();
    while let Some(c) = cause {
        s.push_str(": ");
        s.push_str(&c.to_string());
        cause = c.source();
    }
    s
}

/// A failure of a link rather than of a move or a grasp.
fn link_failure(e: &PickError) -> bool {
    matches!(
        e,
        PickError::Arm(ArmError::Link(_)) | PickError::Claw(ClawError::Link(_))
    )
}

/// Each detection localized in the camera frame (or why not).
fn localize_all(
    robot: &Robot,
    dets: &[FruitBox],
    frame: &Frame,
) -> Vec<Result<FruitLocation, LocalizationError>> {
    let (k, cfg) = (&robot.intrinsics, &robot.cfg.localization);
    dets.iter()
        .map(|d| localize(d.bbox, &frame.depth, k, cfg))
        .collect()
}

/// Frames per second of perception, localization and ordering together (0 before any).
fn perception_fps(sum: &RunSummary) -> f64 {
    let per = sum.totals.perceive_ms + sum.totals.localize_ms + sum.totals.order_ms;
    if per > 0.0 {
        sum.frames as f64 / (per / 1e3)
    } else {
        0.0
    }
}

/// Each localized fruit in the base frame, with its grasp joints where a pick plans from
/// `here`, and why not where it does not (by detection index).
fn candidates(
    robot: &Robot,
    locs: &[Result<FruitLocation, LocalizationError>],
    here: &Joints,
) -> (Vec<Candidate>, BTreeMap<usize, String>) {
    let cam = robot.hand_eye.camera_to_base(&robot.kin.fk(here));
    let mut cands = Vec::new();
    let mut why = BTreeMap::new();
    for (d, l) in locs.iter().enumerate() {
        if let Ok(l) = l {
            let p = (cam * Point3::from(l.centre() * 1e-3)).coords;
            let q = plan_pick(&robot.kin, &robot.pick, &p, here)
                .map_err(|e| why.insert(d, e.to_string()))
                .ok()
                .map(|plan| plan.grasp_joints());
            cands.push(Candidate {
                id: d,
                position: p,
                grasp_joints: q,
            });
        }
    }
    (cands, why)
}

/// Executes one planned pick (or, dry, only names it): `(outcome, reason, link lost)`. A
/// refused move or a claw fault releases and goes back over the basket before the next
/// fruit; a link failure on the way is a lost link.
fn attempt<A: Arm, H: ClawHardware>(
    robot: &Robot,
    arm: &mut A,
    claw: &mut ClawController<H>,
    plan: &PickPlan,
    opts: &RunOptions,
) -> (&'static str, Option<String>, bool) {
    if opts.dry_run {
        return ("planned", None, false);
    }
    match execute_pick(arm, claw, &robot.kin, &robot.pick, plan) {
        Ok(PickOutcome::Picked { .. }) => ("picked", None, false),
        Ok(PickOutcome::GraspFailed { reason }) => ("grasp_failed", Some(reason), false),
        Ok(PickOutcome::Dropped) => (
            "dropped",
            Some("fruit lost before the basket".into()),
            false,
        ),
        Err(e) if opts.stopped() => ("interrupted", Some(e.to_string()), true),
        Err(e) if link_failure(&e) => ("link_lost", Some(e.to_string()), true),
        Err(e) => {
            let mut reason = format!("fault: {e}");
            let back = claw.release().map_err(PickError::from).and_then(|_| {
                move_to(arm, &robot.kin, &robot.pick, &robot.pick.basket_joints)
                    .map_err(PickError::from)
            });
            let lost = back.as_ref().is_err_and(link_failure);
            if let Err(b) = back {
                reason.push_str(&format!("; recovery failed: {b}"));
            }
            (if lost { "link_lost" } else { "fault" }, Some(reason), lost)
        }
    }
}

/// Why the pick memory says not to attempt a candidate at `p` (the outcome and reason of
/// its line), `None` to attempt it (or with the memory off).
fn skip_reason(memory: &PickMemory, p: &Vector3<f64>) -> Option<(&'static str, String)> {
    match memory.decide(p) {
        _ if !memory.enabled() => None,
        Decision::Attempt => None,
        Decision::AlreadyPicked { frame } => {
            Some(("already_picked", format!("picked at frame {frame}")))
        }
        Decision::GaveUp { attempts } => {
            Some(("given_up", format!("{attempts} attempts without a pick")))
        }
    }
}

/// Records an attempt's `outcome` at `p` in `frame` and counts repeats in `sum`. A dry run's
/// plan is no attempt; a lost link or a stop ends the run anyway.
fn remember(
    memory: &mut PickMemory,
    sum: &mut RunSummary,
    p: &Vector3<f64>,
    frame: usize,
    outcome: &str,
) {
    if matches!(outcome, "planned" | "interrupted" | "link_lost") {
        return;
    }
    match memory.record(p, frame, outcome == "picked") {
        Decision::Attempt if memory.attempts(p) == 1 => {}
        Decision::AlreadyPicked { .. } => {
            sum.repeat_attempts += 1;
            sum.double_attempts += 1;
        }
        _ => sum.repeat_attempts += 1,
    }
}

/// Runs the loop over `frames(i)` (`None`: no more frames; a frame source's error is any
/// error type, kept boxed in [`RunError::Frame`]), writing each fruit's line through `emit`
/// as soon as it is known.
pub fn run<A: Arm, H: ClawHardware, E: Into<FrameSourceError>>(
    robot: &Robot,
    frames: &mut dyn FnMut(usize) -> Option<Result<Frame, E>>,
    detector: &mut dyn FruitDetector,
    arm: &mut A,
    claw: &mut ClawController<H>,
    opts: RunOptions,
    emit: &mut dyn FnMut(&FruitLine) -> std::io::Result<()>,
) -> Result<RunSummary, RunError> {
    let mut sum = RunSummary::default();
    let mut emit_line = |sum: &mut RunSummary, l: FruitLine| {
        sum.fruits += 1;
        sum.picked += (l.outcome == "picked") as usize;
        sum.totals.pick_ms += l.timings.pick_ms;
        emit(&l).map_err(RunError::Log)
    };
    let ms = |t: Instant| t.elapsed().as_secs_f64() * 1e3;
    let mut memory = PickMemory::new(opts.pick_memory);
    let mut index = 0;
    loop {
        if opts.stopped() {
            return Err(RunError::Interrupted { frame: index });
        }
        let Some(frame) = frames(index) else { break };
        let frame = frame.map_err(|e| RunError::Frame {
            frame: index,
            source: e.into(),
        })?;
        let t = Instant::now();
        let dets = detector.detect(&frame).map_err(|source| RunError::Detect {
            frame: index,
            source,
        })?;
        let mut st = StageTimes {
            perceive_ms: ms(t),
            ..StageTimes::default()
        };
        let t = Instant::now();
        let locs = localize_all(robot, &dets, &frame);
        st.localize_ms = ms(t);
        let t = Instant::now();
        let here = arm.joints();
        let (cands, why) = candidates(robot, &locs, &here);
        let ord = order(&cands, &here, robot.cfg.order, &robot.kin.limits);
        st.order_ms = ms(t);
        sum.totals.add_frame(&st);

        let line = |d: usize, outcome, reason: Option<String>| {
            let l = locs[d].as_ref().ok();
            FruitLine {
                frame: index,
                detection: d,
                bbox: dets[d].bbox,
                score: dets[d].score,
                camera_mm: l.map(|l| l.centre_mm),
                base_m: cands
                    .iter()
                    .find(|c| c.id == d)
                    .map(|c| [c.position.x, c.position.y, c.position.z]),
                diameter_mm: l.map(|l| 2.0 * l.radius_mm),
                outcome,
                reason,
                plan_s: None,
                timings: st,
            }
        };
        for (d, l) in locs.iter().enumerate() {
            if let Err(e) = l {
                emit_line(&mut sum, line(d, "unlocalizable", Some(e.to_string())))?;
            }
        }
        for &d in &ord.unreachable {
            emit_line(&mut sum, line(d, "unreachable", why.get(&d).cloned()))?;
        }
        for &d in &ord.sequence {
            let Some(c) = cands.iter().find(|c| c.id == d) else {
                continue;
            };
            if opts.stopped() {
                return Err(RunError::Interrupted { frame: index });
            }
            if let Some((outcome, reason)) = skip_reason(&memory, &c.position) {
                sum.skipped += 1;
                emit_line(&mut sum, line(d, outcome, Some(reason)))?;
                continue;
            }
            let t = Instant::now();
            // Replanned from the measured joints: the last pick moved the arm.
            let plan = match plan_pick(&robot.kin, &robot.pick, &c.position, &arm.joints()) {
                Ok(p) => p,
                Err(e) => {
                    let mut l = line(d, "unreachable", Some(e.to_string()));
                    l.timings.pick_ms = ms(t);
                    emit_line(&mut sum, l)?;
                    continue;
                }
            };
            let (outcome, reason, lost) = attempt(robot, arm, claw, &plan, &opts);
            remember(&mut memory, &mut sum, &c.position, index, outcome);
            let mut l = line(d, outcome, reason.clone());
            l.plan_s = Some(plan.duration_s);
            l.timings.pick_ms = ms(t);
            emit_line(&mut sum, l)?;
            if lost {
                return Err(match opts.stopped() {
                    true => RunError::Interrupted { frame: index },
                    false => RunError::LinkLost {
                        frame: index,
                        detection: d,
                        detail: reason.unwrap_or_default(),
                    },
                });
            }
        }
        sum.frames += 1;
        index += 1;
    }
    sum.perception_fps = perception_fps(&sum);
    Ok(sum)
}

/// Boxed arms drive the loop too (the CLI picks the arm at run time).
impl Arm for Box<dyn Arm> {
    fn joints(&self) -> crate::joints::Joints {
        (**self).joints()
    }
    fn execute(&mut self, mv: &crate::trajectory::JointMove) -> Result<(), ArmError> {
        (**self).execute(mv)
    }
}

/// Boxed claw hardware drives the loop too.
impl Stepper for Box<dyn ClawHardware> {
    fn position(&self) -> i64 {
        (**self).position()
    }
    fn move_to(&mut self, target: i64, speed: f64) -> Result<(), ClawError> {
        (**self).move_to(target, speed)
    }
}

impl ClawHardware for Box<dyn ClawHardware> {
    fn contact_force(&mut self) -> Result<f64, ClawError> {
        (**self).contact_force()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An error with a cause, as a detector or a frame source in another crate has.
    #[derive(Debug, thiserror::Error)]
    #[error("cannot decode frame.png")]
    struct Outer(#[source] std::io::Error);

    fn outer() -> Outer {
        Outer(std::io::Error::other("unexpected end of file"))
    }

    #[test]
    fn run_errors_quote_their_cause_whole_and_keep_it_as_source() {
        let e = RunError::Frame {
            frame: 2,
            source: outer().into(),
        };
        assert_eq!(
            e.to_string(),
            "frame 2: cannot decode frame.png: unexpected end of file"
        );
        let src = std::error::Error::source(&e).unwrap();
        assert_eq!(src.to_string(), "cannot decode frame.png");
        let e = RunError::Detect {
            frame: 0,
            source: DetectError::other(outer()),
        };
        assert_eq!(
            e.to_string(),
            "frame 0: detector: cannot decode frame.png: unexpected end of file"
        );
        let e = RunError::Detect {
            frame: 1,
            source: DetectError::NoImage {
                width: 4,
                height: 2,
                bytes: 0,
            },
        };
        assert_eq!(
            e.to_string(),
            "frame 1: detector: frame is 4x2 but holds 0 RGB bytes (a neural detector needs the \
             rendered image)"
        );
        let e = RunError::Log(std::io::Error::from(std::io::ErrorKind::BrokenPipe));
        assert_eq!(e.to_string(), "cannot write the run log: broken pipe");
    }
}
