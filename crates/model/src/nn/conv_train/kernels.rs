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
use super::super::gemm::{Dst, extent, matmul, matmul_raw};

mod strided;
use strided::{gather_strided, scatter_add_strided};

/// Sizes of one convolution, checked once by [`Geom::new`] and trusted by the kernels: every
/// dimension is positive, and every buffer size (so every index into one) the kernels compute
/// fits `usize`. The fields are private to this module, so no other `Geom` exists.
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
    /// [`Geom::new`] of the tensors' shapes.
    pub(super) fn of(x: &FlexTensor, weight: &FlexTensor, s: usize, p: usize) -> Self {
        Geom::new(x.layout().shape(), weight.layout().shape(), s, p)
    }

    /// The geometry of `x: [B, Cin, H, W]` convolved with `weight: [Cout, Cin, k, k]`, stride
    /// `s` and padding `p` on every side.
    ///
    /// # Panics
    /// Where the shapes do not make that convolution (ranks other than 4, a kernel that is not
    /// square, the weight's input channels not `x`'s), a dimension is 0, `s` is 0, the kernel
    /// is larger than the padded input, or a size the kernels use (input, weight, output, the
    /// im2col matrix in bytes, the padded input) overflows.
    pub(super) fn new(x: &[usize], weight: &[usize], s: usize, p: usize) -> Self {
        let &[b, cin, h, w] = x else {
            panic!("conv2d: the input must be [B, Cin, H, W], got shape {x:?}")
        };
        let &[cout, wcin, k, kw] = weight else {
            panic!("conv2d: the weight must be [Cout, Cin, k, k], got shape {weight:?}")
        };
        assert!(
            k == kw,
            "conv2d: the kernel must be square, got weight shape {weight:?}"
        );
        assert!(
            wcin == cin,
            "conv2d: the weight {weight:?} takes {wcin} input channels, the input {x:?} has {cin}"
        );
        assert!(
            x.iter().chain(weight).all(|&d| d > 0),
            "conv2d: empty input {x:?} or weight {weight:?}"
        );
        assert!(s > 0, "conv2d: the stride must be positive");
        let out = |len: usize| {
            let padded = p
                .checked_mul(2)
                .and_then(|pp| len.checked_add(pp))
                .filter(|&v| v <= isize::MAX as usize)
                .unwrap_or_else(|| panic!("conv2d: input side {len} with padding {p} overflows"));
            assert!(
                padded >= k,
                "conv2d: kernel {k} larger than the padded input ({len} + 2 x {p})"
            );
            (padded - k) / s + 1
        };
        let (ho, wo) = (out(h), out(w));
        let sizes: [(&str, &[usize]); 4] = [
            ("the input", &[b, cin, h, w]),
            ("the weight", &[cout, cin, k, k]),
            ("the output", &[b, cout, ho, wo]),
            (
                "the im2col matrix",
                &[cin, k, k, ho, wo, std::mem::size_of::<f32>()],
            ),
        ];
        for (what, dims) in sizes {
            let fits = dims.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
            assert!(
                fits.is_some(),
                "conv2d: {what} ({dims:?}) overflows usize (input {x:?}, weight {weight:?}, \
                 stride {s}, padding {p})"
            );
        }
        Geom {
            b,
            cin,
            h,
            w,
            cout,
            k,
            s,
            p,
            ho,
            wo,
        }
    }

    /// Checks that `shape` is `[Cout]`: one value per output channel (the bias, BN's
    /// parameters).
    ///
    /// # Panics
    /// Where it is not, naming `what`.
    pub(super) fn check_per_channel(&self, what: &str, shape: &[usize]) {
        assert!(
            shape == [self.cout],
            "conv2d: {what} must be [{}] (one value per output channel), got shape {shape:?}",
            self.cout
        );
    }

    /// Values of one input image, `Cin H W`.
    fn image(&self) -> usize {
        self.cin * self.h * self.w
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
///
/// # Panics
/// Where the slices' lengths are not `g`'s (`x`: `B Cin H W`, `w`: `Cout Cin k k`, `bias`:
/// `Cout`).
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
    let (rows, pos) = (g.rows(), g.positions());
    let image = g.image();
    // What the product below reads unchecked: W as Cout x rows, each image's Cin H W values,
    // one bias value per output channel.
    assert_eq!(x.len(), g.b * image, "conv2d: input values for {g:?}");
    assert_eq!(w.len(), g.cout * rows, "conv2d: weight values for {g:?}");
    assert_eq!(bias.len(), g.cout, "conv2d: bias values for {g:?}");
    // A zero bias (every conv before a BN) is not written first: the product alone writes
    // every value, a pass over the output saved.
    let bias = bias.iter().any(|&b| b != 0.0).then_some(bias);
    let for_threads = rayon::current_num_threads().div_ceil(g.b);
    let for_cache = if g.pointwise() {
        1
    } else {
        (rows * pos * std::mem::size_of::<f32>()).div_ceil(BAND_BYTES)
    };
    let bands = for_threads.max(for_cache).clamp(1, g.ho);
    let mut y = uninit(g.b * g.cout * pos);
    let out = SendPtr(y.as_mut_ptr());
    (0..g.b * bands).into_par_iter().for_each(|job| {
        let (b, band) = (job / bands, job % bands);
        let ohs = band_rows(band, bands, g.ho);
        let (p0, n) = (ohs.start * g.wo, ohs.len() * g.wo);
        if n == 0 {
            return;
        }
        let xb = &x[b * image..][..image];
        // SAFETY: b < B and p0 + n <= Ho Wo, so the band's values y[b, co, p0..p0 + n]
        // (every co) lie inside y; they are touched by this job alone: bands and images do
        // not overlap.
        let yb = unsafe { out.get().add(b * g.cout * pos + p0) };
        for (co, &v) in bias.unwrap_or_default().iter().enumerate() {
            // SAFETY: co < Cout (bias has Cout values, asserted), so the band's row of channel
            // co lies inside y and is this job's alone (above); a MaybeUninit view, written
            // here before the product accumulates onto it.
            unsafe { std::slice::from_raw_parts_mut(yb.add(co * pos), n) }
                .fill(MaybeUninit::new(v));
        }
        let product = |col: &[f32], col_rs: usize| {
            // The rows x n im2col band, its rows col_rs apart, inside its slice.
            assert!(col.len() >= extent("im2col", rows, n, (col_rs, 1)));
            // SAFETY: W is Cout x rows inside w (asserted above), col's band inside col
            // (asserted just now); yb's Cout x n block, rows Ho Wo apart, is inside y and this
            // job's alone (above); the strides are lengths of allocations, within isize; the
            // product reads the block only with a bias, whose values were written just above.
            unsafe {
                matmul_raw(
                    (g.cout, n, rows),
                    yb.cast::<f32>(),
                    pos,
                    bias.is_some(),
                    w.as_ptr(),
                    (rows, 1),
                    col.as_ptr(),
                    (col_rs, 1),
                    1,
                )
            }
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
                // SAFETY: the band's row of channel co: inside y, this job's alone (above),
                // and every value written by the product.
                post(co, unsafe {
                    std::slice::from_raw_parts_mut(yb.add(co * pos).cast::<f32>(), n)
                });
            }
        }
    });
    // SAFETY: the bands cover every output row of every image ([`band_rows`]), and each
    // band's product wrote its Cout x n values (onto its bias values, when there is a bias).
    tensor(unsafe { assume_init(y) }, vec![g.b, g.cout, g.ho, g.wo])
}

/// Output rows `band Ho / bands..(band + 1) Ho / bands` of band `band < bands`: the bands
/// cover `0..Ho` in order. In u128, so the products never wrap (where they could, a band
/// would come out empty and its rows unwritten).
fn band_rows(band: usize, bands: usize, ho: usize) -> Range<usize> {
    let at = |band: usize| (band as u128 * ho as u128 / bands as u128) as usize;
    at(band)..at(band + 1)
}

/// A pointer to the output the banded jobs share, each touching its own elements.
#[derive(Clone, Copy)]
struct SendPtr(*mut MaybeUninit<f32>);
// SAFETY: used only where each job reads and writes elements no other job touches.
unsafe impl Send for SendPtr {}
// SAFETY: as for Send: shared between jobs that each read and write only their own elements.
unsafe impl Sync for SendPtr {}

impl SendPtr {
    /// The pointer (a method, so closures capture the whole `Sync` wrapper).
    fn get(self) -> *mut MaybeUninit<f32> {
        self.0
    }
}

/// `dbias[co] = sum over images and positions of dy[b, co]`.
pub(super) fn bias_grad(g: &Geom, dy: &[f32]) -> FlexTensor {
    let pos = g.positions();
    assert_eq!(
        dy.len(),
        g.b * g.cout * pos,
        "conv2d: output gradient for {g:?}"
    );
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
    assert_eq!(x.len(), g.b * g.image(), "conv2d: input values for {g:?}");
    assert_eq!(
        dy.len(),
        g.b * g.cout * pos,
        "conv2d: output gradient for {g:?}"
    );
    let threads = inner_threads(g.b);
    let dw = x
        .par_chunks(g.image())
        .zip(dy.par_chunks(g.cout * pos))
        .fold(
            || vec![0.0f32; g.cout * rows],
            |mut dw, (xb, dyb)| {
                with_col(g, xb, |col| {
                    matmul(
                        (g.cout, rows, pos),
                        Dst::Add(&mut dw),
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
    // Each image's product writes its whole dx below only if dy has every image's values.
    assert_eq!(w.len(), g.cout * rows, "conv2d: weight values for {g:?}");
    assert_eq!(
        dy.len(),
        g.b * g.cout * pos,
        "conv2d: output gradient for {g:?}"
    );
    let threads = inner_threads(g.b);
    let n = g.b * g.image();
    let product = |dst: Dst<'_>, dyb: &[f32]| {
        matmul(
            (rows, pos, g.cout),
            dst,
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
        dx.par_chunks_mut(g.image())
            .zip(dy.par_chunks(g.cout * pos))
            .for_each(|(dxb, dyb)| product(Dst::Write(dxb), dyb));
        // SAFETY: dx and dy hold B images each (dy's length asserted), so every chunk of dx
        // meets one of dy; each image's product wrote its rows x positions = Cin H W values
        // (a 1x1 stride-1 conv: rows Cin, positions H W), the whole chunk.
        return tensor(unsafe { assume_init(dx) }, vec![g.b, g.cin, g.h, g.w]);
    }
    // col2im adds overlapping windows (and skips the padding): dx starts at zero.
    let mut dx = vec![0.0f32; n];
    dx.par_chunks_mut(g.image())
        .zip(dy.par_chunks(g.cout * pos))
        .for_each(|(dxb, dyb)| {
            with_scratch(rows * pos, |dcol| {
                product(Dst::Overwrite(dcol), dyb);
                col2im(g, dcol, dxb);
            })
        });
    tensor(dx, vec![g.b, g.cin, g.h, g.w])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    #[should_panic(expected = "the weight must be [Cout, Cin, k, k], got shape [4, 3, 3]")]
    fn geom_refuses_other_ranks() {
        Geom::new(&[1, 3, 8, 8], &[4, 3, 3], 1, 1);
    }

    #[test]
    #[should_panic(expected = "empty input [0, 3, 8, 8]")]
    fn geom_refuses_empty_dimensions() {
        Geom::new(&[0, 3, 8, 8], &[4, 3, 3, 3], 1, 1);
    }

    #[test]
    #[should_panic(expected = "the input ([8589934592, 8589934592, 1, 1]) overflows usize")]
    fn geom_refuses_sizes_that_overflow() {
        Geom::new(&[1 << 33, 1 << 33, 1, 1], &[1, 1 << 33, 1, 1], 1, 0);
    }

    #[test]
    #[should_panic(expected = "with padding 4611686018427387904 overflows")]
    fn geom_refuses_padding_that_overflows() {
        Geom::new(&[1, 1, 1, 1], &[1, 1, 1, 1], 1, 1 << 62);
    }

    #[test]
    #[should_panic(expected = "the output ([1, 1, 4294967297, 4294967297]) overflows usize")]
    fn geom_refuses_outputs_that_overflow() {
        // A 1x1 input padded to 2^32 + 1 on each side: the output's 2^64 positions overflow.
        Geom::new(&[1, 1, 1, 1], &[1, 1, 1, 1], 1, 1 << 31);
    }

    #[test]
    fn geom_of_a_plain_conv() {
        let g = Geom::new(&[2, 3, 13, 12], &[4, 3, 3, 3], 2, 1);
        assert_eq!((g.ho, g.wo, g.rows(), g.positions()), (7, 6, 27, 42));
        g.check_per_channel("bias", &[4]);
    }

    /// The bands cover every output row in order, as `band Ho / bands` did in usize.
    #[test]
    fn bands_cover_the_output_rows() {
        for ho in 1..40 {
            for bands in 1..=ho {
                let mut next = 0;
                for band in 0..bands {
                    let r = band_rows(band, bands, ho);
                    assert_eq!(r, band * ho / bands..(band + 1) * ho / bands);
                    assert_eq!(r.start, next);
                    next = r.end;
                }
                assert_eq!(next, ho);
            }
        }
        let big = usize::MAX / 2;
        assert_eq!(band_rows(big - 1, big, big), big - 1..big);
    }
}
