//! From a detection box and the aligned depth map to the fruit's centre in the camera frame.
//!
//! Camera frame and pixels as `citrus_data::camera`: X right, Y down, Z forward, millimetres;
//! u right, v down. The depth at the box centre is the median of the valid pixels of a small
//! window (zeros are holes); it is the fruit's near surface Zw. The paper's radius from the
//! box width w = xb - xa (pixels), R = Zw w / (2 fx - w) (the sphere seen at its centre depth
//! Zw + R spans 2 fx R / (Zw + R) pixels), puts the centre at depth Zw + R on the ray through
//! the box centre.

use citrus_data::camera::Intrinsics;
use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::path::Path;

#[derive(Debug, thiserror::Error, PartialEq)]
pub enum LocalizeError {
    #[error("depth map is {width}x{height} but holds {len} values")]
    DepthSize { width: u32, height: u32, len: usize },
    #[error("depth map {dw}x{dh} does not match the camera's {cw}x{ch}")]
    DepthCameraMismatch { dw: u32, dh: u32, cw: u32, ch: u32 },
    #[error("box {0:?} is not a finite box with xb > xa and yb > ya")]
    DegenerateBox([f64; 4]),
    #[error("box centre ({u:.1}, {v:.1}) lies outside the {width}x{height} image")]
    OutsideImage {
        u: f64,
        v: f64,
        width: u32,
        height: u32,
    },
    #[error("no valid depth near the box centre ({valid} valid pixels, need {needed})")]
    NoValidDepth { valid: usize, needed: usize },
    #[error("box width {width:.1} px is not below 2 fx = {two_fx:.1} px")]
    TooWide { width: f64, two_fx: f64 },
    #[error("bad localization parameter: {0}")]
    BadConfig(String),
}

/// An aligned depth map, row-major, in units of the camera's `depth_scale` (mm for 0.001);
/// 0 is "no depth".
#[derive(Debug, Clone, PartialEq)]
pub struct DepthImage {
    width: u32,
    height: u32,
    data: Vec<u16>,
}

impl DepthImage {
    pub fn new(width: u32, height: u32, data: Vec<u16>) -> Result<Self, LocalizeError> {
        if data.len() != width as usize * height as usize {
            return Err(LocalizeError::DepthSize {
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
    pub fn width(&self) -> u32 {
        self.width
    }
    pub fn height(&self) -> u32 {
        self.height
    }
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
#[serde(deny_unknown_fields)]
pub struct LocalizerConfig {
    /// Window half-size in pixels: (2 h + 1)^2 pixels around the box centre.
    pub window_half: u32,
    /// Fewer valid pixels than this and the fruit is unlocalizable.
    pub min_valid_pixels: usize,
    /// Valid depth range, mm (the D435i's useful range; outside is treated as a hole).
    pub min_depth_mm: f64,
    pub max_depth_mm: f64,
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
    pub fn centre(&self) -> Vector3<f64> {
        Vector3::from(self.centre_mm)
    }
}

/// Loads intrinsics from a TOML or JSON file (by extension; fields as `Intrinsics`,
/// `depth_scale` defaults to 0.001).
pub fn load_intrinsics(path: &Path) -> anyhow::Result<Intrinsics> {
    use anyhow::Context;
    let text = std::fs::read_to_string(path)
        .with_context(|| format!("reading intrinsics {}", path.display()))?;
    let k: Intrinsics = if path.extension().is_some_and(|e| e == "json") {
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
    } else {
        toml::from_str(&text).with_context(|| format!("parsing {}", path.display()))?
    };
    validate_intrinsics(&k)?;
    Ok(k)
}

/// Rejects intrinsics that would make deprojection meaningless.
pub fn validate_intrinsics(k: &Intrinsics) -> anyhow::Result<()> {
    let ok = k.width > 0
        && k.height > 0
        && k.fx.is_finite()
        && k.fy.is_finite()
        && k.fx > 0.0
        && k.fy > 0.0
        && k.cx.is_finite()
        && k.cy.is_finite()
        && k.depth_scale.is_finite()
        && k.depth_scale > 0.0;
    anyhow::ensure!(
        ok,
        "invalid intrinsics {k:?}: sizes, focal lengths and depth scale must be positive and finite"
    );
    Ok(())
}

/// Median of the valid depths (mm) in the window around (u, v), with the count of valid pixels.
pub fn robust_depth(
    depth: &DepthImage,
    k: &Intrinsics,
    u: f64,
    v: f64,
    cfg: &LocalizerConfig,
) -> Result<(f64, usize), LocalizeError> {
    if !(cfg.min_valid_pixels >= 1 && cfg.min_depth_mm < cfg.max_depth_mm) {
        return Err(LocalizeError::BadConfig(format!("{cfg:?}")));
    }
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
        return Err(LocalizeError::NoValidDepth {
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
pub fn radius_from_width(zw: f64, width_px: f64, fx: f64) -> Result<f64, LocalizeError> {
    let den = 2.0 * fx - width_px;
    if !(den > 0.0) {
        return Err(LocalizeError::TooWide {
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
) -> Result<FruitLocation, LocalizeError> {
    let [xa, ya, xb, yb] = bbox;
    if !bbox.iter().all(|x| x.is_finite()) || xb <= xa || yb <= ya {
        return Err(LocalizeError::DegenerateBox(bbox));
    }
    if depth.width() != k.width || depth.height() != k.height {
        return Err(LocalizeError::DepthCameraMismatch {
            dw: depth.width(),
            dh: depth.height(),
            cw: k.width,
            ch: k.height,
        });
    }
    let (u, v) = (0.5 * (xa + xb), 0.5 * (ya + yb));
    if u < 0.0 || v < 0.0 || u >= k.width as f64 || v >= k.height as f64 {
        return Err(LocalizeError::OutsideImage {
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
            Err(LocalizeError::NoValidDepth {
                valid: 0,
                needed: 5
            })
        );
        // Too far (outside the sensor's range) is a hole too.
        assert!(matches!(
            localize(bbox, &flat(9000), &K, &LocalizerConfig::default()),
            Err(LocalizeError::NoValidDepth { .. })
        ));
    }

    #[test]
    fn bad_input_is_an_error() {
        let d = flat(700);
        let c = LocalizerConfig::default();
        assert!(matches!(
            localize([10.0, 10.0, 5.0, 20.0], &d, &K, &c),
            Err(LocalizeError::DegenerateBox(_))
        ));
        assert!(matches!(
            localize([f64::NAN, 0.0, 5.0, 20.0], &d, &K, &c),
            Err(LocalizeError::DegenerateBox(_))
        ));
        assert!(matches!(
            localize([700.0, 10.0, 800.0, 20.0], &d, &K, &c),
            Err(LocalizeError::OutsideImage { .. })
        ));
        assert!(matches!(
            localize(
                [0.0, 0.0, 639.0, 479.0],
                &d,
                &Intrinsics { fx: 300.0, ..K },
                &c
            ),
            Err(LocalizeError::TooWide { .. })
        ));
        let small = DepthImage::new(10, 10, vec![700; 100]).unwrap();
        assert!(matches!(
            localize([1.0, 1.0, 5.0, 5.0], &small, &K, &c),
            Err(LocalizeError::DepthCameraMismatch { .. })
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
        assert!(load_intrinsics(&t).is_err());
        assert!(load_intrinsics(&dir.join("missing.toml")).is_err());
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
