//! Rigid transforms between RealSense streams, and the check that one read from a recording
//! is one: a rotation (orthonormal, not mirrored) and a translation of camera scale.

/// Largest `|R^T R - I|` (largest entry) accepted: librealsense writes six decimals, which is
/// far tighter; a scaled, sheared or zeroed matrix is far looser.
pub const ORTHONORMAL_TOLERANCE: f64 = 1e-3;

/// Longest translation accepted between two streams of one camera, m (they are centimetres
/// apart; 10 m is room for a rig, not for a unit slip).
pub const MAX_TRANSLATION_M: f64 = 10.0;

/// Why extrinsics are not a rigid transform between two streams of one camera.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ExtrinsicsError {
    /// A rotation or translation entry that is NaN or infinite.
    #[error("{what} has a non-finite entry")]
    NotFinite {
        /// "rotation" or "translation".
        what: &'static str,
    },
    /// `R^T R` is not the identity: scaled, sheared or all zero.
    #[error("rotation is not orthonormal (|R^T R - I| = {})", short(*deviation))]
    NotOrthonormal {
        /// The largest entry of `|R^T R - I|`.
        deviation: f64,
    },
    /// An orthonormal matrix with determinant -1: a reflection, not a rotation.
    #[error("rotation is mirrored (det = {})", short(*det))]
    Mirrored {
        /// The determinant.
        det: f64,
    },
    /// A translation longer than [`MAX_TRANSLATION_M`].
    #[error("translation {} m is over {MAX_TRANSLATION_M} m", short(*norm))]
    TooFar {
        /// Its length, m.
        norm: f64,
    },
}

/// A number for a message: four decimals at most, exponent form when huge or tiny.
fn short(x: f64) -> String {
    if x != 0.0 && !(1e-4..1e6).contains(&x.abs()) {
        return format!("{x:e}");
    }
    let s = format!("{x:.4}");
    let s = s.trim_end_matches('0').trim_end_matches('.');
    if s == "-0" { "0".into() } else { s.into() }
}

/// A rigid transform in librealsense's convention: `p' = R p + t`, `R` column-major,
/// `t` in metres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Extrinsics {
    /// Rotation, column-major 3x3.
    pub rotation: [f64; 9],
    /// Translation, m.
    pub translation_m: [f64; 3],
}

impl Extrinsics {
    /// No motion.
    pub const IDENTITY: Extrinsics = Extrinsics {
        rotation: [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        translation_m: [0.0; 3],
    };

    fn r(&self, row: usize, col: usize) -> f64 {
        self.rotation[col * 3 + row]
    }

    /// Ok if this is a rigid transform between two streams of one camera: a finite rotation
    /// with `R^T R = I` (within [`ORTHONORMAL_TOLERANCE`]) and determinant +1, and a finite
    /// translation of at most [`MAX_TRANSLATION_M`].
    pub fn validate(&self) -> Result<(), ExtrinsicsError> {
        if !self.rotation.iter().all(|x| x.is_finite()) {
            return Err(ExtrinsicsError::NotFinite { what: "rotation" });
        }
        if !self.translation_m.iter().all(|x| x.is_finite()) {
            return Err(ExtrinsicsError::NotFinite {
                what: "translation",
            });
        }
        let mut deviation = 0.0f64;
        for i in 0..3 {
            for j in 0..3 {
                let rtr: f64 = (0..3).map(|k| self.r(k, i) * self.r(k, j)).sum();
                let id = if i == j { 1.0 } else { 0.0 };
                deviation = deviation.max((rtr - id).abs());
            }
        }
        // Also catches an overflow to infinity in R^T R (entries near 1e308).
        if !(deviation <= ORTHONORMAL_TOLERANCE) {
            return Err(ExtrinsicsError::NotOrthonormal { deviation });
        }
        let r = |i, j| self.r(i, j);
        let det = r(0, 0) * (r(1, 1) * r(2, 2) - r(1, 2) * r(2, 1))
            - r(0, 1) * (r(1, 0) * r(2, 2) - r(1, 2) * r(2, 0))
            + r(0, 2) * (r(1, 0) * r(2, 1) - r(1, 1) * r(2, 0));
        // Orthonormal: det is +-1, so the sign decides.
        if det < 0.0 {
            return Err(ExtrinsicsError::Mirrored { det });
        }
        // Scaled by the largest entry first: |(1e308, 0, 0)| must not overflow to infinity.
        let t = self.translation_m;
        let big = t.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        let norm = if big > 0.0 {
            big * t.iter().map(|x| (x / big).powi(2)).sum::<f64>().sqrt()
        } else {
            0.0
        };
        if norm > MAX_TRANSLATION_M {
            return Err(ExtrinsicsError::TooFar { norm });
        }
        Ok(())
    }

    /// Moves a point given in millimetres.
    pub fn apply_mm(&self, p: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|i| {
            (0..3).map(|j| self.r(i, j) * p[j]).sum::<f64>() + self.translation_m[i] * 1000.0
        })
    }

    /// The inverse transform (`R^T`, `-R^T t`).
    pub fn inverse(&self) -> Extrinsics {
        let mut rotation = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                rotation[j * 3 + i] = self.r(j, i);
            }
        }
        let inv = Extrinsics {
            rotation,
            translation_m: [0.0; 3],
        };
        // No translation in `inv` yet: this is R^T t (units unchanged).
        let t = inv.apply_mm(self.translation_m);
        Extrinsics {
            rotation,
            translation_m: t.map(|x| -x),
        }
    }

    /// `self` after `first`: `p -> self(first(p))`.
    pub fn after(&self, first: &Extrinsics) -> Extrinsics {
        let mut rotation = [0.0; 9];
        for i in 0..3 {
            for j in 0..3 {
                rotation[j * 3 + i] = (0..3).map(|k| self.r(i, k) * first.r(k, j)).sum();
            }
        }
        let t = std::array::from_fn(|i| {
            (0..3)
                .map(|k| self.r(i, k) * first.translation_m[k])
                .sum::<f64>()
                + self.translation_m[i]
        });
        Extrinsics {
            rotation,
            translation_m: t,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn extrinsics_compose_and_invert() {
        // 90 degrees about z (column-major: first column is the image of x = (0, 1, 0)).
        let e = Extrinsics {
            rotation: [0.0, 1.0, 0.0, -1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
            translation_m: [0.01, 0.02, -0.03],
        };
        let p = e.apply_mm([1.0, 0.0, 0.0]);
        assert!((p[0] - 10.0).abs() < 1e-12 && (p[1] - 21.0).abs() < 1e-12);
        let back = e.inverse().apply_mm(e.apply_mm([5.0, -7.0, 300.0]));
        for (a, b) in back.iter().zip([5.0, -7.0, 300.0]) {
            assert!((a - b).abs() < 1e-9);
        }
        let id = e.after(&e.inverse());
        for (a, b) in id.rotation.iter().zip(Extrinsics::IDENTITY.rotation) {
            assert!((a - b).abs() < 1e-12);
        }
        assert!(id.translation_m.iter().all(|t| t.abs() < 1e-12));
        e.validate().unwrap();
        id.validate().unwrap();
    }

    fn bad(rotation: [f64; 9], translation_m: [f64; 3]) -> String {
        Extrinsics {
            rotation,
            translation_m,
        }
        .validate()
        .unwrap_err()
        .to_string()
    }

    const I: [f64; 9] = Extrinsics::IDENTITY.rotation;

    #[test]
    fn scaled_rotations_are_not_orthonormal() {
        let r1000 = I.map(|x| x * 1000.0);
        assert_eq!(
            bad(r1000, [0.0; 3]),
            "rotation is not orthonormal (|R^T R - I| = 999999)"
        );
        // A few per cent off, and a shear, are refused too; six decimals pass.
        assert_eq!(
            bad(I.map(|x| x * 1.01), [0.0; 3]),
            "rotation is not orthonormal (|R^T R - I| = 0.0201)"
        );
        let mut shear = I;
        shear[3] = 0.1;
        assert!(bad(shear, [0.0; 3]).starts_with("rotation is not orthonormal"));
        let six = [1.0, 0.000001, 0.0, -0.000001, 1.0, 0.0, 0.0, 0.0, 1.0];
        Extrinsics {
            rotation: six,
            translation_m: [0.015, 0.0, 0.0],
        }
        .validate()
        .unwrap();
        // Entries whose products overflow.
        assert_eq!(
            bad(I.map(|x| x * 1e300), [0.0; 3]),
            "rotation is not orthonormal (|R^T R - I| = inf)"
        );
    }

    #[test]
    fn an_all_zero_rotation_is_not_orthonormal() {
        assert_eq!(
            bad([0.0; 9], [0.0; 3]),
            "rotation is not orthonormal (|R^T R - I| = 1)"
        );
    }

    #[test]
    fn a_mirrored_rotation_is_refused() {
        let mut m = I;
        m[8] = -1.0;
        assert_eq!(bad(m, [0.0; 3]), "rotation is mirrored (det = -1)");
        // A rotation by 180 degrees about z has det +1: accepted.
        let half_turn = [-1.0, 0.0, 0.0, 0.0, -1.0, 0.0, 0.0, 0.0, 1.0];
        Extrinsics {
            rotation: half_turn,
            translation_m: [0.0; 3],
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn far_and_non_finite_translations_are_refused() {
        assert_eq!(
            bad(I, [1e308, 0.0, 0.0]),
            "translation 1e308 m is over 10 m"
        );
        assert_eq!(
            bad(I, [6.0, 8.0, 0.1]),
            "translation 10.0005 m is over 10 m"
        );
        // Millimetres written as metres: 15 mm as 15.
        assert_eq!(bad(I, [-15.0, 0.0, 0.0]), "translation 15 m is over 10 m");
        assert_eq!(
            bad(I, [f64::NAN, 0.0, 0.0]),
            "translation has a non-finite entry"
        );
        let mut r = I;
        r[0] = f64::INFINITY;
        assert_eq!(bad(r, [0.0; 3]), "rotation has a non-finite entry");
        Extrinsics {
            rotation: I,
            translation_m: [6.0, 8.0, 0.0],
        }
        .validate()
        .unwrap();
    }
}
