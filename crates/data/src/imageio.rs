//! Image files: the one guarded decode of the workspace ([`open_rgb`]), the cheap header
//! check done for every sample on load ([`check_image`]), and writing.
//!
//! Every image read goes through [`probe`], which refuses what would make a decode run away
//! before any pixel is allocated: anything but a regular file (a symlink to `/dev/zero`, a
//! FIFO, a folder), a file over [`ImageLimits::max_bytes`], and a header claiming more than
//! [`ImageLimits::max_pixels`] (a 68-byte PNG can claim 60000 x 60000). Both limits come from
//! `CITRUS_MAX_IMAGE_PIXELS` / `CITRUS_MAX_IMAGE_BYTES` when set. The `image` crate's own
//! [`Limits`] bound the decoder's allocations as a second line.
//!
//! A truncated file (no JPEG `FF D9` / PNG `IEND` end marker) is refused everywhere: its
//! missing part decodes as grey filler, and boxes there would teach the model that fruit is
//! grey. The check skips such a sample (so `dataset check` fails on it) and [`open_rgb`]
//! returns [`DecodeError::Truncated`], so what the check accepts is exactly what training,
//! validation and prediction can decode.
//!
//! Decoding applies the EXIF orientation so that labels (drawn on the image as shown) line
//! up with the pixels.

use crate::report::{Action, Issue};
use citrus_core::fs::{FsError, open_input};
use image::{DynamicImage, ImageDecoder, ImageFormat, ImageReader, Limits, RgbImage};
use std::fmt;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::{Path, PathBuf};

/// Extensions read as images (the `image` crate is built with JPEG and PNG only).
pub const IMAGE_EXTENSIONS: &[&str] = &["jpg", "jpeg", "png"];

/// Environment variable overriding [`ImageLimits::max_pixels`].
pub const ENV_MAX_PIXELS: &str = "CITRUS_MAX_IMAGE_PIXELS";
/// Environment variable overriding [`ImageLimits::max_bytes`].
pub const ENV_MAX_BYTES: &str = "CITRUS_MAX_IMAGE_BYTES";

/// True when `path` has one of [`IMAGE_EXTENSIONS`] (any case).
pub fn is_image_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// The bounds every decode is held to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct ImageLimits {
    /// Largest `width * height` a header may claim.
    pub max_pixels: u64,
    /// Largest file size in bytes.
    pub max_bytes: u64,
}

impl Default for ImageLimits {
    /// Twice PIL's decompression-bomb threshold (89,478,485 pixels, a 16k x 11k photo fits)
    /// and 512 MiB.
    fn default() -> Self {
        Self {
            max_pixels: 2 * 89_478_485,
            max_bytes: 512 << 20,
        }
    }
}

impl ImageLimits {
    /// The defaults, overridden by [`ENV_MAX_PIXELS`] and [`ENV_MAX_BYTES`] when set (a
    /// positive whole number; anything else is an error naming the variable).
    pub fn from_env() -> Result<Self, DecodeError> {
        let mut l = Self::default();
        if let Some(v) = env_limit(ENV_MAX_PIXELS)? {
            l.max_pixels = v;
        }
        if let Some(v) = env_limit(ENV_MAX_BYTES)? {
            l.max_bytes = v;
        }
        Ok(l)
    }

    /// The `image` crate's decoder limits for these bounds: allocations up to 8 bytes (16-bit
    /// RGBA, the widest pixel the decoders produce) per allowed pixel, at least 64 MiB.
    fn decoder_limits(&self) -> Limits {
        let mut l = Limits::default();
        l.max_alloc = Some(self.max_pixels.saturating_mul(8).max(64 << 20));
        l
    }
}

fn env_limit(var: &'static str) -> Result<Option<u64>, DecodeError> {
    let Some(raw) = std::env::var_os(var) else {
        return Ok(None);
    };
    let text = raw.to_string_lossy().into_owned();
    match text.trim().replace('_', "").parse::<u64>() {
        Ok(v) if v > 0 => Ok(Some(v)),
        _ => Err(DecodeError::BadLimit { var, value: text }),
    }
}

/// Why an image could not be read. Every variant but [`DecodeError::BadLimit`] names the
/// file; the limits name the setting that raises them.
#[derive(Debug, thiserror::Error)]
pub enum DecodeError {
    /// The file could not be opened or read.
    Open {
        /// The image file.
        path: PathBuf,
        /// The I/O error.
        err: std::io::Error,
    },
    /// A folder, FIFO, device or socket (a symlink is followed to what it names).
    NotAFile {
        /// The image file.
        path: PathBuf,
        /// What it is instead: "a folder" or "a device, FIFO or socket".
        kind: &'static str,
    },
    /// The file is larger than [`ImageLimits::max_bytes`].
    TooManyBytes {
        /// The image file.
        path: PathBuf,
        /// Its size.
        bytes: u64,
        /// The limit.
        limit: u64,
    },
    /// The header claims more than [`ImageLimits::max_pixels`].
    TooManyPixels {
        /// The image file.
        path: PathBuf,
        /// Width the header claims.
        width: u32,
        /// Height the header claims.
        height: u32,
        /// The limit.
        limit: u64,
    },
    /// Neither JPEG nor PNG by its content.
    Format {
        /// The image file.
        path: PathBuf,
        /// The format found, if any.
        found: Option<ImageFormat>,
    },
    /// The header does not parse.
    Header {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        err: image::ImageError,
    },
    /// The pixel data does not decode.
    Decode {
        /// The image file.
        path: PathBuf,
        /// The decoder's error.
        err: image::ImageError,
    },
    /// The file ends before its format's end marker.
    Truncated {
        /// The image file.
        path: PathBuf,
        /// "JPEG" or "PNG".
        format: &'static str,
    },
    /// A limit variable holds something other than a positive whole number.
    BadLimit {
        /// The variable.
        var: &'static str,
        /// Its value.
        value: String,
    },
}

impl DecodeError {
    /// The file the error is about (`None` for a bad limit setting).
    pub fn path(&self) -> Option<&Path> {
        use DecodeError::*;
        match self {
            Open { path, .. }
            | NotAFile { path, .. }
            | TooManyBytes { path, .. }
            | TooManyPixels { path, .. }
            | Format { path, .. }
            | Header { path, .. }
            | Decode { path, .. }
            | Truncated { path, .. } => Some(path),
            BadLimit { .. } => None,
        }
    }

    /// What is wrong, without the file name (for reports that name the file already).
    pub fn reason(&self) -> String {
        use DecodeError::*;
        match self {
            Open { err, .. } => format!("cannot read: {err}"),
            NotAFile { kind, .. } => format!("is {kind}, not a regular file"),
            TooManyBytes { bytes, limit, .. } => format!(
                "file is {bytes} bytes, over the limit of {limit} bytes (set by {ENV_MAX_BYTES})"
            ),
            TooManyPixels {
                width,
                height,
                limit,
                ..
            } => format!(
                "header claims {width}x{height} = {} pixels, over the limit of {limit} pixels \
                 (set by {ENV_MAX_PIXELS})",
                *width as u64 * *height as u64
            ),
            Format { found: None, .. } => "not a JPEG or PNG image".to_string(),
            Format { found: Some(f), .. } => format!("not a JPEG or PNG image (found {f:?})"),
            Header { err, .. } => format!("bad image header: {err}"),
            Decode { err, .. } => format!("cannot decode: {err}"),
            Truncated { format, .. } => {
                format!("truncated {format} (the file ends before its end marker)")
            }
            BadLimit { var, value } => {
                format!("{var} = {value:?} is not a positive whole number")
            }
        }
    }
}

impl fmt::Display for DecodeError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self.path() {
            Some(p) => write!(f, "image {}: {}", p.display(), self.reason()),
            None => f.write_str(&self.reason()),
        }
    }
}

/// What [`probe`] read from a header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ImageHeader {
    /// Width in pixels as shown (EXIF orientation applied).
    pub width: u32,
    /// Height in pixels as shown.
    pub height: u32,
    /// JPEG or PNG.
    pub format: ImageFormat,
    /// File size in bytes.
    pub bytes: u64,
}

/// A refusal of the workspace's input guard (`citrus_core::fs`) as a [`DecodeError`].
fn from_fs(e: FsError) -> DecodeError {
    match e {
        FsError::Io { path, source, .. } => DecodeError::Open { path, err: source },
        FsError::NotAFile { path, kind } => DecodeError::NotAFile { path, kind },
        FsError::TooLarge {
            path, bytes, limit, ..
        } => DecodeError::TooManyBytes { path, bytes, limit },
        other => DecodeError::Open {
            path: other.path().to_path_buf(),
            err: std::io::Error::other(other.to_string()),
        },
    }
}

/// The guard: regular file, byte limit, format, header, pixel limit; a decoder ready to run
/// under the decoder limits. Nothing is allocated for pixels yet.
fn guarded_decoder(
    path: &Path,
    limits: &ImageLimits,
) -> Result<(Box<dyn ImageDecoder>, ImageHeader), DecodeError> {
    let open = |err| DecodeError::Open {
        path: path.to_path_buf(),
        err,
    };
    // The one input guard: regular file (checked before opening, since opening a FIFO blocks
    // until a writer comes, and again on the handle), within the byte limit.
    let file = open_input(path, limits.max_bytes).map_err(from_fs)?;
    let bytes = file.metadata().map_err(open)?.len();
    let mut reader = ImageReader::new(BufReader::new(file))
        .with_guessed_format()
        .map_err(open)?;
    let format = match reader.format() {
        Some(f @ (ImageFormat::Jpeg | ImageFormat::Png)) => f,
        found => {
            return Err(DecodeError::Format {
                path: path.to_path_buf(),
                found,
            });
        }
    };
    reader.limits(limits.decoder_limits());
    let mut decoder = reader.into_decoder().map_err(|err| DecodeError::Header {
        path: path.to_path_buf(),
        err,
    })?;
    let (w, h) = decoder.dimensions();
    if w as u64 * h as u64 > limits.max_pixels {
        return Err(DecodeError::TooManyPixels {
            path: path.to_path_buf(),
            width: w,
            height: h,
            limit: limits.max_pixels,
        });
    }
    use image::metadata::Orientation::*;
    let swapped = matches!(
        decoder.orientation().unwrap_or(NoTransforms),
        Rotate90 | Rotate270 | Rotate90FlipH | Rotate270FlipH
    );
    let (width, height) = if swapped { (h, w) } else { (w, h) };
    let header = ImageHeader {
        width,
        height,
        format,
        bytes,
    };
    Ok((Box::new(decoder), header))
}

/// Reads an image's header through the guard (regular file, byte and pixel limits), without
/// decoding pixels.
pub fn probe(path: &Path, limits: &ImageLimits) -> Result<ImageHeader, DecodeError> {
    guarded_decoder(path, limits).map(|(_, h)| h)
}

/// Decodes an image to 8-bit RGB with the EXIF orientation applied, through the guard, with
/// the limits of [`ImageLimits::from_env`]. The one decode every crate of the workspace uses.
pub fn open_rgb(path: &Path) -> Result<RgbImage, DecodeError> {
    open_rgb_with(path, &ImageLimits::from_env()?)
}

/// The former name of [`open_rgb`] (same function, same guard).
pub use self::open_rgb as load_rgb;

/// [`open_rgb`] with explicit limits.
pub fn open_rgb_with(path: &Path, limits: &ImageLimits) -> Result<RgbImage, DecodeError> {
    let (mut decoder, header) = guarded_decoder(path, limits)?;
    if !has_end_marker(path, header.format, limits)? {
        return Err(DecodeError::Truncated {
            path: path.to_path_buf(),
            format: format_name(header.format),
        });
    }
    let orientation = decoder
        .orientation()
        .unwrap_or(image::metadata::Orientation::NoTransforms);
    let mut img = DynamicImage::from_decoder(decoder).map_err(|err| DecodeError::Decode {
        path: path.to_path_buf(),
        err,
    })?;
    img.apply_orientation(orientation);
    Ok(match img {
        DynamicImage::ImageRgb8(rgb) => rgb,
        other => other.to_rgb8(),
    })
}

fn format_name(f: ImageFormat) -> &'static str {
    match f {
        ImageFormat::Png => "PNG",
        _ => "JPEG",
    }
}

/// True when the file ends with its format's end marker (JPEG EOI `FF D9`, PNG `IEND` chunk).
/// A missing marker is how a truncated download or copy shows.
fn has_end_marker(
    path: &Path,
    format: ImageFormat,
    limits: &ImageLimits,
) -> Result<bool, DecodeError> {
    let tail: &[u8] = match format {
        ImageFormat::Jpeg => &[0xFF, 0xD9],
        ImageFormat::Png => &[0x49, 0x45, 0x4E, 0x44, 0xAE, 0x42, 0x60, 0x82],
        _ => return Ok(true),
    };
    let mut f = BufReader::new(open_input(path, limits.max_bytes).map_err(from_fs)?);
    let read = |err| DecodeError::Open {
        path: path.to_path_buf(),
        err,
    };
    let len = f.seek(SeekFrom::End(0)).map_err(read)?;
    if len < tail.len() as u64 {
        return Ok(false);
    }
    f.seek(SeekFrom::End(-(tail.len() as i64))).map_err(read)?;
    let mut buf = vec![0u8; tail.len()];
    f.read_exact(&mut buf).map_err(read)?;
    Ok(buf == tail)
}

/// Checks one image as ultralytics does (readable header, JPEG/PNG, at least 10x10 px, not
/// truncated) under the limits of [`ImageLimits::from_env`]. See [`check_image_with`].
pub fn check_image(path: &Path, full_decode: bool, issues: &mut Vec<Issue>) -> Option<(u32, u32)> {
    match ImageLimits::from_env() {
        Ok(l) => check_image_with(path, full_decode, &l, issues),
        Err(e) => {
            issues.push(Issue::new(path, None, e.to_string(), Action::Skipped));
            None
        }
    }
}

/// Checks one image through the decode guard: readable regular file within `limits`, JPEG or
/// PNG, at least 10x10 px, not truncated (see the module docs). With `full_decode` every
/// image is decoded, not only its header. Returns the size as shown, or `None` (with the
/// reason in `issues`) when the sample must be skipped.
pub fn check_image_with(
    path: &Path,
    full_decode: bool,
    limits: &ImageLimits,
    issues: &mut Vec<Issue>,
) -> Option<(u32, u32)> {
    let skip = |issues: &mut Vec<Issue>, msg: String| {
        issues.push(Issue::new(path, None, msg, Action::Skipped));
        None
    };
    if !is_image_path(path) {
        return skip(
            issues,
            format!("unsupported image format (expected one of {IMAGE_EXTENSIONS:?})"),
        );
    }
    let header = match probe(path, limits) {
        Ok(h) => h,
        Err(e) => return skip(issues, format!("unreadable image: {}", e.reason())),
    };
    let (w, h) = (header.width, header.height);
    if w < 10 || h < 10 {
        return skip(issues, format!("image is {w}x{h} px, under 10 px"));
    }
    match has_end_marker(path, header.format, limits) {
        Ok(true) => {}
        Ok(false) => {
            let e = DecodeError::Truncated {
                path: path.to_path_buf(),
                format: format_name(header.format),
            };
            return skip(issues, e.reason());
        }
        Err(e) => return skip(issues, format!("unreadable image: {}", e.reason())),
    }
    if full_decode {
        match open_rgb_with(path, limits) {
            Ok(img) if (img.width(), img.height()) == (w, h) => {}
            Ok(img) => {
                return skip(
                    issues,
                    format!(
                        "header says {w}x{h}, decodes to {}x{}",
                        img.width(),
                        img.height()
                    ),
                );
            }
            Err(e) => return skip(issues, format!("corrupt image: {}", e.reason())),
        }
    }
    Some((w, h))
}

/// Why [`save_rgb`] wrote no image; every message names the file, the cause follows it in
/// the source chain.
#[derive(Debug, thiserror::Error)]
pub enum SaveError {
    /// The file could not be created.
    #[error("cannot create {}", path.display())]
    Create {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// The encoder failed, or writing its bytes did.
    #[error("cannot write {}", path.display())]
    Encode {
        /// The file.
        path: PathBuf,
        /// The encoder's (or the OS's) error.
        #[source]
        source: image::ImageError,
    },
    /// Neither `.jpg`/`.jpeg` nor `.png`.
    #[error("{}: unsupported image extension (use .jpg or .png)", path.display())]
    Extension {
        /// The file.
        path: PathBuf,
    },
}

/// Writes `img` as JPEG (quality 0..100) or PNG by the extension of `path`.
pub fn save_rgb(img: &RgbImage, path: &Path, jpeg_quality: u8) -> Result<(), SaveError> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let encode = |source| SaveError::Encode {
        path: path.to_path_buf(),
        source,
    };
    let file = std::io::BufWriter::new(std::fs::File::create(path).map_err(|source| {
        SaveError::Create {
            path: path.to_path_buf(),
            source,
        }
    })?);
    match ext.as_str() {
        "jpg" | "jpeg" => {
            let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(file, jpeg_quality);
            enc.encode_image(img).map_err(encode)?;
        }
        "png" => {
            img.write_with_encoder(image::codecs::png::PngEncoder::new(file))
                .map_err(encode)?;
        }
        _ => {
            return Err(SaveError::Extension {
                path: path.to_path_buf(),
            });
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmpdir(name: &str) -> std::path::PathBuf {
        let d = std::env::temp_dir().join(format!("citrus-imageio-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        std::fs::create_dir_all(&d).unwrap();
        d
    }

    #[test]
    fn save_errors_name_the_file() {
        let d = tmpdir("save");
        let img = RgbImage::new(4, 4);
        let e = save_rgb(&img, &d.join("a.bmp"), 90).unwrap_err();
        assert_eq!(
            e.to_string(),
            format!(
                "{}: unsupported image extension (use .jpg or .png)",
                d.join("a.bmp").display()
            )
        );
        let p = d.join("missing/a.png");
        let e = save_rgb(&img, &p, 90).unwrap_err();
        assert_eq!(e.to_string(), format!("cannot create {}", p.display()));
        assert!(std::error::Error::source(&e).is_some_and(|c| c.is::<std::io::Error>()));
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn detects_truncated_corrupt_and_tiny_images() {
        let d = tmpdir("check");
        let img = RgbImage::from_fn(320, 240, |x, y| {
            image::Rgb([
                (x * 7 % 256) as u8,
                (y * 5 % 256) as u8,
                ((x ^ y) % 256) as u8,
            ])
        });
        let good = d.join("good.jpg");
        save_rgb(&img, &good, 90).unwrap();
        let png = d.join("good.png");
        save_rgb(&img, &png, 90).unwrap();
        let mut issues = Vec::new();
        assert_eq!(check_image(&good, true, &mut issues), Some((320, 240)));
        assert_eq!(check_image(&png, false, &mut issues), Some((320, 240)));
        assert!(issues.is_empty(), "{issues:?}");

        // Cut the JPEG in half: the end marker is gone.
        let bytes = std::fs::read(&good).unwrap();
        let cut = d.join("cut.jpg");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        let r = check_image(&cut, false, &mut issues);
        assert!(!issues.is_empty(), "truncation must be reported");
        assert!(
            issues[0].message.contains("truncated JPEG"),
            "{}",
            issues[0]
        );
        assert_eq!((r, issues[0].action), (None, Action::Skipped));
        let e = open_rgb(&cut).unwrap_err();
        assert!(matches!(e, DecodeError::Truncated { .. }), "{e}");
        assert!(e.to_string().contains("cut.jpg"), "{e}");

        let pcut = d.join("cut.png");
        let pbytes = std::fs::read(&png).unwrap();
        std::fs::write(&pcut, &pbytes[..pbytes.len() - 20]).unwrap();
        issues.clear();
        let _ = check_image(&pcut, false, &mut issues);
        assert!(
            issues.iter().any(|i| i.message.contains("truncated")),
            "{issues:?}"
        );

        let junk = d.join("junk.jpg");
        std::fs::write(&junk, b"this is not an image").unwrap();
        issues.clear();
        assert_eq!(check_image(&junk, false, &mut issues), None);
        assert!(issues[0].message.contains("unreadable"), "{}", issues[0]);

        let empty = d.join("empty.png");
        std::fs::write(&empty, b"").unwrap();
        issues.clear();
        assert_eq!(check_image(&empty, false, &mut issues), None);

        let tiny = d.join("tiny.png");
        save_rgb(&RgbImage::new(8, 30), &tiny, 90).unwrap();
        issues.clear();
        assert_eq!(check_image(&tiny, false, &mut issues), None);
        assert!(issues[0].message.contains("under 10 px"));

        issues.clear();
        assert_eq!(
            check_image(&d.join("missing.jpg"), false, &mut issues),
            None
        );
        assert_eq!(check_image(&d.join("a.bmp"), false, &mut issues), None);
        assert_eq!(issues.len(), 2);
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn guarded_decode_equals_the_plain_decode() {
        let d = tmpdir("same");
        let img = RgbImage::from_fn(97, 61, |x, y| {
            image::Rgb([(x * 3) as u8, (y * 4) as u8, (x * y % 251) as u8])
        });
        for name in ["a.jpg", "a.png"] {
            let p = d.join(name);
            save_rgb(&img, &p, 85).unwrap();
            let plain = image::open(&p).unwrap().to_rgb8();
            assert_eq!(open_rgb(&p).unwrap(), plain, "{name}");
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn limits_are_applied_and_named() {
        let d = tmpdir("limits");
        let p = d.join("a.png");
        save_rgb(&RgbImage::new(100, 100), &p, 90).unwrap();
        let tight = ImageLimits {
            max_pixels: 9_999,
            max_bytes: 1 << 20,
        };
        let e = open_rgb_with(&p, &tight).unwrap_err();
        assert!(matches!(e, DecodeError::TooManyPixels { .. }), "{e}");
        let msg = e.to_string();
        assert!(
            msg.contains("a.png") && msg.contains("9999") && msg.contains(ENV_MAX_PIXELS),
            "{msg}"
        );
        let small = ImageLimits {
            max_pixels: 1 << 20,
            max_bytes: 10,
        };
        let e = probe(&p, &small).unwrap_err();
        assert!(
            matches!(e, DecodeError::TooManyBytes { limit: 10, .. }),
            "{e}"
        );
        assert!(e.to_string().contains(ENV_MAX_BYTES), "{e}");
        let e = open_rgb(&d).unwrap_err();
        assert!(
            matches!(
                e,
                DecodeError::NotAFile {
                    kind: "a folder",
                    ..
                }
            ),
            "{e}"
        );
        let _ = std::fs::remove_dir_all(&d);
    }
}
