//! Identification on the host: the core's identifier and change detector
//! ([`faultflow_core::identify`], the code the firmware runs) beside a device blob's policy,
//! with faults injected unannounced at a random tick mid-episode.
//!
//! Per fault and seed: healthy episodes first (false alarms counted), the fault at a random
//! tick of the next episode, then episodes after it; the first alarm's tick counted from the
//! injection, and `ĉ` against the true context after 1, 5 and 20 episodes. A healthy run of
//! its own counts false alarms over many episodes.

use crate::cfn::policy::{FlowPolicy, Readout, decode_flow};
use crate::eval::Policy;
use crate::width::with_width;
use anyhow::{Context as _, Result, anyhow};
use faultflow_core::context::{CTX, Context, NAMES};
use faultflow_core::env::{EPISODE_LEN, EnvConfig, ReacherEnv};
use faultflow_core::identify::{Identifier, IdentifyConfig, Reading};
use faultflow_core::{ACT, FaultSpec, OBS, PolicyBundle, ReacherParams, SplitMix64};
use std::fmt::Write as _;

/// What one study runs.
#[derive(Clone, Debug)]
pub struct Study {
    /// Faults (spec syntax) injected unannounced.
    pub faults: Vec<String>,
    /// Seeds 0..N per fault.
    pub seeds: u64,
    /// Healthy episodes before the fault.
    pub before: u32,
    /// Episodes from the fault's own on (`ĉ` after `n` episodes needs `after > n`).
    pub after: u32,
    /// Seeds of the healthy-only run.
    pub healthy_seeds: u64,
    /// Episodes per seed of the healthy-only run.
    pub healthy_episodes: u32,
    /// The identifier's settings.
    pub cfg: IdentifyConfig,
    /// Standard deviation of seeded Gaussian sensor noise on what the identifier reads:
    /// angles (rad), velocities (rad/s), fingertip (m). Zero: the simulator's exact readings.
    /// (The policy acts on the exact observation either way.)
    pub noise: [f32; 3],
}

/// One fault and seed.
#[derive(Clone, Debug, serde::Serialize)]
pub struct FaultRun {
    /// The fault.
    pub fault: String,
    /// The seed.
    pub seed: u64,
    /// Env step of the injection, counted in the run.
    pub injected_at: u64,
    /// Ticks from the injection to the first alarm (`None`: never).
    pub detected_after: Option<u64>,
    /// Alarms before the injection.
    pub false_alarms: u32,
    /// Alarms after the first.
    pub later_alarms: u32,
    /// `(episodes after the fault, ĉ)` at 1, 5 and 20 episodes.
    pub estimates: Vec<(u32, [f32; CTX])>,
    /// The true context once the fault has settled.
    pub truth: [f32; CTX],
}

/// The whole study.
#[derive(Clone, Debug, serde::Serialize)]
pub struct Outcome {
    /// Per fault and seed.
    pub runs: Vec<FaultRun>,
    /// Alarms in the healthy-only run, and its episodes.
    pub healthy_alarms: u32,
    /// Episodes of the healthy-only run.
    pub healthy_episodes: u64,
}

/// Episodes after the fault at which `ĉ` is recorded.
pub const CHECKPOINTS: [u32; 3] = [1, 5, 20];

fn reading(env: &ReacherEnv<f32>, noise: &[f32; 3], rng: &mut SplitMix64) -> Reading {
    let mut r = Reading::of(env.plant());
    if noise.iter().any(|&s| s > 0.0) {
        let mut n = |s: f32| s * crate::rl::noise::normal(rng);
        for i in 0..2 {
            r.q[i] += n(noise[0]);
            r.v[i] += n(noise[1]);
            r.tip[i] += n(noise[2]);
        }
    }
    r
}

/// Runs the study with the blob's policy read as the device reads it (argmax over 64
/// candidates, then the flow-weighted mean of 32 in a ±0.3 box).
pub fn run(blob: &[u8], study: &Study) -> Result<Outcome> {
    let (header, _) =
        PolicyBundle::<OBS, ACT, 32, 32>::peek_header(blob).map_err(|e| anyhow!("blob: {e}"))?;
    let h = header.dims.hidden as usize;
    with_width!(CFN, h, run_h(blob, study))
}

fn run_h<const H: usize>(blob: &[u8], study: &Study) -> Result<Outcome> {
    let d = decode_flow::<OBS, H>(blob).map_err(|e| anyhow!("blob: {e}"))?;
    let (flow, form) = (d.flow, d.form);
    let policy = |seed: u64| {
        let mut p = FlowPolicy::new(&flow, 64, seed ^ 0x1d).flow_form(&form);
        p.readout = Readout::Mean;
        p.refine = 32;
        p.refine_width = 0.3;
        p
    };
    let mut runs = Vec::new();
    for fault in &study.faults {
        let spec = FaultSpec::parse(fault)
            .map_err(|e| anyhow!("fault {fault:?}: {}", e.in_context(fault)))?;
        for seed in 0..study.seeds {
            let mut pol = policy(seed);
            runs.push(
                one(&mut pol, fault, &spec, seed, study)
                    .with_context(|| format!("{fault}, seed {seed}"))?,
            );
        }
    }
    let mut healthy_alarms = 0;
    for seed in 0..study.healthy_seeds {
        let mut pol = policy(1000 + seed);
        let s = Study {
            before: study.healthy_episodes,
            after: 0,
            ..study.clone()
        };
        let r = one(&mut pol, "normal", &FaultSpec::HEALTHY, 1000 + seed, &s)?;
        healthy_alarms += r.false_alarms;
    }
    Ok(Outcome {
        runs,
        healthy_alarms,
        healthy_episodes: study.healthy_seeds * u64::from(study.healthy_episodes),
    })
}

fn one(
    pol: &mut dyn Policy,
    fault: &str,
    spec: &FaultSpec,
    seed: u64,
    study: &Study,
) -> Result<FaultRun> {
    let cfg = &study.cfg;
    let mut env =
        ReacherEnv::<f32>::new(EnvConfig::default(), seed).map_err(|e| anyhow!("env: {e}"))?;
    let mut id = Identifier::new(ReacherParams::HEALTHY, Context::healthy(), cfg)
        .map_err(|e| anyhow!("identifier: {e}"))?;
    let len = EPISODE_LEN as u64;
    let mut rng = SplitMix64::new(seed).fork(0x1de);
    let mut noise_rng = SplitMix64::new(seed).fork(0x5e5);
    let noise = study.noise;
    let injected_at = u64::from(study.before) * len + rng.below(len);
    let total = u64::from(study.before + study.after) * len;
    let truth = Context::of(&spec.params_at(&ReacherParams::HEALTHY, u64::MAX)).0;
    let mut out = FaultRun {
        fault: fault.to_string(),
        seed,
        injected_at: if study.after > 0 { injected_at } else { total },
        detected_after: None,
        false_alarms: 0,
        later_alarms: 0,
        estimates: Vec::new(),
        truth,
    };
    let mut step = 0u64;
    let mut obs = env.reset();
    let mut prev = reading(&env, &noise, &mut noise_rng);
    id.observe(cfg, &prev);
    while step < total {
        if step == out.injected_at {
            env.inject(*spec).map_err(|e| anyhow!("inject: {e}"))?;
        }
        let u = pol.act(&obs);
        let o = env.step(u).map_err(|e| anyhow!("step {step}: {e}"))?;
        let next = reading(&env, &noise, &mut noise_rng);
        let up = id.transition(cfg, &prev, u, &next);
        if up.alarm {
            if step < out.injected_at {
                out.false_alarms += 1;
            } else if out.detected_after.is_none() {
                out.detected_after = Some(step - out.injected_at);
            } else {
                out.later_alarms += 1;
            }
        }
        step += 1;
        obs = o.obs;
        prev = next;
        if o.done {
            // Whole episodes after the one the fault came in.
            let done_after = (step / len).saturating_sub(out.injected_at / len + 1);
            if step > out.injected_at && CHECKPOINTS.contains(&(done_after as u32)) {
                out.estimates.push((done_after as u32, id.context().0));
            }
            obs = env.reset();
            prev = reading(&env, &noise, &mut noise_rng);
            id.observe(cfg, &prev);
        }
    }
    Ok(out)
}

/// Median and maximum of the detection ticks of `fault`'s runs (`None` for runs never
/// detected, which count as the worst).
pub fn detection(outcome: &Outcome, fault: &str) -> (Option<u64>, Option<u64>, usize) {
    let mut ticks: Vec<Option<u64>> = outcome
        .runs
        .iter()
        .filter(|r| r.fault == fault)
        .map(|r| r.detected_after)
        .collect();
    let missed = ticks.iter().filter(|t| t.is_none()).count();
    ticks.sort_by_key(|t| t.unwrap_or(u64::MAX));
    let median = ticks.get(ticks.len() / 2).copied().flatten();
    let worst = ticks.last().copied().flatten().filter(|_| missed == 0);
    (median, worst, missed)
}

/// `detection.csv`: one row per fault and seed.
pub fn detection_csv(o: &Outcome) -> String {
    let mut s =
        String::from("fault,seed,injected_at,detected_after_ticks,false_alarms,later_alarms\n");
    for r in &o.runs {
        let d = r.detected_after.map_or(String::new(), |d| d.to_string());
        let _ = writeln!(
            s,
            "{},{},{},{d},{},{}",
            r.fault, r.seed, r.injected_at, r.false_alarms, r.later_alarms
        );
    }
    s
}

/// `context_error.csv`: `ĉ` against the true c per component at each checkpoint.
pub fn context_csv(o: &Outcome) -> String {
    let mut s = String::from("fault,seed,episodes_after,component,estimate,truth,abs_error\n");
    for r in &o.runs {
        for (n, c) in &r.estimates {
            for i in 0..CTX {
                let _ = writeln!(
                    s,
                    "{},{},{n},{},{:.5},{:.5},{:.5}",
                    r.fault,
                    r.seed,
                    NAMES[i],
                    c[i],
                    r.truth[i],
                    (c[i] - r.truth[i]).abs()
                );
            }
        }
    }
    s
}

/// The summary table (Markdown): per fault, detection median/worst, missed, false alarms,
/// and the mean over seeds of the largest component error at each checkpoint.
pub fn table(o: &Outcome, faults: &[String]) -> String {
    let mut s = String::from(
        "| fault | detection median (ticks) | worst | missed | false alarms before | max |ĉ − c| after 1 / 5 / 20 episodes |\n|---|---|---|---|---|---|\n",
    );
    for f in faults {
        let (med, worst, missed) = detection(o, f);
        let fa: u32 = o
            .runs
            .iter()
            .filter(|r| &r.fault == f)
            .map(|r| r.false_alarms)
            .sum();
        let errs: Vec<String> = CHECKPOINTS
            .iter()
            .map(|&n| {
                let v: Vec<f32> = o
                    .runs
                    .iter()
                    .filter(|r| &r.fault == f)
                    .filter_map(|r| {
                        r.estimates
                            .iter()
                            .find(|(k, _)| *k == n)
                            .map(|(_, c)| (c, r))
                    })
                    .map(|(c, r)| {
                        c.iter()
                            .zip(&r.truth)
                            .map(|(a, b)| (a - b).abs())
                            .fold(0.0, f32::max)
                    })
                    .collect();
                if v.is_empty() {
                    "–".into()
                } else {
                    format!("{:.3}", v.iter().sum::<f32>() / v.len() as f32)
                }
            })
            .collect();
        let show = |t: Option<u64>| t.map_or("never".into(), |t| t.to_string());
        let _ = writeln!(
            s,
            "| {f} | {} | {} | {missed} | {fa} | {} |",
            show(med),
            show(worst),
            errs.join(" / ")
        );
    }
    let _ = writeln!(
        s,
        "\nHealthy arm: {} alarms in {} episodes.",
        o.healthy_alarms, o.healthy_episodes
    );
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The shipped blob's policy gives the identifier enough to notice and name an actuator
    /// fault, and the healthy arm no alarm: a small study that fails if identification or
    /// detection breaks.
    #[test]
    fn shipped_policy_actuator_fault_is_detected_and_identified() {
        let study = Study {
            faults: vec!["actuator".into()],
            seeds: 2,
            before: 2,
            after: 6,
            healthy_seeds: 1,
            healthy_episodes: 10,
            cfg: IdentifyConfig::default(),
            noise: [0.0; 3],
        };
        let o = run(crate::demo::SHIPPED_BLOB, &study).unwrap();
        assert_eq!(o.healthy_alarms, 0);
        for r in &o.runs {
            assert_eq!(r.false_alarms, 0);
            assert!(r.detected_after.is_some_and(|d| d <= 50), "{r:?}");
            let (_, c) = r.estimates.iter().find(|(n, _)| *n == 5).unwrap();
            assert!(
                (c[0] - 0.5).abs() < 0.05 && (c[1] - 0.5).abs() < 0.05,
                "{c:?}"
            );
        }
        assert!(detection_csv(&o).lines().count() == 3);
        assert!(table(&o, &study.faults).contains("| actuator |"));
    }
}
