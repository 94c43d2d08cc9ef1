//! The picking robot after the detector: localization, hand-eye, Aubo i5 kinematics,
//! trajectories, the flexible claw, the pick order, the pick sequence and a simulated
//! field trial. Geometry is nalgebra; lengths are metres in robot frames and millimetres
//! in camera frames (as `citrus_data::camera`), angles are radians.

pub mod arm;
pub mod claw;
pub mod config;
pub mod handeye;
pub mod localization;
pub mod order;
pub mod pick;
pub mod scenes;
pub mod trajectory;
pub mod trial;
