//! Random streams for training that survive a checkpoint without saving generator state:
//! each use draws from `SplitMix64::new(seed).fork(stream · 2³² + index)`, so the numbers at
//! env step (or update) `index` depend only on the seed, the stream and the index.

use faultflow_core::SplitMix64;

/// Which purpose a stream serves.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u64)]
pub enum Stream {
    /// Network initialisation.
    Init = 1,
    /// Exploration noise / random actions, per env step.
    Explore = 2,
    /// Minibatch sampling and policy noise, per update.
    Update = 3,
    /// Env resets, per episode.
    Episode = 4,
    /// A conditioned run's context noise (`--context noisy:SIGMA`), per episode.
    Context = 5,
}

/// The generator for (`stream`, `index`) of `seed`.
pub fn stream(seed: u64, s: Stream, index: u64) -> SplitMix64 {
    SplitMix64::new(seed).fork(((s as u64) << 40) ^ index)
}

/// A standard normal draw (Box–Muller on two uniforms; the sine branch is not used, so a
/// draw costs two uniforms and does not keep state).
pub fn normal(g: &mut SplitMix64) -> f32 {
    let u1 = 1.0 - g.unit_f64(); // (0, 1]
    let u2 = g.unit_f64();
    ((-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()) as f32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn normal_moments_and_streams() {
        let mut g = stream(3, Stream::Explore, 0);
        let n = 200_000;
        let xs: Vec<f64> = (0..n).map(|_| normal(&mut g) as f64).collect();
        let m = xs.iter().sum::<f64>() / n as f64;
        let v = xs.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / n as f64;
        let k = xs.iter().map(|x| (x - m).powi(4)).sum::<f64>() / n as f64 / (v * v);
        assert!(m.abs() < 0.01 && (v - 1.0).abs() < 0.01 && (k - 3.0).abs() < 0.05);
        assert_eq!(
            stream(3, Stream::Update, 7).next(),
            stream(3, Stream::Update, 7).next()
        );
        assert_ne!(
            stream(3, Stream::Update, 7).next(),
            stream(3, Stream::Explore, 7).next()
        );
    }
}
