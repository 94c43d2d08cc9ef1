//! The three-finger flexible claw: a stepper motor drives a lead-screw nut that closes the
//! fingers. The controller opens to the maximum, closes until the contact force crosses a
//! threshold, checks that the fruit's diameter is one the 70 mm fingers hold (48-81 mm),
//! squeezes to a holding force, and releases. Every stepper command is checked against the
//! travel and speed limits before it is sent.
//!
//! Nut position x (mm from the open end stop) sets the finger opening diameter
//! D(x) = open_diameter - diameter_per_mm x (a linear fit of the linkage).

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use citrus_core::bounds::{self, BoundsError};

use super::noise::gaussian;

/// The error of the link to a claw's hardware, boxed so that the claw knows no link: the
/// link's module turns its own error into this, and callers downcast for the details
/// (`fault.0.downcast_ref::<claw_serial::LinkError>()`). Two faults are equal when their
/// messages are (the boxed error has no `PartialEq`).
#[derive(Debug, thiserror::Error)]
#[error(transparent)]
pub struct LinkFault(pub Box<dyn std::error::Error + Send + Sync>);

impl PartialEq for LinkFault {
    fn eq(&self, other: &Self) -> bool {
        self.0.to_string() == other.0.to_string()
    }
}

/// A refused claw command, a failed grasp or a hardware fault.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ClawError {
    /// A position outside the nut's travel.
    #[error("claw command to {target} steps outside [0, {max}]")]
    Travel {
        /// Commanded position, steps.
        target: i64,
        /// Fully closed position, steps.
        max: i64,
    },
    /// A speed outside the motor's range.
    #[error("claw speed {speed:.1} steps/s outside (0, {max:.1}]")]
    Speed {
        /// Commanded speed, steps/s.
        speed: f64,
        /// Largest speed, steps/s.
        max: f64,
    },
    /// Closed all the way without feeling a fruit.
    #[error(
        "no contact down to the fully closed opening {closed_mm:.1} mm (fruit absent or smaller)"
    )]
    NoContact {
        /// The fully closed opening, mm.
        closed_mm: f64,
    },
    /// A fruit the fingers cannot hold.
    #[error("fruit diameter {diameter_mm:.1} mm outside the claw's {min_mm:.0}-{max_mm:.0} mm")]
    OutOfRange {
        /// Measured diameter, mm.
        diameter_mm: f64,
        /// `claw.min_fruit_mm`.
        min_mm: f64,
        /// `claw.max_fruit_mm`.
        max_mm: f64,
    },
    /// The grip would bruise the fruit.
    #[error("grip force {force_n:.2} N over the limit {max_n:.2} N")]
    Overforce {
        /// Measured force, N.
        force_n: f64,
        /// `claw.max_force_n`.
        max_n: f64,
    },
    /// A claw config that breaks [`ClawConfig::check`].
    #[error("bad claw configuration: {0}")]
    BadConfig(String),
    /// The hardware reported a fault.
    #[error("claw hardware fault: {0}")]
    Hardware(String),
    /// The link to the claw failed (for the serial claw a `claw_serial::LinkError`: timeout,
    /// bad checksum, refused command).
    #[error(transparent)]
    Link(LinkFault),
}

/// A stepper motor with an absolute step count (0 = the open end stop).
pub trait Stepper {
    /// Current position, steps.
    fn position(&self) -> i64;
    /// Moves to an absolute position at `speed` steps/s, blocking until there.
    fn move_to(&mut self, target: i64, speed: f64) -> Result<(), ClawError>;
}

/// The claw: its stepper plus a contact-force reading (a load cell, or motor current
/// converted to force).
pub trait ClawHardware: Stepper {
    /// Finger contact force, N.
    fn contact_force(&mut self) -> Result<f64, ClawError>;
}

/// Claw geometry, drive and thresholds.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ClawConfig {
    /// Motor steps per mm of nut travel (steps/rev x microsteps / lead).
    pub steps_per_mm: f64,
    /// Maximum nut speed, mm/s.
    pub max_speed_mm_s: f64,
    /// Nut speed while closing onto a fruit, mm/s.
    pub close_speed_mm_s: f64,
    /// Nut travel from fully open to fully closed, mm.
    pub travel_mm: f64,
    /// Finger opening at the open end stop, mm.
    pub open_diameter_mm: f64,
    /// Opening lost per mm of nut travel, mm/mm.
    pub diameter_per_mm: f64,
    /// Closing step between force readings, mm.
    pub close_increment_mm: f64,
    /// Force that means "touching the fruit", N.
    pub contact_force_n: f64,
    /// Force to hold the fruit while cutting and carrying, N.
    pub hold_force_n: f64,
    /// Force never to exceed (bruising), N.
    pub max_force_n: f64,
    /// Diameters the 70 mm fingers hold, mm.
    pub min_fruit_mm: f64,
    /// Largest diameter the fingers hold, mm.
    pub max_fruit_mm: f64,
    /// Finger length, mm (the axial capture zone).
    pub finger_length_mm: f64,
    /// Wrist (J6) rotation that sweeps the blade through the stem, rad.
    pub cut_rotation_rad: f64,
}

impl Default for ClawConfig {
    fn default() -> Self {
        ClawConfig {
            // 200 steps/rev, 4 microsteps, 4 mm lead.
            steps_per_mm: 200.0,
            max_speed_mm_s: 25.0,
            close_speed_mm_s: 10.0,
            travel_mm: 30.0,
            open_diameter_mm: 100.0,
            diameter_per_mm: 2.0,
            close_increment_mm: 0.25,
            contact_force_n: 1.0,
            hold_force_n: 4.0,
            max_force_n: 12.0,
            min_fruit_mm: 48.0,
            max_fruit_mm: 81.0,
            finger_length_mm: 70.0,
            cut_rotation_rad: std::f64::consts::FRAC_PI_2,
        }
    }
}

impl ClawConfig {
    /// Every field finite, positive and bounded (so a grasp takes a bounded number of
    /// steps), and the geometry consistent. Field names are the config's `claw.*` keys.
    pub fn check(&self) -> Result<(), BoundsError> {
        // Upper bounds: a lead-screw claw of up to half a metre of travel, 1000 steps/mm,
        // so a grasp's close loop runs at most 500,000 increments.
        for (name, v, hi) in [
            ("steps_per_mm", self.steps_per_mm, 1000.0),
            ("max_speed_mm_s", self.max_speed_mm_s, 1000.0),
            ("close_speed_mm_s", self.close_speed_mm_s, 1000.0),
            ("travel_mm", self.travel_mm, 500.0),
            ("open_diameter_mm", self.open_diameter_mm, 1000.0),
            ("diameter_per_mm", self.diameter_per_mm, 100.0),
            ("close_increment_mm", self.close_increment_mm, 100.0),
            ("contact_force_n", self.contact_force_n, 1000.0),
            ("hold_force_n", self.hold_force_n, 1000.0),
            ("max_force_n", self.max_force_n, 1000.0),
            ("min_fruit_mm", self.min_fruit_mm, 1000.0),
            ("max_fruit_mm", self.max_fruit_mm, 1000.0),
            ("finger_length_mm", self.finger_length_mm, 1000.0),
        ] {
            let name = format!("claw.{name}");
            bounds::float_in(&name, v, 0.0, hi)?;
            bounds::rule(&name, v > 0.0, format!("must be above 0, got {v}"))?;
        }
        bounds::float_in(
            "claw.cut_rotation_rad",
            self.cut_rotation_rad,
            -2.0 * std::f64::consts::PI,
            2.0 * std::f64::consts::PI,
        )?;
        bounds::rule(
            "claw.close_speed_mm_s",
            self.close_speed_mm_s <= self.max_speed_mm_s,
            "must not exceed claw.max_speed_mm_s",
        )?;
        bounds::rule(
            "claw.hold_force_n",
            self.contact_force_n < self.hold_force_n && self.hold_force_n < self.max_force_n,
            "need contact_force_n < hold_force_n < max_force_n",
        )?;
        bounds::rule(
            "claw.max_fruit_mm",
            self.min_fruit_mm < self.max_fruit_mm && self.max_fruit_mm <= self.open_diameter_mm,
            "need min_fruit_mm < max_fruit_mm <= open_diameter_mm",
        )?;
        bounds::rule(
            "claw.travel_mm",
            self.closed_diameter_mm() < self.min_fruit_mm,
            format!(
                "the fully closed opening (open_diameter_mm - diameter_per_mm * travel_mm = {} mm) must be below min_fruit_mm",
                self.closed_diameter_mm()
            ),
        )
    }

    /// [`ClawConfig::check`] as the controller's error.
    pub fn validate(&self) -> Result<(), ClawError> {
        self.check()
            .map_err(|e| ClawError::BadConfig(e.to_string()))
    }

    /// Opening at the fully closed end, mm.
    pub fn closed_diameter_mm(&self) -> f64 {
        self.open_diameter_mm - self.diameter_per_mm * self.travel_mm
    }
    /// The fully closed position, steps.
    pub fn max_steps(&self) -> i64 {
        (self.travel_mm * self.steps_per_mm).floor() as i64
    }
    /// Finger opening at a stepper position, mm.
    pub fn opening_mm(&self, steps: i64) -> f64 {
        self.open_diameter_mm - self.diameter_per_mm * steps as f64 / self.steps_per_mm
    }
}

/// A successful grip.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Grip {
    /// Opening at first contact, mm: the fruit's diameter as the claw measures it.
    pub diameter_mm: f64,
    /// Force once squeezed, N.
    pub force_n: f64,
    /// Nut position once squeezed, steps.
    pub position_steps: i64,
}

/// The claw controller over some hardware.
pub struct ClawController<H: ClawHardware> {
    /// The motor and force sensor.
    pub hw: H,
    /// The (checked) claw config.
    pub cfg: ClawConfig,
}

impl<H: ClawHardware> ClawController<H> {
    /// A controller; the config must pass [`ClawConfig::check`].
    pub fn new(hw: H, cfg: ClawConfig) -> Result<Self, ClawError> {
        cfg.validate()?;
        Ok(ClawController { hw, cfg })
    }

    /// Sends one move after checking it against the travel and speed limits.
    fn command(&mut self, target: i64, speed_mm_s: f64) -> Result<(), ClawError> {
        let max = self.cfg.max_steps();
        if target < 0 || target > max {
            return Err(ClawError::Travel { target, max });
        }
        let speed = speed_mm_s * self.cfg.steps_per_mm;
        let smax = self.cfg.max_speed_mm_s * self.cfg.steps_per_mm;
        if !(speed > 0.0 && speed <= smax) {
            return Err(ClawError::Speed { speed, max: smax });
        }
        self.hw.move_to(target, speed)
    }

    /// Opens to the end stop at full speed.
    pub fn open_max(&mut self) -> Result<(), ClawError> {
        self.command(0, self.cfg.max_speed_mm_s)
    }

    /// Closes until contact, checks the diameter, and squeezes to the holding force. On a
    /// diameter out of range the claw is opened again before the error returns.
    pub fn grasp(&mut self) -> Result<Grip, ClawError> {
        let c = self.cfg;
        let inc = ((c.close_increment_mm * c.steps_per_mm).round() as i64).max(1);
        let max = c.max_steps();
        let mut pos = self.hw.position();
        let contact = loop {
            if self.hw.contact_force()? >= c.contact_force_n {
                break pos;
            }
            if pos >= max {
                self.open_max()?;
                return Err(ClawError::NoContact {
                    closed_mm: c.closed_diameter_mm(),
                });
            }
            pos = (pos + inc).min(max);
            self.command(pos, c.close_speed_mm_s)?;
        };
        let diameter = c.opening_mm(contact);
        if diameter < c.min_fruit_mm || diameter > c.max_fruit_mm {
            self.open_max()?;
            return Err(ClawError::OutOfRange {
                diameter_mm: diameter,
                min_mm: c.min_fruit_mm,
                max_mm: c.max_fruit_mm,
            });
        }
        // Squeeze to the holding force, never past the force limit.
        let mut force = self.hw.contact_force()?;
        loop {
            if force > c.max_force_n {
                // Back off one increment, then report.
                self.command((pos - inc).max(0), c.close_speed_mm_s)?;
                return Err(ClawError::Overforce {
                    force_n: force,
                    max_n: c.max_force_n,
                });
            }
            if force >= c.hold_force_n || pos >= max {
                break;
            }
            pos = (pos + inc).min(max);
            self.command(pos, c.close_speed_mm_s)?;
            force = self.hw.contact_force()?;
        }
        Ok(Grip {
            diameter_mm: diameter,
            force_n: force,
            position_steps: pos,
        })
    }

    /// Whether the claw still feels the fruit.
    pub fn holding(&mut self) -> Result<bool, ClawError> {
        Ok(self.hw.contact_force()? >= self.cfg.contact_force_n)
    }

    /// Opens fully, dropping whatever is held.
    pub fn release(&mut self) -> Result<(), ClawError> {
        self.open_max()
    }
}

/// A simulated claw: a stepper with the same limits, flexible fingers of stiffness
/// `stiffness_n_per_mm` around a fruit of `fruit_diameter_mm` (if one is between them),
/// and force-sensor noise.
#[derive(Debug, Clone)]
pub struct SimClaw {
    /// The simulated claw's config.
    pub cfg: ClawConfig,
    steps: i64,
    /// Diameter of the fruit between the fingers, mm (set by the simulated world).
    pub fruit_diameter_mm: Option<f64>,
    /// Contact stiffness of a fruit, N per mm of squeeze.
    pub stiffness_n_per_mm: f64,
    /// Standard deviation of the force reading, N.
    pub force_noise_n: f64,
    /// Time spent moving, s.
    pub elapsed_s: f64,
    rng: ChaCha8Rng,
}

impl SimClaw {
    /// An open claw with no fruit, its force noise drawn from `seed`.
    pub fn new(cfg: ClawConfig, seed: u64) -> Self {
        SimClaw {
            cfg,
            steps: 0,
            fruit_diameter_mm: None,
            stiffness_n_per_mm: 0.8,
            force_noise_n: 0.05,
            elapsed_s: 0.0,
            rng: ChaCha8Rng::seed_from_u64(seed),
        }
    }
    /// Current finger opening, mm.
    pub fn opening_mm(&self) -> f64 {
        self.cfg.opening_mm(self.steps)
    }
}

impl Stepper for SimClaw {
    fn position(&self) -> i64 {
        self.steps
    }
    fn move_to(&mut self, target: i64, speed: f64) -> Result<(), ClawError> {
        // The driver has its own limits: a controller bug must not drive the nut into the stop.
        let max = self.cfg.max_steps();
        if target < 0 || target > max {
            return Err(ClawError::Travel { target, max });
        }
        let smax = self.cfg.max_speed_mm_s * self.cfg.steps_per_mm;
        if !(speed > 0.0 && speed <= smax * (1.0 + 1e-12)) {
            return Err(ClawError::Speed { speed, max: smax });
        }
        self.elapsed_s += (target - self.steps).abs() as f64 / speed;
        self.steps = target;
        Ok(())
    }
}

impl ClawHardware for SimClaw {
    fn contact_force(&mut self) -> Result<f64, ClawError> {
        let squeeze = self
            .fruit_diameter_mm
            .map_or(0.0, |d| (d - self.opening_mm()).max(0.0));
        Ok(
            (self.stiffness_n_per_mm * squeeze + self.force_noise_n * gaussian(&mut self.rng))
                .max(0.0),
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn claw(fruit: Option<f64>) -> ClawController<SimClaw> {
        let mut hw = SimClaw::new(ClawConfig::default(), 1);
        hw.fruit_diameter_mm = fruit;
        ClawController::new(hw, ClawConfig::default()).unwrap()
    }

    #[test]
    fn grasps_fruit_in_range_and_measures_its_diameter() {
        for d in [50.0, 65.0, 80.0] {
            let mut c = claw(Some(d));
            c.open_max().unwrap();
            let g = c.grasp().unwrap();
            // Contact within one increment (0.5 mm of opening) plus the threshold's squeeze
            // (1 N / 0.8 N/mm) and sensor noise.
            assert!(
                g.diameter_mm <= d && g.diameter_mm > d - 2.2,
                "{g:?} for {d}"
            );
            assert!(g.force_n >= 4.0 && g.force_n < 12.0, "{g:?}");
            assert!(c.holding().unwrap());
            c.release().unwrap();
            assert_eq!(c.hw.position(), 0);
            assert!(!c.holding().unwrap() || c.hw.opening_mm() < d);
        }
    }

    #[test]
    fn out_of_range_and_missing_fruit_fail_and_reopen() {
        let mut c = claw(Some(90.0));
        assert!(matches!(c.grasp(), Err(ClawError::OutOfRange { .. })));
        assert_eq!(c.hw.position(), 0);
        let mut c = claw(Some(45.0));
        assert!(matches!(c.grasp(), Err(ClawError::OutOfRange { .. })));
        let mut c = claw(Some(30.0));
        assert!(matches!(c.grasp(), Err(ClawError::NoContact { .. })));
        assert_eq!(c.hw.position(), 0);
        let mut c = claw(None);
        assert!(matches!(c.grasp(), Err(ClawError::NoContact { .. })));
    }

    #[test]
    fn commands_beyond_limits_are_refused() {
        let mut c = claw(None);
        assert_eq!(
            c.command(-1, 5.0),
            Err(ClawError::Travel {
                target: -1,
                max: 6000
            })
        );
        assert!(matches!(
            c.command(6001, 5.0),
            Err(ClawError::Travel { .. })
        ));
        assert!(matches!(c.command(100, 26.0), Err(ClawError::Speed { .. })));
        assert!(matches!(c.command(100, 0.0), Err(ClawError::Speed { .. })));
        // The simulated driver refuses too, independent of the controller.
        assert!(c.hw.move_to(7000, 100.0).is_err());
        assert_eq!(c.hw.position(), 0);
        // A stiff fruit overloads the force limit and is reported.
        let mut hw = SimClaw::new(ClawConfig::default(), 1);
        hw.fruit_diameter_mm = Some(60.0);
        // Opening steps by 0.5 mm per increment: first contact at 59.5 mm is 20 N.
        hw.stiffness_n_per_mm = 40.0;
        hw.force_noise_n = 0.0;
        let mut c = ClawController::new(hw, ClawConfig::default()).unwrap();
        assert!(matches!(c.grasp(), Err(ClawError::Overforce { .. })));
    }

    #[test]
    fn config_is_validated() {
        let bad = ClawConfig {
            travel_mm: 10.0,
            ..ClawConfig::default()
        };
        assert!(ClawController::new(SimClaw::new(bad, 0), bad).is_err());
        let bad = ClawConfig {
            hold_force_n: 0.5,
            ..ClawConfig::default()
        };
        assert!(bad.validate().is_err());
        let bad = ClawConfig {
            steps_per_mm: f64::NAN,
            ..ClawConfig::default()
        };
        assert!(bad.validate().is_err());
        assert!(ClawConfig::default().validate().is_ok());
        assert_eq!(ClawConfig::default().closed_diameter_mm(), 40.0);
    }
}
