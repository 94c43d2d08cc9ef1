//! A simulated Aubo i5 behind the [`Arm`] trait.

use nalgebra::Isometry3;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::hardware::{Arm, ArmError};
use super::kinematics::{AuboI5, joint_distance};
use crate::joints::Joints;
use crate::noise::gaussian;
use crate::trajectory::JointMove;

/// A simulated Aubo i5: validates every move against the limits like the controller would,
/// and lands with joint errors (a fixed per-arm offset plus per-move Gaussian noise).
#[derive(Debug, Clone)]
pub struct SimArm {
    /// The arm's kinematics and limits.
    pub kin: AuboI5,
    joints: Joints,
    /// Systematic joint offsets (calibration error), rad.
    pub joint_offset: Joints,
    /// Per-move joint noise (standard deviation), rad.
    pub joint_noise: f64,
    // Floor limit for the flange, m: fixed at construction, like the controller's safety
    // plane, so no caller can lower it between moves.
    min_flange_z: f64,
    /// Total time spent moving, s.
    pub elapsed_s: f64,
    /// Tolerance for "the move starts where the arm is", rad.
    pub start_tolerance: f64,
    rng: ChaCha8Rng,
}

impl SimArm {
    /// An arm at `start` (checked against the limits), with fixed joint offsets and per-move
    /// noise (rad) drawn from `seed`, refusing any move whose flange passes below
    /// `min_flange_z` (m, finite).
    pub fn new(
        kin: AuboI5,
        start: Joints,
        joint_offset: Joints,
        joint_noise: f64,
        min_flange_z: f64,
        seed: u64,
    ) -> Result<Self, ArmError> {
        kin.limits.check_position(&start)?;
        if !min_flange_z.is_finite() {
            return Err(ArmError::NotFinite("min_flange_z"));
        }
        Ok(SimArm {
            kin,
            joints: start,
            joint_offset,
            joint_noise,
            min_flange_z,
            elapsed_s: 0.0,
            start_tolerance: 1e-6,
            rng: ChaCha8Rng::seed_from_u64(seed),
        })
    }

    /// The floor limit for the flange, m.
    pub fn min_flange_z(&self) -> f64 {
        self.min_flange_z
    }

    /// True flange pose (the commanded joints plus the arm's errors).
    pub fn flange_pose(&self) -> Isometry3<f64> {
        self.kin.fk(&self.joints)
    }
}

impl Arm for SimArm {
    fn joints(&self) -> Joints {
        // The encoders read the joints; the offset is what they cannot see.
        let mut q = self.joints;
        for i in 0..6 {
            q[i] -= self.joint_offset[i];
        }
        q
    }

    fn execute(&mut self, mv: &JointMove) -> Result<(), ArmError> {
        let now = self.joints();
        if joint_distance(&mv.start, &now) > self.start_tolerance {
            return Err(ArmError::StartMismatch {
                start: mv.start,
                actual: now,
            });
        }
        self.kin.check_move(mv, self.min_flange_z)?;
        let mut q = mv.end;
        for i in 0..6 {
            q[i] += self.joint_offset[i] + self.joint_noise * gaussian(&mut self.rng);
        }
        // The encoders then read q - offset; we plan the next move from that.
        self.joints = q;
        self.elapsed_s += mv.duration();
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sim_arm_rejects_bad_moves_and_lands_with_errors() {
        use crate::trajectory::{Profile, plan_move};
        let kin = AuboI5::default();
        let mut arm = SimArm::new(kin.clone(), [0.0; 6], [0.0; 6], 0.0, 0.05, 1).unwrap();
        let target = [0.2, -0.3, 0.5, 0.1, 0.4, 0.0];
        let mv = plan_move(&arm.joints(), &target, &kin.limits, Profile::Trapezoidal).unwrap();
        arm.execute(&mv).unwrap();
        assert!(joint_distance(&arm.joints(), &target) < 1e-12);
        // Starting elsewhere than the arm is refused.
        assert!(matches!(
            arm.execute(&mv),
            Err(ArmError::StartMismatch { .. })
        ));
        // A hand-made move that is too fast is refused.
        let slow = plan_move(&arm.joints(), &[0.0; 6], &kin.limits, Profile::Trapezoidal).unwrap();
        let fast = slow.retimed(slow.duration() * 0.5);
        assert!(matches!(arm.execute(&fast), Err(ArmError::Trajectory(_))));
        // With noise the landing differs but stays close.
        let mut noisy = SimArm::new(kin.clone(), [0.0; 6], [1e-3; 6], 1e-3, 0.05, 2).unwrap();
        let mv = plan_move(&noisy.joints(), &target, &kin.limits, Profile::Quintic).unwrap();
        noisy.execute(&mv).unwrap();
        let d = joint_distance(&noisy.joints(), &target);
        assert!(d > 1e-6 && d < 0.02, "{d}");
    }

    #[test]
    fn the_floor_is_set_at_construction_and_refuses_low_moves() {
        use crate::trajectory::{Profile, plan_move};
        let kin = AuboI5::default();
        assert_eq!(
            SimArm::new(kin.clone(), [0.0; 6], [0.0; 6], 0.0, f64::NAN, 1).unwrap_err(),
            ArmError::NotFinite("min_flange_z")
        );
        // Above the whole workspace: every move passes below it.
        let mut arm = SimArm::new(kin.clone(), [0.0; 6], [0.0; 6], 0.0, 5.0, 1).unwrap();
        assert_eq!(arm.min_flange_z(), 5.0);
        let target = [0.2, -0.3, 0.5, 0.1, 0.4, 0.0];
        let mv = plan_move(&arm.joints(), &target, &kin.limits, Profile::Trapezoidal).unwrap();
        assert!(matches!(arm.execute(&mv), Err(ArmError::Floor { .. })));
        assert_eq!(
            arm.joints(),
            [0.0; 6],
            "a refused move does not move the arm"
        );
    }
}
