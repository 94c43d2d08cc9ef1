//! The camera's sway along a row sequence ([`super::sequence`]): a walking or driven
//! camera shakes at a few hertz, smoothly, so its shake between two frames shrinks as the
//! frame rate grows, as a real camera's does.

use rand_chacha::ChaCha8Rng;

use super::scene::range;

/// One axis of the camera's sway: three sines of seeded frequency (0.2 Hz to the highest)
/// and phase, with weights summing to one, so it stays within +-1 and is smooth in time.
#[derive(Debug, Clone, Copy)]
pub(super) struct Sway {
    hz: [f64; 3],
    phase: [f64; 3],
    weight: [f64; 3],
}

impl Sway {
    pub(super) fn new(rng: &mut ChaCha8Rng, max_hz: f64) -> Self {
        let hz = std::array::from_fn(|_| range(rng, (0.2, max_hz)) as f64);
        let phase = std::array::from_fn(|_| range(rng, (0.0, std::f64::consts::TAU)) as f64);
        let raw: [f64; 3] = std::array::from_fn(|_| range(rng, (0.2, 1.0)) as f64);
        let sum: f64 = raw.iter().sum();
        Self {
            hz,
            phase,
            weight: raw.map(|w| w / sum),
        }
    }

    /// The sway at `t` seconds, in -1..=1.
    pub(super) fn at(&self, t: f64) -> f32 {
        let mut s = 0.0;
        for k in 0..3 {
            s += self.weight[k] * (std::f64::consts::TAU * self.hz[k] * t + self.phase[k]).sin();
        }
        s as f32
    }
}
