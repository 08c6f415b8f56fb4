//! A small seeded generator so firmware, tests and training runs are reproducible.
//!
//! SplitMix64 (Steele, Lea & Flood, 2014): 8 bytes of state, one multiply-xorshift chain per
//! draw, passes BigCrush. It implements `rand_core`'s `TryRng` (hence `Rng`), so any
//! `rand_core` consumer can use it; the helpers below are what the crate itself needs.

use core::convert::Infallible;
use rand_core::Rng;

/// Seeded 64-bit generator (SplitMix64).
#[derive(Clone, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SplitMix64 {
    state: u64,
}

const GOLDEN: u64 = 0x9E37_79B9_7F4A_7C15;

impl SplitMix64 {
    /// A generator whose whole output is fixed by `seed`.
    pub const fn new(seed: u64) -> Self {
        Self { state: seed }
    }

    /// An independent generator for sub-stream `stream` of this seed (e.g. one per episode).
    pub fn fork(&self, stream: u64) -> Self {
        let mut g = Self::new(self.state ^ mix(stream.wrapping_add(1).wrapping_mul(GOLDEN)));
        g.next();
        g
    }

    /// Next 64 random bits (an endless stream, so not an `Iterator`).
    #[inline]
    #[allow(clippy::should_implement_trait)]
    pub fn next(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN);
        mix(self.state)
    }

    /// Uniform in `[0, 1)` with 53 random bits.
    #[inline]
    pub fn unit_f64(&mut self) -> f64 {
        (self.next() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[0, 1)` with 24 random bits.
    #[inline]
    pub fn unit_f32(&mut self) -> f32 {
        (self.next() >> 40) as f32 * (1.0 / (1u32 << 24) as f32)
    }

    /// Uniform in `[lo, hi)`.
    #[inline]
    pub fn uniform(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit_f64()
    }

    /// Uniform integer in `0..n` (`n > 0`; 0 for `n = 0`), see [`below`].
    pub fn below(&mut self, n: u64) -> u64 {
        below(self, n)
    }
}

/// Uniform integer in `0..n` (`n > 0`; 0 for `n = 0`) from any generator, by Lemire's
/// multiply-shift with rejection: one `next_u64` per try.
pub fn below<R: Rng + ?Sized>(rng: &mut R, n: u64) -> u64 {
    if n == 0 {
        return 0;
    }
    let threshold = n.wrapping_neg() % n;
    loop {
        let m = (rng.next_u64() as u128) * (n as u128);
        if (m as u64) >= threshold {
            return (m >> 64) as u64;
        }
    }
}

#[inline]
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

impl rand_core::TryRng for SplitMix64 {
    type Error = Infallible;

    fn try_next_u32(&mut self) -> Result<u32, Infallible> {
        Ok((self.next() >> 32) as u32)
    }

    fn try_next_u64(&mut self) -> Result<u64, Infallible> {
        Ok(self.next())
    }

    fn try_fill_bytes(&mut self, dst: &mut [u8]) -> Result<(), Infallible> {
        for chunk in dst.chunks_mut(8) {
            let bytes = self.next().to_le_bytes();
            chunk.copy_from_slice(&bytes[..chunk.len()]);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand_core::Rng;

    #[test]
    fn reference_sequence() {
        // Published SplitMix64 outputs for seed 1234567.
        let mut g = SplitMix64::new(1234567);
        assert_eq!(g.next(), 6457827717110365317);
        assert_eq!(g.next(), 3203168211198807973);
        assert_eq!(g.next(), 9817491932198370423);
    }

    #[test]
    fn unit_is_in_range_and_uniform() {
        let mut g = SplitMix64::new(7);
        let n = 100_000;
        let mut sum = 0.0;
        let mut buckets = [0u32; 10];
        for _ in 0..n {
            let u = g.unit_f64();
            assert!((0.0..1.0).contains(&u));
            sum += u;
            buckets[(u * 10.0) as usize] += 1;
        }
        assert!((sum / n as f64 - 0.5).abs() < 0.005);
        for b in buckets {
            // 10,000 expected, sd ≈ 95: 5 sd.
            assert!((b as i64 - 10_000).abs() < 475, "{buckets:?}");
        }
        let f = g.unit_f32();
        assert!((0.0..1.0).contains(&f));
    }

    #[test]
    fn below_and_forks() {
        let mut g = SplitMix64::new(3);
        for n in [1u64, 2, 7, 1000] {
            for _ in 0..1000 {
                assert!(g.below(n) < n);
            }
        }
        let a = g.fork(0).next();
        let b = g.fork(1).next();
        assert_ne!(a, b);
        assert_eq!(g.fork(0).next(), a);
    }

    #[test]
    fn rand_core_interface() {
        let mut g = SplitMix64::new(9);
        let mut h = g.clone();
        let mut buf = [0u8; 12];
        g.fill_bytes(&mut buf);
        assert_eq!(&buf[..8], &h.next().to_le_bytes());
        assert_eq!(&buf[8..], &h.next().to_le_bytes()[..4]);
        assert_eq!(g.next_u64(), h.next());
    }
}
