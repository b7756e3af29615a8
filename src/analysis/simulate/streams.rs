//! Random streams: one ChaCha8 generator per simulated component, all keyed by the same seed.
//!
//! The key is four consecutive SplitMix64 outputs of the seed (G. L. Steele, D. Lea,
//! C. H. Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014), written
//! little-endian; the component is selected by the ChaCha stream number (nonce). The layout
//! table is in the parent module's doc. O(1) time and memory per stream.

use std::convert::Infallible;

use rand::rand_core::TryRng;
use rand::{Rng, RngExt, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

/// Stream of the ARMA innovations.
pub(crate) const ARMA_INNOVATIONS: u64 = 1;
/// Stream of the bead's thermal (Brownian) motion.
pub(crate) const BEAD_THERMAL: u64 = 2;
/// Stream of the white detector noise.
pub(crate) const DETECTOR_NOISE: u64 = 3;
/// Stream of the random-walk drift.
pub(crate) const DRIFT_RANDOM_WALK: u64 = 4;
/// First stream of the 1/f drift's OU terms; term j uses `DRIFT_FLICKER_BASE + j`.
pub(crate) const DRIFT_FLICKER_BASE: u64 = 16;

/// One step of SplitMix64: advances `state` and returns the mixed output.
fn splitmix64(state: &mut u64) -> u64 {
    *state = state.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *state;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// The 256-bit ChaCha key derived from a `u64` seed.
fn key_from_seed(seed: u64) -> [u8; 32] {
    let mut state = seed;
    let mut key = [0u8; 32];
    for chunk in key.chunks_exact_mut(8) {
        chunk.copy_from_slice(&splitmix64(&mut state).to_le_bytes());
    }
    key
}

/// Number of `u64` words fetched from ChaCha at a time (2 KiB).
const WORDS: usize = 256;

/// A ChaCha8 generator read in bulk: the same word sequence as `ChaCha8Rng::next_u64`
/// (little-endian pairs of 32-bit words), fetched 2 KiB at a time with `fill_bytes`, which
/// avoids the per-word bookkeeping of the block buffer.
#[derive(Debug, Clone)]
struct BulkChaCha {
    rng: ChaCha8Rng,
    bytes: [u8; 8 * WORDS],
    next: usize,
}

impl TryRng for BulkChaCha {
    type Error = Infallible;

    #[inline]
    fn try_next_u32(&mut self) -> Result<u32, Infallible> {
        // Only the ziggurat's u64 path is used; truncation keeps this well defined anyway.
        Ok(self.try_next_u64()? as u32)
    }

    #[inline]
    fn try_next_u64(&mut self) -> Result<u64, Infallible> {
        if self.next == WORDS {
            self.rng.fill_bytes(&mut self.bytes);
            self.next = 0;
        }
        let i = 8 * self.next;
        self.next += 1;
        let mut word = [0u8; 8];
        word.copy_from_slice(&self.bytes[i..i + 8]);
        Ok(u64::from_le_bytes(word))
    }

    fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Infallible> {
        for chunk in dst.chunks_mut(8) {
            let word = self.try_next_u64()?.to_le_bytes();
            chunk.copy_from_slice(&word[..chunk.len()]);
        }
        Ok(())
    }
}

/// A generator of standard normal deviates for one component.
#[derive(Debug, Clone)]
pub(crate) struct NormalStream {
    rng: BulkChaCha,
}

impl NormalStream {
    /// The generator of component `stream` under `seed`.
    pub(crate) fn new(seed: u64, stream: u64) -> Self {
        let mut rng = ChaCha8Rng::from_seed(key_from_seed(seed));
        rng.set_stream(stream);
        Self {
            rng: BulkChaCha {
                rng,
                bytes: [0; 8 * WORDS],
                next: WORDS,
            },
        }
    }

    /// The next N(0, 1) deviate.
    #[inline]
    pub(crate) fn next(&mut self) -> f64 {
        self.rng.sample(StandardNormal)
    }

    /// Fill `out` with the next N(0, 1) deviates (the same values as repeated `next`).
    #[inline]
    pub(crate) fn fill(&mut self, out: &mut [f64]) {
        for z in out {
            *z = self.rng.sample(StandardNormal);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix64_matches_published_first_outputs_for_seed_zero() {
        // Reference outputs of SplitMix64 from state 0 (as in Vigna's splitmix64.c).
        let mut s = 0u64;
        assert_eq!(splitmix64(&mut s), 0xE220_A839_7B1D_CDAF);
        assert_eq!(splitmix64(&mut s), 0x6E78_9E6A_A1B9_65F4);
        assert_eq!(splitmix64(&mut s), 0x06C4_5D18_8009_454F);
    }

    #[test]
    fn streams_differ_and_repeat() {
        let mut a = NormalStream::new(7, 1);
        let mut b = NormalStream::new(7, 1);
        let mut c = NormalStream::new(7, 2);
        let xa: Vec<f64> = (0..8).map(|_| a.next()).collect();
        let xb: Vec<f64> = (0..8).map(|_| b.next()).collect();
        let xc: Vec<f64> = (0..8).map(|_| c.next()).collect();
        assert_eq!(xa, xb);
        assert_ne!(xa, xc);
    }

    #[test]
    fn bulk_reads_give_the_chacha_word_sequence() {
        let mut direct = ChaCha8Rng::from_seed(key_from_seed(3));
        direct.set_stream(5);
        let mut bulk = NormalStream::new(3, 5).rng;
        for _ in 0..3 * WORDS + 7 {
            assert_eq!(bulk.next_u64(), direct.next_u64());
        }
    }
}
