//! Cheap hashed noise for the v2 renderer: a 32-bit integer hash, smooth value noise and
//! two-octave fractal noise. Several times cheaper than v1's SplitMix64-based noise, which
//! matters at 12-18 megapixels per panorama (v1 keeps its own, so its bytes never change).

/// Hash of (seed, x, y) to [0, 1).
#[inline]
pub(super) fn hash(seed: u64, x: i32, y: i32) -> f32 {
    let s = (seed ^ (seed >> 32)) as u32;
    let mut h = s ^ (x as u32).wrapping_mul(0x27D4_EB2D) ^ (y as u32).wrapping_mul(0x1656_67B1);
    h ^= h >> 15;
    h = h.wrapping_mul(0x2C1B_3C6D);
    h ^= h >> 12;
    h = h.wrapping_mul(0x297A_2D39);
    h ^= h >> 15;
    (h >> 8) as f32 * (1.0 / 16_777_216.0)
}

/// Smooth value noise in [0, 1) with lattice spacing 1.
#[inline]
pub(super) fn noise(seed: u64, x: f32, y: f32) -> f32 {
    // floor without a libm call (inputs stay far inside i32).
    let (xt, yt) = (x as i32 as f32, y as i32 as f32);
    let x0 = if xt > x { xt - 1.0 } else { xt };
    let y0 = if yt > y { yt - 1.0 } else { yt };
    let (fx, fy) = (x - x0, y - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (xi, yi) = (x0 as i32, y0 as i32);
    let a = hash(seed, xi, yi);
    let b = hash(seed, xi.wrapping_add(1), yi);
    let c = hash(seed, xi, yi.wrapping_add(1));
    let d = hash(seed, xi.wrapping_add(1), yi.wrapping_add(1));
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

/// Two-octave fractal noise in [0, 1) at feature size `scale`.
#[inline]
pub(super) fn fbm(seed: u64, x: f32, y: f32, scale: f32) -> f32 {
    let (u, v) = (x / scale, y / scale);
    let n1 = noise(seed, u, v);
    let n2 = noise(seed ^ 0xABCD, u * 2.0 + 17.3, v * 2.0 - 5.1);
    (n1 * 0.67 + n2 * 0.33).clamp(0.0, 0.9999)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_smooth_bounded_and_seeded() {
        let mut sum = 0.0;
        for i in 0..1000 {
            let (x, y) = (i as f32 * 0.37, i as f32 * 0.11 - 50.0);
            let n = noise(3, x, y);
            assert!((0.0..1.0).contains(&n));
            assert!(
                (noise(3, x + 0.01, y) - n).abs() < 0.05,
                "not smooth at {x}"
            );
            sum += n;
        }
        assert!((sum / 1000.0 - 0.5).abs() < 0.08, "mean {}", sum / 1000.0);
        assert_ne!(hash(1, 5, 5), hash(2, 5, 5));
        assert_eq!(fbm(9, 1.5, 2.5, 3.0), fbm(9, 1.5, 2.5, 3.0));
    }
}
