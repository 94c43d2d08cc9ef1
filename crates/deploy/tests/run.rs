//! `deploy run`'s loop over the RealSense fixture (tests/realsense) with the arm behind the
//! AUBO controller simulator on 127.0.0.1 (port picked by the OS): picks, the dry run (no
//! move sent), a connection lost mid-pick (the loop stops, nothing sent after it), and the
//! command line.

use citrus_deploy::replay;
use citrus_robot::aubo::sim::{SimOptions, SimServer};
use citrus_robot::claw::{ClawController, SimClaw};
use citrus_robot::config::{Robot, RobotConfig};
use citrus_robot::field::aubo_arm::AuboArm;
use citrus_robot::field::{FruitLine, RunError, RunOptions, run};
use citrus_robot::perception::GroundTruthDetector;
use citrus_robot::realsense::Recording;
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::Duration;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/realsense")
        .join(name)
}

fn robot() -> Robot {
    RobotConfig::default().build().unwrap()
}

/// The controller simulator serving this robot's arm from its home joints.
fn controller(robot: &Robot, time_scale: f64, log: Option<PathBuf>) -> SimServer {
    let opts = SimOptions {
        kin: robot.kin.clone(),
        min_flange_z: robot.cfg.arm.min_flange_z_m,
        start: robot.cfg.arm.home_joints,
        time_scale,
        log_frames: log,
        ..SimOptions::default()
    };
    SimServer::start("127.0.0.1:0", opts).unwrap()
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("citrus-run-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    let _ = std::fs::remove_file(&p);
    p
}

/// Runs the library loop over the fixture with a claw that always has a 65 mm fruit.
fn run_fixture(
    robot: &mut Robot,
    arm: &mut AuboArm,
    opts: RunOptions,
) -> (
    Result<citrus_robot::field::RunSummary, RunError>,
    Vec<FruitLine>,
) {
    let rec = Recording::open(&fixture("orchard.db3")).unwrap();
    let truth = replay::load_truth(&fixture("orchard_truth.json"), &rec).unwrap();
    robot.intrinsics = replay::camera(&rec);
    let mut hw = SimClaw::new(robot.cfg.claw, 3);
    hw.fruit_diameter_mm = Some(65.0);
    let mut claw = ClawController::new(hw, robot.cfg.claw).unwrap();
    let mut det = GroundTruthDetector::new(&robot.cfg.simulation, 7);
    det.miss_rate = 0.0;
    let n = rec.pairs().len();
    let mut frames = |i: usize| (i < n).then(|| replay::frame(&rec, i, &truth));
    let mut lines = Vec::new();
    let res = run(
        robot,
        &mut frames,
        &mut det,
        arm,
        &mut claw,
        opts,
        &mut |l| {
            lines.push(l.clone());
            Ok(())
        },
    );
    (res, lines)
}

/// Returns once the controller has received a move (a real-time move then runs for
/// seconds), failing after 20 s.
fn wait_for_a_move(log: &Path) {
    let t0 = std::time::Instant::now();
    while moves_logged(log) == 0 {
        assert!(t0.elapsed() < Duration::from_secs(20), "no move sent");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(100));
}

fn dry() -> RunOptions {
    RunOptions {
        dry_run: true,
        ..RunOptions::default()
    }
}

fn moves_logged(log: &Path) -> usize {
    std::fs::read_to_string(log)
        .unwrap_or_default()
        .lines()
        .filter(|l| l.contains("MotionControl.moveJoint"))
        .count()
}

#[test]
fn picks_every_fruit_of_the_recording_over_the_controller() {
    let mut robot = robot();
    let log = scratch("picks.jsonl");
    let sim = controller(&robot, 50.0, Some(log.clone()));
    let addr = sim.addr().to_string();
    let floor = robot.cfg.arm.min_flange_z_m;
    let mut arm = AuboArm::connect(&addr, robot.kin.clone(), floor, "aubo", "123456").unwrap();
    let (res, lines) = run_fixture(&mut robot, &mut arm, RunOptions::default());
    let sum = res.unwrap();
    assert_eq!((sum.frames, sum.fruits, sum.picked), (3, 3, 3), "{lines:?}");
    assert!(lines.iter().all(|l| l.outcome == "picked"), "{lines:?}");
    assert!(
        lines
            .iter()
            .all(|l| l.plan_s.is_some() && l.base_m.is_some())
    );
    // Every move went to the controller, and the arm ended over the basket.
    assert!(arm.moves_sent > 0);
    assert_eq!(moves_logged(&log), arm.moves_sent);
    let q = sim.joints();
    for (a, b) in q.iter().zip(robot.pick.basket_joints) {
        assert!((a - b).abs() < 2e-3, "{q:?}");
    }
}

#[test]
fn dry_run_plans_every_fruit_and_sends_no_move() {
    let mut robot = robot();
    let log = scratch("dry.jsonl");
    let sim = controller(&robot, 50.0, Some(log.clone()));
    let floor = robot.cfg.arm.min_flange_z_m;
    let addr = sim.addr().to_string();
    let mut arm = AuboArm::connect(&addr, robot.kin.clone(), floor, "aubo", "123456").unwrap();
    let (res, lines) = run_fixture(&mut robot, &mut arm, dry());
    assert_eq!(res.unwrap().fruits, 3);
    assert!(
        lines
            .iter()
            .all(|l| l.outcome == "planned" && l.plan_s.unwrap() > 0.0)
    );
    assert_eq!(arm.moves_sent, 0);
    assert_eq!(moves_logged(&log), 0);
    assert!(
        std::fs::read_to_string(&log)
            .unwrap()
            .contains("getJointPositions")
    );
    assert_eq!(sim.joints(), robot.cfg.arm.home_joints);
}

#[test]
fn a_lost_connection_stops_the_loop_with_nothing_commanded_after_it() {
    let mut robot = robot();
    let log = scratch("lost.jsonl");
    // Real time: the first move takes seconds; the connection drops while it runs.
    let sim = controller(&robot, 1.0, Some(log.clone()));
    let floor = robot.cfg.arm.min_flange_z_m;
    let addr = sim.addr().to_string();
    let mut arm = AuboArm::connect(&addr, robot.kin.clone(), floor, "aubo", "123456").unwrap();
    let (res, lines) = std::thread::scope(|s| {
        s.spawn(|| {
            wait_for_a_move(&log);
            sim.disconnect_all();
        });
        run_fixture(&mut robot, &mut arm, RunOptions::default())
    });
    let e = res.unwrap_err();
    assert!(matches!(e, RunError::LinkLost { frame: 0, .. }), "{e}");
    assert!(e.to_string().contains("nothing commanded after it"), "{e}");
    // One line, the interrupted fruit's, and it says so.
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert_eq!(lines[0].outcome, "link_lost");
    assert!(
        lines[0]
            .reason
            .as_deref()
            .unwrap()
            .contains("arm link failed")
    );
    // The first move was the only one sent; the arm refuses everything now.
    assert_eq!(arm.moves_sent, 1);
    assert_eq!(moves_logged(&log), 1);
    assert!(arm.lost().is_some());
}

#[test]
fn an_interrupt_stops_the_moving_arm_at_once() {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};
    let mut robot = robot();
    let log = scratch("interrupt.jsonl");
    let sim = controller(&robot, 1.0, Some(log.clone()));
    let floor = robot.cfg.arm.min_flange_z_m;
    let addr = sim.addr().to_string();
    let mut arm = AuboArm::connect(&addr, robot.kin.clone(), floor, "aubo", "123456").unwrap();
    let stop = Arc::new(AtomicBool::new(false));
    arm.interrupt = Some(stop.clone());
    let opts = RunOptions {
        stop: Some(stop.clone()),
        ..RunOptions::default()
    };
    let (res, lines) = std::thread::scope(|s| {
        s.spawn(|| {
            wait_for_a_move(&log);
            stop.store(true, Ordering::SeqCst);
        });
        run_fixture(&mut robot, &mut arm, opts)
    });
    let e = res.unwrap_err();
    assert!(matches!(e, RunError::Interrupted { frame: 0 }), "{e}");
    assert_eq!(lines.len(), 1, "{lines:?}");
    assert_eq!(lines[0].outcome, "interrupted");
    assert_eq!(arm.moves_sent, 1);
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(text.contains("MotionControl.stopMove"), "no stop sent");
    // Stopped mid-move: braked to rest (the simulator brakes at the joints' limit) short of
    // the pre-grasp pose the first move went to, and away from home.
    std::thread::sleep(Duration::from_millis(1500));
    let q1 = sim.joints();
    std::thread::sleep(Duration::from_millis(200));
    assert_eq!(q1, sim.joints(), "still moving");
    let home = robot.cfg.arm.home_joints;
    let b = lines[0].base_m.unwrap();
    let fruit = nalgebra::Vector3::new(b[0], b[1], b[2]);
    let plan = citrus_robot::pick::plan_pick(&robot.kin, &robot.pick, &fruit, &home).unwrap();
    use citrus_robot::arm::joint_distance;
    assert!(
        joint_distance(&q1, &plan.pre_grasp) > 0.01,
        "{q1:?} reached the target"
    );
    assert!(joint_distance(&q1, &home) > 0.01, "{q1:?} never left home");
}

fn deploy(args: &[&str]) -> std::process::Output {
    std::process::Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(args)
        .output()
        .unwrap()
}

#[test]
fn deploy_run_prints_a_json_line_per_fruit() {
    let robot = robot();
    let log = scratch("cli.jsonl");
    let sim = controller(&robot, 50.0, Some(log.clone()));
    let cam = fixture("orchard.db3");
    let truth = fixture("orchard_truth.json");
    let arm = format!("aubo://{}", sim.addr());
    let summary = scratch("summary.json");
    let base = [
        "run",
        "--camera",
        cam.to_str().unwrap(),
        "--camera-truth",
        truth.to_str().unwrap(),
        "--arm",
        &arm,
        "--claw",
        "sim",
    ];
    let mut args = base.to_vec();
    args.extend(["--dry-run", "--json", summary.to_str().unwrap()]);
    let o = deploy(&args);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let lines: Vec<Value> = String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    assert_eq!(lines.len(), 3);
    for l in &lines {
        assert_eq!(l["outcome"], "planned");
        for k in ["perceive_ms", "localize_ms", "order_ms", "pick_ms"] {
            assert!(l["timings"][k].as_f64().unwrap() >= 0.0);
        }
    }
    assert_eq!(moves_logged(&log), 0);
    let s: Value = serde_json::from_str(&std::fs::read_to_string(&summary).unwrap()).unwrap();
    assert_eq!(s["frames"], 3);
    // Moving: the simulated claw holds no fruit, so every grasp fails and the arm backs out.
    let o = deploy(&base);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.lines().count(), 3);
    assert!(out.lines().all(|l| l.contains("\"grasp_failed\"")), "{out}");
    assert!(moves_logged(&log) > 0);
    // Wrong password, a bad --arm: clear errors.
    let mut bad = base.to_vec();
    bad.extend(["--aubo-password", "nope"]);
    let o = deploy(&bad);
    assert_eq!(o.status.code(), Some(1));
    assert!(String::from_utf8_lossy(&o.stderr).contains("login as \"aubo\" refused"));
    let mut bad = base.to_vec();
    bad[6] = "ur5://x";
    let o = deploy(&bad);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("expected sim or aubo://HOST:PORT"));
}

#[test]
fn sigint_stops_the_arm_before_deploy_run_exits() {
    let robot = robot();
    let log = scratch("sigint.jsonl");
    let sim = controller(&robot, 1.0, Some(log.clone()));
    let arm = format!("aubo://{}", sim.addr());
    let child = std::process::Command::new(env!("CARGO_BIN_EXE_deploy"))
        .args(["run", "--camera"])
        .arg(fixture("orchard.db3"))
        .arg("--camera-truth")
        .arg(fixture("orchard_truth.json"))
        .args(["--arm", &arm])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    // Interrupt once the first move runs.
    wait_for_a_move(&log);
    let kill = std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(kill.success());
    let o = child.wait_with_output().unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("interrupted by the operator"), "{err}");
    let text = std::fs::read_to_string(&log).unwrap();
    let last = text.lines().last().unwrap();
    assert!(
        last.contains("MotionControl.stopMove"),
        "last frame: {last}"
    );
    assert_eq!(moves_logged(&log), 1);
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.lines().count(), 1);
    assert!(out.contains("\"interrupted\""), "{out}");
}

#[test]
fn deploy_run_picks_with_the_claw_on_a_serial_line() {
    use citrus_robot::claw::ClawConfig;
    use citrus_robot::claw_serial::device::ClawDevice;
    use serialport::TTYPort;
    // The claw simulator on a pseudo-terminal, a 65 mm fruit always between its fingers;
    // deploy opens the terminal side by its path, as a field port. `tty` stays open (never
    // read) until deploy has its own: with no terminal side open the pty master reads EIO
    // and the simulator would end while deploy starts.
    let (pty_master, tty) = TTYPort::pair().expect("a pseudo-terminal pair");
    let path = serialport::SerialPort::name(&tty).expect("the pty's path");
    let mut claw = SimClaw::new(ClawConfig::default(), 5);
    claw.fruit_diameter_mm = Some(65.0);
    let dev = ClawDevice::new(claw, 1, 1000.0).spawn(pty_master);
    let spec = format!("serial:{path}");
    let cam = fixture("orchard.db3");
    let truth = fixture("orchard_truth.json");
    let o = deploy(&[
        "run",
        "--camera",
        cam.to_str().unwrap(),
        "--camera-truth",
        truth.to_str().unwrap(),
        "--arm",
        "sim",
        "--claw",
        &spec,
    ]);
    dev.stop();
    drop(tty);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.lines().count(), 3, "{out}");
    assert!(out.lines().all(|l| l.contains("\"picked\"")), "{out}");
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("\"picked\":3"), "{err}");
}

/// The same fruit in three frames (the recording's first frame, three times) with the
/// simulated arm: with the pick memory it is picked once and then skipped as picked; without
/// it, the loop goes for the picked fruit's place twice more (counted as double attempts).
#[test]
fn a_fruit_seen_in_many_frames_is_picked_once() {
    use citrus_robot::arm::SimArm;
    use citrus_robot::field::memory::PickMemoryConfig;
    let rec = Recording::open(&fixture("orchard.db3")).unwrap();
    let truth = replay::load_truth(&fixture("orchard_truth.json"), &rec).unwrap();
    for enabled in [true, false] {
        let mut robot = robot();
        robot.intrinsics = replay::camera(&rec);
        let mut arm = SimArm::new(
            robot.kin.clone(),
            robot.cfg.arm.home_joints,
            [0.0; 6],
            0.0,
            robot.cfg.arm.min_flange_z_m,
            1,
        )
        .unwrap();
        let mut hw = SimClaw::new(robot.cfg.claw, 3);
        hw.fruit_diameter_mm = Some(65.0);
        let mut claw = ClawController::new(hw, robot.cfg.claw).unwrap();
        let mut det = GroundTruthDetector::new(&robot.cfg.simulation, 7);
        det.miss_rate = 0.0;
        let mut frames = |i: usize| (i < 3).then(|| replay::frame(&rec, 0, &truth));
        let opts = RunOptions {
            pick_memory: PickMemoryConfig {
                enabled,
                ..Default::default()
            },
            ..RunOptions::default()
        };
        let mut lines = Vec::new();
        let sum = run(
            &robot,
            &mut frames,
            &mut det,
            &mut arm,
            &mut claw,
            opts,
            &mut |l| {
                lines.push(l.outcome);
                Ok(())
            },
        )
        .unwrap();
        if enabled {
            assert_eq!(lines, ["picked", "already_picked", "already_picked"]);
            assert_eq!((sum.picked, sum.skipped, sum.double_attempts), (1, 2, 0));
        } else {
            assert_eq!(lines.len(), 3, "{lines:?}");
            assert_eq!((sum.skipped, sum.double_attempts), (0, 2), "{lines:?}");
        }
    }
}
