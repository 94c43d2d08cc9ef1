//! Rigid transforms between RealSense streams.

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
    }
}
