//! The served methods' parameters, checked against the arm's limits before anything is
//! planned or moved: every number is in a stated range (the message names the range and its
//! unit), joint targets are within the joint limits, flags are booleans. A malformed
//! parameter (missing, not a number, not a list) is JSON-RPC's -32602; a well-formed one out
//! of range is -AUBO_INVL_ARGUMENT, as the controller answers it. A move's duration is
//! bounded where its start is known, in [`super::motion`].

use serde_json::Value;

use super::{MAX_MOVE_S, RpcFail, fail};
use crate::arm::AuboI5;
use crate::aubo::{MAX_LINE_ACCELERATION, MAX_LINE_SPEED, MAX_STOP_ACCELERATION, codes};
use crate::joints::Joints;

/// Largest blend radius accepted, m: more than the Aubo i5's reach (moves do not blend in
/// the simulator, but the parameter is still checked).
const MAX_BLEND_RADIUS_M: f64 = 1.0;

/// One robot call with its checked parameters.
#[derive(Debug, Clone, PartialEq)]
pub(super) enum Call {
    JointPositions,
    IsSteady,
    TcpPose,
    ExecId,
    QueueSize,
    /// Brake at `acc` rad/s^2 (capped at the arm's limit when executed).
    StopJoint {
        acc: f64,
    },
    /// Brake at the arm's limit (`quick`) or half of it.
    StopMove {
        quick: bool,
    },
    /// To joints `q` (within the joint limits) at `v` rad/s, `a` rad/s^2.
    MoveJoint {
        q: Joints,
        v: f64,
        a: f64,
    },
    /// To the flange pose `pose` (x, y, z m; roll, pitch, yaw rad) at `v` m/s, `a` m/s^2.
    MoveLine {
        pose: [f64; 6],
        v: f64,
        a: f64,
    },
}

/// `x` for a message: plain for everyday magnitudes, exponent form otherwise (`1e308`, not
/// 309 digits).
pub(super) fn show(x: f64) -> String {
    if x == 0.0 || (1e-4..1e6).contains(&x.abs()) {
        format!("{x}")
    } else {
        format!("{x:e}")
    }
}

/// Parses and checks the call `call` (the method without its robot prefix; `method` is the
/// full name, for the messages) against the arm `kin`: its joint limits and its reach.
pub(super) fn parse(call: &str, method: &str, p: &Value, kin: &AuboI5) -> Result<Call, RpcFail> {
    let limits = &kin.limits;
    let top = |l: &Joints| l.iter().copied().fold(0.0, f64::max);
    let (max_v, max_a) = (top(&limits.max_velocity), top(&limits.max_acceleration));
    Ok(match call {
        "RobotState.getJointPositions" => Call::JointPositions,
        "RobotState.isSteady" => Call::IsSteady,
        "RobotState.getTcpPose" => Call::TcpPose,
        "MotionControl.getExecId" => Call::ExecId,
        "MotionControl.getQueueSize" => Call::QueueSize,
        "MotionControl.stopJoint" => Call::StopJoint {
            acc: ranged(p, "acc", MAX_STOP_ACCELERATION, "rad/s^2")?,
        },
        "MotionControl.stopMove" => {
            // `all_tasks` changes nothing here (one task), but is checked all the same.
            flag(p, "all_tasks", true)?;
            Call::StopMove {
                quick: flag(p, "quick", true)?,
            }
        }
        "MotionControl.moveJoint" => {
            let q = six(p, "q")?;
            limits
                .check_position(&q)
                .map_err(|e| fail(-codes::INVL_ARGUMENT, format!("target {e}")))?;
            let (v, a) = (
                ranged(p, "v", max_v, "rad/s")?,
                ranged(p, "a", max_a, "rad/s^2")?,
            );
            move_extras(p)?;
            Call::MoveJoint { q, v, a }
        }
        "MotionControl.moveLine" => {
            let pose = six(p, "pose")?;
            check_pose(&pose, kin.max_reach())?;
            let (v, a) = (
                ranged(p, "v", MAX_LINE_SPEED, "m/s")?,
                ranged(p, "a", MAX_LINE_ACCELERATION, "m/s^2")?,
            );
            move_extras(p)?;
            Call::MoveLine { pose, v, a }
        }
        _ => {
            return Err(fail(
                codes::METHOD_NOT_FOUND,
                format!("method not found: {method}"),
            ));
        }
    })
}

fn num(p: &Value, key: &str) -> Result<f64, RpcFail> {
    // serde_json holds no NaN or infinity (1e400 does not parse): any number is finite.
    p.get(key).and_then(Value::as_f64).ok_or_else(|| {
        fail(
            codes::INVALID_PARAMS,
            format!("param {key:?} missing or not a number"),
        )
    })
}

/// A number in `(0, max]`.
fn ranged(p: &Value, key: &str, max: f64, unit: &str) -> Result<f64, RpcFail> {
    let x = num(p, key)?;
    if !(x > 0.0 && x <= max) {
        return Err(out_of_range(key, x, "(0", max, unit));
    }
    Ok(x)
}

fn out_of_range(key: &str, x: f64, low: &str, max: f64, unit: &str) -> RpcFail {
    fail(
        -codes::INVL_ARGUMENT,
        format!(
            "param {key:?} = {} is out of the allowed range {low}, {}] {unit}",
            show(x),
            show(max)
        ),
    )
}

/// A line's target `pose` (x, y, z m; roll, pitch, yaw rad): its position within `reach` m
/// of the base (farther, no joints reach it: -AUBO_IK_NO_SOLU, before its duration is
/// worked out, which for 1e308 m is inf), its angles in [-2 pi, 2 pi].
fn check_pose(pose: &Joints, reach: f64) -> Result<(), RpcFail> {
    let [x, y, z, ..] = *pose;
    // Scaled by the largest component first: |(1e308, 1e308, 0)| must not overflow.
    let big = x.abs().max(y.abs()).max(z.abs());
    let dist = if big > 0.0 {
        big * ((x / big).powi(2) + (y / big).powi(2) + (z / big).powi(2)).sqrt()
    } else {
        0.0
    };
    if !(dist <= reach) {
        return Err(fail(
            -codes::IK_NO_SOLU,
            format!(
                "param \"pose\": position ({}, {}, {}) m is out of the arm's reach: {} m from \
                 its base, over the {} m any joints reach",
                show(x),
                show(y),
                show(z),
                if dist.is_finite() {
                    show(dist)
                } else {
                    "over 1.7e308".into()
                },
                show(reach)
            ),
        ));
    }
    let tau = std::f64::consts::TAU;
    for (name, a) in ["roll", "pitch", "yaw"].iter().zip(&pose[3..]) {
        if !(a.abs() <= tau) {
            return Err(fail(
                -codes::INVL_ARGUMENT,
                format!(
                    "param \"pose\": {name} = {} rad is outside [-2 pi, 2 pi]",
                    show(*a)
                ),
            ));
        }
    }
    Ok(())
}

/// A move's `blend_radius` and `duration`: optional, in `[0, max]` (moves neither blend nor
/// follow a set duration here, but a hostile value is refused like any other).
fn move_extras(p: &Value) -> Result<(), RpcFail> {
    for (key, max, unit) in [
        ("blend_radius", MAX_BLEND_RADIUS_M, "m"),
        ("duration", MAX_MOVE_S, "s"),
    ] {
        if p.get(key).is_none_or(Value::is_null) {
            continue;
        }
        let x = num(p, key)?;
        if !(x >= 0.0 && x <= max) {
            return Err(out_of_range(key, x, "[0", max, unit));
        }
    }
    Ok(())
}

/// A boolean flag, `default` when absent.
fn flag(p: &Value, key: &str, default: bool) -> Result<bool, RpcFail> {
    match p.get(key) {
        None | Some(Value::Null) => Ok(default),
        Some(Value::Bool(b)) => Ok(*b),
        Some(v) => Err(fail(
            codes::INVALID_PARAMS,
            format!("param {key:?} = {v} is not true or false"),
        )),
    }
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
    Ok(q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn err(call: &str, p: Value) -> (i64, String) {
        match parse(call, call, &p, &AuboI5::default()) {
            Err(RpcFail(code, message)) => (code, message),
            Ok(c) => panic!("{call} {p}: accepted as {c:?}"),
        }
    }

    #[test]
    fn every_number_is_checked_against_its_range() {
        let mv = |v: f64, a: f64| json!({"q": [0.5, 0, 0, 0, 0, 0], "v": v, "a": a});
        let kin = AuboI5::default();
        let ok = parse("MotionControl.moveJoint", "m", &mv(0.8, 1.2), &kin).unwrap();
        assert_eq!(
            ok,
            Call::MoveJoint {
                q: [0.5, 0.0, 0.0, 0.0, 0.0, 0.0],
                v: 0.8,
                a: 1.2
            }
        );
        let (code, m) = err("MotionControl.moveJoint", mv(1e308, 1.0));
        assert_eq!(code, -5);
        assert_eq!(
            m,
            "param \"v\" = 1e308 is out of the allowed range (0, 3.14] rad/s"
        );
        let (_, m) = err("MotionControl.moveJoint", mv(1.0, -1.0));
        assert_eq!(
            m,
            "param \"a\" = -1 is out of the allowed range (0, 6] rad/s^2"
        );
        let (code, m) = err(
            "MotionControl.moveJoint",
            json!({"q": [0.5], "v": 1, "a": 1}),
        );
        assert_eq!((code, m.as_str()), (-5, "q: 1 values, expected 6"));
        let (code, m) = err(
            "MotionControl.moveJoint",
            json!({"q": [0.5, 0, 0, 0, 0, 0]}),
        );
        assert_eq!(code, -32602);
        assert_eq!(m, "param \"v\" missing or not a number");
        let (_, m) = err(
            "MotionControl.moveJoint",
            json!({"q": [0, 0, 3.5, 0, 0, 0], "v": 1, "a": 1}),
        );
        assert!(m.starts_with("target joint J3 = 3.5000 rad outside"), "{m}");
        let (_, m) = err(
            "MotionControl.moveLine",
            json!({"pose": [0.3, 0, 0.4, 0, 0, 0], "v": 3.0, "a": 1.0}),
        );
        assert_eq!(m, "param \"v\" = 3 is out of the allowed range (0, 2] m/s");
        let (_, m) = err("MotionControl.stopJoint", json!({"acc": 1e308}));
        assert_eq!(
            m,
            "param \"acc\" = 1e308 is out of the allowed range (0, 1000] rad/s^2"
        );
        let mut p = mv(0.8, 1.2);
        p["duration"] = json!(1e308);
        let (_, m) = err("MotionControl.moveJoint", p);
        assert_eq!(
            m,
            "param \"duration\" = 1e308 is out of the allowed range [0, 600] s"
        );
        let mut p = mv(0.8, 1.2);
        p["blend_radius"] = json!(-0.1);
        let (code, _) = err("MotionControl.moveJoint", p);
        assert_eq!(code, -5);
        let (code, m) = err("MotionControl.stopMove", json!({"quick": "yes"}));
        assert_eq!(code, -32602);
        assert_eq!(m, "param \"quick\" = \"yes\" is not true or false");
        assert_eq!(
            parse("MotionControl.stopMove", "m", &Value::Null, &kin).unwrap(),
            Call::StopMove { quick: true }
        );
        let (code, m) = err("MotionControl.teleport", Value::Null);
        assert_eq!(
            (code, m.as_str()),
            (-32601, "method not found: MotionControl.teleport")
        );
        // A line's pose out of reach is said so, before any duration is worked out.
        let line = |pose: [f64; 6]| json!({"pose": pose, "v": 0.1, "a": 0.5});
        let (code, m) = err(
            "MotionControl.moveLine",
            line([1e308, 0.0, 0.4, 0.0, 0.0, 0.0]),
        );
        assert_eq!(code, -27);
        assert_eq!(
            m,
            "param \"pose\": position (1e308, 0, 0.4) m is out of the arm's reach: 1e308 m from \
             its base, over the 1.224 m any joints reach"
        );
        let (_, m) = err(
            "MotionControl.moveLine",
            line([1e308, 1e308, 1e308, 0.0, 0.0, 0.0]),
        );
        assert!(m.contains("1.7320508075688772e308 m from its base"), "{m}");
        let (code, m) = err(
            "MotionControl.moveLine",
            line([0.3, 0.0, 0.4, 0.0, 1e308, 0.0]),
        );
        assert_eq!(code, -5);
        assert_eq!(
            m,
            "param \"pose\": pitch = 1e308 rad is outside [-2 pi, 2 pi]"
        );
        assert!(
            parse(
                "MotionControl.moveLine",
                "m",
                &line([0.3, 0.0, 0.4, 0.0, 3.1, 0.0]),
                &kin
            )
            .is_ok()
        );
        assert_eq!(show(5e-324), "5e-324");
        assert_eq!(show(0.8), "0.8");
    }
}
