//! The kernels of the plain convolution's fast path ([`super`]): the geometry of one conv,
//! im2col and its adjoint col2im, the products ([`super::super::gemm`]), the banded forward
//! and the three gradients.
//! Everything here works on plain `f32` slices in NCHW; the ops that wrap them in tensors and
//! autodiff live in the parent module.

use burn::backend::flex::FlexTensor;
use rayon::prelude::*;

use std::cell::Cell;
use std::mem::MaybeUninit;
use std::ops::Range;

use super::super::fused_train::{assume_init, tensor, uninit};
use super::super::gemm::{matmul, matmul_raw};

/// Sizes of one convolution.
#[derive(Debug, Clone, Copy)]
pub(super) struct Geom {
    b: usize,
    cin: usize,
    h: usize,
    w: usize,
    cout: usize,
    k: usize,
    s: usize,
    p: usize,
    ho: usize,
    wo: usize,
}

impl Geom {
    pub(super) fn of(x: &FlexTensor, weight: &FlexTensor, s: usize, p: usize) -> Self {
        let d = x.layout().shape().to_vec();
        let wd = weight.layout().shape().to_vec();
        let (h, w, k) = (d[2], d[3], wd[2]);
        Geom {
            b: d[0],
            cin: d[1],
            h,
            w,
            cout: wd[0],
            k,
            s,
            p,
            ho: (h + 2 * p - k) / s + 1,
            wo: (w + 2 * p - k) / s + 1,
        }
    }

    /// Rows of the im2col matrix, `Cin k k`.
    fn rows(&self) -> usize {
        self.cin * self.k * self.k
    }

    /// Output positions per image, `Ho Wo`.
    fn positions(&self) -> usize {
        self.ho * self.wo
    }

    /// A 1x1 stride-1 conv without padding: the image is its own im2col matrix.
    fn pointwise(&self) -> bool {
        self.k == 1 && self.s == 1 && self.p == 0
    }

    /// Inside-image range of output columns `ow` for kernel column `kw`:
    /// `0 <= ow s + kw - p < w`.
    fn valid_cols(&self, kw: usize) -> (usize, usize) {
        let lo = self.p.saturating_sub(kw).div_ceil(self.s);
        let hi = (self.w + self.p)
            .saturating_sub(kw)
            .div_ceil(self.s)
            .min(self.wo);
        (lo.min(hi), hi)
    }
}

/// Where row `(ci, kh, kw)` of the im2col matrix reads input row `ih` for output row `oh`:
/// output columns `lo..hi` take the input's columns `first, first + s, ...` of its row at
/// `offset`; the others (and every column of a row outside the image) are zero padding.
#[derive(Debug, Clone, Copy)]
struct Span {
    offset: usize,
    lo: usize,
    hi: usize,
    first: usize,
}

/// Calls `f(r, oh, span)` for every row `r` of the im2col matrix and output row `oh` in `ohs`,
/// `span` being `None` where the input row lies in the padding. The one place of the index
/// arithmetic [`im2col`] and [`col2im`] share.
fn for_each_span(g: &Geom, ohs: Range<usize>, mut f: impl FnMut(usize, usize, Option<Span>)) {
    let k = g.k;
    for r in 0..g.rows() {
        let (ci, kh, kw) = (r / (k * k), (r / k) % k, r % k);
        let (lo, hi) = g.valid_cols(kw);
        for oh in ohs.clone() {
            let ih = (oh * g.s + kh) as isize - g.p as isize;
            let inside = ih >= 0 && ih < g.h as isize && lo < hi;
            let span = inside.then(|| Span {
                offset: (ci * g.h + ih as usize) * g.w,
                lo,
                hi,
                first: lo * g.s + kw - g.p,
            });
            f(r, oh, span);
        }
    }
}

/// `col = im2col(x)` of one image: row `(ci, kh, kw)` holds `x[ci, oh s + kh - p, ow s + kw - p]`
/// over the output positions, zero outside the image. Every value of `col` is written.
fn im2col(g: &Geom, x: &[f32], col: &mut [f32]) {
    im2col_band(g, x, 0..g.ho, col)
}

/// [`im2col`] of the output rows `ohs` only: `col` is `[Cin k k, ohs.len() Wo]`.
fn im2col_band(g: &Geom, x: &[f32], ohs: Range<usize>, col: &mut [f32]) {
    let (first_oh, wo) = (ohs.start, g.wo);
    let pos = ohs.len() * wo;
    for_each_span(g, ohs, |r, oh, span| {
        let out = &mut col[r * pos + (oh - first_oh) * wo..][..wo];
        let Some(Span {
            offset,
            lo,
            hi,
            first,
        }) = span
        else {
            out.fill(0.0);
            return;
        };
        let src = &x[offset..][..g.w];
        out[..lo].fill(0.0);
        out[hi..].fill(0.0);
        gather_strided(&mut out[lo..hi], &src[first..], g.s);
    });
}

/// `dx += col2im(dcol)` of one image: the adjoint of [`im2col`].
fn col2im(g: &Geom, dcol: &[f32], dx: &mut [f32]) {
    let (pos, wo) = (g.positions(), g.wo);
    for_each_span(g, 0..g.ho, |r, oh, span| {
        let Some(Span {
            offset,
            lo,
            hi,
            first,
        }) = span
        else {
            return;
        };
        let d = &dcol[r * pos + oh * wo..][lo..hi];
        let dst = &mut dx[offset..][..g.w];
        scatter_add_strided(&mut dst[first..], d, g.s);
    });
}

/// `out[i] = src[i s]`: an im2col row. Stride 1 is a copy; stride 2 (every downsampling conv)
/// has an AVX2 path: as a scalar loop it was 8 % of ca-yolov7-n's inference (session 15).
fn gather_strided(out: &mut [f32], src: &[f32], s: usize) {
    let n = out.len();
    if s == 1 {
        return out.copy_from_slice(&src[..n]);
    }
    if n == 0 {
        return;
    }
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if s == 2 && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        done = unsafe { strided2::gather(out, src) };
    }
    if done < n {
        let src = &src[done * s..=(n - 1) * s];
        for (o, &v) in out[done..].iter_mut().zip(src.iter().step_by(s)) {
            *o = v;
        }
    }
}

/// `dst[i s] += d[i]`: the adjoint of [`gather_strided`], in col2im.
fn scatter_add_strided(dst: &mut [f32], d: &[f32], s: usize) {
    let n = d.len();
    if s == 1 {
        for (o, &v) in dst[..n].iter_mut().zip(d) {
            *o += v;
        }
        return;
    }
    if n == 0 {
        return;
    }
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if s == 2 && std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2, checked just above.
        done = unsafe { strided2::scatter_add(dst, d) };
    }
    if done < n {
        let dst = &mut dst[done * s..=(n - 1) * s];
        for (o, &v) in dst.iter_mut().step_by(s).zip(&d[done..]) {
            *o += v;
        }
    }
}

/// Stride-2 gather and scatter-add, eight values at a time; each returns how many values it
/// did (a multiple of 8), the caller does the rest.
#[cfg(target_arch = "x86_64")]
mod strided2 {
    use std::arch::x86_64::*;

    /// `out[i] = src[2 i]` for the first values of `out` whose 16 source values lie in `src`.
    #[target_feature(enable = "avx2")]
    pub(super) fn gather(out: &mut [f32], src: &[f32]) -> usize {
        let mut i = 0;
        while i + 8 <= out.len() && 2 * i + 16 <= src.len() {
            // SAFETY: src[2i..2i + 16] and out[i..i + 8] are inside the slices (loop bounds).
            unsafe {
                let a = _mm256_loadu_ps(src.as_ptr().add(2 * i));
                let b = _mm256_loadu_ps(src.as_ptr().add(2 * i + 8));
                // Per 128-bit lane [a0 a2 b0 b2 | a4 a6 b4 b6], then the 64-bit pairs
                // reordered to [a0 a2 a4 a6 b0 b2 b4 b6].
                let even = _mm256_shuffle_ps::<0b10_00_10_00>(a, b);
                let even = _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(
                    _mm256_castps_pd(even),
                ));
                _mm256_storeu_ps(out.as_mut_ptr().add(i), even);
            }
            i += 8;
        }
        i
    }

    /// `dst[2 i] += d[i]` for the first values of `d` whose 16 destination values lie in
    /// `dst`; the odd values of `dst` are left as they were, bit for bit.
    #[target_feature(enable = "avx2")]
    pub(super) fn scatter_add(dst: &mut [f32], d: &[f32]) -> usize {
        let mut i = 0;
        while i + 8 <= d.len() && 2 * i + 16 <= dst.len() {
            // SAFETY: dst[2i..2i + 16] and d[i..i + 8] are inside the slices (loop bounds).
            unsafe {
                let v = _mm256_loadu_ps(d.as_ptr().add(i));
                // [d0 d1 d4 d5 | d2 d3 d6 d7], so the lane-wise unpacks give
                // [d0 _ d1 _ d2 _ d3 _] and [d4 _ d5 _ d6 _ d7 _].
                let v =
                    _mm256_castpd_ps(_mm256_permute4x64_pd::<0b11_01_10_00>(_mm256_castps_pd(v)));
                let zero = _mm256_setzero_ps();
                let (lo, hi) = (_mm256_unpacklo_ps(v, zero), _mm256_unpackhi_ps(v, zero));
                let p = dst.as_mut_ptr().add(2 * i);
                let (a, b) = (_mm256_loadu_ps(p), _mm256_loadu_ps(p.add(8)));
                // Only the even values take the sum.
                let a = _mm256_blend_ps::<0b0101_0101>(a, _mm256_add_ps(a, lo));
                let b = _mm256_blend_ps::<0b0101_0101>(b, _mm256_add_ps(b, hi));
                _mm256_storeu_ps(p, a);
                _mm256_storeu_ps(p.add(8), b);
            }
            i += 8;
        }
        i
    }
}

/// A written buffer as [`matmul`]'s destination.
fn init(v: &mut [f32]) -> &mut [MaybeUninit<f32>] {
    // SAFETY: same layout; what is stored through the view is always a written f32.
    unsafe { &mut *(v as *mut [f32] as *mut [MaybeUninit<f32>]) }
}

thread_local! {
    /// Each thread's im2col buffer, kept from conv to conv and step to step.
    static SCRATCH: Cell<Vec<f32>> = const { Cell::new(Vec::new()) };
}

/// Runs `f` on `n` values of the thread's kept buffer (contents left by earlier use): a
/// fresh buffer per image was zero-filled every time, 8 % of ca-yolov7-n's step in memset.
/// Re-entry (a job stolen while gemm waits) finds the slot empty and uses a buffer of its own.
fn with_scratch<R>(n: usize, f: impl FnOnce(&mut [f32]) -> R) -> R {
    let mut buf = SCRATCH.take();
    if buf.len() < n {
        buf.resize(n, 0.0);
    }
    let r = f(&mut buf[..n]);
    let other = SCRATCH.take();
    SCRATCH.set(if other.len() > buf.len() { other } else { buf });
    r
}

/// Runs `f` on `im2col(xb)` of one image: `xb` itself for a 1x1 stride-1 conv, else the
/// thread's scratch buffer filled by [`im2col`].
fn with_col<R>(g: &Geom, xb: &[f32], f: impl FnOnce(&[f32]) -> R) -> R {
    if g.pointwise() {
        return f(xb);
    }
    with_scratch(g.rows() * g.positions(), |col| {
        im2col(g, xb, col);
        f(col)
    })
}

/// Threads inside one product: the pool's when images are too few to share out.
fn inner_threads(images: usize) -> usize {
    let pool = rayon::current_num_threads();
    if images >= pool { 1 } else { pool }
}

/// What runs on each output channel's values once its product is done: `post(co, values)`.
pub(super) type Post<'a> = &'a (dyn Fn(usize, &mut [f32]) + Sync);

/// `y[b] = W im2col(x[b]) + bias`.
pub(super) fn forward(g: &Geom, x: &[f32], w: &[f32], bias: &[f32]) -> FlexTensor {
    forward_then(g, x, w, bias, None)
}

/// Bytes of one band's im2col matrix that stay in a core's L2 cache (Zen 3 has 512 KiB, most
/// recent Intel cores 1-2 MiB) beside the GEMM's packed panels.
const BAND_BYTES: usize = 256 << 10;

/// [`forward`], then `post` on each output channel's values while they are in cache.
///
/// Each image's output rows are cut into bands, one job per band: its own im2col (small
/// enough to stay in cache, [`BAND_BYTES`]), a one-thread product, `post`. Against a
/// whole-image im2col and one threaded GEMM per image this forks once per conv, threads the
/// im2col and reads the im2col matrix from cache instead of memory.
pub(super) fn forward_then(
    g: &Geom,
    x: &[f32],
    w: &[f32],
    bias: &[f32],
    post: Option<Post>,
) -> FlexTensor {
    // A zero bias (every conv before a BN) is not written first: the product alone writes
    // every value, a pass over the output saved.
    let bias = bias.iter().any(|&b| b != 0.0).then_some(bias);
    let (rows, pos) = (g.rows(), g.positions());
    let for_threads = rayon::current_num_threads().div_ceil(g.b);
    let for_cache = if g.pointwise() {
        1
    } else {
        (rows * pos * std::mem::size_of::<f32>()).div_ceil(BAND_BYTES)
    };
    let bands = for_threads.max(for_cache).clamp(1, g.ho.max(1));
    let image = g.cin * g.h * g.w;
    let mut y = uninit(g.b * g.cout * pos);
    let out = SendPtr(y.as_mut_ptr().cast::<f32>());
    (0..g.b * bands).into_par_iter().for_each(|job| {
        let (b, band) = (job / bands, job % bands);
        let ohs = band * g.ho / bands..(band + 1) * g.ho / bands;
        let (p0, n) = (ohs.start * g.wo, ohs.len() * g.wo);
        if n == 0 {
            return;
        }
        let xb = &x[b * image..][..image];
        // SAFETY: the band's values y[b, co, p0..p0 + n] (every co) lie inside y and are
        // written by this job alone: bands and images do not overlap.
        let yb = unsafe { out.get().add(b * g.cout * pos + p0) };
        for (co, &v) in bias.unwrap_or_default().iter().enumerate() {
            // SAFETY: as above; the product accumulates onto these bias values.
            unsafe { std::slice::from_raw_parts_mut(yb.add(co * pos), n) }.fill(v);
        }
        // SAFETY: W is cout x rows; col is rows x n (its rows `col_rs` apart) inside its
        // slice; yb's rows are `pos` apart inside y (above).
        let product = |col: &[f32], col_rs: usize| unsafe {
            assert!(col.len() >= (rows - 1) * col_rs + n);
            matmul_raw(
                (g.cout, n, rows),
                yb,
                pos,
                bias.is_some(),
                w.as_ptr(),
                (rows, 1),
                col.as_ptr(),
                (col_rs, 1),
                1,
            )
        };
        if g.pointwise() {
            product(&xb[p0..], pos);
        } else {
            with_scratch(rows * n, |col| {
                im2col_band(g, xb, ohs.clone(), col);
                product(col, n)
            });
        }
        if let Some(post) = post {
            for co in 0..g.cout {
                // SAFETY: the band's row of channel co, written above and this job's alone.
                post(co, unsafe {
                    std::slice::from_raw_parts_mut(yb.add(co * pos), n)
                });
            }
        }
    });
    // SAFETY: the bands cover every output row of every image, and each band's product
    // wrote its values (onto its bias values, when there is a bias).
    tensor(unsafe { assume_init(y) }, vec![g.b, g.cout, g.ho, g.wo])
}

/// A pointer the banded jobs share, each writing its own elements.
#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: used only where each job writes elements no other job touches.
unsafe impl Send for SendPtr {}
// SAFETY: as for Send: shared between jobs that write disjoint elements and read none.
unsafe impl Sync for SendPtr {}

impl SendPtr {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper).
    fn get(self) -> *mut f32 {
        self.0
    }
}

/// `dbias[co] = sum over images and positions of dy[b, co]`.
pub(super) fn bias_grad(g: &Geom, dy: &[f32]) -> FlexTensor {
    let pos = g.positions();
    let db: Vec<f32> = (0..g.cout)
        .into_par_iter()
        .map(|co| {
            (0..g.b)
                .map(|b| {
                    dy[(b * g.cout + co) * pos..][..pos]
                        .iter()
                        .map(|&v| v as f64)
                        .sum::<f64>()
                })
                .sum::<f64>() as f32
        })
        .collect();
    tensor(db, vec![g.cout])
}

/// `dW = sum_b dy[b] im2col(x[b])ᵀ`: per-thread partial sums, then their total.
pub(super) fn weight_grad(g: &Geom, x: &[f32], dy: &[f32]) -> FlexTensor {
    let (rows, pos) = (g.rows(), g.positions());
    let threads = inner_threads(g.b);
    let dw = x
        .par_chunks(g.cin * g.h * g.w)
        .zip(dy.par_chunks(g.cout * pos))
        .fold(
            || vec![0.0f32; g.cout * rows],
            |mut dw, (xb, dyb)| {
                with_col(g, xb, |col| {
                    matmul(
                        (g.cout, rows, pos),
                        init(&mut dw),
                        true,
                        dyb,
                        (pos, 1),
                        col,
                        (1, pos),
                        threads,
                    )
                });
                dw
            },
        )
        .reduce_with(|mut a, b| {
            a.iter_mut().zip(&b).for_each(|(p, q)| *p += q);
            a
        })
        .unwrap_or_else(|| vec![0.0; g.cout * rows]);
    tensor(dw, vec![g.cout, g.cin, g.k, g.k])
}

/// `dx[b] = col2im(Wᵀ dy[b])`, images in parallel.
pub(super) fn input_grad(g: &Geom, w: &[f32], dy: &[f32]) -> FlexTensor {
    let (rows, pos) = (g.rows(), g.positions());
    let threads = inner_threads(g.b);
    let n = g.b * g.cin * g.h * g.w;
    let product = |dst: &mut [MaybeUninit<f32>], dyb: &[f32]| {
        matmul(
            (rows, pos, g.cout),
            dst,
            false,
            w,
            (1, rows),
            dyb,
            (pos, 1),
            threads,
        )
    };
    if g.pointwise() {
        // dx is the product itself, every value written.
        let mut dx = uninit(n);
        dx.par_chunks_mut(g.cin * g.h * g.w)
            .zip(dy.par_chunks(g.cout * pos))
            .for_each(|(dxb, dyb)| product(dxb, dyb));
        // SAFETY: each image's product wrote its rows x positions = Cin H W values.
        return tensor(unsafe { assume_init(dx) }, vec![g.b, g.cin, g.h, g.w]);
    }
    // col2im adds overlapping windows (and skips the padding): dx starts at zero.
    let mut dx = vec![0.0f32; n];
    dx.par_chunks_mut(g.cin * g.h * g.w)
        .zip(dy.par_chunks(g.cout * pos))
        .for_each(|(dxb, dyb)| {
            with_scratch(rows * pos, |dcol| {
                product(init(dcol), dyb);
                col2im(g, dcol, dxb);
            })
        });
    tensor(dx, vec![g.b, g.cin, g.h, g.w])
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The AVX2 stride-2 paths against the plain loops, at every length around their blocks
    /// of 8 and with source rows a little longer than needed (as im2col passes them).
    #[test]
    fn strided_gather_and_scatter_match_the_plain_loops() {
        for s in 1..=3 {
            for n in 0..40 {
                for extra in 0..3 {
                    let len = if n == 0 {
                        extra
                    } else {
                        (n - 1) * s + 1 + extra
                    };
                    let src: Vec<f32> = (0..len).map(|i| i as f32 * 0.5 - 3.0).collect();
                    let mut out = vec![f32::NAN; n];
                    gather_strided(&mut out, &src, s);
                    let want: Vec<f32> = (0..n).map(|i| src[i * s]).collect();
                    assert_eq!(out, want, "gather s={s} n={n} extra={extra}");

                    let d: Vec<f32> = (0..n).map(|i| 1.0 + i as f32).collect();
                    let mut dst: Vec<f32> = (0..len)
                        .map(|i| if i % 2 == 1 { -0.0 } else { i as f32 })
                        .collect();
                    let mut want = dst.clone();
                    for i in 0..n {
                        want[i * s] += d[i];
                    }
                    scatter_add_strided(&mut dst, &d, s);
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&dst), bits(&want), "scatter s={s} n={n} extra={extra}");
                }
            }
        }
    }
}
