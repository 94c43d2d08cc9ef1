//! From a detection box and the aligned depth map to the fruit's centre in the camera frame.
//!
//! Camera frame and pixels as `citrus_core::camera`: X right, Y down, Z forward, millimetres;
//! u right, v down. The depth at the box centre is the median of the valid pixels of a small
//! window (zeros are holes); it is the fruit's near surface Zw. The paper's radius from the
//! box width w = xb - xa (pixels), R = Zw w / (2 fx - w) (the sphere seen at its centre depth
//! Zw + R spans 2 fx R / (Zw + R) pixels), puts the centre at depth Zw + R on the ray through
//! the box centre.

use citrus_core::BoundsError;
use citrus_core::camera::Intrinsics;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Why a fruit could not be localized (the trial records it as unlocalizable).
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LocalizationError {
    /// A depth buffer whose length is not width x height.
    #[error("depth map is {width}x{height} but holds {len} values")]
    DepthSize {
        /// Width, px.
        width: u32,
        /// Height, px.
        height: u32,
        /// Values held.
        len: usize,
    },
    /// A depth map of another size than the camera's image.
    #[error("depth map {dw}x{dh} does not match the camera's {cw}x{ch}")]
    DepthCameraMismatch {
        /// Depth width, px.
        dw: u32,
        /// Depth height, px.
        dh: u32,
        /// Camera width, px.
        cw: u32,
        /// Camera height, px.
        ch: u32,
    },
    /// A box that is not finite or has no area.
    #[error("box {0:?} is not a finite box with xb > xa and yb > ya")]
    DegenerateBox([f64; 4]),
    /// A box whose centre is outside the image.
    #[error("box centre ({u:.1}, {v:.1}) lies outside the {width}x{height} image")]
    OutsideImage {
        /// Centre u, px.
        u: f64,
        /// Centre v, px.
        v: f64,
        /// Image width, px.
        width: u32,
        /// Image height, px.
        height: u32,
    },
    /// Too few valid depth pixels in the window.
    #[error("no valid depth near the box centre ({valid} valid pixels, need {needed})")]
    NoValidDepth {
        /// Valid pixels found.
        valid: usize,
        /// `localization.min_valid_pixels`.
        needed: usize,
    },
    /// A box at least as wide as 2 fx (the radius formula has no solution).
    #[error("box width {width:.1} px is not below 2 fx = {two_fx:.1} px")]
    TooWide {
        /// Box width, px.
        width: f64,
        /// Twice the focal length, px.
        two_fx: f64,
    },
    /// Unusable `[localization]` settings (the config load rejects these first).
    #[error("bad [localization] settings: {0}")]
    BadConfig(#[from] citrus_core::BoundsError),
}

/// Largest depth window half-size, px: a (2 * 64 + 1)^2 window is already 16,641 pixels.
pub const MAX_WINDOW_HALF: u32 = 64;

/// Largest depth accepted anywhere, mm (100 m; the D435i reaches about 10 m).
pub const MAX_DEPTH_MM: f64 = 100_000.0;

/// An aligned depth map, row-major, in units of the camera's `depth_scale` (mm for 0.001);
/// 0 is "no depth".
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    width: u32,
    height: u32,
    data: Vec<u16>,
}

impl DepthImage {
    /// A depth map from its row-major values; the length must be `width * height`.
    pub fn new(width: u32, height: u32, data: Vec<u16>) -> Result<Self, LocalizationError> {
        if data.len() != width as usize * height as usize {
            return Err(LocalizationError::DepthSize {
                width,
                height,
                len: data.len(),
            });
        }
        Ok(DepthImage {
            width,
            height,
            data,
        })
    }
    /// Width, px.
    pub fn width(&self) -> u32 {
        self.width
    }
    /// Height, px.
    pub fn height(&self) -> u32 {
        self.height
    }
    /// The values, row-major.
    pub fn data(&self) -> &[u16] {
        &self.data
    }
    /// Raw value at (u, v); `None` outside the image.
    pub fn get(&self, u: i64, v: i64) -> Option<u16> {
        if u < 0 || v < 0 || u >= self.width as i64 || v >= self.height as i64 {
            return None;
        }
        Some(self.data[v as usize * self.width as usize + u as usize])
    }
}

/// Parameters of the depth lookup.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct LocalizerConfig {
    /// Window half-size in pixels: (2 h + 1)^2 pixels around the box centre.
    pub window_half: u32,
    /// Fewer valid pixels than this and the fruit is unlocalizable.
    pub min_valid_pixels: usize,
    /// Valid depth range, mm (the D435i's useful range; outside is treated as a hole).
    pub min_depth_mm: f64,
    /// Largest valid depth, mm.
    pub max_depth_mm: f64,
}

impl LocalizerConfig {
    /// Every field within its bounds (names are the config's `localization.*` keys):
    /// the window at most [`MAX_WINDOW_HALF`], at least one and at most the window's pixel
    /// count of valid pixels, `0 <= min_depth_mm < max_depth_mm <= MAX_DEPTH_MM`.
    pub fn validate(&self) -> Result<(), citrus_core::BoundsError> {
        use citrus_core::bounds::{float_in, in_range, rule};
        let h = in_range(
            "localization.window_half",
            self.window_half,
            0,
            MAX_WINDOW_HALF,
        )?;
        let window = ((2 * h + 1) * (2 * h + 1)) as usize;
        in_range(
            "localization.min_valid_pixels",
            self.min_valid_pixels,
            1,
            window,
        )?;
        float_in(
            "localization.min_depth_mm",
            self.min_depth_mm,
            0.0,
            MAX_DEPTH_MM,
        )?;
        float_in(
            "localization.max_depth_mm",
            self.max_depth_mm,
            0.0,
            MAX_DEPTH_MM,
        )?;
        rule(
            "localization.min_depth_mm",
            self.min_depth_mm < self.max_depth_mm,
            format!(
                "must be below localization.max_depth_mm ({} >= {})",
                self.min_depth_mm, self.max_depth_mm
            ),
        )
    }
}

impl Default for LocalizerConfig {
    fn default() -> Self {
        LocalizerConfig {
            window_half: 3,
            min_valid_pixels: 5,
            min_depth_mm: 150.0,
            max_depth_mm: 3000.0,
        }
    }
}

/// A localized fruit, camera frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FruitLocation {
    /// Fruit centre (X, Y, Z), mm, camera frame.
    pub centre_mm: [f64; 3],
    /// Radius from the box width, mm.
    pub radius_mm: f64,
    /// Robust depth of the visible surface at the box centre, mm.
    pub surface_depth_mm: f64,
    /// Valid pixels in the depth window.
    pub valid_pixels: usize,
}

impl FruitLocation {
    /// The centre as a vector, mm.
    pub fn centre(&self) -> Vector3<f64> {
        Vector3::from(self.centre_mm)
    }
}

/// Largest image side of a camera, px (4K RGB-D cameras are 3840 wide).
pub const MAX_IMAGE_SIDE: u32 = 4096;

/// Parses intrinsics from TOML or JSON text (by the file's extension; fields as
/// `Intrinsics`, `depth_scale` defaults to 0.001). Not validated.
pub fn parse_intrinsics(path: &Path, text: &str) -> Result<Intrinsics, String> {
    parse_intrinsics_text(path, text).map_err(|e| e.to_string())
}

/// [`parse_intrinsics`] with the parser's own error.
fn parse_intrinsics_text(path: &Path, text: &str) -> Result<Intrinsics, IntrinsicsSyntax> {
    if path.extension().is_some_and(|e| e == "json") {
        Ok(serde_json::from_str(text)?)
    } else {
        Ok(toml::from_str(text)?)
    }
}

/// The parser's error for an intrinsics file, in its own words.
#[derive(Debug, thiserror::Error)]
pub enum IntrinsicsSyntax {
    /// A `.json` file.
    #[error(transparent)]
    Json(#[from] serde_json::Error),
    /// Any other extension: TOML.
    #[error(transparent)]
    Toml(#[from] toml::de::Error),
}

/// Why [`load_intrinsics`] failed; every message names the file, the cause follows it in
/// the source chain.
#[derive(Debug, thiserror::Error)]
pub enum IntrinsicsError {
    /// The file could not be read (or is not a regular file, or too large).
    #[error("cannot read intrinsics {}", path.display())]
    Read {
        /// The file.
        path: PathBuf,
        /// The input guard's error.
        #[source]
        source: citrus_core::fs::FsError,
    },
    /// The file is not valid TOML or JSON, or lacks a field.
    #[error("cannot parse intrinsics {}", path.display())]
    Parse {
        /// The file.
        path: PathBuf,
        /// The parser's error.
        #[source]
        source: IntrinsicsSyntax,
    },
    /// A value out of bounds (see [`validate_intrinsics`]).
    #[error("intrinsics {}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// The field and its bound.
        #[source]
        source: BoundsError,
    },
}

/// Loads and validates intrinsics from a TOML or JSON file.
pub fn load_intrinsics(path: &Path) -> Result<Intrinsics, IntrinsicsError> {
    let p = || path.to_path_buf();
    let text = citrus_core::fs::read_input_string(path, citrus_core::fs::MAX_CONFIG_BYTES)
        .map_err(|source| IntrinsicsError::Read { path: p(), source })?;
    let k = parse_intrinsics_text(path, &text)
        .map_err(|source| IntrinsicsError::Parse { path: p(), source })?;
    validate_intrinsics(&k, "").map_err(|source| IntrinsicsError::Invalid { path: p(), source })?;
    Ok(k)
}

/// Rejects intrinsics that would make deprojection meaningless or the image unbounded:
/// sides in `1..=MAX_IMAGE_SIDE`, focal lengths in 1..=1e6 px, the principal point inside
/// the image, the depth scale in `1e-6..=1` m per unit. `prefix` goes before each field
/// name (`camera.intrinsics.` for the inline table).
pub fn validate_intrinsics(k: &Intrinsics, prefix: &str) -> Result<(), BoundsError> {
    use citrus_core::bounds::{float_in, in_range};
    let n = |f: &str| format!("{prefix}{f}");
    in_range(&n("width"), k.width, 1, MAX_IMAGE_SIDE)?;
    in_range(&n("height"), k.height, 1, MAX_IMAGE_SIDE)?;
    float_in(&n("fx"), k.fx, 1.0, 1e6)?;
    float_in(&n("fy"), k.fy, 1.0, 1e6)?;
    float_in(&n("cx"), k.cx, 0.0, k.width as f64)?;
    float_in(&n("cy"), k.cy, 0.0, k.height as f64)?;
    float_in(&n("depth_scale"), k.depth_scale, 1e-6, 1.0)?;
    Ok(())
}

/// Median of the valid depths (mm) in the window around (u, v), with the count of valid pixels.
pub fn robust_depth(
    depth: &DepthImage,
    k: &Intrinsics,
    u: f64,
    v: f64,
    cfg: &LocalizerConfig,
) -> Result<(f64, usize), LocalizationError> {
    cfg.validate()?;
    let (cu, cv) = (u.floor() as i64, v.floor() as i64);
    let h = cfg.window_half as i64;
    let to_mm = k.depth_scale * 1000.0;
    let mut vals: Vec<f64> = Vec::with_capacity(((2 * h + 1) * (2 * h + 1)) as usize);
    for dv in -h..=h {
        for du in -h..=h {
            if let Some(raw) = depth.get(cu + du, cv + dv) {
                let mm = raw as f64 * to_mm;
                if raw != 0 && mm >= cfg.min_depth_mm && mm <= cfg.max_depth_mm {
                    vals.push(mm);
                }
            }
        }
    }
    if vals.len() < cfg.min_valid_pixels {
        return Err(LocalizationError::NoValidDepth {
            valid: vals.len(),
            needed: cfg.min_valid_pixels,
        });
    }
    vals.sort_by(f64::total_cmp);
    let n = vals.len();
    let med = if n % 2 == 1 {
        vals[n / 2]
    } else {
        0.5 * (vals[n / 2 - 1] + vals[n / 2])
    };
    Ok((med, n))
}

/// Radius (mm) of a sphere whose near surface is at depth `zw` (mm) and whose image spans
/// `width_px`: R = Zw w / (2 fx - w).
pub fn radius_from_width(zw: f64, width_px: f64, fx: f64) -> Result<f64, LocalizationError> {
    let den = 2.0 * fx - width_px;
    if !(den > 0.0) {
        return Err(LocalizationError::TooWide {
            width: width_px,
            two_fx: 2.0 * fx,
        });
    }
    Ok(zw * width_px / den)
}

/// Localizes one fruit from its box (xa, ya, xb, yb), pixels.
pub fn localize(
    bbox: [f64; 4],
    depth: &DepthImage,
    k: &Intrinsics,
    cfg: &LocalizerConfig,
) -> Result<FruitLocation, LocalizationError> {
    let [xa, ya, xb, yb] = bbox;
    if !bbox.iter().all(|x| x.is_finite()) || xb <= xa || yb <= ya {
        return Err(LocalizationError::DegenerateBox(bbox));
    }
    if depth.width() != k.width || depth.height() != k.height {
        return Err(LocalizationError::DepthCameraMismatch {
            dw: depth.width(),
            dh: depth.height(),
            cw: k.width,
            ch: k.height,
        });
    }
    let (u, v) = (0.5 * (xa + xb), 0.5 * (ya + yb));
    if u < 0.0 || v < 0.0 || u >= k.width as f64 || v >= k.height as f64 {
        return Err(LocalizationError::OutsideImage {
            u,
            v,
            width: k.width,
            height: k.height,
        });
    }
    let (zw, n) = robust_depth(depth, k, u, v, cfg)?;
    let r = radius_from_width(zw, xb - xa, k.fx)?;
    let c = k.deproject([u, v], zw + r);
    Ok(FruitLocation {
        centre_mm: c,
        radius_mm: r,
        surface_depth_mm: zw,
        valid_pixels: n,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    const K: Intrinsics = Intrinsics::D435I_640X480;

    fn flat(depth_mm: u16) -> DepthImage {
        DepthImage::new(
            K.width,
            K.height,
            vec![depth_mm; (K.width * K.height) as usize],
        )
        .unwrap()
    }

    /// Ray-cast depth of spheres (centre mm, radius mm) over a background; 0 = hole.
    pub(crate) fn render_spheres(spheres: &[([f64; 3], f64)], background: u16) -> DepthImage {
        let mut d = vec![background; (K.width * K.height) as usize];
        for v in 0..K.height {
            for u in 0..K.width {
                let ray = Vector3::new(
                    (u as f64 + 0.5 - K.cx) / K.fx,
                    (v as f64 + 0.5 - K.cy) / K.fy,
                    1.0,
                );
                let mut best = f64::INFINITY;
                for (c, r) in spheres {
                    let c = Vector3::from(*c);
                    // |t ray - c|^2 = r^2, nearest t; depth is Z = t.
                    let a = ray.norm_squared();
                    let b = -2.0 * ray.dot(&c);
                    let cc = c.norm_squared() - r * r;
                    let disc = b * b - 4.0 * a * cc;
                    if disc >= 0.0 {
                        let t = (-b - disc.sqrt()) / (2.0 * a);
                        best = best.min(t);
                    }
                }
                if best.is_finite() {
                    d[(v * K.width + u) as usize] = best.round() as u16;
                }
            }
        }
        DepthImage::new(K.width, K.height, d).unwrap()
    }

    #[test]
    fn closed_form_radius_and_centre() {
        // A box exactly as wide as the paper's model says: w = 2 fx R / (Zw + R).
        let (zw, r) = (700.0, 35.0);
        let w = 2.0 * K.fx * r / (zw + r);
        let (u, v) = (400.0, 200.0);
        let bbox = [u - w / 2.0, v - w / 2.0, u + w / 2.0, v + w / 2.0];
        let loc = localize(bbox, &flat(700), &K, &LocalizerConfig::default()).unwrap();
        assert!((loc.radius_mm - r).abs() < 1e-9, "{}", loc.radius_mm);
        assert_eq!(loc.surface_depth_mm, 700.0);
        let z = zw + r;
        let expect = [(u - K.cx) / K.fx * z, (v - K.cy) / K.fy * z, z];
        for i in 0..3 {
            assert!((loc.centre_mm[i] - expect[i]).abs() < 1e-9);
        }
        // Round trip through projection: the centre projects to the box centre.
        let uv = K.project(loc.centre_mm).unwrap();
        assert!((uv[0] - u).abs() < 1e-9 && (uv[1] - v).abs() < 1e-9);
    }

    #[test]
    fn median_skips_holes_and_outliers() {
        let mut d = flat(800);
        let (u, v) = (100usize, 100usize);
        // Holes and a few far outliers (background through the leaves) in the 7x7 window.
        for (du, dv, val) in [
            (0, 0, 0u16),
            (1, 0, 0),
            (-1, 1, 0),
            (2, 2, 2500),
            (-3, -3, 2600),
            (3, -2, 0),
        ] {
            let i = ((v as i64 + dv) as usize) * K.width as usize + (u as i64 + du) as usize;
            d.data[i] = val;
        }
        let (z, n) = robust_depth(
            &d,
            &K,
            u as f64 + 0.5,
            v as f64 + 0.5,
            &LocalizerConfig::default(),
        )
        .unwrap();
        assert_eq!(n, 49 - 4);
        assert_eq!(z, 800.0);
    }

    #[test]
    fn no_valid_depth_is_unlocalizable_not_zero() {
        let d = flat(0);
        let bbox = [100.0, 100.0, 140.0, 140.0];
        assert_eq!(
            localize(bbox, &d, &K, &LocalizerConfig::default()),
            Err(LocalizationError::NoValidDepth {
                valid: 0,
                needed: 5
            })
        );
        // Too far (outside the sensor's range) is a hole too.
        assert!(matches!(
            localize(bbox, &flat(9000), &K, &LocalizerConfig::default()),
            Err(LocalizationError::NoValidDepth { .. })
        ));
    }

    #[test]
    fn bad_input_is_an_error() {
        let d = flat(700);
        let c = LocalizerConfig::default();
        assert!(matches!(
            localize([10.0, 10.0, 5.0, 20.0], &d, &K, &c),
            Err(LocalizationError::DegenerateBox(_))
        ));
        assert!(matches!(
            localize([f64::NAN, 0.0, 5.0, 20.0], &d, &K, &c),
            Err(LocalizationError::DegenerateBox(_))
        ));
        assert!(matches!(
            localize([700.0, 10.0, 800.0, 20.0], &d, &K, &c),
            Err(LocalizationError::OutsideImage { .. })
        ));
        assert!(matches!(
            localize(
                [0.0, 0.0, 639.0, 479.0],
                &d,
                &Intrinsics { fx: 300.0, ..K },
                &c
            ),
            Err(LocalizationError::TooWide { .. })
        ));
        let small = DepthImage::new(10, 10, vec![700; 100]).unwrap();
        assert!(matches!(
            localize([1.0, 1.0, 5.0, 5.0], &small, &K, &c),
            Err(LocalizationError::DepthCameraMismatch { .. })
        ));
        assert!(DepthImage::new(10, 10, vec![0; 99]).is_err());
    }

    #[test]
    fn ray_cast_spheres_localize_within_paper_accuracy() {
        // Exact sphere depth and its tight silhouette box: the paper's approximation should
        // stay within ~1% on each axis away from the optical axis.
        for (c, r) in [
            ([120.0, -80.0, 650.0], 36.0),
            ([-200.0, 60.0, 900.0], 30.0),
            ([10.0, 150.0, 500.0], 40.0),
        ] {
            let d = render_spheres(&[(c, r)], 0);
            // Tight box from the rendered silhouette.
            let (mut xa, mut ya, mut xb, mut yb) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
            for v in 0..K.height as i64 {
                for u in 0..K.width as i64 {
                    if d.get(u, v).unwrap() != 0 {
                        xa = xa.min(u as f64);
                        ya = ya.min(v as f64);
                        xb = xb.max(u as f64 + 1.0);
                        yb = yb.max(v as f64 + 1.0);
                    }
                }
            }
            let loc = localize([xa, ya, xb, yb], &d, &K, &LocalizerConfig::default()).unwrap();
            for i in 0..3 {
                let err = (loc.centre_mm[i] - c[i]).abs();
                assert!(
                    err < 0.012 * c[i].abs().max(100.0) + 2.0,
                    "axis {i}: {loc:?} vs {c:?}"
                );
            }
            assert!(
                (loc.radius_mm - r).abs() < 0.08 * r,
                "{} vs {r}",
                loc.radius_mm
            );
        }
    }

    #[test]
    fn intrinsics_load_from_toml_and_json() {
        let dir = std::env::temp_dir().join(format!("citrus-intr-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let t = dir.join("k.toml");
        std::fs::write(
            &t,
            "width = 1280\nheight = 720\nfx = 910.0\nfy = 909.5\ncx = 640.2\ncy = 360.1\n",
        )
        .unwrap();
        let k = load_intrinsics(&t).unwrap();
        assert_eq!(k.fx, 910.0);
        assert_eq!(k.depth_scale, 0.001);
        let j = dir.join("k.json");
        std::fs::write(&j, serde_json::to_string(&K).unwrap()).unwrap();
        assert_eq!(load_intrinsics(&j).unwrap(), K);
        std::fs::write(
            &t,
            "width = 640\nheight = 480\nfx = -1.0\nfy = 1.0\ncx = 1.0\ncy = 1.0\n",
        )
        .unwrap();
        // Each error names the file; its cause follows in the source chain, as
        // `citrus_core::cli` prints it.
        let causes = |e: &IntrinsicsError| {
            let mut v = vec![e.to_string()];
            let mut c = std::error::Error::source(e);
            while let Some(x) = c {
                v.push(x.to_string());
                c = x.source();
            }
            v
        };
        let e = load_intrinsics(&t).unwrap_err();
        assert!(matches!(e, IntrinsicsError::Invalid { .. }), "{e:?}");
        assert_eq!(
            causes(&e),
            [
                format!("intrinsics {}", t.display()),
                "fx = -1 is outside 1..=1000000".to_string()
            ]
        );
        std::fs::write(&t, "width = 640\nheight = \n").unwrap();
        let e = load_intrinsics(&t).unwrap_err();
        let toml_says = toml::from_str::<Intrinsics>("width = 640\nheight = \n")
            .unwrap_err()
            .to_string();
        assert_eq!(
            causes(&e),
            [
                format!("cannot parse intrinsics {}", t.display()),
                toml_says
            ]
        );
        let missing = dir.join("missing.toml");
        let e = load_intrinsics(&missing).unwrap_err();
        assert!(matches!(e, IntrinsicsError::Read { .. }), "{e:?}");
        assert_eq!(
            causes(&e)[0],
            format!("cannot read intrinsics {}", missing.display())
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
