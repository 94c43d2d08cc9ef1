//! One pick, planned and then executed: open the claw, move to the pre-grasp pose, approach
//! along a straight line, close until contact, turn the wrist (J6) so the blade cuts the
//! stem, retreat, carry to the basket, release. The whole plan is checked against the joint,
//! velocity, acceleration and floor limits before the arm moves; every move is checked
//! again when it is sent (from the measured joints).

use nalgebra::{Isometry3, Point3, Vector3};
use serde::{Deserialize, Serialize};

use super::arm::{Arm, ArmError, AuboI5, GraspConfig, GraspPoses};
use super::claw::{ClawController, ClawError, ClawHardware, Grip};
use super::joints::Joints;
use super::trajectory::{JointMove, Profile, plan_move};

/// Everything a pick needs besides the fruit.
#[derive(Debug, Clone, PartialEq)]
pub struct PickConfig {
    /// How the claw meets a fruit.
    pub grasp: GraspConfig,
    /// Time law of every move.
    pub profile: Profile,
    /// Joints over the basket (solved from the basket pose when the config is loaded).
    pub basket_joints: Joints,
    /// Lowest allowed flange height, m.
    pub min_flange_z: f64,
    /// Largest allowed deviation of the approach from its straight line, m.
    pub approach_tolerance: f64,
    /// Wrist rotation that cuts the stem, rad.
    pub cut_rotation: f64,
}

/// A fault during a pick.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum PickError {
    /// The arm refused a move or faulted.
    #[error(transparent)]
    Arm(#[from] ArmError),
    /// The claw refused a command or faulted.
    #[error(transparent)]
    Claw(#[from] ClawError),
}

/// A checked plan: joint targets in execution order.
#[derive(Debug, Clone, PartialEq)]
pub struct PickPlan {
    /// Estimated fruit centre, base frame, m.
    pub fruit: Vector3<f64>,
    /// The grasp and pre-grasp flange poses.
    pub poses: GraspPoses,
    /// Joints at the pre-grasp pose.
    pub pre_grasp: Joints,
    /// Waypoints from the pre-grasp to the grasp (the last is the grasp).
    pub approach: Vec<Joints>,
    /// Signed J6 rotation for the cut, rad.
    pub cut: f64,
    /// Planned robot time of the whole pick, s.
    pub duration_s: f64,
}

impl PickPlan {
    /// Joints at the grasp pose.
    pub fn grasp_joints(&self) -> Joints {
        *self
            .approach
            .last()
            .expect("approach always ends at the grasp")
    }
}

fn point_segment_distance(p: &Vector3<f64>, a: &Vector3<f64>, b: &Vector3<f64>) -> f64 {
    let ab = b - a;
    let t = if ab.norm_squared() > 0.0 {
        ((p - a).dot(&ab) / ab.norm_squared()).clamp(0.0, 1.0)
    } else {
        0.0
    };
    (p - (a + t * ab)).norm()
}

/// Joint waypoints (excluding `q_from`, ending at the solution for `to`) whose joint-space
/// interpolation keeps the flange within `tol` m of the straight line from `from` to `to`
/// (bisecting with IK where it strays).
pub fn straight_line_waypoints(
    kin: &AuboI5,
    q_from: &Joints,
    from: &Isometry3<f64>,
    to: &Isometry3<f64>,
    tol: f64,
) -> Result<Vec<Joints>, ArmError> {
    let q_to = kin.ik(to, q_from)?;
    let mut out = Vec::new();
    bisect(kin, q_from, &q_to, from, to, tol, 0, &mut out)?;
    Ok(out)
}

#[allow(clippy::too_many_arguments)]
fn bisect(
    kin: &AuboI5,
    qa: &Joints,
    qb: &Joints,
    pa: &Isometry3<f64>,
    pb: &Isometry3<f64>,
    tol: f64,
    depth: usize,
    out: &mut Vec<Joints>,
) -> Result<(), ArmError> {
    let (a, b) = (pa.translation.vector, pb.translation.vector);
    let worst = (1..8)
        .map(|k| {
            let s = k as f64 / 8.0;
            let mut q = [0.0; 6];
            for i in 0..6 {
                q[i] = qa[i] + s * (qb[i] - qa[i]);
            }
            point_segment_distance(&kin.fk(&q).translation.vector, &a, &b)
        })
        .fold(0.0f64, f64::max);
    if worst <= tol {
        out.push(*qb);
        return Ok(());
    }
    if depth >= 8 {
        return Err(ArmError::Unreachable(
            "approach cannot follow a straight line (near a singularity)".into(),
        ));
    }
    let mid = pa.lerp_slerp(pb, 0.5);
    let mut seed = [0.0; 6];
    for i in 0..6 {
        seed[i] = 0.5 * (qa[i] + qb[i]);
    }
    let qm = kin.ik(&mid, &seed)?;
    bisect(kin, qa, &qm, pa, &mid, tol, depth + 1, out)?;
    bisect(kin, &qm, qb, &mid, pb, tol, depth + 1, out)
}

/// Plans a pick of a fruit at `fruit` (base frame, m) from the joints `current`, checking
/// every move. Errors mean the fruit must not be attempted (reported as unreachable).
pub fn plan_pick(
    kin: &AuboI5,
    cfg: &PickConfig,
    fruit: &Vector3<f64>,
    current: &Joints,
) -> Result<PickPlan, ArmError> {
    let poses = cfg.grasp.poses(fruit)?;
    for p in [&poses.pre_grasp, &poses.grasp] {
        if p.translation.z < cfg.min_flange_z {
            return Err(ArmError::Floor {
                z: p.translation.z,
                min: cfg.min_flange_z,
            });
        }
    }
    let pre = kin.ik(&poses.pre_grasp, current)?;
    let approach = straight_line_waypoints(
        kin,
        &pre,
        &poses.pre_grasp,
        &poses.grasp,
        cfg.approach_tolerance,
    )?;
    let grasp = *approach.last().unwrap();
    // Turn the blade the way that stays inside the J6 limits.
    let cut = [cfg.cut_rotation, -cfg.cut_rotation]
        .into_iter()
        .find(|c| {
            let q6 = grasp[5] + c;
            q6 >= kin.limits.min[5] && q6 <= kin.limits.max[5]
        })
        .ok_or_else(|| ArmError::Unreachable("no room on J6 for the cutting rotation".into()))?;
    let mut targets = vec![pre];
    targets.extend(approach.iter().copied());
    targets.extend(cut_and_retreat(&pre, &approach, cut));
    targets.push(cfg.basket_joints);
    let mut at = *current;
    let mut duration_s = 0.0;
    for t in &targets {
        let mv = plan_move(&at, t, &kin.limits, cfg.profile).map_err(ArmError::from)?;
        kin.check_move(&mv, cfg.min_flange_z)?;
        duration_s += mv.duration();
        at = *t;
    }
    Ok(PickPlan {
        fruit: *fruit,
        poses,
        pre_grasp: pre,
        approach,
        cut,
        duration_s,
    })
}

/// After the grasp: the wrist turned by `cut`, then back out along the approach waypoints
/// (with the same J6 turn: J6 spins about the flange axis, so the flange path is unchanged).
fn cut_and_retreat(pre: &Joints, approach: &[Joints], cut: f64) -> Vec<Joints> {
    let mut v = Vec::new();
    let turn = |q: &Joints| {
        let mut q = *q;
        q[5] += cut;
        q
    };
    v.push(turn(approach.last().unwrap()));
    for q in approach.iter().rev().skip(1) {
        v.push(turn(q));
    }
    v.push(turn(pre));
    v
}

/// How a pick ended.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case", tag = "outcome")]
pub enum PickOutcome {
    /// The fruit is in the basket.
    Picked {
        /// Its diameter as the claw measured it, mm.
        diameter_mm: f64,
        /// The holding force, N.
        force_n: f64,
    },
    /// No fruit held, or one the claw cannot hold.
    GraspFailed {
        /// Why.
        reason: String,
    },
    /// The fruit fell on the way to the basket.
    Dropped,
}

/// Moves the arm to `target` with a fresh move from its measured joints, checked first.
pub fn move_to<A: Arm>(
    arm: &mut A,
    kin: &AuboI5,
    cfg: &PickConfig,
    target: &Joints,
) -> Result<JointMove, ArmError> {
    let mv = plan_move(&arm.joints(), target, &kin.limits, cfg.profile)?;
    kin.check_move(&mv, cfg.min_flange_z)?;
    arm.execute(&mv)?;
    Ok(mv)
}

/// Executes a plan. Claw outcomes (no contact, diameter out of range, fruit lost on the way)
/// are outcomes; arm or hardware faults are errors and stop the pick where it is.
pub fn execute_pick<A: Arm, H: ClawHardware>(
    arm: &mut A,
    claw: &mut ClawController<H>,
    kin: &AuboI5,
    cfg: &PickConfig,
    plan: &PickPlan,
) -> Result<PickOutcome, PickError> {
    claw.open_max()?;
    move_to(arm, kin, cfg, &plan.pre_grasp)?;
    for q in &plan.approach {
        move_to(arm, kin, cfg, q)?;
    }
    let grip: Grip = match claw.grasp() {
        Ok(g) => g,
        Err(
            e @ (ClawError::NoContact { .. }
            | ClawError::OutOfRange { .. }
            | ClawError::Overforce { .. }),
        ) => {
            claw.release()?;
            for q in plan.approach.iter().rev().skip(1) {
                move_to(arm, kin, cfg, q)?;
            }
            move_to(arm, kin, cfg, &plan.pre_grasp)?;
            return Ok(PickOutcome::GraspFailed {
                reason: e.to_string(),
            });
        }
        Err(e) => return Err(e.into()),
    };
    for q in cut_and_retreat(&plan.pre_grasp, &plan.approach, plan.cut) {
        move_to(arm, kin, cfg, &q)?;
    }
    move_to(arm, kin, cfg, &cfg.basket_joints)?;
    if !claw.holding()? {
        claw.release()?;
        return Ok(PickOutcome::Dropped);
    }
    claw.release()?;
    Ok(PickOutcome::Picked {
        diameter_mm: grip.diameter_mm,
        force_n: grip.force_n,
    })
}

/// Grasp centre (TCP) of a flange pose, base frame, m.
pub fn tcp_position(flange: &Isometry3<f64>, tcp_offset: f64) -> Vector3<f64> {
    (flange * Point3::new(0.0, 0.0, tcp_offset)).coords
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::{SimArm, pose_from_xyz_rpy};
    use crate::claw::{ClawConfig, SimClaw};

    pub(crate) fn cfg(kin: &AuboI5) -> PickConfig {
        let basket = pose_from_xyz_rpy([0.0, -0.45, 0.45], [std::f64::consts::PI, 0.0, 0.0]);
        PickConfig {
            grasp: GraspConfig::default(),
            profile: Profile::Trapezoidal,
            basket_joints: kin.ik(&basket, &[0.0; 6]).unwrap(),
            min_flange_z: 0.05,
            approach_tolerance: 0.003,
            cut_rotation: std::f64::consts::FRAC_PI_2,
        }
    }

    #[test]
    fn plan_puts_the_claw_on_the_fruit_and_keeps_the_approach_straight() {
        let kin = AuboI5::default();
        let c = cfg(&kin);
        let fruit = Vector3::new(0.55, 0.15, 0.75);
        let plan = plan_pick(&kin, &c, &fruit, &[0.0; 6]).unwrap();
        let tcp = tcp_position(&kin.fk(&plan.grasp_joints()), c.grasp.tcp_offset);
        assert!((tcp - fruit).norm() < 1e-9);
        // Dense check of the straight approach.
        let a = plan.poses.pre_grasp.translation.vector;
        let b = plan.poses.grasp.translation.vector;
        let mut prev = plan.pre_grasp;
        for q in &plan.approach {
            for k in 0..=50 {
                let s = k as f64 / 50.0;
                let mut qq = [0.0; 6];
                for i in 0..6 {
                    qq[i] = prev[i] + s * (q[i] - prev[i]);
                }
                let d = point_segment_distance(&kin.fk(&qq).translation.vector, &a, &b);
                assert!(d < 0.0035, "approach strays {d} m");
            }
            prev = *q;
        }
        assert!(
            plan.duration_s > 0.5 && plan.duration_s < 30.0,
            "{}",
            plan.duration_s
        );
    }

    #[test]
    fn tight_tolerance_subdivides_the_approach() {
        let kin = AuboI5::default();
        let mut c = cfg(&kin);
        let fruit = Vector3::new(0.5, -0.2, 0.6);
        c.approach_tolerance = 0.05;
        let loose = plan_pick(&kin, &c, &fruit, &[0.0; 6]).unwrap();
        c.approach_tolerance = 0.0002;
        let tight = plan_pick(&kin, &c, &fruit, &[0.0; 6]).unwrap();
        assert_eq!(loose.approach.len(), 1);
        assert!(tight.approach.len() > 1, "{}", tight.approach.len());
    }

    #[test]
    fn unreachable_or_floor_fruit_is_refused() {
        let kin = AuboI5::default();
        let c = cfg(&kin);
        assert!(matches!(
            plan_pick(&kin, &c, &Vector3::new(1.4, 0.0, 0.6), &[0.0; 6]),
            Err(ArmError::Unreachable(_))
        ));
        assert!(matches!(
            plan_pick(&kin, &c, &Vector3::new(0.5, 0.0, 0.02), &[0.0; 6]),
            Err(ArmError::Floor { .. })
        ));
    }

    #[test]
    fn executes_a_pick_with_the_simulated_hardware() {
        let kin = AuboI5::default();
        let c = cfg(&kin);
        let fruit = Vector3::new(0.55, 0.15, 0.75);
        let plan = plan_pick(&kin, &c, &fruit, &[0.0; 6]).unwrap();
        let mut arm = SimArm::new(kin.clone(), [0.0; 6], [0.0; 6], 0.0, 0.05, 3).unwrap();
        let mut hw = SimClaw::new(ClawConfig::default(), 3);
        hw.fruit_diameter_mm = Some(66.0);
        let mut claw = ClawController::new(hw, ClawConfig::default()).unwrap();
        let out = execute_pick(&mut arm, &mut claw, &kin, &c, &plan).unwrap();
        assert!(
            matches!(out, PickOutcome::Picked { diameter_mm, .. } if (diameter_mm - 66.0).abs() < 2.5),
            "{out:?}"
        );
        assert!(
            (arm.joints().iter().zip(c.basket_joints.iter())).all(|(a, b)| (a - b).abs() < 1e-12)
        );
        assert!(arm.elapsed_s > 0.5);
        // No fruit between the fingers: grasp fails, the arm backs out to the pre-grasp.
        let mut arm = SimArm::new(kin.clone(), [0.0; 6], [0.0; 6], 0.0, 0.05, 3).unwrap();
        let mut claw = ClawController::new(
            SimClaw::new(ClawConfig::default(), 3),
            ClawConfig::default(),
        )
        .unwrap();
        let out = execute_pick(&mut arm, &mut claw, &kin, &c, &plan).unwrap();
        assert!(matches!(out, PickOutcome::GraspFailed { .. }));
        assert_eq!(arm.joints(), plan.pre_grasp);
    }
}
