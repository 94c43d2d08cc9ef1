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
//!
//! Hostile calls: every parameter is checked against the arm's limits first (`params`),
//! and a move whose closed-form duration is over [`MAX_MOVE_S`] is refused before any
//! sampling (`motion`), each with -AUBO_INVL_ARGUMENT. Planning holds no lock a reader or a
//! stop needs (one planner at a time; a stop that comes while a move is planned drops that
//! move, as it drops the queued ones), and a panic while handling a call is answered as
//! JSON-RPC -32603 on that connection: every call gets a reply, and no call takes down
//! another connection or the server.

mod log;
mod motion;
mod params;

use serde_json::{Value, json};
use std::collections::VecDeque;
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::panic::{AssertUnwindSafe, catch_unwind};
use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::Instant;

use super::frame::{FrameError, MAX_BODY, encode_frame, read_frame, write_frame};
use super::{INTERFACE_VERSION_CODE, codes, login_token};
use crate::arm::AuboI5;
use crate::joints::Joints;
#[cfg(doc)]
use crate::trajectory::plan_move;
use log::FrameLog;
use motion::{ArmState, plan_joint, plan_line};
use params::Call;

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
    /// Where to append every received frame as a JSON line (header hex and body; a login's
    /// token is left out). A regular file or a new one; a folder, FIFO, device or one of
    /// `log_inputs` is refused by [`SimServer::start`]. A write that fails is said once on
    /// stderr and ends the logging ([`SimServer::log_error`]); serving goes on.
    pub log_frames: Option<std::path::PathBuf>,
    /// The command's input files (the robot config), which the frame log must not be.
    pub log_inputs: Vec<std::path::PathBuf>,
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
            log_inputs: Vec::new(),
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
    /// The listening socket could not be opened.
    #[error("{what}: {source}")]
    Io {
        /// What was being opened.
        what: String,
        /// The error.
        source: std::io::Error,
    },
    /// The frame log was refused by the output guard, or could not be opened.
    #[error("cannot log frames to {}: {reason}", path.display())]
    Log {
        /// The frame log.
        path: std::path::PathBuf,
        /// Why.
        reason: String,
    },
}

/// Most moves waiting behind the executing one (more: -AUBO_QUEUE_FULL).
pub const MAX_QUEUED: usize = 64;

/// Longest move accepted, s of simulated time: a move whose closed-form duration is longer
/// (tiny speeds, or rates that underflow) is refused before it is sampled.
pub const MAX_MOVE_S: f64 = 600.0;

struct Shared {
    opts: SimOptions,
    arm: Mutex<ArmState>,
    /// Held while a move is planned, so moves are planned one at a time in the order they
    /// are accepted, without holding `arm`.
    planner: Mutex<()>,
    /// Open connections by number (clones, to shut them down from outside).
    conns: Mutex<Vec<(usize, TcpStream)>>,
    log: Mutex<Option<FrameLog>>,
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

/// A JSON-RPC error the simulator answers with: (code, message).
#[derive(Debug)]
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
        opts.kin
            .limits
            .check_position(&opts.start)
            .map_err(|e| SimError::Option {
                what: "start",
                why: e.to_string(),
            })?;
        let log = match &opts.log_frames {
            Some(p) => Some(FrameLog::open(p, &opts.log_inputs)?),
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
                rest: opts.start,
                motion: None,
                queue: VecDeque::new(),
                next_exec: 1,
                stops: 0,
            }),
            planner: Mutex::new(()),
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

    /// Why the frame log stopped, when a write to it failed (also said once on stderr).
    pub fn log_error(&self) -> Option<String> {
        lock(&self.shared.log)
            .as_ref()
            .and_then(|l| l.error().map(str::to_string))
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
            "body": log::loggable(body),
        });
        w.write(&line.to_string());
    }
}

fn reply(stream: &mut TcpStream, v: &Value) -> bool {
    let body = serde_json::to_vec(v).unwrap_or_default();
    write_frame(stream, &body).is_ok()
}

/// What the connection does after a reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum After {
    Continue,
    HangUp,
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
        let (v, after) = guarded(&body, || handle(sh, &body, &mut logged_in));
        if !reply(&mut stream, &v) || after == After::HangUp {
            let _ = stream.shutdown(Shutdown::Both);
            return;
        }
    }
}

/// What `handle` answers, or a JSON-RPC -32603 reply to the request's id when it panics:
/// the panic ends the call, never the connection or the server.
fn guarded(body: &[u8], handle: impl FnOnce() -> (Value, After)) -> (Value, After) {
    catch_unwind(AssertUnwindSafe(handle)).unwrap_or_else(|panic| {
        let why = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown cause".into());
        let req: Option<Value> = serde_json::from_slice(body).ok();
        let id = req.as_ref().and_then(|r| r.get("id")).cloned();
        let method = req
            .as_ref()
            .and_then(|r| r.get("method"))
            .and_then(Value::as_str)
            .unwrap_or("the call")
            .to_string();
        let v = json!({"jsonrpc": "2.0", "id": id.unwrap_or(Value::Null), "error": {
            "code": codes::INTERNAL_ERROR,
            "message": format!("internal error in {method}: {why}")}});
        (v, After::Continue)
    })
}

/// One frame: a login, or a JSON-RPC call; its reply.
fn handle(sh: &Shared, body: &[u8], logged_in: &mut bool) -> (Value, After) {
    if let Some(rest) = body.strip_prefix(b"__login__\n") {
        let text = String::from_utf8_lossy(rest);
        let mut lines = text.split('\n');
        let (user, token) = (lines.next().unwrap_or(""), lines.next().unwrap_or(""));
        if user == sh.opts.user && token == login_token(&sh.opts.password) {
            *logged_in = true;
            return (
                json!({"jsonrpc": "2.0", "id": null, "result": 0}),
                After::Continue,
            );
        }
        let v = json!({"jsonrpc": "2.0", "id": null, "error": {
            "code": -codes::NO_ACCESS,
            "message": format!("login failed for user {user:?}: wrong user or password")}});
        return (v, After::HangUp);
    }
    let req: Value = match serde_json::from_slice(body) {
        Ok(v) => v,
        Err(e) => {
            let v = json!({"jsonrpc": "2.0", "id": null,
                           "error": {"code": codes::PARSE_ERROR, "message": format!("parse error: {e}")}});
            return (v, After::Continue);
        }
    };
    let id = req.get("id").cloned().unwrap_or(Value::Null);
    let method = req.get("method").and_then(Value::as_str).unwrap_or("");
    let params = req.get("params").cloned().unwrap_or(Value::Null);
    let out = if !*logged_in && method != "SystemInfo.getInterfaceVersionCode" {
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
    (v, After::Continue)
}

fn dispatch(sh: &Shared, method: &str, p: &Value) -> Result<Value, RpcFail> {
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
    let kin = &sh.opts.kin;
    // stopJoint brakes at its `acc`, stopMove at the joints' limit (quick) or half of it;
    // never harder than the joints can.
    let top = kin
        .limits
        .max_acceleration
        .iter()
        .copied()
        .fold(f64::INFINITY, f64::min);
    Ok(match params::parse(call, method, p, kin)? {
        Call::MoveJoint { q, v, a } => {
            return queue_move(sh, |from| {
                plan_joint(kin, from, &q, v, a, sh.opts.min_flange_z)
            });
        }
        Call::MoveLine { pose, v, a } => {
            return queue_move(sh, |from| {
                plan_line(kin, from, &pose, v, a, sh.opts.min_flange_z)
            });
        }
        Call::JointPositions => json!(arm_now(sh).1),
        Call::IsSteady => json!(arm_now(sh).0.motion.is_none()),
        Call::TcpPose => {
            // No tool is configured in the simulator: the TCP is the flange.
            let t = kin.fk(&arm_now(sh).1);
            let (r, pi, y) = t.rotation.euler_angles();
            json!([t.translation.x, t.translation.y, t.translation.z, r, pi, y])
        }
        Call::ExecId => json!(arm_now(sh).0.motion.as_ref().map_or(-1, |m| m.2)),
        Call::QueueSize => json!(arm_now(sh).0.queue.len()),
        Call::StopJoint { acc } => stop(sh, acc.min(top)),
        Call::StopMove { quick } => stop(sh, if quick { top } else { top / 2.0 }),
    })
}

/// The arm, its finished motions retired, and its joints now.
fn arm_now(sh: &Shared) -> (MutexGuard<'_, ArmState>, Joints) {
    let mut arm = lock(&sh.arm);
    let q = arm.joints(sh.opts.time_scale);
    (arm, q)
}

/// Clears the queue and brakes the executing motion at `acc` rad/s^2 (of the fastest joint).
fn stop(sh: &Shared, acc: f64) -> Value {
    let (mut arm, q) = arm_now(sh);
    arm.rest = q;
    arm.queue.clear();
    arm.stops += 1;
    let scale = sh.opts.time_scale;
    let braked = arm.motion.take().and_then(|(m, t0, id)| {
        let t = t0.elapsed().as_secs_f64() * scale;
        m.braked(t, acc).map(|b| (b, Instant::now(), id))
    });
    arm.motion = braked;
    json!(0)
}

/// Plans a move from where the last accepted one ends, without holding the arm's lock, and
/// queues it (or starts it when the arm is at rest).
fn queue_move(
    sh: &Shared,
    plan: impl FnOnce(&Joints) -> Result<motion::Motion, RpcFail>,
) -> Result<Value, RpcFail> {
    let queue_full = || {
        fail(
            -codes::QUEUE_FULL,
            format!("{MAX_QUEUED} moves already queued"),
        )
    };
    let _planning = lock(&sh.planner);
    let (from, stops) = {
        let mut arm = lock(&sh.arm);
        arm.joints(sh.opts.time_scale);
        if arm.queue.len() >= MAX_QUEUED {
            return Err(queue_full());
        }
        (arm.plan_start(), arm.stops)
    };
    let motion = plan(&from)?;
    let mut arm = lock(&sh.arm);
    let q = arm.joints(sh.opts.time_scale);
    if arm.stops != stops {
        // A stop came after this move was sent: it drops it, as it dropped the queued ones.
        return Ok(json!(0));
    }
    // Only a planner adds moves, and this one holds `planner`: the start is still `from`.
    if arm.queue.len() >= MAX_QUEUED {
        return Err(queue_full());
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_panic_while_handling_a_call_is_an_error_reply() {
        let body = br#"{"id":"p1","jsonrpc":"2.0","method":"rob1.RobotState.isSteady"}"#;
        let (v, after) = guarded(body, || panic!("planner bug"));
        assert_eq!(after, After::Continue);
        assert_eq!(v["id"], "p1");
        assert_eq!(v["error"]["code"], -32603);
        assert_eq!(
            v["error"]["message"],
            "internal error in rob1.RobotState.isSteady: planner bug"
        );
        // A formatted panic message, and a body that is not JSON.
        let (v, _) = guarded(b"{x", || panic!("{} of {}", 3, 4));
        assert_eq!(v["id"], Value::Null);
        assert_eq!(v["error"]["message"], "internal error in the call: 3 of 4");
        let ok = || (json!({"result": 0}), After::Continue);
        assert_eq!(guarded(b"", ok).0, json!({"result": 0}));
    }
}
