//! `deploy`: the picking robot's command line.
//!
//! - `fk --joints q1..q6` / `ik --pose x y z roll pitch yaw [--seed-joints ...]`: Aubo i5
//!   kinematics as JSON (metres, radians, R = Rz(yaw) Ry(pitch) Rx(roll), flange in base).
//! - `handeye`: AX = XB calibration from a pose file, or a synthetic noisy session.
//! - `simulate`: the simulated field trial (synthetic orchard scenes, or a RealSense
//!   recording with `--camera FILE --camera-truth TRUTH`).
//! - `aubo-sim --listen HOST:PORT`: an AUBO controller simulator (the simulated arm over the
//!   vendor's RPC protocol) for the vendor SDK and our client.
//! - `camera --camera FILE [--json OUT]`: a RealSense recording (rosbag2 `.db3`) at a glance.
//! - `run --camera FILE --arm sim|aubo://HOST:PORT --claw sim|serial:PATH [--weights W]
//!   [--dry-run]`: the field loop over a recording, a JSON line per fruit on stdout.
//! - `count --frames DIR [--poses poses.json] | --camera REC, --weights W | --detections
//!   det.txt, --out D [--truth fruits.csv]`: the fruit of a row, tracked and counted per
//!   stretch of row.

// The flags' doc comments are clap's help text, where JSON shapes such as `[x,y,w,h]` read
// as written; rustdoc would take them for links.
#![allow(rustdoc::broken_intra_doc_links)]

use anyhow::{Context, Result};
use clap::Parser;
use nalgebra::Isometry3;
use serde_json::json;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use citrus_core::bounds::{float_in, in_range};
use citrus_core::cli;
use citrus_core::fs::{check_output, write_atomic};
use citrus_deploy::replay;
use citrus_deploy::trial::{MAX_TRIAL_FRUITS, MAX_TRIAL_SCENES, TrialOptions, run_trial};
use citrus_robot::arm::{AuboI5, pose_error, pose_from_xyz_rpy, rotation_rows};
use citrus_robot::config::{ConfigError, Robot, RobotConfig};
use citrus_robot::handeye::{
    HandEyeMethod, HandEyeMode, MAX_POSES, MAX_SYNTHETIC_NOISE, SyntheticSession, calibrate,
    evaluate_synthetic,
};
use citrus_robot::perception::{FruitDetector, GroundTruthDetector};
use citrus_robot::realsense::Recording;

mod args;
mod count;
use args::*;

// Large freed blocks reused between forward passes (see `CachingAlloc::for_inference`).
#[cfg(feature = "detector")]
#[global_allocator]
static ALLOC: citrus_model::alloc::CachingAlloc =
    citrus_model::alloc::CachingAlloc::for_inference();

#[derive(Parser)]
#[command(
    name = "deploy",
    about = "Citrus picking robot: kinematics, hand-eye calibration, simulated field trial"
)]
struct Cli {
    /// Robot configuration (TOML). The default path falls back to built-in defaults if absent.
    #[arg(long, global = true, default_value = "configs/robot.toml")]
    robot_config: PathBuf,
    /// Backend of the detector (`--weights`): flex (CPU), or ndarray/wgpu/cuda when compiled
    /// in (`--features citrus-deploy/wgpu`, `citrus-deploy/cuda`).
    #[arg(long, global = true)]
    device: Option<String>,
    #[command(subcommand)]
    cmd: Cmd,
}

/// `--json PATH` checked before any work: never one of the command's inputs, never a device
/// node or a folder (exit 2, as a flag refused).
fn check_json_out(json: Option<&Path>, inputs: &[Option<&Path>]) -> Result<()> {
    let Some(out) = json else { return Ok(()) };
    let inputs: Vec<&Path> = inputs.iter().flatten().copied().collect();
    check_output(out, &inputs).map_err(|e| cli::usage(format!("--json: {e}")))
}

/// Six finite values from a `num_args = 6` flag (clap already counted them).
fn joints6(flag: &str, v: &[f64]) -> Result<[f64; 6]> {
    let q: [f64; 6] = v
        .try_into()
        .map_err(|_| cli::usage(format!("{flag} takes 6 values, got {}", v.len())))?;
    if let Some(x) = q.iter().find(|x| !x.is_finite()) {
        return Err(cli::usage(format!(
            "{flag} values must be finite numbers, got {x}"
        )));
    }
    Ok(q)
}

fn pose_json(t: &Isometry3<f64>) -> serde_json::Value {
    let (r, p, y) = t.rotation.euler_angles();
    json!({
        "position": [t.translation.x, t.translation.y, t.translation.z],
        "rotation": rotation_rows(&t.rotation),
        "rpy": [r, p, y],
    })
}

/// A config error as the CLI reports it: the config's fault is a usage error (exit 2),
/// an unreadable file a runtime error (exit 1).
fn config_error(e: ConfigError) -> anyhow::Error {
    if e.is_config_fault() {
        cli::usage(e)
    } else {
        anyhow::Error::new(e)
    }
}

/// The robot of `--robot-config`; the default path falls back to the built-in defaults
/// when the file is absent.
fn load_robot(path: &Path) -> Result<Robot> {
    let cfg = if path.exists() {
        RobotConfig::load(path).map_err(config_error)?
    } else if path == Path::new("configs/robot.toml") {
        eprintln!(
            "note: {} not found, using the built-in defaults",
            path.display()
        );
        RobotConfig::default()
    } else {
        return Err(cli::usage(format!(
            "--robot-config {}: no such file",
            path.display()
        )));
    };
    cfg.build().map_err(config_error)
}

/// The trained model as the trial's detector.
#[cfg(feature = "detector")]
fn model_detector(
    weights: &Path,
    conf: f32,
    imgsz: Option<u32>,
    device: Option<&str>,
) -> Result<Box<dyn FruitDetector>> {
    use citrus_deploy::detector::ModelDetector;
    Ok(Box::new(ModelDetector {
        predictor: predictor(weights, conf, imgsz, device)?,
        tile: None,
        label: weights.display().to_string(),
    }))
}

/// The trained model at `--conf` and `--imgsz` (default: the size it was trained at, else
/// 640), both checked first.
#[cfg(feature = "detector")]
fn predictor(
    weights: &Path,
    conf: f32,
    imgsz: Option<u32>,
    device: Option<&str>,
) -> Result<citrus_deploy::infer::Predictor> {
    use citrus_deploy::infer::{PredictConfig, Predictor};
    float_in("--conf", f64::from(conf), 0.0, 1.0).map_err(cli::usage)?;
    if let Some(s) = imgsz {
        in_range("--imgsz", u64::from(s), 32, citrus_core::bounds::MAX_IMGSZ)
            .map_err(cli::usage)?;
    }
    let pc = PredictConfig {
        imgsz: imgsz
            .or_else(|| citrus_model::checkpoint::trained_imgsz(weights))
            .unwrap_or(640),
        conf,
        ..PredictConfig::default()
    };
    let device = citrus_model::device::device(device)?;
    Ok(Predictor::load(weights, pc, device)?)
}

/// Without the `detector` feature there is no model to load.
#[cfg(not(feature = "detector"))]
fn model_detector(
    weights: &Path,
    _conf: f32,
    _imgsz: Option<u32>,
    _device: Option<&str>,
) -> Result<Box<dyn FruitDetector>> {
    Err(cli::usage(format!(
        "--weights {}: this deploy was built without the trained detector (the `detector` \
         feature of citrus-deploy); rebuild with default features, or leave out --weights \
         to simulate with the true boxes",
        weights.display()
    )))
}

/// The arm of `--arm`.
enum RunArm {
    Sim(Box<citrus_robot::arm::SimArm>),
    Aubo(Box<citrus_robot::field::aubo_arm::AuboArm>),
}

/// Opens the recording, the detector, the arm and the claw of `deploy run`, and runs.
#[allow(clippy::too_many_arguments)]
fn run_field(
    robot: &mut Robot,
    camera: &Path,
    camera_truth: Option<&Path>,
    arm: &ArmSpec,
    claw: &ClawSpec,
    detector: Option<Box<dyn FruitDetector>>,
    opts: citrus_robot::field::RunOptions,
    login: (&str, &str),
    baud: u32,
    seed: u64,
) -> Result<citrus_robot::field::RunSummary> {
    use citrus_deploy::replay::{RecordingTruth, TruthFrame};
    use citrus_robot::claw::{ClawController, ClawHardware, SimClaw};
    use citrus_robot::claw_serial::{master::LinkOptions, master::SerialClaw, open_port};
    use citrus_robot::field::{aubo_arm::AuboArm, run};
    let rec = Recording::open(camera).context("--camera")?;
    let truth = match camera_truth {
        Some(p) => replay::load_truth(p, &rec).context("--camera-truth")?,
        None => RecordingTruth {
            frames: vec![TruthFrame { fruits: Vec::new() }; rec.color_frames.len()],
        },
    };
    let mut detector = match (detector, camera_truth) {
        (Some(d), _) => d,
        (None, Some(_)) => Box::new(GroundTruthDetector::new(&robot.cfg.simulation, seed)),
        (None, None) => {
            return Err(cli::usage(
                "give --weights, or --camera-truth to detect with its boxes",
            ));
        }
    };
    robot.intrinsics = replay::camera(&rec);
    let kin = robot.kin.clone();
    let floor = robot.cfg.arm.min_flange_z_m;
    let mut arm = match arm {
        ArmSpec::Sim => {
            let home = robot.cfg.arm.home_joints;
            let a = citrus_robot::arm::SimArm::new(kin, home, [0.0; 6], 0.0, floor, seed)?;
            RunArm::Sim(Box::new(a))
        }
        ArmSpec::Aubo(addr) => {
            let mut a = AuboArm::connect(addr, kin, floor, login.0, login.1).context("--arm")?;
            a.interrupt = opts.stop.clone();
            RunArm::Aubo(Box::new(a))
        }
    };
    let hw: Box<dyn ClawHardware> = match claw {
        ClawSpec::Sim => Box::new(SimClaw::new(robot.cfg.claw, seed)),
        ClawSpec::Serial(path) => {
            let port = open_port(path, baud).context("--claw")?;
            let link = LinkOptions::default();
            Box::new(SerialClaw::new(port, robot.cfg.claw, link).context("--claw")?)
        }
    };
    let mut claw = ClawController::new(hw, robot.cfg.claw)?;
    let mut frames = |i: usize| (i < rec.pairs().len()).then(|| replay::frame(&rec, i, &truth));
    let mut emit = |l: &citrus_robot::field::FruitLine| -> std::io::Result<()> {
        use std::io::Write;
        let mut out = std::io::stdout().lock();
        writeln!(out, "{}", serde_json::to_string(l)?)?;
        out.flush()
    };
    let (robot, d) = (&*robot, detector.as_mut());
    let res = match &mut arm {
        RunArm::Sim(a) => run(robot, &mut frames, d, &mut **a, &mut claw, opts, &mut emit),
        RunArm::Aubo(a) => {
            let r = run(robot, &mut frames, d, &mut **a, &mut claw, opts, &mut emit);
            if r.is_err() {
                // Whatever stopped the loop, the arm stops (a lost link refuses to send).
                let _ = a.stop();
            }
            r
        }
    };
    Ok(res?)
}

fn main() -> ExitCode {
    cli::run(|| run(Cli::parse()))
}

fn run(cli: Cli) -> Result<()> {
    let (config, device) = (cli.robot_config.as_path(), cli.device.as_deref());
    match cli.cmd {
        Cmd::Fk(a) => fk(a),
        Cmd::Ik(a) => ik(a),
        Cmd::Handeye(a) => handeye(a),
        Cmd::Simulate(a) => simulate(a, config, device),
        Cmd::AuboSim(a) => aubo_sim(a, config),
        Cmd::Run(a) => field_run(a, config, device),
        Cmd::Camera(a) => camera(a),
        Cmd::Count(a) => count::count(a, device),
    }
}

/// `deploy fk`: the flange pose of the joints, and whether they are within the limits.
fn fk(a: FkArgs) -> Result<()> {
    let q = joints6("--joints", &a.joints)?;
    let arm = AuboI5::default();
    let within = arm.limits.check_position(&q);
    let mut out = pose_json(&arm.fk(&q));
    out["joints"] = json!(q);
    out["within_limits"] = json!(within.is_ok());
    if let Err(e) = within {
        out["limit_violation"] = json!(e.to_string());
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// `deploy ik`: the in-limits solution nearest the seed joints (and all, with `--all`).
fn ik(a: IkArgs) -> Result<()> {
    let p = joints6("--pose", &a.pose)?;
    let seed = match a.seed_joints {
        Some(s) => joints6("--seed-joints", &s)?,
        None => [0.0; 6],
    };
    let arm = AuboI5::default();
    let target = pose_from_xyz_rpy([p[0], p[1], p[2]], [p[3], p[4], p[5]]);
    let best = arm
        .ik(&target, &seed)
        .with_context(|| "the pose is not reachable within the joint limits")?;
    let reached = arm.fk(&best);
    let (dp, dr) = pose_error(&reached, &target);
    let mut out = pose_json(&reached);
    out["joints"] = json!(best);
    out["position_error_m"] = json!(dp);
    out["rotation_error_rad"] = json!(dr);
    if a.all {
        let sols: Vec<_> = arm
            .ik_all(&target, seed[5])
            .into_iter()
            .map(|q| json!({"joints": q, "within_limits": arm.limits.within(&q)}))
            .collect();
        out["solutions"] = json!(sols);
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(())
}

/// `deploy handeye`: calibrate from a pose file, or evaluate a synthetic session.
fn handeye(a: HandeyeArgs) -> Result<()> {
    let mode = match a.mode {
        Mode::EyeToHand => HandEyeMode::EyeToHand,
        Mode::EyeInHand => HandEyeMode::EyeInHand,
    };
    let methods = match a.method {
        Method::TsaiLenz => vec![HandEyeMethod::TsaiLenz],
        Method::ParkMartin => vec![HandEyeMethod::ParkMartin],
        Method::Both => vec![HandEyeMethod::TsaiLenz, HandEyeMethod::ParkMartin],
    };
    match &a.input {
        Some(path) => handeye_file(path, mode, &methods),
        None => handeye_synthetic(&a, mode, &methods),
    }
}

/// Hand-eye calibration of the poses in `path`, by each method.
fn handeye_file(path: &Path, mode: HandEyeMode, methods: &[HandEyeMethod]) -> Result<()> {
    #[derive(serde::Deserialize)]
    struct Poses {
        robot: Vec<[f64; 6]>,
        camera: Vec<[f64; 6]>,
    }
    let text = citrus_core::fs::read_input_string(path, citrus_core::fs::MAX_CONFIG_BYTES)?;
    let p: Poses =
        serde_json::from_str(&text).with_context(|| format!("cannot parse {}", path.display()))?;
    let to = |v: &[[f64; 6]]| -> Vec<Isometry3<f64>> {
        v.iter()
            .map(|a| pose_from_xyz_rpy([a[0], a[1], a[2]], [a[3], a[4], a[5]]))
            .collect()
    };
    let (r, c) = (to(&p.robot), to(&p.camera));
    let mut out = Vec::new();
    for &m in methods {
        let he = calibrate(&r, &c, mode, m)?;
        let t = he.transform;
        let mut j = pose_json(&t);
        j["method"] = json!(m);
        let (a, b, cc) = t.rotation.euler_angles();
        j["rpy_deg"] = json!([a.to_degrees(), b.to_degrees(), cc.to_degrees()]);
        out.push(j);
    }
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({"mode": mode, "results": out}))?
    );
    Ok(())
}

/// A synthetic noisy hand-eye session and each method's error on it.
fn handeye_synthetic(a: &HandeyeArgs, mode: HandEyeMode, methods: &[HandEyeMethod]) -> Result<()> {
    in_range("--poses", a.poses, 3, MAX_POSES).map_err(cli::usage)?;
    let (max_rot, max_trans) = MAX_SYNTHETIC_NOISE;
    float_in("--rot-noise-deg", a.rot_noise_deg, 0.0, max_rot).map_err(cli::usage)?;
    float_in("--trans-noise-mm", a.trans_noise_mm, 0.0, max_trans).map_err(cli::usage)?;
    let session = SyntheticSession {
        mode,
        poses: a.poses,
        rot_noise_deg: a.rot_noise_deg,
        trans_noise_mm: a.trans_noise_mm,
        seed: a.seed,
    };
    let results = evaluate_synthetic(&session)?;
    let data = session.generate();
    let results: Vec<_> = results
        .into_iter()
        .filter(|r| methods.contains(&r.method))
        .collect();
    println!(
        "{}",
        serde_json::to_string_pretty(&json!({
            "synthetic": session,
            "truth": pose_json(&data.truth),
            "results": results,
        }))?
    );
    Ok(())
}

/// `deploy simulate`: the simulated field trial over synthetic scenes or a recording.
fn simulate(a: SimulateArgs, config: &Path, device: Option<&str>) -> Result<()> {
    let inputs = [
        Some(config),
        a.camera.as_deref(),
        a.camera_truth.as_deref(),
        a.weights.as_deref(),
    ];
    check_json_out(a.json.as_deref(), &inputs)?;
    let (fruits, mut max_scenes) = (a.fruits, a.max_scenes);
    in_range("--fruits", fruits, 1, MAX_TRIAL_FRUITS).map_err(cli::usage)?;
    in_range("--max-scenes", max_scenes, 1, MAX_TRIAL_SCENES).map_err(cli::usage)?;
    let mut robot = load_robot(config)?;
    let mut render = match (&a.camera, &a.camera_truth) {
        (Some(cam), Some(truth)) => {
            let rec = Recording::open(cam).context("--camera")?;
            let truth = replay::load_truth(truth, &rec).context("--camera-truth")?;
            // The recording's camera is the robot's camera; it has so many scenes.
            robot.intrinsics = replay::camera(&rec);
            max_scenes = max_scenes.min(rec.pairs().len());
            replay::renderer(rec, truth)
        }
        _ => citrus_deploy::scenes::renderer(&robot)?,
    };
    let mut detector: Box<dyn FruitDetector> = match &a.weights {
        Some(w) => model_detector(w, a.conf, a.imgsz, device)?,
        None => Box::new(GroundTruthDetector::new(
            &robot.cfg.simulation,
            a.seed ^ 0x5eed,
        )),
    };
    let opts = TrialOptions {
        seed: a.seed,
        n_fruits: fruits,
        max_scenes,
    };
    let report = run_trial(&robot, &opts, detector.as_mut(), &mut render)?;
    print!("{}", report.summary());
    if let Some(path) = &a.json {
        write_atomic(path, serde_json::to_string_pretty(&report)?.as_bytes())?;
        eprintln!("report written to {}", path.display());
    }
    if report.n_fruits == 0 {
        return Err(anyhow::Error::new(cli::Failed(format!(
            "no target fruit in {} scenes: the trial has nothing to report",
            report.scenes
        ))));
    }
    if report.n_fruits < fruits {
        eprintln!(
            "warning: only {} of the {fruits} target fruit asked for (--fruits) were \
             seen in {} scenes (--max-scenes {max_scenes}); every rate is over those {}",
            report.n_fruits, report.scenes, report.n_fruits
        );
    }
    Ok(())
}

/// `deploy aubo-sim`: serves the configured arm over the AUBO RPC protocol until killed.
fn aubo_sim(a: AuboSimArgs, config: &Path) -> Result<()> {
    use citrus_robot::aubo::sim::{SimError, SimOptions, SimServer};
    float_in("--time-scale", a.time_scale, 0.0, 1000.0).map_err(cli::usage)?;
    if a.time_scale <= 0.0 {
        return Err(cli::usage(format!(
            "--time-scale must be above 0, got {}",
            a.time_scale
        )));
    }
    // The served arm is the configured one: its joint limits, floor and home pose.
    let robot = load_robot(config)?;
    let opts = SimOptions {
        kin: robot.kin.clone(),
        min_flange_z: robot.cfg.arm.min_flange_z_m,
        start: robot.cfg.arm.home_joints,
        user: a.user,
        password: a.password,
        robot_name: a.robot_name,
        time_scale: a.time_scale,
        log_frames: a.log_frames,
        // The frame log must not be the robot config (every frame would be appended to it).
        log_inputs: vec![config.to_path_buf()],
    };
    let server = SimServer::start(&a.listen, opts).map_err(|e| match e {
        SimError::Log { .. } => cli::usage(format!("--log-frames: {e}")),
        e => anyhow::Error::new(e).context("aubo-sim --listen"),
    })?;
    {
        use std::io::Write;
        let mut out = std::io::stdout().lock();
        writeln!(out, "listening on {}", server.addr())?;
        out.flush()?;
    }
    server.wait();
    Ok(())
}

/// `deploy run`: the field loop over a recording, stopped by SIGINT.
fn field_run(a: RunArgs, config: &Path, device: Option<&str>) -> Result<()> {
    let inputs = [
        Some(config),
        Some(a.camera.as_path()),
        a.camera_truth.as_deref(),
        a.weights.as_deref(),
    ];
    check_json_out(a.json.as_deref(), &inputs)?;
    let mut robot = load_robot(config)?;
    let detector = match &a.weights {
        Some(w) => Some(model_detector(w, a.conf, a.imgsz, device)?),
        None => None,
    };
    // SIGINT: the loop stops before the next command, a running AUBO move stops at
    // once; a second SIGINT ends the process.
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let flag = stop.clone();
    ctrlc::set_handler(move || {
        if flag.swap(true, std::sync::atomic::Ordering::SeqCst) {
            std::process::exit(130);
        }
    })
    .context("cannot install the SIGINT handler")?;
    in_range("--max-attempts", u64::from(a.max_attempts), 1, 100).map_err(cli::usage)?;
    let opts = citrus_robot::field::RunOptions {
        dry_run: a.dry_run,
        stop: Some(stop),
        pick_memory: citrus_robot::field::memory::PickMemoryConfig {
            enabled: !a.no_pick_memory,
            max_attempts: a.max_attempts,
            ..Default::default()
        },
    };
    let login = (a.aubo_user.as_str(), a.aubo_password.as_str());
    let summary = run_field(
        &mut robot,
        &a.camera,
        a.camera_truth.as_deref(),
        &a.arm,
        &a.claw,
        detector,
        opts,
        login,
        a.baud,
        a.seed,
    )?;
    let text = serde_json::to_string(&summary)?;
    eprintln!("{text}");
    if let Some(path) = &a.json {
        write_atomic(path, (text + "\n").as_bytes())?;
    }
    Ok(())
}

/// `deploy camera`: a recording at a glance.
fn camera(a: CameraArgs) -> Result<()> {
    check_json_out(a.json.as_deref(), &[Some(a.camera.as_path())])?;
    let rec = Recording::open(&a.camera).context("--camera")?;
    let summary = rec.summary().context("--camera")?;
    let text = serde_json::to_string_pretty(&summary)?;
    println!("{text}");
    if let Some(path) = &a.json {
        write_atomic(path, (text + "\n").as_bytes())?;
    }
    Ok(())
}
