//! A minimal test-only scene: spheres ray-cast into a depth map with noise and holes, a
//! leaf in front of some, and their true visible boxes, so the trial's tests need neither
//! the orchard renderer nor its RGB.

use citrus_core::camera::Intrinsics;
use citrus_data::synth::FruitTruth;
use nalgebra::Vector3;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::Frame;
use citrus_robot::localization::DepthImage;
use citrus_robot::noise::gaussian;

/// A minimal test-only scene: spheres (camera frame, mm) ray-cast into a depth map with
/// Z^2-growing noise and random holes, a leaf plane in front of some of them (hole
/// pixels, as the D435i gives through foliage edges), and visible boxes/fractions.
pub(crate) fn test_scene(
    k: &Intrinsics,
    spheres: &[([f64; 3], f64)],
    occluders: &[[f64; 4]],
    seed: u64,
) -> Frame {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (w, h) = (k.width as usize, k.height as usize);
    let mut depth = vec![0u16; w * h];
    let mut owner = vec![usize::MAX; w * h];
    let mut full = vec![0usize; spheres.len()];
    for v in 0..h {
        for u in 0..w {
            let ray = Vector3::new(
                (u as f64 + 0.5 - k.cx) / k.fx,
                (v as f64 + 0.5 - k.cy) / k.fy,
                1.0,
            );
            let mut best = (f64::INFINITY, usize::MAX);
            for (i, (c, r)) in spheres.iter().enumerate() {
                let c = Vector3::from(*c);
                let b = -2.0 * ray.dot(&c);
                let disc = b * b - 4.0 * ray.norm_squared() * (c.norm_squared() - r * r);
                if disc >= 0.0 {
                    full[i] += 1;
                    let t = (-b - disc.sqrt()) / (2.0 * ray.norm_squared());
                    if t < best.0 {
                        best = (t, i);
                    }
                }
            }
            let occluded = occluders.iter().any(|o| {
                u as f64 >= o[0] && u as f64 <= o[2] && v as f64 >= o[1] && v as f64 <= o[3]
            });
            let idx = v * w + u;
            if occluded {
                depth[idx] = 400; // a leaf 0.4 m away
            } else if best.0.is_finite() {
                owner[idx] = best.1;
                let z = best.0;
                let noise = 0.002 * (z / 1000.0).powi(2) * 1000.0 * gaussian(&mut rng);
                if rng.random::<f64>() > 0.03 {
                    depth[idx] = (z + noise).round().max(0.0) as u16;
                }
            } else if rng.random::<f64>() > 0.2 {
                depth[idx] = 2500;
            }
        }
    }
    let mut truth = Vec::new();
    for (i, (c, r)) in spheres.iter().enumerate() {
        let (mut xa, mut ya, mut xb, mut yb, mut n) =
            (f64::MAX, f64::MAX, f64::MIN, f64::MIN, 0usize);
        for v in 0..h {
            for u in 0..w {
                if owner[v * w + u] == i {
                    n += 1;
                    xa = xa.min(u as f64);
                    ya = ya.min(v as f64);
                    xb = xb.max(u as f64 + 1.0);
                    yb = yb.max(v as f64 + 1.0);
                }
            }
        }
        let visible_fraction = if full[i] > 0 {
            n as f64 / full[i] as f64
        } else {
            0.0
        };
        // Pixel-edge boxes are integers, exact in the truth's f32.
        let bbox = (n > 0).then_some([xa as f32, ya as f32, xb as f32, yb as f32]);
        truth.push(FruitTruth {
            center_mm: *c,
            radius_mm: *r,
            visible_fraction,
            bbox,
            labelled: bbox.is_some(),
        });
    }
    Frame {
        width: k.width,
        height: k.height,
        rgb: Vec::new(),
        depth: DepthImage::new(k.width, k.height, depth).unwrap(),
        truth,
    }
}
