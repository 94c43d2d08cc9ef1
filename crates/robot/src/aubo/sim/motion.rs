//! The simulated arm's motion: the executing move and its queue, and the planning of joint
//! moves and lines. Planning runs without the arm's lock (see [`super`]): it reads only the
//! kinematics and the start it is given, and its duration is bounded in closed form
//! ([`MAX_MOVE_S`]) before any trajectory is sampled.

use std::collections::VecDeque;
use std::time::{Duration, Instant};

use super::{MAX_MOVE_S, RpcFail, fail};
use crate::arm::{AuboI5, joint_distance, pose_from_xyz_rpy};
use crate::aubo::codes;
use crate::joints::{JointLimits, Joints};
use crate::trajectory::{JointMove, Profile, plan_move, trapezoid_phases, travel_time};

/// A motion being executed: a joint-space move, or a line as joint waypoints on a
/// trapezoidal path parameter.
#[derive(Debug, Clone)]
pub(super) enum Motion {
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
    pub(super) fn duration(&self) -> f64 {
        match self {
            Motion::Joint(m) => m.duration(),
            Motion::Line { duration, .. } => *duration,
            Motion::Stop { speed, decel, .. } => speed / decel,
        }
    }
    pub(super) fn sample(&self, t: f64) -> Joints {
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
    pub(super) fn braked(&self, t: f64, acc: f64) -> Option<Motion> {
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

/// The arm as the simulator serves it (behind the server's arm lock).
pub(super) struct ArmState {
    pub(super) rest: Joints,
    /// The executing motion, when it started, its exec id.
    pub(super) motion: Option<(Motion, Instant, i64)>,
    /// Moves accepted but not started: each starts where and when the one before ends.
    pub(super) queue: VecDeque<(Motion, i64)>,
    pub(super) next_exec: i64,
    /// Stops so far: a move planned across a stop is dropped, as the stop dropped the moves
    /// queued before it.
    pub(super) stops: u64,
}

impl ArmState {
    /// Joints now; a finished motion becomes the rest position and starts the next one
    /// at the instant it ended.
    pub(super) fn joints(&mut self, scale: f64) -> Joints {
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
    pub(super) fn plan_start(&self) -> Joints {
        let last = self
            .queue
            .back()
            .map(|(m, _)| m)
            .or(self.motion.as_ref().map(|m| &m.0));
        last.map_or(self.rest, |m| m.sample(m.duration()))
    }
}

/// The refusal of a move whose closed-form duration is over [`MAX_MOVE_S`] (or infinite:
/// rates that underflow against the distance).
fn too_long(what: &str, duration: f64, v: f64, a: f64, units: (&str, &str)) -> RpcFail {
    fail(
        -codes::INVL_ARGUMENT,
        format!(
            "{what} would take {duration:.4e} s at v = {v:e} {}, a = {a:e} {}: over the limit of {MAX_MOVE_S} s",
            units.0, units.1
        ),
    )
}

/// A joint move from `q` to `target` (within the joint limits: see `params`) at `v` rad/s
/// and `a` rad/s^2, each capped at every joint's own limit.
pub(super) fn plan_joint(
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
    // Closed form first: the checks below sample the move, so its duration must be bounded.
    let duration = travel_time(q, target, &lim);
    if !(duration <= MAX_MOVE_S) {
        return Err(too_long(
            "the joint move",
            duration,
            v,
            a,
            ("rad/s", "rad/s^2"),
        ));
    }
    let mv = plan_move(q, target, &lim, Profile::Trapezoidal).map_err(|e| bad(e.to_string()))?;
    kin.check_move(&mv, floor).map_err(|e| bad(e.to_string()))?;
    Ok(Motion::Joint(mv))
}

/// A straight flange line from `q`'s pose to `pose` (x, y, z m; roll, pitch, yaw rad) at
/// `v` m/s and `a` m/s^2 (rad/s and rad/s^2 for a pure rotation).
pub(super) fn plan_line(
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
    let (path, units) = if len > 1e-9 {
        (len, ("m/s", "m/s^2"))
    } else {
        (ang, ("rad/s", "rad/s^2"))
    };
    // Bounded before the IK below: the joints' own limits can only make the line slower.
    let (mut duration, mut t_acc) = trapezoid_phases(path, v, a);
    if !(duration <= MAX_MOVE_S) {
        return Err(too_long("the line", duration, v, a, units));
    }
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
    // The path at v, slowed until no joint outruns its limit: a trapezoid's peak rate is at
    // most twice its mean, so twice the time each segment needs at full joint speed is
    // enough.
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
    if !(duration <= MAX_MOVE_S) {
        return Err(too_long("the line", duration, v, a, units));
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
