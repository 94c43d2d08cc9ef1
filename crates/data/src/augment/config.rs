//! Training augmentation settings, named and defaulted like ultralytics' hyp (`hsv_h`,
//! `fliplr`, `mosaic`, ...) plus the AC-YOLO paper's four (brightness, contrast, rotation,
//! cropping), each with its probability and magnitude.

use citrus_core::bounds::{BoundsError, float32_in};
use serde::{Deserialize, Serialize};

/// An augmentation setting out of its range, named as in the config (`augment.fliplr`).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AugmentError {
    /// A probability outside [0, 1].
    #[error("augment.{name} = {value}: must be a probability in [0, 1]")]
    NotProbability {
        /// The field.
        name: &'static str,
        /// Its value.
        value: f32,
    },
    /// A magnitude outside `[lo, hi]`.
    #[error("augment.{name} = {value}: must be in [{lo}, {hi}]")]
    OutOfRange {
        /// The field.
        name: &'static str,
        /// Its value.
        value: f32,
        /// Smallest accepted value.
        lo: f32,
        /// Largest accepted value.
        hi: f32,
    },
    /// Infinite: the config's number may have been finite but beyond f32's range (1e308
    /// reads as inf), which the message says.
    #[error(transparent)]
    Bounds(#[from] BoundsError),
}

/// `augment.NAME` for a value that is infinite, through the bounds policy's f32 rule (the
/// text may have been a finite number too large for an f32); `Ok` for any other value.
fn not_infinite(name: &str, v: f32, lo: f32, hi: f32) -> Result<(), AugmentError> {
    if v.is_infinite() {
        float32_in(&format!("augment.{name}"), v, lo.into(), hi.into())?;
    }
    Ok(())
}

/// Augmentation settings. Any field left out of a config file takes its default.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AugmentConfig {
    /// Hue gain: hue multiplied by a factor in [1-h, 1+h] (OpenCV hue units, 0..180).
    pub hsv_h: f32,
    /// Saturation gain range, as `hsv_h`.
    pub hsv_s: f32,
    /// Value gain range, as `hsv_h`.
    pub hsv_v: f32,
    /// Affine rotation range, degrees (+/-).
    pub degrees: f32,
    /// Affine translation range, fraction of the image size (+/-).
    pub translate: f32,
    /// Affine scale gain range: scale in [1-scale, 1+scale].
    pub scale: f32,
    /// Affine shear range, degrees (+/-).
    pub shear: f32,
    /// Probability of a vertical flip.
    pub flipud: f32,
    /// Probability of a horizontal flip.
    pub fliplr: f32,
    /// Probability of a 4-image mosaic.
    pub mosaic: f32,
    /// Probability of mixing in a second (mosaic) sample.
    pub mixup: f32,
    /// Probability of a random brightness shift (AC-YOLO).
    pub brightness_p: f32,
    /// Brightness shift range, fraction of full scale (+/-).
    pub brightness: f32,
    /// Probability of a random contrast change (AC-YOLO).
    pub contrast_p: f32,
    /// Contrast gain range: gain in [1-contrast, 1+contrast] about the image mean.
    pub contrast: f32,
    /// Probability of a random rotation (AC-YOLO), besides the affine's `degrees`.
    pub rotation_p: f32,
    /// Rotation range, degrees (+/-).
    pub rotation_degrees: f32,
    /// Probability of a random crop (AC-YOLO), resized back to the training size.
    pub crop_p: f32,
    /// Smallest crop side, fraction of the image side.
    pub crop_min_scale: f32,
    /// A box that a geometric transform pushes partly out of the image is kept only when at
    /// least this fraction of its area stays inside (drops boxes "mostly outside").
    pub min_visible: f32,
    /// Boxes narrower or lower than this (pixels, after a transform) are dropped.
    pub min_box_px: f32,
    /// Letterbox / border grey level.
    pub pad_value: u8,
    /// Probability of recolouring the fruit in the boxes toward citrus (cross-fruit transfer
    /// from an apple orchard, [`super::fruit_colour`]); 0 (the default) draws nothing.
    pub fruit_recolour: f32,
    /// Fraction of each sample's boxes copied, mirrored, to the mirrored place in the sample
    /// (ultralytics' `copy_paste`, cut out by the ellipse in the box: [`super::transforms::CopyPaste`]);
    /// 0 (the default) draws nothing.
    pub copy_paste: f32,
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            hsv_h: 0.015,
            hsv_s: 0.7,
            hsv_v: 0.4,
            degrees: 0.0,
            translate: 0.1,
            scale: 0.5,
            shear: 0.0,
            flipud: 0.0,
            fliplr: 0.5,
            mosaic: 1.0,
            mixup: 0.0,
            brightness_p: 0.3,
            brightness: 0.15,
            contrast_p: 0.3,
            contrast: 0.2,
            rotation_p: 0.3,
            rotation_degrees: 15.0,
            crop_p: 0.2,
            crop_min_scale: 0.6,
            min_visible: 0.3,
            min_box_px: 2.0,
            pad_value: 114,
            fruit_recolour: 0.0,
            copy_paste: 0.0,
        }
    }
}

impl AugmentConfig {
    /// Every augmentation off (what validation uses: letterbox only).
    pub fn none() -> Self {
        Self {
            hsv_h: 0.0,
            hsv_s: 0.0,
            hsv_v: 0.0,
            translate: 0.0,
            scale: 0.0,
            fliplr: 0.0,
            mosaic: 0.0,
            brightness_p: 0.0,
            contrast_p: 0.0,
            rotation_p: 0.0,
            crop_p: 0.0,
            ..Self::default()
        }
    }

    /// Rejects probabilities outside [0, 1] and negative or absurd magnitudes, naming the field.
    pub fn validate(&self) -> Result<(), AugmentError> {
        let probs = [
            ("flipud", self.flipud),
            ("fliplr", self.fliplr),
            ("mosaic", self.mosaic),
            ("mixup", self.mixup),
            ("brightness_p", self.brightness_p),
            ("contrast_p", self.contrast_p),
            ("rotation_p", self.rotation_p),
            ("crop_p", self.crop_p),
            ("min_visible", self.min_visible),
            ("fruit_recolour", self.fruit_recolour),
            ("copy_paste", self.copy_paste),
        ];
        for (name, v) in probs {
            not_infinite(name, v, 0.0, 1.0)?;
            if !(0.0..=1.0).contains(&v) {
                return Err(AugmentError::NotProbability { name, value: v });
            }
        }
        let ranges = [
            ("hsv_h", self.hsv_h, 1.0),
            ("hsv_s", self.hsv_s, 1.0),
            ("hsv_v", self.hsv_v, 1.0),
            ("degrees", self.degrees, 180.0),
            ("translate", self.translate, 0.9),
            ("scale", self.scale, 0.95),
            ("shear", self.shear, 45.0),
            ("brightness", self.brightness, 1.0),
            ("contrast", self.contrast, 1.0),
            ("rotation_degrees", self.rotation_degrees, 180.0),
            ("min_box_px", self.min_box_px, 64.0),
        ];
        for (name, v, max) in ranges {
            not_infinite(name, v, 0.0, max)?;
            if !(0.0..=max).contains(&v) {
                return Err(AugmentError::OutOfRange {
                    name,
                    value: v,
                    lo: 0.0,
                    hi: max,
                });
            }
        }
        not_infinite("crop_min_scale", self.crop_min_scale, 0.05, 1.0)?;
        if !(0.05..=1.0).contains(&self.crop_min_scale) {
            return Err(AugmentError::OutOfRange {
                name: "crop_min_scale",
                value: self.crop_min_scale,
                lo: 0.05,
                hi: 1.0,
            });
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_match_ultralytics_and_partial_configs_fill_in() {
        let c = AugmentConfig::default();
        assert_eq!(
            (
                c.hsv_h,
                c.hsv_s,
                c.hsv_v,
                c.translate,
                c.scale,
                c.fliplr,
                c.mosaic,
                c.mixup
            ),
            (0.015, 0.7, 0.4, 0.1, 0.5, 0.5, 1.0, 0.0)
        );
        c.validate().unwrap();
        AugmentConfig::none().validate().unwrap();
        let c: AugmentConfig = serde_json::from_str(r#"{"mosaic": 0.5, "crop_p": 0.0}"#).unwrap();
        assert_eq!((c.mosaic, c.crop_p, c.hsv_s), (0.5, 0.0, 0.7));
        assert!(
            serde_json::from_str::<AugmentConfig>(r#"{"mosiac": 0.5}"#).is_err(),
            "typos are errors"
        );
        let bad = AugmentConfig {
            fliplr: 1.5,
            ..Default::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "augment.fliplr = 1.5: must be a probability in [0, 1]"
        );
        let bad = AugmentConfig {
            degrees: 200.0,
            ..Default::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "augment.degrees = 200: must be in [0, 180]"
        );
        let bad = AugmentConfig {
            crop_min_scale: 0.01,
            ..Default::default()
        };
        assert_eq!(
            bad.validate().unwrap_err().to_string(),
            "augment.crop_min_scale = 0.01: must be in [0.05, 1]"
        );
        // 1e308 in a config is inf in these f32 fields: said so, not "inf: must be in".
        let big: AugmentConfig = serde_json::from_str(r#"{"hsv_h": 1e308}"#).unwrap();
        assert_eq!(
            big.validate().unwrap_err().to_string(),
            "augment.hsv_h is infinite or beyond the range of an f32 (+-3.4e38), which this \
             field is"
        );
        let big = AugmentConfig {
            mosaic: f32::NEG_INFINITY,
            ..Default::default()
        };
        assert!(
            big.validate()
                .unwrap_err()
                .to_string()
                .contains("augment.mosaic is infinite"),
            "probabilities too"
        );
    }
}
