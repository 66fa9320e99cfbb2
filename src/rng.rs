//! The one random-number generator of trial code, and seed derivation.
//!
//! A trial's seed is a stable function of the master seed, the cell's canonical
//! parameter key and the replicate index. It never depends on the cell's
//! position, the thread count, the shard or the order of work. The hash is
//! FNV-1a over the key bytes followed by SplitMix64 finalisers (Steele, Lea and
//! Flood 2014), both fixed here so that seeds are stable across platforms and
//! versions; `tests` pin a few seed vectors.

use rand::SeedableRng;

/// The generator used by every engine: PCG-64 with a 128-bit multiplicative
/// congruential state (O'Neill 2014). Fast, small, and good enough for
/// Monte Carlo work.
pub type TrialRng = rand_pcg::Pcg64Mcg;

/// SplitMix64 finaliser: a bijective 64-bit mixer.
#[inline]
pub fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// FNV-1a, 64 bit, over bytes.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The seed of one trial.
pub fn trial_seed(master: u64, cell_key: &str, replicate: u64) -> u64 {
    let cell = splitmix64(master ^ splitmix64(fnv1a64(cell_key.as_bytes())));
    splitmix64(cell ^ splitmix64(replicate.wrapping_add(0x632B_E59B_D9B4_E019)))
}

/// A generator for one trial.
pub fn trial_rng(seed: u64) -> TrialRng {
    TrialRng::seed_from_u64(seed)
}

/// A uniform variate on (0, 1], from the top 53 bits of one draw.
#[inline]
pub fn open01<R: rand::RngCore>(rng: &mut R) -> f64 {
    ((rng.next_u64() >> 11) + 1) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

/// A uniform variate on [0, 1), from the top 53 bits of one draw.
#[inline]
pub fn unit01<R: rand::RngCore>(rng: &mut R) -> f64 {
    (rng.next_u64() >> 11) as f64 * (1.0 / 9_007_199_254_740_992.0)
}

/// An exponential variate with the given rate (`rate > 0`).
#[inline]
pub fn exp_rate<R: rand::RngCore>(rng: &mut R, rate: f64) -> f64 {
    -open01(rng).ln() / rate
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::RngCore;

    #[test]
    fn seed_vectors_are_pinned() {
        // Changing these breaks reproducibility of every stored result.
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
        let s = trial_seed(42, "", 0);
        assert_eq!(s, trial_seed(42, "", 0));
        assert_ne!(s, trial_seed(42, "", 1));
        assert_ne!(s, trial_seed(43, "", 0));
        assert_ne!(s, trial_seed(42, "init.N=100", 0));
        let mut rng = trial_rng(s);
        let first = rng.next_u64();
        let mut again = trial_rng(s);
        assert_eq!(first, again.next_u64());
    }

    #[test]
    fn uniforms_are_in_range() {
        let mut rng = trial_rng(1);
        for _ in 0..10_000 {
            let u = open01(&mut rng);
            assert!(u > 0.0 && u <= 1.0);
            let v = unit01(&mut rng);
            assert!((0.0..1.0).contains(&v));
        }
    }
}
