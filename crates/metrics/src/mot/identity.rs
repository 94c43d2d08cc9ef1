//! The ID measures (Ristani et al. 2016): IDTP is the most frames a one-to-one matching of
//! ground-truth ids to predicted ids can agree on, a frame counting for a pair when its boxes
//! are pairable there (`1 - IoU <= 0.5`); IDFN and IDFP are the gt and predicted boxes it
//! leaves, and IDF1 = 2 IDTP / (gt boxes + predicted boxes).
//!
//! motmetrics finds the matching on a square matrix of every gt id and every predicted id
//! (dummy rows and columns for "unmatched"); the optimum of that problem is a maximum-weight
//! matching of the pairs' shared frames, which is found here per connected component of the
//! pairs that share any frame, so a long sequence with thousands of ids stays small. The
//! total is an integer and unique, whichever optimal matching a solver picks.

use std::collections::HashMap;

use citrus_track::assign::linear_sum_assignment;

use super::clear::check_matrix;
use super::file::MotError;

/// IDTP from the frames each (gt id, predicted id) pair was pairable in.
pub(crate) fn idtp(pairable: &HashMap<(i64, i64), u64>) -> Result<u64, MotError> {
    // Ids as dense indices: gt ids 0..ng, predicted ids ng.. .
    let mut gt_ix: HashMap<i64, usize> = HashMap::new();
    let mut pr_ix: HashMap<i64, usize> = HashMap::new();
    let mut edges: Vec<(usize, usize, u64)> = Vec::with_capacity(pairable.len());
    let mut keys: Vec<(&(i64, i64), &u64)> = pairable.iter().filter(|(_, n)| **n > 0).collect();
    keys.sort_unstable();
    for (&(o, h), &n) in keys {
        let next = gt_ix.len();
        let g = *gt_ix.entry(o).or_insert(next);
        let next = pr_ix.len();
        let p = *pr_ix.entry(h).or_insert(next);
        edges.push((g, p, n));
    }
    let (ng, np) = (gt_ix.len(), pr_ix.len());
    let mut parent: Vec<usize> = (0..ng + np).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for &(g, p, _) in &edges {
        let (a, b) = (find(&mut parent, g), find(&mut parent, ng + p));
        if a != b {
            parent[a] = b;
        }
    }
    // Component -> its gt ids, predicted ids and edges.
    let mut comps: HashMap<usize, (Vec<usize>, Vec<usize>, Vec<(usize, usize, u64)>)> =
        HashMap::new();
    for g in 0..ng {
        let r = find(&mut parent, g);
        comps.entry(r).or_default().0.push(g);
    }
    for p in 0..np {
        let r = find(&mut parent, ng + p);
        comps.entry(r).or_default().1.push(p);
    }
    for &e in &edges {
        let r = find(&mut parent, e.0);
        comps.entry(r).or_default().2.push(e);
    }
    let mut total = 0u64;
    for (gs, ps, es) in comps.values() {
        if es.len() == 1 {
            total += es[0].2;
            continue;
        }
        check_matrix("ID matching component", gs.len(), ps.len())?;
        let row: HashMap<usize, usize> = gs.iter().enumerate().map(|(k, &g)| (g, k)).collect();
        let col: HashMap<usize, usize> = ps.iter().enumerate().map(|(k, &p)| (p, k)).collect();
        let cols = ps.len();
        // Negated shared frames: the minimum-cost assignment is the maximum-weight matching
        // (weights are non-negative, so using every row of the shorter side costs nothing).
        let mut cost = vec![0.0f64; gs.len() * cols];
        for &(g, p, n) in es {
            cost[row[&g] * cols + col[&p]] = -(n as f64);
        }
        let pairs = linear_sum_assignment(&cost, gs.len(), cols)
            .expect("finite costs: every assignment is feasible");
        total += pairs
            .iter()
            .map(|&(i, j)| (-cost[i * cols + j]) as u64)
            .sum::<u64>();
    }
    Ok(total)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn best_one_to_one_matching() {
        // gt 1 shares 5 frames with pred 10 and 4 with pred 11; gt 2 shares 4 with pred 10.
        // Greedy would take (1, 10) = 5; the best matching is (1, 11) + (2, 10) = 8.
        let p: HashMap<(i64, i64), u64> = [
            ((1, 10), 5),
            ((1, 11), 4),
            ((2, 10), 4),
            ((3, 30), 7),
            ((4, 40), 0),
        ]
        .into_iter()
        .collect();
        assert_eq!(idtp(&p).unwrap(), 15);
        assert_eq!(idtp(&HashMap::new()).unwrap(), 0);
    }
}
