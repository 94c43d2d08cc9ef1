//! Frames, checksum, commands and status of the claw's serial protocol (see [`super`]).

/// Start byte of every frame.
pub const START: u8 = 0xA5;
/// Largest payload of a frame.
pub const MAX_PAYLOAD: usize = 16;
/// Command byte of an error reply.
pub const NAK: u8 = 0xFF;
/// Bit set in the command byte of a reply.
pub const REPLY: u8 = 0x80;

/// Request commands.
pub mod cmd {
    /// Read the status.
    pub const STATUS: u8 = 0x01;
    /// Move the nut to an absolute position.
    pub const MOVE_TO: u8 = 0x02;
    /// Open to the open stop.
    pub const OPEN: u8 = 0x03;
    /// Close until contact.
    pub const CLOSE: u8 = 0x04;
    /// Run the stem-cutting blade.
    pub const CUT: u8 = 0x05;
    /// Open at top speed.
    pub const RELEASE: u8 = 0x06;

    /// The command's name, for errors.
    pub fn name(c: u8) -> &'static str {
        match c {
            STATUS => "STATUS",
            MOVE_TO => "MOVE_TO",
            OPEN => "OPEN",
            CLOSE => "CLOSE",
            CUT => "CUT",
            RELEASE => "RELEASE",
            _ => "unknown command",
        }
    }
}

/// Error codes of a `0xFF` reply.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Nak {
    /// 1: the request's checksum or length was wrong.
    BadFrame = 1,
    /// 2: no such command.
    UnknownCommand = 2,
    /// 3: a payload of the wrong size or value.
    BadArgument = 3,
    /// 4: a target outside the nut's travel.
    Travel = 4,
    /// 5: a speed outside the motor's range.
    Speed = 5,
    /// 6: the driver is faulted.
    Fault = 6,
}

impl Nak {
    /// What a code means.
    pub fn meaning(code: u8) -> &'static str {
        match code {
            1 => "bad frame or checksum",
            2 => "unknown command",
            3 => "bad argument",
            4 => "target outside the travel",
            5 => "speed out of range",
            6 => "driver fault",
            _ => "unknown error code",
        }
    }
}

/// A failed exchange with the claw.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum LinkError {
    /// The serial port could not be opened.
    #[error("cannot open the claw's serial port {path}: {detail}")]
    Open {
        /// The port's path.
        path: String,
        /// The driver's error.
        detail: String,
    },
    /// No complete reply within the timeout, on every try.
    #[error("claw did not answer {cmd} within {timeout_ms} ms ({tries} tries)")]
    Timeout {
        /// The command.
        cmd: &'static str,
        /// Tries made.
        tries: u32,
        /// Timeout of the last try, ms.
        timeout_ms: u64,
    },
    /// The reply's checksum was wrong on every try.
    #[error(
        "claw reply to {cmd} has a bad checksum {got:#06x} (computed {want:#06x}) on all {tries} tries"
    )]
    BadChecksum {
        /// The command.
        cmd: &'static str,
        /// Tries made.
        tries: u32,
        /// The checksum received.
        got: u16,
        /// The checksum of the bytes received.
        want: u16,
    },
    /// The device answered with an error code.
    #[error("claw refused {cmd}: error {code} ({meaning})")]
    Nak {
        /// The command.
        cmd: &'static str,
        /// The code.
        code: u8,
        /// Its meaning.
        meaning: &'static str,
    },
    /// A reply that does not fit the protocol (wrong command, length or address).
    #[error("bad claw reply to {cmd}: {detail}")]
    BadReply {
        /// The command.
        cmd: &'static str,
        /// What was wrong.
        detail: String,
    },
    /// The port failed.
    #[error("claw serial I/O error during {cmd}: {detail}")]
    Io {
        /// The command.
        cmd: &'static str,
        /// The error.
        detail: String,
    },
}

// The claw knows no link; the serial link turns into the claw's boxed link error here, so
// `?` works in the master and callers downcast to `LinkError` for the details.
impl From<LinkError> for crate::claw::ClawError {
    fn from(e: LinkError) -> Self {
        crate::claw::ClawError::Link(crate::claw::LinkFault(Box::new(e)))
    }
}

/// CRC-16/MODBUS (reflected polynomial 0xA001, initial value 0xFFFF).
pub fn crc16_modbus(data: &[u8]) -> u16 {
    let mut crc = 0xFFFFu16;
    for &b in data {
        crc ^= u16::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xA001
            } else {
                crc >> 1
            };
        }
    }
    crc
}

/// One frame's bytes; `None` when the payload is over [`MAX_PAYLOAD`].
pub fn encode(addr: u8, command: u8, payload: &[u8]) -> Option<Vec<u8>> {
    if payload.len() > MAX_PAYLOAD {
        return None;
    }
    let mut f = vec![START, addr, command, payload.len() as u8];
    f.extend_from_slice(payload);
    let crc = crc16_modbus(&f[1..]);
    f.extend_from_slice(&crc.to_le_bytes());
    Some(f)
}

/// A decoded frame.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ClawFrame {
    /// Device address.
    pub addr: u8,
    /// Command byte.
    pub command: u8,
    /// Payload.
    pub payload: Vec<u8>,
}

/// What [`parse`] found at the start of a buffer.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Parsed {
    /// Not enough bytes yet.
    Incomplete,
    /// Bytes before a start byte, or a length over the limit: drop this many and go on.
    Skip(usize),
    /// A frame whose checksum is wrong, `len` bytes long.
    BadCrc {
        /// Frame length, bytes.
        len: usize,
        /// Checksum received.
        got: u16,
        /// Checksum computed.
        want: u16,
    },
    /// A good frame, `len` bytes long.
    Frame {
        /// The frame.
        frame: ClawFrame,
        /// Frame length, bytes.
        len: usize,
    },
}

/// Looks for one frame at the start of `buf`.
pub fn parse(buf: &[u8]) -> Parsed {
    let Some(first) = buf.iter().position(|&b| b == START) else {
        return if buf.is_empty() {
            Parsed::Incomplete
        } else {
            Parsed::Skip(buf.len())
        };
    };
    if first > 0 {
        return Parsed::Skip(first);
    }
    if buf.len() < 4 {
        return Parsed::Incomplete;
    }
    let n = buf[3] as usize;
    if n > MAX_PAYLOAD {
        // Not a frame start after all: resynchronize on the next start byte.
        return Parsed::Skip(1);
    }
    let len = 4 + n + 2;
    if buf.len() < len {
        return Parsed::Incomplete;
    }
    let want = crc16_modbus(&buf[1..4 + n]);
    let got = u16::from_le_bytes([buf[4 + n], buf[5 + n]]);
    if got != want {
        return Parsed::BadCrc { len, got, want };
    }
    Parsed::Frame {
        frame: ClawFrame {
            addr: buf[1],
            command: buf[2],
            payload: buf[4..4 + n].to_vec(),
        },
        len,
    }
}

/// Motion state of the claw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ClawState {
    /// At rest, not touching.
    Idle = 0,
    /// The nut is moving.
    Moving = 1,
    /// At rest, feeling contact.
    Holding = 2,
    /// The blade is running.
    Cutting = 3,
    /// The driver is faulted.
    Fault = 4,
}

/// The claw's feedback, in every successful reply.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Status {
    /// Nut position, steps from the open stop.
    pub position_steps: i32,
    /// Contact force, N (sent in cN).
    pub force_n: f64,
    /// Motor current, mA.
    pub current_ma: u16,
    /// Motion state.
    pub state: ClawState,
    /// Contact flag (force at or over the device's contact threshold).
    pub contact: bool,
    /// At the open stop.
    pub at_open: bool,
    /// At the closed stop.
    pub at_closed: bool,
}

/// Status payload length, bytes.
pub const STATUS_LEN: usize = 10;

impl Status {
    /// The 10-byte payload.
    pub fn encode(&self) -> [u8; STATUS_LEN] {
        let mut b = [0u8; STATUS_LEN];
        b[0..4].copy_from_slice(&self.position_steps.to_le_bytes());
        let cn = (self.force_n * 100.0)
            .round()
            .clamp(0.0, f64::from(u16::MAX)) as u16;
        b[4..6].copy_from_slice(&cn.to_le_bytes());
        b[6..8].copy_from_slice(&self.current_ma.to_le_bytes());
        b[8] = self.state as u8;
        b[9] = u8::from(self.contact) | u8::from(self.at_open) << 1 | u8::from(self.at_closed) << 2;
        b
    }

    /// Decodes a payload; `None` when its length or state byte is wrong.
    pub fn decode(b: &[u8]) -> Option<Status> {
        if b.len() != STATUS_LEN {
            return None;
        }
        let state = match b[8] {
            0 => ClawState::Idle,
            1 => ClawState::Moving,
            2 => ClawState::Holding,
            3 => ClawState::Cutting,
            4 => ClawState::Fault,
            _ => return None,
        };
        Some(Status {
            position_steps: i32::from_le_bytes([b[0], b[1], b[2], b[3]]),
            force_n: f64::from(u16::from_le_bytes([b[4], b[5]])) / 100.0,
            current_ma: u16::from_le_bytes([b[6], b[7]]),
            state,
            contact: b[9] & 1 != 0,
            at_open: b[9] & 2 != 0,
            at_closed: b[9] & 4 != 0,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_matches_the_modbus_check_value() {
        // The catalogue check value of CRC-16/MODBUS over "123456789".
        assert_eq!(crc16_modbus(b"123456789"), 0x4B37);
        // A Modbus RTU request: 01 03 00 00 00 0A -> CRC C5 CD on the wire.
        let crc = crc16_modbus(&[0x01, 0x03, 0x00, 0x00, 0x00, 0x0A]);
        assert_eq!(crc.to_le_bytes(), [0xC5, 0xCD]);
    }

    #[test]
    fn frames_parse_resync_and_reject_bad_crc() {
        let f = encode(1, cmd::MOVE_TO, &[1, 2, 3, 4, 5, 6, 7, 8]).unwrap();
        match parse(&f) {
            Parsed::Frame { frame, len } => {
                assert_eq!(len, f.len());
                assert_eq!(frame.command, cmd::MOVE_TO);
                assert_eq!(frame.payload, [1, 2, 3, 4, 5, 6, 7, 8]);
            }
            p => panic!("{p:?}"),
        }
        assert_eq!(parse(&f[..5]), Parsed::Incomplete);
        let mut noisy = vec![0x00, 0x13];
        noisy.extend_from_slice(&f);
        assert_eq!(parse(&noisy), Parsed::Skip(2));
        let mut bad = f.clone();
        bad[5] ^= 0x40;
        assert!(matches!(parse(&bad), Parsed::BadCrc { .. }));
        // A start byte followed by an impossible length is skipped, not waited on.
        assert_eq!(parse(&[START, 1, 2, 200, 0]), Parsed::Skip(1));
        assert!(encode(1, 1, &[0; MAX_PAYLOAD + 1]).is_none());
    }

    #[test]
    fn status_round_trips() {
        let s = Status {
            position_steps: -12,
            force_n: 4.25,
            current_ma: 830,
            state: ClawState::Holding,
            contact: true,
            at_open: false,
            at_closed: true,
        };
        assert_eq!(Status::decode(&s.encode()), Some(s));
        let mut b = s.encode();
        b[8] = 9;
        assert_eq!(Status::decode(&b), None);
        assert_eq!(Status::decode(&b[..9]), None);
    }
}
