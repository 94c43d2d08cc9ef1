//! The ROS 2 messages of a RealSense recording, from CDR ([`super::cdr`]), and the
//! librealsense text conventions inside its `std_msgs/String` topics
//! (`key=value;key=value`, `rotation=r0,..,r8;translation=t0,t1,t2`).

use super::cdr::{Cdr, CdrError, header};
use crate::localization::DepthImage;

/// Pixels of one image message, before its geometry is checked against the stream.
#[derive(Debug, Clone, PartialEq)]
pub enum Pixels {
    /// 8-bit RGB, row-major.
    Rgb8 {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// `width * height * 3` bytes.
        data: Vec<u8>,
    },
    /// 16-bit depth values in the stream's depth units, row-major.
    Depth16 {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// `width * height` values.
        data: Vec<u16>,
    },
}

/// Why an image message could not be turned into pixels.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum ImageError {
    /// The CDR layout is broken.
    #[error(transparent)]
    Cdr(#[from] CdrError),
    /// An encoding or compression this reader does not know.
    #[error("unsupported image encoding {0:?}")]
    Encoding(String),
    /// The pixel buffer does not hold `height * step` bytes, or the step is too short.
    #[error("image {width}x{height} ({encoding}, step {step}) carries {len} bytes")]
    Size {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// Encoding.
        encoding: String,
        /// Row stride, bytes.
        step: u32,
        /// Bytes carried.
        len: usize,
    },
    /// The PNG inside a compressed image does not decode.
    #[error("compressed image does not decode: {0}")]
    Png(String),
    /// An image larger than the stream's geometry allows.
    #[error("image is {width}x{height}, larger than the stream's {max_w}x{max_h}")]
    TooLarge {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// Stream width, px.
        max_w: u32,
        /// Stream height, px.
        max_h: u32,
    },
}

/// `sensor_msgs/Image`: header, height, width, encoding, is_bigendian, step, data.
pub fn decode_image(buf: &[u8]) -> Result<Pixels, ImageError> {
    let mut c = Cdr::new(buf)?;
    header(&mut c)?;
    let height = c.u32("Image.height")?;
    let width = c.u32("Image.width")?;
    let encoding = c.string("Image.encoding")?;
    let big = c.u8("Image.is_bigendian")? != 0;
    let step = c.u32("Image.step")?;
    let data = c.bytes("Image.data")?;
    pixels_from_raw(width, height, encoding, big, step, data)
}

/// The pixels of a raw `sensor_msgs/Image` body, the same in ROS1 and ROS2: `height` rows of
/// `step` bytes, each holding `width` pixels of `encoding` (16-bit depth in the byte order
/// `big` says, or 8-bit RGB/BGR with or without alpha); checked against `data`'s length.
pub fn pixels_from_raw(
    width: u32,
    height: u32,
    encoding: String,
    big: bool,
    step: u32,
    data: &[u8],
) -> Result<Pixels, ImageError> {
    let (w, h) = (width as usize, height as usize);
    let bpp = match encoding.as_str() {
        "mono16" | "16UC1" | "z16" => 2,
        "rgb8" | "bgr8" => 3,
        "rgba8" | "bgra8" => 4,
        _ => return Err(ImageError::Encoding(encoding)),
    };
    let size_err = |len| ImageError::Size {
        width,
        height,
        encoding: encoding.clone(),
        step,
        len,
    };
    let row = w.checked_mul(bpp).ok_or_else(|| size_err(data.len()))?;
    if (step as usize) < row || (step as usize).checked_mul(h) != Some(data.len()) {
        return Err(size_err(data.len()));
    }
    let rows = (0..h).map(|y| &data[y * step as usize..y * step as usize + row]);
    Ok(if bpp == 2 {
        let mut out = Vec::with_capacity(w * h);
        for r in rows {
            out.extend(r.chunks_exact(2).map(|b| {
                if big {
                    u16::from_be_bytes([b[0], b[1]])
                } else {
                    u16::from_le_bytes([b[0], b[1]])
                }
            }));
        }
        Pixels::Depth16 {
            width,
            height,
            data: out,
        }
    } else {
        let bgr = encoding.starts_with("bgr");
        let mut out = Vec::with_capacity(w * h * 3);
        for r in rows {
            for px in r.chunks_exact(bpp) {
                if bgr {
                    out.extend([px[2], px[1], px[0]]);
                } else {
                    out.extend(&px[..3]);
                }
            }
        }
        Pixels::Rgb8 {
            width,
            height,
            data: out,
        }
    })
}

/// PNG signature.
const PNG_SIG: &[u8] = b"\x89PNG\r\n\x1a\n";

/// The `compressed_depth_image_transport` config header before the PNG: an i32 format and
/// two f32 depth-quantization parameters (librealsense writes zeros: no quantization).
const DEPTH_CONFIG_HEADER: usize = 12;

/// `sensor_msgs/CompressedImage`: header, format, data. librealsense writes PNG: colour
/// as `"rgb8; png compressed bgr8"` (an RGB PNG), depth as
/// `"16UC1; compressedDepth png"` (the 12-byte config header, then a 16-bit grey PNG).
/// `max` bounds the decoded size (the stream's geometry) before anything is allocated.
pub fn decode_compressed(buf: &[u8], max: (u32, u32)) -> Result<Pixels, ImageError> {
    let mut c = Cdr::new(buf)?;
    header(&mut c)?;
    let format = c.string("CompressedImage.format")?;
    let mut data = c.bytes("CompressedImage.data")?;
    if !format.contains("png") {
        return Err(ImageError::Encoding(format));
    }
    let depth = format.contains("compressedDepth");
    if depth && !data.starts_with(PNG_SIG) && data.len() >= DEPTH_CONFIG_HEADER {
        data = &data[DEPTH_CONFIG_HEADER..];
    }
    decode_png(data, depth, max)
}

/// A 16-bit greyscale PNG (an aligned depth map as librealsense and the synthetic
/// orchard write them) no larger than `max` (width, height): its values, row-major.
pub fn decode_depth_png(data: &[u8], max: (u32, u32)) -> Result<DepthImage, ImageError> {
    match decode_png(data, true, max)? {
        Pixels::Depth16 {
            width,
            height,
            data,
        } => DepthImage::new(width, height, data).map_err(|e| ImageError::Png(e.to_string())),
        Pixels::Rgb8 { .. } => unreachable!("decode_png(depth = true) returns depth"),
    }
}

fn decode_png(data: &[u8], depth: bool, max: (u32, u32)) -> Result<Pixels, ImageError> {
    let png_err = |e: png::DecodingError| ImageError::Png(e.to_string());
    let mut dec = png::Decoder::new(std::io::Cursor::new(data));
    dec.set_transformations(png::Transformations::IDENTITY);
    let mut reader = dec.read_info().map_err(png_err)?;
    let info = reader.info();
    let (width, height) = (info.width, info.height);
    if width > max.0 || height > max.1 {
        return Err(ImageError::TooLarge {
            width,
            height,
            max_w: max.0,
            max_h: max.1,
        });
    }
    let (ct, bd) = (info.color_type, info.bit_depth);
    let want = if depth {
        (png::ColorType::Grayscale, png::BitDepth::Sixteen)
    } else {
        (png::ColorType::Rgb, png::BitDepth::Eight)
    };
    if (ct, bd) != want {
        return Err(ImageError::Encoding(format!("PNG {ct:?} {bd:?}")));
    }
    let size = reader
        .output_buffer_size()
        .ok_or_else(|| ImageError::Png("image too large".into()))?;
    let mut out = vec![0u8; size];
    let frame = reader.next_frame(&mut out).map_err(png_err)?;
    out.truncate(frame.buffer_size());
    Ok(if depth {
        // PNG stores 16-bit samples big-endian.
        let data = out
            .chunks_exact(2)
            .map(|b| u16::from_be_bytes([b[0], b[1]]))
            .collect();
        Pixels::Depth16 {
            width,
            height,
            data,
        }
    } else {
        Pixels::Rgb8 {
            width,
            height,
            data: out,
        }
    })
}

/// Intrinsics of one stream: width, height, fx, fy, cx, cy.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StreamIntrinsics {
    /// Width, px.
    pub width: u32,
    /// Height, px.
    pub height: u32,
    /// Focal lengths and principal point, px.
    pub fx: f64,
    /// Focal length y, px.
    pub fy: f64,
    /// Principal point x, px.
    pub cx: f64,
    /// Principal point y, px.
    pub cy: f64,
}

/// `sensor_msgs/CameraInfo` (ROS 2 field names): header, height, width, distortion_model,
/// d, k (row-major 3x3: fx 0 cx / 0 fy cy / 0 0 1), r, p, binning, roi.
pub fn decode_camera_info(buf: &[u8]) -> Result<StreamIntrinsics, CdrError> {
    let mut c = Cdr::new(buf)?;
    header(&mut c)?;
    let height = c.u32("CameraInfo.height")?;
    let width = c.u32("CameraInfo.width")?;
    c.string("CameraInfo.distortion_model")?;
    let nd = c.seq_len(8, "CameraInfo.d")?;
    c.f64s(nd, "CameraInfo.d")?;
    let k = c.f64s(9, "CameraInfo.k")?;
    Ok(StreamIntrinsics {
        width,
        height,
        fx: k[0],
        fy: k[4],
        cx: k[2],
        cy: k[5],
    })
}

/// The value of `key` in librealsense's `key=value;key=value` text.
pub fn text_field<'a>(text: &'a str, key: &str) -> Option<&'a str> {
    text.split(';').find_map(|kv| {
        let (k, v) = kv.split_once('=')?;
        (k.trim() == key).then_some(v.trim())
    })
}

/// Comma-separated numbers.
pub fn numbers(text: &str) -> Option<Vec<f64>> {
    text.split(',')
        .map(|s| s.trim().parse::<f64>().ok().filter(|x| x.is_finite()))
        .collect()
}

/// `width=..;height=..;fx=..;ppx=..;fy=..;ppy=..` (the stream-level `camera_info` string).
pub fn intrinsics_from_text(text: &str) -> Option<StreamIntrinsics> {
    let f = |k| {
        text_field(text, k)?
            .parse::<f64>()
            .ok()
            .filter(|x| x.is_finite())
    };
    let u = |k| text_field(text, k)?.parse::<u32>().ok();
    Some(StreamIntrinsics {
        width: u("width")?,
        height: u("height")?,
        fx: f("fx")?,
        fy: f("fy")?,
        cx: f("ppx")?,
        cy: f("ppy")?,
    })
}

/// `rotation=r0..r8;translation=t0,t1,t2` (librealsense's `rs2_extrinsics`: rotation
/// column-major, translation in metres).
pub fn extrinsics_from_text(text: &str) -> Option<([f64; 9], [f64; 3])> {
    let r: [f64; 9] = numbers(text_field(text, "rotation")?)?.try_into().ok()?;
    let t: [f64; 3] = numbers(text_field(text, "translation")?)?.try_into().ok()?;
    Some((r, t))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image_msg(enc: &str, w: u32, h: u32, step: u32, data: &[u8]) -> Vec<u8> {
        let mut m = vec![0, 1, 0, 0];
        m.extend(0u32.to_le_bytes()); // sec
        m.extend(0u32.to_le_bytes()); // nsec
        m.extend(1u32.to_le_bytes()); // frame_id ""
        m.push(0);
        while (m.len() - 4) % 4 != 0 {
            m.push(0);
        }
        m.extend(h.to_le_bytes());
        m.extend(w.to_le_bytes());
        m.extend((enc.len() as u32 + 1).to_le_bytes());
        m.extend(enc.as_bytes());
        m.push(0);
        m.push(0); // is_bigendian
        while (m.len() - 4) % 4 != 0 {
            m.push(0);
        }
        m.extend(step.to_le_bytes());
        m.extend((data.len() as u32).to_le_bytes());
        m.extend(data);
        m
    }

    #[test]
    fn raw_images_decode_and_bad_sizes_are_errors() {
        let m = image_msg("bgr8", 2, 1, 6, &[1, 2, 3, 4, 5, 6]);
        assert_eq!(
            decode_image(&m).unwrap(),
            Pixels::Rgb8 {
                width: 2,
                height: 1,
                data: vec![3, 2, 1, 6, 5, 4]
            }
        );
        let m = image_msg("mono16", 1, 2, 2, &[0x70, 0x17, 1, 0]);
        assert_eq!(
            decode_image(&m).unwrap(),
            Pixels::Depth16 {
                width: 1,
                height: 2,
                data: vec![6000, 1]
            }
        );
        let m = image_msg("mono16", 2, 2, 4, &[0; 6]);
        assert!(matches!(
            decode_image(&m),
            Err(ImageError::Size { len: 6, .. })
        ));
        let m = image_msg("yuyv", 1, 1, 2, &[0; 2]);
        assert_eq!(decode_image(&m), Err(ImageError::Encoding("yuyv".into())));
    }

    #[test]
    fn text_conventions_parse() {
        let t = "width=64;height=48;fx=60;ppx=32;fy=61.5;ppy=24;model=None";
        let k = intrinsics_from_text(t).unwrap();
        assert_eq!(
            (k.width, k.height, k.fx, k.fy, k.cx, k.cy),
            (64, 48, 60.0, 61.5, 32.0, 24.0)
        );
        let (r, tr) =
            extrinsics_from_text("rotation=1,0,0,0,1,0,0,0,1;translation=-0.015,0,0").unwrap();
        assert_eq!(r[4], 1.0);
        assert_eq!(tr, [-0.015, 0.0, 0.0]);
        assert!(extrinsics_from_text("rotation=1,0;translation=0,0,0").is_none());
        assert!(intrinsics_from_text("width=64;fx=nan").is_none());
    }
}
