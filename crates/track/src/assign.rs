//! Linear assignment on `f64` costs: the one solver of the workspace, for the tracker's
//! association and for the MOT metrics' matchings.
//!
//! [`linear_sum_assignment`] is the shortest augmenting path algorithm (Jonker-Volgenant as
//! described by Crouse, "On implementing 2D rectangular assignment algorithms", IEEE TAES
//! 2016): one Dijkstra-like search per row of the shorter side, with dual variables so every
//! reduced cost stays non-negative. It scans the columns in the same order and breaks ties
//! the same way as `scipy.optimize.linear_sum_assignment` (a free column wins a tie; columns
//! are scanned from the last, the scanned one swapped out), because motmetrics and TrackEval
//! call scipy: on a cost matrix with ties (integer boxes, identical tracks) the metrics then
//! pick the same pairs, not merely pairs of the same total.
//!
//! [`gated_assignment`] is what a tracker wants: pairs whose cost is not below a gate are
//! never made, and among the others it minimises the sum of `cost - gate` (the objective of
//! `lap.lapjv(..., extend_cost=True, cost_limit=gate)`, which ByteTrack uses). The pairable
//! entries are split into connected components first, so a frame of 100 fruit that each
//! overlap one or two boxes costs 100 tiny problems, not one 100 x 100 one.

/// Why [`linear_sum_assignment`] refused a matrix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AssignError {
    /// The slice does not hold `rows * cols` costs.
    #[error("cost matrix of {len} values is not {rows} x {cols}")]
    Shape {
        /// Rows given.
        rows: usize,
        /// Columns given.
        cols: usize,
        /// Length of the slice.
        len: usize,
    },
    /// A NaN or `-inf` cost (`+inf` marks a forbidden pair and is allowed).
    #[error("cost[{row}][{col}] = {value} is NaN or -inf")]
    Invalid {
        /// Row of the entry.
        row: usize,
        /// Column of the entry.
        col: usize,
        /// The value.
        value: f64,
    },
    /// No assignment of every row of the shorter side avoids the `+inf` entries.
    #[error("no assignment avoids the infinite costs")]
    Infeasible,
}

const NONE: usize = usize::MAX;

/// The minimum-cost assignment of a `rows x cols` row-major cost matrix: `min(rows, cols)`
/// pairs `(row, col)`, sorted by row, every row or every column used once, as
/// `scipy.optimize.linear_sum_assignment` (same pairs on ties, see the module doc).
///
/// An empty matrix gives no pairs. `+inf` forbids a pair; a NaN or `-inf` is an error.
pub fn linear_sum_assignment(
    cost: &[f64],
    rows: usize,
    cols: usize,
) -> Result<Vec<(usize, usize)>, AssignError> {
    check_costs(cost, rows, cols)?;
    if rows == 0 || cols == 0 {
        return Ok(Vec::new());
    }
    // The search runs over the rows of the shorter side; a tall matrix is transposed.
    let transpose = cols < rows;
    let (n, m, c) = shorter_side_rows(cost, rows, cols);
    // No shift to non-negative costs: only the searched row's own edges can be negative,
    // which a single-source search tolerates, and scipy 1.17 does not shift either (with
    // the shift, 37 of 5000 random matrices of tenths resolved their rounding ties unlike
    // scipy; without it all 5000 gave scipy's pairs).

    let mut u = vec![0.0f64; n];
    let mut v = vec![0.0f64; m];
    let mut spc = vec![f64::INFINITY; m];
    let mut path = vec![NONE; m];
    let mut col4row = vec![NONE; n];
    let mut row4col = vec![NONE; m];
    let mut in_sr = vec![false; n];
    let mut in_sc = vec![false; m];
    let mut remaining: Vec<usize> = Vec::with_capacity(m);

    for cur in 0..n {
        remaining.clear();
        remaining.extend((0..m).rev());
        in_sr.fill(false);
        in_sc.fill(false);
        spc.fill(f64::INFINITY);
        let mut i = cur;
        let mut min_val = 0.0f64;
        let sink = loop {
            in_sr[i] = true;
            let mut lowest = f64::INFINITY;
            let mut best = NONE;
            for (k, &j) in remaining.iter().enumerate() {
                let r = min_val + c[i * m + j] - u[i] - v[j];
                if r < spc[j] {
                    path[j] = i;
                    spc[j] = r;
                }
                if spc[j] < lowest || (spc[j] == lowest && row4col[j] == NONE) {
                    lowest = spc[j];
                    best = k;
                }
            }
            if lowest == f64::INFINITY || best == NONE {
                return Err(AssignError::Infeasible);
            }
            min_val = lowest;
            let j = remaining.swap_remove(best);
            in_sc[j] = true;
            if row4col[j] == NONE {
                break j;
            }
            i = row4col[j];
        };
        // Dual update: every reduced cost stays non-negative, the path's are zero.
        u[cur] += min_val;
        for r in 0..n {
            if in_sr[r] && r != cur {
                u[r] += min_val - spc[col4row[r]];
            }
        }
        for j in 0..m {
            if in_sc[j] {
                v[j] -= min_val - spc[j];
            }
        }
        // Augment along the path back to `cur`.
        let mut j = sink;
        loop {
            let i = path[j];
            row4col[j] = i;
            std::mem::swap(&mut col4row[i], &mut j);
            if i == cur {
                break;
            }
        }
    }

    let mut pairs: Vec<(usize, usize)> = if transpose {
        col4row.iter().enumerate().map(|(r, &c)| (c, r)).collect()
    } else {
        col4row.iter().enumerate().map(|(r, &c)| (r, c)).collect()
    };
    pairs.sort_unstable();
    Ok(pairs)
}

/// `cost` holds `rows * cols` values, none NaN or `-inf`.
fn check_costs(cost: &[f64], rows: usize, cols: usize) -> Result<(), AssignError> {
    if rows.checked_mul(cols) != Some(cost.len()) {
        return Err(AssignError::Shape {
            rows,
            cols,
            len: cost.len(),
        });
    }
    if let Some(k) = cost
        .iter()
        .position(|c| c.is_nan() || *c == f64::NEG_INFINITY)
    {
        return Err(AssignError::Invalid {
            row: k / cols,
            col: k % cols,
            value: cost[k],
        });
    }
    Ok(())
}

/// The matrix as `n x m` with `n <= m` (transposed when `cols < rows`), row-major.
fn shorter_side_rows(cost: &[f64], rows: usize, cols: usize) -> (usize, usize, Vec<f64>) {
    let transpose = cols < rows;
    let (n, m) = if transpose {
        (cols, rows)
    } else {
        (rows, cols)
    };
    let mut c = vec![0.0f64; n * m];
    for i in 0..n {
        for j in 0..m {
            c[i * m + j] = if transpose {
                cost[j * cols + i]
            } else {
                cost[i * cols + j]
            };
        }
    }
    (n, m, c)
}

/// The pairs a gated assignment made and what it left alone.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct Assignment {
    /// `(row, col)` pairs, sorted by row.
    pub matches: Vec<(usize, usize)>,
    /// Rows in no pair, ascending.
    pub unmatched_rows: Vec<usize>,
    /// Columns in no pair, ascending.
    pub unmatched_cols: Vec<usize>,
}

fn find(parent: &mut [usize], mut x: usize) -> usize {
    while parent[x] != x {
        parent[x] = parent[parent[x]];
        x = parent[x];
    }
    x
}

/// The assignment of a `rows x cols` row-major cost matrix that pairs only entries below
/// `gate` and minimises the sum of `cost - gate` over its pairs (so a pair is worth making
/// exactly when it is cheaper than leaving both ends alone at `gate / 2` each, as
/// `lap.lapjv(extend_cost=True, cost_limit=gate)`). NaN entries are never paired.
///
/// # Panics
/// If `cost.len() != rows * cols`.
pub fn gated_assignment(cost: &[f64], rows: usize, cols: usize, gate: f64) -> Assignment {
    assert_eq!(
        cost.len(),
        rows * cols,
        "cost matrix is not {rows} x {cols}"
    );
    let pairable = |v: f64| v < gate;
    // Connected components of the pairable entries (rows 0..rows, columns rows..).
    let mut parent: Vec<usize> = (0..rows + cols).collect();
    let mut any = false;
    for i in 0..rows {
        for j in 0..cols {
            if pairable(cost[i * cols + j]) {
                any = true;
                let (a, b) = (find(&mut parent, i), find(&mut parent, rows + j));
                if a != b {
                    parent[a] = b;
                }
            }
        }
    }
    let mut out = Assignment::default();
    if any {
        let roots: Vec<usize> = (0..rows + cols).map(|x| find(&mut parent, x)).collect();
        let mut comp_rows: Vec<Vec<usize>> = vec![Vec::new(); rows + cols];
        let mut comp_cols: Vec<Vec<usize>> = vec![Vec::new(); rows + cols];
        for i in 0..rows {
            comp_rows[roots[i]].push(i);
        }
        for j in 0..cols {
            comp_cols[roots[rows + j]].push(j);
        }
        let mut sub = Vec::new();
        for (rs, cs) in comp_rows.iter().zip(&comp_cols) {
            if rs.is_empty() || cs.is_empty() {
                continue;
            }
            if rs.len() == 1 && cs.len() == 1 {
                // A component of one edge: the edge is pairable by construction.
                out.matches.push((rs[0], cs[0]));
                continue;
            }
            sub.clear();
            for &i in rs {
                for &j in cs {
                    let v = cost[i * cols + j];
                    // Not pairable: 0, the value of leaving both ends alone.
                    sub.push(if pairable(v) { v - gate } else { 0.0 });
                }
            }
            // Finite entries and a full matrix: the solver cannot refuse it.
            if let Ok(pairs) = linear_sum_assignment(&sub, rs.len(), cs.len()) {
                for (a, b) in pairs {
                    let (i, j) = (rs[a], cs[b]);
                    if pairable(cost[i * cols + j]) {
                        out.matches.push((i, j));
                    }
                }
            }
        }
    }
    out.matches.sort_unstable();
    let mut row_used = vec![false; rows];
    let mut col_used = vec![false; cols];
    for &(i, j) in &out.matches {
        row_used[i] = true;
        col_used[j] = true;
    }
    out.unmatched_rows = (0..rows).filter(|&i| !row_used[i]).collect();
    out.unmatched_cols = (0..cols).filter(|&j| !col_used[j]).collect();
    out
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A small deterministic generator (splitmix64), so the tests need no rand crate.
    pub(crate) struct Rng(pub u64);
    impl Rng {
        pub(crate) fn next_u64(&mut self) -> u64 {
            self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
            let mut z = self.0;
            z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
            z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
            z ^ (z >> 31)
        }
        /// Uniform in [0, 1).
        pub(crate) fn f64(&mut self) -> f64 {
            (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
        }
        pub(crate) fn below(&mut self, n: usize) -> usize {
            (self.next_u64() % n as u64) as usize
        }
    }

    /// Every injection of the rows of the shorter side into the other: the minimum total,
    /// `None` when every injection meets an infinite cost.
    fn brute_full(cost: &[f64], rows: usize, cols: usize) -> Option<f64> {
        fn rec(
            cost: &[f64],
            rows: usize,
            cols: usize,
            i: usize,
            used: &mut Vec<bool>,
            acc: f64,
            best: &mut Option<f64>,
        ) {
            let (n, m) = (rows.min(cols), rows.max(cols));
            if i == n {
                if acc.is_finite() && best.is_none_or(|b| acc < b) {
                    *best = Some(acc);
                }
                return;
            }
            for k in 0..m {
                if !used[k] {
                    used[k] = true;
                    let c = if rows <= cols {
                        cost[i * cols + k]
                    } else {
                        cost[k * cols + i]
                    };
                    rec(cost, rows, cols, i + 1, used, acc + c, best);
                    used[k] = false;
                }
            }
        }
        let mut best = None;
        let mut used = vec![false; rows.max(cols)];
        rec(cost, rows, cols, 0, &mut used, 0.0, &mut best);
        best
    }

    /// Every partial matching of the entries below `gate`: the minimum of `sum(c - gate)`.
    fn brute_gated(cost: &[f64], rows: usize, cols: usize, gate: f64) -> f64 {
        fn rec(
            cost: &[f64],
            rows: usize,
            cols: usize,
            gate: f64,
            i: usize,
            used: &mut Vec<bool>,
            acc: f64,
        ) -> f64 {
            if i == rows {
                return acc;
            }
            // Row i left alone, or paired with a free column below the gate.
            let mut best = rec(cost, rows, cols, gate, i + 1, used, acc);
            for j in 0..cols {
                let c = cost[i * cols + j];
                if !used[j] && c < gate {
                    used[j] = true;
                    best = best.min(rec(cost, rows, cols, gate, i + 1, used, acc + c - gate));
                    used[j] = false;
                }
            }
            best
        }
        let mut used = vec![false; cols];
        rec(cost, rows, cols, gate, 0, &mut used, 0.0)
    }

    fn total(cost: &[f64], cols: usize, pairs: &[(usize, usize)]) -> f64 {
        pairs.iter().map(|&(i, j)| cost[i * cols + j]).sum()
    }

    fn check_is_assignment(pairs: &[(usize, usize)], rows: usize, cols: usize) {
        assert_eq!(pairs.len(), rows.min(cols));
        let mut r = vec![false; rows];
        let mut c = vec![false; cols];
        for &(i, j) in pairs {
            assert!(!r[i] && !c[j], "row {i} or col {j} used twice");
            r[i] = true;
            c[j] = true;
        }
    }

    #[test]
    fn matches_brute_force_on_random_matrices() {
        let mut rng = Rng(7);
        for trial in 0..3000 {
            let rows = rng.below(6);
            let cols = rng.below(6);
            // Some trials use few distinct integer values, so ties are common.
            let integer = trial % 3 == 0;
            let cost: Vec<f64> = (0..rows * cols)
                .map(|_| {
                    if rng.below(10) == 0 {
                        f64::INFINITY
                    } else if integer {
                        rng.below(4) as f64 - 1.0
                    } else {
                        rng.f64() * 10.0 - 3.0
                    }
                })
                .collect();
            let want = brute_full(&cost, rows, cols);
            match linear_sum_assignment(&cost, rows, cols) {
                Ok(pairs) => {
                    check_is_assignment(&pairs, rows, cols);
                    let got = total(&cost, cols, &pairs);
                    let want =
                        want.unwrap_or_else(|| panic!("trial {trial}: brute force found none"));
                    assert!((got - want).abs() < 1e-9, "trial {trial}: {got} vs {want}");
                }
                Err(AssignError::Infeasible) => assert!(want.is_none(), "trial {trial}"),
                Err(e) => panic!("trial {trial}: {e}"),
            }
        }
    }

    #[test]
    fn gated_matches_brute_force_on_random_matrices() {
        let mut rng = Rng(11);
        for trial in 0..3000 {
            let rows = rng.below(7);
            let cols = rng.below(7);
            let gate = 0.8;
            let cost: Vec<f64> = (0..rows * cols)
                .map(|_| match rng.below(8) {
                    0 => f64::NAN,
                    1 => f64::INFINITY,
                    2 | 3 => 1.0,
                    _ => rng.f64(),
                })
                .collect();
            let a = gated_assignment(&cost, rows, cols, gate);
            let got: f64 = a
                .matches
                .iter()
                .map(|&(i, j)| cost[i * cols + j] - gate)
                .sum();
            let want = brute_gated(&cost, rows, cols, gate);
            assert!((got - want).abs() < 1e-9, "trial {trial}: {got} vs {want}");
            for &(i, j) in &a.matches {
                assert!(cost[i * cols + j] < gate);
            }
            assert_eq!(a.matches.len() + a.unmatched_rows.len(), rows);
            assert_eq!(a.matches.len() + a.unmatched_cols.len(), cols);
        }
    }

    /// scipy's documented example, and its identity answer on a constant matrix (its
    /// reversed column scan), which the metrics rely on for ties.
    #[test]
    fn scipy_examples_and_ties() {
        let cost = [4.0, 1.0, 3.0, 2.0, 0.0, 5.0, 3.0, 2.0, 2.0];
        let pairs = linear_sum_assignment(&cost, 3, 3).unwrap();
        assert_eq!(pairs, vec![(0, 1), (1, 0), (2, 2)]);
        assert_eq!(total(&cost, 3, &pairs), 5.0);
        let ones = [1.0; 12];
        assert_eq!(
            linear_sum_assignment(&ones, 3, 4).unwrap(),
            vec![(0, 0), (1, 1), (2, 2)]
        );
        assert_eq!(
            linear_sum_assignment(&ones, 4, 3).unwrap(),
            vec![(0, 0), (1, 1), (2, 2)]
        );
    }

    #[test]
    fn refuses_bad_input() {
        assert!(matches!(
            linear_sum_assignment(&[1.0, 2.0], 2, 2),
            Err(AssignError::Shape { .. })
        ));
        assert!(matches!(
            linear_sum_assignment(&[1.0, f64::NAN], 1, 2),
            Err(AssignError::Invalid { row: 0, col: 1, .. })
        ));
        assert!(matches!(
            linear_sum_assignment(&[1.0, 2.0, f64::NEG_INFINITY], 3, 1),
            Err(AssignError::Invalid { row: 2, col: 0, .. })
        ));
        let inf = f64::INFINITY;
        assert_eq!(
            linear_sum_assignment(&[inf, inf, 1.0, 2.0], 2, 2),
            Err(AssignError::Infeasible)
        );
        assert!(linear_sum_assignment(&[], 0, 3).unwrap().is_empty());
        assert!(gated_assignment(&[], 0, 3, 0.5).matches.is_empty());
        assert_eq!(gated_assignment(&[], 2, 0, 0.5).unmatched_rows, vec![0, 1]);
    }
}
