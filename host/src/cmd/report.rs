//! `faultflow report`.

use anyhow::Result;
use faultflow_host::report;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

/// Tables (Markdown, CSV) and PNG figures of a sweep in the study's layout.
///
/// First the study's question: the verdict ("CFlowNets adapt faster", its rule stated) over
/// the four fault kinds and over the study's coded faults, the recovery table (H, R(0), drop,
/// R*, T50, T90, nAUC, final return against the frozen and zero-action controls), what the
/// replay buffer adds, the severity pilot (RUNS_DIR/pilot, from `faultflow pilot`), y(t)
/// figures and a forest plot. Then the study's tables:
/// asymptotic performance per algorithm and fault, steps and wall time to converge,
/// execution time per 1 M steps, peak memory, retention and the CFlowNets transfer
/// comparison, each beside the study's published figures; learning curves per fault with
/// 95% bands, a convergence bar chart, params vs params+buffer curves.
#[derive(clap::Args)]
pub struct Args {
    /// The sweep's output folder (default: the runs/* folder with the newest sweep.json).
    runs: Option<PathBuf>,
    /// Where to write (default: RUNS_DIR/report).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Smallest R* − R(0) (return units) with something to recover, instead of the sweep
    /// file's `[metrics] min_gap` (default 0.5): how much the verdict depends on it.
    #[arg(long)]
    min_gap: Option<f64>,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let runs = match args.runs {
        Some(r) => r,
        None => report::latest_sweep(Path::new("runs"))?,
    };
    let out = args.out.unwrap_or_else(|| runs.join("report"));
    let w = report::write_with(&runs, &out, args.min_gap)?;
    println!(
        "wrote {} and {} more files ({} of {} cells finished)",
        w.markdown.display(),
        w.files.len() - 1,
        w.finished.0,
        w.finished.1
    );
    Ok(ExitCode::SUCCESS)
}
