//! The f32 matrix product every convolution here calls, threaded by tiles of the result.
//!
//! `dst (m x n) = [dst +] lhs (m x k) rhs (k x n)`, operands given by row and column strides
//! (a transposed operand costs nothing). One thread runs the `gemm` crate's product as it is;
//! several cut `dst` into tiles that rayon's work stealing hands out, each tile a one-thread
//! product. The `gemm` crate's own threading (`Parallelism::Rayon`, what burn's matmul uses)
//! splits every k-panel between the threads in fixed shares and waits for all of them at a
//! barrier, so the product goes at the pace of the slowest core; on a VM whose two vCPUs
//! slow down in turns it measured bimodal (benches/RESULTS.md, sessions 9-15: 2048^3 in
//! 101-158 ms). Tiles absorb a slow core: the fast one takes more of them.

use rayon::prelude::*;

use std::mem::MaybeUninit;

/// Rows of a tile: the `gemm` crate packs a tile's rows of `lhs` once per k-panel, so taller
/// tiles pack less often; 256 keeps one packed k-panel (256 x 256 floats) in L2.
const TILE_ROWS: usize = 256;

/// Tiles per thread to aim for: enough that a core running at half speed costs a fraction of
/// a tile, not half the product.
const TILES_PER_THREAD: usize = 8;

/// Narrowest tile: below this the packing of `rhs` per tile outweighs the balance it buys.
const MIN_TILE_COLS: usize = 128;

/// Shortest tile, when the result is too narrow to cut across.
const MIN_TILE_ROWS: usize = 32;

/// Products smaller than this (multiply-adds) run on one thread: forking costs more.
const MIN_THREADED: usize = 1 << 21;

/// Where [`matmul`] puts its `m x n` result (row-major, rows `n` apart): the variant says
/// whether the destination is read, so no safe call reads a value that was never written.
#[derive(Debug)]
pub enum Dst<'a> {
    /// Overwritten and never read: a fresh buffer, possibly never written before. Every
    /// element of the result is written.
    Write(&'a mut [MaybeUninit<f32>]),
    /// Written values, overwritten and never read (a reused scratch buffer).
    Overwrite(&'a mut [f32]),
    /// Written values the product is added to: `dst = dst + lhs rhs`.
    Add(&'a mut [f32]),
}

impl Dst<'_> {
    /// The destination's first element, its length and whether the product adds to it.
    fn parts(&mut self) -> (*mut f32, usize, bool) {
        match self {
            Dst::Write(v) => (v.as_mut_ptr().cast::<f32>(), v.len(), false),
            Dst::Overwrite(v) => (v.as_mut_ptr(), v.len(), false),
            Dst::Add(v) => (v.as_mut_ptr(), v.len(), true),
        }
    }
}

/// The number of elements from an operand's first one to one past the last one a
/// `rows x cols` operand with strides `(rs, cs)` reaches (0 where it has no elements), computed
/// with checked arithmetic.
///
/// # Panics
/// Where a stride exceeds `isize::MAX` (the `gemm` crate's strides are `isize`) or the last
/// index overflows `usize`; `what` names the operand in the message.
pub(crate) fn extent(what: &str, rows: usize, cols: usize, (rs, cs): (usize, usize)) -> usize {
    assert!(
        rs <= isize::MAX as usize && cs <= isize::MAX as usize,
        "gemm: {what}'s strides ({rs}, {cs}) exceed isize::MAX"
    );
    if rows == 0 || cols == 0 {
        return 0;
    }
    (rows - 1)
        .checked_mul(rs)
        .and_then(|r| (cols - 1).checked_mul(cs).and_then(|c| r.checked_add(c)))
        .and_then(|last| last.checked_add(1))
        .unwrap_or_else(|| {
            panic!("gemm: {what} ({rows} x {cols}, strides ({rs}, {cs})) overflows usize")
        })
}

/// `dst (m x n) = [dst +] lhs (m x k) rhs (k x n)`, row-major `dst`, on `threads` threads
/// (1: the calling thread alone). Every element of `dst`'s first `m n` is written; only
/// [`Dst::Add`] is read (added to).
///
/// # Panics
/// Where an operand's slice is shorter than its sizes and strides reach, `dst` is shorter than
/// `m n`, or a stride or index overflows (checked in release builds as well).
pub fn matmul(
    (m, n, k): (usize, usize, usize),
    mut dst: Dst<'_>,
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
    threads: usize,
) {
    let (dst_ptr, dst_len, accumulate) = dst.parts();
    let want = extent("dst", m, n, (n, 1));
    assert!(
        dst_len >= want,
        "gemm: dst holds {dst_len} values, the {m} x {n} result needs {want}"
    );
    let want = extent("lhs", m, k, (lhs_rs, lhs_cs));
    assert!(
        lhs.len() >= want,
        "gemm: lhs holds {} values, {m} x {k} with strides ({lhs_rs}, {lhs_cs}) reaches {want}",
        lhs.len()
    );
    let want = extent("rhs", k, n, (rhs_rs, rhs_cs));
    assert!(
        rhs.len() >= want,
        "gemm: rhs holds {} values, {k} x {n} with strides ({rhs_rs}, {rhs_cs}) reaches {want}",
        rhs.len()
    );
    // SAFETY: the asserts above keep every element the sizes and strides reach inside the
    // slices, and the strides within isize ([`extent`]); `dst` is borrowed mutably and the
    // operands shared for the call, so nothing else touches `dst` or writes them; the product
    // reads `dst` only for [`Dst::Add`], whose values are initialised `f32`s.
    unsafe {
        matmul_raw(
            (m, n, k),
            dst_ptr,
            n,
            accumulate,
            lhs.as_ptr(),
            (lhs_rs, lhs_cs),
            rhs.as_ptr(),
            (rhs_rs, rhs_cs),
            threads,
        )
    }
}

/// [`matmul`] on raw pointers, `dst` rows `dst_rs` apart (a band of a wider matrix): every
/// element of the `m x n` block is written, and read (added to) only if `accumulate`.
///
/// # Safety
/// Every element the sizes and strides reach (`dst`'s `m x n` block with row stride `dst_rs`,
/// `lhs` and `rhs` with theirs) must be inside its allocation, and every stride at most
/// `isize::MAX`; where `accumulate`, every element of `dst`'s block must be initialised.
/// Nothing else may access `dst`'s elements, nor write those of `lhs` and `rhs`, meanwhile.
pub unsafe fn matmul_raw(
    (m, n, k): (usize, usize, usize),
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    lhs: *const f32,
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: *const f32,
    (rhs_rs, rhs_cs): (usize, usize),
    threads: usize,
) {
    let p = Product {
        k,
        dst,
        dst_rs,
        accumulate,
        lhs,
        lhs_strides: (lhs_rs, lhs_cs),
        rhs,
        rhs_strides: (rhs_rs, rhs_cs),
    };
    // Saturating: a product too large to count is threaded (the same choice as without
    // overflow), and never wraps round to a small one.
    if threads <= 1 || m.saturating_mul(n).saturating_mul(k) < MIN_THREADED {
        // SAFETY: the whole product is the tile; the caller's promise covers it.
        return unsafe { p.tile((0, 0), (m, n)) };
    }
    let (rows, cols) = tiles(m, n, threads);
    let (tm, tn) = (m.div_ceil(rows), n.div_ceil(cols));
    (0..tm * tn).into_par_iter().for_each(|t| {
        // Down a column of tiles first: consecutive tiles read the same columns of rhs.
        let (r0, c0) = ((t % tm) * rows, (t / tm) * cols);
        // SAFETY: the tiles lie inside the product (r0 < m, c0 < n, clipped at its edges) and
        // do not overlap, so each job alone touches its tile's elements.
        unsafe { p.tile((r0, c0), (rows.min(m - r0), cols.min(n - c0))) };
    });
}

/// One product's operands, shared by its tile jobs.
struct Product {
    k: usize,
    dst: *mut f32,
    dst_rs: usize,
    accumulate: bool,
    lhs: *const f32,
    lhs_strides: (usize, usize),
    rhs: *const f32,
    rhs_strides: (usize, usize),
}
// SAFETY: the jobs only read lhs and rhs, and each reads and writes a tile of dst no other
// job touches ([`matmul_raw`]'s callers promise nothing else does meanwhile).
unsafe impl Send for Product {}
// SAFETY: as for Send: shared jobs read lhs and rhs only and write disjoint tiles of dst.
unsafe impl Sync for Product {}

impl Product {
    /// The `rows x cols` tile at `(r0, c0)`, on the calling thread.
    ///
    /// # Safety
    /// The tile must lie inside the product, and no other thread may touch its elements.
    unsafe fn tile(&self, (r0, c0): (usize, usize), (rows, cols): (usize, usize)) {
        let ((lrs, lcs), (rrs, rcs)) = (self.lhs_strides, self.rhs_strides);
        // SAFETY: the tile's rows r0.. and columns c0.. lie inside the product, so every
        // element it reaches is one the whole product reaches, inside its allocation, and the
        // strides fit isize ([`matmul_raw`]'s promise); dst is read only when accumulating,
        // where it is initialised (the same promise).
        unsafe {
            gemm::gemm(
                rows,
                cols,
                self.k,
                self.dst.add(r0 * self.dst_rs + c0),
                1,
                self.dst_rs as isize,
                self.accumulate,
                self.lhs.add(r0 * lrs),
                lcs as isize,
                lrs as isize,
                self.rhs.add(c0 * rcs),
                rcs as isize,
                rrs as isize,
                if self.accumulate { 1.0 } else { 0.0 },
                1.0,
                false,
                false,
                false,
                gemm::Parallelism::None,
            )
        }
    }
}

/// Tile sizes `(rows, cols)` for an `m x n` result on `threads` threads, about
/// [`TILES_PER_THREAD`] tiles a thread: full-height tiles up to [`TILE_ROWS`] rows, cut
/// across down to [`MIN_TILE_COLS`] columns, then (a result too narrow for that) down to
/// [`MIN_TILE_ROWS`] rows. Cuts fall on multiples of 16, the kernels' register width.
fn tiles(m: usize, n: usize, threads: usize) -> (usize, usize) {
    let want = threads.saturating_mul(TILES_PER_THREAD);
    let mut rows = if m <= TILE_ROWS * 3 / 2 { m } else { TILE_ROWS };
    let cols = n
        .div_ceil(want.div_ceil(m.div_ceil(rows)))
        .next_multiple_of(16)
        .max(MIN_TILE_COLS)
        .min(n);
    let across = n.div_ceil(cols);
    if m.div_ceil(rows) * across < want {
        rows = m
            .div_ceil(want.div_ceil(across))
            .next_multiple_of(16)
            .max(MIN_TILE_ROWS)
            .min(rows);
    }
    (rows, cols)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The product by the definition, in f64.
    fn reference(m: usize, n: usize, k: usize, a: &[f32], b: &[f32], c0: &[f32]) -> Vec<f64> {
        (0..m * n)
            .map(|ij| {
                let (i, j) = (ij / n, ij % n);
                c0[ij] as f64
                    + (0..k)
                        .map(|p| a[i * k + p] as f64 * b[p * n + j] as f64)
                        .sum::<f64>()
            })
            .collect()
    }

    fn values(len: usize, seed: u64) -> Vec<f32> {
        (0..len as u64)
            .map(|i| ((i * 2654435761 + seed * 97) % 2001) as f32 / 1000.0 - 1.0)
            .collect()
    }

    #[test]
    fn tiled_product_matches_the_definition_on_ragged_sizes() {
        // Sizes past MIN_THREADED whose tiles do not divide them, row-major and transposed
        // operands, with and without accumulation.
        for &(m, n, k) in &[(600, 700, 70), (300, 1000, 40), (33, 5000, 20)] {
            assert!(
                m * n * k >= MIN_THREADED,
                "{m}x{n}x{k} must take the tiled path"
            );
            let (a, b, c0) = (values(m * k, 1), values(k * n, 2), values(m * n, 3));
            let zeros = vec![0.0; m * n];
            for accumulate in [false, true] {
                let want = reference(m, n, k, &a, &b, if accumulate { &c0 } else { &zeros });
                // rhs read through its transpose: bt is n x k, element (p, j) at j k + p.
                let bt: Vec<f32> = (0..n * k).map(|jp| b[(jp % k) * n + jp / k]).collect();
                for (rhs, strides) in [(&b, (n, 1)), (&bt, (1, k))] {
                    let mut c = c0.clone();
                    let dst = if accumulate {
                        Dst::Add(&mut c)
                    } else {
                        Dst::Overwrite(&mut c)
                    };
                    matmul((m, n, k), dst, &a, (k, 1), rhs, strides, 2);
                    for (ij, (&got, &w)) in c.iter().zip(&want).enumerate() {
                        assert!(
                            (got as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()),
                            "{m}x{n}x{k} accumulate={accumulate} strides {strides:?}: \
                             ({}, {}) = {got}, want {w}",
                            ij / n,
                            ij % n
                        );
                    }
                }
            }
        }
    }

    /// A fresh (never written) destination is written whole, on one thread and on the tiles.
    #[test]
    fn a_fresh_destination_is_written_whole() {
        for &(m, n, k) in &[(5, 7, 3), (600, 700, 70)] {
            let (a, b) = (values(m * k, 4), values(k * n, 5));
            let want = reference(m, n, k, &a, &b, &vec![0.0; m * n]);
            for threads in [1, 2] {
                let mut c: Vec<f32> = Vec::with_capacity(m * n);
                matmul(
                    (m, n, k),
                    Dst::Write(&mut c.spare_capacity_mut()[..m * n]),
                    &a,
                    (k, 1),
                    &b,
                    (n, 1),
                    threads,
                );
                // SAFETY: matmul wrote all m x n values of the Write destination.
                unsafe { c.set_len(m * n) };
                for (&got, &w) in c.iter().zip(&want) {
                    assert!((got as f64 - w).abs() <= 1e-4 * (1.0 + w.abs()));
                }
            }
        }
    }

    #[test]
    #[should_panic(expected = "gemm: dst holds 5 values")]
    fn a_short_destination_is_refused() {
        let mut c = vec![0.0; 5];
        matmul(
            (2, 3, 1),
            Dst::Add(&mut c),
            &[1.0; 2],
            (1, 1),
            &[1.0; 3],
            (3, 1),
            1,
        );
    }

    #[test]
    #[should_panic(expected = "gemm: lhs holds 5 values")]
    fn a_short_operand_is_refused() {
        let mut c = vec![0.0; 6];
        matmul(
            (2, 3, 3),
            Dst::Add(&mut c),
            &[1.0; 5],
            (3, 1),
            &[1.0; 9],
            (3, 1),
            1,
        );
    }

    #[test]
    #[should_panic(expected = "gemm: rhs holds 9 values")]
    fn strides_past_the_operand_are_refused() {
        let mut c = vec![0.0; 6];
        // rhs as the transpose of a 3 x 3 matrix with rows 4 apart: reaches 2 + 2 x 4 + 1.
        matmul(
            (2, 3, 3),
            Dst::Overwrite(&mut c),
            &[1.0; 6],
            (3, 1),
            &[1.0; 9],
            (1, 4),
            1,
        );
    }

    #[test]
    #[should_panic(expected = "overflows usize")]
    fn strides_that_overflow_are_refused() {
        let mut c = vec![0.0; 6];
        let huge = isize::MAX as usize;
        // (3 - 1) isize::MAX wraps round to a small index without checked arithmetic.
        matmul(
            (2, 3, 3),
            Dst::Overwrite(&mut c),
            &[1.0; 6],
            (3, 1),
            &[1.0; 9],
            (huge, 1),
            1,
        );
    }

    #[test]
    #[should_panic(expected = "exceed isize::MAX")]
    fn strides_past_isize_are_refused() {
        let mut c = vec![0.0; 3];
        // One row of lhs: its row stride reaches nothing, but the gemm crate takes it as isize.
        matmul(
            (1, 3, 3),
            Dst::Overwrite(&mut c),
            &[1.0; 3],
            (usize::MAX, 1),
            &[1.0; 9],
            (3, 1),
            1,
        );
    }

    #[test]
    fn extent_counts_the_elements_reached() {
        assert_eq!(extent("a", 0, 5, (7, 1)), 0);
        assert_eq!(extent("a", 5, 0, (7, 1)), 0);
        assert_eq!(extent("a", 1, 1, (usize::MAX >> 1, 0)), 1);
        assert_eq!(extent("a", 3, 4, (4, 1)), 12);
        assert_eq!(extent("a", 3, 4, (1, 3)), 12);
        assert_eq!(extent("a", 3, 4, (5, 1)), 14);
    }

    #[test]
    fn tiles_cover_the_result_and_give_each_thread_several() {
        for &(m, n) in &[
            (2048, 2048),
            (64, 6400),
            (300, 100),
            (16, 16),
            (5000, 3),
            (128, 27),
        ] {
            let (rows, cols) = tiles(m, n, 2);
            assert!(
                rows >= 1 && rows <= m && cols >= 1 && cols <= n,
                "{m}x{n}: {rows}x{cols}"
            );
            let count = m.div_ceil(rows) * n.div_ceil(cols);
            // Enough tiles, unless the result is too small to cut that fine.
            assert!(
                count >= 16
                    || (rows <= MIN_TILE_ROWS.max(16) || rows == m)
                        && (cols == n || cols == MIN_TILE_COLS),
                "{m}x{n}: {count} tiles of {rows}x{cols}"
            );
        }
        assert_eq!(tiles(2048, 2048, 2), (256, 1024));
        // A narrow result (a weight gradient: Cout x Cin k k) is cut down its rows instead.
        assert_eq!(tiles(300, 100, 2), (32, 100));
    }
}
