//! Picking order of the localized fruits. Unreachable fruits (no grasp joints) are skipped
//! and reported. Strategies: nearest to the arm base first, lowest first (picking bottom-up
//! so that falling leaves and shaken branches do not disturb fruit still to pick), and a short
//! tour: nearest neighbour in joint-space travel time from the current joints, improved by
//! 2-opt. The tour is an open path over the grasp configurations; it is what matters when
//! fruit is dropped into a catching tube or bin next to the claw, and it is the visiting
//! order when the arm returns to a basket between picks.
//!
//! The tour's cost is bounded for any input: 2-opt stops after [`MAX_TWO_OPT_PAIRS`] tries,
//! and over [`MAX_TOUR_FRUITS`] reachable fruit (the nearest-neighbour start is quadratic)
//! the order is nearest-first.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::joints::{JointLimits, Joints};
use super::trajectory::travel_time;

/// Most (i, k) pairs 2-opt tries, over all its passes (four travel times each, well under
/// a second): a frame's few dozen fruit converge in a few thousand, and no input (a truth
/// file of 100 000 fruit once ran for hours) runs past it.
pub const MAX_TWO_OPT_PAIRS: u64 = 2_000_000;

/// Most reachable fruit ordered as a short tour; more are ordered nearest-first (the tour's
/// nearest-neighbour start is quadratic: 2000 fruit are 4 million travel times).
pub const MAX_TOUR_FRUITS: usize = 2000;

/// How the localized fruit are ordered (`order` in the robot config).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum OrderStrategy {
    /// Closest to the arm base first.
    NearestFirst,
    /// Bottom-up.
    LowestFirst,
    /// Nearest neighbour in joint travel time, improved by 2-opt.
    #[default]
    ShortTour,
}

/// A fruit to order.
#[derive(Debug, Clone, PartialEq)]
pub struct Candidate {
    /// Caller's identifier.
    pub id: usize,
    /// Estimated centre in the base frame, m.
    pub position: Vector3<f64>,
    /// Grasp configuration, `None` if unreachable.
    pub grasp_joints: Option<Joints>,
}

/// The order to pick in.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PickOrder {
    /// Ids in picking order.
    pub sequence: Vec<usize>,
    /// Ids of unreachable fruits, skipped.
    pub unreachable: Vec<usize>,
    /// Joint-space travel time of the open path current -> first -> ... -> last, s.
    pub travel_time_s: f64,
}

fn path_cost(start: &Joints, seq: &[usize], q: &[Joints], lim: &JointLimits) -> f64 {
    let mut cost = 0.0;
    let mut prev = start;
    for &i in seq {
        cost += travel_time(prev, &q[i], lim);
        prev = &q[i];
    }
    cost
}

/// Orders the reachable candidates.
pub fn order(
    candidates: &[Candidate],
    current: &Joints,
    strategy: OrderStrategy,
    limits: &JointLimits,
) -> PickOrder {
    let unreachable: Vec<usize> = candidates
        .iter()
        .filter(|c| c.grasp_joints.is_none())
        .map(|c| c.id)
        .collect();
    let (reach, q): (Vec<&Candidate>, Vec<Joints>) = candidates
        .iter()
        .filter_map(|c| c.grasp_joints.map(|q| (c, q)))
        .unzip();
    let mut idx: Vec<usize> = (0..reach.len()).collect();
    let strategy = match strategy {
        OrderStrategy::ShortTour if reach.len() > MAX_TOUR_FRUITS => OrderStrategy::NearestFirst,
        s => s,
    };
    match strategy {
        OrderStrategy::NearestFirst => {
            idx.sort_by(|&a, &b| {
                reach[a]
                    .position
                    .norm()
                    .total_cmp(&reach[b].position.norm())
            });
        }
        OrderStrategy::LowestFirst => {
            idx.sort_by(|&a, &b| reach[a].position.z.total_cmp(&reach[b].position.z));
        }
        OrderStrategy::ShortTour => {
            idx = nearest_neighbour(current, &q, limits);
            two_opt(current, &mut idx, &q, limits, MAX_TWO_OPT_PAIRS);
        }
    }
    let travel_time_s = path_cost(current, &idx, &q, limits);
    PickOrder {
        sequence: idx.iter().map(|&i| reach[i].id).collect(),
        unreachable,
        travel_time_s,
    }
}

fn nearest_neighbour(start: &Joints, q: &[Joints], lim: &JointLimits) -> Vec<usize> {
    let mut left: Vec<usize> = (0..q.len()).collect();
    let mut seq = Vec::with_capacity(q.len());
    let mut at = *start;
    while !left.is_empty() {
        let Some((k, _)) = left
            .iter()
            .enumerate()
            .map(|(k, &i)| (k, travel_time(&at, &q[i], lim)))
            .min_by(|a, b| a.1.total_cmp(&b.1))
        else {
            break; // `left` is not empty here
        };
        let i = left.swap_remove(k);
        at = q[i];
        seq.push(i);
    }
    seq
}

/// 2-opt on an open path with a fixed start: reverse seq[i..=k] while that shortens it, at
/// most `budget` (i, k) pairs tried in all; returns the pairs tried.
fn two_opt(start: &Joints, seq: &mut [usize], q: &[Joints], lim: &JointLimits, budget: u64) -> u64 {
    let n = seq.len();
    let node = |s: &[usize], i: isize| if i < 0 { *start } else { q[s[i as usize]] };
    let mut tried = 0u64;
    let mut improved = true;
    while improved {
        improved = false;
        for i in 0..n {
            for k in i + 1..n {
                if tried >= budget {
                    return tried;
                }
                tried += 1;
                // Edges (i-1, i) and (k, k+1) become (i-1, k) and (i, k+1).
                let a = node(seq, i as isize - 1);
                let b = node(seq, i as isize);
                let c = node(seq, k as isize);
                let before = travel_time(&a, &b, lim)
                    + if k + 1 < n {
                        travel_time(&c, &q[seq[k + 1]], lim)
                    } else {
                        0.0
                    };
                let after = travel_time(&a, &c, lim)
                    + if k + 1 < n {
                        travel_time(&b, &q[seq[k + 1]], lim)
                    } else {
                        0.0
                    };
                if after < before - 1e-12 {
                    seq[i..=k].reverse();
                    improved = true;
                }
            }
        }
    }
    tried
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    const L: JointLimits = JointLimits::AUBO_I5;

    fn cand(id: usize, p: [f64; 3], q: Option<Joints>) -> Candidate {
        Candidate {
            id,
            position: Vector3::from(p),
            grasp_joints: q,
        }
    }

    #[test]
    fn nearest_and_lowest_orders() {
        let c = vec![
            cand(0, [0.8, 0.0, 0.3], Some([0.1; 6])),
            cand(1, [0.4, 0.1, 0.9], Some([0.2; 6])),
            cand(2, [0.6, 0.0, 0.1], None),
            cand(3, [0.5, -0.1, 0.5], Some([0.3; 6])),
        ];
        let o = order(&c, &[0.0; 6], OrderStrategy::NearestFirst, &L);
        // |p|: 0 -> 0.854, 1 -> 0.990, 3 -> 0.714.
        assert_eq!(o.sequence, vec![3, 0, 1]);
        assert_eq!(o.unreachable, vec![2]);
        let o = order(&c, &[0.0; 6], OrderStrategy::LowestFirst, &L);
        assert_eq!(o.sequence, vec![0, 3, 1]);
        let o = order(&c, &[0.0; 6], OrderStrategy::ShortTour, &L);
        assert_eq!(o.sequence, vec![0, 1, 3]);
    }

    fn brute_force(start: &Joints, q: &[Joints]) -> f64 {
        fn rec(
            start: &Joints,
            q: &[Joints],
            used: &mut Vec<bool>,
            seq: &mut Vec<usize>,
            best: &mut f64,
        ) {
            if seq.len() == q.len() {
                *best = best.min(path_cost(start, seq, q, &L));
                return;
            }
            for i in 0..q.len() {
                if !used[i] {
                    used[i] = true;
                    seq.push(i);
                    rec(start, q, used, seq, best);
                    seq.pop();
                    used[i] = false;
                }
            }
        }
        let mut best = f64::INFINITY;
        rec(
            start,
            q,
            &mut vec![false; q.len()],
            &mut Vec::new(),
            &mut best,
        );
        best
    }

    #[test]
    fn tour_beats_greedy_orders_and_is_near_optimal() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut ratio_sum = 0.0;
        for _ in 0..30 {
            let n = 7;
            let c: Vec<Candidate> = (0..n)
                .map(|i| {
                    let mut q = [0.0; 6];
                    for j in 0..6 {
                        q[j] = rng.random_range(-1.5..1.5);
                    }
                    cand(
                        i,
                        [
                            rng.random_range(0.3..0.8),
                            rng.random_range(-0.3..0.3),
                            rng.random_range(0.2..1.0),
                        ],
                        Some(q),
                    )
                })
                .collect();
            let tour = order(&c, &[0.0; 6], OrderStrategy::ShortTour, &L);
            let q: Vec<Joints> = c.iter().map(|c| c.grasp_joints.unwrap()).collect();
            let nn = nearest_neighbour(&[0.0; 6], &q, &L);
            assert!(tour.travel_time_s <= path_cost(&[0.0; 6], &nn, &q, &L) + 1e-12);
            let mut s = tour.sequence.clone();
            s.sort();
            assert_eq!(s, (0..n).collect::<Vec<_>>());
            let opt = brute_force(&[0.0; 6], &q);
            assert!(tour.travel_time_s >= opt - 1e-12);
            ratio_sum += tour.travel_time_s / opt;
        }
        let mean = ratio_sum / 30.0;
        assert!(mean < 1.05, "NN + 2-opt is {mean:.3} x optimal on average");
    }

    /// Random reachable candidates.
    fn random(n: usize, seed: u64) -> Vec<Candidate> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..n)
            .map(|i| {
                let q: Joints = std::array::from_fn(|_| rng.random_range(-1.5..1.5));
                cand(i, [0.5, 0.0, rng.random_range(0.2..1.0)], Some(q))
            })
            .collect()
    }

    #[test]
    fn the_tour_is_bounded_for_any_number_of_fruit() {
        // 2-opt stops at its budget, with a permutation still.
        let c = random(300, 9);
        let q: Vec<Joints> = c.iter().map(|c| c.grasp_joints.unwrap()).collect();
        let mut seq = nearest_neighbour(&[0.0; 6], &q, &L);
        let nn = path_cost(&[0.0; 6], &seq, &q, &L);
        assert_eq!(two_opt(&[0.0; 6], &mut seq, &q, &L, 5000), 5000);
        assert!(path_cost(&[0.0; 6], &seq, &q, &L) <= nn + 1e-9);
        let mut s = seq.clone();
        s.sort();
        assert_eq!(s, (0..300).collect::<Vec<_>>());
        // A few fruit converge far inside the budget.
        let c = random(20, 3);
        let q: Vec<Joints> = c.iter().map(|c| c.grasp_joints.unwrap()).collect();
        let mut seq = nearest_neighbour(&[0.0; 6], &q, &L);
        assert!(two_opt(&[0.0; 6], &mut seq, &q, &L, MAX_TWO_OPT_PAIRS) < 20_000);
        // Past MAX_TOUR_FRUITS the order is nearest-first, at once (a truth file of 100 000
        // fruit once ran the tour for hours).
        let c = random(MAX_TOUR_FRUITS + 1, 4);
        let t = std::time::Instant::now();
        let tour = order(&c, &[0.0; 6], OrderStrategy::ShortTour, &L);
        let nearest = order(&c, &[0.0; 6], OrderStrategy::NearestFirst, &L);
        assert!(t.elapsed().as_secs_f64() < 5.0, "{:?}", t.elapsed());
        assert_eq!(tour, nearest);
    }

    #[test]
    fn empty_and_all_unreachable() {
        let o = order(&[], &[0.0; 6], OrderStrategy::ShortTour, &L);
        assert!(o.sequence.is_empty() && o.travel_time_s == 0.0);
        let c = vec![cand(4, [1.0, 0.0, 0.0], None)];
        let o = order(&c, &[0.0; 6], OrderStrategy::NearestFirst, &L);
        assert_eq!(o.unreachable, vec![4]);
        assert!(o.sequence.is_empty());
    }
}
