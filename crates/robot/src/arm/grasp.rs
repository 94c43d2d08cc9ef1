//! Grasp planning: the flange poses that put the claw's grasp centre on a fruit.

use nalgebra::{Isometry3, Translation3, Vector3};
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;

use super::hardware::ArmError;
use super::kinematics::rotation_from_rpy;

/// How the claw meets a fruit (the paper's grasp): roll and pitch fixed, yaw from the grasp
/// angle, the approach horizontal along the flange Z axis.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspConfig {
    /// Fixed roll, rad.
    #[serde(rename = "roll_rad")]
    pub roll: f64,
    /// Fixed pitch, rad; pi/2 makes the flange Z axis (the approach) horizontal.
    #[serde(rename = "pitch_rad")]
    pub pitch: f64,
    /// `None`: the grasp angle is the fruit's azimuth from the base (approach radially
    /// outward from the robot); `Some(yaw)`: a fixed approach yaw, rad.
    #[serde(default, rename = "fixed_yaw_rad")]
    pub fixed_yaw: Option<f64>,
    /// Distance of the pre-grasp pose in front of the grasp pose along the approach, m.
    #[serde(rename = "standoff_m")]
    pub standoff: f64,
    /// Flange to the claw's grasp centre along flange Z, m.
    #[serde(rename = "tcp_offset_m")]
    pub tcp_offset: f64,
}

impl Default for GraspConfig {
    fn default() -> Self {
        GraspConfig {
            roll: 0.0,
            pitch: FRAC_PI_2,
            fixed_yaw: None,
            standoff: 0.10,
            tcp_offset: 0.16,
        }
    }
}

/// Flange poses that put the claw's grasp centre on a fruit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GraspPoses {
    /// Grasp angle used (yaw), rad.
    pub yaw: f64,
    /// Flange pose `standoff` before the grasp, base frame.
    pub pre_grasp: Isometry3<f64>,
    /// Flange pose with the grasp centre at the fruit centre, base frame.
    pub grasp: Isometry3<f64>,
}

impl GraspConfig {
    /// Grasp and pre-grasp flange poses for a fruit centre in the base frame (m).
    pub fn poses(&self, fruit_base: &Vector3<f64>) -> Result<GraspPoses, ArmError> {
        if !fruit_base.iter().all(|x| x.is_finite()) {
            return Err(ArmError::NotFinite("fruit position"));
        }
        let yaw = match self.fixed_yaw {
            Some(y) => y,
            None => {
                if fruit_base.x.hypot(fruit_base.y) < 1e-6 {
                    return Err(ArmError::Unreachable("fruit on the base axis".into()));
                }
                fruit_base.y.atan2(fruit_base.x)
            }
        };
        let rot = rotation_from_rpy(self.roll, self.pitch, yaw);
        let approach = rot * Vector3::z();
        let grasp_p = fruit_base - self.tcp_offset * approach;
        let pre_p = grasp_p - self.standoff * approach;
        Ok(GraspPoses {
            yaw,
            pre_grasp: Isometry3::from_parts(Translation3::from(pre_p), rot),
            grasp: Isometry3::from_parts(Translation3::from(grasp_p), rot),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::kinematics::AuboI5;

    #[test]
    fn grasp_pose_is_horizontal_and_offset_along_approach() {
        let g = GraspConfig::default();
        let fruit = Vector3::new(0.5, 0.2, 0.8);
        let p = g.poses(&fruit).unwrap();
        let yaw = 0.2f64.atan2(0.5);
        assert!((p.yaw - yaw).abs() < 1e-12);
        let approach = p.grasp.rotation * Vector3::z();
        assert!(
            approach.z.abs() < 1e-12,
            "approach not horizontal: {approach}"
        );
        assert!((approach - Vector3::new(yaw.cos(), yaw.sin(), 0.0)).norm() < 1e-12);
        assert!((p.grasp.translation.vector + g.tcp_offset * approach - fruit).norm() < 1e-12);
        assert!(
            (p.pre_grasp.translation.vector + (g.tcp_offset + g.standoff) * approach - fruit)
                .norm()
                < 1e-12
        );
        // A fruit in front of the robot at mid height is reachable with this grasp.
        let arm = AuboI5::default();
        assert!(arm.ik(&p.grasp, &[0.0; 6]).is_ok());
        assert!(arm.ik(&p.pre_grasp, &[0.0; 6]).is_ok());
    }
}
