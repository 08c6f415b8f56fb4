//! `faultflow sweep FILE --emit slurm`: the same cells as a Slurm job array.
//!
//! Writes into `OUT/slurm/`:
//! - `cells.sbatch`: one array task per cell; task *i* runs cell *i*'s command, identical to
//!   the local one (`$FAULTFLOW` is the program, `faultflow` unless set);
//! - `report.sbatch`: `faultflow report OUT`;
//! - `submit.sh`: submits the Stage-1 tasks, the Stage-3 tasks after them (`afterok`), and the
//!   report after everything (`afterany`). Run it from the directory the sweep was emitted in
//!   (the cells' paths are relative to it); jobs start there, Slurm's default.

use super::plan::{Plan, command_line, shell_quote};
use super::spec::SlurmSpec;
use anyhow::{Result, bail};
use std::fmt::Write as _;
use std::path::PathBuf;

/// The files written, in order: cells, report, submit.
pub fn emit(plan: &Plan, slurm: &SlurmSpec) -> Result<Vec<PathBuf>> {
    if plan.cells.is_empty() {
        bail!("the sweep has no cells");
    }
    let dir = plan.out.join("slurm");
    std::fs::create_dir_all(&dir)?;
    std::fs::create_dir_all(plan.out.join("logs"))?;
    let out = shell_quote(&plan.out.to_string_lossy());
    let n = plan.cells.len();
    let n1 = plan.cells.iter().filter(|c| c.stage == 1).count();
    let header = |job: &str, array: Option<&str>| -> String {
        let mut s = String::from("#!/bin/bash\n");
        let _ = writeln!(s, "#SBATCH --job-name=faultflow-{}-{job}", plan.name);
        if let Some(a) = array {
            let _ = writeln!(s, "#SBATCH --array={a}");
            let _ = writeln!(
                s,
                "#SBATCH --output={}/logs/slurm-%A_%a.out",
                plan.out.display()
            );
        } else {
            let _ = writeln!(
                s,
                "#SBATCH --output={}/logs/slurm-%j.out",
                plan.out.display()
            );
        }
        let _ = writeln!(s, "#SBATCH --cpus-per-task={}", slurm.cpus_per_task);
        let _ = writeln!(s, "#SBATCH --mem={}", slurm.mem);
        let _ = writeln!(s, "#SBATCH --time={}", slurm.time);
        if let Some(p) = &slurm.partition {
            let _ = writeln!(s, "#SBATCH --partition={p}");
        }
        if let Some(a) = &slurm.account {
            let _ = writeln!(s, "#SBATCH --account={a}");
        }
        s.push_str("set -euo pipefail\nFAULTFLOW=${FAULTFLOW:-faultflow}\n");
        s
    };

    let mut cells = header("cells", Some(&format!("0-{}", n - 1)));
    let _ = writeln!(
        cells,
        "# Sweep {:?}: {n} cells, one per array task ({n1} Stage 1 = tasks 0-{}, then Stage 3).\n\
         # Submit with submit.sh, which orders Stage 3 after Stage 1. Each command below is the\n\
         # one `faultflow sweep` runs locally; --resume makes a requeued task continue.",
        plan.name,
        n1 - 1
    );
    cells.push_str(
        "export RAYON_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}\n\
         export MATMUL_NUM_THREADS=${SLURM_CPUS_PER_TASK:-1}\n\
         case \"${SLURM_ARRAY_TASK_ID:?run as a Slurm array task}\" in\n",
    );
    for (i, c) in plan.cells.iter().enumerate() {
        let _ = writeln!(
            cells,
            "  {i}) exec {} ;;",
            command_line("\"$FAULTFLOW\"", c)
        );
    }
    cells.push_str("  *) echo \"no cell $SLURM_ARRAY_TASK_ID\" >&2; exit 2 ;;\nesac\n");

    let mut report = header("report", None);
    let _ = writeln!(report, "exec \"$FAULTFLOW\" report {out}");

    let slurm_dir = shell_quote(&dir.to_string_lossy());
    let mut submit = String::from("#!/bin/bash\n");
    let _ = writeln!(
        submit,
        "# Submits sweep {:?}: Stage 1, then Stage 3, then the report. Run from the directory\n\
         # `faultflow sweep --emit slurm` ran in. Set FAULTFLOW to the binary's path if it is\n\
         # not on the compute nodes' PATH (sbatch passes the environment on).\n\
         set -euo pipefail",
        plan.name
    );
    let _ = writeln!(
        submit,
        "s1=$(sbatch --parsable --array=0-{} {slurm_dir}/cells.sbatch)",
        n1 - 1
    );
    if n > n1 {
        let _ = writeln!(
            submit,
            "s3=$(sbatch --parsable --array={n1}-{} --dependency=afterok:\"$s1\" {slurm_dir}/cells.sbatch)",
            n - 1
        );
    } else {
        submit.push_str("s3=$s1\n");
    }
    let _ = writeln!(
        submit,
        "r=$(sbatch --parsable --dependency=afterany:\"$s3\" {slurm_dir}/report.sbatch)\n\
         echo \"submitted: stage 1 $s1, stage 3 $s3, report $r\""
    );

    let mut written = Vec::new();
    for (name, text) in [
        ("cells.sbatch", cells),
        ("report.sbatch", report),
        ("submit.sh", submit),
    ] {
        let p = dir.join(name);
        crate::run::atomic::write(&p, text.as_bytes())?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            std::fs::set_permissions(&p, std::fs::Permissions::from_mode(0o755))?;
        }
        written.push(p);
    }
    crate::run::atomic::write_json(&plan.out.join("sweep.json"), plan)?;
    Ok(written)
}
