//! A CDR (XCDR1, as ROS 2's Fast DDS serializes rosbag2 messages) reader for the few ROS 2
//! messages a RealSense recording holds: a 4-byte encapsulation header (`00 01 00 00` is
//! little-endian CDR, `00 00 00 00` big-endian), then the fields, each primitive aligned to
//! its own size counted from the end of that header; strings are a u32 length including
//! the terminating NUL, then the bytes; sequences a u32 count, then the elements.

use thiserror::Error;

/// Why a CDR message could not be read.
#[derive(Debug, Error, PartialEq, Eq)]
pub enum CdrError {
    /// The message ends before the field.
    #[error("message ends at byte {len} while reading {what} at byte {at}")]
    Truncated {
        /// The field being read.
        what: &'static str,
        /// Its offset, bytes (from the message start).
        at: usize,
        /// Message length, bytes.
        len: usize,
    },
    /// An encapsulation header other than plain CDR.
    #[error("unsupported CDR encapsulation {0:02x?} (expected plain CDR, 00 00 or 00 01)")]
    Encapsulation([u8; 2]),
    /// A string without its NUL or not UTF-8.
    #[error("bad string in {what} at byte {at}")]
    BadString {
        /// The field being read.
        what: &'static str,
        /// Its offset, bytes.
        at: usize,
    },
}

/// A cursor over one CDR message.
pub struct Cdr<'a> {
    buf: &'a [u8],
    pos: usize,
    little: bool,
}

/// Bytes of the encapsulation header; alignment counts from its end.
const HEADER: usize = 4;

impl<'a> Cdr<'a> {
    /// Reads the encapsulation header.
    pub fn new(buf: &'a [u8]) -> Result<Self, CdrError> {
        if buf.len() < HEADER {
            return Err(CdrError::Truncated {
                what: "encapsulation header",
                at: 0,
                len: buf.len(),
            });
        }
        let little = match [buf[0], buf[1]] {
            [0, 0] => false,
            [0, 1] => true,
            other => return Err(CdrError::Encapsulation(other)),
        };
        Ok(Cdr {
            buf,
            pos: HEADER,
            little,
        })
    }

    fn take(&mut self, n: usize, align: usize, what: &'static str) -> Result<&'a [u8], CdrError> {
        let rel = self.pos - HEADER;
        let start = self.pos + (align - rel % align) % align;
        let end = start.checked_add(n).filter(|&e| e <= self.buf.len());
        match end {
            Some(end) => {
                self.pos = end;
                Ok(&self.buf[start..end])
            }
            None => Err(CdrError::Truncated {
                what,
                at: start,
                len: self.buf.len(),
            }),
        }
    }

    /// A u32.
    pub fn u32(&mut self, what: &'static str) -> Result<u32, CdrError> {
        let b: [u8; 4] = self.take(4, 4, what)?.try_into().expect("4 bytes");
        Ok(if self.little {
            u32::from_le_bytes(b)
        } else {
            u32::from_be_bytes(b)
        })
    }

    /// An i32.
    pub fn i32(&mut self, what: &'static str) -> Result<i32, CdrError> {
        Ok(self.u32(what)? as i32)
    }

    /// A u8 (also bool).
    pub fn u8(&mut self, what: &'static str) -> Result<u8, CdrError> {
        Ok(self.take(1, 1, what)?[0])
    }

    /// An f64.
    pub fn f64(&mut self, what: &'static str) -> Result<f64, CdrError> {
        let b: [u8; 8] = self.take(8, 8, what)?.try_into().expect("8 bytes");
        Ok(if self.little {
            f64::from_le_bytes(b)
        } else {
            f64::from_be_bytes(b)
        })
    }

    /// `n` f64s (a fixed-size array).
    pub fn f64s(&mut self, n: usize, what: &'static str) -> Result<Vec<f64>, CdrError> {
        (0..n).map(|_| self.f64(what)).collect()
    }

    /// A sequence length, checked against the bytes left (each element at least
    /// `min_elem` bytes) so that a corrupt count cannot ask for a huge allocation.
    pub fn seq_len(&mut self, min_elem: usize, what: &'static str) -> Result<usize, CdrError> {
        let at = self.pos;
        let n = self.u32(what)? as usize;
        if n.saturating_mul(min_elem) > self.buf.len() - self.pos {
            return Err(CdrError::Truncated {
                what,
                at,
                len: self.buf.len(),
            });
        }
        Ok(n)
    }

    /// A string (u32 length with the NUL, bytes, NUL).
    pub fn string(&mut self, what: &'static str) -> Result<String, CdrError> {
        let n = self.seq_len(1, what)?;
        let at = self.pos;
        let b = self.take(n, 1, what)?;
        match b.split_last() {
            Some((0, s)) => {
                String::from_utf8(s.to_vec()).map_err(|_| CdrError::BadString { what, at })
            }
            None => Ok(String::new()),
            Some(_) => Err(CdrError::BadString { what, at }),
        }
    }

    /// A byte sequence (u32 count, bytes), borrowed.
    pub fn bytes(&mut self, what: &'static str) -> Result<&'a [u8], CdrError> {
        let n = self.seq_len(1, what)?;
        self.take(n, 1, what)
    }
}

/// `builtin_interfaces/Time` of a `std_msgs/Header`, then its frame id.
pub fn header(c: &mut Cdr) -> Result<(i64, String), CdrError> {
    let sec = c.i32("header.stamp.sec")? as i64;
    let nsec = c.u32("header.stamp.nanosec")? as i64;
    let frame = c.string("header.frame_id")?;
    Ok((sec * 1_000_000_000 + nsec, frame))
}

/// `std_msgs/String`: the text.
pub fn string_msg(buf: &[u8]) -> Result<String, CdrError> {
    Cdr::new(buf)?.string("std_msgs/String.data")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_aligned_fields_and_rejects_short_messages() {
        // LE: u8 7, pad 3, u32 5, string "ab" (rel 8..15), pad to rel 16, f64 1.5.
        let mut m = vec![
            0, 1, 0, 0, 7, 0, 0, 0, 5, 0, 0, 0, 3, 0, 0, 0, b'a', b'b', 0,
        ];
        m.push(0);
        m.extend(1.5f64.to_le_bytes());
        let mut c = Cdr::new(&m).unwrap();
        assert_eq!(c.u8("a").unwrap(), 7);
        assert_eq!(c.u32("b").unwrap(), 5);
        assert_eq!(c.string("c").unwrap(), "ab");
        assert_eq!(c.f64("d").unwrap(), 1.5);
        assert!(matches!(
            c.u8("e"),
            Err(CdrError::Truncated { what: "e", .. })
        ));
        // A huge sequence count is an error, not an allocation.
        let m = [0, 1, 0, 0, 0xff, 0xff, 0xff, 0xff];
        assert!(matches!(
            Cdr::new(&m).unwrap().bytes("data"),
            Err(CdrError::Truncated { .. })
        ));
        assert_eq!(
            Cdr::new(&[0, 1]).err().unwrap(),
            CdrError::Truncated {
                what: "encapsulation header",
                at: 0,
                len: 2
            }
        );
        assert_eq!(
            Cdr::new(&[0, 7, 0, 0]).err().unwrap(),
            CdrError::Encapsulation([0, 7])
        );
        // Big-endian encapsulation.
        let m = [0, 0, 0, 0, 0, 0, 0, 9];
        assert_eq!(Cdr::new(&m).unwrap().u32("x").unwrap(), 9);
    }
}
