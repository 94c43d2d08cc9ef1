//! The `.npy` preamble (magic, version, header length) and the header: the small Python
//! dict literal numpy writes, parsed by hand so a hostile header is an error, never a panic
//! or a large allocation.

use super::{MAGIC, MAX_DIMS, MAX_HEADER};

/// The parsed header: dtype, order and shape.
pub(super) struct Header {
    pub(super) descr: String,
    pub(super) fortran: bool,
    pub(super) shape: Vec<usize>,
}

/// Magic, version and header length: returns (offset of the header, its length).
pub(super) fn preamble(pre: &[u8]) -> Result<(usize, usize), String> {
    if pre.len() < 10 || &pre[..6] != MAGIC {
        return Err("no NUMPY magic string at the start".into());
    }
    let (start, len) = match pre[6] {
        1 => (10, u16::from_le_bytes([pre[8], pre[9]]) as usize),
        2 | 3 if pre.len() >= 12 => (
            12,
            u32::from_le_bytes([pre[8], pre[9], pre[10], pre[11]]) as usize,
        ),
        2 | 3 => return Err("file ends inside the preamble".into()),
        v => return Err(format!("unknown format version {v}.{}", pre[7])),
    };
    if len > MAX_HEADER {
        return Err(format!("header length {len} is over {MAX_HEADER}"));
    }
    Ok((start, len))
}
/// A tiny parser of the dict literal numpy writes, e.g.
/// `{'descr': '<f4', 'fortran_order': False, 'shape': (2, 3), }`.
struct Cursor<'a> {
    s: &'a [u8],
    i: usize,
}

impl Cursor<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }

    fn eat(&mut self, c: u8) -> bool {
        self.ws();
        if self.s.get(self.i) == Some(&c) {
            self.i += 1;
            true
        } else {
            false
        }
    }

    fn expect(&mut self, c: u8) -> Result<(), String> {
        if self.eat(c) {
            Ok(())
        } else {
            Err(format!("expected '{}' at byte {}", c as char, self.i))
        }
    }

    fn string(&mut self) -> Result<String, String> {
        self.ws();
        let q = match self.s.get(self.i) {
            Some(&q @ (b'\'' | b'"')) => q,
            _ => return Err(format!("expected a quoted string at byte {}", self.i)),
        };
        let start = self.i + 1;
        let end = self.s[start..]
            .iter()
            .position(|&c| c == q)
            .ok_or("unterminated string")?
            + start;
        self.i = end + 1;
        Ok(String::from_utf8_lossy(&self.s[start..end]).into_owned())
    }

    fn word(&mut self) -> &[u8] {
        self.ws();
        let start = self.i;
        while self.i < self.s.len() && self.s[self.i].is_ascii_alphanumeric() {
            self.i += 1;
        }
        &self.s[start..self.i]
    }

    fn shape(&mut self) -> Result<Vec<usize>, String> {
        self.expect(b'(')?;
        let mut dims = Vec::new();
        loop {
            if self.eat(b')') {
                return Ok(dims);
            }
            let w = self.word();
            // Python 2 era files may write long integers as `3L`.
            let digits = w.strip_suffix(b"L").unwrap_or(w);
            if digits.is_empty() || !digits.iter().all(u8::is_ascii_digit) {
                return Err(format!(
                    "shape entry '{}' is not a non-negative integer",
                    String::from_utf8_lossy(w)
                ));
            }
            let d: usize = std::str::from_utf8(digits)
                .ok()
                .and_then(|t| t.parse().ok())
                .ok_or("shape entry does not fit in an integer")?;
            dims.push(d);
            if dims.len() > MAX_DIMS {
                return Err(format!("more than {MAX_DIMS} dimensions"));
            }
            if !self.eat(b',') {
                self.expect(b')')?;
                return Ok(dims);
            }
        }
    }
}

pub(super) fn parse_header(text: &str) -> Result<Header, String> {
    let mut c = Cursor {
        s: text.as_bytes(),
        i: 0,
    };
    c.expect(b'{')?;
    let (mut descr, mut fortran, mut shape) = (None, None, None);
    loop {
        if c.eat(b'}') {
            break;
        }
        let key = c.string()?;
        c.expect(b':')?;
        match key.as_str() {
            "descr" if descr.is_none() => descr = Some(c.string()?),
            "fortran_order" if fortran.is_none() => {
                fortran = Some(match c.word() {
                    b"True" => true,
                    b"False" => false,
                    w => {
                        return Err(format!(
                            "fortran_order is '{}', not True or False",
                            String::from_utf8_lossy(w).escape_debug()
                        ));
                    }
                })
            }
            "shape" if shape.is_none() => shape = Some(c.shape()?),
            k @ ("descr" | "fortran_order" | "shape") => return Err(format!("key '{k}' twice")),
            // Escaped: a header is untrusted bytes (a NUL or an escape sequence must not reach
            // the terminal as it is).
            k => return Err(format!("unexpected header key '{}'", k.escape_debug())),
        }
        if !c.eat(b',') {
            c.expect(b'}')?;
            break;
        }
    }
    c.ws();
    if c.i != c.s.len() {
        return Err("text after the header dict".into());
    }
    Ok(Header {
        descr: descr.ok_or("the header has no 'descr'")?,
        fortran: fortran.ok_or("the header has no 'fortran_order'")?,
        shape: shape.ok_or("the header has no 'shape'")?,
    })
}
