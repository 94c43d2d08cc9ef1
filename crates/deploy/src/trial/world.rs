//! The simulated world of a trial: the true fruit, the true flange pose, what the claw holds,
//! and the rig (arm, claw, camera mount) with this trial's calibration errors. The arm and
//! the claw are the ordinary simulated hardware wrapped so that each move tells the world.

use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use std::cell::RefCell;
use std::rc::Rc;

use citrus_data::synth::FruitTruth;

use citrus_robot::arm::{Arm, ArmError, SimArm};
use citrus_robot::claw::{ClawController, ClawError, ClawHardware, SimClaw, Stepper};
use citrus_robot::config::{Robot, SimulationConfig};
use citrus_robot::handeye::HandEyeMode;
use citrus_robot::joints::Joints;
use citrus_robot::noise::gaussian;
use citrus_robot::pick::tcp_position;
use citrus_robot::trajectory::JointMove;

use super::error::TrialError;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum FruitState {
    OnTree,
    Held { cut: bool, doomed: bool },
    InBasket,
    OnGround,
}

pub(super) struct WorldFruit {
    centre: Vector3<f64>,
    radius_mm: f64,
    pub(super) state: FruitState,
    /// The claw enveloped this fruit at some point.
    pub(super) positioned: bool,
}

/// The simulated world shared by the arm and the claw.
pub(super) struct World {
    pub(super) fruits: Vec<WorldFruit>,
    flange: Isometry3<f64>,
    held: Option<usize>,
    capture_tried: bool,
    tcp_offset: f64,
    open_diameter_mm: f64,
    basket_flange: Isometry3<f64>,
    sim: SimulationConfig,
    rng: ChaCha8Rng,
}

impl World {
    /// Decides which fruit (if any) is between the fingers as they start to close.
    fn try_capture(&mut self) {
        let tcp = tcp_position(&self.flange, self.tcp_offset);
        let approach = self.flange.rotation * Vector3::z();
        let s = &self.sim;
        let mut best: Option<(f64, usize, f64, f64)> = None;
        for (i, f) in self.fruits.iter().enumerate() {
            if f.state != FruitState::OnTree {
                continue;
            }
            let d = (f.centre - tcp) * 1e3;
            let ea = d.dot(&approach);
            let el = (d - ea * approach).norm();
            let lat = self.open_diameter_mm / 2.0 - f.radius_mm + s.capture_margin_mm;
            if lat > 0.0
                && el <= lat
                && ea <= s.axial_tolerance_far_mm
                && ea >= -s.axial_tolerance_near_mm
            {
                let dist = d.norm();
                if best.is_none_or(|b| dist < b.0) {
                    best = Some((
                        dist,
                        i,
                        el / lat,
                        ea.max(0.0) / s.axial_tolerance_far_mm.max(1e-9),
                    ));
                }
            }
        }
        if let Some((_, i, lat_frac, ax_frac)) = best {
            let p = (s.slip_probability
                + s.off_centre_slip * (lat_frac * lat_frac + ax_frac * ax_frac)
                + s.stem_cut_failure)
                .min(1.0);
            let doomed = self.rng.random::<f64>() < p;
            self.fruits[i].state = FruitState::Held { cut: false, doomed };
            self.fruits[i].positioned = true;
            self.held = Some(i);
        }
    }

    fn held_diameter(&self) -> Option<f64> {
        self.held.map(|i| 2.0 * self.fruits[i].radius_mm)
    }

    fn release(&mut self) {
        if let Some(i) = self.held.take() {
            let at_basket =
                (self.flange.translation.vector - self.basket_flange.translation.vector).norm()
                    < 0.05;
            self.fruits[i].state = match self.fruits[i].state {
                FruitState::Held { cut: true, .. } if at_basket => FruitState::InBasket,
                FruitState::Held { cut: true, .. } => FruitState::OnGround,
                _ => FruitState::OnTree,
            };
        }
        self.capture_tried = false;
    }

    /// The arm moved: a held fruit's stem is cut by the first move (the wrist turn); a
    /// doomed fruit leaves the fingers then.
    fn arm_moved(&mut self, flange: Isometry3<f64>) {
        self.flange = flange;
        if let Some(i) = self.held
            && let FruitState::Held { doomed, .. } = self.fruits[i].state
        {
            if doomed {
                self.fruits[i].state = FruitState::OnGround;
                self.held = None;
            } else {
                self.fruits[i].state = FruitState::Held { cut: true, doomed };
            }
        }
    }
}

/// The simulated arm, telling the world where the flange went.
pub(super) struct WorldArm {
    pub(super) arm: SimArm,
    world: Rc<RefCell<World>>,
}

impl Arm for WorldArm {
    fn joints(&self) -> Joints {
        self.arm.joints()
    }
    fn execute(&mut self, mv: &JointMove) -> Result<(), ArmError> {
        self.arm.execute(mv)?;
        self.world.borrow_mut().arm_moved(self.arm.flange_pose());
        Ok(())
    }
}

/// The simulated claw, capturing and releasing the world's fruit.
pub(super) struct WorldClaw {
    pub(super) claw: SimClaw,
    world: Rc<RefCell<World>>,
}

impl Stepper for WorldClaw {
    fn position(&self) -> i64 {
        self.claw.position()
    }
    fn move_to(&mut self, target: i64, speed: f64) -> Result<(), ClawError> {
        let before = self.claw.position();
        self.claw.move_to(target, speed)?;
        let mut w = self.world.borrow_mut();
        if target > before && w.held.is_none() && !w.capture_tried {
            w.capture_tried = true;
            w.try_capture();
        } else if target == 0 {
            w.release();
        }
        Ok(())
    }
}

impl ClawHardware for WorldClaw {
    fn contact_force(&mut self) -> Result<f64, ClawError> {
        self.claw.fruit_diameter_mm = self.world.borrow().held_diameter();
        self.claw.contact_force()
    }
}

/// The robot in the world: arm, claw and the camera's true mount, with the calibration
/// errors drawn for this trial.
pub(super) struct Rig {
    pub(super) world: Rc<RefCell<World>>,
    pub(super) arm: WorldArm,
    pub(super) claw: ClawController<WorldClaw>,
    /// Where the camera really is (the configured mount times the calibration error).
    true_mount: Isometry3<f64>,
    /// Calibration error drawn: degrees and mm.
    pub(super) hand_eye_error: [f64; 2],
}

impl Rig {
    /// Draws this robot's calibration errors from `rng` (hand-eye rotation and translation,
    /// then joint offsets) and builds the arm, the claw and the world, in that order.
    pub(super) fn new(robot: &Robot, rng: &mut ChaCha8Rng) -> Result<Rig, TrialError> {
        let sim = &robot.cfg.simulation;
        let rot_err = UnitQuaternion::from_scaled_axis(
            Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng))
                * sim.hand_eye_rot_error_deg.to_radians(),
        );
        let trans_err = Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng))
            * sim.hand_eye_trans_error_mm
            * 1e-3;
        let true_mount = Isometry3::from_parts(Translation3::from(trans_err), rot_err)
            * robot.hand_eye.transform;
        let hand_eye_error = [
            true_mount
                .rotation
                .angle_to(&robot.hand_eye.transform.rotation)
                .to_degrees(),
            (true_mount.translation.vector - robot.hand_eye.transform.translation.vector).norm()
                * 1e3,
        ];
        let mut offsets = [0.0; 6];
        for o in offsets.iter_mut() {
            *o = sim.joint_offset_rad * gaussian(rng);
        }
        let start = robot.cfg.arm.home_joints;
        let arm_sim = SimArm::new(
            robot.kin.clone(),
            start,
            offsets,
            sim.joint_noise_rad,
            robot.pick.min_flange_z,
            rng.random(),
        )?;
        // The offsets shift the true pose; the encoders read `start`.
        let basket_flange = robot.kin.fk(&robot.pick.basket_joints);
        let world = Rc::new(RefCell::new(World {
            fruits: Vec::new(),
            flange: arm_sim.flange_pose(),
            held: None,
            capture_tried: false,
            tcp_offset: robot.pick.grasp.tcp_offset,
            open_diameter_mm: robot.cfg.claw.open_diameter_mm,
            basket_flange,
            sim: sim.clone(),
            rng: ChaCha8Rng::seed_from_u64(rng.random()),
        }));
        let arm = WorldArm {
            arm: arm_sim,
            world: world.clone(),
        };
        let claw = ClawController::new(
            WorldClaw {
                claw: SimClaw::new(robot.cfg.claw, rng.random()),
                world: world.clone(),
            },
            robot.cfg.claw,
        )?;
        Ok(Rig {
            world,
            arm,
            claw,
            true_mount,
            hand_eye_error,
        })
    }

    /// (true, estimated) camera pose in the base frame now: an eye-in-hand camera moves
    /// with the true flange, and the robot believes the flange is where its encoders say.
    pub(super) fn camera_poses(&self, robot: &Robot) -> (Isometry3<f64>, Isometry3<f64>) {
        match robot.hand_eye.mode {
            HandEyeMode::EyeToHand => (self.true_mount, robot.hand_eye.transform),
            HandEyeMode::EyeInHand => (
                self.arm.arm.flange_pose() * self.true_mount,
                robot.kin.fk(&self.arm.joints()) * robot.hand_eye.transform,
            ),
        }
    }

    /// Hangs a frame's true fruit in the world (camera frame mm -> base frame m).
    pub(super) fn place_fruit(&self, truth: &[FruitTruth], true_cam: &Isometry3<f64>) {
        self.world.borrow_mut().fruits = truth
            .iter()
            .map(|f| WorldFruit {
                centre: (true_cam * Point3::from(Vector3::from(f.center_mm) * 1e-3)).coords,
                radius_mm: f.radius_mm,
                state: FruitState::OnTree,
                positioned: false,
            })
            .collect();
    }

    /// Simulated robot time so far (arm and claw motion), s.
    pub(super) fn robot_time_s(&self) -> f64 {
        self.arm.arm.elapsed_s + self.claw.hw.claw.elapsed_s
    }
}
