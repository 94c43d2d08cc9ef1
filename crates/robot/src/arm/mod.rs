//! The arm: Aubo i5 kinematics ([`kinematics`]), grasp planning ([`grasp`]), the hardware
//! trait every arm implements ([`hardware`]: [`Arm`], [`ArmError`]) and the simulated arm
//! ([`sim`]). Layers: `hardware` -> `kinematics` -> `grasp`, `sim`; this file only
//! re-exports.

pub mod grasp;
pub mod hardware;
pub mod kinematics;
pub mod sim;

pub use grasp::{GraspConfig, GraspPoses};
pub use hardware::{Arm, ArmError};
pub use kinematics::{
    AuboI5, MdhLink, joint_distance, pose_error, pose_from_xyz_rpy, rotation_from_rpy,
    rotation_rows, wrap_angle,
};
pub use sim::SimArm;
