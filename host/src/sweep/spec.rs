//! The experiment file (`faultflow sweep FILE`): TOML naming algorithms, envs, transfers,
//! seeds, step budgets and evaluation settings. `experiments/paper.toml` documents every key.

use crate::env_name::parse_env;
use crate::metrics::MetricConfig;
use crate::train_loop::{Algo, Transfer};
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

/// A parsed experiment file.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    /// Name of the sweep (the default output folder is `runs/NAME`).
    pub name: String,
    /// Output folder (relative to the working directory).
    #[serde(default)]
    pub out: Option<PathBuf>,
    /// Algorithms: `cfn`, `td3`, `ddpg`, `sac`, `ppo`.
    pub algos: Vec<String>,
    /// Seeds; every algorithm runs every seed.
    pub seeds: Vec<u64>,
    /// The Stage-1 env (healthy arm).
    #[serde(default = "normal_env")]
    pub normal: String,
    /// Stage-3 envs: any `faultflow env` name (fault, severity, coupled, progressive).
    pub faults: Vec<String>,
    /// Transfers for Stage 3: `none`, `params`, `params+buffer`.
    #[serde(default = "default_transfers")]
    pub transfers: Vec<String>,
    /// Stage 1.
    pub stage1: Stage,
    /// Stage 3.
    pub stage3: Stage,
    /// Evaluation.
    #[serde(default)]
    pub eval: EvalSpec,
    /// Metric settings of the report.
    #[serde(default)]
    pub metrics: MetricConfig,
    /// Per-algorithm overrides, e.g. `[algo.ppo]`.
    #[serde(default)]
    pub algo: BTreeMap<String, AlgoSpec>,
    /// `--emit slurm` settings.
    #[serde(default)]
    pub slurm: SlurmSpec,
}

fn normal_env() -> String {
    "normal".into()
}

fn default_transfers() -> Vec<String> {
    vec!["params+buffer".into()]
}

/// A stage's budget, and its evaluation where it differs from `[eval]`.
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Stage {
    /// Env steps per run.
    pub steps: u64,
    /// Evaluate every this many env steps (default: `[eval] every`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_every: Option<u64>,
    /// Fixed episodes per evaluation (default: `[eval] episodes`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval_episodes: Option<usize>,
}

/// Evaluation settings, the same for every algorithm (Stage 1 and Stage 3 alike unless a
/// stage sets its own `eval_every` / `eval_episodes`).
#[derive(Clone, Copy, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalSpec {
    /// Evaluate every this many env steps.
    pub every: u64,
    /// Fixed episodes per evaluation.
    pub episodes: usize,
    /// Seed of the evaluation episodes.
    pub seed: u64,
    /// Fresh episodes of the evaluation at the end of each Stage-3 run (0: none).
    pub final_episodes: usize,
}

impl Default for EvalSpec {
    fn default() -> Self {
        EvalSpec {
            every: 5000,
            episodes: 10,
            seed: crate::eval::EVAL_SEED,
            final_episodes: crate::train_loop::FINAL_EVAL_EPISODES,
        }
    }
}

impl SweepFile {
    /// Stage `stage`'s (1 or 3) evaluation period and fixed episodes.
    pub fn eval_of(&self, stage: u8) -> (u64, usize) {
        let s = if stage == 1 { self.stage1 } else { self.stage3 };
        (
            s.eval_every.unwrap_or(self.eval.every),
            s.eval_episodes.unwrap_or(self.eval.episodes),
        )
    }
}

/// Per-algorithm overrides.
#[derive(Clone, Debug, Default, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AlgoSpec {
    /// Stage-1 env steps.
    pub stage1_steps: Option<u64>,
    /// Stage-3 env steps.
    pub stage3_steps: Option<u64>,
    /// Transfers (replaces the top-level list).
    pub transfers: Option<Vec<String>>,
    /// Extra flags of the Stage-1 `faultflow train` command, e.g. `["--hidden", "64"]`.
    #[serde(default)]
    pub train_args: Vec<String>,
    /// Extra flags of the Stage-3 `faultflow adapt` command.
    #[serde(default)]
    pub adapt_args: Vec<String>,
}

/// Slurm settings of `--emit slurm`.
#[derive(Clone, Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SlurmSpec {
    /// `--partition` (none: the cluster's default).
    pub partition: Option<String>,
    /// `--account` (none: the user's default).
    pub account: Option<String>,
    /// `--time` per cell.
    pub time: String,
    /// `--cpus-per-task` (also the cell's thread count).
    pub cpus_per_task: u32,
    /// `--mem` per cell.
    pub mem: String,
}

impl Default for SlurmSpec {
    fn default() -> Self {
        SlurmSpec {
            partition: None,
            account: None,
            time: "24:00:00".into(),
            cpus_per_task: 2,
            mem: "8G".into(),
        }
    }
}

/// Flags the sweep sets itself; `train_args` / `adapt_args` may not repeat them.
const OWNED_FLAGS: &[&str] = &[
    "--algo",
    "--env",
    "--seed",
    "--steps",
    "--out",
    "--resume",
    "--quiet",
    "--from",
    "--transfer",
    "--eval-every",
    "--eval-episodes",
    "--eval-seed",
    "--final-episodes",
];

impl SweepFile {
    /// Reads and checks `path`.
    pub fn load(path: &Path) -> Result<SweepFile> {
        let text = std::fs::read_to_string(path)
            .with_context(|| format!("cannot read sweep file {}", path.display()))?;
        let mut f: SweepFile =
            Self::parse(&text).with_context(|| format!("sweep file {}", path.display()))?;
        // Arm files are named relative to the sweep file and stored resolved into edits, so
        // the sweep's runs do not depend on where it is started from.
        let dir = path.parent().unwrap_or(Path::new("."));
        let resolve = |env: &str| -> Result<String> {
            let items: Vec<String> = env
                .split('+')
                .map(|item| {
                    let i = item.trim();
                    if crate::env_name::is_arm_file(i) && Path::new(i).is_relative() {
                        dir.join(i).display().to_string()
                    } else {
                        item.to_string()
                    }
                })
                .collect();
            crate::env_name::stored_env(&items.join("+"))
        };
        f.normal = resolve(&f.normal).context("normal")?;
        f.faults = f
            .faults
            .iter()
            .map(|e| resolve(e))
            .collect::<Result<_>>()
            .context("faults")?;
        f.check()
            .with_context(|| format!("sweep file {}", path.display()))?;
        Ok(f)
    }

    /// Parses and checks a sweep file's text.
    pub fn parse(text: &str) -> Result<SweepFile> {
        let f: SweepFile = toml::from_str(text).map_err(|e| {
            // toml's message spans lines (it quotes the source); keep it to one.
            let msg = e.message().to_string();
            match e.span() {
                Some(s) => {
                    let line = text[..s.start.min(text.len())].matches('\n').count() + 1;
                    anyhow::anyhow!("line {line}: {msg}")
                }
                None => anyhow::anyhow!("{msg}"),
            }
        })?;
        f.check()?;
        Ok(f)
    }

    /// The output folder.
    pub fn out_dir(&self) -> PathBuf {
        self.out
            .clone()
            .unwrap_or_else(|| Path::new("runs").join(&self.name))
    }

    /// The algorithms, parsed.
    pub fn algos(&self) -> Result<Vec<Algo>> {
        self.algos.iter().map(|a| Algo::parse(a)).collect()
    }

    /// Algorithm `a`'s overrides (empty when it has none).
    pub fn spec_of(&self, a: &str) -> AlgoSpec {
        self.algo.get(a).cloned().unwrap_or_default()
    }

    /// Algorithm `a`'s transfers.
    pub fn transfers_of(&self, a: &str) -> Vec<String> {
        self.spec_of(a)
            .transfers
            .unwrap_or_else(|| self.transfers.clone())
    }

    fn check(&self) -> Result<()> {
        if self.name.is_empty() || self.name.contains(['/', '\\']) || self.name.starts_with('.') {
            bail!("name must be a plain folder name (got {:?})", self.name);
        }
        if self.algos.is_empty() || self.seeds.is_empty() {
            bail!("algos and seeds must not be empty");
        }
        let algos = self.algos()?;
        for (i, a) in algos.iter().enumerate() {
            if algos[..i].contains(a) {
                bail!("algos lists {} twice", a.name());
            }
        }
        let mut seeds = self.seeds.clone();
        seeds.sort_unstable();
        seeds.dedup();
        if seeds.len() != self.seeds.len() {
            bail!("seeds lists a seed twice");
        }
        parse_env(&self.normal).context("normal")?;
        for (i, f) in self.faults.iter().enumerate() {
            parse_env(f).context("faults")?;
            if self.faults[..i].contains(f) || env_label(f) == env_label(&self.normal) {
                bail!("faults lists {f:?} twice (or it is the normal env)");
            }
            if self.faults[..i]
                .iter()
                .any(|g| env_label(g) == env_label(f))
            {
                bail!("faults {f:?} and another name map to the same folder");
            }
        }
        if self.stage1.steps == 0 || self.stage3.steps == 0 {
            bail!("stage1.steps and stage3.steps must be positive");
        }
        for stage in [1, 3] {
            let (every, episodes) = self.eval_of(stage);
            if every == 0 || episodes == 0 {
                bail!(
                    "eval.every and eval.episodes (and stage{stage}.eval_every, eval_episodes) must be positive"
                );
            }
        }
        let m = &self.metrics;
        if m.window == 0
            || m.asymptote_evals == 0
            || m.variance_threshold.is_nan()
            || m.variance_threshold <= 0.0
        {
            bail!(
                "metrics.window and metrics.asymptote_evals must be positive, metrics.variance_threshold > 0"
            );
        }
        if self.slurm.cpus_per_task == 0 {
            bail!("slurm.cpus_per_task must be positive");
        }
        for key in self.algo.keys() {
            if !self.algos.contains(key) {
                bail!("[algo.{key}] is not one of algos = {:?}", self.algos);
            }
        }
        for (a, &algo) in self.algos.iter().zip(&algos) {
            let s = self.spec_of(a);
            if s.stage1_steps == Some(0) || s.stage3_steps == Some(0) {
                bail!("[algo.{a}] step budgets must be positive");
            }
            let transfers = self.transfers_of(a);
            if transfers.is_empty() && !self.faults.is_empty() {
                bail!("{a}: no transfers for Stage 3");
            }
            for (i, t) in transfers.iter().enumerate() {
                let Some(transfer) = Transfer::parse(t) else {
                    bail!(
                        "{a}: unknown transfer {t:?} (one of {})",
                        Transfer::names().join(", ")
                    );
                };
                if transfers[..i].contains(t) {
                    bail!("{a}: transfer {t} listed twice");
                }
                if transfer == Transfer::ParamsBuffer && !algo.has_buffer() {
                    bail!(
                        "{a} keeps no replay buffer: give it transfers = [\"params\"] in [algo.{a}]"
                    );
                }
            }
            for arg in s.train_args.iter().chain(&s.adapt_args) {
                let flag = arg.split('=').next().unwrap_or_default();
                if OWNED_FLAGS.contains(&flag) {
                    bail!("[algo.{a}]: {flag} is set by the sweep itself");
                }
            }
        }
        Ok(())
    }
}

/// A folder name for an env name: `damping@0.5+actuator` → `damping_0.5_actuator`.
pub fn env_label(env: &str) -> String {
    env.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '.' || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// A folder name for a transfer: `params+buffer` → `params_buffer`.
pub fn transfer_label(t: &str) -> String {
    t.replace('+', "_")
}

#[cfg(test)]
mod tests {
    use super::*;

    const MINI: &str = r#"
name = "mini"
algos = ["cfn", "ppo"]
seeds = [0, 1]
faults = ["rom", "damping@0.5"]
transfers = ["params", "params+buffer"]
[stage1]
steps = 1000
[stage3]
steps = 500
[algo.ppo]
transfers = ["params"]
stage1_steps = 4096
"#;

    #[test]
    fn parses_and_applies_overrides() {
        let f = SweepFile::parse(MINI).unwrap();
        assert_eq!(f.out_dir(), Path::new("runs/mini"));
        assert_eq!(f.transfers_of("cfn"), ["params", "params+buffer"]);
        assert_eq!(f.transfers_of("ppo"), ["params"]);
        assert_eq!(f.spec_of("ppo").stage1_steps, Some(4096));
        assert_eq!(f.eval.every, 5000);
        assert_eq!(f.metrics.window, 20);
        assert_eq!(env_label("damping@0.5+actuator"), "damping_0.5_actuator");
    }

    #[test]
    fn bad_files_get_one_line_errors() {
        let cases = [
            (MINI.replace("\"cfn\", ", "\"cfm\", "), "unknown algo"),
            (MINI.replace("\"rom\"", "\"rmo\""), "invalid env"),
            (
                MINI.replace(
                    "transfers = [\"params\"]",
                    "transfers = [\"params+buffer\"]",
                ),
                "ppo keeps no replay buffer",
            ),
            (MINI.replace("seeds = [0, 1]", "seeds = [0, 0]"), "twice"),
            (MINI.replace("steps = 500", "steps = 0"), "positive"),
            (MINI.replace("[algo.ppo]", "[algo.sac]"), "not one of algos"),
            (
                MINI.replace("name = \"mini\"", "name = \"mini\"\ncolour = 1"),
                "line 3",
            ),
            (
                MINI.replace("stage1_steps = 4096", "train_args = [\"--seed\", \"3\"]"),
                "set by the sweep",
            ),
            (MINI.replace("[stage3]\nsteps = 500\n", ""), "stage3"),
        ];
        for (text, want) in cases {
            let e = format!("{:#}", SweepFile::parse(&text).unwrap_err());
            assert!(e.contains(want), "{want:?} not in {e:?}");
            assert!(!e.contains('\n'), "{e:?}");
        }
    }
}
