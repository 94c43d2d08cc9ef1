//! citrus-robot: what the picking robot's computer runs after the detector, with no tensor
//! library and no image codec: localization, hand-eye calibration, Aubo i5 kinematics and
//! trajectories, the flexible claw, the pick order, the pick sequence, the robot config,
//! the hardware links and `deploy run`'s field loop. Geometry is nalgebra; lengths are
//! metres in robot frames and millimetres in camera frames (as `citrus_core::camera`),
//! angles are radians.
//!
//! Layers, each using only those above it:
//!
//! 1. [`noise`] (seeded Gaussian noise of the simulated parts), [`joints`] (joint vectors,
//!    limits, the one limit check);
//! 2. [`trajectory`] (time-optimal joint moves and their checks);
//! 3. [`arm`] (the `Arm` trait and `ArmError`, Aubo i5 kinematics, grasp poses, the
//!    simulated arm);
//! 4. [`claw`], [`localization`], [`handeye`], [`order`];
//! 5. [`pick`] (plan and execute one pick over any arm and claw);
//! 6. [`config`] (the robot config and its one validation pass);
//! 7. [`perception`] (the `FruitDetector` trait, frames and boxes, the ground-truth
//!    detector, box matching);
//! 8. [`field`] (`deploy run`'s loop over any arm and claw, and the `Arm` over the AUBO
//!    controller).
//!
//! The hardware links sit beside the layers they serve: [`aubo`] (the AUBO controller's RPC
//! protocol: client and controller simulator, over [`arm`] and [`trajectory`]),
//! [`claw_serial`] (the claw's serial protocol: master and device simulator, implementing
//! [`claw`]'s hardware trait; the claw carries its link error boxed, so `claw` does not
//! know `claw_serial`) and [`realsense`] (RealSense recordings: colour, depth, intrinsics,
//! extrinsics, depth aligned to colour, over [`localization`]).
//!
//! The trained detector behind [`perception::FruitDetector`], the simulated trial and its
//! rendered scenes live in citrus-deploy.

#![forbid(unsafe_code)]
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
pub mod noise;
pub mod order;
pub mod perception;
pub mod pick;
pub mod realsense;
pub mod trajectory;
