//! Joint vectors and the arm's joint limits, with the one limit check and its one error
//! type. Below both the kinematics (`arm`) and the trajectories (`trajectory`), which both
//! check joints against these limits.

use serde::{Deserialize, Serialize};

/// Six joint angles, radians, J1 (base) to J6 (flange).
pub type Joints = [f64; 6];

/// Joint position, velocity and acceleration limits (rad, rad/s, rad/s^2).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct JointLimits {
    /// Lowest angle of each joint, rad.
    pub min: Joints,
    /// Highest angle of each joint, rad.
    pub max: Joints,
    /// Largest speed of each joint, rad/s.
    pub max_velocity: Joints,
    /// Largest acceleration of each joint, rad/s^2.
    pub max_acceleration: Joints,
}

/// A joint vector or a set of limits that breaks the limits.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum LimitError {
    /// A joint angle is NaN or infinite.
    #[error("joint J{joint} = {value} rad is not finite")]
    NotFinite {
        /// Joint number, 1-based.
        joint: usize,
        /// The angle.
        value: f64,
    },
    /// A joint angle outside `[min, max]`.
    #[error("joint J{joint} = {value:.4} rad outside [{min:.3}, {max:.3}]")]
    Position {
        /// Joint number, 1-based.
        joint: usize,
        /// The angle, rad.
        value: f64,
        /// Lowest allowed angle, rad.
        min: f64,
        /// Highest allowed angle, rad.
        max: f64,
    },
    /// A velocity or acceleration limit that is not positive and finite.
    #[error("joint J{joint} {what} limit {value} must be positive and finite")]
    BadRate {
        /// Joint number, 1-based.
        joint: usize,
        /// "velocity" or "acceleration".
        what: &'static str,
        /// The limit.
        value: f64,
    },
    /// A velocity or acceleration scale outside `(0, 1]`.
    #[error("{what} scale {value} must be in (0, 1]")]
    BadScale {
        /// "velocity" or "acceleration".
        what: &'static str,
        /// The scale.
        value: f64,
    },
}

impl JointLimits {
    /// The Aubo i5 datasheet limits: +-3.04 rad, 3.14 rad/s (J1-J3) and 2.6 rad/s (J4-J6).
    /// The datasheet gives no acceleration limit; 6 rad/s^2 is a conservative figure
    /// (override it in `configs/robot.toml`).
    // 3.14 rad/s is the datasheet's figure, not an approximation of pi.
    #[allow(clippy::approx_constant)]
    pub const AUBO_I5: JointLimits = JointLimits {
        min: [-3.04; 6],
        max: [3.04; 6],
        max_velocity: [3.14, 3.14, 3.14, 2.6, 2.6, 2.6],
        max_acceleration: [6.0; 6],
    };

    /// The same limits with velocities and accelerations scaled by `v` and `a` in (0, 1]
    /// (a field robot near people does not run at the datasheet maximum).
    pub fn scaled(&self, v: f64, a: f64) -> Result<JointLimits, LimitError> {
        for (what, value) in [("velocity", v), ("acceleration", a)] {
            if !(value > 0.0 && value <= 1.0) {
                return Err(LimitError::BadScale { what, value });
            }
        }
        let mut l = *self;
        for i in 0..6 {
            l.max_velocity[i] *= v;
            l.max_acceleration[i] *= a;
        }
        Ok(l)
    }

    /// The one position check: Ok if every joint is finite and within `[min, max]`.
    pub fn check_position(&self, q: &Joints) -> Result<(), LimitError> {
        for (i, &value) in q.iter().enumerate() {
            let joint = i + 1;
            if !value.is_finite() {
                return Err(LimitError::NotFinite { joint, value });
            }
            if value < self.min[i] || value > self.max[i] {
                return Err(LimitError::Position {
                    joint,
                    value,
                    min: self.min[i],
                    max: self.max[i],
                });
            }
        }
        Ok(())
    }

    /// Ok if every velocity and acceleration limit is positive and finite (a move can
    /// only be timed against such limits).
    pub fn check_rates(&self) -> Result<(), LimitError> {
        for i in 0..6 {
            for (what, value) in [
                ("velocity", self.max_velocity[i]),
                ("acceleration", self.max_acceleration[i]),
            ] {
                if !(value > 0.0 && value.is_finite()) {
                    return Err(LimitError::BadRate {
                        joint: i + 1,
                        what,
                        value,
                    });
                }
            }
        }
        Ok(())
    }

    /// True when [`JointLimits::check_position`] passes.
    pub fn within(&self, q: &Joints) -> bool {
        self.check_position(q).is_ok()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const L: JointLimits = JointLimits::AUBO_I5;

    #[test]
    fn position_check_names_the_joint() {
        assert_eq!(L.check_position(&[0.0; 6]), Ok(()));
        let e = L
            .check_position(&[0.0, 0.0, 3.5, 0.0, 0.0, 0.0])
            .unwrap_err();
        assert_eq!(
            e,
            LimitError::Position {
                joint: 3,
                value: 3.5,
                min: -3.04,
                max: 3.04
            }
        );
        assert_eq!(
            e.to_string(),
            "joint J3 = 3.5000 rad outside [-3.040, 3.040]"
        );
        let e = L.check_position(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]);
        assert!(matches!(e, Err(LimitError::NotFinite { joint: 2, .. })));
        assert!(!L.within(&[0.0, 0.0, 0.0, 0.0, 0.0, -3.05]));
    }

    #[test]
    fn scaling_and_rates() {
        let s = L.scaled(0.5, 0.25).unwrap();
        assert_eq!(s.max_velocity[0], 1.57);
        assert_eq!(s.max_acceleration[5], 1.5);
        assert_eq!(
            L.scaled(1.5, 1.0),
            Err(LimitError::BadScale {
                what: "velocity",
                value: 1.5
            })
        );
        assert!(L.scaled(0.5, f64::NAN).is_err());
        assert!(L.scaled(0.0, 1.0).is_err());
        assert_eq!(L.check_rates(), Ok(()));
        let mut bad = L;
        bad.max_acceleration[4] = 0.0;
        assert!(matches!(
            bad.check_rates(),
            Err(LimitError::BadRate {
                joint: 5,
                what: "acceleration",
                ..
            })
        ));
    }
}
