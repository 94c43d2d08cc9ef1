//! Hostile calls to the AUBO controller simulator: parameters that once made it sample a
//! move of unbounded duration (an abort on a 1.26e15-byte allocation, a "capacity overflow"
//! panic, a panic in the trajectory sampler with no reply), or hold the arm's lock for tens
//! of seconds. Each must get an error reply at once, naming what is wrong, and leave the
//! server answering; a stop must never wait behind a planner.

use serde_json::{Value, json};
use std::time::{Duration, Instant};

use citrus_robot::arm::AuboI5;
use citrus_robot::aubo::client::{AuboClient, AuboError, ClientOptions};
use citrus_robot::aubo::sim::{MAX_MOVE_S, SimOptions, SimServer};
use citrus_robot::joints::JointLimits;
use citrus_robot::trajectory::{Profile, plan_move};

const TARGET: [f64; 6] = [0.3, -0.1, 1.5, 0.3, 1.4, 0.2];

fn sim() -> SimServer {
    SimServer::start("127.0.0.1:0", SimOptions::default()).unwrap()
}

fn client(s: &SimServer) -> AuboClient {
    let mut c = AuboClient::connect(
        &s.addr().to_string(),
        AuboI5::default(),
        ClientOptions::default(),
    )
    .unwrap();
    c.login("aubo", "123456").unwrap();
    c
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// A flange pose 5 cm below the simulator's start pose (a line reaches it).
fn line_pose() -> [f64; 6] {
    let t = AuboI5::default().fk(&SimOptions::default().start);
    let (r, p, y) = t.rotation.euler_angles();
    let x = t.translation.vector;
    [x.x, x.y, x.z - 0.05, r, p, y]
}

fn move_joint(q: [f64; 6], v: f64, a: f64) -> Value {
    json!({"a": a, "blend_radius": 0.0, "duration": 0.0, "q": q, "v": v})
}

#[test]
fn hostile_calls_get_an_error_reply_at_once_and_the_server_still_answers() {
    let s = sim();
    let mut c = client(&s);
    let start = SimOptions::default().start;
    let q = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
    let too_long = format!("over the limit of {MAX_MOVE_S} s");
    let mut with_duration = move_joint(TARGET, 0.8, 1.2);
    with_duration["duration"] = json!(1e308);
    let line = |v: f64, a: f64| json!({"a": a, "blend_radius": 0.0, "duration": 0.0, "pose": line_pose(), "v": v});
    // (method, params, code, words the message must hold); J3 moves farthest, 1.74 rad.
    let cases: Vec<(&str, Value, i64, Vec<&str>)> = vec![
        // An unbounded duration: once a 1.26e15-byte sample list (abort), a capacity
        // overflow, a NaN-duration panic, and 48 s at 1.2 GB under the arm lock.
        (
            "moveJoint",
            move_joint(q, 1e-12, 1e-12),
            -5,
            vec!["the joint move would take 1.7400e12 s", &too_long],
        ),
        (
            "moveJoint",
            move_joint(q, 1e-300, 1e-300),
            -5,
            vec!["would take 1.7400e300 s", "v = 1e-300 rad/s"],
        ),
        (
            "moveJoint",
            move_joint(q, 5e-324, 5e-324),
            -5,
            vec!["would take inf s", &too_long],
        ),
        (
            "moveJoint",
            move_joint(q, 1e-6, 1e-6),
            -5,
            vec!["would take 1.7400e6 s", &too_long],
        ),
        (
            "moveLine",
            line(1e-12, 1e-12),
            -5,
            vec!["the line would take", "m/s", &too_long],
        ),
        // Finite but over the arm's limits: the range is named, not "not a finite number".
        (
            "moveJoint",
            move_joint(q, 1e308, 1.0),
            -5,
            vec!["param \"v\" = 1e308 is out of the allowed range (0, 3.14] rad/s"],
        ),
        (
            "moveJoint",
            move_joint(q, 1.0, 1e308),
            -5,
            vec!["param \"a\" = 1e308 is out of the allowed range (0, 6] rad/s^2"],
        ),
        (
            "moveJoint",
            move_joint([1e308, 0.0, 0.0, 0.0, 0.0, 0.0], 1.0, 1.0),
            -5,
            vec!["J1", "outside [-3.040, 3.040]"],
        ),
        (
            "moveJoint",
            with_duration,
            -5,
            vec!["param \"duration\" = 1e308 is out of the allowed range [0, 600] s"],
        ),
        (
            "moveLine",
            line(1e308, 1.0),
            -5,
            vec!["param \"v\" = 1e308 is out of the allowed range (0, 2] m/s"],
        ),
        // A pose past the arm's reach is said so, not "the line would take inf s".
        (
            "moveLine",
            json!({"a": 0.5, "blend_radius": 0.0, "duration": 0.0, "pose": [1e308, 0, 0.4, 0, 0, 0], "v": 0.1}),
            -27,
            vec!["param \"pose\": position (1e308, 0, 0.4) m is out of the arm's reach"],
        ),
        (
            "stopJoint",
            json!({"acc": 1e308}),
            -5,
            vec!["param \"acc\" = 1e308 is out of the allowed range (0, 1000] rad/s^2"],
        ),
        (
            "stopJoint",
            json!({"acc": "hard"}),
            -32602,
            vec!["param \"acc\" missing or not a number"],
        ),
        (
            "stopMove",
            json!({"all_tasks": true, "quick": 1}),
            -32602,
            vec!["param \"quick\" = 1 is not true or false"],
        ),
    ];
    for (method, params, code, words) in cases {
        let method = format!("rob1.MotionControl.{method}");
        let t0 = Instant::now();
        let e = c.call(&method, Some(params.clone())).unwrap_err();
        let took = t0.elapsed();
        assert!(
            took < Duration::from_secs(1),
            "{method} {params}: answered in {took:?}"
        );
        match &e {
            AuboError::Rpc {
                code: got, message, ..
            } => {
                assert_eq!(*got, code, "{method} {params}: {message}");
                for w in &words {
                    assert!(
                        message.contains(w),
                        "{method} {params}: {message:?} lacks {w:?}"
                    );
                }
                assert!(!message.contains("finite"), "{method} {params}: {message}");
            }
            e => panic!("{method} {params}: {e}"),
        }
        // The same connection still answers, and nothing moved.
        assert_eq!(
            c.joint_positions("rob1").unwrap(),
            start,
            "after {method} {params}"
        );
        assert_eq!(c.exec_id("rob1").unwrap(), -1, "after {method} {params}");
    }
    // A new connection too, and a legal move still runs.
    let mut c2 = client(&s);
    c2.move_joint("rob1", &TARGET, 6.0, 3.0).unwrap();
    let end = c2.wait_arrival("rob1", Duration::from_secs(10)).unwrap();
    assert!(max_diff(&end, &TARGET) < 1e-9, "{end:?}");
}

/// (v, a) for a legal joint move from the start to TARGET of about 500 s, and its duration.
fn slow_move() -> (f64, f64, f64) {
    let (v, a) = (6e-4, 1e-2);
    let l = JointLimits::AUBO_I5;
    let lim = JointLimits {
        max_velocity: l.max_velocity.map(|x| x.min(v)),
        max_acceleration: l.max_acceleration.map(|x| x.min(a)),
        ..l
    };
    let t = plan_move(
        &SimOptions::default().start,
        &TARGET,
        &lim,
        Profile::Trapezoidal,
    )
    .unwrap()
    .duration();
    assert!(t > 400.0 && t < MAX_MOVE_S, "{t}");
    (v, a, t)
}

/// Sends stopMove on `c`; returns how long the reply took.
fn timed_stop(c: &mut AuboClient) -> Duration {
    let t0 = Instant::now();
    c.stop_move("rob1", true, true).unwrap();
    t0.elapsed()
}

#[test]
fn stop_move_during_a_long_legal_move_is_answered_promptly() {
    let s = sim();
    let start = SimOptions::default().start;
    let (v, a, _) = slow_move();
    let mut mover = client(&s);
    let mut stopper = client(&s);
    // While the long move is planned (its checks sample it ~75000 times), stops from another
    // connection are answered at once: planning holds no lock a stop needs.
    let plan = std::thread::spawn(move || {
        let t0 = Instant::now();
        let r = mover.move_joint("rob1", &TARGET, a, v);
        (r, t0.elapsed(), mover)
    });
    std::thread::sleep(Duration::from_millis(2));
    let mut worst = Duration::ZERO;
    while !plan.is_finished() {
        worst = worst.max(timed_stop(&mut stopper));
    }
    let (r, planned_in, mut mover) = plan.join().unwrap();
    r.unwrap();
    assert!(
        worst < Duration::from_millis(250),
        "a stop waited {worst:?} (planning took {planned_in:?})"
    );
    // Stopped while planned (dropped) or braked from a crawl: at rest at once, near the start.
    timed_stop(&mut stopper);
    let q = stopper
        .wait_arrival("rob1", Duration::from_secs(1))
        .unwrap();
    assert!(max_diff(&q, &start) < 1e-3, "{q:?}");
    // During the move itself: the stop is answered at once and the arm comes to rest.
    mover.move_joint("rob1", &TARGET, a, v).unwrap();
    std::thread::sleep(Duration::from_millis(300));
    assert_ne!(stopper.exec_id("rob1").unwrap(), -1, "the long move runs");
    let took = timed_stop(&mut stopper);
    assert!(
        took < Duration::from_millis(250),
        "stopMove answered in {took:?}"
    );
    let q = stopper
        .wait_arrival("rob1", Duration::from_secs(1))
        .unwrap();
    let moved = max_diff(&q, &start);
    assert!(
        moved > 0.0 && moved < 1e-2,
        "moved {moved} rad before the stop"
    );
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(
        mover.joint_positions("rob1").unwrap(),
        q,
        "still moving after the stop"
    );
}

fn scratch(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("citrus-aubo-hostile-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    let p = d.join(name);
    let _ = std::fs::remove_file(&p);
    p
}

/// `SimServer::start` with this frame log (and the robot config as the command's input);
/// the error's text, answered within a second.
fn start_err(log: &std::path::Path, inputs: &[std::path::PathBuf]) -> String {
    let opts = SimOptions {
        log_frames: Some(log.to_path_buf()),
        log_inputs: inputs.to_vec(),
        ..SimOptions::default()
    };
    let (tx, rx) = std::sync::mpsc::channel();
    std::thread::spawn(move || {
        let r = SimServer::start("127.0.0.1:0", opts).map(|_| ());
        let _ = tx.send(r);
    });
    match rx.recv_timeout(Duration::from_secs(2)) {
        Ok(Err(e)) => e.to_string(),
        Ok(Ok(())) => panic!("{}: the simulator started", log.display()),
        Err(_) => panic!("{}: start blocked", log.display()),
    }
}

/// Hostile input II: `--log-frames` equal to `--robot-config` appended every frame (the
/// login token too) to the config, a FIFO blocked `start` before it listened, `/dev/full`
/// dropped every frame silently.
#[test]
fn the_frame_log_is_never_an_input_a_fifo_or_a_device() {
    let config = scratch("robot.toml");
    std::fs::write(&config, "[arm]\n").unwrap();
    let e = start_err(&config, std::slice::from_ref(&config));
    assert_eq!(
        e,
        format!(
            "cannot log frames to {0}: it is the input {0}: refusing to append frames to it",
            config.display()
        )
    );
    assert_eq!(std::fs::read_to_string(&config).unwrap(), "[arm]\n");
    let dir = scratch("logdir");
    std::fs::create_dir_all(&dir).unwrap();
    let e = start_err(&dir, &[]);
    assert!(
        e.ends_with("logdir: it is a folder, not a regular file"),
        "{e}"
    );
    #[cfg(target_os = "linux")]
    {
        let e = start_err(std::path::Path::new("/dev/full"), &[]);
        assert_eq!(
            e,
            "cannot log frames to /dev/full: it is a device, FIFO or socket, not a regular file"
        );
        let fifo = scratch("log.fifo");
        let made = std::process::Command::new("mkfifo").arg(&fifo).status();
        if made.is_ok_and(|s| s.success()) {
            let e = start_err(&fifo, &[]);
            assert!(
                e.ends_with("log.fifo: it is a device, FIFO or socket, not a regular file"),
                "{e}"
            );
        }
    }
    // A regular file is appended to, without the login's token.
    let log = scratch("frames.jsonl");
    std::fs::write(&log, "earlier\n").unwrap();
    let s = SimServer::start(
        "127.0.0.1:0",
        SimOptions {
            log_frames: Some(log.clone()),
            log_inputs: vec![config.clone()],
            ..SimOptions::default()
        },
    )
    .unwrap();
    let mut c = client(&s);
    c.joint_positions("rob1").unwrap();
    drop(c);
    assert_eq!(s.log_error(), None);
    drop(s);
    let text = std::fs::read_to_string(&log).unwrap();
    assert!(
        text.starts_with("earlier\n") && text.contains("getJointPositions"),
        "{text}"
    );
    let token = citrus_robot::aubo::login_token("123456");
    assert!(
        !text.contains(&token) && text.contains("<token not logged>"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(config.parent().unwrap());
}
