//! A controller simulator: the simulated Aubo i5 ([`AuboI5`]: kinematics, joint limits;
//! [`plan_move`]: motion over time) served over the AUBO RPC protocol, so that the vendor's
//! SDK and [`super::client::AuboClient`] can log in, read joints, move and see arrival.
//!
//! Methods served (names as pyaubo-sdk 0.24.1 sends them, see [`super`]):
//! `SystemInfo.getInterfaceVersionCode` (also before login, as the SDK calls it in
//! `connect`), `getRobotNames`, `getAxisNames`, `<robot>.RobotState.{getJointPositions,
//! getTcpPose, isSteady}`, `<robot>.MotionControl.{moveJoint, moveLine, getExecId,
//! getQueueSize, stopJoint, stopMove}`. Anything else is JSON-RPC -32601.
//!
//! Motion: a move runs as the synchronized trapezoid of [`plan_move`] at the commanded
//! speed and acceleration (capped at the joint limits), in simulated time = wall time x
//! `time_scale`, so arrival takes real time. A line is a straight flange path, its joints
//! solved by IK every few millimetres. A move sent while another runs is queued (as the
//! controller does; `getQueueSize`) and starts where the one before ends; `getExecId` is
//! the executing move's id. Simplifications: moves do not blend (each is rest-to-rest), and
//! `stopJoint(acc)`/`stopMove` brake along the
//! current joint-space direction (a braking line leaves the Cartesian line by the braking
//! distance's curvature), never past the move's own end.

use serde_json::{Value, json};
use std::collections::VecDeque;
use std::fs::File;
use std::io::{BufWriter, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use super::frame::{FrameError, MAX_BODY, encode_frame, read_frame, write_frame};
use super::{INTERFACE_VERSION_CODE, codes, login_token};
use crate::arm::{AuboI5, joint_distance, pose_from_xyz_rpy};
use crate::joints::{JointLimits, Joints};
use crate::trajectory::{JointMove, Profile, plan_move};

/// How the simulator runs.
#[derive(Debug, Clone)]
pub struct SimOptions {
    /// User name the login must carry.
    pub user: String,
    /// Password the login token must encode.
    pub password: String,
    /// The one robot's name (the SDK's default controller calls it `rob1`).
    pub robot_name: String,
    /// Simulated seconds per wall-clock second (above 1 makes moves arrive sooner).
    pub time_scale: f64,
    /// Joints at start-up, rad (within the limits).
    pub start: Joints,
    /// Where to append every received frame as a JSON line (header hex and body).
    pub log_frames: Option<std::path::PathBuf>,
    /// Lowest flange height a move may pass, m (as the simulated arm's floor limit).
    pub min_flange_z: f64,
    /// The served arm's kinematics and limits (the robot config's `kin`).
    pub kin: AuboI5,
}

impl Default for SimOptions {
    fn default() -> Self {
        SimOptions {
            user: "aubo".into(),
            password: "123456".into(),
            robot_name: "rob1".into(),
            time_scale: 1.0,
            // A raised, bent pose: away from the floor and the wrist singularity.
            start: [0.0, -0.26, 1.74, 0.43, 1.57, 0.0],
            log_frames: None,
            min_flange_z: 0.05,
            kin: AuboI5::default(),
        }
    }
}

/// A simulator that cannot start.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// Bad options.
    #[error("bad simulator option {what}: {why}")]
    Option {
        /// The option.
        what: &'static str,
        /// Why.
        why: String,
    },
    /// The listening socket or the frame log could not be opened.
    #[error("{what}: {source}")]
    Io {
        /// What was being opened.
        what: String,
        /// The error.
        source: std::io::Error,
    },
}

/// A motion being executed: a joint-space move, or a line as joint waypoints on a
/// trapezoidal path parameter.
#[derive(Debug, Clone)]
enum Motion {
    Joint(JointMove),
    Line {
        waypoints: Vec<Joints>,
        duration: f64,
        t_acc: f64,
    },
    /// Braking to rest along `dir` (the fastest joint's |dir| is 1) from speed `speed`
    /// (rad/s of that joint) at `decel` rad/s^2.
    Stop {
        from: Joints,
        dir: Joints,
        speed: f64,
        decel: f64,
    },
}

impl Motion {
    fn duration(&self) -> f64 {
        match self {
            Motion::Joint(m) => m.duration(),
            Motion::Line { duration, .. } => *duration,
            Motion::Stop { speed, decel, .. } => speed / decel,
        }
    }
    fn sample(&self, t: f64) -> Joints {
        match self {
            Motion::Joint(m) => m.sample(t).q,
            Motion::Line {
                waypoints,
                duration,
                t_acc,
            } => {
                let s = trapezoid_s(t, *duration, *t_acc);
                let f = s * (waypoints.len() - 1) as f64;
                let k = (f.floor() as usize).min(waypoints.len() - 2);
                let w = f - k as f64;
                let (a, b) = (waypoints[k], waypoints[k + 1]);
                std::array::from_fn(|i| a[i] + w * (b[i] - a[i]))
            }
            Motion::Stop {
                from,
                dir,
                speed,
                decel,
            } => {
                let t = t.clamp(0.0, speed / decel);
                let u = speed * t - 0.5 * decel * t * t;
                std::array::from_fn(|i| from[i] + dir[i] * u)
            }
        }
    }

    /// The motion that brakes this one at time `t` with deceleration `acc` (rad/s^2 of
    /// the fastest joint), never past this motion's own end; `None` when already at rest.
    fn braked(&self, t: f64, acc: f64) -> Option<Motion> {
        // Joint velocities by central difference: the same for every kind of motion.
        let h = 1e-4;
        let (q0, q1) = (self.sample(t - h), self.sample(t + h));
        let from = self.sample(t);
        let qd: Joints = std::array::from_fn(|i| (q1[i] - q0[i]) / (2.0 * h));
        let (k, speed) = qd
            .iter()
            .map(|v| v.abs())
            .enumerate()
            .fold((0, 0.0), |b, (i, v)| if v > b.1 { (i, v) } else { b });
        if speed < 1e-9 {
            return None;
        }
        let dir: Joints = std::array::from_fn(|i| qd[i] / speed);
        // Brake harder when `acc` would carry the arm past where this motion ends.
        let left = (self.sample(self.duration())[k] - from[k]).abs();
        let decel = if left > 1e-12 {
            acc.max(speed * speed / (2.0 * left))
        } else {
            return None;
        };
        Some(Motion::Stop {
            from,
            dir,
            speed,
            decel,
        })
    }
}

/// Path fraction at time t of a rest-to-rest trapezoid of duration `tt`, ramps `ta`.
fn trapezoid_s(t: f64, tt: f64, ta: f64) -> f64 {
    if tt <= 0.0 || t >= tt {
        return 1.0;
    }
    let t = t.max(0.0);
    let v = 1.0 / (tt - ta);
    let a = v / ta;
    if t < ta {
        0.5 * a * t * t
    } else if t <= tt - ta {
        0.5 * a * ta * ta + v * (t - ta)
    } else {
        let r = tt - t;
        1.0 - 0.5 * a * r * r
    }
}

/// (duration, ramp time) of a trapezoid over `len` at peak `v`, acceleration `a`.
fn trapezoid_timing(len: f64, v: f64, a: f64) -> (f64, f64) {
    if len <= 0.0 {
        return (0.0, 0.0);
    }
    if v * v / a >= len {
        let ta = (len / a).sqrt();
        (2.0 * ta, ta)
    } else {
        (len / v + v / a, v / a)
    }
}

/// Most moves waiting behind the executing one (more: -AUBO_QUEUE_FULL).
pub const MAX_QUEUED: usize = 64;

struct ArmState {
    kin: AuboI5,
    rest: Joints,
    /// The executing motion, when it started, its exec id.
    motion: Option<(Motion, Instant, i64)>,
    /// Moves accepted but not started: each starts where and when the one before ends.
    queue: VecDeque<(Motion, i64)>,
    next_exec: i64,
}

impl ArmState {
    /// Joints now; a finished motion becomes the rest position and starts the next one
    /// at the instant it ended.
    fn joints(&mut self, scale: f64) -> Joints {
        while let Some((m, t0, _)) = &self.motion {
            let t = t0.elapsed().as_secs_f64() * scale;
            if t < m.duration() {
                return m.sample(t);
            }
            self.rest = m.sample(m.duration());
            let ended = *t0 + Duration::from_secs_f64(m.duration() / scale);
            self.motion = self.queue.pop_front().map(|(m, id)| (m, ended, id));
        }
        self.rest
    }

    /// Where the last accepted move ends: the start of the next one.
    fn plan_start(&self) -> Joints {
        let last = self
            .queue
            .back()
            .map(|(m, _)| m)
            .or(self.motion.as_ref().map(|m| &m.0));
        last.map_or(self.rest, |m| m.sample(m.duration()))
    }
}

struct Shared {
    opts: SimOptions,
    arm: Mutex<ArmState>,
    /// Open connections by number (clones, to shut them down from outside).
    conns: Mutex<Vec<(usize, TcpStream)>>,
    log: Mutex<Option<BufWriter<File>>>,
    stop: AtomicBool,
    conn_count: AtomicUsize,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panicked connection thread must not take the simulator down with it.
    m.lock().unwrap_or_else(|e| e.into_inner())
}

/// A running simulator; dropping it stops it.
pub struct SimServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
    accept: Option<JoinHandle<()>>,
}

/// A JSON-RPC error the simulator answers with.
struct RpcFail(i64, String);

fn fail(code: i64, msg: impl Into<String>) -> RpcFail {
    RpcFail(code, msg.into())
}

impl SimServer {
    /// Binds `listen` (port 0 picks a free one; see [`SimServer::addr`]) and serves in
    /// background threads, one per connection.
    pub fn start(listen: &str, opts: SimOptions) -> Result<SimServer, SimError> {
        if !(opts.time_scale > 0.0 && opts.time_scale <= 1000.0) {
            return Err(SimError::Option {
                what: "time_scale",
                why: format!("{} not in (0, 1000]", opts.time_scale),
            });
        }
        let kin = opts.kin.clone();
        kin.limits
            .check_position(&opts.start)
            .map_err(|e| SimError::Option {
                what: "start",
                why: e.to_string(),
            })?;
        let log = match &opts.log_frames {
            Some(p) => Some(BufWriter::new(
                File::options()
                    .create(true)
                    .append(true)
                    .open(p)
                    .map_err(|source| SimError::Io {
                        what: format!("cannot open the frame log {}", p.display()),
                        source,
                    })?,
            )),
            None => None,
        };
        let listener = TcpListener::bind(listen).map_err(|source| SimError::Io {
            what: format!("cannot listen on {listen}"),
            source,
        })?;
        let addr = listener.local_addr().map_err(|source| SimError::Io {
            what: "cannot read the bound address".into(),
            source,
        })?;
        let shared = Arc::new(Shared {
            arm: Mutex::new(ArmState {
                kin,
                rest: opts.start,
                motion: None,
                queue: VecDeque::new(),
                next_exec: 1,
            }),
            opts,
            conns: Mutex::new(Vec::new()),
            log: Mutex::new(log),
            stop: AtomicBool::new(false),
            conn_count: AtomicUsize::new(0),
        });
        let sh = Arc::clone(&shared);
        let accept = std::thread::spawn(move || {
            for stream in listener.incoming() {
                if sh.stop.load(Ordering::SeqCst) {
                    break;
                }
                let Ok(stream) = stream else { continue };
                let n = sh.conn_count.fetch_add(1, Ordering::SeqCst);
                if let Ok(c) = stream.try_clone() {
                    lock(&sh.conns).push((n, c));
                }
                let sh = Arc::clone(&sh);
                std::thread::spawn(move || {
                    serve(&sh, stream, n);
                    lock(&sh.conns).retain(|(k, _)| *k != n);
                });
            }
        });
        Ok(SimServer {
            addr,
            shared,
            accept: Some(accept),
        })
    }

    /// The bound address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Closes every client connection at once (a controller dropping off mid-move); the
    /// server keeps accepting new ones.
    pub fn disconnect_all(&self) {
        for (_, c) in lock(&self.shared.conns).drain(..) {
            let _ = c.shutdown(Shutdown::Both);
        }
    }

    /// The simulated joints now, rad.
    pub fn joints(&self) -> Joints {
        lock(&self.shared.arm).joints(self.shared.opts.time_scale)
    }

    /// Blocks the calling thread while the server runs (the CLI's foreground mode).
    pub fn wait(mut self) {
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

impl Drop for SimServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::SeqCst);
        self.disconnect_all();
        // Wake the blocking accept so its thread sees the stop flag.
        let _ = TcpStream::connect(self.addr);
        if let Some(h) = self.accept.take() {
            let _ = h.join();
        }
    }
}

fn log_frame(sh: &Shared, conn: usize, body: &[u8]) {
    let mut log = lock(&sh.log);
    if let Some(w) = log.as_mut() {
        let header: String = encode_frame(&[])
            .map(|h| {
                let mut h = h;
                h[4..8].copy_from_slice(&(body.len() as u32).to_be_bytes());
                h.iter().map(|b| format!("{b:02x}")).collect()
            })
            .unwrap_or_default();
        let line = json!({
            "conn": conn,
            "header": header,
            "body": String::from_utf8_lossy(body),
        });
        let _ = writeln!(w, "{line}");
        let _ = w.flush();
    }
}

fn reply(stream: &mut TcpStream, v: &Value) -> bool {
    let body = serde_json::to_vec(v).unwrap_or_default();
    write_frame(stream, &body).is_ok()
}

/// One connection: frames in, replies out, until the client leaves or breaks the framing.
fn serve(sh: &Shared, mut stream: TcpStream, conn: usize) {
    let mut logged_in = false;
    loop {
        let body = match read_frame(&mut stream, MAX_BODY) {
            Ok(b) => b,
            Err(FrameError::Closed { .. }) => return,
            Err(e) => {
                // A broken stream cannot be resynchronized: say why, then hang up.
                let _ = reply(
                    &mut stream,
                    &json!({"jsonrpc": "2.0", "id": null,
                            "error": {"code": codes::PARSE_ERROR, "message": e.to_string()}}),
                );
                let _ = stream.shutdown(Shutdown::Both);
                return;
            }
        };
        log_frame(sh, conn, &body);
        if let Some(rest) = body.strip_prefix(b"__login__\n") {
            let text = String::from_utf8_lossy(rest);
            let mut lines = text.split('\n');
            let (user, token) = (lines.next().unwrap_or(""), lines.next().unwrap_or(""));
            if user == sh.opts.user && token == login_token(&sh.opts.password) {
                logged_in = true;
                if !reply(
                    &mut stream,
                    &json!({"jsonrpc": "2.0", "id": null, "result": 0}),
                ) {
                    return;
                }
            } else {
                let _ = reply(
                    &mut stream,
                    &json!({"jsonrpc": "2.0", "id": null, "error": {
                        "code": -codes::NO_ACCESS,
                        "message": format!("login failed for user {user:?}: wrong user or password")}}),
                );
                let _ = stream.shutdown(Shutdown::Both);
                return;
            }
            continue;
        }
        let req: Value = match serde_json::from_slice(&body) {
            Ok(v) => v,
            Err(e) => {
                let v = json!({"jsonrpc": "2.0", "id": null,
                               "error": {"code": codes::PARSE_ERROR, "message": format!("parse error: {e}")}});
                if !reply(&mut stream, &v) {
                    return;
                }
                continue;
            }
        };
        let id = req.get("id").cloned().unwrap_or(Value::Null);
        let method = req.get("method").and_then(Value::as_str).unwrap_or("");
        let params = req.get("params").cloned().unwrap_or(Value::Null);
        let out = if !logged_in && method != "SystemInfo.getInterfaceVersionCode" {
            Err(fail(-codes::NO_ACCESS, format!("{method}: not logged in")))
        } else {
            dispatch(sh, method, &params)
        };
        let v = match out {
            Ok(result) => json!({"jsonrpc": "2.0", "id": id, "result": result}),
            Err(RpcFail(code, message)) => {
                json!({"jsonrpc": "2.0", "id": id, "error": {"code": code, "message": message}})
            }
        };
        if !reply(&mut stream, &v) {
            return;
        }
    }
}

fn num(p: &Value, key: &str) -> Result<f64, RpcFail> {
    p.get(key)
        .and_then(Value::as_f64)
        .filter(|x| x.is_finite())
        .ok_or_else(|| {
            fail(
                codes::INVALID_PARAMS,
                format!("param {key:?} missing or not a finite number"),
            )
        })
}

fn six(p: &Value, key: &str) -> Result<Joints, RpcFail> {
    let v: Vec<f64> = p
        .get(key)
        .and_then(|v| serde_json::from_value(v.clone()).ok())
        .ok_or_else(|| {
            fail(
                codes::INVALID_PARAMS,
                format!("param {key:?} missing or not a list of numbers"),
            )
        })?;
    let q: Joints = v.try_into().map_err(|v: Vec<f64>| {
        fail(
            -codes::INVL_ARGUMENT,
            format!("{key}: {} values, expected 6", v.len()),
        )
    })?;
    if q.iter().any(|x| !x.is_finite()) {
        return Err(fail(
            -codes::INVL_ARGUMENT,
            format!("{key}: values must be finite"),
        ));
    }
    Ok(q)
}

/// Speed and acceleration `(v, a)` of a move call: positive and finite.
fn rates(p: &Value) -> Result<(f64, f64), RpcFail> {
    let (v, a) = (num(p, "v")?, num(p, "a")?);
    if v <= 0.0 || a <= 0.0 {
        return Err(fail(
            -codes::INVL_ARGUMENT,
            format!("v = {v} and a = {a} must be positive"),
        ));
    }
    Ok((v, a))
}

fn dispatch(sh: &Shared, method: &str, p: &Value) -> Result<Value, RpcFail> {
    let scale = sh.opts.time_scale;
    match method {
        "SystemInfo.getInterfaceVersionCode" => return Ok(json!(INTERFACE_VERSION_CODE)),
        "getRobotNames" => return Ok(json!([sh.opts.robot_name])),
        "getAxisNames" => return Ok(json!([])),
        _ => {}
    }
    let Some(call) = method
        .strip_prefix(sh.opts.robot_name.as_str())
        .and_then(|m| m.strip_prefix('.'))
    else {
        return Err(fail(
            codes::METHOD_NOT_FOUND,
            format!("method not found: {method}"),
        ));
    };
    let mut arm = lock(&sh.arm);
    let q = arm.joints(scale);
    match call {
        "RobotState.getJointPositions" => Ok(json!(q)),
        "RobotState.isSteady" => Ok(json!(arm.motion.is_none())),
        "RobotState.getTcpPose" => {
            // No tool is configured in the simulator: the TCP is the flange.
            let t = arm.kin.fk(&q);
            let (r, pi, y) = t.rotation.euler_angles();
            Ok(json!([
                t.translation.x,
                t.translation.y,
                t.translation.z,
                r,
                pi,
                y
            ]))
        }
        "MotionControl.getExecId" => Ok(json!(arm.motion.as_ref().map_or(-1, |m| m.2))),
        "MotionControl.stopJoint" | "MotionControl.stopMove" => {
            // stopJoint brakes at its `acc`; stopMove at the joints' limit (quick) or
            // half of it.
            let l = arm.kin.limits.max_acceleration;
            let top = l.iter().copied().fold(f64::INFINITY, f64::min);
            let acc = if call == "MotionControl.stopJoint" {
                let acc = num(p, "acc")?;
                if acc <= 0.0 {
                    return Err(fail(
                        -codes::INVL_ARGUMENT,
                        format!("acc = {acc} must be positive"),
                    ));
                }
                acc.min(top)
            } else if p.get("quick").and_then(Value::as_bool).unwrap_or(true) {
                top
            } else {
                top / 2.0
            };
            arm.rest = q;
            arm.queue.clear();
            let braked = arm.motion.take().and_then(|(m, t0, id)| {
                let t = t0.elapsed().as_secs_f64() * scale;
                m.braked(t, acc).map(|b| (b, Instant::now(), id))
            });
            arm.motion = braked;
            Ok(json!(0))
        }
        "MotionControl.getQueueSize" => Ok(json!(arm.queue.len())),
        "MotionControl.moveJoint" | "MotionControl.moveLine" => {
            let (v, a) = rates(p)?;
            if arm.queue.len() >= MAX_QUEUED {
                return Err(fail(
                    -codes::QUEUE_FULL,
                    format!("{MAX_QUEUED} moves already queued"),
                ));
            }
            let from = arm.plan_start();
            let motion = if call == "MotionControl.moveJoint" {
                plan_joint(&arm.kin, &from, &six(p, "q")?, v, a, sh.opts.min_flange_z)?
            } else {
                plan_line(
                    &arm.kin,
                    &from,
                    &six(p, "pose")?,
                    v,
                    a,
                    sh.opts.min_flange_z,
                )?
            };
            let id = arm.next_exec;
            arm.next_exec += 1;
            if arm.motion.is_none() {
                arm.rest = q;
                arm.motion = Some((motion, Instant::now(), id));
            } else {
                arm.queue.push_back((motion, id));
            }
            Ok(json!(0))
        }
        _ => Err(fail(
            codes::METHOD_NOT_FOUND,
            format!("method not found: {method}"),
        )),
    }
}

fn plan_joint(
    kin: &AuboI5,
    q: &Joints,
    target: &Joints,
    v: f64,
    a: f64,
    floor: f64,
) -> Result<Motion, RpcFail> {
    let bad = |e: String| fail(-codes::INVL_ARGUMENT, e);
    kin.limits
        .check_position(target)
        .map_err(|e| bad(format!("target {e}")))?;
    let l = &kin.limits;
    let lim = JointLimits {
        max_velocity: std::array::from_fn(|i| v.min(l.max_velocity[i])),
        max_acceleration: std::array::from_fn(|i| a.min(l.max_acceleration[i])),
        ..*l
    };
    let mv = plan_move(q, target, &lim, Profile::Trapezoidal).map_err(|e| bad(e.to_string()))?;
    kin.check_move(&mv, floor).map_err(|e| bad(e.to_string()))?;
    Ok(Motion::Joint(mv))
}

fn plan_line(
    kin: &AuboI5,
    q: &Joints,
    pose: &Joints,
    v: f64,
    a: f64,
    floor: f64,
) -> Result<Motion, RpcFail> {
    let start = kin.fk(q);
    let end = pose_from_xyz_rpy([pose[0], pose[1], pose[2]], [pose[3], pose[4], pose[5]]);
    let len = (end.translation.vector - start.translation.vector).norm();
    let ang = start.rotation.angle_to(&end.rotation);
    // Waypoints every 5 mm and 1 degree: dense enough that the joints between two are a
    // straight interpolation of the flange path to well under a millimetre.
    let n = ((len / 0.005).max(ang / 1f64.to_radians()).ceil() as usize).clamp(1, 5000);
    let mut waypoints = vec![*q];
    let mut prev = *q;
    for k in 1..=n {
        let s = k as f64 / n as f64;
        let pose_k = start.lerp_slerp(&end, s);
        let qk = kin.ik(&pose_k, &prev).map_err(|e| {
            fail(
                -codes::IK_NO_SOLU,
                format!("line leaves the workspace at {:.0}%: {e}", s * 100.0),
            )
        })?;
        if joint_distance(&qk, &prev) > 0.2 {
            return Err(fail(
                -codes::IK_NO_SOLU,
                format!(
                    "line passes a singularity at {:.0}% (joint jump)",
                    s * 100.0
                ),
            ));
        }
        if kin.fk(&qk).translation.z < floor {
            return Err(fail(
                -codes::INVL_ARGUMENT,
                format!("line goes below the floor limit {floor} m"),
            ));
        }
        waypoints.push(qk);
        prev = qk;
    }
    // The path at v m/s (or v rad/s for a pure rotation), slowed until no joint outruns its
    // limit: a trapezoid's peak rate is at most twice its mean, so twice the time each
    // segment needs at full joint speed is enough.
    let (path, v, a) = if len > 1e-9 { (len, v, a) } else { (ang, v, a) };
    let (mut duration, mut t_acc) = trapezoid_timing(path, v, a);
    let l = &kin.limits;
    let t_joint: f64 = waypoints
        .windows(2)
        .map(|w| {
            (0..6)
                .map(|i| (w[1][i] - w[0][i]).abs() / l.max_velocity[i])
                .fold(0.0, f64::max)
        })
        .sum::<f64>()
        * 2.0;
    if t_joint > duration {
        t_acc *= t_joint / duration.max(1e-12);
        duration = t_joint;
        t_acc = t_acc.min(duration / 2.0);
    }
    if duration <= 0.0 {
        duration = 0.0;
        t_acc = 0.0;
    }
    Ok(Motion::Line {
        waypoints,
        duration,
        t_acc,
    })
}
