//! The device side of the claw protocol: the simulated claw ([`SimClaw`]: stepper limits,
//! flexible fingers, force noise) answering frames on a [`ClawLink`], with faults to inject
//! (corrupted reply checksums, silence) for tests of the master's retries and timeouts.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

use super::ClawLink;
use super::proto::{self, ClawState, NAK, Nak, Parsed, REPLY, Status, cmd};
use crate::claw::{ClawError, ClawHardware, SimClaw, Stepper};

/// Motor current at rest, mA, and its rise per newton of grip (a stepper driver's current
/// follows the load; the device reports it as the "current" feedback).
const IDLE_MA: f64 = 150.0;
const MA_PER_N: f64 = 120.0;

/// Faults the device can be told to show while it runs.
#[derive(Debug, Default)]
pub struct Faults {
    /// Corrupt the checksum of this many next replies.
    pub corrupt_replies: AtomicU32,
    /// Answer nothing while set.
    pub silent: AtomicBool,
}

/// A running device simulator; dropping the handle does not stop it, [`DeviceHandle::stop`]
/// does.
pub struct DeviceHandle {
    stop: Arc<AtomicBool>,
    /// Faults to inject, shared with the device thread.
    pub faults: Arc<Faults>,
    thread: Option<JoinHandle<ClawDevice>>,
}

impl DeviceHandle {
    /// Stops the device and returns it (with its claw and counters).
    pub fn stop(mut self) -> Option<ClawDevice> {
        self.stop.store(true, Ordering::SeqCst);
        self.thread.take().and_then(|t| t.join().ok())
    }
}

/// The simulated claw behind its driver.
pub struct ClawDevice {
    /// The simulated claw.
    pub claw: SimClaw,
    /// Address it answers to.
    pub addr: u8,
    /// Real seconds per simulated second of motion are divided by this (1: real time).
    pub speedup: f64,
    /// Blade runs done.
    pub cuts: u32,
    /// Requests received with a bad checksum.
    pub bad_requests: u32,
    cutting: bool,
}

impl ClawDevice {
    /// A device at address `addr` around `claw`.
    pub fn new(claw: SimClaw, addr: u8, speedup: f64) -> Self {
        ClawDevice {
            claw,
            addr,
            speedup: if speedup > 0.0 { speedup } else { 1.0 },
            cuts: 0,
            bad_requests: 0,
            cutting: false,
        }
    }

    /// Serves `link` in a background thread until stopped.
    pub fn spawn<L: ClawLink + Send + 'static>(self, mut link: L) -> DeviceHandle {
        let stop = Arc::new(AtomicBool::new(false));
        let faults = Arc::new(Faults::default());
        let (s, f) = (Arc::clone(&stop), Arc::clone(&faults));
        let thread = std::thread::spawn(move || {
            let mut dev = self;
            dev.serve(&mut link, &s, &f);
            dev
        });
        DeviceHandle {
            stop,
            faults,
            thread: Some(thread),
        }
    }

    /// Answers frames on `link` until `stop` is set or the link fails.
    pub fn serve<L: ClawLink>(&mut self, link: &mut L, stop: &AtomicBool, faults: &Faults) {
        let mut buf = Vec::new();
        let mut chunk = [0u8; 64];
        let _ = link.set_read_timeout(Duration::from_millis(20));
        while !stop.load(Ordering::SeqCst) {
            match link.read(&mut chunk) {
                Ok(n) => buf.extend_from_slice(&chunk[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::TimedOut | std::io::ErrorKind::WouldBlock
                    ) => {}
                Err(_) => return,
            }
            loop {
                let reply = match proto::parse(&buf) {
                    Parsed::Incomplete => break,
                    Parsed::Skip(n) => {
                        buf.drain(..n);
                        continue;
                    }
                    Parsed::BadCrc { len, .. } => {
                        buf.drain(..len);
                        self.bad_requests += 1;
                        Some(self.nak(0, Nak::BadFrame))
                    }
                    Parsed::Frame { frame, len } => {
                        buf.drain(..len);
                        (frame.addr == self.addr)
                            .then(|| self.handle(frame.command, &frame.payload))
                    }
                };
                let Some(mut bytes) = reply else { continue };
                if faults.silent.load(Ordering::SeqCst) {
                    continue;
                }
                if faults
                    .corrupt_replies
                    .fetch_update(Ordering::SeqCst, Ordering::SeqCst, |n| n.checked_sub(1))
                    .is_ok()
                    && let Some(last) = bytes.last_mut()
                {
                    *last ^= 0x5A;
                }
                if link.write_all(&bytes).and_then(|_| link.flush()).is_err() {
                    return;
                }
            }
        }
    }

    fn nak(&self, command: u8, why: Nak) -> Vec<u8> {
        proto::encode(self.addr, NAK, &[command, why as u8]).unwrap_or_default()
    }

    fn status(&mut self) -> Status {
        let force = self.claw.contact_force().unwrap_or(0.0);
        let pos = self.claw.position();
        let contact = force >= self.claw.cfg.contact_force_n;
        let state = if self.cutting {
            ClawState::Cutting
        } else if contact {
            ClawState::Holding
        } else {
            ClawState::Idle
        };
        Status {
            position_steps: pos as i32,
            force_n: force,
            current_ma: (IDLE_MA + MA_PER_N * force).min(f64::from(u16::MAX)) as u16,
            state,
            contact,
            at_open: pos == 0,
            at_closed: pos >= self.claw.cfg.max_steps(),
        }
    }

    /// Runs a move on the simulated stepper, taking its time (divided by `speedup`).
    fn drive(&mut self, target: i64, speed: f64) -> Result<(), Nak> {
        let before = self.claw.elapsed_s;
        self.claw.move_to(target, speed).map_err(|e| match e {
            ClawError::Travel { .. } => Nak::Travel,
            ClawError::Speed { .. } => Nak::Speed,
            _ => Nak::Fault,
        })?;
        let dt = (self.claw.elapsed_s - before) / self.speedup;
        std::thread::sleep(Duration::from_secs_f64(dt.clamp(0.0, 60.0)));
        Ok(())
    }

    fn handle(&mut self, command: u8, p: &[u8]) -> Vec<u8> {
        let u32_at = |i: usize| u32::from_le_bytes([p[i], p[i + 1], p[i + 2], p[i + 3]]);
        let result = match (command, p.len()) {
            (cmd::STATUS, 0) => Ok(()),
            (cmd::MOVE_TO, 8) => {
                let target = i32::from_le_bytes([p[0], p[1], p[2], p[3]]);
                self.drive(i64::from(target), f64::from(u32_at(4)))
            }
            (cmd::OPEN, 4) => self.drive(0, f64::from(u32_at(0))),
            (cmd::CLOSE, 6) => {
                let speed = f64::from(u32_at(0));
                let threshold = f64::from(u16::from_le_bytes([p[4], p[5]])) / 100.0;
                self.close(speed, threshold)
            }
            (cmd::CUT, 2) => {
                let ms = u16::from_le_bytes([p[0], p[1]]);
                if (1..=5000).contains(&ms) {
                    self.cutting = true;
                    std::thread::sleep(Duration::from_secs_f64(
                        f64::from(ms) / 1000.0 / self.speedup,
                    ));
                    self.cutting = false;
                    self.cuts += 1;
                    Ok(())
                } else {
                    Err(Nak::BadArgument)
                }
            }
            (cmd::RELEASE, 0) => {
                let c = self.claw.cfg;
                self.drive(0, c.max_speed_mm_s * c.steps_per_mm)
            }
            (cmd::STATUS..=cmd::RELEASE, _) => Err(Nak::BadArgument),
            _ => Err(Nak::UnknownCommand),
        };
        match result {
            Ok(()) => {
                let s = self.status();
                proto::encode(self.addr, command | REPLY, &s.encode()).unwrap_or_default()
            }
            Err(n) => self.nak(command, n),
        }
    }

    /// Closes in the configured increments until the force reaches `threshold` N or the
    /// closed stop.
    fn close(&mut self, speed: f64, threshold: f64) -> Result<(), Nak> {
        let c = self.claw.cfg;
        let inc = ((c.close_increment_mm * c.steps_per_mm).round() as i64).max(1);
        let max = c.max_steps();
        loop {
            if self.claw.contact_force().unwrap_or(0.0) >= threshold {
                return Ok(());
            }
            let pos = self.claw.position();
            if pos >= max {
                return Ok(());
            }
            self.drive((pos + inc).min(max), speed)?;
        }
    }
}
