//! The decision rule behind the report's plain-words verdict ("CFlowNets adapt faster").
//!
//! Input: per fault, per algorithm, per transfer, one score per seed (the issue's: nAUC over
//! the first 10k env steps, [`super::recovery`]; higher is better). Per fault, each algorithm
//! is represented by its best transfer (highest mean over its seeds; ties go to the first
//! given). The proposed algorithm's best is compared with every other algorithm's best by the
//! seed-paired bootstrap interval of the mean difference, proposed − baseline
//! ([`super::bootstrap::paired_interval`], over the seeds both have a finite score for).
//!
//! A fault is
//! - **ahead** when every baseline's interval is entirely above 0;
//! - **behind** when some baseline's interval is entirely below 0;
//! - **neither** otherwise, and **no data** when the proposed algorithm has no finite score
//!   there or no baseline ran on it (both count as neither).
//!
//! The claim holds ("supports") when at least `need` of the faults are ahead, and is
//! contradicted when at least `need` are behind; anything else is inconclusive. `need` is a
//! fraction of the faults rounded up — 3/4 by default, so 3 of 4 faults, 3 of 3, 4 of 5 — and
//! at least one fault. Above one half, the two cannot both hold; if a smaller fraction lets
//! them, the verdict is inconclusive. An interval from fewer than `min_seeds` paired seeds (at
//! least 2: one seed measures no spread) decides nothing. A baseline with no finite score on a
//! fault keeps that fault from being ahead (it was not beaten) without making it behind.

use super::bootstrap::{Bootstrap, Interval, paired_interval};
use crate::train_loop::Algo;
use std::collections::BTreeMap;
use std::fmt;

/// One arm's per-seed scores on one fault.
#[derive(Clone, Debug, PartialEq)]
pub struct ArmScores {
    /// Its algorithm.
    pub algo: Algo,
    /// Its transfer (e.g. `params`, `params+buffer`).
    pub transfer: String,
    /// (seed, score), one per seed; a repeated seed's later scores are ignored, NaN scores
    /// are dropped.
    pub scores: Vec<(u64, f64)>,
}

/// Every arm's scores on one fault.
#[derive(Clone, Debug, PartialEq)]
pub struct FaultScores {
    /// The fault's name.
    pub fault: String,
    /// Its arms, any number per algorithm.
    pub arms: Vec<ArmScores>,
}

/// The stated rule.
#[derive(Clone, Debug, PartialEq)]
pub struct Rule {
    /// The claim in plain words.
    pub claim: String,
    /// The algorithm the claim is about.
    pub proposed: Algo,
    /// What the scores are, for the rule's text.
    pub metric: String,
    /// The fraction of faults needed, as (numerator, denominator).
    pub need: (usize, usize),
    /// Paired seeds an interval needs to decide a fault (2 at least).
    pub min_seeds: usize,
    /// The bootstrap's settings.
    pub bootstrap: Bootstrap,
}

impl Default for Rule {
    fn default() -> Self {
        Rule {
            claim: "CFlowNets adapt faster".into(),
            proposed: Algo::Cfn,
            metric: "nAUC over the first 10k env steps".into(),
            need: (3, 4),
            min_seeds: 2,
            bootstrap: Bootstrap::default(),
        }
    }
}

impl Rule {
    /// Faults needed out of `faults`: the fraction rounded up, at least 1.
    pub fn needed(&self, faults: usize) -> usize {
        let (num, den) = (self.need.0, self.need.1.max(1));
        (num * faults).div_ceil(den).max(1)
    }

    /// The rule in plain words, for `faults` faults.
    pub fn text(&self, faults: usize) -> String {
        let k = self.needed(faults);
        let p = self.proposed.name();
        format!(
            "\"{claim}\" holds if, on at least {k} of the {faults} faults ({num}/{den} of them, \
             rounded up), {p}'s best transfer (by mean {metric}; higher is better) beats the best \
             transfer of every other algorithm with a seed-paired bootstrap {lvl:.0} % interval \
             of the difference ({r} resamples) entirely above 0. It is contradicted if, on at \
             least {k} of the faults, some other algorithm's best beats {p}'s best with that \
             interval entirely below 0. Anything else is inconclusive. An interval from fewer \
             than {s} paired seeds decides nothing.",
            claim = self.claim,
            num = self.need.0,
            den = self.need.1.max(1),
            metric = self.metric,
            lvl = 100.0 * self.bootstrap.level,
            r = self.bootstrap.resamples.max(1),
            s = self.min_seeds.max(2),
        )
    }
}

/// An algorithm's best transfer on a fault.
#[derive(Clone, Debug, PartialEq)]
pub struct Best {
    /// The transfer.
    pub transfer: String,
    /// Its mean score over its seeds.
    pub mean: f64,
    /// Its seeds with a finite score.
    pub seeds: usize,
}

/// The proposed algorithm's best against one baseline's best on a fault.
#[derive(Clone, Debug, PartialEq)]
pub struct Comparison {
    /// The baseline.
    pub algo: Algo,
    /// Its best transfer (`None`: no finite score).
    pub best: Option<Best>,
    /// Interval of the mean of proposed − baseline over the paired seeds (`None`: no pair).
    pub diff: Option<Interval>,
    /// Whether `diff` may decide: enough paired seeds.
    pub decisive: bool,
}

impl Comparison {
    fn above(&self) -> bool {
        self.decisive && self.diff.is_some_and(|d| d.above_zero())
    }

    fn below(&self) -> bool {
        self.decisive && self.diff.is_some_and(|d| d.below_zero())
    }
}

/// How one fault came out.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FaultOutcome {
    /// Ahead of every baseline.
    Ahead,
    /// Behind some baseline.
    Behind,
    /// Neither.
    Neither,
    /// The proposed algorithm or every baseline lacks scores.
    NoData,
}

/// One fault's detail.
#[derive(Clone, Debug, PartialEq)]
pub struct FaultVerdict {
    /// The fault.
    pub fault: String,
    /// The proposed algorithm's best transfer (`None`: no finite score).
    pub proposed: Option<Best>,
    /// Against each baseline, in the order they first appear.
    pub comparisons: Vec<Comparison>,
    /// The fault's outcome.
    pub outcome: FaultOutcome,
}

/// The overall outcome.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Outcome {
    /// The claim holds by the rule.
    Supports,
    /// The rule contradicts the claim.
    Contradicts,
    /// Neither.
    Inconclusive,
}

/// The verdict: per-fault detail, counts, outcome and the rule in words.
#[derive(Clone, Debug, PartialEq)]
pub struct Verdict {
    /// The claim.
    pub claim: String,
    /// Per fault, in the input's order.
    pub faults: Vec<FaultVerdict>,
    /// Faults ahead.
    pub ahead: usize,
    /// Faults behind.
    pub behind: usize,
    /// Faults needed.
    pub needed: usize,
    /// The outcome.
    pub outcome: Outcome,
    /// The rule in plain words.
    pub rule: String,
}

/// Applies `rule` to `faults`.
pub fn decide(faults: &[FaultScores], rule: &Rule) -> Verdict {
    let detail: Vec<FaultVerdict> = faults.iter().map(|f| fault_verdict(f, rule)).collect();
    let count = |o| detail.iter().filter(|f| f.outcome == o).count();
    let (ahead, behind) = (count(FaultOutcome::Ahead), count(FaultOutcome::Behind));
    let needed = rule.needed(faults.len());
    let outcome = match (ahead >= needed, behind >= needed) {
        _ if faults.is_empty() => Outcome::Inconclusive,
        (true, false) => Outcome::Supports,
        (false, true) => Outcome::Contradicts,
        _ => Outcome::Inconclusive,
    };
    Verdict {
        claim: rule.claim.clone(),
        faults: detail,
        ahead,
        behind,
        needed,
        outcome,
        rule: rule.text(faults.len()),
    }
}

/// Finite scores by seed, the first per seed.
fn by_seed(arm: &ArmScores) -> BTreeMap<u64, f64> {
    let mut m = BTreeMap::new();
    for &(seed, x) in &arm.scores {
        m.entry(seed).or_insert(x);
    }
    m.retain(|_, x| x.is_finite());
    m
}

/// `algo`'s best transfer on a fault with its scores by seed.
fn best_of(arms: &[ArmScores], algo: Algo) -> Option<(Best, BTreeMap<u64, f64>)> {
    let mut best: Option<(Best, BTreeMap<u64, f64>)> = None;
    for arm in arms.iter().filter(|a| a.algo == algo) {
        let s = by_seed(arm);
        if s.is_empty() {
            continue;
        }
        let mean = s.values().sum::<f64>() / s.len() as f64;
        if best.as_ref().is_none_or(|(b, _)| mean > b.mean) {
            let b = Best {
                transfer: arm.transfer.clone(),
                mean,
                seeds: s.len(),
            };
            best = Some((b, s));
        }
    }
    best
}

fn fault_verdict(f: &FaultScores, rule: &Rule) -> FaultVerdict {
    let mut baselines: Vec<Algo> = Vec::new();
    for a in &f.arms {
        if a.algo != rule.proposed && !baselines.contains(&a.algo) {
            baselines.push(a.algo);
        }
    }
    let proposed = best_of(&f.arms, rule.proposed);
    let comparisons: Vec<Comparison> = baselines
        .iter()
        .map(|&algo| {
            let base = best_of(&f.arms, algo);
            let diff = match (&proposed, &base) {
                (Some((_, p)), Some((_, b))) => {
                    let pairs: Vec<(f64, f64)> = p
                        .iter()
                        .filter_map(|(seed, &x)| b.get(seed).map(|&y| (x, y)))
                        .collect();
                    paired_interval(&pairs, &rule.bootstrap)
                }
                _ => None,
            };
            Comparison {
                algo,
                best: base.map(|(b, _)| b),
                decisive: diff.is_some_and(|d| d.n >= rule.min_seeds.max(2)),
                diff,
            }
        })
        .collect();
    let outcome = if proposed.is_none() || comparisons.is_empty() {
        FaultOutcome::NoData
    } else if comparisons.iter().all(Comparison::above) {
        FaultOutcome::Ahead
    } else if comparisons.iter().any(Comparison::below) {
        FaultOutcome::Behind
    } else {
        FaultOutcome::Neither
    };
    FaultVerdict {
        fault: f.fault.clone(),
        proposed: proposed.map(|(b, _)| b),
        comparisons,
        outcome,
    }
}

impl fmt::Display for Verdict {
    /// The rule, one line per fault, then the verdict.
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(f, "Rule: {}", self.rule)?;
        for fv in &self.faults {
            let what = match fv.outcome {
                FaultOutcome::Ahead => "ahead of every baseline",
                FaultOutcome::Behind => "behind a baseline",
                FaultOutcome::Neither => "neither",
                FaultOutcome::NoData => "no data",
            };
            write!(f, "- {}: {what}", fv.fault)?;
            match &fv.proposed {
                Some(p) => write!(f, "; best {} {:.3} ({} seeds)", p.transfer, p.mean, p.seeds)?,
                None => write!(f, "; no scores")?,
            }
            for c in &fv.comparisons {
                write!(f, "; vs {}", c.algo.name())?;
                if let Some(b) = &c.best {
                    write!(f, " {} {:.3}", b.transfer, b.mean)?;
                }
                match c.diff {
                    Some(d) => write!(
                        f,
                        ": {:+.3} [{:+.3}, {:+.3}] over {} seeds{}",
                        d.mean,
                        d.lo,
                        d.hi,
                        d.n,
                        if c.decisive { "" } else { ", too few" }
                    )?,
                    None => write!(f, ": no paired seeds")?,
                }
            }
            writeln!(f)?;
        }
        let word = match self.outcome {
            Outcome::Supports => "supports",
            Outcome::Contradicts => "contradicts",
            Outcome::Inconclusive => "is inconclusive on",
        };
        write!(
            f,
            "Verdict: the rule {word} \"{}\": ahead on {} and behind on {} of {} faults; {} needed.",
            self.claim,
            self.ahead,
            self.behind,
            self.faults.len(),
            self.needed
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Per-seed scores every baseline shares on a fault (seeds 0..5).
    const BASE: [f64; 5] = [0.1, 0.3, 0.2, 0.5, 0.4];
    /// Small per-seed differences around a shift.
    const JITTER: [f64; 5] = [0.01, -0.01, 0.02, 0.0, -0.02];

    fn arm(algo: Algo, transfer: &str, xs: &[f64]) -> ArmScores {
        ArmScores {
            algo,
            transfer: transfer.into(),
            scores: xs.iter().enumerate().map(|(s, &x)| (s as u64, x)).collect(),
        }
    }

    fn shifted(by: f64) -> Vec<f64> {
        BASE.iter().zip(JITTER).map(|(b, j)| b + by + j).collect()
    }

    /// A fault where CFlowNets' `params+buffer` scores BASE shifted by `by` (its `params`
    /// 0.5 lower), TD3 and SAC score BASE.
    fn fault(name: &str, by: f64) -> FaultScores {
        FaultScores {
            fault: name.into(),
            arms: vec![
                arm(Algo::Cfn, "params", &shifted(by - 0.5)),
                arm(Algo::Cfn, "params+buffer", &shifted(by)),
                arm(Algo::Td3, "params", &BASE),
                arm(Algo::Sac, "params", &BASE),
            ],
        }
    }

    fn verdict(shifts: &[f64]) -> Verdict {
        let faults: Vec<FaultScores> = shifts
            .iter()
            .enumerate()
            .map(|(i, &s)| fault(&format!("f{i}"), s))
            .collect();
        decide(&faults, &Rule::default())
    }

    #[test]
    fn supports_contradicts_inconclusive() {
        // Ahead by 0.2 on three faults, behind on one: 3 of 4 ahead.
        let v = verdict(&[0.2, 0.2, -0.2, 0.2]);
        assert_eq!((v.ahead, v.behind, v.needed), (3, 1, 3));
        assert_eq!(v.outcome, Outcome::Supports);
        let f0 = &v.faults[0];
        assert_eq!(f0.proposed.as_ref().unwrap().transfer, "params+buffer");
        let d = f0.comparisons[0].diff.unwrap();
        assert!((d.mean - 0.2).abs() < 1e-12 && d.lo > 0.18 && d.hi < 0.22);
        // Behind on three.
        let v = verdict(&[-0.2, -0.2, 0.2, -0.2]);
        assert_eq!((v.ahead, v.behind), (1, 3));
        assert_eq!(v.outcome, Outcome::Contradicts);
        // Two and two, or a difference lost in the seed spread: inconclusive.
        assert_eq!(
            verdict(&[0.2, 0.2, -0.2, -0.2]).outcome,
            Outcome::Inconclusive
        );
        let v = verdict(&[0.2, 0.2, 0.2, 0.0]);
        assert_eq!(v.faults[3].outcome, FaultOutcome::Neither);
        assert_eq!(v.outcome, Outcome::Supports);
        let v = verdict(&[0.2, 0.2, 0.0, 0.0]);
        assert_eq!(
            (v.ahead, v.behind, v.outcome),
            (2, 0, Outcome::Inconclusive)
        );
    }

    #[test]
    fn every_baseline_counts_with_its_best_transfer() {
        // CFlowNets beat TD3's `params` but not its `params+buffer`, 0.3 higher: not ahead
        // (behind, even) on the fault.
        let mut f = fault("f", 0.2);
        f.arms.push(arm(Algo::Td3, "params+buffer", &shifted(0.3)));
        let v = decide(&[f], &Rule::default());
        let td3 = &v.faults[0].comparisons[0];
        assert_eq!(td3.best.as_ref().unwrap().transfer, "params+buffer");
        assert!(td3.diff.unwrap().below_zero());
        assert_eq!(v.faults[0].outcome, FaultOutcome::Behind);
        // One fault out of one: 3/4 rounded up is 1, so it decides.
        assert_eq!((v.needed, v.outcome), (1, Outcome::Contradicts));
    }

    #[test]
    fn too_few_seeds_or_no_scores_decide_nothing() {
        // One seed each: the interval is a point, never decisive.
        let one = |by: f64| FaultScores {
            fault: "f".into(),
            arms: vec![
                arm(Algo::Cfn, "params", &[0.5 + by]),
                arm(Algo::Td3, "params", &[0.5]),
            ],
        };
        let v = decide(&[one(0.3), one(0.3), one(0.3)], &Rule::default());
        assert!(v.faults.iter().all(|f| f.outcome == FaultOutcome::Neither));
        assert!(!v.faults[0].comparisons[0].decisive);
        assert_eq!(v.outcome, Outcome::Inconclusive);
        // A baseline with only NaN scores keeps a fault from being ahead.
        let mut f = fault("f", 0.2);
        f.arms.push(arm(Algo::Ppo, "params", &[f64::NAN; 5]));
        let v = decide(&[f], &Rule::default());
        assert_eq!(v.faults[0].outcome, FaultOutcome::Neither);
        assert_eq!(v.faults[0].comparisons[2].best, None);
        // No CFlowNets scores, or no baselines: no data.
        let mut f = fault("f", 0.2);
        f.arms.retain(|a| a.algo != Algo::Cfn);
        assert_eq!(
            decide(&[f], &Rule::default()).faults[0].outcome,
            FaultOutcome::NoData
        );
        let mut f = fault("f", 0.2);
        f.arms.retain(|a| a.algo == Algo::Cfn);
        assert_eq!(
            decide(&[f], &Rule::default()).faults[0].outcome,
            FaultOutcome::NoData
        );
        // No faults at all.
        assert_eq!(decide(&[], &Rule::default()).outcome, Outcome::Inconclusive);
    }

    #[test]
    fn seeds_pair_by_id_not_position() {
        // The baseline's scores listed in reverse seed order, one seed missing on each side:
        // pairs are seeds 1..=3, each 0.2 apart.
        let f = FaultScores {
            fault: "f".into(),
            arms: vec![
                ArmScores {
                    algo: Algo::Cfn,
                    transfer: "params".into(),
                    scores: vec![(0, 9.0), (1, 0.5), (2, 0.6), (3, 0.7)],
                },
                ArmScores {
                    algo: Algo::Td3,
                    transfer: "params".into(),
                    scores: vec![(4, 9.0), (3, 0.5), (2, 0.4), (1, 0.3)],
                },
            ],
        };
        let v = decide(&[f], &Rule::default());
        let d = v.faults[0].comparisons[0].diff.unwrap();
        assert_eq!(d.n, 3);
        assert!((d.lo - 0.2).abs() < 1e-12 && (d.hi - 0.2).abs() < 1e-12);
    }

    #[test]
    fn the_fraction_rule_and_its_words() {
        let r = Rule::default();
        let needed: Vec<usize> = [1, 2, 3, 4, 5, 8].iter().map(|&n| r.needed(n)).collect();
        assert_eq!(needed, vec![1, 2, 3, 3, 4, 6]);
        assert_eq!(r.needed(0), 1);
        // Half the faults: ahead on 1 of 2 and behind on the other meets both; inconclusive.
        let half = Rule {
            need: (1, 2),
            ..Rule::default()
        };
        let faults = [fault("a", 0.2), fault("b", -0.2)];
        let v = decide(&faults, &half);
        assert_eq!((v.ahead, v.behind, v.needed), (1, 1, 1));
        assert_eq!(v.outcome, Outcome::Inconclusive);
        // The same input gives the same verdict; the words name the rule and the counts.
        let v = verdict(&[0.2, 0.2, -0.2, 0.2]);
        assert_eq!(v, verdict(&[0.2, 0.2, -0.2, 0.2]));
        let text = v.to_string();
        assert!(text.contains("at least 3 of the 4 faults"), "{text}");
        assert!(text.contains("10000 resamples"), "{text}");
        assert!(text.contains("- f2: behind a baseline"), "{text}");
        assert!(
            text.ends_with(
                "Verdict: the rule supports \"CFlowNets adapt faster\": ahead on 3 and behind \
                 on 1 of 4 faults; 3 needed."
            ),
            "{text}"
        );
    }
}
