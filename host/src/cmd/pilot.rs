//! `faultflow pilot`.

use anyhow::Result;
use faultflow_host::pilot::{self, PilotConfig};
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Pick fault severities that hurt: evaluate a sweep's Stage-1 policies, unadapted, on each
/// fault kind over a grid of severities, and report per kind the smallest severity where
/// every algorithm's median drop H − R(0) is at least --min-drop.
///
/// Run it between `faultflow sweep FILE --stage 1` and the full sweep, and put the printed
/// env names in the file's `faults`. Every drop is paired: the healthy and the faulted return
/// of a policy come from the same episodes. Writes pilot.json, pilot.csv (one row per policy
/// and env), pilot.md (medians, the picks in bold) and drop-vs-severity.png into --out;
/// `faultflow report` shows them when they sit in RUNS_DIR/pilot.
#[derive(clap::Args)]
pub struct Args {
    /// The sweep's output folder (default: the runs/* folder with the newest sweep.json).
    runs: Option<PathBuf>,
    /// Where to write (default: RUNS_DIR/pilot).
    #[arg(long)]
    out: Option<PathBuf>,
    /// A kind's severities, KIND=S1,S2,... (repeatable; replaces the default grid: rom
    /// 1–1.4, damping 1–20, actuator 1–1.9, structural 1–4).
    #[arg(long, value_name = "KIND=S1,S2")]
    grid: Vec<String>,
    /// Env names measured as they are, beside the grid (default: the study's coded faults).
    #[arg(long, value_name = "ENV", value_delimiter = ',')]
    also: Option<Vec<String>>,
    /// Episodes per evaluation.
    #[arg(long, default_value_t = 100)]
    episodes: usize,
    /// Seed of the evaluation episodes (the sweep's evaluation seed by default).
    #[arg(long, default_value_t = faultflow_host::eval::EVAL_SEED)]
    seed: u64,
    /// The median drop (return units) every algorithm must reach.
    #[arg(long, default_value_t = 5.0)]
    min_drop: f64,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let runs = match args.runs {
        Some(r) => r,
        None => faultflow_host::report::latest_sweep(Path::new("runs"))?,
    };
    let mut cfg = PilotConfig {
        episodes: args.episodes,
        seed: args.seed,
        min_drop: args.min_drop,
        ..PilotConfig::default()
    };
    if !args.grid.is_empty() {
        cfg.grid = args
            .grid
            .iter()
            .map(|g| pilot::parse_grid_entry(g))
            .collect::<Result<_>>()?;
    }
    if let Some(also) = args.also {
        cfg.extra = also;
    }
    faultflow_host::sweep::read_plan(&runs)?;
    let points: usize = cfg.grid.iter().map(|g| g.1.len()).sum::<usize>() + cfg.extra.len();
    eprintln!(
        "pilot: {} envs (and the healthy arm) × every finished Stage-1 policy of {}, {} episodes each",
        points,
        runs.display(),
        cfg.episodes
    );
    let p = pilot::run(&runs, &cfg)?;
    let out = args.out.unwrap_or_else(|| runs.join("pilot"));
    let files = pilot::write(&p, &out)?;
    print!("{}", pilot::markdown(&p));
    let envs: Vec<String> = p.choices.iter().map(|c| format!("\"{}\"", c.env)).collect();
    println!("\nfaults = [{}]", envs.join(", "));
    println!("wrote {} files in {}", files.len(), out.display());
    Ok(ExitCode::SUCCESS)
}
