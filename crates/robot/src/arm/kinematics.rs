//! Aubo i5 kinematics (modified DH, Craig's convention) and pose helpers.
//!
//! Frames: the base frame has Z up through joint 1; the flange frame is DH frame 6 (Z out
//! of the flange). Lengths in metres, angles in radians. Orientation as roll/pitch/yaw is
//! R = Rz(yaw) Ry(pitch) Rx(roll), as in ROS.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;

use super::hardware::ArmError;
use crate::joints::{JointLimits, Joints};
use crate::trajectory::{JointMove, check_move, sample_count};

/// One modified-DH link: T(i-1 -> i) = RotX(alpha_prev) TransX(a_prev) RotZ(theta) TransZ(d),
/// theta = q + theta_offset.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MdhLink {
    /// alpha(i-1), rad.
    pub alpha_prev: f64,
    /// a(i-1), m.
    pub a_prev: f64,
    /// d(i), m.
    pub d: f64,
    /// Offset added to the joint angle, rad.
    pub theta_offset: f64,
}

impl MdhLink {
    fn transform(&self, q: f64) -> Isometry3<f64> {
        Isometry3::rotation(Vector3::x() * self.alpha_prev)
            * Isometry3::translation(self.a_prev, 0.0, 0.0)
            * Isometry3::rotation(Vector3::z() * (q + self.theta_offset))
            * Isometry3::translation(0.0, 0.0, self.d)
    }
}

/// Aubo i5 kinematic model.
#[derive(Debug, Clone, PartialEq)]
pub struct AuboI5 {
    /// The six links, base to flange.
    pub links: [MdhLink; 6],
    /// The limits IK solutions and moves are checked against.
    pub limits: JointLimits,
}

impl Default for AuboI5 {
    fn default() -> Self {
        Self::new(JointLimits::AUBO_I5)
    }
}

/// Wrap to (-pi, pi].
pub fn wrap_angle(a: f64) -> f64 {
    let mut x = a.rem_euclid(2.0 * PI);
    if x > PI {
        x -= 2.0 * PI;
    }
    x
}

impl AuboI5 {
    /// The Aubo i5's datasheet geometry with these limits.
    pub fn new(limits: JointLimits) -> Self {
        let d = |deg: f64| deg.to_radians();
        AuboI5 {
            links: [
                MdhLink {
                    alpha_prev: 0.0,
                    a_prev: 0.0,
                    d: 0.122,
                    theta_offset: d(180.0),
                },
                MdhLink {
                    alpha_prev: d(-90.0),
                    a_prev: 0.0,
                    d: 0.1215,
                    theta_offset: d(-90.0),
                },
                MdhLink {
                    alpha_prev: d(180.0),
                    a_prev: 0.408,
                    d: 0.0,
                    theta_offset: 0.0,
                },
                MdhLink {
                    alpha_prev: d(180.0),
                    a_prev: 0.376,
                    d: 0.0,
                    theta_offset: d(-90.0),
                },
                MdhLink {
                    alpha_prev: d(-90.0),
                    a_prev: 0.0,
                    d: 0.1025,
                    theta_offset: 0.0,
                },
                MdhLink {
                    alpha_prev: d(90.0),
                    a_prev: 0.0,
                    d: 0.094,
                    theta_offset: 0.0,
                },
            ],
            limits,
        }
    }

    /// An upper bound on the flange's distance from the base origin, m, whatever the joints:
    /// the sum of the links' lengths and offsets (1.224 m for the Aubo i5; its datasheet
    /// reach is 0.886 m from the shoulder). A pose farther away has no IK solution.
    pub fn max_reach(&self) -> f64 {
        self.links.iter().map(|l| l.a_prev.abs() + l.d.abs()).sum()
    }

    /// Flange pose in the base frame.
    pub fn fk(&self, q: &Joints) -> Isometry3<f64> {
        self.links
            .iter()
            .zip(q.iter())
            .fold(Isometry3::identity(), |t, (l, &qi)| t * l.transform(qi))
    }

    /// Every analytic IK solution (up to 8) of a flange pose, each verified by FK to 1e-6 m
    /// and 1e-6 rad, wrapped to (-pi, pi]. Joint limits are NOT applied here. `q6_hint`
    /// resolves the wrist singularity (sin q5 = 0), where only q4 + q6 is determined.
    ///
    /// Derivation (modified DH above): with alpha2 = alpha3 = 180 deg and d3 = d4 = 0 the
    /// joints 2-4 form a planar 3R chain about the axis of joint 2, in the frame
    /// 1' = T01 RotX(alpha1): T1'4 = Rz(t2) Tz(d2) Tx(a2) Rz(-t3) Tx(a3) Rz(t4), so origins 2..5
    /// lie in the plane z' = d2. That fixes t1 from the wrist centre p5 = p6 - d6 z6; the
    /// z-axis of the flange in 1', (s5 cos phi, s5 sin phi, c5) with phi = t2 - t3 + t4, gives
    /// t5 and phi; the last row of R1'6, (-s5 c6, s5 s6, c5), gives t6; and the planar 2R law
    /// of cosines gives t2 and t3.
    pub fn ik_all(&self, target: &Isometry3<f64>, q6_hint: f64) -> Vec<Joints> {
        let [l1, l2, l3, l4, l5, l6] = self.links;
        let (d1, d2, a2, a3, d5, d6) = (l1.d, l2.d, l3.a_prev, l4.a_prev, l5.d, l6.d);
        let p6 = target.translation.vector;
        let r06 = target.rotation.to_rotation_matrix();
        let p5 = p6 - d6 * r06.matrix().column(2);
        let r = p5.x.hypot(p5.y);
        let mut out = Vec::new();
        if !(p6.iter().all(|x| x.is_finite())) || r < d2.abs() + 1e-9 {
            return out;
        }
        let phi0 = p5.y.atan2(p5.x);
        let s = (d2 / r).asin();
        for t1 in [phi0 - s, phi0 - PI + s] {
            let f1 = Isometry3::rotation(Vector3::z() * t1)
                * Isometry3::translation(0.0, 0.0, d1)
                * Isometry3::rotation(Vector3::x() * l2.alpha_prev);
            let m = f1.inverse() * target;
            let rm = m.rotation.to_rotation_matrix();
            let rm = rm.matrix();
            let c5 = rm[(2, 2)].clamp(-1.0, 1.0);
            let acos5 = c5.acos();
            for t5 in [acos5, -acos5] {
                let s5 = t5.sin();
                let (phi, t6) = if s5.abs() > 1e-10 {
                    (
                        (rm[(1, 2)] / s5).atan2(rm[(0, 2)] / s5),
                        (rm[(2, 1)] / s5).atan2(-rm[(2, 0)] / s5),
                    )
                } else {
                    // Wrist singular: keep q6 at the hint, solve phi from Rz(phi) = R W^-1.
                    let t6 = q6_hint + l6.theta_offset;
                    let w = Rotation3::from_axis_angle(&Vector3::x_axis(), l5.alpha_prev)
                        * Rotation3::from_axis_angle(&Vector3::z_axis(), t5)
                        * Rotation3::from_axis_angle(&Vector3::x_axis(), l6.alpha_prev)
                        * Rotation3::from_axis_angle(&Vector3::z_axis(), t6);
                    let rz = Rotation3::from_matrix_unchecked(*rm) * w.inverse();
                    (rz[(1, 0)].atan2(rz[(0, 0)]), t6)
                };
                let p5p = m.translation.vector - d6 * rm.column(2);
                let p4 = p5p - d5 * Vector3::new(-phi.sin(), phi.cos(), 0.0);
                let (x, y) = (p4.x, p4.y);
                let c = (x * x + y * y - a2 * a2 - a3 * a3) / (2.0 * a2 * a3);
                if c.abs() > 1.0 + 1e-9 {
                    continue;
                }
                let b = c.clamp(-1.0, 1.0).acos();
                for beta in [b, -b] {
                    let t2 = y.atan2(x) - (a3 * beta.sin()).atan2(a2 + a3 * beta.cos());
                    let t3 = -beta;
                    let t4 = phi - t2 + t3;
                    let thetas = [t1, t2, t3, t4, t5, t6];
                    let mut q = [0.0; 6];
                    for i in 0..6 {
                        q[i] = wrap_angle(thetas[i] - self.links[i].theta_offset);
                    }
                    let (dp, dr) = pose_error(&self.fk(&q), target);
                    if dp < 1e-6
                        && dr < 1e-6
                        && !out.iter().any(|o: &Joints| joint_distance(o, &q) < 1e-9)
                    {
                        out.push(q);
                    }
                }
            }
        }
        out
    }

    /// The IK solution within the joint limits closest (Euclidean, joint space) to `current`.
    pub fn ik(&self, target: &Isometry3<f64>, current: &Joints) -> Result<Joints, ArmError> {
        let all = self.ik_all(target, current[5]);
        if all.is_empty() {
            return Err(ArmError::Unreachable(format!(
                "no IK solution for flange at ({:.3}, {:.3}, {:.3}) m",
                target.translation.x, target.translation.y, target.translation.z
            )));
        }
        all.into_iter()
            .filter(|q| self.limits.within(q))
            .min_by(|a, b| joint_distance(a, current).total_cmp(&joint_distance(b, current)))
            .ok_or_else(|| {
                ArmError::Unreachable(format!(
                    "every IK solution for flange at ({:.3}, {:.3}, {:.3}) m violates the joint limits",
                    target.translation.x, target.translation.y, target.translation.z
                ))
            })
    }

    /// Checks a planned move against this arm's joint, velocity and acceleration limits and a
    /// floor: the flange (sampled every 0.02 s, or every 0.005 rad of the farthest joint's
    /// mean travel where that is sparser) must stay above `min_flange_z` m.
    pub fn check_move(&self, mv: &JointMove, min_flange_z: f64) -> Result<(), ArmError> {
        check_move(mv, &self.limits, 0.01)?;
        // The path does not depend on the timing: a slow move needs no more FK calls than a
        // fast one over the same path (a 600 s move once took seconds to check). Peak speed
        // is under twice the mean, so samples stay under 0.01 rad apart. `sample_count`
        // bounds it like `check_move`: no duration makes this run without end.
        let travel = (0..6)
            .map(|i| (mv.end[i] - mv.start[i]).abs())
            .fold(0.0, f64::max);
        let by_path = ((travel / 0.005).ceil() as usize).max(1);
        let n = sample_count(mv.duration(), 0.02)?.min(by_path);
        for k in 0..=n {
            let t = mv.duration() * k as f64 / n as f64;
            let z = self.fk(&mv.sample(t).q).translation.z;
            if z < min_flange_z {
                return Err(ArmError::Floor {
                    z,
                    min: min_flange_z,
                });
            }
        }
        Ok(())
    }
}

/// Euclidean distance in joint space, rad.
pub fn joint_distance(a: &Joints, b: &Joints) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y) * (x - y))
        .sum::<f64>()
        .sqrt()
}

/// (translation error m, rotation angle error rad) between two poses.
pub fn pose_error(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let dp = (a.translation.vector - b.translation.vector).norm();
    let dr = a.rotation.angle_to(&b.rotation);
    (dp, dr)
}

/// R = Rz(yaw) Ry(pitch) Rx(roll) (ROS convention), radians.
pub fn rotation_from_rpy(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw)
        * UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch)
        * UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll)
}

/// Pose from position (m) and roll/pitch/yaw (rad), R = Rz(yaw) Ry(pitch) Rx(roll).
pub fn pose_from_xyz_rpy(xyz: [f64; 3], rpy: [f64; 3]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(xyz[0], xyz[1], xyz[2]),
        rotation_from_rpy(rpy[0], rpy[1], rpy[2]),
    )
}

/// Rows of the 3x3 rotation matrix.
pub fn rotation_rows(r: &UnitQuaternion<f64>) -> [[f64; 3]; 3] {
    let m: Matrix3<f64> = r.to_rotation_matrix().into_inner();
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use std::f64::consts::FRAC_PI_2;

    fn random_joints(rng: &mut impl Rng, lim: &JointLimits) -> Joints {
        let mut q = [0.0; 6];
        for i in 0..6 {
            q[i] = rng.random_range(lim.min[i]..lim.max[i]);
        }
        q
    }

    #[test]
    fn fk_at_zero_is_the_datasheet_flange_position() {
        let arm = AuboI5::default();
        let t = arm.fk(&[0.0; 6]);
        let p = t.translation.vector;
        assert!(
            (p - Vector3::new(0.0, -0.2155, 1.0085)).norm() < 1e-12,
            "{p}"
        );
        // Straight up, flange Z pointing along base -Y (the shoulder/wrist offsets' side).
        let z6 = t.rotation * Vector3::z();
        assert!((z6 - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12, "{z6}");
    }

    #[test]
    fn fk_closed_forms_for_single_joints() {
        let arm = AuboI5::default();
        // J1 rotates everything about base Z.
        let q1 = 0.7;
        let p = arm.fk(&[q1, 0.0, 0.0, 0.0, 0.0, 0.0]).translation.vector;
        let expect = Vector3::new(0.2155 * q1.sin(), -0.2155 * q1.cos(), 1.0085);
        assert!((p - expect).norm() < 1e-12, "{p} vs {expect}");
        // J2 tilts the upper arm (0.408 + 0.376 + 0.1025 above the shoulder) in the X-Z plane.
        let q2 = 0.5;
        let p = arm.fk(&[0.0, q2, 0.0, 0.0, 0.0, 0.0]).translation.vector;
        let l = 0.408 + 0.376 + 0.1025;
        assert!((p.y + 0.2155).abs() < 1e-12);
        assert!(((p.x).abs() - l * q2.sin()).abs() < 1e-12, "{p}");
        assert!((p.z - (0.122 + l * q2.cos())).abs() < 1e-12, "{p}");
    }

    #[test]
    fn ik_round_trips_fk_over_random_poses() {
        let arm = AuboI5::default();
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let mut max_err: f64 = 0.0;
        let mut found_self = 0;
        let n = 2000;
        for _ in 0..n {
            let q = random_joints(&mut rng, &arm.limits);
            let t = arm.fk(&q);
            let sols = arm.ik_all(&t, q[5]);
            assert!(!sols.is_empty(), "no IK for reachable {q:?}");
            for s in &sols {
                let (dp, dr) = pose_error(&arm.fk(s), &t);
                max_err = max_err.max(dp);
                assert!(dp < 1e-9 && dr < 1e-9, "{dp} {dr}");
            }
            if sols.iter().any(|s| joint_distance(s, &q) < 1e-6) {
                found_self += 1;
            }
            // Seeded with the generating joints, ik() returns them.
            let best = arm.ik(&t, &q).unwrap();
            assert!(joint_distance(&best, &q) < 1e-6, "{best:?} vs {q:?}");
        }
        assert_eq!(found_self, n);
        eprintln!("IK round trip: max position error {max_err:.3e} m over {n} poses");
    }

    #[test]
    fn ik_finds_up_to_eight_distinct_solutions() {
        // A UR-type arm has up to 8 (shoulder x wrist x elbow); fewer where a branch's wrist
        // centre falls out of the elbow's reach.
        let arm = AuboI5::default();
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut counts = [0usize; 9];
        for _ in 0..500 {
            let q = random_joints(&mut rng, &arm.limits);
            let sols = arm.ik_all(&arm.fk(&q), q[5]);
            assert!(sols.len() <= 8);
            for (i, a) in sols.iter().enumerate() {
                for b in &sols[i + 1..] {
                    assert!(joint_distance(a, b) > 1e-6, "duplicate solutions");
                }
            }
            counts[sols.len()] += 1;
        }
        assert!(counts[8] > 50, "{counts:?}");
        assert!(counts[4] > 0, "{counts:?}");
    }

    #[test]
    fn ik_at_wrist_singularity_keeps_q6() {
        let arm = AuboI5::default();
        let q = [0.3, -0.4, 1.2, 0.5, 0.0, -0.7];
        let t = arm.fk(&q);
        let best = arm.ik(&t, &q).unwrap();
        let (dp, dr) = pose_error(&arm.fk(&best), &t);
        assert!(dp < 1e-9 && dr < 1e-9);
        assert!((best[5] - q[5]).abs() < 1e-9);
    }

    #[test]
    fn no_joints_take_the_flange_past_max_reach() {
        let arm = AuboI5::default();
        assert!((arm.max_reach() - 1.224).abs() < 1e-12);
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for _ in 0..2000 {
            let q: Joints = std::array::from_fn(|_| rng.random_range(-3.1..3.1));
            assert!(arm.fk(&q).translation.vector.norm() <= arm.max_reach());
        }
    }

    #[test]
    fn unreachable_poses_are_errors() {
        let arm = AuboI5::default();
        let far = pose_from_xyz_rpy([1.5, 0.0, 0.5], [0.0, FRAC_PI_2, 0.0]);
        assert!(matches!(
            arm.ik(&far, &[0.0; 6]),
            Err(ArmError::Unreachable(_))
        ));
        let nan = pose_from_xyz_rpy([f64::NAN, 0.0, 0.5], [0.0, 0.0, 0.0]);
        assert!(arm.ik(&nan, &[0.0; 6]).is_err());
    }

    #[test]
    fn ik_respects_joint_limits() {
        // A pose whose only solutions need |q| > 3.04 somewhere must be rejected.
        let wide = JointLimits {
            min: [-0.5; 6],
            max: [0.5; 6],
            ..JointLimits::AUBO_I5
        };
        let arm = AuboI5::new(wide);
        let t = AuboI5::default().fk(&[2.0, 0.1, 0.1, 0.1, 0.1, 0.1]);
        assert!(matches!(
            arm.ik(&t, &[0.0; 6]),
            Err(ArmError::Unreachable(_))
        ));
    }

    #[test]
    fn rpy_matches_closed_form() {
        let (r, p, y) = (0.3, -0.4, 1.1);
        let m = rotation_from_rpy(r, p, y).to_rotation_matrix();
        let (cr, sr, cp, sp, cy, sy) = (r.cos(), r.sin(), p.cos(), p.sin(), y.cos(), y.sin());
        // ROS tf: R = Rz(y) Ry(p) Rx(r).
        let expect = Matrix3::new(
            cy * cp,
            cy * sp * sr - sy * cr,
            cy * sp * cr + sy * sr,
            sy * cp,
            sy * sp * sr + cy * cr,
            sy * sp * cr - cy * sr,
            -sp,
            cp * sr,
            cp * cr,
        );
        assert!((m.matrix() - expect).norm() < 1e-12);
        let (r2, p2, y2) = m.euler_angles();
        assert!((r2 - r).abs() < 1e-12 && (p2 - p).abs() < 1e-12 && (y2 - y).abs() < 1e-12);
    }
}
