//! The robot configuration (`configs/robot.toml`): camera, hand-eye mount, arm limits and
//! speeds, grasp, basket, claw, localization, pick order, and the simulated trial's error
//! model. Every section has defaults equal to the shipped file, so a file may hold only what
//! it changes. Config angles named `_deg` are degrees, `_rad` radians; lengths `_m` metres,
//! `_mm` millimetres.

use citrus_core::BoundsError;
use citrus_core::camera::Intrinsics;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use std::f64::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

use super::arm::{ArmError, AuboI5, GraspConfig, pose_from_xyz_rpy};
use super::claw::ClawConfig;
use super::handeye::{HandEye, HandEyeMode};
use super::joints::{JointLimits, Joints};
use super::localization::{LocalizerConfig, parse_intrinsics, validate_intrinsics};
use super::order::OrderStrategy;
use super::pick::PickConfig;
use super::trajectory::Profile;

mod validate;

/// `[camera]`: the RGB-D camera's intrinsics.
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

/// `[hand_eye]`: where the camera is mounted.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HandEyeConfig {
    /// Camera fixed (eye-to-hand) or on the flange (eye-in-hand).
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
    /// The mount as a transform (T_base_cam or T_flange_cam), metres.
    pub fn transform(&self) -> Isometry3<f64> {
        let r = self.rpy_deg.map(f64::to_radians);
        pose_from_xyz_rpy(self.translation_m, r)
    }
    /// The mount as the robot uses it.
    pub fn hand_eye(&self) -> HandEye {
        HandEye {
            mode: self.mode,
            transform: self.transform(),
        }
    }
}

/// `[arm]`: speeds, start pose and safety limits of the Aubo i5.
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
    /// Time law of every move.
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

/// `[basket]`: where the claw drops the fruit.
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
    /// Standard deviation of the hand-eye translation error, per axis, mm.
    pub hand_eye_trans_error_mm: f64,
    /// Ground-truth detector: miss rate for visible fruit, and for fruit whose visible
    /// fraction is below `occlusion_threshold`.
    pub miss_rate: f64,
    /// Miss rate for occluded fruit.
    pub miss_rate_occluded: f64,
    /// Visible fraction below which a fruit counts as occluded.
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
    /// Axial capture short of the grasp centre, mm.
    pub axial_tolerance_near_mm: f64,
    /// Chance that a well-centred grip still loses the fruit, and that the blade misses the
    /// stem (the fruit is then torn out of the fingers).
    pub slip_probability: f64,
    /// Chance that the blade misses the stem.
    pub stem_cut_failure: f64,
    /// Extra slip chance at the edge of the capture zone (grows with the squared offset).
    pub off_centre_slip: f64,
    /// Synthetic orchard scenes: fruit centre distance from the camera (Z), mm, and fruit
    /// per scene (the rest of the scene is the renderer's default).
    pub scene_distance_mm: (f64, f64),
    /// Fruit per scene, `[lo, hi]`.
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

/// The whole robot config file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct RobotConfig {
    /// `[camera]`.
    pub camera: CameraConfig,
    /// `[hand_eye]`.
    pub hand_eye: HandEyeConfig,
    /// `[arm]`.
    pub arm: ArmConfig,
    /// `[grasp]`.
    pub grasp: GraspConfig,
    /// `[basket]`.
    pub basket: BasketConfig,
    /// `[claw]`.
    pub claw: ClawConfig,
    /// `[localization]`.
    pub localization: LocalizerConfig,
    /// `order`: the pick order strategy.
    pub order: OrderStrategy,
    /// `[simulation]`: the simulated trial's error model.
    pub simulation: SimulationConfig,
    /// The file this config was loaded from (relative paths are relative to its folder;
    /// errors name it). Not part of the file.
    #[serde(skip)]
    pub file: Option<PathBuf>,
}

/// The config with everything derived and checked.
#[derive(Debug, Clone)]
pub struct Robot {
    /// The validated config.
    pub cfg: RobotConfig,
    /// The camera's intrinsics (from the file or inline).
    pub intrinsics: Intrinsics,
    /// The camera mount.
    pub hand_eye: HandEye,
    /// The arm with the configured limits.
    pub kin: AuboI5,
    /// What every pick needs.
    pub pick: PickConfig,
}

/// A robot config that cannot be read, parsed or used. Everything but [`ConfigError::Read`]
/// is the config's fault (a CLI reports it as a usage error).
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    /// The file cannot be read.
    #[error("cannot read robot config {}: {source}", path.display())]
    Read {
        /// The config file.
        path: PathBuf,
        /// The I/O error.
        source: std::io::Error,
    },
    /// Not a file that can be read as a config: a FIFO, a folder, too large, not UTF-8.
    #[error("robot config: {0}")]
    File(#[from] citrus_core::fs::FsError),
    /// The file is not a robot config (TOML syntax, unknown key, wrong type).
    #[error("cannot parse robot config {}: {source}", path.display())]
    Parse {
        /// The config file.
        path: PathBuf,
        /// The TOML error (it names the key and the line).
        source: toml::de::Error,
    },
    /// The camera's intrinsics file cannot be read or parsed (`camera.intrinsics_file`).
    #[error("camera.intrinsics_file {}: {message}", path.display())]
    Intrinsics {
        /// The intrinsics file.
        path: PathBuf,
        /// What went wrong.
        message: String,
        /// Whether it is the file's content (true) or reading it (false).
        content: bool,
    },
    /// A value outside its bounds (the error names the field, value and range).
    #[error("{}{source}", in_file(file))]
    Invalid {
        /// The config file, when the config came from one.
        file: Option<PathBuf>,
        /// The field, value and range.
        source: BoundsError,
    },
    /// Values in range that the arm cannot use (home joints, basket pose).
    #[error("{}{field}: {source}", in_file(file))]
    Unusable {
        /// The config file, when the config came from one.
        file: Option<PathBuf>,
        /// The config fields at fault.
        field: &'static str,
        /// Why the arm refuses them.
        source: ArmError,
    },
}

fn in_file(file: &Option<PathBuf>) -> String {
    file.as_ref()
        .map(|f| format!("robot config {}: ", f.display()))
        .unwrap_or_default()
}

impl ConfigError {
    /// True when the config (not the file system) is at fault.
    pub fn is_config_fault(&self) -> bool {
        match self {
            ConfigError::Read { .. } | ConfigError::File(_) => false,
            ConfigError::Intrinsics { content, .. } => *content,
            _ => true,
        }
    }
}

impl RobotConfig {
    /// Loads and validates a TOML file (see [`RobotConfig::validate`]).
    pub fn load(path: &Path) -> Result<RobotConfig, ConfigError> {
        // The core's input guard: a FIFO or a huge file is refused before it is read.
        let text = citrus_core::fs::read_input_string(path, citrus_core::fs::MAX_CONFIG_BYTES)
            .map_err(|e| {
                e.or_io(|source| ConfigError::Read {
                    path: path.to_path_buf(),
                    source,
                })
            })?;
        let mut cfg: RobotConfig = toml::from_str(&text).map_err(|source| ConfigError::Parse {
            path: path.to_path_buf(),
            source,
        })?;
        cfg.file = Some(path.to_path_buf());
        cfg.validate().map_err(|source| cfg.invalid(source))?;
        Ok(cfg)
    }

    fn invalid(&self, source: BoundsError) -> ConfigError {
        ConfigError::Invalid {
            file: self.file.clone(),
            source,
        }
    }

    /// The intrinsics: the file's (relative to the config file), else the inline ones,
    /// else the D435i's.
    fn intrinsics(&self) -> Result<Intrinsics, ConfigError> {
        let Some(f) = &self.camera.intrinsics_file else {
            return Ok(self.camera.intrinsics.unwrap_or(Intrinsics::D435I_640X480));
        };
        let p = match self.file.as_deref().and_then(Path::parent) {
            Some(d) if f.is_relative() => d.join(f),
            _ => f.clone(),
        };
        let err = |message: String, content: bool| ConfigError::Intrinsics {
            path: p.clone(),
            message,
            content,
        };
        let text = citrus_core::fs::read_input_string(&p, citrus_core::fs::MAX_CONFIG_BYTES)
            .map_err(|e| match e {
                citrus_core::fs::FsError::Io { source, .. } => err(source.to_string(), false),
                other => err(other.to_string(), false),
            })?;
        let k = parse_intrinsics(&p, &text).map_err(|e| err(e, true))?;
        validate_intrinsics(&k, "").map_err(|e| err(e.to_string(), true))?;
        Ok(k)
    }

    /// Validates, then derives the intrinsics, the kinematics and limits, and the basket
    /// joints.
    pub fn build(&self) -> Result<Robot, ConfigError> {
        self.validate().map_err(|e| self.invalid(e))?;
        let intrinsics = self.intrinsics()?;
        let a = &self.arm;
        let unusable = |field, source| ConfigError::Unusable {
            file: self.file.clone(),
            field,
            source,
        };
        let mut base = JointLimits::AUBO_I5;
        base.max_acceleration = a.max_acceleration_rad_s2;
        let limits = base
            .scaled(a.velocity_scale, a.acceleration_scale)
            .map_err(|e| unusable("arm.velocity_scale, arm.acceleration_scale", e.into()))?;
        let kin = AuboI5::new(limits);
        limits
            .check_position(&a.home_joints)
            .map_err(|e| unusable("arm.home_joints", e.into()))?;
        let basket_pose = pose_from_xyz_rpy(
            self.basket.position_m,
            self.basket.rpy_deg.map(f64::to_radians),
        );
        if basket_pose.translation.z < a.min_flange_z_m {
            return Err(self.invalid(BoundsError::Rule {
                name: "basket.position_m".into(),
                rule: format!(
                    "the basket pose is below the floor limit arm.min_flange_z_m = {}",
                    a.min_flange_z_m
                ),
            }));
        }
        let basket_joints = kin
            .ik(&basket_pose, &a.home_joints)
            .map_err(|e| unusable("basket pose (basket.position_m, basket.rpy_deg)", e))?;
        let pick = PickConfig {
            grasp: self.grasp,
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
            file: cfg.file.clone(),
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
    #[allow(clippy::approx_constant)] // 3.14 rad/s is the AUBO i5's joint speed limit, not pi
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
