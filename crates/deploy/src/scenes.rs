//! Scene source for `deploy simulate`: the synthetic orchard of `citrus_data::synth`,
//! rendered through the robot's camera and converted to the trial's `Frame` (camera frame in
//! mm, depth in mm).

use citrus_data::synth::{Scene, SceneConfig, render_scene};
use std::path::PathBuf;

use citrus_robot::config::Robot;
use citrus_robot::localization::{DepthImage, LocalizationError};
use citrus_robot::perception::Frame;
use citrus_robot::realsense::CameraError;

/// Why a scene source gave no frame: a rendered scene that does not fit the camera, or a
/// recording's frame that cannot be read or paired (see [`crate::replay`]).
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The camera's depth units are not the renderer's millimetres.
    #[error("the orchard renders depth in mm but the camera's depth scale is {scale}")]
    DepthScale {
        /// The camera's depth scale, m per unit.
        scale: f64,
    },
    /// A depth map whose size does not match its values.
    #[error(transparent)]
    Depth(#[from] LocalizationError),
    /// A frame index past the recording's frame pairs.
    #[error("recording {} has {pairs} frames, frame {pair} asked for", path.display())]
    NoSuchFrame {
        /// The recording.
        path: PathBuf,
        /// Its colour/depth frame pairs.
        pairs: usize,
        /// The index asked for.
        pair: usize,
    },
    /// The recording's frame could not be read or decoded.
    #[error(transparent)]
    Camera(#[from] CameraError),
    /// The truth sidecar has no entry for this colour frame.
    #[error("truth has no entry for colour frame {frame}")]
    NoTruth {
        /// The colour frame.
        frame: usize,
    },
    /// The colour image and the aligned depth map differ in size.
    #[error("colour and aligned depth sizes differ")]
    SizeMismatch {
        /// RGB bytes of the colour image.
        rgb_bytes: usize,
        /// Pixels of the aligned depth map.
        depth_pixels: usize,
    },
}

/// A scene renderer: `(scene index, scene seed) -> Frame`.
pub type Renderer = Box<dyn FnMut(usize, u64) -> Result<Frame, FrameError>>;

/// The orchard's scene settings for this robot: its camera, the trial's fruit distances and
/// counts, the renderer's defaults for everything else.
pub fn scene_config(robot: &Robot) -> SceneConfig {
    let s = &robot.cfg.simulation;
    SceneConfig {
        intrinsics: robot.intrinsics,
        distance_mm: s.scene_distance_mm,
        fruit_count: s.scene_fruit_count,
        ..SceneConfig::default()
    }
}

/// Converts a rendered scene. The renderer writes millimetres; the camera's depth scale
/// must agree.
pub fn frame_from_scene(scene: Scene) -> Result<Frame, FrameError> {
    // Not `>=`: a NaN scale is refused too.
    if !((scene.intrinsics.depth_scale - 0.001).abs() < 1e-12) {
        return Err(FrameError::DepthScale {
            scale: scene.intrinsics.depth_scale,
        });
    }
    let (w, h) = (scene.depth.width(), scene.depth.height());
    Ok(Frame {
        width: w,
        height: h,
        rgb: scene.rgb.into_raw(),
        depth: DepthImage::new(w, h, scene.depth.into_raw())?,
        truth: scene.fruits,
    })
}

/// The synthetic orchard renderer for this robot's camera.
pub fn renderer(robot: &Robot) -> Result<Renderer, FrameError> {
    let cfg = scene_config(robot);
    Ok(Box::new(move |_, seed| {
        frame_from_scene(render_scene(&cfg, seed))
    }))
}

#[cfg(test)]
mod tests {
    use super::*;
    use citrus_robot::config::RobotConfig;
    use citrus_robot::localization::localize;

    #[test]
    fn orchard_scenes_convert_and_localize_against_their_truth() {
        let robot = RobotConfig::default().build().unwrap();
        let mut render = renderer(&robot).unwrap();
        let mut errs = Vec::new();
        for seed in 0..4 {
            let f = render(seed as usize, seed).unwrap();
            assert_eq!((f.width, f.height), (640, 480));
            assert_eq!(f.rgb.len(), 640 * 480 * 3);
            for (i, t) in f.truth.iter().enumerate() {
                if t.visible_fraction <= 0.9 {
                    continue;
                }
                let b = f.true_box(i).unwrap();
                if let Ok(l) = localize(b, &f.depth, &robot.intrinsics, &robot.cfg.localization) {
                    errs.push((l.centre_mm[2] - t.center_mm[2]).abs() / t.center_mm[2]);
                }
            }
        }
        assert!(!errs.is_empty());
        let mean = errs.iter().sum::<f64>() / errs.len() as f64;
        // Unoccluded fruit: depth error a few percent at most.
        assert!(
            mean < 0.03,
            "mean relative Z error {mean} over {}",
            errs.len()
        );
    }
}
