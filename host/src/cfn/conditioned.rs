//! Fault-conditioned CFlowNets: a flow network whose state is the observation (as the flow
//! form sees it) followed by the fault context `c` ([`faultflow_core::context`]), so one
//! network can act on many arms when it is told which arm it is on.
//!
//! - [`ContextFeed`]: what a conditioned run feeds as `c` while training (`--context`);
//! - [`compose`]: the network's state from the observation and `c`;
//! - [`Feeder`]: the `c` of each step of a training episode (true, noisy or healthy);
//! - [`Hull`]: the range of `c` a run trained on, which its blob records
//!   ([`trained_range`]).
//!
//! The baselines' conditioned runs ([`crate::rl`]) use the same feed, state and range.

use super::arms::{ArmDistribution, ArmSampler};
use anyhow::{Result, anyhow, bail};
use faultflow_core::context::{BOUNDS, CONDITIONED_STATE, CTX, Context};
use faultflow_core::env::{EnvConfig, ReacherEnv};
use faultflow_core::{OBS, ReacherParams, SplitMix64};
use serde::{Deserialize, Serialize};

/// What a conditioned run feeds its network as `c` while training (`--context`).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ContextFeed {
    /// The true `c` of the arm the env runs ([`Context::of`]).
    True,
    /// The true `c` plus seeded Gaussian noise of standard deviation `σ` (normalised units)
    /// twice over: an offset drawn per episode and a jitter drawn per step, each of std `σ`
    /// (an identifier's bias and its scatter), clamped to `BOUNDS`.
    Noisy(f32),
    /// The healthy `c` whatever the arm: the same network learns without the context (the
    /// "robust" baseline), and its blob's range is the healthy point.
    Robust,
}

impl ContextFeed {
    /// `--context` syntax: `none` (an unconditioned network: `None`), `true`, `noisy:SIGMA`
    /// or `robust`.
    pub fn parse(s: &str) -> Result<Option<Self>> {
        Ok(Some(match s.trim() {
            "none" => return Ok(None),
            "true" => Self::True,
            "robust" => Self::Robust,
            other => {
                let Some(sigma) = other.strip_prefix("noisy:") else {
                    bail!("invalid --context {s:?} (expected none, true, noisy:SIGMA or robust)");
                };
                let sigma: f32 = sigma
                    .trim()
                    .parse()
                    .map_err(|_| anyhow!("invalid --context {s:?}: SIGMA is not a number"))?;
                let f = Self::Noisy(sigma);
                f.check()?;
                f
            }
        }))
    }

    /// Refuses a noise that is negative or not finite.
    pub fn check(&self) -> Result<()> {
        if let Self::Noisy(s) = self
            && !(s.is_finite() && *s >= 0.0)
        {
            bail!("--context noisy:SIGMA needs a finite SIGMA ≥ 0 (got {s})");
        }
        Ok(())
    }
}

impl std::fmt::Display for ContextFeed {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::True => f.write_str("true"),
            Self::Noisy(s) => write!(f, "noisy:{s}"),
            Self::Robust => f.write_str("robust"),
        }
    }
}

/// The network's state of width `S`: `obs` (already as the flow form sees it), then `c` when
/// `S` is [`CONDITIONED_STATE`]; `c` is ignored at `S = OBS`.
pub fn compose<const S: usize>(obs: &[f32; OBS], c: &[f32; CTX]) -> [f32; S] {
    const { assert!(S == OBS || S == CONDITIONED_STATE) };
    let mut s = [0.0; S];
    s[..OBS].copy_from_slice(obs);
    if S == CONDITIONED_STATE {
        s[OBS..].copy_from_slice(c);
    }
    s
}

/// A standard normal draw (Box–Muller, one of the pair).
fn gaussian(rng: &mut SplitMix64) -> f64 {
    let u1 = 1.0 - rng.unit_f64(); // in (0, 1]
    let u2 = rng.unit_f64();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// The `c` a training episode feeds, step by step.
pub struct Feeder {
    feed: ContextFeed,
    offset: [f32; CTX],
    rng: SplitMix64,
    healthy: [f32; CTX],
}

impl Feeder {
    /// The feeder of one episode, its noise drawn from `rng` (only `Noisy` draws: the offset
    /// first, then one jitter per [`next`](Self::next)).
    pub fn new(feed: ContextFeed, mut rng: SplitMix64) -> Self {
        let offset = match feed {
            ContextFeed::Noisy(s) => core::array::from_fn(|_| s * gaussian(&mut rng) as f32),
            _ => [0.0; CTX],
        };
        Self {
            feed,
            offset,
            rng,
            healthy: Context::healthy().0,
        }
    }

    /// The `c` to feed at a step whose arm has the true context `truth`.
    pub fn next(&mut self, truth: &Context) -> [f32; CTX] {
        match self.feed {
            ContextFeed::True => truth.0,
            ContextFeed::Robust => self.healthy,
            ContextFeed::Noisy(s) => {
                let mut c = truth.0;
                for (x, o) in c.iter_mut().zip(&self.offset) {
                    *x += o + s * gaussian(&mut self.rng) as f32;
                }
                let mut c = Context(c);
                c.clamp();
                c.0
            }
        }
    }
}

/// The componentwise range of contexts seen so far (empty at first).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Hull {
    bounds: [[f32; 2]; CTX],
    empty: bool,
}

impl Default for Hull {
    fn default() -> Self {
        Self {
            bounds: [[f32::INFINITY, f32::NEG_INFINITY]; CTX],
            empty: true,
        }
    }
}

impl Hull {
    /// Widens the range to hold `c`.
    pub fn add(&mut self, c: &[f32; CTX]) {
        for (b, &x) in self.bounds.iter_mut().zip(c) {
            b[0] = b[0].min(x);
            b[1] = b[1].max(x);
        }
        self.empty = false;
    }

    /// Widens the range to hold `other`'s.
    pub fn union(&mut self, other: &Hull) {
        if !other.empty {
            self.add(&other.bounds.map(|b| b[0]));
            self.add(&other.bounds.map(|b| b[1]));
        }
    }

    /// The range, inside `BOUNDS` (the healthy point when nothing was added).
    pub fn bounds(&self) -> [[f32; 2]; CTX] {
        if self.empty {
            return Context::healthy().0.map(|x| [x, x]);
        }
        let mut out = self.bounds;
        for (b, w) in out.iter_mut().zip(&BOUNDS) {
            b[0] = b[0].clamp(w[0], w[1]);
            b[1] = b[1].clamp(b[0], w[1]);
        }
        out
    }
}

/// The true context of the arm `env`'s next step moves (a ramping fault moves it).
pub fn arm_context(env: &ReacherEnv<f64>) -> Context {
    let c = env.config();
    Context::of(&c.faults.params_at(&c.base, env.steps_since_onset()))
}

/// The range of `c` a run fed `feed` trained on over its first `episodes` episodes: the
/// true `c` of the arms `arms` drew for them from `seed` (noise is an augmentation, not the
/// range), or without a distribution `env`'s arm from onset to settled; the healthy point for
/// the robust feed.
pub fn trained_range(
    feed: ContextFeed,
    arms: Option<&ArmDistribution>,
    env: &EnvConfig,
    seed: u64,
    episodes: u64,
) -> Result<Hull> {
    let mut hull = Hull::default();
    match (feed, arms) {
        (ContextFeed::Robust, _) => hull.add(&Context::healthy().0),
        (_, Some(arms)) => {
            let arms = ArmSampler::new(arms)?;
            for e in 0..episodes {
                let d = arms.draw_for(seed, e)?;
                hull.add(&Context::of(&d.faults.params_at(&ReacherParams::HEALTHY, 0)).0);
            }
        }
        (_, None) => {
            let settle = env.faults.settle_steps();
            for k in 0..=16 {
                let p = env.faults.params_at(&env.base, settle * k / 16);
                hull.add(&Context::of(&p).0);
            }
        }
    }
    Ok(hull)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_flag() {
        assert_eq!(ContextFeed::parse("none").unwrap(), None);
        assert_eq!(ContextFeed::parse("true").unwrap(), Some(ContextFeed::True));
        assert_eq!(
            ContextFeed::parse("noisy:0.05").unwrap(),
            Some(ContextFeed::Noisy(0.05))
        );
        assert_eq!(
            ContextFeed::parse("robust").unwrap(),
            Some(ContextFeed::Robust)
        );
        for bad in ["noisy:", "noisy:-1", "noisy:nan", "oracle", ""] {
            assert!(ContextFeed::parse(bad).is_err(), "{bad}");
        }
        assert_eq!(ContextFeed::Noisy(0.05).to_string(), "noisy:0.05");
    }

    #[test]
    fn composes_the_state() {
        let obs: [f32; OBS] = core::array::from_fn(|i| i as f32);
        let c: [f32; CTX] = core::array::from_fn(|i| -(i as f32));
        assert_eq!(compose::<OBS>(&obs, &c), obs);
        let s = compose::<CONDITIONED_STATE>(&obs, &c);
        assert_eq!((&s[..OBS], &s[OBS..]), (&obs[..], &c[..]));
    }

    /// The noise has the documented scale: per-episode offsets and per-step jitter, each of
    /// std σ; true and robust feeds draw nothing.
    #[test]
    fn noise_is_an_offset_and_a_jitter() {
        let truth = Context::healthy();
        let sigma = 0.1f32;
        let (mut offsets, mut jitter) = (Vec::new(), Vec::new());
        for e in 0..400 {
            let mut f = Feeder::new(ContextFeed::Noisy(sigma), SplitMix64::new(e));
            let steps: Vec<[f32; CTX]> = (0..20).map(|_| f.next(&truth)).collect();
            // Component 2 (damping 0) is inside BOUNDS by more than 5σ: never clamped.
            let mean = steps.iter().map(|c| c[2]).sum::<f32>() / 20.0;
            offsets.push(mean - truth.0[2]);
            jitter.extend(steps.iter().map(|c| c[2] - mean));
        }
        let sd = |v: &[f32]| (v.iter().map(|x| x * x).sum::<f32>() / v.len() as f32).sqrt();
        // The mean of 20 jitters adds σ/√20 to the offset's spread.
        let want_offset = (sigma * sigma * (1.0 + 1.0 / 20.0)).sqrt();
        assert!(
            (sd(&offsets) - want_offset).abs() < 0.015,
            "{}",
            sd(&offsets)
        );
        assert!((sd(&jitter) - sigma * (19.0f32 / 20.0).sqrt()).abs() < 0.01);
        let mut t = Feeder::new(ContextFeed::True, SplitMix64::new(1));
        assert_eq!(t.next(&truth), truth.0);
        let bent = Context::of(
            &faultflow_core::FaultSpec::parse("structural")
                .unwrap()
                .params_at(&faultflow_core::ReacherParams::HEALTHY, 0),
        );
        let mut r = Feeder::new(ContextFeed::Robust, SplitMix64::new(1));
        assert_eq!(r.next(&bent), truth.0);
    }

    #[test]
    fn the_hull_is_the_range_seen() {
        let mut h = Hull::default();
        let healthy = Context::healthy().0;
        assert_eq!(h.bounds(), healthy.map(|x| [x, x]));
        h.add(&healthy);
        let mut c = healthy;
        c[0] = -1.5;
        c[8] = 5.0; // outside BOUNDS: clamped
        h.add(&c);
        let b = h.bounds();
        assert_eq!(b[0], [-1.5, 1.0]);
        assert_eq!(b[8], [0.0, BOUNDS[8][1]]);
        assert_eq!(b[3], [0.0, 0.0]);
        let mut u = Hull::default();
        u.union(&h);
        assert_eq!(u.bounds(), b);
    }
}
