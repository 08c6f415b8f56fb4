//! A sweep file expanded into cells: Stage 1 once per algorithm and seed on the healthy arm,
//! then Stage 3 per fault and transfer from that Stage-1 run. Each cell is one `faultflow`
//! command line; the local runner and the Slurm script run exactly these.

use super::spec::{SweepFile, env_label, transfer_label};
use crate::metrics::MetricConfig;
use crate::train_loop::Algo;
use anyhow::Result;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// One run of the sweep.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Cell {
    /// Unique id, also the folder below the sweep's output: `td3/seed0/rom-params_buffer`.
    pub id: String,
    /// 1 (healthy arm) or 3 (adaptation to a fault).
    pub stage: u8,
    /// Algorithm.
    pub algo: Algo,
    /// Seed.
    pub seed: u64,
    /// Env name.
    pub env: String,
    /// Stage-3 transfer (`None` for Stage 1).
    pub transfer: Option<String>,
    /// Env steps.
    pub steps: u64,
    /// Index of the cell this one starts from (its Stage-1 run).
    pub after: Option<usize>,
    /// The command's arguments after the program name.
    pub args: Vec<String>,
}

impl Cell {
    /// The run folder, given the sweep's output folder.
    pub fn dir(&self, out: &Path) -> PathBuf {
        out.join(&self.id)
    }

    /// A file-name form of the id (for logs).
    pub fn slug(&self) -> String {
        self.id.replace('/', "-")
    }

    /// The done record of the run in `out` if it has finished all its env steps.
    pub fn done(&self, out: &Path) -> Result<Option<crate::run::dir::Done>> {
        Ok(crate::run::dir::read_done(&self.dir(out))?.filter(|d| d.env_steps >= self.steps))
    }

    /// Whether the run in `out` has finished all its env steps (an unreadable record: no).
    pub fn is_done(&self, out: &Path) -> bool {
        matches!(self.done(out), Ok(Some(_)))
    }
}

/// The expanded sweep, as `sweep.json` records it for the report.
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct Plan {
    /// Sweep name.
    pub name: String,
    /// Output folder the commands write to.
    pub out: PathBuf,
    /// Algorithms in file order.
    pub algos: Vec<Algo>,
    /// Seeds.
    pub seeds: Vec<u64>,
    /// Stage-1 env.
    pub normal: String,
    /// Stage-3 envs.
    pub faults: Vec<String>,
    /// Metric settings.
    pub metrics: MetricConfig,
    /// Stage-1 cells first, then Stage 3 (the Slurm script relies on this order).
    pub cells: Vec<Cell>,
    /// The faultflow version that expanded it.
    pub faultflow_version: String,
}

/// Expands `f`; `out` overrides the file's output folder.
pub fn expand(f: &SweepFile, out: Option<&Path>) -> Result<Plan> {
    let out = out.map_or_else(|| f.out_dir(), Path::to_path_buf);
    let out_s = out.to_string_lossy().into_owned();
    let mut cells = Vec::new();
    let mut stage1 = Vec::new();
    for a in &f.algos {
        let s = f.spec_of(a);
        for &seed in &f.seeds {
            let id = format!("{a}/seed{seed}/{}", env_label(&f.normal));
            let steps = s.stage1_steps.unwrap_or(f.stage1.steps);
            let (every, episodes) = f.eval_of(1);
            let mut args: Vec<String> = vec![
                "train".into(),
                "--algo".into(),
                a.clone(),
                "--env".into(),
                f.normal.clone(),
                "--seed".into(),
                seed.to_string(),
                "--steps".into(),
                steps.to_string(),
                "--eval-every".into(),
                every.to_string(),
                "--eval-episodes".into(),
                episodes.to_string(),
                "--eval-seed".into(),
                f.eval.seed.to_string(),
                "--out".into(),
                format!("{out_s}/{id}"),
                "--resume".into(),
                "--quiet".into(),
            ];
            args.extend(s.train_args.iter().cloned());
            stage1.push((a.clone(), seed, cells.len()));
            cells.push(Cell {
                id,
                stage: 1,
                algo: Algo::parse(a)?,
                seed,
                env: f.normal.clone(),
                transfer: None,
                steps,
                after: None,
                args,
            });
        }
    }
    for (a, seed, from) in stage1 {
        let s = f.spec_of(&a);
        let steps = s.stage3_steps.unwrap_or(f.stage3.steps);
        let (every, episodes) = f.eval_of(3);
        for fault in &f.faults {
            for t in f.transfers_of(&a) {
                let id = format!("{a}/seed{seed}/{}-{}", env_label(fault), transfer_label(&t));
                let mut args: Vec<String> = vec![
                    "adapt".into(),
                    "--from".into(),
                    format!("{out_s}/{}", cells[from].id),
                    "--env".into(),
                    fault.clone(),
                    "--transfer".into(),
                    t.clone(),
                    "--seed".into(),
                    seed.to_string(),
                    "--steps".into(),
                    steps.to_string(),
                    // Every algorithm's Stage 3 is evaluated alike (and at step 0).
                    "--eval-every".into(),
                    every.to_string(),
                    "--eval-episodes".into(),
                    episodes.to_string(),
                    "--eval-seed".into(),
                    f.eval.seed.to_string(),
                    "--final-episodes".into(),
                    f.eval.final_episodes.to_string(),
                    "--out".into(),
                    format!("{out_s}/{id}"),
                    "--resume".into(),
                    "--quiet".into(),
                ];
                args.extend(s.adapt_args.iter().cloned());
                cells.push(Cell {
                    id,
                    stage: 3,
                    algo: Algo::parse(&a)?,
                    seed,
                    env: fault.clone(),
                    transfer: Some(t),
                    steps,
                    after: Some(from),
                    args,
                });
            }
        }
    }
    Ok(Plan {
        name: f.name.clone(),
        out,
        algos: f.algos()?,
        seeds: f.seeds.clone(),
        normal: f.normal.clone(),
        faults: f.faults.clone(),
        metrics: f.metrics,
        cells,
        faultflow_version: env!("CARGO_PKG_VERSION").into(),
    })
}

/// Quotes `s` for a POSIX shell (only when it needs it).
pub fn shell_quote(s: &str) -> String {
    let plain = !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || "-_./=+,:@%^".contains(c));
    if plain {
        s.to_string()
    } else {
        format!("'{}'", s.replace('\'', r"'\''"))
    }
}

/// A cell's command line, with `program` first, shell-quoted.
pub fn command_line(program: &str, cell: &Cell) -> String {
    std::iter::once(program.to_string())
        .chain(cell.args.iter().map(|a| shell_quote(a)))
        .collect::<Vec<_>>()
        .join(" ")
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stage1_once_per_algo_and_seed_then_stage3() {
        let f = SweepFile::parse(
            r#"
name = "t"
algos = ["td3", "ppo"]
seeds = [3, 4]
faults = ["rom", "actuator"]
transfers = ["params", "params+buffer"]
[stage1]
steps = 100
[stage3]
steps = 50
eval_every = 25
[algo.ppo]
transfers = ["params"]
adapt_args = ["--start-steps", "10"]
"#,
        )
        .unwrap();
        let p = expand(&f, Some(Path::new("o u t"))).unwrap();
        // 2 algos × 2 seeds Stage 1; td3 2 × 2 × 2 and ppo 2 × 2 × 1 Stage 3.
        assert_eq!(p.cells.len(), 4 + 8 + 4);
        assert!(p.cells[..4].iter().all(|c| c.stage == 1));
        assert!(p.cells[4..].iter().all(|c| c.stage == 3));
        let c = p
            .cells
            .iter()
            .find(|c| c.id == "ppo/seed4/actuator-params")
            .unwrap();
        assert_eq!(p.cells[c.after.unwrap()].id, "ppo/seed4/normal");
        assert_eq!(c.args.last().unwrap(), "10");
        assert_eq!(
            command_line("faultflow", c),
            "faultflow adapt --from 'o u t/ppo/seed4/normal' --env actuator --transfer params \
             --seed 4 --steps 50 --eval-every 25 --eval-episodes 10 --eval-seed 1000 \
             --final-episodes 100 --out 'o u t/ppo/seed4/actuator-params' --resume --quiet \
             --start-steps 10"
        );
        let mut ids: Vec<&str> = p.cells.iter().map(|c| c.id.as_str()).collect();
        ids.sort_unstable();
        ids.dedup();
        assert_eq!(ids.len(), p.cells.len());
        assert_eq!(shell_quote("it's"), r"'it'\''s'");
        assert_eq!(shell_quote(""), "''");
    }

    /// Every transfer where it makes sense, for every algorithm: three per fault for the
    /// ones with a buffer, none and params for PPO; each Stage-3 cell evaluated alike.
    #[test]
    fn every_transfer_of_every_algorithm() {
        let f = SweepFile::parse(
            r#"
name = "t"
algos = ["cfn", "td3", "ddpg", "sac", "ppo"]
seeds = [0]
faults = ["rom"]
transfers = ["none", "params", "params+buffer"]
[stage1]
steps = 100
[stage3]
steps = 50
eval_episodes = 20
[algo.ppo]
transfers = ["none", "params"]
"#,
        )
        .unwrap();
        let p = expand(&f, None).unwrap();
        assert_eq!(p.cells.len(), 5 + 4 * 3 + 2);
        for c in &p.cells[5..] {
            let t = c.transfer.as_deref().unwrap();
            let want = if c.algo == Algo::Ppo {
                ["none", "params"].contains(&t)
            } else {
                ["none", "params", "params+buffer"].contains(&t)
            };
            assert!(want, "{}", c.id);
            let line = command_line("faultflow", c);
            assert!(
                line.contains(&format!("--transfer {t} "))
                    && line.contains("--eval-every 5000 --eval-episodes 20 --eval-seed 1000")
                    && line.contains("--final-episodes 100"),
                "{line}"
            );
        }
        // Stage 1 keeps [eval]'s episodes.
        assert!(command_line("faultflow", &p.cells[0]).contains("--eval-episodes 10 "));
    }
}
