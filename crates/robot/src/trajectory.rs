//! Synchronized point-to-point joint moves: every joint travels the straight joint-space
//! line q(t) = q0 + s(t) (q1 - q0) with one shared time law s(t) in [0, 1], so all joints
//! start and stop together, and the law is scaled so that no joint exceeds its velocity or
//! acceleration limit. Two time laws: trapezoidal velocity (time-optimal for the limits)
//! and quintic (smooth acceleration). Times in s, angles in rad.

use serde::{Deserialize, Serialize};

use super::joints::{JointLimits, Joints, LimitError};

/// The shared time law of a move.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// Trapezoidal velocity: time-optimal for the limits.
    #[default]
    Trapezoidal,
    /// Quintic polynomial: smooth (continuous) acceleration, slower.
    Quintic,
}

/// A move that cannot be planned or that breaks the limits.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum TrajectoryError {
    /// An endpoint breaks the position limits, or the rate limits are unusable.
    #[error("endpoint rejected: {0}")]
    Limit(#[from] LimitError),
    /// A joint moves faster than its limit.
    #[error("joint J{joint} velocity {value:.4} rad/s exceeds {limit:.3} rad/s at t = {t:.3} s")]
    Velocity {
        /// Joint number, 1-based.
        joint: usize,
        /// Velocity, rad/s.
        value: f64,
        /// The joint's limit, rad/s.
        limit: f64,
        /// Time into the move, s.
        t: f64,
    },
    /// A joint accelerates harder than its limit.
    #[error(
        "joint J{joint} acceleration {value:.4} rad/s^2 exceeds {limit:.3} rad/s^2 at t = {t:.3} s"
    )]
    Acceleration {
        /// Joint number, 1-based.
        joint: usize,
        /// Acceleration, rad/s^2.
        value: f64,
        /// The joint's limit, rad/s^2.
        limit: f64,
        /// Time into the move, s.
        t: f64,
    },
    /// Rate limits so small against the distance that the move never ends.
    #[error(
        "move duration {duration} s is not finite: the rate limits are too small for the distance"
    )]
    Unbounded {
        /// The duration worked out, s (infinite or NaN).
        duration: f64,
    },
    /// A move too long to check: sampling it would take more than [`MAX_CHECK_SAMPLES`].
    #[error("a move of {duration} s sampled every {dt} s needs more than {max} samples")]
    TooLong {
        /// The move's duration, s.
        duration: f64,
        /// The sampling step, s.
        dt: f64,
        /// The most samples a check takes.
        max: usize,
    },
}

/// Most samples one check of a move takes (over 2.7 hours at the 0.01 s step): a bound on
/// the work a move of unchecked duration can ask for.
pub const MAX_CHECK_SAMPLES: usize = 1_000_000;

/// Samples (intervals) to check a move of `duration` s every `dt` s: at least 1, refused
/// when not finite or over [`MAX_CHECK_SAMPLES`], so no duration makes a check allocate or
/// loop without bound.
pub fn sample_count(duration: f64, dt: f64) -> Result<usize, TrajectoryError> {
    let n = (duration / dt).ceil();
    // Written so that NaN fails too.
    if !(n <= MAX_CHECK_SAMPLES as f64) {
        return Err(TrajectoryError::TooLong {
            duration,
            dt,
            max: MAX_CHECK_SAMPLES,
        });
    }
    Ok((n as usize).max(1))
}

/// Joint position, velocity and acceleration at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointState {
    /// Angles, rad.
    pub q: Joints,
    /// Velocities, rad/s.
    pub qd: Joints,
    /// Accelerations, rad/s^2.
    pub qdd: Joints,
}

/// A rest-to-rest synchronized move.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMove {
    /// Joints at the start, rad.
    pub start: Joints,
    /// Joints at the end, rad.
    pub end: Joints,
    /// The time law.
    pub profile: Profile,
    duration: f64,
    /// Trapezoid: acceleration time (s); unused for quintic.
    t_acc: f64,
}

/// Rest-to-rest time over distance `d` at peak rate `v` and acceleration `a`, in closed
/// form: `d/v + v/a` when the cruise speed is reached (`d >= v^2/a`), else the triangle's
/// `2 sqrt(d/a)`. Rates that underflow to 0 give infinity, never NaN, so a caller can bound
/// the duration before anything is sampled.
pub fn trapezoid_duration(d: f64, v: f64, a: f64) -> f64 {
    trapezoid_phases(d, v, a).0
}

/// (duration, acceleration time) of [`trapezoid_duration`]'s profile: (0, 0) for no
/// distance.
pub fn trapezoid_phases(d: f64, v: f64, a: f64) -> (f64, f64) {
    if !(d > 0.0) {
        return (0.0, 0.0);
    }
    // `v * v / a` is NaN when both rates are 0: that case takes the triangle, infinite.
    if d >= v * v / a {
        (d / v + v / a, v / a)
    } else {
        let ta = (d / a).sqrt();
        (2.0 * ta, ta)
    }
}

/// Trapezoid on s in [0, 1] with peak rate `v` (1/s) and acceleration `a` (1/s^2):
/// returns (duration, acceleration time). Triangle when the cruise speed is not reached.
fn trapezoid_timing(v: f64, a: f64) -> (f64, f64) {
    trapezoid_phases(1.0, v, a)
}

/// Peak |s'| T and peak |s''| T^2 of the quintic 10 t^3 - 15 t^4 + 6 t^5.
const QUINTIC_PEAK_VEL: f64 = 15.0 / 8.0;
const QUINTIC_PEAK_ACC: f64 = 5.773_502_691_896_258; // 10 / sqrt(3)

/// Plans the fastest synchronized move from `start` to `end` within `limits`. Both ends
/// must be within the position limits (the straight line between them then is too, as the
/// limits are a box).
pub fn plan_move(
    start: &Joints,
    end: &Joints,
    limits: &JointLimits,
    profile: Profile,
) -> Result<JointMove, TrajectoryError> {
    limits.check_position(start)?;
    limits.check_position(end)?;
    limits.check_rates()?;
    // The path parameter's rate and acceleration limits are set by the joint that moves
    // farthest relative to its own limit.
    let (mut inv_v, mut inv_a) = (0.0f64, 0.0f64);
    for i in 0..6 {
        let (v, a) = (limits.max_velocity[i], limits.max_acceleration[i]);
        let d = (end[i] - start[i]).abs();
        inv_v = inv_v.max(d / v);
        inv_a = inv_a.max(d / a);
    }
    let (duration, t_acc) = if inv_v == 0.0 {
        (0.0, 0.0)
    } else {
        match profile {
            Profile::Trapezoidal => trapezoid_timing(1.0 / inv_v, 1.0 / inv_a),
            Profile::Quintic => {
                let t = (QUINTIC_PEAK_VEL * inv_v).max((QUINTIC_PEAK_ACC * inv_a).sqrt());
                (t, 0.0)
            }
        }
    };
    // Tiny rates over a long distance overflow: such a move never ends.
    if !duration.is_finite() {
        return Err(TrajectoryError::Unbounded { duration });
    }
    Ok(JointMove {
        start: *start,
        end: *end,
        profile,
        duration,
        t_acc,
    })
}

impl JointMove {
    /// Total time, s.
    pub fn duration(&self) -> f64 {
        self.duration
    }

    /// The same path with its time law stretched or squeezed to `duration` s. A squeezed
    /// move may break the limits; `check_move` (and every `Arm`) rejects it then.
    pub fn retimed(&self, duration: f64) -> JointMove {
        let k = if self.duration > 0.0 {
            duration / self.duration
        } else {
            0.0
        };
        JointMove {
            duration,
            t_acc: self.t_acc * k,
            ..*self
        }
    }

    /// (s, s', s'') at time t (clamped to [0, duration]).
    fn law(&self, t: f64) -> (f64, f64, f64) {
        let tt = self.duration;
        // Also NaN (a `retimed(NaN)`): `clamp` below panics on a NaN bound.
        if !(tt > 0.0) {
            return (1.0, 0.0, 0.0);
        }
        let t = t.clamp(0.0, tt);
        match self.profile {
            Profile::Trapezoidal => {
                let ta = self.t_acc;
                // Peak rate so that the area under s' is 1: v (T - ta) = 1.
                let v = 1.0 / (tt - ta);
                let a = v / ta;
                if t < ta {
                    (0.5 * a * t * t, a * t, a)
                } else if t <= tt - ta {
                    (0.5 * a * ta * ta + v * (t - ta), v, 0.0)
                } else {
                    let r = tt - t;
                    (1.0 - 0.5 * a * r * r, a * r, -a)
                }
            }
            Profile::Quintic => {
                let x = t / tt;
                let s = x * x * x * (10.0 - 15.0 * x + 6.0 * x * x);
                let sd = 30.0 * x * x * (1.0 - x) * (1.0 - x) / tt;
                let sdd = 60.0 * x * (1.0 - x) * (1.0 - 2.0 * x) / (tt * tt);
                (s, sd, sdd)
            }
        }
    }

    /// Joint state at time t, s.
    pub fn sample(&self, t: f64) -> JointState {
        let (s, sd, sdd) = self.law(t);
        let mut st = JointState {
            q: [0.0; 6],
            qd: [0.0; 6],
            qdd: [0.0; 6],
        };
        for i in 0..6 {
            let d = self.end[i] - self.start[i];
            st.q[i] = if s >= 1.0 {
                self.end[i]
            } else {
                self.start[i] + s * d
            };
            st.qd[i] = sd * d;
            st.qdd[i] = sdd * d;
        }
        st
    }
}

/// Verifies a move against the limits: endpoints within the position limits, and the
/// velocity and acceleration (sampled every `dt` s and at the phase boundaries) within theirs.
/// A move needing more than [`MAX_CHECK_SAMPLES`] samples is refused unchecked.
pub fn check_move(mv: &JointMove, limits: &JointLimits, dt: f64) -> Result<(), TrajectoryError> {
    limits.check_position(&mv.start)?;
    limits.check_position(&mv.end)?;
    let tt = mv.duration();
    let n = sample_count(tt, dt.max(1e-4))?;
    // The trapezoid's peaks sit on its phase boundaries; the quintic's acceleration peaks at
    // x = 1/2 -+ sqrt(3)/6. Iterated, not collected: nothing is allocated per sample.
    let peaks = [
        mv.t_acc,
        tt - mv.t_acc,
        tt * (0.5 - 3f64.sqrt() / 6.0),
        tt * (0.5 + 3f64.sqrt() / 6.0),
        tt * 0.5,
    ];
    let times = (0..=n).map(|k| tt * k as f64 / n as f64).chain(peaks);
    const TOL: f64 = 1e-9;
    for t in times {
        let st = mv.sample(t);
        for i in 0..6 {
            let (v, a) = (limits.max_velocity[i], limits.max_acceleration[i]);
            if st.qd[i].abs() > v * (1.0 + TOL) {
                return Err(TrajectoryError::Velocity {
                    joint: i + 1,
                    value: st.qd[i],
                    limit: v,
                    t,
                });
            }
            if st.qdd[i].abs() > a * (1.0 + TOL) {
                return Err(TrajectoryError::Acceleration {
                    joint: i + 1,
                    value: st.qdd[i],
                    limit: a,
                    t,
                });
            }
        }
    }
    Ok(())
}

/// Time of the fastest synchronized trapezoidal move between two joint vectors, s
/// (the pick order's travel metric; symmetric in its arguments).
pub fn travel_time(a: &Joints, b: &Joints, limits: &JointLimits) -> f64 {
    let (mut inv_v, mut inv_a) = (0.0f64, 0.0f64);
    for i in 0..6 {
        let d = (b[i] - a[i]).abs();
        inv_v = inv_v.max(d / limits.max_velocity[i]);
        inv_a = inv_a.max(d / limits.max_acceleration[i]);
    }
    if inv_v == 0.0 {
        0.0
    } else {
        trapezoid_timing(1.0 / inv_v, 1.0 / inv_a).0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const L: JointLimits = JointLimits::AUBO_I5;

    fn check_dense(mv: &JointMove, lim: &JointLimits) -> (f64, f64) {
        // Returns (max velocity ratio, max acceleration ratio) over a dense sampling, and
        // checks position continuity against the numerical integral of the velocity.
        let n = 4000;
        let dt = mv.duration() / n as f64;
        let (mut rv, mut ra) = (0.0f64, 0.0f64);
        let mut q_int = mv.start;
        let mut prev = mv.sample(0.0);
        for k in 1..=n {
            let st = mv.sample(k as f64 * dt);
            for i in 0..6 {
                rv = rv.max(st.qd[i].abs() / lim.max_velocity[i]);
                ra = ra.max(st.qdd[i].abs() / lim.max_acceleration[i]);
                q_int[i] += 0.5 * (prev.qd[i] + st.qd[i]) * dt;
            }
            prev = st;
        }
        for i in 0..6 {
            assert!(
                (q_int[i] - mv.end[i]).abs() < 1e-4,
                "integral of velocity misses the end"
            );
        }
        (rv, ra)
    }

    #[test]
    #[allow(clippy::approx_constant)] // 3.14 rad/s is the AUBO i5's joint speed limit, not pi
    fn trapezoid_closed_form_single_joint() {
        // One joint, 2 rad with v = 3.14, a = 6: cruise reached (v^2/a = 1.64 < 2),
        // T = d/v + v/a.
        let end = [2.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mv = plan_move(&[0.0; 6], &end, &L, Profile::Trapezoidal).unwrap();
        assert!((mv.duration() - (2.0 / 3.14 + 3.14 / 6.0)).abs() < 1e-12);
        // 0.5 rad: triangle, T = 2 sqrt(d / a).
        let end = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mv = plan_move(&[0.0; 6], &end, &L, Profile::Trapezoidal).unwrap();
        assert!((mv.duration() - 2.0 * (0.5f64 / 6.0).sqrt()).abs() < 1e-12);
        let mid = mv.sample(mv.duration() / 2.0);
        assert!((mid.q[0] - 0.25).abs() < 1e-12);
        assert!((mid.qd[0] - (6.0f64 * 0.5).sqrt()).abs() < 1e-9);
    }

    #[test]
    fn random_moves_are_synchronized_and_within_limits() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let lim = L.scaled(0.5, 0.8).unwrap();
        for profile in [Profile::Trapezoidal, Profile::Quintic] {
            for _ in 0..100 {
                let mut a = [0.0; 6];
                let mut b = [0.0; 6];
                for i in 0..6 {
                    a[i] = rng.random_range(-3.0..3.0);
                    b[i] = rng.random_range(-3.0..3.0);
                }
                let mv = plan_move(&a, &b, &lim, profile).unwrap();
                check_move(&mv, &lim, 0.01).unwrap();
                let (rv, ra) = check_dense(&mv, &lim);
                assert!(rv <= 1.0 + 1e-9 && ra <= 1.0 + 1e-9, "{rv} {ra}");
                // Time-optimal: some joint hits a limit.
                assert!(rv > 0.999 || ra > 0.999, "not saturated: {rv} {ra}");
                let s0 = mv.sample(0.0);
                let s1 = mv.sample(mv.duration());
                assert_eq!(s0.q, a);
                assert_eq!(s1.q, b);
                assert!(s0.qd.iter().chain(s1.qd.iter()).all(|v| v.abs() < 1e-12));
                // All joints on the straight line at every instant (synchronized).
                let st = mv.sample(mv.duration() * 0.37);
                let s = (st.q[0] - a[0]) / (b[0] - a[0]);
                for i in 1..6 {
                    assert!((a[i] + s * (b[i] - a[i]) - st.q[i]).abs() < 1e-9);
                }
            }
        }
    }

    #[test]
    fn quintic_is_slower_than_trapezoid() {
        let b = [1.0, -2.0, 0.5, 0.0, 2.5, -1.0];
        let t = plan_move(&[0.0; 6], &b, &L, Profile::Trapezoidal)
            .unwrap()
            .duration();
        let q = plan_move(&[0.0; 6], &b, &L, Profile::Quintic)
            .unwrap()
            .duration();
        assert!(q > t, "{q} {t}");
        assert!((travel_time(&[0.0; 6], &b, &L) - t).abs() < 1e-12);
        assert_eq!(
            travel_time(&b, &[0.0; 6], &L),
            travel_time(&[0.0; 6], &b, &L)
        );
    }

    #[test]
    fn violations_are_reported() {
        let b = [1.0, 0.0, 0.0, 0.0, 0.0, 0.0];
        let mv = plan_move(&[0.0; 6], &b, &L, Profile::Trapezoidal).unwrap();
        assert!(matches!(
            check_move(&mv.retimed(mv.duration() * 0.8), &L, 0.01),
            Err(TrajectoryError::Acceleration { joint: 1, .. })
        ));
        let out = [3.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(matches!(
            plan_move(&[0.0; 6], &out, &L, Profile::Trapezoidal),
            Err(TrajectoryError::Limit(LimitError::Position {
                joint: 1,
                ..
            }))
        ));
        let nan = [f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0];
        assert!(matches!(
            plan_move(&[0.0; 6], &nan, &L, Profile::Quintic),
            Err(TrajectoryError::Limit(LimitError::NotFinite {
                joint: 1,
                ..
            }))
        ));
        let mut slow = L;
        slow.max_velocity[2] = f64::INFINITY;
        assert!(matches!(
            plan_move(&[0.0; 6], &b, &slow, Profile::Quintic),
            Err(TrajectoryError::Limit(LimitError::BadRate { joint: 3, .. }))
        ));
        // Zero-length moves are fine and take no time.
        let mv = plan_move(&b, &b, &L, Profile::Quintic).unwrap();
        assert_eq!(mv.duration(), 0.0);
        check_move(&mv, &L, 0.01).unwrap();
    }

    #[test]
    fn tiny_rates_are_errors_not_unbounded_work() {
        let b = [0.5, 0.0, 0.0, 0.0, 0.0, 0.0];
        let with = |v: f64, a: f64| JointLimits {
            max_velocity: [v; 6],
            max_acceleration: [a; 6],
            ..L
        };
        // Rates that underflow: the duration is infinite and the plan is refused.
        for profile in [Profile::Trapezoidal, Profile::Quintic] {
            let e = plan_move(&[0.0; 6], &b, &with(5e-324, 5e-324), profile).unwrap_err();
            assert!(matches!(e, TrajectoryError::Unbounded { .. }), "{e}");
            assert!(e.to_string().contains("not finite"), "{e}");
        }
        // A finite but huge duration plans; checking it is refused before any sampling
        // (it once asked for a 1.26e15-byte sample list, or overflowed the capacity).
        for (v, a) in [(1e-12, 1e-12), (1e-300, 1e-300)] {
            let mv = plan_move(&[0.0; 6], &b, &with(v, a), Profile::Trapezoidal).unwrap();
            assert!(mv.duration().is_finite() && mv.duration() > 1e10);
            let e = check_move(&mv, &with(v, a), 0.01).unwrap_err();
            assert!(matches!(e, TrajectoryError::TooLong { .. }), "{e}");
            assert!(
                e.to_string().contains("needs more than 1000000 samples"),
                "{e}"
            );
        }
        assert_eq!(sample_count(1.0, 0.01), Ok(100));
        assert_eq!(sample_count(0.0, 0.01), Ok(1));
        assert!(sample_count(f64::NAN, 0.01).is_err());
        assert!(sample_count(f64::INFINITY, 0.01).is_err());
        // A NaN duration samples as the end, without the panic of `clamp(0, NaN)`.
        let mv = plan_move(&[0.0; 6], &b, &L, Profile::Trapezoidal).unwrap();
        assert_eq!(mv.retimed(f64::NAN).sample(0.1).q, b);
        // The closed form: cruise reached (d >= v^2/a), triangle, zero rates.
        assert!((trapezoid_duration(2.0, 1.0, 2.0) - 2.5).abs() < 1e-15);
        assert!((trapezoid_duration(0.5, 2.0, 2.0) - 1.0).abs() < 1e-15);
        assert_eq!(trapezoid_duration(1.0, 0.0, 0.0), f64::INFINITY);
        assert_eq!(trapezoid_duration(0.0, 0.0, 0.0), 0.0);
    }
}
