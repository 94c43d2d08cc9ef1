//! The bounds policy: every float is finite and every size-like input (image side, count,
//! width multiplier, class count, buffer) has an upper bound, checked where the value enters
//! (config load, CLI parse, file header) so nothing downstream can overflow or run away.
//! The error names the field, the value and the allowed range.

use std::fmt::Display;

use thiserror::Error;

/// A value outside what the program accepts.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum BoundsError {
    /// NaN or infinite.
    #[error("{name} = {value} is not a finite number")]
    NotFinite {
        /// The field or flag, as the user wrote it.
        name: String,
        /// The value, as text.
        value: String,
    },
    /// Infinite in a field held as f32: the text may have been a finite number beyond f32's
    /// range (1e308 reads as inf), so the message says both.
    #[error("{name} is infinite or beyond the range of an f32 (+-3.4e38), which this field is")]
    BeyondF32 {
        /// The field or flag, as the user wrote it.
        name: String,
    },
    /// Outside `[lo, hi]`.
    #[error("{name} = {value} is outside {lo}..={hi}")]
    OutOfRange {
        /// The field or flag, as the user wrote it.
        name: String,
        /// The value, as text.
        value: String,
        /// Smallest accepted value.
        lo: String,
        /// Largest accepted value.
        hi: String,
    },
    /// Any other rule (`min_depth <= max_depth`, one entry per level, ...).
    #[error("{name}: {rule}")]
    Rule {
        /// The field.
        name: String,
        /// What must hold.
        rule: String,
    },
}

/// `value` must be finite.
pub fn finite(name: &str, value: f64) -> Result<f64, BoundsError> {
    if value.is_finite() {
        Ok(value)
    } else {
        Err(BoundsError::NotFinite {
            name: name.into(),
            value: value.to_string(),
        })
    }
}

/// An f32 `value` must be finite and in `lo..=hi`; an infinite one is
/// [`BoundsError::BeyondF32`] (the input may have been a finite number too large for f32).
pub fn float32_in(name: &str, value: f32, lo: f64, hi: f64) -> Result<f64, BoundsError> {
    if value.is_infinite() {
        return Err(BoundsError::BeyondF32 { name: name.into() });
    }
    float_in(name, f64::from(value), lo, hi)
}

/// `value` must be finite and in `lo..=hi`.
pub fn float_in(name: &str, value: f64, lo: f64, hi: f64) -> Result<f64, BoundsError> {
    finite(name, value)?;
    in_range(name, value, lo, hi)
}

/// `value` must be in `lo..=hi` (for floats call [`float_in`], which also rejects NaN).
pub fn in_range<T: PartialOrd + Display + Copy>(
    name: &str,
    value: T,
    lo: T,
    hi: T,
) -> Result<T, BoundsError> {
    if value >= lo && value <= hi {
        Ok(value)
    } else {
        Err(BoundsError::OutOfRange {
            name: name.into(),
            value: value.to_string(),
            lo: lo.to_string(),
            hi: hi.to_string(),
        })
    }
}

/// `cond` must hold; otherwise a [`BoundsError::Rule`] saying `rule`.
pub fn rule(name: &str, cond: bool, rule: impl Into<String>) -> Result<(), BoundsError> {
    if cond {
        Ok(())
    } else {
        Err(BoundsError::Rule {
            name: name.into(),
            rule: rule.into(),
        })
    }
}

/// Largest square input side, in pixels, that any binary accepts (`--imgsz`, `imgsz`):
/// 8192 px is a 805 MB float input per image, far past any detector's input.
pub const MAX_IMGSZ: u64 = 8192;

/// Largest class count of a model (COCO has 80, Open Images 601, LVIS 1203).
pub const MAX_CLASSES: u64 = 10_000;

/// Most tile scales of the panorama mode (each halves the tile side: 4 span 8x).
pub const MAX_TILE_SCALES: u64 = 4;

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn messages_name_field_value_and_range() {
        let e = float_in("lr0", 1e30, 0.0, 10.0).unwrap_err();
        assert_eq!(
            e.to_string(),
            "lr0 = 1000000000000000000000000000000 is outside 0..=10"
        );
        let e = finite("momentum", f64::NAN).unwrap_err();
        assert_eq!(e.to_string(), "momentum = NaN is not a finite number");
        // 1e308 parsed into an f32 is inf: the message does not call it "not a number".
        let big: f32 = "1e308".parse().unwrap();
        assert_eq!(
            float32_in("model.anchors", big, 0.0, 8192.0)
                .unwrap_err()
                .to_string(),
            "model.anchors is infinite or beyond the range of an f32 (+-3.4e38), which this field is"
        );
        assert!(matches!(
            float32_in("x", f32::NAN, 0.0, 1.0),
            Err(BoundsError::NotFinite { .. })
        ));
        assert_eq!(float32_in("x", 0.5, 0.0, 1.0), Ok(0.5));
        assert_eq!(in_range("batch", 4usize, 1, 1024), Ok(4));
        let e = in_range("imgsz", 4294967280u64, 32, MAX_IMGSZ).unwrap_err();
        assert!(e.to_string().contains("32..=8192"), "{e}");
        assert!(float_in("x", f64::INFINITY, 0.0, 1.0).is_err());
        assert!(rule("depth", 1 > 2, "min_depth <= max_depth").is_err());
    }
}
