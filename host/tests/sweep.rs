//! `faultflow sweep` and `faultflow report` end to end: a killed sweep resumes without redoing
//! finished cells; `--emit slurm` writes valid scripts whose tasks run the local commands.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_faultflow")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("ff-sweep-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// TD3 (both transfers) and PPO (tiny networks), two seeds, two faults: 4 Stage-1 cells,
/// 12 Stage-3 cells.
fn sweep_file(dir: &Path, td3_steps: u64) -> PathBuf {
    let text = format!(
        r#"
name = "t"
out = "{out}"
algos = ["td3", "ppo"]
seeds = [0, 1]
faults = ["rom", "damping@0.5"]
[stage1]
steps = {td3_steps}
[stage3]
steps = 400
[eval]
every = 200
episodes = 2
final_episodes = 5
[metrics]
asymptote_evals = 2
window = 2
variance_threshold = 100.0
nauc_budgets = [400, 800]
[algo.td3]
transfers = ["params", "params+buffer"]
train_args = ["--hidden", "16,16", "--start-steps", "100", "--batch", "32"]
[algo.ppo]
transfers = ["params"]
train_args = ["--hidden", "16,16", "--n-steps", "200", "--batch", "50"]
"#,
        out = dir.join("runs").display()
    );
    let p = dir.join("t.toml");
    std::fs::write(&p, text).unwrap();
    p
}

fn plan_cells(out: &Path) -> Vec<serde_json::Value> {
    let plan: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("sweep.json")).unwrap()).unwrap();
    plan["cells"].as_array().unwrap().clone()
}

fn done_record(out: &Path, id: &str) -> Option<(String, std::time::SystemTime)> {
    let p = out.join(id).join("done.json");
    let text = std::fs::read_to_string(&p).ok()?;
    Some((text, std::fs::metadata(&p).unwrap().modified().unwrap()))
}

#[test]
fn killed_sweep_resumes_without_redoing_finished_cells() {
    let dir = tmp("resume");
    let file = sweep_file(&dir, 8000);
    let out = dir.join("runs");
    // Its own process group, so the kill takes the running cell with it (as Ctrl-C does).
    let mut child = Command::new(bin())
        .args(["sweep", file.to_str().unwrap(), "--jobs", "1", "--quiet"])
        .process_group(0)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    // Kill once the first cell has finished and the second has written an evaluation.
    loop {
        let first = done_record(&out, "td3/seed0/normal").is_some();
        let second_started = out.join("td3/seed1/normal/evals.csv").exists();
        if first && second_started {
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the sweep ended before it could be killed mid-cell"
        );
        assert!(t0.elapsed() < Duration::from_secs(300), "sweep too slow");
        std::thread::sleep(Duration::from_millis(5));
    }
    let killed = Command::new("kill")
        .args(["-KILL", "--", &format!("-{}", child.id())])
        .status()
        .unwrap();
    assert!(killed.success());
    let _ = child.wait();
    let cells = plan_cells(&out);
    assert_eq!(cells.len(), 16);
    let before: Vec<Option<(String, std::time::SystemTime)>> = cells
        .iter()
        .map(|c| done_record(&out, c["id"].as_str().unwrap()))
        .collect();
    assert!(before[0].is_some(), "first cell finished before the kill");
    assert!(
        before[1].is_none(),
        "second cell was cut off: {:?} {:?}",
        cells[1]["id"],
        std::fs::read_to_string(out.join("td3/seed1/normal/evals.csv"))
    );

    let o = Command::new(bin())
        .args(["sweep", file.to_str().unwrap(), "--jobs", "2", "--quiet"])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let finished_before = before.iter().filter(|b| b.is_some()).count();
    assert!(
        stdout.contains(&format!(
            "{} cells run, {finished_before} already finished, 0 failed",
            16 - finished_before
        )),
        "{stdout}"
    );
    for (c, b) in cells.iter().zip(&before) {
        let id = c["id"].as_str().unwrap();
        let after = done_record(&out, id).unwrap_or_else(|| panic!("{id} not finished"));
        let log = std::fs::read_to_string(
            out.join("logs")
                .join(format!("{}.log", id.replace('/', "-"))),
        )
        .unwrap();
        let starts = log
            .lines()
            .filter(|l| l.starts_with("$ faultflow "))
            .count();
        match b {
            // Finished before the kill: not run again, record untouched.
            Some(rec) => {
                assert_eq!(&after, rec, "{id} was redone");
                assert_eq!(starts, 1, "{id}: {log}");
            }
            None if id == "td3/seed1/normal" => assert_eq!(starts, 2, "{id} resumed: {log}"),
            None => {}
        }
    }
    // A third run has nothing to do.
    let o = Command::new(bin())
        .args(["sweep", file.to_str().unwrap(), "--quiet"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&o.stdout).contains("0 cells run, 16 already finished"));

    // The report of the finished sweep: tables beside the study's figures, CSVs, plots.
    let o = Command::new(bin())
        .args(["report", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let report = out.join("report");
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("16 of 16 cells finished"), "{md}");
    assert!(md.contains("| TD3 | params+buffer |"), "{md}");
    assert!(
        md.contains("| -7.0 |"),
        "study's TD3 rom asymptote beside ours: {md}"
    );
    for f in [
        "asymptote.csv",
        "convergence.csv",
        "time.csv",
        "memory.csv",
        "retention.csv",
        "runs.csv",
        "curves-normal.png",
        "curves-rom.png",
        "curves-damping_0.5.png",
        "convergence.png",
    ] {
        assert!(report.join(f).exists(), "{f} missing");
    }
    let runs = std::fs::read_to_string(report.join("runs.csv")).unwrap();
    assert_eq!(runs.lines().count(), 17);
    // The study's question leads the report: the verdict, the recovery table, the figures.
    assert!(md.starts_with("# Sweep `t`: report"), "{md}");
    let verdict_at = md.find("## The verdict").expect("verdict section");
    assert!(
        verdict_at < md.find("## The study's tables").unwrap(),
        "{md}"
    );
    assert!(
        md.contains("\"CFlowNets adapt faster\" on the four fault kinds"),
        "{md}"
    );
    for f in [
        "verdict.csv",
        "recovery.csv",
        "recovery_runs.csv",
        "buffer.csv",
        "recovery-rom.png",
        "forest.png",
    ] {
        assert!(report.join(f).exists(), "{f} missing");
    }
    let per_run = std::fs::read_to_string(report.join("recovery_runs.csv")).unwrap();
    // 12 Stage-3 runs, each with its step-0 evaluation (else they would be left out).
    assert_eq!(per_run.lines().count(), 13, "{per_run}");
    let buffer = std::fs::read_to_string(report.join("buffer.csv")).unwrap();
    assert!(buffer.contains("rom,TD3,"), "{buffer}");

    // The same sweep never interrupted ends with the same report: every number but the
    // wall-clock ones (CPU-minutes to T90, wall time and memory tables) is identical.
    let dir2 = tmp("resume-ref");
    let file2 = sweep_file(&dir2, 8000);
    let out2 = dir2.join("runs");
    let o = Command::new(bin())
        .args(["sweep", file2.to_str().unwrap(), "--quiet"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let o = Command::new(bin())
        .args(["report", out2.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let without = |csv: &str, col: &str| -> Vec<String> {
        let mut lines = csv.lines();
        let header: Vec<&str> = lines.next().unwrap().split(',').collect();
        let skip = header.iter().position(|h| *h == col);
        std::iter::once(header.join(","))
            .chain(lines.map(|l| {
                // Wall-clock columns are last in both tables; cut from there.
                match skip {
                    Some(k) => l.split(',').take(k).collect::<Vec<_>>().join(","),
                    None => l.to_string(),
                }
            }))
            .collect()
    };
    for (f, col) in [
        ("recovery_runs.csv", "cpu_min_t90"),
        ("verdict.csv", ""),
        ("buffer.csv", ""),
        ("asymptote.csv", ""),
    ] {
        let a = std::fs::read_to_string(report.join(f)).unwrap();
        let b = std::fs::read_to_string(out2.join("report").join(f)).unwrap();
        assert_eq!(
            without(&a, col),
            without(&b, col),
            "{f} differs after the resume"
        );
    }
    let a = std::fs::read_to_string(report.join("recovery.csv")).unwrap();
    let b = std::fs::read_to_string(out2.join("report").join("recovery.csv")).unwrap();
    // Quoted fields ("m [lo, hi]") hold commas: split by hand, then drop the CPU-minutes.
    let fields = |l: &str| -> Vec<String> {
        let mut out = Vec::new();
        let (mut field, mut quoted) = (String::new(), false);
        for ch in l.chars().chain(std::iter::once(',')) {
            match ch {
                '"' => quoted = !quoted,
                ',' if !quoted => out.push(std::mem::take(&mut field)),
                c => field.push(c),
            }
        }
        out
    };
    let cpu = fields(a.lines().next().unwrap())
        .iter()
        .position(|h| h == "CPU-min to T90")
        .expect("CPU-minutes column");
    let strip = |s: &str| -> Vec<String> {
        s.lines()
            .map(|l| {
                let mut f = fields(l);
                f.remove(cpu);
                f.join("|")
            })
            .collect()
    };
    assert_eq!(
        strip(&a),
        strip(&b),
        "recovery.csv differs after the resume"
    );

    // The severity pilot on the sweep's Stage-1 policies, then in the report.
    let o = Command::new(bin())
        .args([
            "pilot",
            out.to_str().unwrap(),
            "--grid",
            "rom=0.5,1",
            "--also",
            "rom-xml",
            "--episodes",
            "5",
            "--min-drop",
            "0.5",
        ])
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(stdout.contains("| rom-xml |"), "{stdout}");
    assert!(stdout.contains("faults = [\"rom@"), "{stdout}");
    let pilot_csv = std::fs::read_to_string(out.join("pilot/pilot.csv")).unwrap();
    // 4 policies × (2 grid points + 1 coded fault).
    assert_eq!(pilot_csv.lines().count(), 13, "{pilot_csv}");
    let o = Command::new(bin())
        .args(["report", out.to_str().unwrap()])
        .output()
        .unwrap();
    assert!(o.status.success());
    let md = std::fs::read_to_string(report.join("report.md")).unwrap();
    assert!(md.contains("## The severity pilot"), "{md}");
    assert!(report.join("drop-vs-severity.png").exists());
    std::fs::remove_dir_all(&dir).unwrap();
    std::fs::remove_dir_all(&dir2).unwrap();
}

#[test]
fn slurm_scripts_are_valid_and_run_the_local_commands() {
    let dir = tmp("slurm");
    let file = sweep_file(&dir, 1000);
    let out = dir.join("runs");
    let o = Command::new(bin())
        .args(["sweep", file.to_str().unwrap(), "--emit", "slurm"])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let slurm = out.join("slurm");
    for f in ["cells.sbatch", "report.sbatch", "submit.sh"] {
        let s = Command::new("bash")
            .arg("-n")
            .arg(slurm.join(f))
            .status()
            .unwrap();
        assert!(s.success(), "bash -n {f}");
    }
    let cells = plan_cells(&out);
    let n = cells.len();
    let script = std::fs::read_to_string(slurm.join("cells.sbatch")).unwrap();
    assert!(script.starts_with("#!/bin/bash\n"));
    assert!(script.contains(&format!("#SBATCH --array=0-{}\n", n - 1)));
    // Each array task execs exactly the cell's arguments (as the local runner passes them).
    let echo = dir.join("echo-args");
    std::fs::write(&echo, "#!/bin/bash\nprintf '%s\\n' \"$@\"\n").unwrap();
    Command::new("chmod").arg("+x").arg(&echo).status().unwrap();
    for (i, c) in cells.iter().enumerate() {
        let o = Command::new("bash")
            .arg(slurm.join("cells.sbatch"))
            .env("SLURM_ARRAY_TASK_ID", i.to_string())
            .env("FAULTFLOW", &echo)
            .output()
            .unwrap();
        assert!(o.status.success(), "task {i}");
        let got: Vec<String> = String::from_utf8_lossy(&o.stdout)
            .lines()
            .map(String::from)
            .collect();
        let want: Vec<String> = c["args"]
            .as_array()
            .unwrap()
            .iter()
            .map(|a| a.as_str().unwrap().to_string())
            .collect();
        assert_eq!(got, want, "task {i}");
    }
    let o = Command::new("bash")
        .arg(slurm.join("cells.sbatch"))
        .env("SLURM_ARRAY_TASK_ID", n.to_string())
        .env("FAULTFLOW", &echo)
        .output()
        .unwrap();
    assert!(!o.status.success(), "a task beyond the cells must fail");
    // The same commands as `--dry-run` lists (the local runner's).
    let o = Command::new(bin())
        .args(["sweep", file.to_str().unwrap(), "--dry-run"])
        .output()
        .unwrap();
    let listed = String::from_utf8_lossy(&o.stdout);
    assert_eq!(listed.lines().count(), n);
    for (i, line) in listed.lines().enumerate() {
        let cmd = line.strip_prefix("todo faultflow ").unwrap();
        assert!(
            script.contains(&format!("  {i}) exec \"$FAULTFLOW\" {cmd} ;;\n")),
            "{cmd}"
        );
    }
    // submit.sh: Stage 1 array, Stage 3 array after it, the report after both.
    let fake = dir.join("fakebin");
    std::fs::create_dir_all(&fake).unwrap();
    let log = dir.join("sbatch.log");
    std::fs::write(
        fake.join("sbatch"),
        format!(
            "#!/bin/bash\necho \"$*\" >> {}\necho $((RANDOM + 100))\n",
            log.display()
        ),
    )
    .unwrap();
    Command::new("chmod")
        .arg("+x")
        .arg(fake.join("sbatch"))
        .status()
        .unwrap();
    let path = format!(
        "{}:{}",
        fake.display(),
        std::env::var("PATH").unwrap_or_default()
    );
    let s = Command::new("bash")
        .arg(slurm.join("submit.sh"))
        .env("PATH", path)
        .stdout(Stdio::null())
        .status()
        .unwrap();
    assert!(s.success());
    let calls = std::fs::read_to_string(&log).unwrap();
    let calls: Vec<&str> = calls.lines().collect();
    let n1 = cells.iter().filter(|c| c["stage"] == 1).count();
    assert_eq!(calls.len(), 3, "{calls:?}");
    assert!(
        calls[0].contains(&format!("--array=0-{}", n1 - 1)),
        "{calls:?}"
    );
    assert!(
        calls[1].contains(&format!("--array={n1}-{}", n - 1)) && calls[1].contains("afterok:"),
        "{calls:?}"
    );
    assert!(
        calls[2].contains("afterany:") && calls[2].ends_with("report.sbatch"),
        "{calls:?}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn bad_sweep_files_get_one_line_errors() {
    let dir = tmp("bad");
    let p = dir.join("bad.toml");
    std::fs::write(&p, "name = \"x\"\nalgos = [\"td4\"]\n").unwrap();
    for args in [
        vec!["sweep", p.to_str().unwrap()],
        vec!["sweep", "/nonexistent/sweep.toml"],
        vec!["report", dir.to_str().unwrap()],
        vec!["pilot", dir.to_str().unwrap()],
    ] {
        let o = Command::new(bin()).args(&args).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}");
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(e.trim().lines().count(), 1, "{args:?}: {e}");
    }
    // `--stage 1` runs the healthy-arm cells only; Stage 3 cannot run on its own.
    let good = sweep_file(&dir, 500);
    let o = Command::new(bin())
        .args(["sweep", good.to_str().unwrap(), "--stage", "1", "--dry-run"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(out.lines().count(), 4, "{out}");
    assert!(out.lines().all(|l| l.contains("faultflow train ")), "{out}");
    let o = Command::new(bin())
        .args(["sweep", good.to_str().unwrap(), "--stage", "3"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("only --stage 1"));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn shipped_experiment_files_expand() {
    // (file, cells): Stage 1 per algorithm × seed, Stage 3 per fault × transfer.
    for (f, cells) in [
        ("quick.toml", 15 + 60 + 12),
        ("cfn-flow.toml", 3 + 12),
        // 5 × 3 Stage 1; 9 faults × 3 seeds × (4 × 2 transfers + PPO's 1).
        ("faults.toml", 15 + 9 * 3 * 9),
        // 5 × 10 Stage 1; 9 faults × 10 seeds × (4 × 3 + PPO's 2).
        ("faults-paper.toml", 50 + 9 * 10 * 14),
    ] {
        let path = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../experiments")
            .join(f);
        let o = Command::new(bin())
            .args(["sweep", path.to_str().unwrap(), "--dry-run", "--out"])
            .arg(std::env::temp_dir().join(format!("ff-shipped-{}", std::process::id())))
            .output()
            .unwrap();
        assert!(
            o.status.success(),
            "{f}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
        let n = String::from_utf8_lossy(&o.stdout).lines().count();
        assert_eq!(n, cells, "{f}");
    }
}
