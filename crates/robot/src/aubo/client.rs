//! A client of the AUBO RPC interface speaking what pyaubo-sdk 0.24.1's `RpcClient` sends
//! (see [`super`] for what was verified): connect (with the interface-version call the SDK
//! makes), login, robot names, joints, moveJoint / moveLine, arrival, stopJoint / stopMove.
//! Every target is checked against the arm's joint limits (and, for a line, its reachable
//! workspace) before it is sent.

use serde_json::{Value, json};
use std::io::Write;
use std::net::{SocketAddr, TcpStream, ToSocketAddrs};
use std::time::{Duration, Instant};

use super::frame::{FrameError, MAX_BODY, read_frame, write_frame};
use super::{INTERFACE_VERSION_CODE, login_body};
use crate::arm::{ArmError, AuboI5, pose_from_xyz_rpy};
use crate::joints::{Joints, LimitError};

/// Why a call to the controller failed.
#[derive(Debug, thiserror::Error)]
pub enum AuboError {
    /// The TCP connection could not be opened.
    #[error("cannot connect to the AUBO controller at {addr}: {source}")]
    Connect {
        /// The address tried.
        addr: String,
        /// The socket error.
        source: std::io::Error,
    },
    /// A malformed frame (bad magic, version or length) in a reply.
    #[error("bad frame from the controller during {during}: {source}")]
    BadFrame {
        /// The call waiting for the reply.
        during: String,
        /// What was wrong.
        source: FrameError,
    },
    /// A reply that is not the JSON-RPC 2.0 answer to the call.
    #[error("bad JSON-RPC reply to {during}: {detail}")]
    BadJson {
        /// The call.
        during: String,
        /// What was wrong.
        detail: String,
    },
    /// The controller answered with a JSON-RPC error.
    #[error("{method} failed on the controller: code {code}: {message}")]
    Rpc {
        /// The call.
        method: String,
        /// The error code (negative; see [`super::codes`]).
        code: i64,
        /// The controller's message.
        message: String,
    },
    /// The controller refused the login.
    #[error("login as {user:?} refused by the controller: code {code}: {message}")]
    LoginRejected {
        /// The user name sent.
        user: String,
        /// The error code.
        code: i64,
        /// The controller's message.
        message: String,
    },
    /// No reply (or no arrival) within the timeout.
    #[error("timed out after {timeout:?} during {during}")]
    Timeout {
        /// The call or wait.
        during: String,
        /// The timeout.
        timeout: Duration,
    },
    /// The controller closed the connection.
    #[error("connection to the controller lost during {during}")]
    ConnectionLost {
        /// The call that noticed.
        during: String,
    },
    /// A target refused before sending: outside the joint limits.
    #[error("target refused before sending: {0}")]
    Limit(#[from] LimitError),
    /// A Cartesian target with no joint solution within the limits.
    #[error("line target refused before sending: {0}")]
    Unreachable(ArmError),
    /// A speed, acceleration or pose value that is not usable.
    #[error("{what} = {value} refused before sending: {why}")]
    BadArgument {
        /// The parameter.
        what: &'static str,
        /// Its value.
        value: f64,
        /// The rule it breaks.
        why: String,
    },
    /// The controller's interface version is not the one this client speaks.
    #[error(
        "controller interface version code {got}, this client speaks 0.24.x ({INTERFACE_VERSION_CODE})"
    )]
    Version {
        /// The code the controller reported.
        got: i64,
    },
    /// An earlier timeout or bad frame left the byte stream unusable.
    #[error("the connection is unusable after an earlier error ({0}); reconnect")]
    Broken(String),
}

/// Timeouts of a client.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClientOptions {
    /// TCP connect timeout.
    pub connect_timeout: Duration,
    /// Longest wait for one reply.
    pub request_timeout: Duration,
    /// Polling period while waiting for arrival.
    pub poll: Duration,
}

impl Default for ClientOptions {
    fn default() -> Self {
        ClientOptions {
            connect_timeout: Duration::from_secs(3),
            request_timeout: Duration::from_secs(2),
            poll: Duration::from_millis(10),
        }
    }
}

/// A connection to an AUBO controller (or [`super::sim::SimServer`]).
pub struct AuboClient {
    stream: TcpStream,
    opts: ClientOptions,
    /// Kinematics and limits every target is checked against before it is sent.
    pub kin: AuboI5,
    /// Lowest flange height a target may have, m (the simulated arm's floor limit).
    pub min_flange_z: f64,
    id_prefix: u32,
    next_id: u32,
    broken: Option<String>,
    /// Interface version code the controller reported at connect.
    pub interface_version: i64,
}

/// Reads with one deadline for a whole reply, so a peer trickling bytes cannot stretch
/// the request timeout.
struct Deadline<'a> {
    stream: &'a TcpStream,
    until: Instant,
}

impl std::io::Read for Deadline<'_> {
    fn read(&mut self, buf: &mut [u8]) -> std::io::Result<usize> {
        let left = self.until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Err(std::io::ErrorKind::TimedOut.into());
        }
        self.stream.set_read_timeout(Some(left))?;
        (&mut &*self.stream).read(buf)
    }
}

fn rpc_err(v: &Value) -> (i64, String) {
    let code = v.get("code").and_then(Value::as_i64).unwrap_or(0);
    let message = v
        .get("message")
        .and_then(Value::as_str)
        .unwrap_or("(no message)")
        .to_string();
    (code, message)
}

impl AuboClient {
    /// Connects (trying each resolved address within `connect_timeout`) and asks the
    /// interface version, as the SDK's `connect` does; a major.minor other than
    /// [`INTERFACE_VERSION_CODE`]'s (0.24) is an error.
    pub fn connect(addr: &str, kin: AuboI5, opts: ClientOptions) -> Result<Self, AuboError> {
        let cerr = |source| AuboError::Connect {
            addr: addr.to_string(),
            source,
        };
        let addrs: Vec<SocketAddr> = addr.to_socket_addrs().map_err(cerr)?.collect();
        let mut last = std::io::Error::new(std::io::ErrorKind::NotFound, "no address resolved");
        let mut stream = None;
        for a in &addrs {
            match TcpStream::connect_timeout(a, opts.connect_timeout) {
                Ok(s) => {
                    stream = Some(s);
                    break;
                }
                Err(e) => last = e,
            }
        }
        let stream = stream.ok_or_else(|| cerr(last))?;
        stream
            .set_read_timeout(Some(opts.request_timeout))
            .and_then(|_| stream.set_write_timeout(Some(opts.request_timeout)))
            .and_then(|_| stream.set_nodelay(true))
            .map_err(cerr)?;
        // Distinct ids per connection, so a stray reply of another session never matches.
        let id_prefix = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map_or(0, |d| d.subsec_nanos());
        let mut c = AuboClient {
            stream,
            opts,
            kin,
            min_flange_z: 0.05,
            id_prefix,
            next_id: 0,
            broken: None,
            interface_version: 0,
        };
        let v = c.call("SystemInfo.getInterfaceVersionCode", None)?;
        let got = v.as_i64().ok_or_else(|| AuboError::BadJson {
            during: "SystemInfo.getInterfaceVersionCode".into(),
            detail: format!("result {v} is not an integer"),
        })?;
        // Same major.minor (code / 1000): patch releases keep the interface.
        if got / 1000 != INTERFACE_VERSION_CODE / 1000 {
            return Err(AuboError::Version { got });
        }
        c.interface_version = got;
        Ok(c)
    }

    fn io_error(&mut self, during: &str, e: FrameError) -> AuboError {
        let err = match e {
            FrameError::Timeout => AuboError::Timeout {
                during: during.into(),
                timeout: self.opts.request_timeout,
            },
            FrameError::Closed { .. } => AuboError::ConnectionLost {
                during: during.into(),
            },
            source => AuboError::BadFrame {
                during: during.into(),
                source,
            },
        };
        self.broken = Some(err.to_string());
        err
    }

    fn send(&mut self, during: &str, body: &[u8]) -> Result<Value, AuboError> {
        if let Some(why) = &self.broken {
            return Err(AuboError::Broken(why.clone()));
        }
        if let Err(e) = write_frame(&mut self.stream, body) {
            return Err(self.io_error(during, e));
        }
        let mut r = Deadline {
            stream: &self.stream,
            until: Instant::now() + self.opts.request_timeout,
        };
        let reply = match read_frame(&mut r, MAX_BODY) {
            Ok(r) => r,
            Err(e) => return Err(self.io_error(during, e)),
        };
        serde_json::from_slice(&reply).map_err(|e| AuboError::BadJson {
            during: during.into(),
            detail: format!("not JSON ({e})"),
        })
    }

    /// The JSON body of a call, exactly as the SDK lays it out (keys sorted).
    pub fn request_body(id: &str, method: &str, params: Option<&Value>) -> Vec<u8> {
        let mut m = serde_json::Map::new();
        m.insert("id".into(), json!(id));
        m.insert("jsonrpc".into(), json!("2.0"));
        m.insert("method".into(), json!(method));
        if let Some(p) = params {
            m.insert("params".into(), p.clone());
        }
        // serde_json's Map is a BTreeMap here, so keys come out sorted like the SDK's.
        serde_json::to_vec(&Value::Object(m)).unwrap_or_default()
    }

    /// One JSON-RPC call; returns its `result`.
    pub fn call(&mut self, method: &str, params: Option<Value>) -> Result<Value, AuboError> {
        self.next_id = self.next_id.wrapping_add(1);
        // 18 characters like the SDK's ids ("lKTAMTWm-NtD1-cZUC"), so frames have its length.
        let id = format!(
            "{:08x}-{:04x}-{:04x}",
            self.id_prefix,
            (self.next_id >> 16) & 0xffff,
            self.next_id & 0xffff
        );
        let body = Self::request_body(&id, method, params.as_ref());
        let v = self.send(method, &body)?;
        let bad = |detail: String| AuboError::BadJson {
            during: method.into(),
            detail,
        };
        if v.get("jsonrpc").and_then(Value::as_str) != Some("2.0") {
            return Err(bad(format!("not a JSON-RPC 2.0 reply: {v}")));
        }
        if v.get("id").and_then(Value::as_str) != Some(id.as_str()) {
            self.broken = Some(format!("reply id {:?} for request {id}", v.get("id")));
            return Err(bad(format!("reply id {:?}, expected {id:?}", v.get("id"))));
        }
        if let Some(e) = v.get("error") {
            let (code, message) = rpc_err(e);
            return Err(AuboError::Rpc {
                method: method.into(),
                code,
                message,
            });
        }
        v.get("result")
            .cloned()
            .ok_or_else(|| bad("no result and no error".into()))
    }

    /// Logs in with the SDK's `__login__` frame; a JSON-RPC error reply (or the
    /// controller closing the connection) is [`AuboError::LoginRejected`] /
    /// [`AuboError::ConnectionLost`].
    pub fn login(&mut self, user: &str, password: &str) -> Result<(), AuboError> {
        let v = self.send("login", login_body(user, password).as_bytes())?;
        if let Some(e) = v.get("error") {
            let (code, message) = rpc_err(e);
            self.broken = Some("login refused".into());
            return Err(AuboError::LoginRejected {
                user: user.into(),
                code,
                message,
            });
        }
        Ok(())
    }

    /// The robot names the controller serves (`getRobotNames`).
    pub fn robot_names(&mut self) -> Result<Vec<String>, AuboError> {
        let v = self.call("getRobotNames", None)?;
        serde_json::from_value(v.clone()).map_err(|_| AuboError::BadJson {
            during: "getRobotNames".into(),
            detail: format!("result {v} is not a list of strings"),
        })
    }

    /// Measured joint angles, rad (`<robot>.RobotState.getJointPositions`).
    pub fn joint_positions(&mut self, robot: &str) -> Result<Joints, AuboError> {
        let m = format!("{robot}.RobotState.getJointPositions");
        let v = self.call(&m, None)?;
        let q: Vec<f64> = serde_json::from_value(v.clone()).map_err(|_| AuboError::BadJson {
            during: m.clone(),
            detail: format!("result {v} is not a list of numbers"),
        })?;
        q.try_into().map_err(|q: Vec<f64>| AuboError::BadJson {
            during: m,
            detail: format!("{} joint values, expected 6", q.len()),
        })
    }

    fn check_rate(what: &'static str, value: f64, max: f64) -> Result<(), AuboError> {
        if !(value > 0.0 && value <= max) {
            return Err(AuboError::BadArgument {
                what,
                value,
                why: format!("must be in (0, {max}]"),
            });
        }
        Ok(())
    }

    fn check_floor(&self, z: f64) -> Result<(), AuboError> {
        if z < self.min_flange_z {
            return Err(AuboError::Unreachable(ArmError::Floor {
                z,
                min: self.min_flange_z,
            }));
        }
        Ok(())
    }

    fn move_result(&mut self, method: &str, params: Value) -> Result<(), AuboError> {
        let v = self.call(method, Some(params))?;
        // The SDK's move calls return an int, 0 on success.
        match v.as_i64() {
            Some(0) => Ok(()),
            Some(code) => Err(AuboError::Rpc {
                method: method.into(),
                code,
                message: "non-zero return value".into(),
            }),
            None => Err(AuboError::BadJson {
                during: method.into(),
                detail: format!("result {v} is not an integer"),
            }),
        }
    }

    /// Joint move to `q` (rad) at joint speed `v` (rad/s) and acceleration `a` (rad/s^2),
    /// as the SDK's `moveJoint(q, a, v, 0, 0)`. Refused before sending when `q` is outside
    /// the joint limits, puts the flange below `min_flange_z`, or `v`/`a` exceed the
    /// fastest joint's.
    pub fn move_joint(&mut self, robot: &str, q: &Joints, a: f64, v: f64) -> Result<(), AuboError> {
        self.kin.limits.check_position(q)?;
        self.check_floor(self.kin.fk(q).translation.z)?;
        let l = self.kin.limits;
        Self::check_rate(
            "speed",
            v,
            l.max_velocity.iter().copied().fold(0.0, f64::max),
        )?;
        Self::check_rate(
            "acceleration",
            a,
            l.max_acceleration.iter().copied().fold(0.0, f64::max),
        )?;
        let params = json!({"a": a, "blend_radius": 0.0, "duration": 0.0, "q": q, "v": v});
        self.move_result(&format!("{robot}.MotionControl.moveJoint"), params)
    }

    /// Straight-line move of the flange to `pose` = [x, y, z (m), roll, pitch, yaw (rad)] at
    /// `v` m/s and `a` m/s^2, as the SDK's `moveLine(pose, a, v, 0, 0)`. Refused before
    /// sending when no joint solution within the limits reaches the pose (the current
    /// joints are read first to pick the solution the controller would).
    pub fn move_line(
        &mut self,
        robot: &str,
        pose: &[f64; 6],
        a: f64,
        v: f64,
    ) -> Result<(), AuboError> {
        if let Some(x) = pose.iter().find(|x| !x.is_finite()) {
            return Err(AuboError::BadArgument {
                what: "pose",
                value: *x,
                why: "must be finite".into(),
            });
        }
        Self::check_rate("line speed", v, super::MAX_LINE_SPEED)?;
        Self::check_rate("line acceleration", a, super::MAX_LINE_ACCELERATION)?;
        let now = self.joint_positions(robot)?;
        let target = pose_from_xyz_rpy([pose[0], pose[1], pose[2]], [pose[3], pose[4], pose[5]]);
        self.kin.ik(&target, &now).map_err(AuboError::Unreachable)?;
        self.check_floor(pose[2])?;
        let params = json!({"a": a, "blend_radius": 0.0, "duration": 0.0, "pose": pose, "v": v});
        self.move_result(&format!("{robot}.MotionControl.moveLine"), params)
    }

    /// Id of the motion being executed, -1 when none (`<robot>.MotionControl.getExecId`).
    pub fn exec_id(&mut self, robot: &str) -> Result<i64, AuboError> {
        let m = format!("{robot}.MotionControl.getExecId");
        let v = self.call(&m, None)?;
        v.as_i64().ok_or_else(|| AuboError::BadJson {
            during: m,
            detail: format!("result {v} is not an integer"),
        })
    }

    /// Waits until no motion is executing (the SDK examples' `waitArrival`: poll
    /// `getExecId` until -1), then returns the joints.
    pub fn wait_arrival(&mut self, robot: &str, timeout: Duration) -> Result<Joints, AuboError> {
        let t0 = Instant::now();
        loop {
            if self.exec_id(robot)? == -1 {
                return self.joint_positions(robot);
            }
            if t0.elapsed() > timeout {
                return Err(AuboError::Timeout {
                    during: "wait for arrival".into(),
                    timeout,
                });
            }
            std::thread::sleep(self.opts.poll);
        }
    }

    /// Stops a joint move with deceleration `acc`, rad/s^2 (`stopJoint`).
    pub fn stop_joint(&mut self, robot: &str, acc: f64) -> Result<(), AuboError> {
        Self::check_rate("stop acceleration", acc, super::MAX_STOP_ACCELERATION)?;
        self.move_result(
            &format!("{robot}.MotionControl.stopJoint"),
            json!({"acc": acc}),
        )
    }

    /// Stops every motion (`stopMove(quick, all_tasks)`).
    pub fn stop_move(
        &mut self,
        robot: &str,
        quick: bool,
        all_tasks: bool,
    ) -> Result<(), AuboError> {
        let p = json!({"all_tasks": all_tasks, "quick": quick});
        self.move_result(&format!("{robot}.MotionControl.stopMove"), p)
    }

    /// Closes the connection (the SDK sends no logout frame either).
    pub fn disconnect(mut self) {
        let _ = self.stream.flush();
        let _ = self.stream.shutdown(std::net::Shutdown::Both);
    }
}
