//! Seeded noise for the simulated parts (arm, claw, detector, hand-eye sessions).

use rand::Rng;
use std::f64::consts::PI;

/// A standard normal sample (Box-Muller; rand_distr is not worth a dependency for this).
pub fn gaussian(rng: &mut impl Rng) -> f64 {
    let u1: f64 = rng.random::<f64>().max(1e-300);
    let u2: f64 = rng.random();
    (-2.0 * u1.ln()).sqrt() * (2.0 * PI * u2).cos()
}
