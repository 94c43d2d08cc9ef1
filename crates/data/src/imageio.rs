//! Image files: the cheap header check done for every sample on load (size, format, truncation)
//! and decoding to RGB with the EXIF orientation applied, so that labels (drawn on the image
//! as shown) line up with the pixels.

use crate::report::{Action, Issue};
use anyhow::{Context, Result, bail};
use image::{DynamicImage, ImageDecoder, ImageFormat, ImageReader, RgbImage};
use std::fs::File;
use std::io::{BufReader, Read, Seek, SeekFrom};
use std::path::Path;

/// Extensions read as images (the `image` crate is built with JPEG and PNG only).
pub const IMAGE_EXTENSIONS: &[&str] = &["jpg", "jpeg", "png"];

/// True when `path` has one of [`IMAGE_EXTENSIONS`] (any case).
pub fn is_image_path(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| IMAGE_EXTENSIONS.iter().any(|x| e.eq_ignore_ascii_case(x)))
}

/// Size of an image as shown (after EXIF orientation), from its header only.
pub fn image_size(path: &Path) -> Result<(u32, u32, ImageFormat)> {
    let reader = ImageReader::open(path)
        .with_context(|| format!("cannot open {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("cannot read {}", path.display()))?;
    let format = reader
        .format()
        .with_context(|| format!("{}: not a JPEG or PNG image", path.display()))?;
    let mut decoder = reader
        .into_decoder()
        .with_context(|| format!("{}: bad image header", path.display()))?;
    let (w, h) = decoder.dimensions();
    let swapped = matches!(
        decoder
            .orientation()
            .unwrap_or(image::metadata::Orientation::NoTransforms),
        image::metadata::Orientation::Rotate90
            | image::metadata::Orientation::Rotate270
            | image::metadata::Orientation::Rotate90FlipH
            | image::metadata::Orientation::Rotate270FlipH
    );
    Ok(if swapped {
        (h, w, format)
    } else {
        (w, h, format)
    })
}

/// Decodes to 8-bit RGB with the EXIF orientation applied.
pub fn load_rgb(path: &Path) -> Result<RgbImage> {
    let reader = ImageReader::open(path)
        .with_context(|| format!("cannot open {}", path.display()))?
        .with_guessed_format()
        .with_context(|| format!("cannot read {}", path.display()))?;
    let mut decoder = reader
        .into_decoder()
        .with_context(|| format!("{}: bad image header", path.display()))?;
    let orientation = decoder
        .orientation()
        .unwrap_or(image::metadata::Orientation::NoTransforms);
    let mut img = DynamicImage::from_decoder(decoder)
        .with_context(|| format!("{}: cannot decode", path.display()))?;
    img.apply_orientation(orientation);
    Ok(match img {
        DynamicImage::ImageRgb8(rgb) => rgb,
        other => other.to_rgb8(),
    })
}

/// True when the file ends with its format's end marker (JPEG EOI `FF D9`, PNG `IEND` chunk).
/// A missing marker is how a truncated download or copy shows.
fn has_end_marker(path: &Path, format: ImageFormat) -> Result<bool> {
    let tail: &[u8] = match format {
        ImageFormat::Jpeg => &[0xFF, 0xD9],
        ImageFormat::Png => &[0x49, 0x45, 0x4E, 0x44, 0xAE, 0x42, 0x60, 0x82],
        _ => return Ok(true),
    };
    let mut f = BufReader::new(File::open(path)?);
    let len = f.seek(SeekFrom::End(0))?;
    if len < tail.len() as u64 {
        return Ok(false);
    }
    f.seek(SeekFrom::End(-(tail.len() as i64)))?;
    let mut buf = vec![0u8; tail.len()];
    f.read_exact(&mut buf)?;
    Ok(buf == tail)
}

/// Checks one image as ultralytics does: readable header, JPEG/PNG, at least 10x10 px, not
/// truncated. A truncated file that still decodes is kept with a warning, one that does not
/// is skipped. With `full_decode` every image is decoded, not only the suspicious ones.
/// Returns the size as shown, or `None` (with the reason in `issues`) when the sample must be
/// skipped.
pub fn check_image(path: &Path, full_decode: bool, issues: &mut Vec<Issue>) -> Option<(u32, u32)> {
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
    let (w, h, format) = match image_size(path) {
        Ok(v) => v,
        Err(e) => return skip(issues, format!("unreadable image: {}", root_cause(&e))),
    };
    if w < 10 || h < 10 {
        return skip(issues, format!("image is {w}x{h} px, under 10 px"));
    }
    let complete = match has_end_marker(path, format) {
        Ok(v) => v,
        Err(e) => return skip(issues, format!("unreadable image: {e}")),
    };
    if !complete || full_decode {
        match load_rgb(path) {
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
            Err(e) => {
                let what = if complete {
                    "corrupt image"
                } else {
                    "truncated image"
                };
                return skip(issues, format!("{what}: {}", root_cause(&e)));
            }
        }
        if !complete {
            issues.push(Issue::new(
                path,
                None,
                format!("truncated {format:?} (no end marker) but decodes"),
                Action::Warned,
            ));
        }
    }
    Some((w, h))
}

fn root_cause(e: &anyhow::Error) -> String {
    e.chain().last().map(|c| c.to_string()).unwrap_or_default()
}

/// Writes `img` as JPEG (quality 0..100) or PNG by the extension of `path`.
pub fn save_rgb(img: &RgbImage, path: &Path, jpeg_quality: u8) -> Result<()> {
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    let file = std::io::BufWriter::new(
        File::create(path).with_context(|| format!("cannot create {}", path.display()))?,
    );
    match ext.as_str() {
        "jpg" | "jpeg" => {
            let mut enc = image::codecs::jpeg::JpegEncoder::new_with_quality(file, jpeg_quality);
            enc.encode_image(img)
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        "png" => {
            img.write_with_encoder(image::codecs::png::PngEncoder::new(file))
                .with_context(|| format!("cannot write {}", path.display()))?;
        }
        _ => bail!(
            "{}: unsupported image extension (use .jpg or .png)",
            path.display()
        ),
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
        assert!(issues[0].message.contains("truncated"), "{}", issues[0]);
        // Either kept with a warning or skipped, never silent.
        assert_eq!(r.is_some(), issues[0].action == Action::Warned);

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
}
