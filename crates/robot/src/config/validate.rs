//! The one validation pass over a robot config: every float finite and in a sane range,
//! every size-like value bounded, every pair in order. Run by [`RobotConfig::load`] and
//! [`RobotConfig::build`], so nothing downstream (the renderer, the depth window, the claw's
//! close loop) sees a value that could panic, run away or allocate without bound. Errors
//! name the config key as it is written in the file (`simulation.scene_distance_mm[1]`),
//! the value and the range.

use citrus_core::BoundsError;
use citrus_core::bounds::{float_in, in_range, rule};
use std::f64::consts::PI;

use super::RobotConfig;
use crate::joints::JointLimits;
use crate::localization::{MAX_DEPTH_MM, validate_intrinsics};

/// Most fruit per synthetic scene (the orchard renders 3-10 by default; each fruit brings
/// its leaves, so the render cost grows with the count).
pub const MAX_SCENE_FRUIT: usize = 200;

/// Nearest and farthest fruit distance of a synthetic scene, mm.
pub const SCENE_DISTANCE_MM: (f64, f64) = (100.0, 10_000.0);

/// `v` finite and in `(0, hi]`.
fn positive(name: &str, v: f64, hi: f64) -> Result<(), BoundsError> {
    float_in(name, v, 0.0, hi)?;
    rule(name, v > 0.0, format!("must be above 0, got {v}"))
}

/// Each element finite and in `lo..=hi`, named `name[i]`.
fn each_in(name: &str, v: &[f64], lo: f64, hi: f64) -> Result<(), BoundsError> {
    for (i, x) in v.iter().enumerate() {
        float_in(&format!("{name}[{i}]"), *x, lo, hi)?;
    }
    Ok(())
}

/// A `[lo, hi]` pair: both in range and `lo <= hi`.
fn ordered_pair<T: PartialOrd + std::fmt::Display + Copy>(
    name: &str,
    (a, b): (T, T),
    check: impl Fn(&str, T) -> Result<(), BoundsError>,
) -> Result<(), BoundsError> {
    check(&format!("{name}[0]"), a)?;
    check(&format!("{name}[1]"), b)?;
    rule(
        name,
        a <= b,
        format!("[{a}, {b}] must be an increasing range"),
    )
}

impl RobotConfig {
    /// Checks every field against its bounds; see the module docs.
    pub fn validate(&self) -> Result<(), BoundsError> {
        if self.camera.intrinsics_file.is_none()
            && let Some(k) = &self.camera.intrinsics
        {
            validate_intrinsics(k, "camera.intrinsics.")?;
        }

        let h = &self.hand_eye;
        each_in("hand_eye.translation_m", &h.translation_m, -10.0, 10.0)?;
        each_in("hand_eye.rpy_deg", &h.rpy_deg, -360.0, 360.0)?;

        let a = &self.arm;
        positive("arm.velocity_scale", a.velocity_scale, 1.0)?;
        positive("arm.acceleration_scale", a.acceleration_scale, 1.0)?;
        for (i, x) in a.max_acceleration_rad_s2.iter().enumerate() {
            positive(&format!("arm.max_acceleration_rad_s2[{i}]"), *x, 1000.0)?;
        }
        let l = JointLimits::AUBO_I5;
        for (i, q) in a.home_joints.iter().enumerate() {
            float_in(&format!("arm.home_joints[{i}]"), *q, l.min[i], l.max[i])?;
        }
        float_in("arm.min_flange_z_m", a.min_flange_z_m, -2.0, 2.0)?;
        positive("arm.approach_tolerance_m", a.approach_tolerance_m, 0.1)?;

        let g = &self.grasp;
        float_in("grasp.roll_rad", g.roll, -2.0 * PI, 2.0 * PI)?;
        float_in("grasp.pitch_rad", g.pitch, -2.0 * PI, 2.0 * PI)?;
        if let Some(y) = g.fixed_yaw {
            float_in("grasp.fixed_yaw_rad", y, -2.0 * PI, 2.0 * PI)?;
        }
        float_in("grasp.standoff_m", g.standoff, 0.0, 1.0)?;
        float_in("grasp.tcp_offset_m", g.tcp_offset, 0.0, 1.0)?;

        let b = &self.basket;
        each_in("basket.position_m", &b.position_m, -2.0, 2.0)?;
        each_in("basket.rpy_deg", &b.rpy_deg, -360.0, 360.0)?;

        self.claw.check()?;
        self.localization.validate()?;

        let s = &self.simulation;
        for (name, p) in [
            ("miss_rate", s.miss_rate),
            ("miss_rate_occluded", s.miss_rate_occluded),
            ("occlusion_threshold", s.occlusion_threshold),
            ("min_visible_fraction", s.min_visible_fraction),
            ("slip_probability", s.slip_probability),
            ("stem_cut_failure", s.stem_cut_failure),
            ("off_centre_slip", s.off_centre_slip),
        ] {
            float_in(&format!("simulation.{name}"), p, 0.0, 1.0)?;
        }
        for (name, v, hi) in [
            ("joint_noise_rad", s.joint_noise_rad, 0.1),
            ("joint_offset_rad", s.joint_offset_rad, 0.1),
            ("hand_eye_rot_error_deg", s.hand_eye_rot_error_deg, 10.0),
            ("hand_eye_trans_error_mm", s.hand_eye_trans_error_mm, 100.0),
            ("box_jitter_px", s.box_jitter_px, 100.0),
            ("capture_margin_mm", s.capture_margin_mm, 100.0),
            ("axial_tolerance_far_mm", s.axial_tolerance_far_mm, 500.0),
            ("axial_tolerance_near_mm", s.axial_tolerance_near_mm, 500.0),
        ] {
            float_in(&format!("simulation.{name}"), v, 0.0, hi)?;
        }
        let (dlo, dhi) = SCENE_DISTANCE_MM;
        ordered_pair(
            "simulation.scene_distance_mm",
            s.scene_distance_mm,
            |n, v| float_in(n, v, dlo, dhi.min(MAX_DEPTH_MM)).map(drop),
        )?;
        ordered_pair(
            "simulation.scene_fruit_count",
            s.scene_fruit_count,
            |n, v| in_range(n, v, 1, MAX_SCENE_FRUIT).map(drop),
        )?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn err(toml_text: &str) -> String {
        let cfg: RobotConfig = toml::from_str(toml_text).unwrap();
        cfg.validate().unwrap_err().to_string()
    }

    #[test]
    fn defaults_pass() {
        RobotConfig::default().validate().unwrap();
    }

    #[test]
    fn messages_name_the_key_value_and_range() {
        assert_eq!(
            err("[simulation]\nscene_distance_mm = [550.0, inf]\n"),
            "simulation.scene_distance_mm[1] = inf is not a finite number"
        );
        assert_eq!(
            err("[simulation]\nscene_fruit_count = [100000, 100000]\n"),
            "simulation.scene_fruit_count[0] = 100000 is outside 1..=200"
        );
        assert_eq!(
            err("[simulation]\nscene_fruit_count = [8, 4]\n"),
            "simulation.scene_fruit_count: [8, 4] must be an increasing range"
        );
        assert_eq!(
            err("[localization]\nwindow_half = 100000000\n"),
            "localization.window_half = 100000000 is outside 0..=64"
        );
        assert_eq!(
            err("[localization]\nmin_depth_mm = 900.0\nmax_depth_mm = 800.0\n"),
            "localization.min_depth_mm: must be below localization.max_depth_mm (900 >= 800)"
        );
        assert_eq!(
            err("[hand_eye]\nrpy_deg = [nan, 0.0, 0.0]\n"),
            "hand_eye.rpy_deg[0] = NaN is not a finite number"
        );
        assert_eq!(
            err(
                "[camera.intrinsics]\nwidth = 640\nheight = 480\nfx = 600.0\nfy = 600.0\ncx = 5000.0\ncy = 240.0\n"
            ),
            "camera.intrinsics.cx = 5000 is outside 0..=640"
        );
        assert_eq!(
            err("[arm]\nvelocity_scale = 0.0\n"),
            "arm.velocity_scale: must be above 0, got 0"
        );
        assert_eq!(
            err("[claw]\nclose_increment_mm = -1.0\n"),
            "claw.close_increment_mm = -1 is outside 0..=100"
        );
        assert_eq!(
            err("[simulation]\nmiss_rate = 1.5\n"),
            "simulation.miss_rate = 1.5 is outside 0..=1"
        );
    }
}
