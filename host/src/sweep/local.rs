//! Runs a plan's cells on this machine: up to `jobs` child `faultflow` processes at a time,
//! each Stage-3 cell after its Stage-1 cell, finished cells skipped. Every command carries
//! `--resume`, so a cell that was cut off continues from its last checkpoint.

use super::plan::{Cell, Plan, command_line};
use crate::train_loop::Progress;
use anyhow::{Context, Result, bail};
use std::io::Write;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::sync::{Condvar, Mutex};
use std::time::Instant;

/// How to run.
#[derive(Clone, Debug)]
pub struct LocalOptions {
    /// Cells at a time.
    pub jobs: usize,
    /// The `faultflow` executable the cells run.
    pub program: PathBuf,
    /// No progress bar or per-cell lines.
    pub quiet: bool,
}

#[derive(Clone, Debug, PartialEq)]
enum Status {
    Pending,
    Running,
    Done,
    AlreadyDone,
    Failed(String),
    Blocked,
}

/// What a local sweep did.
#[derive(Clone, Debug, Default)]
pub struct Outcome {
    /// Cells run to completion now.
    pub ran: Vec<String>,
    /// Cells found finished and skipped.
    pub skipped: Vec<String>,
    /// Cells that failed, with the reason.
    pub failed: Vec<(String, String)>,
    /// Cells not run because the cell they start from failed.
    pub blocked: Vec<String>,
}

/// The threads a cell may use when `jobs` run at once (the cores shared evenly).
fn threads_per_cell(jobs: usize) -> usize {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    (cores / jobs.max(1)).max(1)
}

/// Runs `plan`. Writes `OUT/sweep.json` (the plan, for `faultflow report`) and one log per
/// cell in `OUT/logs/`. Refuses to start while another sweep holds `OUT/sweep.lock`.
pub fn run(plan: &Plan, opts: &LocalOptions) -> Result<Outcome> {
    if opts.jobs == 0 {
        bail!("--jobs must be positive");
    }
    let out = &plan.out;
    let logs = out.join("logs");
    std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
    let lock_path = out.join("sweep.lock");
    let Some(lock) = crate::run::dir::try_lock(&lock_path)? else {
        bail!(
            "another sweep is running on {} (it holds {})",
            out.display(),
            lock_path.display()
        );
    };
    crate::run::atomic::write_json(&out.join("sweep.json"), plan)?;

    let status: Vec<Status> = plan
        .cells
        .iter()
        .map(|c| {
            if c.is_done(out) {
                Status::AlreadyDone
            } else {
                Status::Pending
            }
        })
        .collect();
    let skipped = status.iter().filter(|s| **s == Status::AlreadyDone).count();
    let bar = Progress::counting(plan.cells.len() as u64, "cells", opts.quiet);
    bar.set(skipped as u64, None);
    // Per-cell lines: above the bar on a terminal, plain lines on stderr in a log.
    let say = |line: String| bar.line(&line);
    if skipped > 0 {
        say(format!(
            "{skipped} of {} cells already finished; skipping them",
            plan.cells.len()
        ));
    }
    let threads = threads_per_cell(opts.jobs).to_string();
    let state = (Mutex::new(status), Condvar::new());

    let next = |st: &mut Vec<Status>| -> Option<Option<usize>> {
        // Some(Some(i)): run i; Some(None): wait; None: nothing left.
        loop {
            let mut changed = false;
            for i in 0..st.len() {
                if st[i] != Status::Pending {
                    continue;
                }
                match plan.cells[i].after.map(|j| &st[j]) {
                    None | Some(Status::Done) | Some(Status::AlreadyDone) => {
                        st[i] = Status::Running;
                        return Some(Some(i));
                    }
                    Some(Status::Failed(_)) | Some(Status::Blocked) => {
                        st[i] = Status::Blocked;
                        changed = true;
                    }
                    _ => {}
                }
            }
            if !changed {
                break;
            }
        }
        if st.contains(&Status::Pending) {
            Some(None)
        } else {
            None
        }
    };

    std::thread::scope(|s| {
        for _ in 0..opts.jobs.min(plan.cells.len().max(1)) {
            s.spawn(|| {
                loop {
                    let i = {
                        let (m, cv) = &state;
                        let mut st = m.lock().unwrap_or_else(|p| p.into_inner());
                        loop {
                            match next(&mut st) {
                                Some(Some(i)) => break Some(i),
                                Some(None) => {
                                    st = cv.wait(st).unwrap_or_else(|p| p.into_inner());
                                }
                                None => break None,
                            }
                        }
                    };
                    let Some(i) = i else {
                        state.1.notify_all();
                        return;
                    };
                    let cell = &plan.cells[i];
                    let t0 = Instant::now();
                    let result = run_cell(cell, opts, &logs, &threads, plan);
                    let secs = t0.elapsed().as_secs_f64();
                    let new = match result {
                        Ok(()) => Status::Done,
                        Err(e) => Status::Failed(format!("{e:#}")),
                    };
                    match &new {
                        Status::Done => say(format!(
                            "done   {} ({secs:.0} s, {}/{})",
                            cell.id,
                            bar.position() + 1,
                            plan.cells.len()
                        )),
                        Status::Failed(e) => say(format!("FAILED {}: {e}", cell.id)),
                        _ => {}
                    }
                    bar.inc();
                    let (m, cv) = &state;
                    m.lock().unwrap_or_else(|p| p.into_inner())[i] = new;
                    cv.notify_all();
                }
            });
        }
    });
    bar.finish();
    drop(lock);

    let st = state.0.into_inner().unwrap_or_else(|p| p.into_inner());
    let mut o = Outcome::default();
    for (c, s) in plan.cells.iter().zip(st) {
        match s {
            Status::Done => o.ran.push(c.id.clone()),
            Status::AlreadyDone => o.skipped.push(c.id.clone()),
            Status::Failed(e) => o.failed.push((c.id.clone(), e)),
            Status::Blocked | Status::Pending | Status::Running => o.blocked.push(c.id.clone()),
        }
    }
    Ok(o)
}

fn run_cell(
    cell: &Cell,
    opts: &LocalOptions,
    logs: &std::path::Path,
    threads: &str,
    plan: &Plan,
) -> Result<()> {
    let log_path = logs.join(format!("{}.log", cell.slug()));
    let mut log = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log_path)
        .with_context(|| format!("cannot open {}", log_path.display()))?;
    writeln!(log, "$ {}", command_line("faultflow", cell))?;
    let mut cmd = Command::new(&opts.program);
    cmd.args(&cell.args)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log.try_clone()?);
    for var in ["RAYON_NUM_THREADS", "MATMUL_NUM_THREADS"] {
        if std::env::var_os(var).is_none() {
            cmd.env(var, threads);
        }
    }
    // A killed sweep takes its cells with it (they would hold their run folders' locks
    // against the sweep's rerun).
    cmd.env(
        crate::run::dir::DIE_WITH_PARENT,
        std::process::id().to_string(),
    );
    let status = cmd
        .status()
        .with_context(|| format!("cannot start {}", opts.program.display()))?;
    if !status.success() {
        let text = std::fs::read_to_string(&log_path).unwrap_or_default();
        let last = text
            .lines()
            .rev()
            .find(|l| !l.trim().is_empty())
            .unwrap_or("");
        bail!("{status}: {last} (log {})", log_path.display());
    }
    if !cell.is_done(&plan.out) {
        bail!(
            "exited without finishing its {} steps (log {})",
            cell.steps,
            log_path.display()
        );
    }
    Ok(())
}
