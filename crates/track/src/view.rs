//! [`View`]: the camera of one frame, where the caller knows it (a sequence's poses, the
//! arm's forward kinematics and hand-eye). With it the tracker moves each track's box to
//! where the track's 3D position projects in this frame before associating, so a fruit
//! that moves further than its own size between frames (a camera walking the row at a few
//! frames per second) still overlaps its prediction: camera-motion compensation from the
//! geometry, not from the image.

use citrus_core::camera::Intrinsics;

/// A pinhole camera in the world: `p_world = R p_cam + t`, camera axes x right, y down,
/// z forward (the sequence poses' convention), metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct View {
    /// `R`, row-major: its columns are the camera's axes in the world.
    pub rotation: [[f64; 3]; 3],
    /// `t`: the camera's centre in the world, metres.
    pub translation: [f64; 3],
    /// Its intrinsics (pixels).
    pub intrinsics: Intrinsics,
}

impl View {
    /// World point `p` (metres) to pixel (u, v); `None` behind the camera or not finite.
    pub fn project(&self, p: [f64; 3]) -> Option<[f64; 2]> {
        let (r, t) = (self.rotation, self.translation);
        let d = [p[0] - t[0], p[1] - t[1], p[2] - t[2]];
        // p_cam = R^T (p - t).
        let cam: [f64; 3] =
            std::array::from_fn(|j| r[0][j] * d[0] + r[1][j] * d[1] + r[2][j] * d[2]);
        // The intrinsics take millimetres or metres alike: a projection is scale-free.
        let uv = self.intrinsics.project(cam)?;
        uv.iter().all(|v| v.is_finite()).then_some(uv)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn projects_through_the_pose() {
        let k = Intrinsics {
            width: 100,
            height: 80,
            fx: 50.0,
            fy: 50.0,
            cx: 50.0,
            cy: 40.0,
            depth_scale: 0.001,
        };
        // Camera at x = 1 looking along world +z, axes the world's.
        let v = View {
            rotation: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
            translation: [1.0, 0.0, 0.0],
            intrinsics: k,
        };
        assert_eq!(v.project([1.0, 0.0, 2.0]), Some([50.0, 40.0]));
        assert_eq!(v.project([1.2, -0.4, 2.0]), Some([55.0, 30.0]));
        assert_eq!(v.project([1.0, 0.0, -2.0]), None);
        assert_eq!(v.project([f64::NAN, 0.0, 2.0]), None);
        // Turned half round about y: world -z is the camera's forward.
        let back = View {
            rotation: [[-1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, -1.0]],
            ..v
        };
        assert_eq!(back.project([0.8, 0.0, -2.0]), Some([55.0, 40.0]));
    }
}
