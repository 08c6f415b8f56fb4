//! `faultflow sweep`.

use anyhow::{Context, Result};
use faultflow_host::sweep::{self, local, plan::command_line, slurm};
use std::path::PathBuf;
use std::process::ExitCode;

/// Run an experiment file: Stage 1 per algorithm and seed, then Stage 3 per fault and
/// transfer, skipping finished cells (a killed sweep resumes where it stopped).
///
/// Each cell is one `faultflow train` / `faultflow adapt` command (see --dry-run), run as a
/// child process with its log in OUT/logs/; OUT/sweep.json records the plan for
/// `faultflow report`. Shipped files: experiments/quick.toml (about 30 minutes here) and
/// experiments/paper.toml (the study's protocol). Stop with Ctrl-C (it stops the cells too;
/// each resumes from its last checkpoint).
#[derive(clap::Args)]
pub struct Args {
    /// The experiment file (TOML).
    file: PathBuf,
    /// Cells run at once (default: the number of cores); each gets cores / jobs threads.
    #[arg(long)]
    jobs: Option<usize>,
    /// Output folder (default: the file's `out`, else runs/NAME).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Write job scripts for a cluster instead of running here (OUT/slurm/).
    #[arg(long, value_enum)]
    emit: Option<Emit>,
    /// Print each cell's command line (and whether it is finished) and exit.
    #[arg(long)]
    dry_run: bool,
    /// Run only Stage 1 (the healthy-arm cells), e.g. to pick fault severities with
    /// `faultflow pilot` before Stage 3; the same command without it goes on from there.
    #[arg(long, value_name = "1")]
    stage: Option<u8>,
    /// No progress bar.
    #[arg(long)]
    quiet: bool,
}

/// Cluster job scripts.
#[derive(Clone, Copy, Debug, clap::ValueEnum)]
enum Emit {
    /// A Slurm job array (one task per cell), a report job and submit.sh.
    Slurm,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args {
        file,
        jobs,
        out,
        emit,
        dry_run,
        stage,
        quiet,
    } = args;
    let f = sweep::SweepFile::load(&file)?;
    let mut plan = sweep::expand(&f, out.as_deref())?;
    match stage {
        None => {}
        Some(1) => plan.cells.retain(|c| c.stage == 1),
        Some(s) => {
            anyhow::bail!("--stage {s}: only --stage 1 can run on its own (Stage 3 needs Stage 1)")
        }
    }
    if dry_run {
        for c in &plan.cells {
            let state = if c.is_done(&plan.out) { "done" } else { "todo" };
            println!("{state} {}", command_line("faultflow", c));
        }
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(Emit::Slurm) = emit {
        let files = slurm::emit(&plan, &f.slurm)?;
        for p in &files {
            println!("wrote {}", p.display());
        }
        println!(
            "{} cells; submit with: bash {}",
            plan.cells.len(),
            files[2].display()
        );
        return Ok(ExitCode::SUCCESS);
    }
    let jobs = jobs.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
    let program = std::env::current_exe().context("cannot find the faultflow binary")?;
    let o = local::run(
        &plan,
        &local::LocalOptions {
            jobs,
            program,
            quiet,
        },
    )?;
    println!(
        "sweep {}: {} cells run, {} already finished, {} failed, {} not run (their Stage 1 failed); results in {}",
        plan.name,
        o.ran.len(),
        o.skipped.len(),
        o.failed.len(),
        o.blocked.len(),
        plan.out.display()
    );
    for (id, e) in &o.failed {
        eprintln!("failed {id}: {e}");
    }
    Ok(if o.failed.is_empty() && o.blocked.is_empty() {
        ExitCode::SUCCESS
    } else {
        ExitCode::from(1)
    })
}
