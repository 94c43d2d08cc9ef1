//! The picking robot after the detector: localization, hand-eye, Aubo i5 kinematics,
//! trajectories, the flexible claw, the pick order, the pick sequence and a simulated
//! field trial. Geometry is nalgebra; lengths are metres in robot frames and millimetres
//! in camera frames (as `citrus_core::camera`), angles are radians.
//!
//! Layers, each using only those above it: [`joints`] (joint vectors, limits, the one limit
//! check) -> [`trajectory`] -> [`arm`] (kinematics, grasp poses, the `Arm` trait) ->
//! [`claw`], [`localization`], [`handeye`], [`order`] -> [`pick`] -> [`config`] (the robot
//! config and its one validation pass) -> [`trial`] and [`scenes`]. None of it needs Burn.
//! The hardware links: [`aubo`] (the AUBO controller's RPC protocol: client and controller
//! simulator, over [`arm`] and [`trajectory`]) and [`claw_serial`] (the claw's serial
//! protocol: master and device simulator, over [`claw`], whose errors carry its link error)
//! and [`realsense`] (RealSense rosbag2 recordings: colour, depth, intrinsics, extrinsics,
//! depth aligned to colour, over [`localization`]). [`field`] is `deploy run`'s loop over
//! any arm and claw, with the [`arm::Arm`] over the AUBO controller.

#![warn(missing_docs)]

pub mod arm;
pub mod aubo;
pub mod claw;
pub mod claw_serial;
pub mod config;
pub mod field;
pub mod handeye;
pub mod joints;
pub mod localization;
pub mod order;
pub mod pick;
pub mod realsense;
pub mod scenes;
pub mod trajectory;
pub mod trial;
