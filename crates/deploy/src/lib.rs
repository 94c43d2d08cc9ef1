//! citrus-deploy: what joins the robot (citrus-robot) to the detector and the scenes.
//!
//! - [`trial`]: the simulated field trial (detection, localization, hand-eye, IK, ordering
//!   and picking with the simulated arm and claw, scored against the truth);
//! - [`scenes`]: the trial's synthetic orchard scenes, rendered through the robot's camera;
//! - [`count`]: a row's tracks as fruit per stretch of row, against the truth of a
//!   synthetic sequence (`deploy count`);
//! - [`replay`]: a RealSense recording (and its truth sidecar) as the trial's scene source;
//! - [`detector`] (feature `detector`, on by default): the trained model (a
//!   `citrus_infer::Predictor`, optionally tiled) behind the robot's
//!   `citrus_robot::perception::FruitDetector`.
//!
//! The binaries: `deploy` (kinematics, hand-eye, simulate, aubo-sim, camera, run, count), `predict`
//! and `bench_predict` (the latter two need the `detector` feature).
//!
//! Errors are typed ([`scenes::FrameError`], [`replay::TruthError`], [`trial::TrialError`],
//! and the robot's `DetectError` from the detector); only the `deploy` binary uses `anyhow`,
//! to print them.

#![warn(missing_docs)]

pub mod count;
#[cfg(feature = "detector")]
pub mod detector;
pub mod replay;
pub mod scenes;
pub mod trial;

#[cfg(feature = "detector")]
pub use citrus_infer as infer;
