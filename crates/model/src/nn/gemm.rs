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

/// `dst (m x n) = [dst +] lhs (m x k) rhs (k x n)`, row-major `dst`, on `threads` threads
/// (1: the calling thread alone). `dst` may be unwritten unless `accumulate` (then it is
/// added to).
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    (m, n, k): (usize, usize, usize),
    dst: &mut [MaybeUninit<f32>],
    accumulate: bool,
    lhs: &[f32],
    (lhs_rs, lhs_cs): (usize, usize),
    rhs: &[f32],
    (rhs_rs, rhs_cs): (usize, usize),
    threads: usize,
) {
    assert!(dst.len() >= m * n);
    assert!(m == 0 || k == 0 || lhs.len() > (m - 1) * lhs_rs + (k - 1) * lhs_cs);
    assert!(k == 0 || n == 0 || rhs.len() > (k - 1) * rhs_rs + (n - 1) * rhs_cs);
    // SAFETY: the asserts above keep every element the strides reach inside the slices.
    unsafe {
        matmul_raw(
            (m, n, k),
            dst.as_mut_ptr().cast::<f32>(),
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

/// [`matmul`] on raw pointers, `dst` rows `dst_rs` apart (a band of a wider matrix).
///
/// # Safety
/// Every element the sizes and strides reach must be inside its allocation, and nothing else
/// may access `dst`'s elements meanwhile.
#[allow(clippy::too_many_arguments)]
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
    if threads <= 1 || m * n * k < MIN_THREADED {
        // SAFETY: the caller's promise.
        return unsafe { p.tile((0, 0), (m, n)) };
    }
    let (rows, cols) = tiles(m, n, threads);
    let (tm, tn) = (m.div_ceil(rows), n.div_ceil(cols));
    (0..tm * tn).into_par_iter().for_each(|t| {
        // Down a column of tiles first: consecutive tiles read the same columns of rhs.
        let (r0, c0) = ((t % tm) * rows, (t / tm) * cols);
        // SAFETY: the tiles lie inside the product and do not overlap.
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
// SAFETY: the jobs only read lhs and rhs, and each writes a tile of dst no other job touches.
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
        // element it reaches is one the whole product reaches ([`matmul_raw`]'s promise).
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
    let want = threads * TILES_PER_THREAD;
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
                    // SAFETY: same layout; every value is written (or accumulated onto).
                    let dst = unsafe {
                        &mut *(c.as_mut_slice() as *mut [f32] as *mut [MaybeUninit<f32>])
                    };
                    matmul((m, n, k), dst, accumulate, &a, (k, 1), rhs, strides, 2);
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
