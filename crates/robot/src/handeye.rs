//! Camera-to-robot calibration: the configured transform (eye-to-hand or eye-in-hand) and
//! AX = XB solvers (Tsai-Lenz 1989, Park-Martin 1994) from pairs of robot and camera poses.
//!
//! Conventions: `T_a_b` maps coordinates in frame b to frame a. Robot poses are the flange
//! in the base frame (T_base_flange); camera poses are the calibration target in the camera
//! frame (T_cam_target, e.g. from a checkerboard PnP). Metres and radians.
//!
//! - Eye-in-hand (camera on the flange, target fixed): X = T_flange_cam, with
//!   A = T_bf_j^-1 T_bf_i and B = T_ct_j T_ct_i^-1.
//! - Eye-to-hand (camera fixed, target on the flange): X = T_base_cam, with
//!   A = T_bf_j T_bf_i^-1 and B = T_ct_j T_ct_i^-1.

use citrus_core::bounds::{self, BoundsError};
use nalgebra::{
    DMatrix, DVector, Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use super::arm::pose_from_xyz_rpy;
use super::noise::gaussian;
use std::f64::consts::{FRAC_PI_2, PI};

/// Where the camera is mounted.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandEyeMode {
    /// Camera fixed in the base frame; the transform is T_base_cam.
    EyeToHand,
    /// Camera on the flange; the transform is T_flange_cam.
    EyeInHand,
}

/// The calibrated camera mount.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HandEye {
    /// Where the camera is.
    pub mode: HandEyeMode,
    /// T_base_cam (eye-to-hand) or T_flange_cam (eye-in-hand), metres.
    pub transform: Isometry3<f64>,
}

impl HandEye {
    /// T_base_cam for the current flange pose T_base_flange (ignored for eye-to-hand).
    pub fn camera_to_base(&self, flange_in_base: &Isometry3<f64>) -> Isometry3<f64> {
        match self.mode {
            HandEyeMode::EyeToHand => self.transform,
            HandEyeMode::EyeInHand => flange_in_base * self.transform,
        }
    }

    /// A camera-frame point in millimetres to the base frame in metres.
    pub fn point_to_base(
        &self,
        p_cam_mm: &Vector3<f64>,
        flange_in_base: &Isometry3<f64>,
    ) -> Vector3<f64> {
        (self.camera_to_base(flange_in_base) * nalgebra::Point3::from(p_cam_mm * 1e-3)).coords
    }
}

/// An AX = XB solver.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HandEyeMethod {
    /// Tsai and Lenz (1989): modified Rodrigues vectors.
    TsaiLenz,
    /// Park and Martin (1994): rotation logarithms, least squares on SO(3).
    ParkMartin,
}

/// Why a calibration failed.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum HandEyeError {
    /// The two pose lists differ in length (robot, camera).
    #[error("robot and camera pose lists differ in length ({0} vs {1})")]
    LengthMismatch(usize, usize),
    /// Fewer than 3 poses.
    #[error("need at least 3 poses (2 motions with non-parallel rotation axes), got {0}")]
    TooFewPoses(usize),
    /// More than [`MAX_POSES`] poses (the solvers use every pair: n (n - 1) / 2 motions).
    #[error("{got} poses is more than the {max} a calibration takes")]
    TooManyPoses {
        /// Poses given.
        got: usize,
        /// [`MAX_POSES`].
        max: usize,
    },
    /// Motions that do not determine the rotation.
    #[error("degenerate motions: rotation axes are (nearly) parallel or rotations too small")]
    Degenerate,
    /// A pose with NaN or infinite entries.
    #[error("non-finite pose")]
    NonFinite,
    /// A synthetic session's setting outside its bounds.
    #[error("synthetic session: {0}")]
    Session(#[from] BoundsError),
}

/// Most poses of one calibration: all pairs of 500 poses are 124,750 motions.
pub const MAX_POSES: usize = 500;

/// Largest noise of a synthetic session: degrees on the rotations, mm on the translations.
pub const MAX_SYNTHETIC_NOISE: (f64, f64) = (90.0, 1000.0);

/// The relative motions (A, B) from absolute poses, over all pairs of poses.
pub fn motion_pairs(
    robot: &[Isometry3<f64>],
    camera: &[Isometry3<f64>],
    mode: HandEyeMode,
) -> Result<Vec<(Isometry3<f64>, Isometry3<f64>)>, HandEyeError> {
    if robot.len() != camera.len() {
        return Err(HandEyeError::LengthMismatch(robot.len(), camera.len()));
    }
    if robot.len() < 3 {
        return Err(HandEyeError::TooFewPoses(robot.len()));
    }
    if robot.len() > MAX_POSES {
        return Err(HandEyeError::TooManyPoses {
            got: robot.len(),
            max: MAX_POSES,
        });
    }
    let finite = |t: &Isometry3<f64>| {
        t.translation
            .vector
            .iter()
            .chain(t.rotation.coords.iter())
            .all(|x| x.is_finite())
    };
    if !robot.iter().chain(camera).all(finite) {
        return Err(HandEyeError::NonFinite);
    }
    // All pairs (i < j), as OpenCV does: large relative rotations condition the system
    // better than consecutive poses alone.
    let n = robot.len();
    Ok((0..n)
        .flat_map(|i| (i + 1..n).map(move |j| (i, j)))
        .map(|(i, j)| {
            let a = match mode {
                HandEyeMode::EyeInHand => robot[j].inverse() * robot[i],
                HandEyeMode::EyeToHand => robot[j] * robot[i].inverse(),
            };
            let b = camera[j] * camera[i].inverse();
            (a, b)
        })
        .collect())
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Least squares via SVD; errors when the system is rank-deficient.
fn lstsq(m: DMatrix<f64>, b: DVector<f64>) -> Result<DVector<f64>, HandEyeError> {
    let svd = m.svd(true, true);
    let smax = svd.singular_values.max();
    let smin = svd.singular_values.min();
    if !(smax > 0.0) || smin < 1e-6 * smax {
        return Err(HandEyeError::Degenerate);
    }
    svd.solve(&b, 1e-12 * smax)
        .map_err(|_| HandEyeError::Degenerate)
}

/// Translation of X from R_X: stack (R_A - I) t_X = R_X t_B - t_A.
fn solve_translation(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    rx: &Rotation3<f64>,
) -> Result<Vector3<f64>, HandEyeError> {
    let n = pairs.len();
    let mut m = DMatrix::zeros(3 * n, 3);
    let mut b = DVector::zeros(3 * n);
    for (k, (a, bb)) in pairs.iter().enumerate() {
        let ra = a.rotation.to_rotation_matrix().into_inner() - Matrix3::identity();
        let rhs = rx * bb.translation.vector - a.translation.vector;
        for r in 0..3 {
            for c in 0..3 {
                m[(3 * k + r, c)] = ra[(r, c)];
            }
            b[3 * k + r] = rhs[r];
        }
    }
    let t = lstsq(m, b)?;
    Ok(Vector3::new(t[0], t[1], t[2]))
}

/// Solves AX = XB for X from motion pairs (A_k, B_k).
pub fn solve_ax_xb(
    pairs: &[(Isometry3<f64>, Isometry3<f64>)],
    method: HandEyeMethod,
) -> Result<Isometry3<f64>, HandEyeError> {
    if pairs.len() < 2 {
        return Err(HandEyeError::TooFewPoses(pairs.len() + 1));
    }
    let rx = match method {
        HandEyeMethod::TsaiLenz => {
            // Modified Rodrigues vectors P = 2 sin(theta/2) axis; with c = tan(phi/2) k for
            // X, P_A = R_X P_B gives skew(P_A + P_B) c = P_B - P_A (Cayley form of R_X).
            let n = pairs.len();
            let mut m = DMatrix::zeros(3 * n, 3);
            let mut b = DVector::zeros(3 * n);
            for (k, (a, bb)) in pairs.iter().enumerate() {
                let pa = modified_rodrigues(&a.rotation);
                let pb = modified_rodrigues(&bb.rotation);
                let s = skew(&(pa + pb));
                let rhs = pb - pa;
                for r in 0..3 {
                    for c in 0..3 {
                        m[(3 * k + r, c)] = s[(r, c)];
                    }
                    b[3 * k + r] = rhs[r];
                }
            }
            let c = lstsq(m, b)?;
            let c = Vector3::new(c[0], c[1], c[2]);
            let nc = c.norm();
            if nc < 1e-15 {
                Rotation3::identity()
            } else {
                Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(c), 2.0 * nc.atan())
            }
        }
        HandEyeMethod::ParkMartin => {
            // alpha_k = log R_A, beta_k = log R_B satisfy alpha = R_X beta; with
            // M = sum beta alpha^T, R_X = (M^T M)^(-1/2) M^T.
            let mut m = Matrix3::zeros();
            for (a, bb) in pairs {
                let al = a.rotation.scaled_axis();
                let be = bb.rotation.scaled_axis();
                m += be * al.transpose();
            }
            let mtm = m.transpose() * m;
            let eig = mtm.symmetric_eigen();
            let emax = eig.eigenvalues.max();
            if !(emax > 0.0) || eig.eigenvalues.min() < 1e-10 * emax {
                return Err(HandEyeError::Degenerate);
            }
            let inv_sqrt = Matrix3::from_diagonal(&eig.eigenvalues.map(|l| 1.0 / l.sqrt()));
            let r = eig.eigenvectors * inv_sqrt * eig.eigenvectors.transpose() * m.transpose();
            if r.determinant() < 0.0 {
                return Err(HandEyeError::Degenerate);
            }
            Rotation3::from_matrix_unchecked(r)
        }
    };
    // Re-orthonormalize against round-off before using it.
    let rx = UnitQuaternion::from_rotation_matrix(&rx);
    let t = solve_translation(pairs, &rx.to_rotation_matrix())?;
    Ok(Isometry3::from_parts(Translation3::from(t), rx))
}

fn modified_rodrigues(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    match q.axis_angle() {
        Some((axis, angle)) => axis.into_inner() * (2.0 * (angle / 2.0).sin()),
        None => Vector3::zeros(),
    }
}

/// Calibrates the camera mount from absolute poses (flange in base, target in camera).
pub fn calibrate(
    robot: &[Isometry3<f64>],
    camera: &[Isometry3<f64>],
    mode: HandEyeMode,
    method: HandEyeMethod,
) -> Result<HandEye, HandEyeError> {
    let pairs = motion_pairs(robot, camera, mode)?;
    Ok(HandEye {
        mode,
        transform: solve_ax_xb(&pairs, method)?,
    })
}

/// (rotation error deg, translation error mm) between an estimate and the truth.
pub fn transform_error(est: &Isometry3<f64>, truth: &Isometry3<f64>) -> (f64, f64) {
    (
        est.rotation.angle_to(&truth.rotation).to_degrees(),
        (est.translation.vector - truth.translation.vector).norm() * 1e3,
    )
}

/// A synthetic calibration session: random flange poses around a working pose, exact
/// camera observations of the target, then Gaussian noise on the observations.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct SyntheticSession {
    /// Which calibration to simulate.
    pub mode: HandEyeMode,
    /// Number of poses, 3..=[`MAX_POSES`].
    pub poses: usize,
    /// Noise on each observed target rotation (per axis, standard deviation), degrees.
    pub rot_noise_deg: f64,
    /// Noise on each observed target translation (per axis, standard deviation), mm.
    pub trans_noise_mm: f64,
    /// Seed of the poses and the noise.
    pub seed: u64,
}

/// Generated poses and the true X.
pub struct SyntheticData {
    /// Flange in base, per pose.
    pub robot: Vec<Isometry3<f64>>,
    /// Target in camera, per pose (noisy).
    pub camera: Vec<Isometry3<f64>>,
    /// The true X.
    pub truth: Isometry3<f64>,
}

fn small_rotation(rng: &mut impl Rng, sigma_rad: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_scaled_axis(
        Vector3::new(gaussian(rng), gaussian(rng), gaussian(rng)) * sigma_rad,
    )
}

impl SyntheticSession {
    /// The pose count in `3..=MAX_POSES` and the noises finite, non-negative and at most
    /// [`MAX_SYNTHETIC_NOISE`] (field names as here).
    pub fn validate(&self) -> Result<(), BoundsError> {
        bounds::in_range("poses", self.poses, 3, MAX_POSES)?;
        bounds::float_in(
            "rot_noise_deg",
            self.rot_noise_deg,
            0.0,
            MAX_SYNTHETIC_NOISE.0,
        )?;
        bounds::float_in(
            "trans_noise_mm",
            self.trans_noise_mm,
            0.0,
            MAX_SYNTHETIC_NOISE.1,
        )?;
        Ok(())
    }

    /// The session's poses (call [`SyntheticSession::validate`] first: the pose count is
    /// what it allocates).
    pub fn generate(&self) -> SyntheticData {
        let mut rng = ChaCha8Rng::seed_from_u64(self.seed);
        let (truth, other) = match self.mode {
            // Camera 0.9 m up looking forward; target 0.1 m out of the flange.
            HandEyeMode::EyeToHand => (
                pose_from_xyz_rpy([-0.15, 0.02, 0.85], [-FRAC_PI_2, 0.0, -FRAC_PI_2]),
                pose_from_xyz_rpy([0.0, 0.0, 0.10], [0.0, 0.0, 0.3]),
            ),
            // Camera on the flange looking along its Z; target on the ground in front.
            HandEyeMode::EyeInHand => (
                pose_from_xyz_rpy([0.05, -0.03, 0.06], [0.02, -0.03, FRAC_PI_2]),
                pose_from_xyz_rpy([0.55, 0.05, 0.0], [0.0, 0.0, 0.2]),
            ),
        };
        let mut robot = Vec::with_capacity(self.poses);
        let mut camera = Vec::with_capacity(self.poses);
        for _ in 0..self.poses {
            // Flange poses spread over +-0.15 m and +-30 deg about a central working pose.
            let centre = match self.mode {
                HandEyeMode::EyeToHand => {
                    pose_from_xyz_rpy([0.45, 0.0, 0.7], [0.0, -FRAC_PI_2, PI])
                }
                HandEyeMode::EyeInHand => pose_from_xyz_rpy([0.5, 0.0, 0.45], [PI, 0.0, 0.0]),
            };
            let dp = Vector3::new(
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.15..0.15),
                rng.random_range(-0.1..0.1),
            );
            let dr = UnitQuaternion::from_scaled_axis(Vector3::new(
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
                rng.random_range(-0.5..0.5),
            ));
            let bf = Isometry3::from_parts(
                Translation3::from(centre.translation.vector + dp),
                dr * centre.rotation,
            );
            let ct = match self.mode {
                // T_cam_target = T_base_cam^-1 T_base_flange T_flange_target.
                HandEyeMode::EyeToHand => truth.inverse() * bf * other,
                // T_cam_target = T_flange_cam^-1 T_base_flange^-1 T_base_target.
                HandEyeMode::EyeInHand => truth.inverse() * bf.inverse() * other,
            };
            let noise_r = small_rotation(&mut rng, self.rot_noise_deg.to_radians());
            let noise_t = Vector3::new(gaussian(&mut rng), gaussian(&mut rng), gaussian(&mut rng))
                * self.trans_noise_mm
                * 1e-3;
            let ct = Isometry3::from_parts(
                Translation3::from(ct.translation.vector + noise_t),
                noise_r * ct.rotation,
            );
            robot.push(bf);
            camera.push(ct);
        }
        SyntheticData {
            robot,
            camera,
            truth,
        }
    }
}

/// Result of one synthetic calibration with one method.
#[derive(Debug, Clone, Copy, Serialize)]
pub struct SyntheticResult {
    /// The solver.
    pub method: HandEyeMethod,
    /// Rotation error of its estimate, degrees.
    pub rotation_error_deg: f64,
    /// Translation error of its estimate, mm.
    pub translation_error_mm: f64,
}

/// Runs both solvers on a synthetic session.
pub fn evaluate_synthetic(
    session: &SyntheticSession,
) -> Result<Vec<SyntheticResult>, HandEyeError> {
    session.validate()?;
    let data = session.generate();
    [HandEyeMethod::TsaiLenz, HandEyeMethod::ParkMartin]
        .into_iter()
        .map(|method| {
            let est = calibrate(&data.robot, &data.camera, session.mode, method)?;
            let (r, t) = transform_error(&est.transform, &data.truth);
            Ok(SyntheticResult {
                method,
                rotation_error_deg: r,
                translation_error_mm: t,
            })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn session(mode: HandEyeMode, rot: f64, trans: f64, seed: u64) -> SyntheticSession {
        SyntheticSession {
            mode,
            poses: 20,
            rot_noise_deg: rot,
            trans_noise_mm: trans,
            seed,
        }
    }

    #[test]
    fn noiseless_calibration_is_exact_for_both_modes_and_methods() {
        for mode in [HandEyeMode::EyeToHand, HandEyeMode::EyeInHand] {
            for r in evaluate_synthetic(&session(mode, 0.0, 0.0, 1)).unwrap() {
                assert!(
                    r.rotation_error_deg < 1e-8 && r.translation_error_mm < 1e-6,
                    "{mode:?} {r:?}"
                );
            }
        }
    }

    #[test]
    fn noisy_calibration_errors_are_small_and_grow_with_noise() {
        // Averaged over seeds: 0.1 deg / 1 mm observation noise vs 0.5 deg / 5 mm.
        for mode in [HandEyeMode::EyeToHand, HandEyeMode::EyeInHand] {
            let mut low = [(0.0, 0.0); 2];
            let mut high = [(0.0, 0.0); 2];
            let seeds = 20;
            for seed in 0..seeds {
                for (acc, (rn, tn)) in [(&mut low, (0.1, 1.0)), (&mut high, (0.5, 5.0))] {
                    for (k, r) in evaluate_synthetic(&session(mode, rn, tn, seed))
                        .unwrap()
                        .iter()
                        .enumerate()
                    {
                        acc[k].0 += r.rotation_error_deg / seeds as f64;
                        acc[k].1 += r.translation_error_mm / seeds as f64;
                    }
                }
            }
            eprintln!("{mode:?} [tsai, park] low noise {low:?} high noise {high:?}");
            for k in 0..2 {
                assert!(low[k].0 < 0.15 && low[k].1 < 5.0, "{mode:?} {low:?}");
                assert!(high[k].0 < 0.6 && high[k].1 < 20.0, "{mode:?} {high:?}");
                assert!(high[k].0 > low[k].0 && high[k].1 > low[k].1);
            }
        }
    }

    #[test]
    fn camera_to_base_composes_for_eye_in_hand() {
        let x = pose_from_xyz_rpy([0.05, 0.0, 0.1], [0.0, 0.0, 0.5]);
        let flange = pose_from_xyz_rpy([0.4, 0.1, 0.6], [0.1, 1.2, -0.3]);
        let he = HandEye {
            mode: HandEyeMode::EyeInHand,
            transform: x,
        };
        let p = he.point_to_base(&Vector3::new(0.0, 0.0, 0.0), &flange);
        assert!((p - (flange * x).translation.vector).norm() < 1e-12);
        let he = HandEye {
            mode: HandEyeMode::EyeToHand,
            transform: x,
        };
        // 1000 mm along camera Z = 1 m along the camera's Z axis in the base.
        let p = he.point_to_base(&Vector3::new(0.0, 0.0, 1000.0), &flange);
        assert!((p - (x.translation.vector + x.rotation * Vector3::z())).norm() < 1e-12);
    }

    #[test]
    fn degenerate_inputs_are_errors() {
        let d = session(HandEyeMode::EyeToHand, 0.0, 0.0, 3).generate();
        assert_eq!(
            calibrate(
                &d.robot[..2],
                &d.camera[..2],
                HandEyeMode::EyeToHand,
                HandEyeMethod::TsaiLenz
            )
            .unwrap_err(),
            HandEyeError::TooFewPoses(2)
        );
        assert!(matches!(
            calibrate(
                &d.robot,
                &d.camera[..5],
                HandEyeMode::EyeToHand,
                HandEyeMethod::ParkMartin
            ),
            Err(HandEyeError::LengthMismatch(20, 5))
        ));
        // Pure translations: the rotation is unobservable.
        let robot: Vec<_> = (0..5)
            .map(|i| pose_from_xyz_rpy([0.1 * i as f64, 0.0, 0.5], [0.0; 3]))
            .collect();
        let camera: Vec<_> = (0..5)
            .map(|i| pose_from_xyz_rpy([0.0, 0.1 * i as f64, 0.5], [0.0; 3]))
            .collect();
        for m in [HandEyeMethod::TsaiLenz, HandEyeMethod::ParkMartin] {
            assert_eq!(
                calibrate(&robot, &camera, HandEyeMode::EyeToHand, m).unwrap_err(),
                HandEyeError::Degenerate
            );
        }
    }
}
