//! The robot configuration (`configs/robot.toml`): camera, hand-eye mount, arm limits and
//! speeds, grasp, basket, claw, localization, pick order, and the simulated trial's error
//! model. Every section has defaults equal to the shipped file, so a file may hold only what
//! it changes. Config angles named `_deg` are degrees, `_rad` radians; lengths `_m` metres,
//! `_mm` millimetres.

use anyhow::{Context, Result, ensure};
use citrus_data::camera::Intrinsics;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use super::arm::{AuboI5, GraspConfig, JointLimits, Joints, pose_from_xyz_rpy};
use super::claw::ClawConfig;
use super::handeye::{HandEye, HandEyeMode};
use super::localization::{LocalizerConfig, load_intrinsics, validate_intrinsics};
use super::order::OrderStrategy;
use super::pick::PickConfig;
use super::trajectory::Profile;

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Intrinsics file (TOML or JSON, relative to the config file); overrides `intrinsics`.
    pub intrinsics_file: Option<PathBuf>,
    /// Inline intrinsics; the D435i 640x480 defaults when absent.
    pub intrinsics: Option<Intrinsics>,
}

impl Default for CameraConfig {
    fn default() -> Self {
        CameraConfig {
            intrinsics_file: None,
            intrinsics: Some(Intrinsics::D435I_640X480),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandEyeConfig {
    pub mode: HandEyeMode,
    /// Camera origin in the base frame (eye-to-hand) or the flange frame (eye-in-hand), m.
    pub translation_m: [f64; 3],
    /// Camera orientation as roll, pitch, yaw (R = Rz Ry Rx), degrees.
    pub rpy_deg: [f64; 3],
}

impl Default for HandEyeConfig {
    fn default() -> Self {
        // Eye-to-hand: the camera on a mast behind the arm base, 0.62 m up (its view centred
        // on the reach band of a horizontal grasp), optical axis
        // horizontal along base +X (towards the tree): camera X = base -Y, camera Y = base -Z.
        HandEyeConfig {
            mode: HandEyeMode::EyeToHand,
            translation_m: [-0.10, 0.0, 0.62],
            rpy_deg: [-90.0, 0.0, -90.0],
        }
    }
}

impl HandEyeConfig {
    pub fn transform(&self) -> Isometry3<f64> {
        let r = self.rpy_deg.map(f64::to_radians);
        pose_from_xyz_rpy(self.translation_m, r)
    }
    pub fn hand_eye(&self) -> HandEye {
        HandEye {
            mode: self.mode,
            transform: self.transform(),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ArmConfig {
    /// Fraction of the datasheet joint velocities used, (0, 1].
    pub velocity_scale: f64,
    /// Fraction of `max_acceleration_rad_s2` used, (0, 1].
    pub acceleration_scale: f64,
    /// Joint acceleration limits, rad/s^2 (not in the datasheet; a conservative guess).
    pub max_acceleration_rad_s2: Joints,
    /// Start configuration, rad.
    pub home_joints: Joints,
    /// Lowest allowed flange height above the base plane, m.
    pub min_flange_z_m: f64,
    pub profile: Profile,
    /// Allowed deviation of the approach from a straight line, m.
    pub approach_tolerance_m: f64,
}

impl Default for ArmConfig {
    fn default() -> Self {
        ArmConfig {
            velocity_scale: 0.5,
            acceleration_scale: 1.0,
            max_acceleration_rad_s2: JointLimits::AUBO_I5.max_acceleration,
            home_joints: [0.0, 0.0, FRAC_PI_2, 0.0, FRAC_PI_2, 0.0],
            min_flange_z_m: 0.10,
            profile: Profile::Trapezoidal,
            approach_tolerance_m: 0.003,
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct BasketConfig {
    /// Flange position over the basket, base frame, m.
    pub position_m: [f64; 3],
    /// Flange orientation over the basket (roll, pitch, yaw), degrees.
    pub rpy_deg: [f64; 3],
}

impl Default for BasketConfig {
    fn default() -> Self {
        // To the robot's right, claw pointing down.
        BasketConfig {
            position_m: [0.0, -0.45, 0.45],
            rpy_deg: [180.0, 0.0, 0.0],
        }
    }
}

/// The simulated trial's error model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimulationConfig {
    /// Per-move joint landing noise (standard deviation), rad.
    pub joint_noise_rad: f64,
    /// Standard deviation of the arm's fixed joint offsets (zero calibration), rad.
    pub joint_offset_rad: f64,
    /// Standard deviation of the hand-eye calibration error, per axis: degrees and mm.
    pub hand_eye_rot_error_deg: f64,
    pub hand_eye_trans_error_mm: f64,
    /// Ground-truth detector: miss rate for visible fruit, and for fruit whose visible
    /// fraction is below `occlusion_threshold`.
    pub miss_rate: f64,
    pub miss_rate_occluded: f64,
    pub occlusion_threshold: f64,
    /// Gaussian jitter on each box edge, px.
    pub box_jitter_px: f64,
    /// Fruit with a visible fraction below this is not labelled (not counted as a target).
    pub min_visible_fraction: f64,
    /// Lateral capture beyond the geometric clearance (flexible fingers funnel), mm.
    pub capture_margin_mm: f64,
    /// Axial capture: how far the fruit centre may sit beyond the grasp centre (towards the
    /// finger tips) and short of it (pushed into the palm, the branch gives way), mm.
    pub axial_tolerance_far_mm: f64,
    pub axial_tolerance_near_mm: f64,
    /// Chance that a well-centred grip still loses the fruit, and that the blade misses the
    /// stem (the fruit is then torn out of the fingers).
    pub slip_probability: f64,
    pub stem_cut_failure: f64,
    /// Extra slip chance at the edge of the capture zone (grows with the squared offset).
    pub off_centre_slip: f64,
    /// Synthetic orchard scenes: fruit centre distance from the camera (Z), mm, and fruit
    /// per scene (the rest of the scene is the renderer's default).
    pub scene_distance_mm: (f64, f64),
    pub scene_fruit_count: (usize, usize),
}

impl Default for SimulationConfig {
    fn default() -> Self {
        SimulationConfig {
            joint_noise_rad: 0.0005,
            joint_offset_rad: 0.0005,
            hand_eye_rot_error_deg: 0.3,
            hand_eye_trans_error_mm: 3.0,
            miss_rate: 0.03,
            miss_rate_occluded: 0.35,
            occlusion_threshold: 0.5,
            box_jitter_px: 1.5,
            min_visible_fraction: 0.3,
            capture_margin_mm: 5.0,
            axial_tolerance_far_mm: 22.0,
            axial_tolerance_near_mm: 30.0,
            slip_probability: 0.02,
            stem_cut_failure: 0.03,
            off_centre_slip: 0.25,
            // The robot is driven up to the tree so that most fruit is within reach.
            scene_distance_mm: (550.0, 1050.0),
            scene_fruit_count: (3, 10),
        }
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    pub camera: CameraConfig,
    pub hand_eye: HandEyeConfig,
    pub arm: ArmConfig,
    pub grasp: GraspConfig,
    pub basket: BasketConfig,
    pub claw: ClawConfig,
    pub localization: LocalizerConfig,
    pub order: OrderStrategy,
    pub simulation: SimulationConfig,
    /// Directory of the config file, for relative paths (not serialized).
    #[serde(skip)]
    pub base_dir: Option<PathBuf>,
}

/// The config with everything derived and checked.
#[derive(Debug, Clone)]
pub struct Robot {
    pub cfg: RobotConfig,
    pub intrinsics: Intrinsics,
    pub hand_eye: HandEye,
    pub kin: AuboI5,
    pub pick: PickConfig,
}

impl RobotConfig {
    /// Loads a TOML file.
    pub fn load(path: &Path) -> Result<RobotConfig> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("reading robot config {}", path.display()))?;
        let mut cfg: RobotConfig = toml::from_str(&text)
            .with_context(|| format!("parsing robot config {}", path.display()))?;
        cfg.base_dir = path.parent().map(Path::to_path_buf);
        Ok(cfg)
    }

    /// Validates and derives the kinematics, limits and basket joints.
    pub fn build(&self) -> Result<Robot> {
        let intrinsics = match (&self.camera.intrinsics_file, &self.camera.intrinsics) {
            (Some(f), _) => {
                let p = match &self.base_dir {
                    Some(d) if f.is_relative() => d.join(f),
                    _ => f.clone(),
                };
                load_intrinsics(&p)?
            }
            (None, Some(k)) => *k,
            (None, None) => Intrinsics::D435I_640X480,
        };
        validate_intrinsics(&intrinsics)?;
        let a = &self.arm;
        let mut base = JointLimits::AUBO_I5;
        base.max_acceleration = a.max_acceleration_rad_s2;
        ensure!(
            base.max_acceleration
                .iter()
                .all(|x| x.is_finite() && *x > 0.0),
            "arm.max_acceleration_rad_s2 must be positive"
        );
        let limits = base
            .scaled(a.velocity_scale, a.acceleration_scale)
            .map_err(anyhow::Error::msg)?;
        let kin = AuboI5::new(limits);
        limits
            .check_position(&a.home_joints)
            .context("arm.home_joints")?;
        ensure!(
            a.min_flange_z_m.is_finite(),
            "arm.min_flange_z_m must be finite"
        );
        ensure!(
            a.approach_tolerance_m > 0.0,
            "arm.approach_tolerance_m must be positive"
        );
        let g = &self.grasp;
        ensure!(
            [g.roll, g.pitch, g.standoff, g.tcp_offset]
                .iter()
                .all(|x| x.is_finite())
                && g.standoff >= 0.0
                && g.tcp_offset >= 0.0
                && g.fixed_yaw.is_none_or(f64::is_finite),
            "grasp parameters must be finite, standoff and tcp offset non-negative"
        );
        self.claw.validate().map_err(anyhow::Error::msg)?;
        let basket_pose = pose_from_xyz_rpy(
            self.basket.position_m,
            self.basket.rpy_deg.map(f64::to_radians),
        );
        ensure!(
            basket_pose.translation.z >= a.min_flange_z_m,
            "basket pose is below the floor limit"
        );
        let basket_joints = kin
            .ik(&basket_pose, &a.home_joints)
            .context("basket pose is not reachable")?;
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
            ensure!(
                (0.0..=1.0).contains(&p),
                "simulation.{name} must be in [0, 1], got {p}"
            );
        }
        for (name, v) in [
            ("joint_noise_rad", s.joint_noise_rad),
            ("joint_offset_rad", s.joint_offset_rad),
            ("hand_eye_rot_error_deg", s.hand_eye_rot_error_deg),
            ("hand_eye_trans_error_mm", s.hand_eye_trans_error_mm),
            ("scene_distance_mm.0", s.scene_distance_mm.0),
            ("box_jitter_px", s.box_jitter_px),
            ("capture_margin_mm", s.capture_margin_mm),
            ("axial_tolerance_far_mm", s.axial_tolerance_far_mm),
            ("axial_tolerance_near_mm", s.axial_tolerance_near_mm),
        ] {
            ensure!(
                v.is_finite() && v >= 0.0,
                "simulation.{name} must be non-negative, got {v}"
            );
        }
        ensure!(
            s.scene_distance_mm.0 > 0.0 && s.scene_distance_mm.0 <= s.scene_distance_mm.1,
            "simulation.scene_distance_mm must be an increasing positive range"
        );
        ensure!(
            s.scene_fruit_count.0 >= 1 && s.scene_fruit_count.0 <= s.scene_fruit_count.1,
            "simulation.scene_fruit_count must be an increasing range from at least 1"
        );
        let pick = PickConfig {
            grasp: *g,
            profile: a.profile,
            basket_joints,
            min_flange_z: a.min_flange_z_m,
            approach_tolerance: a.approach_tolerance_m,
            cut_rotation: self.claw.cut_rotation_rad,
        };
        Ok(Robot {
            cfg: self.clone(),
            intrinsics,
            hand_eye: self.hand_eye.hand_eye(),
            kin,
            pick,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shipped() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/robot.toml")
    }

    #[test]
    fn shipped_config_parses_and_equals_the_defaults() {
        let cfg = RobotConfig::load(&shipped()).unwrap();
        let robot = cfg.build().unwrap();
        let d = RobotConfig {
            base_dir: cfg.base_dir.clone(),
            ..RobotConfig::default()
        };
        assert_eq!(
            cfg, d,
            "configs/robot.toml and RobotConfig::default() disagree"
        );
        assert_eq!(robot.intrinsics, Intrinsics::D435I_640X480);
        // The basket joints put the flange on the basket pose.
        let p = robot.kin.fk(&robot.pick.basket_joints).translation.vector;
        assert!((p - nalgebra::Vector3::from(cfg.basket.position_m)).norm() < 1e-9);
        // Camera looks along base +X, image right is base -Y, image down is base -Z.
        let t = robot.hand_eye.transform;
        let z = t.rotation * nalgebra::Vector3::z();
        let x = t.rotation * nalgebra::Vector3::x();
        let y = t.rotation * nalgebra::Vector3::y();
        assert!((z - nalgebra::Vector3::x()).norm() < 1e-12);
        assert!((x + nalgebra::Vector3::y()).norm() < 1e-12);
        assert!((y + nalgebra::Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn partial_files_and_bad_values() {
        let cfg: RobotConfig = toml::from_str("[arm]\nvelocity_scale = 0.3\n").unwrap();
        assert_eq!(cfg.arm.velocity_scale, 0.3);
        assert_eq!(cfg.claw, ClawConfig::default());
        let robot = cfg.build().unwrap();
        assert!((robot.kin.limits.max_velocity[0] - 3.14 * 0.3).abs() < 1e-12);
        assert!(toml::from_str::<RobotConfig>("[arm]\nvelocity_scal = 0.3\n").is_err());
        let bad: RobotConfig = toml::from_str("[arm]\nvelocity_scale = 1.5\n").unwrap();
        assert!(bad.build().is_err());
        let bad: RobotConfig = toml::from_str("[basket]\nposition_m = [2.0, 0.0, 0.5]\n").unwrap();
        assert!(bad.build().unwrap_err().to_string().contains("basket"));
        let bad: RobotConfig = toml::from_str("[simulation]\nmiss_rate = 1.5\n").unwrap();
        assert!(bad.build().is_err());
        let bad: RobotConfig =
            toml::from_str("[camera]\nintrinsics_file = \"/nonexistent/k.toml\"\n").unwrap();
        assert!(bad.build().is_err());
    }
}
