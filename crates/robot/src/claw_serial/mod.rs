//! The claw on a serial line: a byte protocol between the arm computer (master) and the
//! stepper driver of the three-finger claw (device), the master ([`master::SerialClaw`],
//! over any [`ClawLink`]: a serial port via `serialport` in the field, a pseudo-terminal in
//! tests), and a device simulator ([`device::ClawDevice`]) that serves the simulated claw
//! ([`crate::claw::SimClaw`]) over the same bytes.
//!
//! # Protocol
//!
//! Every message, both ways, is one frame (multi-byte fields little-endian):
//!
//! | byte | field |
//! | --- | --- |
//! | 0 | start `0xA5` |
//! | 1 | device address (1 by default; a device ignores frames for another address) |
//! | 2 | command (request) or command `\| 0x80` (reply), `0xFF` for an error reply |
//! | 3 | payload length n, at most [`proto::MAX_PAYLOAD`] |
//! | 4..4+n | payload |
//! | 4+n, 5+n | CRC-16/MODBUS of bytes 1..4+n, low byte first (as Modbus RTU) |
//!
//! Requests and their payloads; every successful reply carries the [`proto::Status`] after
//! the command finished (moves reply once the nut has stopped):
//!
//! | cmd | name | payload |
//! | --- | --- | --- |
//! | `0x01` | STATUS | none |
//! | `0x02` | MOVE_TO | i32 target steps, u32 speed steps/s |
//! | `0x03` | OPEN | u32 speed steps/s (to the open stop, step 0) |
//! | `0x04` | CLOSE | u32 speed steps/s, u16 contact force cN: close until the force reaches it, or the closed stop |
//! | `0x05` | CUT | u16 blade time ms (1..=5000) |
//! | `0x06` | RELEASE | none (open at the device's top speed) |
//!
//! Status (10 bytes): i32 position steps, u16 force cN (0.01 N), u16 motor current mA,
//! u8 state (0 idle, 1 moving, 2 holding, 3 cutting, 4 fault), u8 flags (bit 0 contact,
//! bit 1 at the open stop, bit 2 at the closed stop).
//!
//! Error reply `0xFF`: payload [request command, code]; codes in [`proto::Nak`] (1 bad
//! frame or checksum, 2 unknown command, 3 bad argument, 4 outside the travel, 5 speed out
//! of range, 6 driver fault).
//!
//! Timeouts and retries: the master waits `timeout` (plus the move's own time at the
//! commanded speed) for a reply, and retries a command after a timeout, a bad checksum or
//! a bad-frame error reply, `retries` times. Every command is idempotent (absolute targets;
//! CLOSE stops at once when already in contact), so a retry after a lost reply is safe.

pub mod device;
pub mod master;
pub mod proto;

use std::io::{Read, Write};
use std::time::Duration;

pub use proto::LinkError;

/// A byte link to the claw: a serial port, or one end of a pseudo-terminal pair.
pub trait ClawLink: Read + Write {
    /// Sets how long one read waits for the first byte.
    fn set_read_timeout(&mut self, t: Duration) -> std::io::Result<()>;
    /// Drops bytes received but not yet read (stale replies before a retry).
    fn discard_input(&mut self) -> std::io::Result<()>;
}

fn sp_err(e: serialport::Error) -> std::io::Error {
    std::io::Error::other(e.to_string())
}

impl ClawLink for serialport::TTYPort {
    fn set_read_timeout(&mut self, t: Duration) -> std::io::Result<()> {
        serialport::SerialPort::set_timeout(self, t).map_err(sp_err)
    }
    fn discard_input(&mut self) -> std::io::Result<()> {
        serialport::SerialPort::clear(self, serialport::ClearBuffer::Input).map_err(sp_err)
    }
}

impl ClawLink for Box<dyn serialport::SerialPort> {
    fn set_read_timeout(&mut self, t: Duration) -> std::io::Result<()> {
        self.set_timeout(t).map_err(sp_err)
    }
    fn discard_input(&mut self) -> std::io::Result<()> {
        self.clear(serialport::ClearBuffer::Input).map_err(sp_err)
    }
}

/// Opens the claw's serial port (8N1, no flow control) at `baud`.
pub fn open_port(path: &str, baud: u32) -> Result<Box<dyn serialport::SerialPort>, LinkError> {
    serialport::new(path, baud)
        .timeout(Duration::from_millis(100))
        .open()
        .map_err(|e| LinkError::Open {
            path: path.to_string(),
            detail: e.to_string(),
        })
}
