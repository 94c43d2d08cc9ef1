//! [`TrialError`]: why a simulated trial stopped. Each variant keeps its cause whole (the
//! robot's, the scene source's, the detector's error, as they print themselves).

use citrus_core::BoundsError;
use citrus_robot::arm::ArmError;
use citrus_robot::claw::ClawError;
use citrus_robot::perception::DetectError;

use crate::scenes::FrameError;

/// A trial that could not run to its end.
#[derive(Debug, thiserror::Error)]
pub enum TrialError {
    /// A fruit or scene count out of bounds.
    #[error(transparent)]
    Options(#[from] BoundsError),
    /// The simulated arm refused its settings or a move (a recovery move after a fault).
    #[error(transparent)]
    Arm(#[from] ArmError),
    /// The simulated claw refused its settings.
    #[error(transparent)]
    Claw(#[from] ClawError),
    /// The scene source gave no frame.
    #[error(transparent)]
    Frame(#[from] FrameError),
    /// A frame not of the camera's size.
    #[error("scene is {width}x{height} but the camera is {camera_width}x{camera_height}")]
    SceneSize {
        /// The frame's width, px.
        width: u32,
        /// The frame's height, px.
        height: u32,
        /// The camera's width, px.
        camera_width: u32,
        /// The camera's height, px.
        camera_height: u32,
    },
    /// The detector failed.
    #[error(transparent)]
    Detect(#[from] DetectError),
}
