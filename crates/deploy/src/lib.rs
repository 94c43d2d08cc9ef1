//! citrus-deploy: the picking robot after the detector.
//!
//! - [`robot`]: localization (aligned depth, the paper's radius formula), hand-eye
//!   calibration, Aubo i5 kinematics and trajectories, the stepper-driven claw, the pick
//!   order, the pick sequence and the simulated field trial. Builds without Burn.
//! - [`detector`] (feature `detector`, on by default): the trained model (a
//!   `citrus_infer::Predictor`, optionally tiled) as the trial's fruit detector.
//!
//! The binaries: `deploy` (kinematics, hand-eye, simulate), `predict` and `bench_predict`
//! (the latter two need the `detector` feature).

#![warn(missing_docs)]

#[cfg(feature = "detector")]
pub mod detector;
pub mod robot;

#[cfg(feature = "detector")]
pub use citrus_infer as infer;
