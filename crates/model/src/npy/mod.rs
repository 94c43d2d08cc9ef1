//! NumPy `.npy` files: read (`<f4`, and `<f8`/`<f2` converted to f32) and write (`<f4`),
//! C order only, format versions 1, 2 and 3.
//!
//! Reading is bounded before anything large is allocated: the header length is checked
//! against [`MAX_HEADER`] and the file's size, the header is parsed as the small Python dict
//! literal numpy writes (exactly the keys `descr`, `fortran_order`, `shape`), and the shape's
//! element count times the item size must equal the bytes after the header, with overflow
//! checked. A garbled, truncated or hostile file is a [`NpyError`] naming it, never a panic.
//! Writes go through `citrus_core::fs::write_atomic` (unique temp file, fsync, rename).

use std::io::Read;
use std::path::{Path, PathBuf};

use thiserror::Error;

mod header;
use header::{parse_header, preamble};

/// The magic string that opens every `.npy` file.
const MAGIC: &[u8; 6] = b"\x93NUMPY";
/// Largest header read, in bytes (numpy's own reader refuses headers over 10,000 bytes by
/// default; a shape of 64 large dimensions fits in well under this).
pub const MAX_HEADER: usize = 65_536;
/// Most dimensions accepted (numpy's `NPY_MAXDIMS` is 64).
pub const MAX_DIMS: usize = 64;

/// Why a `.npy` file could not be read or written. Every variant names the file.
#[derive(Debug, Error)]
pub enum NpyError {
    /// The array the header describes does not fit in the memory budget.
    #[error("{}: {source}", path.display())]
    TooLarge {
        /// The file.
        path: PathBuf,
        /// The budget check that refused it.
        source: citrus_core::memory::MemoryError,
    },
    /// The path is not a readable regular file, or an output would overwrite an input or a
    /// device node (the workspace's one file guard).
    #[error(transparent)]
    File(#[from] citrus_core::fs::FsError),
    /// The file could not be opened, read or written.
    #[error("cannot {action} {}", path.display())]
    Io {
        /// `read` or `write`.
        action: &'static str,
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// Not a `.npy` file, or a header that does not parse.
    #[error("{} is not a valid .npy file: {reason}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong, in a few words.
        reason: String,
    },
    /// A dtype other than little-endian f32, f64 or f16.
    #[error("{}: unsupported dtype '{}' (expected '<f4', '<f8' or '<f2')", path.display(), descr.escape_debug())]
    Dtype {
        /// The file.
        path: PathBuf,
        /// The header's `descr`.
        descr: String,
    },
    /// Fortran (column-major) order.
    #[error("{}: fortran_order arrays are not supported (save it C-contiguous: np.ascontiguousarray)", path.display())]
    FortranOrder {
        /// The file.
        path: PathBuf,
    },
    /// The data section is not the size the header describes.
    #[error("{}: the header describes {expected} data bytes, the file has {actual}", path.display())]
    Size {
        /// The file.
        path: PathBuf,
        /// Bytes the shape and dtype call for ("more than 2^64" when that overflows).
        expected: String,
        /// Bytes after the header.
        actual: u64,
    },
    /// Asked to write data whose length is not the shape's element count.
    #[error("refusing to write {}: {len} values for shape {shape:?}", path.display())]
    ShapeMismatch {
        /// The file that was not written.
        path: PathBuf,
        /// The shape asked for.
        shape: Vec<usize>,
        /// The number of values given.
        len: usize,
    },
}

/// A dense f32 array in C (row-major) order.
#[derive(Debug, Clone, PartialEq)]
pub struct Array {
    /// Dimensions, outermost first (empty for a scalar).
    pub shape: Vec<usize>,
    /// `shape.iter().product()` values.
    pub data: Vec<f32>,
}

#[derive(Clone, Copy, Debug, PartialEq)]
enum Dtype {
    F32,
    F64,
    F16,
}

impl Dtype {
    fn size(self) -> u64 {
        match self {
            Dtype::F32 => 4,
            Dtype::F64 => 8,
            Dtype::F16 => 2,
        }
    }
}

/// The shape a `.npy` file declares, read from its header alone (the header checked as
/// [`read`] checks it, the data's size against the shape too): so a caller can refuse an
/// array before reading it.
pub fn read_shape(path: &Path) -> Result<Vec<usize>, NpyError> {
    Ok(open(path)?.shape)
}

/// An open `.npy` file positioned at its data, its header checked.
struct Opened {
    file: std::fs::File,
    dtype: Dtype,
    shape: Vec<usize>,
    /// Bytes of data (checked equal to the shape's).
    data_len: u64,
}

fn open(path: &Path) -> Result<Opened, NpyError> {
    let io = |source| NpyError::Io {
        action: "read",
        path: path.to_path_buf(),
        source,
    };
    let format = |reason: String| NpyError::Format {
        path: path.to_path_buf(),
        reason,
    };
    // Regular files only, checked before opening: opening a FIFO blocks.
    let mut f = citrus_core::fs::open_input(path, u64::MAX).map_err(|e| e.or_io(io))?;
    let file_len = f.metadata().map_err(io)?.len();
    let mut pre = [0u8; 12];
    let n = read_up_to(&mut f, &mut pre).map_err(io)?;
    let (header_start, header_len) = preamble(&pre[..n]).map_err(format)?;
    if (header_start + header_len) as u64 > file_len {
        return Err(format(format!(
            "header length {header_len} runs past the end of the file ({file_len} bytes)"
        )));
    }
    let mut header = vec![0u8; header_len];
    // The preamble read may already hold the first header bytes (version 1 is 10 bytes).
    let have = n.saturating_sub(header_start).min(header_len);
    header[..have].copy_from_slice(&pre[header_start..header_start + have]);
    f.read_exact(&mut header[have..]).map_err(io)?;
    let data_start = (header_start + header_len) as u64;
    let (dtype, shape) = check_header(path, &header)?;
    let actual = file_len - data_start;
    let expected = numel(&shape).and_then(|n| n.checked_mul(dtype.size()));
    if expected != Some(actual) {
        return Err(size_error(path, expected, actual));
    }
    Ok(Opened {
        file: f,
        dtype,
        shape,
        data_len: actual,
    })
}

/// Reads a `.npy` file into f32 (f64 and f16 are converted).
pub fn read(path: &Path) -> Result<Array, NpyError> {
    let io = |source| NpyError::Io {
        action: "read",
        path: path.to_path_buf(),
        source,
    };
    let Opened {
        file: mut f,
        dtype,
        shape,
        data_len: actual,
    } = open(path)?;
    let expected = Some(actual);
    // The file's bytes and their f32 copy, checked before either is allocated.
    let held: Vec<usize> = shape
        .iter()
        .copied()
        .chain([4 + dtype.size() as usize])
        .collect();
    citrus_core::memory::check_tensor("the array", &held, 1).map_err(|source| {
        NpyError::TooLarge {
            path: path.to_path_buf(),
            source,
        }
    })?;
    let mut bytes = Vec::with_capacity(actual as usize);
    f.read_to_end(&mut bytes).map_err(io)?;
    if bytes.len() as u64 != actual {
        // The file changed under us.
        return Err(size_error(path, expected, bytes.len() as u64));
    }
    Ok(Array {
        shape,
        data: convert(dtype, &bytes),
    })
}

/// Parses a whole `.npy` file held in memory; `name` is used in errors.
pub fn from_bytes(bytes: &[u8], name: &Path) -> Result<Array, NpyError> {
    let format = |reason: String| NpyError::Format {
        path: name.to_path_buf(),
        reason,
    };
    let (header_start, header_len) = preamble(&bytes[..bytes.len().min(12)]).map_err(format)?;
    let data_start = header_start + header_len;
    if data_start > bytes.len() {
        return Err(format(format!(
            "header length {header_len} runs past the end of the file ({} bytes)",
            bytes.len()
        )));
    }
    let (dtype, shape) = check_header(name, &bytes[header_start..data_start])?;
    let actual = (bytes.len() - data_start) as u64;
    let expected = numel(&shape).and_then(|n| n.checked_mul(dtype.size()));
    if expected != Some(actual) {
        return Err(size_error(name, expected, actual));
    }
    Ok(Array {
        shape,
        data: convert(dtype, &bytes[data_start..]),
    })
}

fn size_error(path: &Path, expected: Option<u64>, actual: u64) -> NpyError {
    NpyError::Size {
        path: path.to_path_buf(),
        expected: expected.map_or_else(|| "more than 2^64".to_string(), |e| e.to_string()),
        actual,
    }
}

fn read_up_to(f: &mut impl Read, buf: &mut [u8]) -> std::io::Result<usize> {
    let mut n = 0;
    while n < buf.len() {
        match f.read(&mut buf[n..])? {
            0 => break,
            k => n += k,
        }
    }
    Ok(n)
}

fn check_header(path: &Path, header: &[u8]) -> Result<(Dtype, Vec<usize>), NpyError> {
    let text = std::str::from_utf8(header).map_err(|_| NpyError::Format {
        path: path.to_path_buf(),
        reason: "the header is not text".into(),
    })?;
    let h = parse_header(text).map_err(|reason| NpyError::Format {
        path: path.to_path_buf(),
        reason,
    })?;
    let dtype = match h.descr.as_str() {
        "<f4" => Dtype::F32,
        "<f8" => Dtype::F64,
        "<f2" => Dtype::F16,
        _ => {
            return Err(NpyError::Dtype {
                path: path.to_path_buf(),
                descr: h.descr,
            });
        }
    };
    if h.fortran {
        return Err(NpyError::FortranOrder {
            path: path.to_path_buf(),
        });
    }
    Ok((dtype, h.shape))
}

fn numel(shape: &[usize]) -> Option<u64> {
    shape
        .iter()
        .try_fold(1u64, |n, &d| n.checked_mul(u64::try_from(d).ok()?))
}

fn convert(dtype: Dtype, bytes: &[u8]) -> Vec<f32> {
    match dtype {
        Dtype::F32 => bytes
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect(),
        Dtype::F64 => bytes
            .chunks_exact(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as f32)
            .collect(),
        Dtype::F16 => bytes
            .chunks_exact(2)
            .map(|b| f16_to_f32(u16::from_le_bytes([b[0], b[1]])))
            .collect(),
    }
}

/// IEEE half to single precision (exact: every f16 is an f32).
pub fn f16_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0f32 } else { 1.0 };
    let exp = (h >> 10) & 0x1f;
    let frac = (h & 0x3ff) as f32;
    match exp {
        0 => sign * frac * 2f32.powi(-24),
        0x1f if frac == 0.0 => sign * f32::INFINITY,
        0x1f => f32::NAN,
        e => sign * (1.0 + frac / 1024.0) * 2f32.powi(e as i32 - 15),
    }
}

/// The bytes of a `<f4` C-order `.npy` file (version 1, or 2 when the header needs it).
pub fn to_bytes(shape: &[usize], data: &[f32]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = match dims.len() {
        1 => format!("({},)", dims[0]),
        _ => format!("({})", dims.join(", ")),
    };
    let mut dict = format!("{{'descr': '<f4', 'fortran_order': False, 'shape': {shape_txt}, }}");
    // Version 1 stores the header length in 16 bits; longer headers need version 2.
    let v1 = dict.len() + 11 <= u16::MAX as usize;
    let pre = if v1 { 10 } else { 12 };
    // Pad with spaces so the data starts 64-byte aligned; the header ends in '\n'.
    let total = (pre + dict.len() + 1).div_ceil(64) * 64;
    dict.push_str(&" ".repeat(total - pre - dict.len() - 1));
    dict.push('\n');
    let mut out = Vec::with_capacity(total + 4 * data.len());
    out.extend_from_slice(MAGIC);
    if v1 {
        out.extend_from_slice(&[1, 0]);
        out.extend_from_slice(&(dict.len() as u16).to_le_bytes());
    } else {
        out.extend_from_slice(&[2, 0]);
        out.extend_from_slice(&(dict.len() as u32).to_le_bytes());
    }
    out.extend_from_slice(dict.as_bytes());
    for v in data {
        out.extend_from_slice(&v.to_le_bytes());
    }
    out
}

/// Writes `data` (C order, `shape`) as a `<f4` `.npy` file, atomically.
pub fn write(path: &Path, shape: &[usize], data: &[f32]) -> Result<(), NpyError> {
    if numel(shape) != Some(data.len() as u64) {
        return Err(NpyError::ShapeMismatch {
            path: path.to_path_buf(),
            shape: shape.to_vec(),
            len: data.len(),
        });
    }
    let bytes = to_bytes(shape, data);
    Ok(citrus_core::fs::write_atomic(path, &bytes)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn p() -> &'static Path {
        Path::new("x.npy")
    }

    /// A file with the given header dict and data bytes (version 1, padded like numpy).
    fn file(dict: &str, data: &[u8]) -> Vec<u8> {
        let mut h = dict.to_string();
        let total = (10 + h.len() + 1).div_ceil(64) * 64;
        h.push_str(&" ".repeat(total - 10 - h.len() - 1));
        h.push('\n');
        let mut out = MAGIC.to_vec();
        out.extend_from_slice(&[1, 0]);
        out.extend_from_slice(&(h.len() as u16).to_le_bytes());
        out.extend_from_slice(h.as_bytes());
        out.extend_from_slice(data);
        out
    }

    fn dict(descr: &str, fortran: &str, shape: &str) -> String {
        format!("{{'descr': '{descr}', 'fortran_order': {fortran}, 'shape': {shape}, }}")
    }

    #[test]
    fn write_then_read_round_trips_through_disk() {
        let dir = std::env::temp_dir().join(format!("citrus-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.npy");
        let data: Vec<f32> = (0..24).map(|i| i as f32 * 0.5 - 3.0).collect();
        write(&path, &[2, 3, 4], &data).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!((bytes.len() - 4 * 24) % 64, 0, "data is 64-byte aligned");
        let a = read(&path).unwrap();
        assert_eq!(a.shape, vec![2, 3, 4]);
        assert_eq!(a.data, data);
        // 1-D and scalar shapes use Python's tuple syntax.
        write(&path, &[3], &[1.0, 2.0, 3.0]).unwrap();
        assert_eq!(read(&path).unwrap().shape, vec![3]);
        write(&path, &[], &[7.0]).unwrap();
        assert_eq!(
            read(&path).unwrap(),
            Array {
                shape: vec![],
                data: vec![7.0]
            }
        );
        let e = write(&path, &[2, 2], &[1.0]).unwrap_err();
        assert!(matches!(e, NpyError::ShapeMismatch { .. }), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn f64_and_f16_are_converted() {
        let d: Vec<u8> = [1.5f64, -2.25]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let a = from_bytes(&file(&dict("<f8", "False", "(2,)"), &d), p()).unwrap();
        assert_eq!(a.data, vec![1.5, -2.25]);
        // f16: 1.0 = 0x3c00, -2.0 = 0xc000, 65504 = 0x7bff, smallest subnormal 0x0001.
        let h: Vec<u8> = [0x3c00u16, 0xc000, 0x7bff, 0x0001]
            .iter()
            .flat_map(|v| v.to_le_bytes())
            .collect();
        let a = from_bytes(&file(&dict("<f2", "False", "(2, 2)"), &h), p()).unwrap();
        assert_eq!(a.data, vec![1.0, -2.0, 65504.0, 2f32.powi(-24)]);
        assert_eq!(a.shape, vec![2, 2]);
    }

    #[test]
    fn version_2_headers_and_double_quotes_and_empty_arrays() {
        let mut b = MAGIC.to_vec();
        b.extend_from_slice(&[2, 0]);
        let h = "{\"descr\": \"<f4\", \"shape\": (0, 3), \"fortran_order\": False}\n";
        b.extend_from_slice(&(h.len() as u32).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        let a = from_bytes(&b, p()).unwrap();
        assert_eq!(a.shape, vec![0, 3]);
        assert!(a.data.is_empty());
    }

    #[test]
    fn refused_dtypes_and_orders_are_typed_errors_naming_the_file() {
        let d = [0u8; 16];
        for descr in [">f4", "<i4", "|u1", "<c8", "O"] {
            let e = from_bytes(&file(&dict(descr, "False", "(4,)"), &d), p()).unwrap_err();
            assert!(
                matches!(&e, NpyError::Dtype { descr: got, .. } if got == descr),
                "{e}"
            );
            assert!(e.to_string().starts_with("x.npy: unsupported dtype"), "{e}");
        }
        let e = from_bytes(&file(&dict("<f4", "True", "(2, 2)"), &d), p()).unwrap_err();
        assert!(matches!(e, NpyError::FortranOrder { .. }), "{e}");
        assert!(e.to_string().contains("x.npy"), "{e}");
    }

    #[test]
    fn hostile_headers_are_errors_not_panics_or_huge_allocations() {
        let ok = dict("<f4", "False", "(2,)");
        let data = [0u8; 8];
        assert!(from_bytes(&file(&ok, &data), p()).is_ok());
        let cases: Vec<(&str, Vec<u8>)> = vec![
            ("empty file", vec![]),
            ("no magic", b"PK\x03\x04 not numpy at all".to_vec()),
            ("bad version", {
                let mut b = file(&ok, &data);
                b[6] = 9;
                b
            }),
            (
                "cut in the preamble",
                MAGIC.iter().copied().chain([2, 0, 1]).collect(),
            ),
            ("header past the end", {
                let mut b = file(&ok, &data);
                b[8] = 0xff;
                b[9] = 0x7f;
                b
            }),
            ("huge v2 header length", {
                let mut b = MAGIC.to_vec();
                b.extend_from_slice(&[2, 0, 0xff, 0xff, 0xff, 0xff]);
                b
            }),
            ("truncated data", file(&ok, &data[..5])),
            ("trailing data", file(&ok, &[0u8; 12])),
            (
                "overflowing shape",
                file(&dict("<f4", "False", "(18446744073709551615, 4)"), &data),
            ),
            (
                "product overflows",
                file(&dict("<f8", "False", "(4294967296, 4294967296, 2)"), &data),
            ),
            (
                "shape too large for the file",
                file(&dict("<f4", "False", "(1000000000000,)"), &data),
            ),
            ("negative dim", file(&dict("<f4", "False", "(-2,)"), &data)),
            ("float dim", file(&dict("<f4", "False", "(2.0,)"), &data)),
            ("not a tuple", file(&dict("<f4", "False", "[2]"), &data)),
            (
                "unterminated dict",
                file("{'descr': '<f4', 'shape': (2,)", &data),
            ),
            ("unterminated string", file("{'descr: <f4", &data)),
            (
                "missing key",
                file("{'descr': '<f4', 'shape': (2,)}", &data),
            ),
            (
                "unknown key",
                file(
                    "{'descr': '<f4', 'fortran_order': False, 'shape': (2,), 'x': 1}",
                    &data,
                ),
            ),
            (
                "duplicate key",
                file(
                    "{'descr': '<f4', 'descr': '<f4', 'fortran_order': False, 'shape': (2,)}",
                    &data,
                ),
            ),
            ("fortran not bool", file(&dict("<f4", "0", "(2,)"), &data)),
            (
                "too many dims",
                file(
                    &dict("<f4", "False", &format!("({})", vec!["1"; 65].join(","))),
                    &data,
                ),
            ),
            ("junk after dict", file(&format!("{ok} junk"), &data)),
            ("binary header", {
                let mut b = file(&ok, &data);
                b[12] = 0xff;
                b
            }),
        ];
        for (what, bytes) in cases {
            let e = from_bytes(&bytes, p()).expect_err(what);
            let msg = e.to_string();
            assert!(
                msg.contains("x.npy") && !msg.contains('\n'),
                "{what}: {msg}"
            );
        }
    }

    #[test]
    fn hostile_files_on_disk_are_errors() {
        let dir = std::env::temp_dir().join(format!("citrus-npy-h-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let cut = dir.join("cut.npy");
        let mut b = to_bytes(&[100], &[1.0; 100]);
        b.truncate(b.len() - 3);
        std::fs::write(&cut, &b).unwrap();
        let e = read(&cut).unwrap_err();
        assert!(matches!(e, NpyError::Size { actual: 397, .. }), "{e}");
        assert!(e.to_string().contains("cut.npy"), "{e}");
        // A directory is not a regular file; a missing file is an I/O error naming it.
        let e = read(&dir).unwrap_err();
        assert!(
            matches!(e, NpyError::File(citrus_core::fs::FsError::NotAFile { .. })),
            "{e}"
        );
        let e = read(&dir.join("missing.npy")).unwrap_err();
        assert!(matches!(e, NpyError::Io { .. }) && e.to_string().contains("missing.npy"));
        // A 10-byte v1 file whose header length is 0 (the preamble read covers it all).
        let tiny = dir.join("tiny.npy");
        std::fs::write(&tiny, b"\x93NUMPY\x01\x00\x00\x00").unwrap();
        assert!(matches!(read(&tiny).unwrap_err(), NpyError::Format { .. }));
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn header_text_is_escaped_in_errors() {
        // A NUL and an escape sequence in a key must not reach the terminal raw.
        let h = "{'de\0scr\x1b[2J': '<f4', 'fortran_order': False, 'shape': (1,), }\n";
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(h.len() as u16).to_le_bytes());
        b.extend_from_slice(h.as_bytes());
        b.extend_from_slice(&[0; 4]);
        let e = from_bytes(&b, Path::new("x.npy")).unwrap_err().to_string();
        assert!(e.contains("de\\0scr\\u{1b}[2J"), "{e}");
        assert!(!e.contains('\0') && !e.contains('\x1b'), "{e:?}");
    }
}
