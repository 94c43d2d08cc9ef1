//! Seeds derived from (seed, epoch, index), so each sample's randomness is fixed by its
//! identity and not by which thread builds it or in which order.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

pub use citrus_core::hash::splitmix64;

/// Seed for stream `parts` under `seed` (order matters).
pub fn derive_seed(seed: u64, parts: &[u64]) -> u64 {
    parts
        .iter()
        .fold(splitmix64(seed), |h, &p| splitmix64(h ^ splitmix64(p)))
}

/// A ChaCha8 RNG for (seed, parts...).
pub fn rng_for(seed: u64, parts: &[u64]) -> ChaCha8Rng {
    ChaCha8Rng::seed_from_u64(derive_seed(seed, parts))
}

/// Fisher-Yates shuffle written out so the permutation for a seed never changes with a
/// `rand` upgrade (reproducible runs across versions).
pub fn shuffle<T>(v: &mut [T], rng: &mut ChaCha8Rng) {
    use rand::RngCore;
    for i in (1..v.len()).rev() {
        let j = (rng.next_u64() % (i as u64 + 1)) as usize;
        v.swap(i, j);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn streams_differ_and_repeat() {
        assert_eq!(derive_seed(1, &[2, 3]), derive_seed(1, &[2, 3]));
        assert_ne!(derive_seed(1, &[2, 3]), derive_seed(1, &[3, 2]));
        assert_ne!(derive_seed(1, &[2, 3]), derive_seed(2, &[2, 3]));
        let mut a: Vec<u32> = (0..50).collect();
        shuffle(&mut a, &mut rng_for(5, &[0]));
        let mut b: Vec<u32> = (0..50).collect();
        shuffle(&mut b, &mut rng_for(5, &[0]));
        assert_eq!(a, b);
        assert_ne!(a, (0..50).collect::<Vec<_>>());
        a.sort();
        assert_eq!(a, (0..50).collect::<Vec<_>>());
    }
}
