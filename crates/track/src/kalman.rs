//! ByteTrack's Kalman filter on boxes: state `[cx, cy, a, h, vx, vy, va, vh]` (centre, aspect
//! ratio w/h, height and their velocities), constant velocity, the box `[cx, cy, a, h]`
//! observed directly.
//!
//! Its noise is not fixed but proportional to the box height (`std_weight_position` 1/20 and
//! `std_weight_velocity` 1/160 of `h`, the aspect ratio with small absolute deviations): a
//! fruit 200 px tall jitters more in pixels than one 20 px tall, and one weight serves both.
//! The numbers are ByteTrack's (and ultralytics' `KalmanFilterXYAH`), so a tracker tuned
//! there behaves the same here.

use citrus_core::geometry;

/// A track's Gaussian state: mean and covariance.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanState {
    /// `[cx, cy, a, h, vx, vy, va, vh]`.
    pub mean: [f64; 8],
    /// 8 x 8 covariance, row-major.
    pub cov: [[f64; 8]; 8],
}

impl KalmanState {
    /// The mean box as xyxy.
    pub fn xyxy(&self) -> [f64; 4] {
        xyah_to_xyxy(&[self.mean[0], self.mean[1], self.mean[2], self.mean[3]])
    }
}

/// `[x1, y1, x2, y2]` -> `[cx, cy, w/h, h]`.
pub fn xyxy_to_xyah(b: &[f64; 4]) -> [f64; 4] {
    let [cx, cy, w, h] = geometry::xyxy_to_xywh(b);
    [cx, cy, w / h, h]
}

/// `[cx, cy, w/h, h]` -> `[x1, y1, x2, y2]`.
pub fn xyah_to_xyxy(m: &[f64; 4]) -> [f64; 4] {
    geometry::xywh_to_xyxy(&[m[0], m[1], m[2] * m[3], m[3]])
}

/// The filter's noise weights (ByteTrack's by default).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct KalmanXyah {
    /// Position noise per unit of box height: 1/20.
    pub std_weight_position: f64,
    /// Velocity noise per unit of box height: 1/160.
    pub std_weight_velocity: f64,
}

impl Default for KalmanXyah {
    fn default() -> Self {
        Self {
            std_weight_position: 1.0 / 20.0,
            std_weight_velocity: 1.0 / 160.0,
        }
    }
}

fn diag8(std: [f64; 8]) -> [[f64; 8]; 8] {
    let mut m = [[0.0; 8]; 8];
    for i in 0..8 {
        m[i][i] = std[i] * std[i];
    }
    m
}

impl KalmanXyah {
    /// A new track's state from its first box `[cx, cy, a, h]`: zero velocity, the
    /// uncertainty of a box seen once (twice the position noise, ten times the velocity's).
    pub fn initiate(&self, m: [f64; 4]) -> KalmanState {
        let (p, v, h) = (self.std_weight_position, self.std_weight_velocity, m[3]);
        let cov = diag8([
            2.0 * p * h,
            2.0 * p * h,
            1e-2,
            2.0 * p * h,
            10.0 * v * h,
            10.0 * v * h,
            1e-5,
            10.0 * v * h,
        ]);
        KalmanState {
            mean: [m[0], m[1], m[2], m[3], 0.0, 0.0, 0.0, 0.0],
            cov,
        }
    }

    /// One frame ahead: `x += v`, `P = F P F^T + Q` with `Q` scaled by the current height.
    pub fn predict(&self, s: &mut KalmanState) {
        let (p, v, h) = (
            self.std_weight_position,
            self.std_weight_velocity,
            s.mean[3],
        );
        let q = [p * h, p * h, 1e-2, p * h, v * h, v * h, 1e-5, v * h];
        for i in 0..4 {
            s.mean[i] += s.mean[i + 4];
        }
        // F = [[I, I], [0, I]]: (F P) adds row i+4 to row i, (. F^T) column j+4 to column j.
        let mut a = s.cov;
        for i in 0..4 {
            for j in 0..8 {
                a[i][j] += s.cov[i + 4][j];
            }
        }
        let mut b = a;
        for row in &mut b {
            for j in 0..4 {
                row[j] += row[j + 4];
            }
        }
        for i in 0..8 {
            b[i][i] += q[i] * q[i];
        }
        s.cov = b;
    }

    /// The predicted measurement `[cx, cy, a, h]` and its covariance `H P H^T + R`.
    pub fn project(&self, s: &KalmanState) -> ([f64; 4], [[f64; 4]; 4]) {
        let (p, h) = (self.std_weight_position, s.mean[3]);
        let r = [p * h, p * h, 1e-1, p * h];
        let mut cov = [[0.0; 4]; 4];
        for i in 0..4 {
            for j in 0..4 {
                cov[i][j] = s.cov[i][j];
            }
            cov[i][i] += r[i] * r[i];
        }
        ([s.mean[0], s.mean[1], s.mean[2], s.mean[3]], cov)
    }

    /// The correction by a measured box `[cx, cy, a, h]`. Returns false (state unchanged)
    /// when the innovation covariance is not positive definite, which only a non-finite
    /// state can cause.
    pub fn update(&self, s: &mut KalmanState, m: [f64; 4]) -> bool {
        let (pm, sc) = self.project(s);
        let Some(l) = cholesky4(&sc) else {
            return false;
        };
        // K^T = S^-1 (H P): the first four rows of P, solved column by column.
        let mut kt = [[0.0; 8]; 4];
        for j in 0..8 {
            let col = chol_solve4(&l, [s.cov[0][j], s.cov[1][j], s.cov[2][j], s.cov[3][j]]);
            for i in 0..4 {
                kt[i][j] = col[i];
            }
        }
        let innov = [m[0] - pm[0], m[1] - pm[1], m[2] - pm[2], m[3] - pm[3]];
        for j in 0..8 {
            s.mean[j] += (0..4).map(|i| innov[i] * kt[i][j]).sum::<f64>();
        }
        // P -= K S K^T.
        let mut skt = [[0.0; 8]; 4];
        for i in 0..4 {
            for j in 0..8 {
                skt[i][j] = (0..4).map(|k| sc[i][k] * kt[k][j]).sum();
            }
        }
        for i in 0..8 {
            for j in 0..8 {
                s.cov[i][j] -= (0..4).map(|k| kt[k][i] * skt[k][j]).sum::<f64>();
            }
        }
        true
    }
}

/// Lower Cholesky factor of a 4 x 4 symmetric matrix; `None` unless positive definite.
fn cholesky4(a: &[[f64; 4]; 4]) -> Option<[[f64; 4]; 4]> {
    let mut l = [[0.0; 4]; 4];
    for i in 0..4 {
        for j in 0..=i {
            let s: f64 = a[i][j] - (0..j).map(|k| l[i][k] * l[j][k]).sum::<f64>();
            if i == j {
                if !(s > 0.0) {
                    return None;
                }
                l[i][i] = s.sqrt();
            } else {
                l[i][j] = s / l[j][j];
            }
        }
    }
    Some(l)
}

/// `x` with `L L^T x = b`.
fn chol_solve4(l: &[[f64; 4]; 4], b: [f64; 4]) -> [f64; 4] {
    let mut y = [0.0; 4];
    for i in 0..4 {
        y[i] = (b[i] - (0..i).map(|k| l[i][k] * y[k]).sum::<f64>()) / l[i][i];
    }
    let mut x = [0.0; 4];
    for i in (0..4).rev() {
        x[i] = (y[i] - (i + 1..4).map(|k| l[k][i] * x[k]).sum::<f64>()) / l[i][i];
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * (1.0 + b.abs())
    }

    /// A box measured at the same place twice in a row after one prediction, against the
    /// same equations in numpy/scipy (`np.diag`, `multi_dot`, `scipy.linalg.cho_solve`) run
    /// once by hand: initiate([100, 50, 0.8, 40]), predict, update([104, 51, 0.82, 41]),
    /// predict.
    #[test]
    fn matches_numpy_reference_sequence() {
        let kf = KalmanXyah::default();
        let mut s = kf.initiate([100.0, 50.0, 0.8, 40.0]);
        assert!(close(s.cov[0][0], 16.0, 1e-15));
        assert!(close(s.cov[4][4], 6.25, 1e-15));
        assert!(close(s.cov[6][6], 1e-10, 1e-15));
        kf.predict(&mut s);
        assert!(kf.update(&mut s, [104.0, 51.0, 0.82, 41.0]));
        kf.predict(&mut s);
        let want_mean = [
            104.297_520_661_157_02,
            51.074_380_165_289_256,
            0.800_392_157_251_057_3,
            41.074_380_165_289_256,
            0.826_446_280_991_735_7,
            0.206_611_570_247_933_92,
            1.960_784_294_502_105_2e-10,
            0.206_611_570_247_933_92,
        ];
        for i in 0..8 {
            assert!(
                close(s.mean[i], want_mean[i], 1e-12),
                "mean[{i}] = {}",
                s.mean[i]
            );
        }
        let want_diag = [
            14.320_580_902_943_787,
            14.320_580_902_943_787,
            2.960_789_235_678_547e-4,
            14.320_580_902_943_787,
            5.086_418_877_744_86,
            5.086_418_877_744_86,
            2.999_999_990_196_079e-10,
            5.086_418_877_744_86,
        ];
        for i in 0..8 {
            assert!(
                close(s.cov[i][i], want_diag[i], 1e-12),
                "cov[{i}][{i}] = {}",
                s.cov[i][i]
            );
        }
        assert!(
            close(s.cov[0][4], 5.847_623_966_942_147, 1e-12),
            "{}",
            s.cov[0][4]
        );
    }

    #[test]
    fn constant_velocity_and_symmetry() {
        let kf = KalmanXyah::default();
        let mut s = kf.initiate([10.0, 10.0, 1.0, 20.0]);
        s.mean[4] = 2.0;
        kf.predict(&mut s);
        assert_eq!(s.mean[0], 12.0);
        // A measurement equal to the prediction leaves the mean and shrinks the variance.
        let before = s;
        assert!(kf.update(&mut s, [12.0, 10.0, 1.0, 20.0]));
        for i in 0..8 {
            assert!((s.mean[i] - before.mean[i]).abs() < 1e-12);
            assert!(s.cov[i][i] <= before.cov[i][i] + 1e-12);
            for j in 0..8 {
                assert!((s.cov[i][j] - s.cov[j][i]).abs() < 1e-9);
            }
        }
        let b = s.xyxy();
        assert!(
            (b[0] - 2.0).abs() < 1e-9 && (b[3] - 20.0).abs() < 1e-9,
            "{b:?}"
        );
        let m = xyxy_to_xyah(&[0.0, 0.0, 10.0, 20.0]);
        assert_eq!(m, [5.0, 10.0, 0.5, 20.0]);
        assert_eq!(xyah_to_xyxy(&m), [0.0, 0.0, 10.0, 20.0]);
    }

    #[test]
    fn non_finite_state_is_refused() {
        let kf = KalmanXyah::default();
        let mut s = kf.initiate([10.0, 10.0, 1.0, f64::NAN]);
        let before = s;
        assert!(!kf.update(&mut s, [1.0, 1.0, 1.0, 1.0]));
        assert_eq!(s.mean[0], before.mean[0]);
    }
}
