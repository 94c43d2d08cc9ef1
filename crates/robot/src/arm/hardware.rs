//! The `Arm` hardware trait and why an arm refuses a pose, a move or a parameter.

use crate::joints::{Joints, LimitError};
use crate::trajectory::{JointMove, TrajectoryError};

/// Why the arm refused a pose, a move or a parameter.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ArmError {
    /// Joints outside the limits (or not finite), or unusable limits.
    #[error(transparent)]
    Limit(#[from] LimitError),
    /// No joint solution reaches the pose within the limits.
    #[error("pose unreachable: {0}")]
    Unreachable(String),
    /// An input that is NaN or infinite (named).
    #[error("{0} is not finite")]
    NotFinite(&'static str),
    /// A planned move breaks the velocity, acceleration or position limits.
    #[error("trajectory rejected: {0}")]
    Trajectory(#[from] TrajectoryError),
    /// A move that does not start where the arm is.
    #[error("trajectory starts at {start:?} but the arm is at {actual:?}")]
    StartMismatch {
        /// The move's start, rad.
        start: Joints,
        /// The arm's measured joints, rad.
        actual: Joints,
    },
    /// The flange would pass below the floor limit.
    #[error("flange would go below the floor limit: z = {z:.3} m < {min:.3} m")]
    Floor {
        /// Lowest flange height on the path, m.
        z: f64,
        /// The floor limit, m.
        min: f64,
    },
    /// The link to the arm's controller failed (connection lost, no arrival, a controller
    /// error): the arm's state is not known, so nothing more may be commanded over it.
    #[error("arm link failed: {0}")]
    Link(String),
}

/// An arm controller: reports its joints and executes checked joint moves.
pub trait Arm {
    /// Measured joint angles, rad.
    fn joints(&self) -> Joints;
    /// Executes a move; implementations must reject moves that break their limits or that
    /// do not start at the current joints.
    fn execute(&mut self, mv: &JointMove) -> Result<(), ArmError>;
}
