//! What the field loop has already tried, by where each fruit is in the base frame: the
//! camera sees the same fruit in many frames, so without this the loop would go for a
//! picked fruit's empty place again, or try a fruit it cannot grasp at every frame.
//! A candidate within `radius_m` of a remembered fruit is that fruit; a picked one is never
//! targeted again, and one that failed is tried again at most `max_attempts` times in all.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

/// How the loop remembers its attempts.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PickMemoryConfig {
    /// Skip what it remembers (false: attempt every candidate of every frame, and only
    /// count the repeats).
    pub enabled: bool,
    /// Two candidates closer than this (metres, base frame) are one fruit. 0.04: a citrus
    /// fruit's radius, about the localization's error at the paper's 0.6-1 m.
    pub radius_m: f64,
    /// Attempts at one fruit in all, the first included. 2: one retry of a missed grasp.
    pub max_attempts: u32,
}

impl Default for PickMemoryConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            radius_m: 0.04,
            max_attempts: 2,
        }
    }
}

/// What to do with a candidate.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    /// Not remembered, or remembered with attempts left.
    Attempt,
    /// Picked at frame `frame`.
    AlreadyPicked {
        /// The frame of the pick.
        frame: usize,
    },
    /// Tried `attempts` times without a pick: no more.
    GaveUp {
        /// Attempts made.
        attempts: u32,
    },
}

#[derive(Debug, Clone)]
struct Remembered {
    position: Vector3<f64>,
    attempts: u32,
    picked_at: Option<usize>,
}

/// The fruit attempted so far.
#[derive(Debug, Clone, Default)]
pub struct PickMemory {
    cfg: PickMemoryConfig,
    fruit: Vec<Remembered>,
}

impl PickMemory {
    /// An empty memory.
    pub fn new(cfg: PickMemoryConfig) -> Self {
        Self {
            cfg,
            fruit: Vec::new(),
        }
    }

    /// The nearest remembered fruit within `radius_m` of `p`.
    fn nearest(&self, p: &Vector3<f64>) -> Option<usize> {
        self.fruit
            .iter()
            .enumerate()
            .map(|(i, f)| (i, (f.position - p).norm()))
            .filter(|&(_, d)| d <= self.cfg.radius_m)
            .min_by(|a, b| a.1.total_cmp(&b.1))
            .map(|(i, _)| i)
    }

    /// What the remembered attempts say about a candidate at `p` (whether or not the memory
    /// is enabled: [`Self::enabled`] says whether to obey).
    pub fn decide(&self, p: &Vector3<f64>) -> Decision {
        match self.nearest(p).map(|i| &self.fruit[i]) {
            Some(f) if f.picked_at.is_some() => Decision::AlreadyPicked {
                frame: f.picked_at.unwrap_or_default(),
            },
            Some(f) if f.attempts >= self.cfg.max_attempts => Decision::GaveUp {
                attempts: f.attempts,
            },
            _ => Decision::Attempt,
        }
    }

    /// Whether decisions are to be obeyed.
    pub fn enabled(&self) -> bool {
        self.cfg.enabled
    }

    /// Records an attempt at `p` in `frame`, `picked` or not; returns the decision it was
    /// made against (a repeat is anything but a first [`Decision::Attempt`]).
    pub fn record(&mut self, p: &Vector3<f64>, frame: usize, picked: bool) -> Decision {
        let before = self.decide(p);
        let i = match self.nearest(p) {
            Some(i) => i,
            None => {
                self.fruit.push(Remembered {
                    position: *p,
                    attempts: 0,
                    picked_at: None,
                });
                self.fruit.len() - 1
            }
        };
        let f = &mut self.fruit[i];
        f.attempts += 1;
        if picked && f.picked_at.is_none() {
            f.picked_at = Some(frame);
        }
        before
    }

    /// Attempts at the fruit near `p` so far.
    pub fn attempts(&self, p: &Vector3<f64>) -> u32 {
        self.nearest(p).map_or(0, |i| self.fruit[i].attempts)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_picked_fruit_is_never_again_and_a_missed_one_twice_at_most() {
        let mut m = PickMemory::new(PickMemoryConfig::default());
        let a = Vector3::new(0.5, 0.1, 0.3);
        let near_a = a + Vector3::new(0.02, -0.01, 0.01);
        let b = Vector3::new(0.5, 0.3, 0.3);
        assert_eq!(m.decide(&a), Decision::Attempt);
        assert_eq!(m.record(&a, 0, true), Decision::Attempt);
        assert_eq!(m.decide(&near_a), Decision::AlreadyPicked { frame: 0 });
        // b is another fruit: missed once, retried once, then given up.
        assert_eq!(m.decide(&b), Decision::Attempt);
        m.record(&b, 1, false);
        assert_eq!(m.decide(&b), Decision::Attempt);
        assert_eq!(m.attempts(&b), 1);
        m.record(&b, 2, false);
        assert_eq!(m.decide(&b), Decision::GaveUp { attempts: 2 });
        // A repeat is reported as the decision it went against.
        assert_eq!(
            m.record(&near_a, 3, false),
            Decision::AlreadyPicked { frame: 0 }
        );
        assert_eq!(m.attempts(&a), 2);
    }
}
