//! The AUBO RPC framing: `b"SOF"`, one version byte `0x01`, a big-endian u32 body length,
//! then the body (UTF-8 JSON, or the `__login__` text frame).
//!
//! Verified against pyaubo-sdk 0.24.1 by capturing what its `RpcClient` sends to a TCP
//! listener: every frame, JSON call or login, starts `53 4f 46 01` followed by the length
//! (for example `53 4f 46 01 00 00 00 59` before an 89-byte `getInterfaceVersionCode` call).

use std::io::{self, Read, Write};

/// The first three bytes of every frame.
pub const MAGIC: &[u8; 3] = b"SOF";
/// The protocol version byte the SDK sends and the simulator accepts.
pub const VERSION: u8 = 0x01;
/// Header length: magic, version, u32 length.
pub const HEADER_LEN: usize = 8;
/// Largest body either side reads (a longer length field is an error, never an allocation).
pub const MAX_BODY: usize = 16 << 20;

/// A frame that could not be read or written.
#[derive(Debug, thiserror::Error)]
pub enum FrameError {
    /// The header does not start with `SOF`.
    #[error("bad frame: header {got:02x?} does not start with \"SOF\"")]
    BadMagic {
        /// The first three bytes received.
        got: [u8; 3],
    },
    /// A version byte other than 0x01.
    #[error("bad frame: version byte {0:#04x}, expected 0x01")]
    BadVersion(u8),
    /// A length field over [`MAX_BODY`] (or a body too long to send).
    #[error("bad frame: body of {len} bytes over the {max}-byte limit")]
    TooLong {
        /// The announced length.
        len: u64,
        /// The limit.
        max: usize,
    },
    /// The peer closed the connection (`mid_frame`: after part of a frame).
    #[error("connection closed by the peer{}", if *.mid_frame { " in the middle of a frame" } else { "" })]
    Closed {
        /// True when part of a frame had arrived.
        mid_frame: bool,
    },
    /// No complete frame within the read timeout.
    #[error("timed out waiting for a frame")]
    Timeout,
    /// Any other socket error.
    #[error("socket error: {0}")]
    Io(#[from] io::Error),
}

fn is_timeout(e: &io::Error) -> bool {
    matches!(
        e.kind(),
        io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
    )
}

/// Reads exactly `buf.len()` bytes; `started` says whether part of the frame came before.
fn read_full(r: &mut impl Read, buf: &mut [u8], started: bool) -> Result<(), FrameError> {
    let mut n = 0;
    while n < buf.len() {
        match r.read(&mut buf[n..]) {
            Ok(0) => {
                return Err(FrameError::Closed {
                    mid_frame: started || n > 0,
                });
            }
            Ok(k) => n += k,
            Err(e) if e.kind() == io::ErrorKind::Interrupted => {}
            Err(e) if is_timeout(&e) => return Err(FrameError::Timeout),
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::ConnectionReset
                        | io::ErrorKind::ConnectionAborted
                        | io::ErrorKind::BrokenPipe
                ) =>
            {
                return Err(FrameError::Closed {
                    mid_frame: started || n > 0,
                });
            }
            Err(e) => return Err(FrameError::Io(e)),
        }
    }
    Ok(())
}

/// Reads one frame and returns its body. The length is checked against `max` before any
/// body byte is read or allocated.
pub fn read_frame(r: &mut impl Read, max: usize) -> Result<Vec<u8>, FrameError> {
    let mut h = [0u8; HEADER_LEN];
    read_full(r, &mut h, false)?;
    if &h[..3] != MAGIC {
        return Err(FrameError::BadMagic {
            got: [h[0], h[1], h[2]],
        });
    }
    if h[3] != VERSION {
        return Err(FrameError::BadVersion(h[3]));
    }
    let len = u32::from_be_bytes([h[4], h[5], h[6], h[7]]) as usize;
    if len > max {
        return Err(FrameError::TooLong {
            len: len as u64,
            max,
        });
    }
    let mut body = vec![0u8; len];
    read_full(r, &mut body, true)?;
    Ok(body)
}

/// The header and body of one frame, as sent on the wire.
pub fn encode_frame(body: &[u8]) -> Result<Vec<u8>, FrameError> {
    if body.len() > MAX_BODY {
        return Err(FrameError::TooLong {
            len: body.len() as u64,
            max: MAX_BODY,
        });
    }
    let mut out = Vec::with_capacity(HEADER_LEN + body.len());
    out.extend_from_slice(MAGIC);
    out.push(VERSION);
    out.extend_from_slice(&(body.len() as u32).to_be_bytes());
    out.extend_from_slice(body);
    Ok(out)
}

/// Writes one frame in a single `write_all` (so concurrent writers never interleave
/// a header with another frame's body) and flushes.
pub fn write_frame(w: &mut impl Write, body: &[u8]) -> Result<(), FrameError> {
    let frame = encode_frame(body)?;
    match w.write_all(&frame).and_then(|_| w.flush()) {
        Ok(()) => Ok(()),
        Err(e) if is_timeout(&e) => Err(FrameError::Timeout),
        Err(e)
            if matches!(
                e.kind(),
                io::ErrorKind::BrokenPipe
                    | io::ErrorKind::ConnectionReset
                    | io::ErrorKind::ConnectionAborted
            ) =>
        {
            Err(FrameError::Closed { mid_frame: false })
        }
        Err(e) => Err(FrameError::Io(e)),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_header_bytes() {
        let f = encode_frame(b"{}").unwrap();
        assert_eq!(f, b"SOF\x01\x00\x00\x00\x02{}");
        let body = read_frame(&mut &f[..], MAX_BODY).unwrap();
        assert_eq!(body, b"{}");
    }

    #[test]
    fn bad_headers_are_errors() {
        let e = read_frame(&mut &b"SOX\x01\x00\x00\x00\x00"[..], MAX_BODY).unwrap_err();
        assert!(matches!(e, FrameError::BadMagic { .. }), "{e}");
        let e = read_frame(&mut &b"SOF\x02\x00\x00\x00\x00"[..], MAX_BODY).unwrap_err();
        assert!(matches!(e, FrameError::BadVersion(2)), "{e}");
        // A 4 GiB length field is refused before any allocation.
        let e = read_frame(&mut &b"SOF\x01\xff\xff\xff\xff"[..], MAX_BODY).unwrap_err();
        assert!(
            matches!(
                e,
                FrameError::TooLong {
                    len: 0xffff_ffff,
                    ..
                }
            ),
            "{e}"
        );
        let e = read_frame(&mut &b"SOF\x01\x00\x00\x00\x05ab"[..], MAX_BODY).unwrap_err();
        assert!(matches!(e, FrameError::Closed { mid_frame: true }), "{e}");
        let e = read_frame(&mut &b""[..], MAX_BODY).unwrap_err();
        assert!(matches!(e, FrameError::Closed { mid_frame: false }), "{e}");
    }
}
