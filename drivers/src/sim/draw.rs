//! Whole-number draws whose values the simulator owns.
//!
//! The `rand` crate does not promise the same values across its versions
//! for integer ranges (0.9 changed how `random_range` samples them), and a
//! seed must give the same simulated unit, faults and test data whatever
//! version is in the lock file. So the integer draws of the simulator (and
//! of the studies that place gaps) are made here, from the generator's raw
//! words, with one fixed rule: widening multiply of a uniform word by the
//! range, rejecting the low half's top zone (Lemire's method with rand
//! 0.8's conservative zone, so seeds give what they gave before rand 0.10).
//! The float draws (`random::<f64>()`, `random_range` on floats, the normal
//! distribution) are the same in rand 0.8 and 0.10 and stay with `rand`.

use rand::Rng;

/// Uniform in `lo..hi` (`lo < hi`), from 64-bit words.
pub fn index_in<R: Rng + ?Sized>(rng: &mut R, lo: usize, hi: usize) -> usize {
    assert!(lo < hi, "index_in: empty range {lo}..{hi}");
    let range = (hi - lo) as u64;
    let zone = (range << range.leading_zeros()).wrapping_sub(1);
    loop {
        let m = u128::from(rng.next_u64()) * u128::from(range);
        if (m as u64) <= zone {
            return lo + (m >> 64) as usize;
        }
    }
}

/// Uniform in `lo..=hi` (`lo <= hi`), from 32-bit words.
pub fn byte_in<R: Rng + ?Sized>(rng: &mut R, lo: u8, hi: u8) -> u8 {
    assert!(lo <= hi, "byte_in: empty range {lo}..={hi}");
    let range = u32::from(hi - lo) + 1;
    // Small ranges: reject exactly the words that would bias the result.
    let zone = u32::MAX - (u32::MAX - range + 1) % range;
    loop {
        let m = u64::from(rng.next_u32()) * u64::from(range);
        if (m as u32) <= zone {
            return lo.wrapping_add((m >> 32) as u8);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// The values a seed gave under rand 0.8's `gen_range` (ChaCha8,
    /// seed 7), written down when the simulator moved to rand 0.10.
    #[test]
    fn a_seed_draws_what_it_drew_before() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let idx: Vec<usize> = (0..8).map(|_| index_in(&mut rng, 4, 40)).collect();
        let bytes: Vec<u8> = (0..8).map(|_| byte_in(&mut rng, 1, 255)).collect();
        assert_eq!(idx, INDEX_SEED_7);
        assert_eq!(bytes, BYTES_SEED_7);
    }

    const INDEX_SEED_7: [usize; 8] = [10, 29, 30, 17, 11, 13, 19, 33];
    const BYTES_SEED_7: [u8; 8] = [103, 7, 16, 20, 121, 72, 139, 123];

    #[test]
    fn draws_cover_their_range_and_stay_in_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut seen = [0u32; 36];
        for _ in 0..36_000 {
            let i = index_in(&mut rng, 4, 40);
            assert!((4..40).contains(&i));
            seen[i - 4] += 1;
        }
        // 1000 expected per value; 6 sigma is about 190.
        assert!(seen.iter().all(|&n| (810..1190).contains(&n)), "{seen:?}");
        let mut bytes = [0u32; 256];
        for _ in 0..255_000 {
            bytes[byte_in(&mut rng, 1, 255) as usize] += 1;
        }
        assert_eq!(bytes[0], 0);
        assert!(bytes[1..].iter().all(|&n| (810..1190).contains(&n)), "{:?}", &bytes[1..]);
        assert_eq!(byte_in(&mut rng, 9, 9), 9);
    }
}
