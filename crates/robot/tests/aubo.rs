//! The AUBO RPC client and controller simulator, against each other and against the vendor
//! SDK (pyaubo-sdk 0.24.1) when Python has it (`CITRUS_PYTHON`, default `python3`); the SDK
//! tests skip with a message otherwise. All traffic is to 127.0.0.1, on ports picked by the OS.

use serde_json::{Value, json};
use std::io::{Read, Write};
use std::net::TcpListener;
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use citrus_robot::arm::{AuboI5, pose_from_xyz_rpy};
use citrus_robot::aubo::client::{AuboClient, AuboError, ClientOptions};
use citrus_robot::aubo::sim::{SimOptions, SimServer};
use citrus_robot::joints::{JointLimits, LimitError};
use citrus_robot::trajectory::{Profile, plan_move};

const TARGET: [f64; 6] = [0.3, -0.1, 1.5, 0.3, 1.4, 0.2];

fn sim(scale: f64, log: Option<PathBuf>) -> SimServer {
    let opts = SimOptions {
        time_scale: scale,
        log_frames: log,
        ..SimOptions::default()
    };
    SimServer::start("127.0.0.1:0", opts).unwrap()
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

fn temp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("citrus-aubo-{}-{name}", std::process::id()));
    let _ = std::fs::remove_file(&p);
    p
}

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

/// The expected wall time of a moveJoint(q, a, v) from `start` at `scale`.
fn expected_s(start: &[f64; 6], a: f64, v: f64, scale: f64) -> f64 {
    let l = JointLimits::AUBO_I5;
    let lim = JointLimits {
        max_velocity: l.max_velocity.map(|x| x.min(v)),
        max_acceleration: l.max_acceleration.map(|x| x.min(a)),
        ..l
    };
    plan_move(start, &TARGET, &lim, Profile::Trapezoidal)
        .unwrap()
        .duration()
        / scale
}

#[test]
fn rust_client_logs_in_moves_and_sees_arrival() {
    let s = sim(4.0, None);
    let mut c = client(&s);
    assert_eq!(c.interface_version, 24000);
    assert_eq!(c.robot_names().unwrap(), vec!["rob1".to_string()]);
    let start = c.joint_positions("rob1").unwrap();
    assert_eq!(start, SimOptions::default().start);
    let t0 = Instant::now();
    c.move_joint("rob1", &TARGET, 1.2, 0.8).unwrap();
    assert_ne!(c.exec_id("rob1").unwrap(), -1, "the move must take time");
    let mid = c.joint_positions("rob1").unwrap();
    assert!(max_diff(&mid, &TARGET) > 1e-3, "arrived at once: {mid:?}");
    let end = c.wait_arrival("rob1", Duration::from_secs(10)).unwrap();
    let took = t0.elapsed().as_secs_f64();
    let want = expected_s(&start, 1.2, 0.8, 4.0);
    assert!(max_diff(&end, &TARGET) < 1e-9, "{end:?}");
    // Arrival takes the planned time (plus polling and scheduling slack).
    assert!(
        took > want * 0.95 && took < want + 2.0,
        "took {took} s, planned {want} s"
    );
    c.stop_joint("rob1", 2.0).unwrap();
    c.stop_move("rob1", true, true).unwrap();
    c.disconnect();
}

#[test]
fn move_line_follows_a_straight_flange_path() {
    let s = sim(2.0, None);
    let mut c = client(&s);
    let kin = AuboI5::default();
    let q0 = c.joint_positions("rob1").unwrap();
    let p0 = kin.fk(&q0);
    let (r, p, y) = p0.rotation.euler_angles();
    let a = p0.translation.vector;
    let b = a + nalgebra::Vector3::new(0.0, 0.08, -0.05);
    let pose = [b.x, b.y, b.z, r, p, y];
    c.move_line("rob1", &pose, 1.0, 0.1).unwrap();
    let mut worst = 0.0f64;
    let mut samples = 0;
    while c.exec_id("rob1").unwrap() != -1 {
        let x = kin.fk(&s.joints()).translation.vector;
        // Distance of the flange from the segment a-b.
        let t = ((x - a).dot(&(b - a)) / (b - a).norm_squared()).clamp(0.0, 1.0);
        worst = worst.max((x - (a + t * (b - a))).norm());
        samples += 1;
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        samples > 5,
        "the line arrived too fast to observe ({samples} samples)"
    );
    assert!(worst < 1e-3, "flange {worst} m off the line");
    let end = kin.fk(&c.joint_positions("rob1").unwrap());
    let target = pose_from_xyz_rpy([b.x, b.y, b.z], [r, p, y]);
    assert!((end.translation.vector - target.translation.vector).norm() < 1e-6);
}

#[test]
fn targets_outside_the_limits_are_refused_on_both_ends() {
    let log = temp("refuse.jsonl");
    let s = sim(10.0, Some(log.clone()));
    let mut c = client(&s);
    let out = [0.0, 0.0, 3.5, 0.0, 0.0, 0.0];
    // The client refuses before sending ...
    let e = c.move_joint("rob1", &out, 1.2, 0.8).unwrap_err();
    assert!(
        matches!(e, AuboError::Limit(LimitError::Position { joint: 3, .. })),
        "{e}"
    );
    assert!(matches!(
        c.move_joint("rob1", &TARGET, 1.2, f64::NAN),
        Err(AuboError::BadArgument { what: "speed", .. })
    ));
    let far = [3.0, 0.0, 0.5, 0.0, 1.57, 0.0];
    let e = c.move_line("rob1", &far, 1.0, 0.1).unwrap_err();
    assert!(matches!(e, AuboError::Unreachable(_)), "{e}");
    // Within the joint limits but with the flange under the floor (folded down): refused.
    let low = [0.0, 2.5, 0.0, 0.0, 0.0, 0.0];
    JointLimits::AUBO_I5.check_position(&low).unwrap();
    assert!(AuboI5::default().fk(&low).translation.z < 0.05);
    let e = c.move_joint("rob1", &low, 1.2, 0.8).unwrap_err();
    assert!(e.to_string().contains("floor"), "{e}");
    let logged = std::fs::read_to_string(&log).unwrap();
    assert!(
        !logged.contains("moveJoint") && !logged.contains("moveLine"),
        "{logged}"
    );
    // ... and the simulator answers the vendor's code when a target gets through anyway.
    let p = json!({"a": 1.2, "blend_radius": 0.0, "duration": 0.0, "q": out, "v": 0.8});
    let e = c.call("rob1.MotionControl.moveJoint", Some(p)).unwrap_err();
    match e {
        AuboError::Rpc { code, message, .. } => {
            assert_eq!(code, -5, "-AUBO_INVL_ARGUMENT");
            assert!(message.contains("J3"), "{message}");
        }
        e => panic!("{e}"),
    }
    let p = json!({"a": 1.0, "blend_radius": 0.0, "duration": 0.0, "pose": far, "v": 0.1});
    let e = c.call("rob1.MotionControl.moveLine", Some(p)).unwrap_err();
    assert!(matches!(e, AuboError::Rpc { code: -27, .. }), "{e}");
    let e = c.call("rob1.MotionControl.teleport", None).unwrap_err();
    assert!(matches!(e, AuboError::Rpc { code: -32601, .. }), "{e}");
    // Nothing was moved by the refused calls: the arm starts from where it was.
    assert_eq!(
        c.joint_positions("rob1").unwrap(),
        SimOptions::default().start
    );
    c.move_joint("rob1", &TARGET, 1.2, 0.8).unwrap();
    let end = c.wait_arrival("rob1", Duration::from_secs(10)).unwrap();
    assert!(max_diff(&end, &TARGET) < 1e-9);
    let _ = std::fs::remove_file(&log);
}

#[test]
fn moves_sent_during_a_move_are_queued() {
    let s = sim(4.0, None);
    let mut c = client(&s);
    let start = c.joint_positions("rob1").unwrap();
    let t0 = Instant::now();
    c.move_joint("rob1", &TARGET, 1.2, 0.8).unwrap();
    c.move_joint("rob1", &start, 2.0, 1.0).unwrap();
    let first = c.exec_id("rob1").unwrap();
    let queued = c.call("rob1.MotionControl.getQueueSize", None).unwrap();
    assert_eq!(queued, 1);
    // The second move runs after the first, from the first's end.
    let mut ids = vec![first];
    while Instant::now() < t0 + Duration::from_secs(10) {
        let id = c.exec_id("rob1").unwrap();
        if id == -1 {
            break;
        }
        if ids.last() != Some(&id) {
            ids.push(id);
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(ids, [first, first + 1]);
    let took = t0.elapsed().as_secs_f64();
    let back = {
        let l = JointLimits::AUBO_I5;
        let lim = JointLimits {
            max_velocity: l.max_velocity.map(|x| x.min(1.0)),
            max_acceleration: l.max_acceleration.map(|x| x.min(2.0)),
            ..l
        };
        plan_move(&TARGET, &start, &lim, Profile::Trapezoidal)
            .unwrap()
            .duration()
            / 4.0
    };
    let want = expected_s(&start, 1.2, 0.8, 4.0) + back;
    assert!(
        took > want * 0.95 && took < want + 2.0,
        "took {took} s, planned {want} s"
    );
    assert!(max_diff(&c.joint_positions("rob1").unwrap(), &start) < 1e-9);
}

#[test]
fn wrong_password_and_calls_before_login_are_refused() {
    let s = sim(1.0, None);
    let addr = s.addr().to_string();
    let mut c = AuboClient::connect(&addr, AuboI5::default(), ClientOptions::default()).unwrap();
    // Before login only the interface version (sent by connect) is answered.
    let e = c.robot_names().unwrap_err();
    assert!(matches!(e, AuboError::Rpc { code: -7, .. }), "{e}");
    let e = c.login("aubo", "654321").unwrap_err();
    match &e {
        AuboError::LoginRejected { code, message, .. } => {
            assert_eq!(*code, -7, "-AUBO_NO_ACCESS");
            assert!(message.contains("wrong user or password"), "{message}");
        }
        e => panic!("{e}"),
    }
    // The connection is not used again after a refused login.
    assert!(matches!(c.robot_names(), Err(AuboError::Broken(_))));
    let mut c = AuboClient::connect(&addr, AuboI5::default(), ClientOptions::default()).unwrap();
    let e = c.login("root", "123456").unwrap_err();
    assert!(matches!(e, AuboError::LoginRejected { .. }), "{e}");
}

#[test]
fn controller_closing_mid_move_is_connection_lost() {
    let s = sim(1.0, None);
    let mut c = client(&s);
    c.move_joint("rob1", &TARGET, 1.2, 0.8).unwrap();
    std::thread::sleep(Duration::from_millis(50));
    s.disconnect_all();
    let t0 = Instant::now();
    let e = c.wait_arrival("rob1", Duration::from_secs(10)).unwrap_err();
    assert!(matches!(e, AuboError::ConnectionLost { .. }), "{e}");
    assert!(t0.elapsed() < Duration::from_secs(1), "noticed late");
    assert!(matches!(
        c.stop_move("rob1", true, true),
        Err(AuboError::Broken(_))
    ));
    // A new connection can stop the arm.
    let mut c = client(&s);
    c.stop_move("rob1", true, true).unwrap();
    let q = c.wait_arrival("rob1", Duration::from_secs(1)).unwrap();
    assert!(max_diff(&q, &TARGET) > 1e-3, "stopped short of the target");
}

#[test]
fn stop_joint_brakes_a_move_to_rest() {
    let s = sim(1.0, None);
    let mut c = client(&s);
    let start = c.joint_positions("rob1").unwrap();
    c.move_joint("rob1", &TARGET, 1.2, 0.8).unwrap();
    // 0.5 s into the ramp (1.2 rad/s^2, capped at 0.8 rad/s) the fastest joint runs at
    // about 0.6 rad/s; braking at 2 rad/s^2 takes about 0.3 s over about 0.09 rad.
    std::thread::sleep(Duration::from_millis(500));
    let before = c.joint_positions("rob1").unwrap();
    c.stop_joint("rob1", 2.0).unwrap();
    assert_ne!(c.exec_id("rob1").unwrap(), -1, "braking takes time");
    let t0 = Instant::now();
    let end = c.wait_arrival("rob1", Duration::from_secs(5)).unwrap();
    let took = t0.elapsed().as_secs_f64();
    assert!(took > 0.15 && took < 1.5, "braked in {took} s");
    // J1 moves farthest (0 -> 0.3 rad), so it is the joint braked at 2 rad/s^2: over at
    // most v^2 / (2 acc).
    let after = (end[0] - before[0]).abs();
    assert!(
        after > 0.01 && after < 0.8 * 0.8 / 4.0 + 1e-3,
        "braked over {after} rad"
    );
    assert!(max_diff(&end, &TARGET) > 1e-3, "reached the target anyway");
    // Braking keeps to the move's line in joint space.
    let frac = (end[0] - start[0]) / (TARGET[0] - start[0]);
    for i in 0..6 {
        let on_line = start[i] + frac * (TARGET[i] - start[i]);
        assert!((end[i] - on_line).abs() < 1e-6, "J{} off the line", i + 1);
    }
    std::thread::sleep(Duration::from_millis(50));
    assert_eq!(
        c.joint_positions("rob1").unwrap(),
        end,
        "still moving after the stop"
    );
    let e = c.call("rob1.MotionControl.stopJoint", Some(json!({"acc": -1.0})));
    assert!(matches!(e, Err(AuboError::Rpc { code: -5, .. })), "{e:?}");
}

/// A fake controller answering the first frame with `reply` (raw bytes), or never.
fn fake_controller(reply: Option<Vec<u8>>) -> (String, std::thread::JoinHandle<()>) {
    let l = TcpListener::bind("127.0.0.1:0").unwrap();
    let addr = l.local_addr().unwrap().to_string();
    let h = std::thread::spawn(move || {
        let (mut s, _) = l.accept().unwrap();
        let mut h = [0u8; 8];
        s.read_exact(&mut h).unwrap();
        let n = u32::from_be_bytes([h[4], h[5], h[6], h[7]]) as usize;
        let mut body = vec![0u8; n];
        s.read_exact(&mut body).unwrap();
        match reply {
            // "JSON:" + a body in which {ID} becomes the request's id, framed here.
            Some(r) if r.starts_with(b"JSON:") => {
                let req: Value = serde_json::from_slice(&body).unwrap();
                let id = req["id"].as_str().unwrap();
                let text = String::from_utf8(r[5..].to_vec())
                    .unwrap()
                    .replace("{ID}", id);
                let mut f = b"SOF\x01".to_vec();
                f.extend_from_slice(&(text.len() as u32).to_be_bytes());
                f.extend_from_slice(text.as_bytes());
                let _ = s.write_all(&f);
            }
            // "TRICKLE:" + bytes sent one per 100 ms.
            Some(r) if r.starts_with(b"TRICKLE:") => {
                for b in &r[8..] {
                    if s.write_all(&[*b]).is_err() {
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(100));
                }
            }
            Some(r) => {
                let _ = s.write_all(&r);
            }
            // Silent past the client's 300 ms timeout.
            None => std::thread::sleep(Duration::from_millis(450)),
        }
    });
    (addr, h)
}

#[test]
fn bad_replies_are_typed_errors() {
    let opts = ClientOptions {
        request_timeout: Duration::from_millis(300),
        ..ClientOptions::default()
    };
    let connect = |reply: Option<Vec<u8>>| {
        let (addr, h) = fake_controller(reply);
        let r = AuboClient::connect(&addr, AuboI5::default(), opts).map(|_| ());
        h.join().unwrap();
        r.unwrap_err()
    };
    let e = connect(Some(b"HTTP/1.1 400 Bad Request\r\n\r\n".to_vec()));
    assert!(matches!(e, AuboError::BadFrame { .. }), "{e}");
    assert!(e.to_string().contains("SOF"), "{e}");
    // A 4 GiB length field: an error, never an allocation.
    let e = connect(Some(b"SOF\x01\xff\xff\xff\xff".to_vec()));
    assert!(e.to_string().contains("limit"), "{e}");
    let mut f = b"SOF\x01\x00\x00\x00\x05".to_vec();
    f.extend_from_slice(b"hello");
    let e = connect(Some(f));
    assert!(matches!(e, AuboError::BadJson { .. }), "{e}");
    let e = connect(Some(b"SOF\x01\x00\x00\x01\x00{\"jsonrpc\"".to_vec()));
    assert!(matches!(e, AuboError::ConnectionLost { .. }), "{e}");
    let version = |code: i64| format!(r#"JSON:{{"id":"{{ID}}","jsonrpc":"2.0","result":{code}}}"#);
    let e = connect(Some(version(30000).into_bytes()));
    assert!(matches!(e, AuboError::Version { got: 30000 }), "{e}");
    let e = connect(Some(version(24000).replace("{ID}", "other").into_bytes()));
    assert!(
        matches!(e, AuboError::BadJson { .. }),
        "reply to another id: {e}"
    );
    let e = connect(Some(b"JSON:{\"id\":\"{ID}\",\"result\":24000}".to_vec()));
    assert!(
        matches!(e, AuboError::BadJson { .. }),
        "no jsonrpc member: {e}"
    );
    let (addr, h) = fake_controller(Some(version(24003).into_bytes()));
    let c = AuboClient::connect(&addr, AuboI5::default(), opts).unwrap();
    assert_eq!(c.interface_version, 24003, "a patch release is accepted");
    h.join().unwrap();
    // A reply trickling in byte by byte still has to arrive within the request timeout.
    let t0 = Instant::now();
    let e = connect(Some(b"TRICKLE:SOF\x01\x00\x00\x00\x02{}".to_vec()));
    assert!(matches!(e, AuboError::Timeout { .. }), "{e}");
    assert!(
        t0.elapsed() < Duration::from_millis(1500),
        "{:?}",
        t0.elapsed()
    );
    let t0 = Instant::now();
    let e = connect(None);
    assert!(matches!(e, AuboError::Timeout { .. }), "{e}");
    assert!(t0.elapsed() >= Duration::from_millis(300));
    let e = AuboClient::connect("127.0.0.1:1", AuboI5::default(), opts).map(|_| ());
    assert!(matches!(e, Err(AuboError::Connect { .. })));
}

/// One raw frame to the simulator and its reply (None when it hung up instead).
fn raw_exchange(s: &mut std::net::TcpStream, bytes: &[u8]) -> Option<Value> {
    s.write_all(bytes).unwrap();
    let mut h = [0u8; 8];
    s.read_exact(&mut h).ok()?;
    assert_eq!(&h[..4], b"SOF\x01");
    let mut body = vec![0u8; u32::from_be_bytes([h[4], h[5], h[6], h[7]]) as usize];
    s.read_exact(&mut body).ok()?;
    Some(serde_json::from_slice(&body).unwrap())
}

#[test]
fn simulator_answers_bad_frames_and_survives() {
    let s = sim(1.0, None);
    let mut raw = std::net::TcpStream::connect(s.addr()).unwrap();
    raw.set_read_timeout(Some(Duration::from_secs(2))).unwrap();
    // A body that is not JSON: a parse error, and the connection stays usable.
    let r = raw_exchange(&mut raw, b"SOF\x01\x00\x00\x00\x03{x}").unwrap();
    assert_eq!(r["error"]["code"], -32700, "{r}");
    let call = br#"{"id":"a","jsonrpc":"2.0","method":"SystemInfo.getInterfaceVersionCode"}"#;
    let mut f = b"SOF\x01".to_vec();
    f.extend_from_slice(&(call.len() as u32).to_be_bytes());
    f.extend_from_slice(call);
    let r = raw_exchange(&mut raw, &f).unwrap();
    assert_eq!(
        (&r["id"], &r["result"]),
        (&json!("a"), &json!(24000)),
        "{r}"
    );
    // A 4 GiB length field: refused without allocating, then the simulator hangs up.
    let r = raw_exchange(&mut raw, b"SOF\x01\xff\xff\xff\xff").unwrap();
    assert_eq!(r["error"]["code"], -32700, "{r}");
    assert!(
        r["error"]["message"].as_str().unwrap().contains("limit"),
        "{r}"
    );
    let mut rest = Vec::new();
    assert_eq!(raw.read_to_end(&mut rest).unwrap(), 0, "connection closed");
    // Other clients are unaffected.
    let mut c = client(&s);
    assert_eq!(c.robot_names().unwrap(), ["rob1"]);
}

/// The Python with pyaubo-sdk, or None after telling the log why the test skips.
fn sdk_python(test: &str) -> Option<String> {
    let py = std::env::var("CITRUS_PYTHON").unwrap_or_else(|_| "python3".into());
    match Command::new(&py).args(["-c", "import pyaubo_sdk"]).output() {
        Ok(o) if o.status.success() => Some(py),
        _ => {
            citrus_core::skip_test(
                test,
                &format!(
                    "`{py} -c \"import pyaubo_sdk\"` fails (pip install pyaubo-sdk==0.24.1, or set CITRUS_PYTHON)"
                ),
            );
            None
        }
    }
}

/// A flange pose a straight line reaches from the simulator's start joints: 5 cm lower.
fn line_pose() -> [f64; 6] {
    let t = AuboI5::default().fk(&SimOptions::default().start);
    let (r, p, y) = t.rotation.euler_angles();
    let x = t.translation.vector;
    [x.x, x.y, x.z - 0.05, r, p, y]
}

fn run_sdk(py: &str, port: u16, scenario: &str) -> Value {
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/aubo/sdk_drive.py");
    let out = Command::new(py)
        .args([
            script,
            &port.to_string(),
            scenario,
            &json!(TARGET).to_string(),
            &json!(line_pose()).to_string(),
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{scenario}: {stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_str(stdout.lines().last().unwrap_or("")).unwrap()
}

fn floats(v: &Value) -> Vec<f64> {
    serde_json::from_value(v.clone()).unwrap()
}

#[test]
fn vendor_sdk_drives_the_simulator() {
    let Some(py) = sdk_python("vendor_sdk_drives_the_simulator") else {
        return;
    };
    let s = sim(4.0, None);
    let r = run_sdk(&py, s.addr().port(), "move");
    assert_eq!(r["connect"], 0, "{r}");
    assert_eq!(r["login"], 0, "{r}");
    assert_eq!(r["names"], json!(["rob1"]));
    let start = floats(&r["start"]);
    assert_eq!(start, SimOptions::default().start);
    assert_eq!(r["move"], 0);
    assert_ne!(r["exec_id_after_move"], -1);
    assert!(max_diff(&floats(&r["end"]), &TARGET) < 1e-9, "{r}");
    assert_eq!(r["steady"], true);
    let want = expected_s(&start.try_into().unwrap(), 1.2, 0.8, 4.0);
    let took = r["arrival_s"].as_f64().unwrap();
    assert!(
        took > want * 0.95 && took < want + 2.0,
        "took {took} s, planned {want} s"
    );
    let err = r["out_of_limits_error"].as_str().unwrap_or_default();
    assert!(err.contains("-5") && err.contains("J3"), "{r}");
}

#[test]
fn vendor_sdk_with_a_wrong_password_cannot_call() {
    let Some(py) = sdk_python("vendor_sdk_with_a_wrong_password_cannot_call") else {
        return;
    };
    let s = sim(1.0, None);
    let r = run_sdk(&py, s.addr().port(), "bad_login");
    assert_eq!(r["connect"], 0, "{r}");
    // The simulator answered -7 and closed the connection; the SDK's login (which calls
    // getRobotNames itself) then raises.
    let err = r["login_error"].as_str().unwrap_or_default();
    assert!(err.contains("getRobotNames"), "{r}");
}

/// The frames of one connection in a frame log, as (header hex, body with the id blanked).
fn frames(log: &str, conn: u64) -> Vec<(String, String, String)> {
    log.lines()
        .map(|l| serde_json::from_str::<Value>(l).unwrap())
        .filter(|v| v["conn"] == conn)
        .map(|v| {
            let body = v["body"].as_str().unwrap().to_string();
            let (method, blank) = match serde_json::from_str::<Value>(&body) {
                Ok(mut j) => {
                    j["id"] = json!("X".repeat(18));
                    (
                        j["method"].as_str().unwrap_or("").to_string(),
                        serde_json::to_string(&j).unwrap(),
                    )
                }
                Err(_) => (body.lines().next().unwrap_or("").to_string(), body.clone()),
            };
            (method, v["header"].as_str().unwrap().to_string(), blank)
        })
        .collect()
}

#[test]
fn sdk_and_rust_frames_match() {
    let Some(py) = sdk_python("sdk_and_rust_frames_match") else {
        return;
    };
    let log = temp("frames.jsonl");
    let s = sim(1.0, Some(log.clone()));
    // Connection 0: the SDK; connection 1: ours, the same calls with the same arguments.
    let r = run_sdk(&py, s.addr().port(), "frames");
    assert_eq!((&r["move"], &r["move_line"]), (&json!(0), &json!(0)), "{r}");
    let mut c = client(&s);
    c.robot_names().unwrap();
    c.joint_positions("rob1").unwrap();
    c.move_joint("rob1", &TARGET, 1.2, 0.8).unwrap();
    c.exec_id("rob1").unwrap();
    c.stop_joint("rob1", 2.0).unwrap();
    c.stop_move("rob1", true, true).unwrap();
    c.move_line("rob1", &line_pose(), 1.0, 0.1).unwrap();
    c.stop_move("rob1", true, true).unwrap();
    drop(c);
    drop(s);
    let text = std::fs::read_to_string(&log).unwrap();
    let (sdk, ours) = (frames(&text, 0), frames(&text, 1));
    let methods: Vec<&str> = ours.iter().map(|f| f.0.as_str()).collect();
    assert_eq!(
        methods,
        [
            "SystemInfo.getInterfaceVersionCode",
            "__login__",
            "getRobotNames",
            "rob1.RobotState.getJointPositions",
            "rob1.MotionControl.moveJoint",
            "rob1.MotionControl.getExecId",
            "rob1.MotionControl.stopJoint",
            "rob1.MotionControl.stopMove",
            "rob1.RobotState.getJointPositions",
            "rob1.MotionControl.moveLine",
            "rob1.MotionControl.stopMove",
        ]
    );
    for f in &ours {
        // Same header bytes (magic, version, length) and same body but for the id value.
        let theirs = sdk
            .iter()
            .find(|g| g.0 == f.0)
            .unwrap_or_else(|| panic!("SDK sent no {}", f.0));
        assert_eq!(f.1, theirs.1, "header of {}", f.0);
        assert_eq!(f.2, theirs.2, "body of {}", f.0);
    }
    // The SDK's only extra frame is getAxisNames, sent by getRobotInterface.
    let extra: Vec<&str> = sdk
        .iter()
        .map(|f| f.0.as_str())
        .filter(|m| !methods.contains(m))
        .collect();
    assert_eq!(extra, ["getAxisNames"]);
    let _ = std::fs::remove_file(&log);
}
