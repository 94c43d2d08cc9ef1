//! The `deploy` command line: each subcommand's flags as a clap `Args` struct, and the
//! `--arm` / `--claw` values as types parsed by clap's value parsers.

use std::path::PathBuf;

use clap::{Args, Subcommand, ValueEnum};

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum Mode {
    EyeToHand,
    EyeInHand,
}

#[derive(Clone, Copy, ValueEnum)]
pub(crate) enum Method {
    TsaiLenz,
    ParkMartin,
    Both,
}

#[derive(Subcommand)]
pub(crate) enum Cmd {
    /// Forward kinematics: flange pose in the base frame.
    Fk(FkArgs),
    /// Inverse kinematics: the in-limits solution closest to the seed joints.
    Ik(IkArgs),
    /// Hand-eye calibration (AX = XB).
    Handeye(HandeyeArgs),
    /// Simulated field trial over synthetic orchard scenes.
    Simulate(SimulateArgs),
    /// AUBO controller simulator: serves the simulated Aubo i5 over the AUBO RPC protocol
    /// (JSON-RPC 2.0 in SOF frames) until killed. Prints `listening on ADDR` first.
    AuboSim(AuboSimArgs),
    /// The field loop: perceive, localize, order, pick, record per fruit, over a RealSense
    /// recording, with the simulated arm or an AUBO controller and the simulated or the
    /// serial claw. A JSON line per fruit on stdout, the summary on stderr.
    Run(RunArgs),
    /// A RealSense recording (librealsense's rosbag2 `.db3`): frame counts, both streams'
    /// intrinsics, depth units, extrinsics, timestamps and the first depth frame's median.
    Camera(CameraArgs),
    /// Counts the fruit of a row from a sequence of frames: detected (or read from a MOT
    /// detections file), tracked, and counted per stretch of row (metres with --poses,
    /// frames without), against the truth with --truth.
    Count(CountArgs),
}

// `deploy fk`.
#[derive(Args)]
pub(crate) struct FkArgs {
    /// Six joint angles, rad.
    #[arg(long, num_args = 6, allow_negative_numbers = true, required = true)]
    pub(crate) joints: Vec<f64>,
}

// `deploy ik`.
#[derive(Args)]
pub(crate) struct IkArgs {
    /// x y z (m) roll pitch yaw (rad) of the flange in the base frame.
    #[arg(long, num_args = 6, allow_negative_numbers = true, required = true)]
    pub(crate) pose: Vec<f64>,
    /// Current joints, rad (default all zero).
    #[arg(long, num_args = 6, allow_negative_numbers = true)]
    pub(crate) seed_joints: Option<Vec<f64>>,
    /// Also list every solution (in limits or not).
    #[arg(long)]
    pub(crate) all: bool,
}

// `deploy handeye`.
#[derive(Args)]
pub(crate) struct HandeyeArgs {
    #[arg(long, value_enum, default_value = "eye-to-hand")]
    pub(crate) mode: Mode,
    #[arg(long, value_enum, default_value = "both")]
    pub(crate) method: Method,
    /// JSON file {"robot": [[x,y,z,roll,pitch,yaw], ...], "camera": [[...], ...]}: flange
    /// in base and target in camera, m and rad. Without it, a synthetic session.
    #[arg(long)]
    pub(crate) input: Option<PathBuf>,
    /// Synthetic session: number of poses, noise on the observed target poses.
    #[arg(long, default_value_t = 20)]
    pub(crate) poses: usize,
    #[arg(long, default_value_t = 0.1)]
    pub(crate) rot_noise_deg: f64,
    #[arg(long, default_value_t = 1.0)]
    pub(crate) trans_noise_mm: f64,
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
}

// `deploy simulate`.
#[derive(Args)]
pub(crate) struct SimulateArgs {
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Target fruit to attempt in total.
    #[arg(long, default_value_t = 100)]
    pub(crate) fruits: usize,
    /// Detect with these trained weights on the rendered RGB frames (default: the
    /// renderer's true boxes with the configured misses and jitter).
    #[arg(long)]
    pub(crate) weights: Option<PathBuf>,
    /// With --weights: minimum box score.
    #[arg(long, default_value_t = 0.25, requires = "weights")]
    pub(crate) conf: f32,
    /// With --weights: model input side (default: the size the weights were trained at,
    /// else 640).
    #[arg(long, requires = "weights")]
    pub(crate) imgsz: Option<u32>,
    /// Write the JSON report here.
    #[arg(long)]
    pub(crate) json: Option<PathBuf>,
    /// Stop after this many scenes.
    #[arg(long, default_value_t = 1000)]
    pub(crate) max_scenes: usize,
    /// Scenes from this RealSense recording (rosbag2 `.db3`) instead of the synthetic
    /// orchard: its colour frames with depth aligned to them, its colour intrinsics.
    #[arg(long, requires = "camera_truth")]
    pub(crate) camera: Option<PathBuf>,
    /// With --camera: the recording's fruit truth (JSON, see
    /// `citrus_deploy::replay`), which the trial scores against.
    #[arg(long, requires = "camera")]
    pub(crate) camera_truth: Option<PathBuf>,
}

// `deploy aubo-sim`.
#[derive(Args)]
pub(crate) struct AuboSimArgs {
    /// Address to listen on (port 0 picks a free port, printed at start).
    #[arg(long, default_value = "127.0.0.1:30004")]
    pub(crate) listen: String,
    /// User the login must name.
    #[arg(long, default_value = "aubo")]
    pub(crate) user: String,
    /// Password the login must carry.
    #[arg(long, default_value = "123456")]
    pub(crate) password: String,
    /// Name of the served robot.
    #[arg(long, default_value = "rob1")]
    pub(crate) robot_name: String,
    /// Simulated seconds per wall-clock second (10: a 2 s move arrives in 0.2 s).
    #[arg(long, default_value_t = 1.0)]
    pub(crate) time_scale: f64,
    /// Append every received frame to this file as a JSON line (a regular file or a new one,
    /// not the robot config; a login's token is left out; a failed write is said once and
    /// ends the logging).
    #[arg(long)]
    pub(crate) log_frames: Option<PathBuf>,
}

// `deploy run`.
#[derive(Args)]
pub(crate) struct RunArgs {
    /// The recording (rosbag2 `.db3`).
    #[arg(long)]
    pub(crate) camera: PathBuf,
    /// The recording's fruit truth: without --weights, its boxes (with the configured
    /// detector errors) are the detections.
    #[arg(long)]
    pub(crate) camera_truth: Option<PathBuf>,
    /// `sim` (the simulated Aubo i5) or `aubo://HOST:PORT` (an AUBO controller).
    #[arg(long, default_value = "sim", value_parser = ArmSpec::parse)]
    pub(crate) arm: ArmSpec,
    /// `sim` (a simulated claw, with no fruit between its fingers) or `serial:PATH`.
    #[arg(long, default_value = "sim", value_parser = ClawSpec::parse)]
    pub(crate) claw: ClawSpec,
    /// Detect with these trained weights.
    #[arg(long)]
    pub(crate) weights: Option<PathBuf>,
    /// With --weights: minimum box score.
    #[arg(long, default_value_t = 0.25, requires = "weights")]
    pub(crate) conf: f32,
    /// With --weights: model input side.
    #[arg(long, requires = "weights")]
    pub(crate) imgsz: Option<u32>,
    /// Plan and print every pick without moving the arm or the claw.
    #[arg(long)]
    pub(crate) dry_run: bool,
    /// Attempts at one fruit in all across frames (a fruit is recognised by its base-frame
    /// position, within 4 cm); a picked fruit is never targeted again.
    #[arg(long, default_value_t = 2)]
    pub(crate) max_attempts: u32,
    /// Attempt every candidate of every frame, picked before or not (the repeats are
    /// still counted in the summary).
    #[arg(long)]
    pub(crate) no_pick_memory: bool,
    /// AUBO controller login.
    #[arg(long, default_value = "aubo")]
    pub(crate) aubo_user: String,
    /// AUBO controller password.
    #[arg(long, default_value = "123456")]
    pub(crate) aubo_password: String,
    /// Serial claw baud rate.
    #[arg(long, default_value_t = 115_200)]
    pub(crate) baud: u32,
    /// Seed of the simulated parts (detector errors, claw noise).
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Also write the summary JSON here.
    #[arg(long)]
    pub(crate) json: Option<PathBuf>,
}

// `deploy camera`.
#[derive(Args)]
pub(crate) struct CameraArgs {
    /// The recording.
    #[arg(long)]
    pub(crate) camera: PathBuf,
    /// Also write the JSON here.
    #[arg(long)]
    pub(crate) json: Option<PathBuf>,
}

/// `--arm`: the arm `deploy run` drives.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum ArmSpec {
    /// `sim`: the simulated Aubo i5.
    Sim,
    /// `aubo://HOST:PORT`: an AUBO controller.
    Aubo(String),
}

impl ArmSpec {
    pub(crate) fn parse(s: &str) -> Result<ArmSpec, String> {
        match s.strip_prefix("aubo://") {
            _ if s == "sim" => Ok(ArmSpec::Sim),
            Some(addr) if !addr.is_empty() => Ok(ArmSpec::Aubo(addr.to_string())),
            _ => Err("expected sim or aubo://HOST:PORT".to_string()),
        }
    }
}

/// `--claw`: the claw `deploy run` drives.
#[derive(Clone, Debug, PartialEq)]
pub(crate) enum ClawSpec {
    /// `sim`: a simulated claw (no fruit between its fingers).
    Sim,
    /// `serial:PATH`: the claw on this serial port.
    Serial(String),
}

impl ClawSpec {
    pub(crate) fn parse(s: &str) -> Result<ClawSpec, String> {
        match s.strip_prefix("serial:") {
            _ if s == "sim" => Ok(ClawSpec::Sim),
            Some(path) if !path.is_empty() => Ok(ClawSpec::Serial(path.to_string())),
            _ => Err("expected sim or serial:PATH".to_string()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn arm_and_claw_specs_parse_or_say_what_they_expect() {
        assert_eq!(ArmSpec::parse("sim"), Ok(ArmSpec::Sim));
        assert_eq!(
            ArmSpec::parse("aubo://10.0.0.2:30004"),
            Ok(ArmSpec::Aubo("10.0.0.2:30004".into()))
        );
        for bad in ["", "aubo://", "ur5://x", "SIM"] {
            assert_eq!(
                ArmSpec::parse(bad),
                Err("expected sim or aubo://HOST:PORT".into()),
                "{bad}"
            );
        }
        assert_eq!(ClawSpec::parse("sim"), Ok(ClawSpec::Sim));
        assert_eq!(
            ClawSpec::parse("serial:/dev/ttyUSB0"),
            Ok(ClawSpec::Serial("/dev/ttyUSB0".into()))
        );
        for bad in ["", "serial:", "usb:/dev/x"] {
            assert_eq!(
                ClawSpec::parse(bad),
                Err("expected sim or serial:PATH".into()),
                "{bad}"
            );
        }
    }
}

// `deploy count`.
#[derive(Args)]
pub(crate) struct CountArgs {
    /// The sequence's frames: a folder (file-name order = frames 1, 2, ...) or a .txt list.
    #[arg(long, required_unless_present = "camera", conflicts_with = "camera")]
    pub frames: Option<PathBuf>,
    /// A RealSense recording (rosbag2 `.db3` or ROS1 `.bag`) instead of --frames: its colour
    /// frames, each box placed in the camera frame from the aligned depth (a camera standing
    /// still; counted per --segment-frames).
    #[arg(long, conflicts_with = "poses")]
    pub camera: Option<PathBuf>,
    /// The sequence's `poses.json` (camera poses and aligned depth, as `dataset synth
    /// --sequence row` writes it): every box is placed in the world, the tracker uses its 3D
    /// term, and the row is counted per `--segment-m` metres along it.
    #[arg(long)]
    pub poses: Option<PathBuf>,
    /// Trained weights: the detector.
    #[arg(
        long,
        required_unless_present = "detections",
        conflicts_with = "detections"
    )]
    pub weights: Option<PathBuf>,
    /// Per-frame boxes instead of a detector: MOT detections (`frame,-1,x,y,w,h,score,...`,
    /// as `predict --track` writes `detections.txt` and MOT Challenge its `det.txt`).
    #[arg(long)]
    pub detections: Option<PathBuf>,
    /// Least score of a detection (with --weights; the tracker's own thresholds apply after).
    #[arg(long, default_value_t = 0.1)]
    pub conf: f32,
    /// Network input size (default: the checkpoint's training size, else 640).
    #[arg(long)]
    pub imgsz: Option<u32>,
    /// The tracker's settings: a TOML table of the `citrus_track::TrackerConfig` fields it
    /// changes.
    #[arg(long)]
    pub track_config: Option<PathBuf>,
    /// A track counts as one fruit when seen in at least this many frames.
    #[arg(long, default_value_t = 3)]
    pub min_hits: u32,
    /// Stretch of row per count, metres (with --poses).
    #[arg(long, default_value_t = 1.0)]
    pub segment_m: f64,
    /// Frames per count (without --poses: a track is placed at the frame it was best seen).
    #[arg(long, default_value_t = 10)]
    pub segment_frames: u64,
    /// The truth of a synthetic sequence (`gt/fruits.csv`, world metres): the true count
    /// per stretch and the count error (needs --poses).
    #[arg(long, requires = "poses")]
    pub truth: Option<PathBuf>,
    /// Output folder: `counts.csv`, `counts.png`, `count.json`, `tracks.txt`.
    #[arg(long)]
    pub out: PathBuf,
}
