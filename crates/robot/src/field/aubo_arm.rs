//! The [`Arm`] over an AUBO controller ([`AuboClient`]): each checked joint move is sent as
//! one `moveJoint` and waited for (`getExecId` until -1), then the joints are read back.
//! Any link failure (connection lost, no arrival in time, a controller error) makes the arm
//! *lost*: a stop is attempted where the connection still stands, and every later command
//! is refused without sending anything, so nothing is commanded after a failure. An
//! operator's interrupt (the flag in [`AuboArm::interrupt`], set by SIGINT in `deploy run`)
//! stops a move in progress at once (`stopMove`) and leaves the arm refusing commands too.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use crate::arm::{Arm, ArmError, AuboI5, joint_distance};
use crate::aubo::client::{AuboClient, AuboError, ClientOptions};
use crate::joints::Joints;
use crate::trajectory::JointMove;

/// An Aubo i5 behind its controller.
pub struct AuboArm {
    client: AuboClient,
    /// The controlled robot's name (the controller's first, `rob1` on a stock controller).
    pub robot: String,
    joints: Joints,
    lost: Option<String>,
    /// Largest allowed gap between a move's start and the measured joints, rad.
    pub start_tolerance: f64,
    /// Largest allowed gap between a move's end and the joints read after arrival, rad.
    pub arrival_tolerance: f64,
    /// Moves sent to the controller.
    pub moves_sent: usize,
    /// Set from elsewhere (a signal handler) to stop the arm: checked while a move runs.
    pub interrupt: Option<Arc<AtomicBool>>,
}

/// Polling period while a move runs.
const POLL: Duration = Duration::from_millis(10);

/// Whether an error leaves the connection usable for a stop command.
fn connection_stands(e: &AuboError) -> bool {
    !matches!(
        e,
        AuboError::ConnectionLost { .. } | AuboError::Broken(_) | AuboError::BadFrame { .. }
    )
}

impl AuboArm {
    /// Connects, logs in, takes the controller's first robot and reads its joints.
    /// `kin` and `min_flange_z` are what every target is checked against before sending.
    pub fn connect(
        addr: &str,
        kin: AuboI5,
        min_flange_z: f64,
        user: &str,
        password: &str,
    ) -> Result<AuboArm, AuboError> {
        let mut client = AuboClient::connect(addr, kin, ClientOptions::default())?;
        client.min_flange_z = min_flange_z;
        client.login(user, password)?;
        let names = client.robot_names()?;
        let robot = names.first().cloned().ok_or_else(|| AuboError::BadJson {
            during: "getRobotNames".into(),
            detail: "the controller has no robot".into(),
        })?;
        let joints = client.joint_positions(&robot)?;
        Ok(AuboArm {
            client,
            robot,
            joints,
            lost: None,
            start_tolerance: 1e-3,
            arrival_tolerance: 2e-3,
            moves_sent: 0,
            interrupt: None,
        })
    }

    /// Why the arm is lost, if it is.
    pub fn lost(&self) -> Option<&str> {
        self.lost.as_deref()
    }

    /// Stops every motion at once (`stopMove(quick, all_tasks)`), unless the link is gone.
    pub fn stop(&mut self) -> Result<(), AuboError> {
        if self.lost.is_some() {
            return Ok(());
        }
        self.client.stop_move(&self.robot, true, true)
    }

    /// Marks the arm lost after `e`, stopping it first where the connection stands.
    fn fail(&mut self, e: AuboError) -> ArmError {
        let mut detail = e.to_string();
        if connection_stands(&e) {
            if let Err(s) = self.client.stop_move(&self.robot, true, true) {
                detail.push_str(&format!("; stopping the arm failed too: {s}"));
            } else {
                detail.push_str("; arm stopped");
            }
        }
        self.lost = Some(detail.clone());
        ArmError::Link(detail)
    }

    fn interrupted(&self) -> bool {
        self.interrupt
            .as_ref()
            .is_some_and(|f| f.load(Ordering::SeqCst))
    }

    /// Waits for the move to end (`getExecId` until -1, as the SDK's `waitArrival`),
    /// stopping the arm at once if interrupted meanwhile.
    fn wait_arrival(&mut self, timeout: Duration) -> Result<Joints, ArmError> {
        let robot = self.robot.clone();
        let t0 = Instant::now();
        loop {
            if self.interrupted() {
                let detail = match self.client.stop_move(&robot, true, true) {
                    Ok(()) => "interrupted by the operator; arm stopped".to_string(),
                    Err(e) => format!("interrupted by the operator; stopping the arm failed: {e}"),
                };
                self.lost = Some(detail.clone());
                return Err(ArmError::Link(detail));
            }
            match self.client.exec_id(&robot) {
                Ok(-1) => break,
                Ok(_) => {}
                Err(e) => return Err(self.fail(e)),
            }
            if t0.elapsed() > timeout {
                return Err(self.fail(AuboError::Timeout {
                    during: "wait for arrival".into(),
                    timeout,
                }));
            }
            std::thread::sleep(POLL);
        }
        self.client
            .joint_positions(&robot)
            .map_err(|e| self.fail(e))
    }

    /// Closes the connection.
    pub fn disconnect(self) {
        self.client.disconnect();
    }
}

impl Arm for AuboArm {
    fn joints(&self) -> Joints {
        self.joints
    }

    fn execute(&mut self, mv: &JointMove) -> Result<(), ArmError> {
        if let Some(why) = &self.lost {
            return Err(ArmError::Link(format!(
                "nothing sent: the link failed earlier ({why})"
            )));
        }
        if joint_distance(&mv.start, &self.joints) > self.start_tolerance {
            return Err(ArmError::StartMismatch {
                start: mv.start,
                actual: self.joints,
            });
        }
        self.client.kin.check_move(mv, self.client.min_flange_z)?;
        // The controller plans its own synchronized trapezoid; capped at our (scaled)
        // limits it is the move we planned and checked.
        let l = self.client.kin.limits;
        let v = l.max_velocity.iter().copied().fold(0.0, f64::max);
        let a = l.max_acceleration.iter().copied().fold(0.0, f64::max);
        let robot = self.robot.clone();
        self.moves_sent += 1;
        if let Err(e) = self.client.move_joint(&robot, &mv.end, a, v) {
            return Err(match e {
                // Refused before sending: the link is fine, the move is not.
                AuboError::Limit(l) => ArmError::Limit(l),
                e => self.fail(e),
            });
        }
        // Twice the planned time plus slack: a controller slower than that has a problem.
        let timeout = Duration::from_secs_f64(2.0 * mv.duration() + 5.0);
        let q = self.wait_arrival(timeout)?;
        self.joints = q;
        if joint_distance(&q, &mv.end) > self.arrival_tolerance {
            let e = AuboError::BadJson {
                during: "arrival".into(),
                detail: format!("the arm stopped at {q:?}, not at the target {:?}", mv.end),
            };
            return Err(self.fail(e));
        }
        Ok(())
    }
}
