//! The master side of the claw protocol: commands with timeouts and retries over a
//! [`ClawLink`]. [`SerialClaw`] is also the claw's [`ClawHardware`], so the existing
//! [`crate::claw::ClawController`] (close until contact, diameter check, squeeze,
//! release) runs unchanged over the serial line.

use std::io::ErrorKind;
use std::time::{Duration, Instant};

use super::ClawLink;
use super::proto::{self, LinkError, NAK, Nak, Parsed, REPLY, Status, cmd};
use crate::claw::{ClawConfig, ClawError, ClawHardware, Stepper};

/// Address, timeout and retries of a link.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkOptions {
    /// Device address.
    pub addr: u8,
    /// Reply timeout of a command that does not move (a move adds its own duration).
    pub timeout: Duration,
    /// Extra tries after a timeout, a bad checksum or a bad-frame error reply.
    pub retries: u32,
}

impl Default for LinkOptions {
    fn default() -> Self {
        LinkOptions {
            addr: 1,
            timeout: Duration::from_millis(200),
            retries: 2,
        }
    }
}

/// Counts of what went wrong on the link and was recovered by a retry.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct LinkStats {
    /// Commands sent, retries included.
    pub sent: u64,
    /// Retries made.
    pub retries: u64,
    /// Replies dropped for a bad checksum.
    pub bad_checksums: u64,
    /// Tries that timed out.
    pub timeouts: u64,
}

/// The claw behind a serial link.
pub struct SerialClaw<L: ClawLink> {
    link: L,
    /// Address, timeout, retries.
    pub opts: LinkOptions,
    /// The claw's geometry and limits (to time moves and convert units).
    pub cfg: ClawConfig,
    /// The last status received.
    pub last: Status,
    /// What the link has recovered from.
    pub stats: LinkStats,
}

/// One try's failure: retryable or final.
enum Try {
    Retry(LinkError),
    Fail(LinkError),
}

impl<L: ClawLink> SerialClaw<L> {
    /// A master on `link`; reads the status once, so a dead line fails here.
    pub fn new(link: L, cfg: ClawConfig, opts: LinkOptions) -> Result<Self, LinkError> {
        let mut c = SerialClaw {
            link,
            opts,
            cfg,
            last: Status {
                position_steps: 0,
                force_n: 0.0,
                current_ma: 0,
                state: proto::ClawState::Idle,
                contact: false,
                at_open: false,
                at_closed: false,
            },
            stats: LinkStats::default(),
        };
        c.status()?;
        Ok(c)
    }

    /// One command: send, wait for the reply (up to `timeout + extra`), retry on a timeout,
    /// a bad checksum or a bad-frame error reply; returns the status in the reply.
    pub fn command(
        &mut self,
        command: u8,
        payload: &[u8],
        extra: Duration,
    ) -> Result<Status, LinkError> {
        let name = cmd::name(command);
        let frame =
            proto::encode(self.opts.addr, command, payload).ok_or_else(|| LinkError::BadReply {
                cmd: name,
                detail: "request payload over the frame limit".into(),
            })?;
        let timeout = self.opts.timeout + extra;
        let mut last = None;
        for attempt in 0..=self.opts.retries {
            if attempt > 0 {
                self.stats.retries += 1;
                // A late reply to the failed try must not be taken for this one's.
                let _ = self.link.discard_input();
            }
            self.stats.sent += 1;
            match self.try_once(name, command, &frame, timeout, attempt + 1) {
                Ok(s) => {
                    self.last = s;
                    return Ok(s);
                }
                Err(Try::Fail(e)) => return Err(e),
                Err(Try::Retry(e)) => last = Some(e),
            }
        }
        Err(last.unwrap_or(LinkError::Timeout {
            cmd: name,
            tries: 0,
            timeout_ms: timeout.as_millis() as u64,
        }))
    }

    fn try_once(
        &mut self,
        name: &'static str,
        command: u8,
        frame: &[u8],
        timeout: Duration,
        tries: u32,
    ) -> Result<Status, Try> {
        let io = |e: std::io::Error| {
            Try::Fail(LinkError::Io {
                cmd: name,
                detail: e.to_string(),
            })
        };
        self.link
            .write_all(frame)
            .and_then(|_| self.link.flush())
            .map_err(io)?;
        let deadline = Instant::now() + timeout;
        let mut buf: Vec<u8> = Vec::new();
        let mut chunk = [0u8; 64];
        loop {
            // Handle every complete frame already buffered before reading more.
            loop {
                match proto::parse(&buf) {
                    Parsed::Incomplete => break,
                    Parsed::Skip(n) => {
                        buf.drain(..n);
                    }
                    Parsed::BadCrc { got, want, .. } => {
                        self.stats.bad_checksums += 1;
                        return Err(Try::Retry(LinkError::BadChecksum {
                            cmd: name,
                            tries,
                            got,
                            want,
                        }));
                    }
                    Parsed::Frame { frame: f, len } => {
                        buf.drain(..len);
                        if f.addr != self.opts.addr {
                            continue; // another device's traffic
                        }
                        return self.check_reply(name, command, f.command, &f.payload);
                    }
                }
            }
            let now = Instant::now();
            if now >= deadline {
                self.stats.timeouts += 1;
                return Err(Try::Retry(LinkError::Timeout {
                    cmd: name,
                    tries,
                    timeout_ms: timeout.as_millis() as u64,
                }));
            }
            self.link
                .set_read_timeout((deadline - now).max(Duration::from_millis(1)))
                .map_err(io)?;
            match self.link.read(&mut chunk) {
                Ok(0) => std::thread::sleep(Duration::from_millis(1)),
                Ok(n) => buf.extend_from_slice(&chunk[..n]),
                Err(e)
                    if matches!(
                        e.kind(),
                        ErrorKind::TimedOut | ErrorKind::WouldBlock | ErrorKind::Interrupted
                    ) => {}
                Err(e) => return Err(io(e)),
            }
        }
    }

    fn check_reply(
        &self,
        name: &'static str,
        command: u8,
        got: u8,
        payload: &[u8],
    ) -> Result<Status, Try> {
        if got == NAK {
            let code = payload.get(1).copied().unwrap_or(0);
            let e = LinkError::Nak {
                cmd: name,
                code,
                meaning: Nak::meaning(code),
            };
            // The device saw a damaged request: sending it again may get through.
            return Err(if code == Nak::BadFrame as u8 {
                Try::Retry(e)
            } else {
                Try::Fail(e)
            });
        }
        if got != command | REPLY {
            return Err(Try::Fail(LinkError::BadReply {
                cmd: name,
                detail: format!(
                    "reply command {got:#04x}, expected {:#04x}",
                    command | REPLY
                ),
            }));
        }
        Status::decode(payload).ok_or_else(|| {
            Try::Fail(LinkError::BadReply {
                cmd: name,
                detail: format!("status payload of {} bytes is malformed", payload.len()),
            })
        })
    }

    /// Time a nut move of `steps` takes at `speed` steps/s (the reply comes after it).
    fn move_time(steps: f64, speed: f64) -> Duration {
        Duration::from_secs_f64((steps.abs() / speed.max(1.0)).min(600.0))
    }

    /// The claw's status now.
    pub fn status(&mut self) -> Result<Status, LinkError> {
        self.command(cmd::STATUS, &[], Duration::ZERO)
    }

    /// Moves the nut to `target` steps at `speed` steps/s.
    pub fn move_steps(&mut self, target: i32, speed: u32) -> Result<Status, LinkError> {
        let mut p = target.to_le_bytes().to_vec();
        p.extend_from_slice(&speed.to_le_bytes());
        let t = Self::move_time(
            f64::from(target - self.last.position_steps),
            f64::from(speed),
        );
        self.command(cmd::MOVE_TO, &p, t)
    }

    /// Opens to the open stop at `speed_mm_s`.
    pub fn open(&mut self, speed_mm_s: f64) -> Result<Status, LinkError> {
        let speed = (speed_mm_s * self.cfg.steps_per_mm).round() as u32;
        let t = Self::move_time(f64::from(self.last.position_steps), f64::from(speed));
        self.command(cmd::OPEN, &speed.to_le_bytes(), t)
    }

    /// Closes at `speed_mm_s` until the force reaches `contact_n` or the closed stop.
    pub fn close_until_contact(
        &mut self,
        speed_mm_s: f64,
        contact_n: f64,
    ) -> Result<Status, LinkError> {
        let speed = (speed_mm_s * self.cfg.steps_per_mm).round() as u32;
        let cn = (contact_n * 100.0).round().clamp(0.0, f64::from(u16::MAX)) as u16;
        let mut p = speed.to_le_bytes().to_vec();
        p.extend_from_slice(&cn.to_le_bytes());
        let rest = self.cfg.max_steps() as f64 - f64::from(self.last.position_steps);
        let t = Self::move_time(rest, f64::from(speed));
        self.command(cmd::CLOSE, &p, t)
    }

    /// Runs the stem-cutting blade for `ms` milliseconds.
    pub fn cut(&mut self, ms: u16) -> Result<Status, LinkError> {
        self.command(
            cmd::CUT,
            &ms.to_le_bytes(),
            Duration::from_millis(u64::from(ms)),
        )
    }

    /// Opens fully at the device's top speed.
    pub fn release(&mut self) -> Result<Status, LinkError> {
        let speed = self.cfg.max_speed_mm_s * self.cfg.steps_per_mm;
        let t = Self::move_time(f64::from(self.last.position_steps), speed);
        self.command(cmd::RELEASE, &[], t)
    }

    /// The link, e.g. to close it.
    pub fn into_link(self) -> L {
        self.link
    }
}

impl<L: ClawLink> Stepper for SerialClaw<L> {
    fn position(&self) -> i64 {
        i64::from(self.last.position_steps)
    }
    fn move_to(&mut self, target: i64, speed: f64) -> Result<(), ClawError> {
        let t = i32::try_from(target).map_err(|_| ClawError::Travel {
            target,
            max: self.cfg.max_steps(),
        })?;
        if !(speed.is_finite() && speed >= 1.0 && speed <= f64::from(u32::MAX)) {
            return Err(ClawError::Speed {
                speed,
                max: self.cfg.max_speed_mm_s * self.cfg.steps_per_mm,
            });
        }
        self.move_steps(t, speed.round() as u32)?;
        Ok(())
    }
}

impl<L: ClawLink> ClawHardware for SerialClaw<L> {
    fn contact_force(&mut self) -> Result<f64, ClawError> {
        Ok(self.status()?.force_n)
    }
}
