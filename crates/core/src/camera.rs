//! The camera types shared by the synthetic orchard (which renders through them) and the
//! robot (which deprojects through them and scores against the truth), so both agree on one
//! convention:
//! pixel (u, v) with u to the right and v down, camera frame X right, Y down, Z forward,
//! lengths in millimetres unless a name says otherwise.

use serde::{Deserialize, Serialize};

/// Pinhole intrinsics of a colour camera (no distortion: the D435i colour stream is
/// rectified), plus the depth scale of the aligned depth stream.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Intrinsics {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length in x, pixels.
    pub fx: f64,
    /// Focal length in y, pixels.
    pub fy: f64,
    /// Principal point x, pixels.
    pub cx: f64,
    /// Principal point y, pixels.
    pub cy: f64,
    /// Metres per depth unit (0.001: depth maps hold millimetres as u16).
    #[serde(default = "default_depth_scale")]
    pub depth_scale: f64,
}

fn default_depth_scale() -> f64 {
    0.001
}

impl Intrinsics {
    /// Intel RealSense D435i colour stream at 640x480 (the picking-robot paper's camera).
    pub const D435I_640X480: Intrinsics = Intrinsics {
        width: 640,
        height: 480,
        fx: 613.2,
        fy: 612.9,
        cx: 325.8,
        cy: 242.8,
        depth_scale: 0.001,
    };

    /// Camera-frame point (X, Y, Z) to pixel (u, v). `None` behind the camera.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let [x, y, z] = p;
        if z <= 0.0 {
            return None;
        }
        Some([self.fx * x / z + self.cx, self.fy * y / z + self.cy])
    }

    /// Pixel (u, v) at depth Z to the camera-frame point: x = (u - cx) / fx * Z,
    /// y = (v - cy) / fy * Z.
    pub fn deproject(&self, uv: [f64; 2], z: f64) -> [f64; 3] {
        let [u, v] = uv;
        [(u - self.cx) / self.fx * z, (v - self.cy) / self.fy * z, z]
    }
}

/// Truth of one fruit seen by a camera (the renderer's, or a recording's sidecar).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FruitTruth {
    /// Camera-frame centre, mm.
    pub center_mm: [f64; 3],
    /// Radius, mm.
    pub radius_mm: f64,
    /// Visible pixels over the pixels the sphere would cover unoccluded (with the part
    /// outside the image counted as hidden).
    pub visible_fraction: f64,
    /// Box of the visible pixels `[x1, y1, x2, y2]` (pixel edges), `None` if none visible.
    pub bbox: Option<[f32; 4]>,
    /// True when the fruit is visible enough to be labelled (`min_visible`, `min_box_px`).
    pub labelled: bool,
}

impl Default for Intrinsics {
    fn default() -> Self {
        Self::D435I_640X480
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn project_deproject_round_trip() {
        let k = Intrinsics::D435I_640X480;
        let p = [120.0, -45.0, 850.0];
        let uv = k.project(p).unwrap();
        let q = k.deproject(uv, p[2]);
        for i in 0..3 {
            assert!((p[i] - q[i]).abs() < 1e-9, "{p:?} vs {q:?}");
        }
        // The optical axis lands on the principal point.
        assert_eq!(k.project([0.0, 0.0, 1.0]).unwrap(), [k.cx, k.cy]);
        assert!(k.project([0.0, 0.0, -1.0]).is_none());
    }
}
