//! Scene source for `deploy simulate`: the synthetic orchard of `citrus_data`, converted to
//! the trial's `Frame` (camera frame in mm, depth in the camera's depth units).

use anyhow::Result;

use super::config::Robot;
use super::trial::Frame;

/// A scene renderer: `(scene index, scene seed) -> Frame`.
pub type Renderer = Box<dyn FnMut(usize, u64) -> Result<Frame>>;

/// The synthetic orchard renderer for this robot's camera.
pub fn renderer(_robot: &Robot) -> Result<Renderer> {
    anyhow::bail!(
        "the synthetic orchard renderer (citrus_data::synth) is not in citrus-data yet; `simulate` needs it"
    )
}
