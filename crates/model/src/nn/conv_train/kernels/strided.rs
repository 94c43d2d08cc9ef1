//! Strided gather and scatter-add for im2col's rows and col2im's adjoint: stride 1 as slice
//! copies, stride 2 in AVX2 where the CPU has it, any other stride as plain loops.

/// `out[i] = src[i s]`: an im2col row. Stride 1 is a copy; stride 2 (every downsampling conv)
/// has an AVX2 path: as a scalar loop it was 8 % of ca-yolov7-n's inference (session 15).
pub(super) fn gather_strided(out: &mut [f32], src: &[f32], s: usize) {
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
pub(super) fn scatter_add_strided(dst: &mut [f32], d: &[f32], s: usize) {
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
