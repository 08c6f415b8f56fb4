//! The run folder every trainer writes (CFlowNets and the RL baselines alike):
//!
//! - `config.json`: algorithm, env, seed, every hyperparameter and the faultflow version
//!   (written atomically once, checksummed; a resume must ask for the same config);
//! - `evals.csv`: `env_steps,wall_s,return_mean,return_std,distance_mean`, one row per
//!   evaluation, rewritten atomically from the rows held in memory;
//! - `checkpoint.bin`: everything needed to continue bit-identically (postcard encoding of
//!   [`Checkpoint`]: the trainer's state with its replay data, the eval rows and the
//!   wall-clock offset), written to a temp file and renamed, with a format tag and a CRC-32C
//!   ([`crate::run::integrity`]); `checkpoint.prev.bin` is the one before it, kept so that a
//!   damaged checkpoint is not the end of the run;
//! - `run.lock`: locked while a process trains in the folder (a second one is refused);
//! - `model.*`: the final export (see [`RunDir::write_model`]);
//! - `final_eval.json`: the evaluation on fresh episodes at the end of the run, when it has
//!   one (Stage 3 by default; [`FinalEval`]), apart from `evals.csv` so readers of the curve
//!   see only the fixed episodes;
//! - `done.json`: written last, when the run has reached its final env step ([`Done`]); a
//!   sweep treats a folder with it as finished.

use crate::run::atomic;
use anyhow::{Context, Result, bail};
use serde::{Deserialize, Serialize, de::DeserializeOwned};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Set to a process id, a faultflow process exits (status 137, as if killed) when that
/// process is no longer its parent: a sweep's cells die with the sweep ([`die_with_parent`]).
pub const DIE_WITH_PARENT: &str = "FAULTFLOW_DIE_WITH_PARENT";

/// Starts the watch of [`DIE_WITH_PARENT`] when it is set (every 100 ms; what it interrupts
/// resumes like any killed run, since every file is written atomically).
pub fn die_with_parent() {
    let Some(parent) = std::env::var(DIE_WITH_PARENT)
        .ok()
        .and_then(|v| v.parse::<u32>().ok())
    else {
        return;
    };
    std::thread::spawn(move || {
        loop {
            if std::os::unix::process::parent_id() != parent {
                std::process::exit(137);
            }
            std::thread::sleep(std::time::Duration::from_millis(100));
        }
    });
}

/// Config keys that may differ between a run and its resume (they do not change the numbers).
pub const RESUME_IGNORED: &[&str] = &["resume", "quiet", "out", "progress"];

/// The header of `checkpoint.bin` (format name and version): version 2 ends in a CRC-32C.
pub const CHECKPOINT_MAGIC: &[u8; 16] = b"faultflow-ckpt/2";

/// Version 1 (no checksum), still read so old run folders resume.
pub const CHECKPOINT_MAGIC_V1: &[u8; 16] = b"faultflow-ckpt/1";

/// The `evals.csv` header.
pub const EVALS_HEADER: &str = "env_steps,wall_s,return_mean,return_std,distance_mean";

/// One evaluation.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct EvalRow {
    /// Env steps of training before the evaluation.
    pub env_steps: u64,
    /// Wall-clock seconds of training so far (across resumes).
    pub wall_s: f64,
    /// Mean dense return over the evaluation episodes.
    pub return_mean: f64,
    /// Sample standard deviation of the returns.
    pub return_std: f64,
    /// Mean final fingertip distance (m).
    pub distance_mean: f64,
}

/// What `final_eval.json` holds: the greedy policy at the end of the run on `episodes` fresh
/// episodes, episodes `first_episode..first_episode + episodes` of the evaluation stream of
/// `seed` ([`crate::eval`]; the periodic evaluations see episodes `0..first_episode`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FinalEval {
    /// Env steps of training before the evaluation (the run's last).
    pub env_steps: u64,
    /// Seed of the evaluation stream.
    pub seed: u64,
    /// Index of the first episode in the stream.
    pub first_episode: usize,
    /// Episodes evaluated.
    pub episodes: usize,
    /// Mean dense return.
    pub return_mean: f64,
    /// Sample standard deviation of the returns.
    pub return_std: f64,
    /// 95 % confidence half-width of the mean return (none for a single episode).
    pub return_ci95: Option<f64>,
    /// Mean final fingertip distance (m).
    pub distance_mean: f64,
    /// Dense return per episode.
    pub returns: Vec<f64>,
    /// Final fingertip distance per episode (m).
    pub final_distances: Vec<f64>,
}

/// Reads a run folder's `final_eval.json` (`None`: the run has none, or not yet).
pub fn read_final_eval(dir: &Path) -> Result<Option<FinalEval>> {
    read_record(&dir.join("final_eval.json"), "a final evaluation")
}

/// A JSON record that a run writes when it gets there (`None`: not there).
fn read_record<T: DeserializeOwned>(p: &Path, what: &str) -> Result<Option<T>> {
    if !p.exists() {
        return Ok(None);
    }
    let text =
        std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
    serde_json::from_str(&text)
        .map(Some)
        .with_context(|| format!("{} is not {what}", p.display()))
}

/// What `checkpoint.bin` holds around a trainer's own state.
#[derive(Serialize, Deserialize)]
pub struct Checkpoint<T> {
    /// Wall-clock seconds of training when saved.
    pub wall_s: f64,
    /// Evaluations so far.
    pub rows: Vec<EvalRow>,
    /// The trainer's state.
    pub state: T,
}

/// What `done.json` holds: the run reached its last env step.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Done {
    /// Env steps trained.
    pub env_steps: u64,
    /// Wall-clock seconds of training (across resumes).
    pub wall_s: f64,
    /// Peak resident memory of the process that finished the run (MiB; Linux only).
    pub peak_rss_mb: Option<f64>,
    /// Worker threads the run was given (rayon's pool: `RAYON_NUM_THREADS`, which a sweep
    /// sets to cores ÷ jobs); `None` in records written before it was kept.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub threads: Option<usize>,
}

/// Creates `path` and takes an exclusive lock on it, held until the returned file is dropped
/// (the OS releases it when the process dies); `None` when another process holds it.
pub fn try_lock(path: &Path) -> Result<Option<std::fs::File>> {
    let f =
        std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    Ok(f.try_lock().is_ok().then_some(f))
}

/// Reads a run folder's `evals.csv` (empty when there is none yet).
pub fn read_evals(dir: &Path) -> Result<Vec<EvalRow>> {
    let p = dir.join("evals.csv");
    if !p.exists() {
        return Ok(Vec::new());
    }
    let text =
        std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
    let mut lines = text.lines();
    if lines.next().map(str::trim) != Some(EVALS_HEADER) {
        bail!("{}: header is not `{EVALS_HEADER}`", p.display());
    }
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').map(str::trim).collect();
            let bad = || anyhow::anyhow!("{}: line {} is not 5 numbers", p.display(), i + 2);
            if f.len() != 5 {
                return Err(bad());
            }
            let n = |k: usize| f[k].parse::<f64>().map_err(|_| bad());
            Ok(EvalRow {
                env_steps: f[0].parse().map_err(|_| bad())?,
                wall_s: n(1)?,
                return_mean: n(2)?,
                return_std: n(3)?,
                distance_mean: n(4)?,
            })
        })
        .collect()
}

/// Reads a run folder's `done.json` (`None`: the run has not finished).
pub fn read_done(dir: &Path) -> Result<Option<Done>> {
    read_record(&dir.join("done.json"), "a done record")
}

/// An open run folder.
pub struct RunDir {
    dir: PathBuf,
    // Held for the run's lifetime: a second process on the same folder is refused.
    _lock: std::fs::File,
    rows: Vec<EvalRow>,
    offset_s: f64,
    started: Instant,
    clock: TrainClock,
    stop_at: Option<f64>,
}

/// Where this process's time went: training, or evaluations (which a user waiting for a
/// policy does not count as learning time; `faultflow bench ttq` takes it off the clock).
#[derive(Clone, Debug, Default)]
pub struct TrainClock {
    /// Wall seconds spent in evaluations since the folder was opened.
    pub eval_wall_s: f64,
    /// Process CPU seconds (every thread) spent in evaluations since then.
    pub eval_cpu_s: f64,
    /// Process CPU seconds when the folder was opened (`None` without `/proc`).
    pub cpu_at_open: Option<f64>,
    /// Per evaluation recorded by this process: its env steps and the training wall and CPU
    /// seconds (evaluations excluded) since the folder was opened.
    pub at_evals: Vec<ClockAt>,
}

/// The training clock at one evaluation (see [`TrainClock`]).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ClockAt {
    /// Env steps of training before the evaluation.
    pub env_steps: u64,
    /// Training wall seconds (evaluations excluded).
    pub train_wall_s: f64,
    /// Training CPU seconds of the whole process (evaluations excluded), if known.
    pub train_cpu_s: Option<f64>,
}

fn strip_ignored(v: &serde_json::Value, extra: &[&str]) -> serde_json::Value {
    let mut v = v.clone();
    if let Some(o) = v.as_object_mut() {
        for k in RESUME_IGNORED.iter().chain(extra) {
            o.remove(*k);
        }
    }
    v
}

impl RunDir {
    /// Opens `dir` for a run of `config` (a JSON object). A fresh run needs a folder without
    /// a `config.json`; with `resume`, an existing `config.json` must equal `config` apart
    /// from [`RESUME_IGNORED`] keys (a missing one starts the run afresh).
    pub fn create(dir: &Path, config: &serde_json::Value, resume: bool) -> Result<RunDir> {
        Self::create_ignoring(dir, config, resume, &[])
    }

    /// [`create`](Self::create), also ignoring the config keys `extra` on resume (e.g.
    /// `steps` for a run whose numbers do not depend on its length, so it can be extended).
    pub fn create_ignoring(
        dir: &Path,
        config: &serde_json::Value,
        resume: bool,
        extra: &[&str],
    ) -> Result<RunDir> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        // A process that is exiting (a killed sweep's cell) may hold the lock a moment longer.
        let mut lock = try_lock(&dir.join("run.lock"))?;
        for _ in 0..20 {
            if lock.is_some() {
                break;
            }
            std::thread::sleep(std::time::Duration::from_millis(50));
            lock = try_lock(&dir.join("run.lock"))?;
        }
        let Some(lock) = lock else {
            bail!(
                "{} is in use by another faultflow process (it holds run.lock)",
                dir.display()
            );
        };
        let cfg_path = dir.join("config.json");
        if cfg_path.exists() {
            if !resume {
                bail!(
                    "{} already holds a run; pass --resume to continue it or choose another --out",
                    dir.display()
                );
            }
            let old = read_config(dir)?;
            if strip_ignored(&old, extra) != strip_ignored(config, extra) {
                let diff = diff_keys(&strip_ignored(&old, extra), &strip_ignored(config, extra));
                bail!(
                    "checkpoint is from another config ({} differs from the requested run in: {})",
                    cfg_path.display(),
                    diff.join(", ")
                );
            }
        } else {
            atomic::write(
                &cfg_path,
                crate::run::integrity::seal_json(config)?.as_bytes(),
            )?;
        }
        Ok(RunDir {
            dir: dir.to_path_buf(),
            _lock: lock,
            rows: Vec::new(),
            offset_s: 0.0,
            started: Instant::now(),
            clock: TrainClock {
                cpu_at_open: crate::usage::process_cpu_s(),
                ..TrainClock::default()
            },
            stop_at: None,
        })
    }

    /// Ends training early once an evaluation's mean return is at least `target`
    /// ([`stop_reached`](Self::stop_reached); `None`: run the whole budget).
    pub fn set_stop_at(&mut self, target: Option<f64>) {
        self.stop_at = target;
    }

    /// Whether the latest evaluation reached the [`set_stop_at`](Self::set_stop_at) target.
    pub fn stop_reached(&self) -> bool {
        match (self.stop_at, self.rows.last()) {
            (Some(t), Some(r)) => r.return_mean >= t,
            _ => false,
        }
    }

    /// This process's training clock (evaluations off it).
    pub fn clock(&self) -> &TrainClock {
        &self.clock
    }

    /// Takes `wall_s` wall and `cpu_s` CPU seconds of an evaluation off the training clock.
    pub fn charge_eval(&mut self, wall_s: f64, cpu_s: Option<f64>) {
        self.clock.eval_wall_s += wall_s;
        self.clock.eval_cpu_s += cpu_s.unwrap_or(0.0);
    }

    fn clock_now(&self, env_steps: u64) -> ClockAt {
        let cpu = crate::usage::process_cpu_s()
            .zip(self.clock.cpu_at_open)
            .map(|(now, open)| now - open - self.clock.eval_cpu_s);
        ClockAt {
            env_steps,
            train_wall_s: self.started.elapsed().as_secs_f64() - self.clock.eval_wall_s,
            train_cpu_s: cpu,
        }
    }

    /// The folder.
    pub fn path(&self) -> &Path {
        &self.dir
    }

    /// Evaluations so far.
    pub fn rows(&self) -> &[EvalRow] {
        &self.rows
    }

    /// Wall-clock seconds of training, including time before a resume.
    pub fn wall_s(&self) -> f64 {
        self.offset_s + self.started.elapsed().as_secs_f64()
    }

    /// Records an evaluation and rewrites `evals.csv`.
    pub fn push_eval(&mut self, row: EvalRow) -> Result<()> {
        let at = self.clock_now(row.env_steps);
        self.clock.at_evals.push(at);
        self.rows.push(row);
        self.write_evals()
    }

    fn write_evals(&self) -> Result<()> {
        let mut s = String::from(EVALS_HEADER);
        s.push('\n');
        for r in &self.rows {
            s.push_str(&format!(
                "{},{:.3},{},{},{}\n",
                r.env_steps, r.wall_s, r.return_mean, r.return_std, r.distance_mean
            ));
        }
        atomic::write(&self.dir.join("evals.csv"), s.as_bytes())
    }

    /// Saves `state` with the eval rows and the wall clock to `checkpoint.bin`.
    pub fn save_checkpoint<T: Serialize>(&self, state: &T) -> Result<()> {
        let ck = Checkpoint {
            wall_s: self.wall_s(),
            rows: self.rows.clone(),
            state,
        };
        let body = postcard::to_stdvec(&ck).context("cannot encode checkpoint")?;
        let bytes = crate::run::integrity::seal_bytes(CHECKPOINT_MAGIC, &body);
        let p = self.dir.join("checkpoint.bin");
        if p.exists() {
            // Keep the previous one (a hard link, so `checkpoint.bin` is never missing).
            let prev = self.dir.join("checkpoint.prev.bin");
            let tmp = self.dir.join(".checkpoint.prev.bin.link");
            let _ = std::fs::remove_file(&tmp);
            if std::fs::hard_link(&p, &tmp).is_ok() {
                std::fs::rename(&tmp, &prev)
                    .with_context(|| format!("cannot replace {}", prev.display()))?;
            }
        }
        atomic::write(&p, &bytes)
    }

    /// Loads `checkpoint.bin` if there is one, restoring the eval rows (and `evals.csv`) and
    /// the wall-clock offset.
    pub fn load_checkpoint<T: DeserializeOwned>(&mut self) -> Result<Option<T>> {
        let p = self.dir.join("checkpoint.bin");
        if !p.exists() {
            return Ok(None);
        }
        let ck: Checkpoint<T> = read_checkpoint(&p)?;
        self.rows = ck.rows;
        self.offset_s = ck.wall_s;
        self.started = Instant::now();
        self.clock = TrainClock {
            cpu_at_open: crate::usage::process_cpu_s(),
            ..TrainClock::default()
        };
        self.write_evals()?;
        Ok(Some(ck.state))
    }

    /// Marks the run finished at `env_steps` (writes `done.json`; call after the model).
    pub fn finish(&self, env_steps: u64) -> Result<Done> {
        let done = Done {
            env_steps,
            wall_s: self.wall_s(),
            peak_rss_mb: crate::usage::peak_rss_mb(),
            threads: Some(rayon::current_num_threads()),
        };
        atomic::write_json(&self.dir.join("done.json"), &serde_json::to_value(done)?)?;
        Ok(done)
    }

    /// Writes `final_eval.json`.
    pub fn write_final_eval(&self, e: &FinalEval) -> Result<()> {
        atomic::write_json(&self.dir.join("final_eval.json"), &serde_json::to_value(e)?)
    }

    /// Writes the final export `name` (e.g. `model.json`) atomically.
    pub fn write_model(&self, name: &str, bytes: &[u8]) -> Result<PathBuf> {
        let p = self.dir.join(name);
        atomic::write(&p, bytes)?;
        Ok(p)
    }
}

/// Reads a checkpoint file written by [`RunDir::save_checkpoint`] (e.g. a Stage-1 run's, to
/// adapt from it).
pub fn read_checkpoint<T: DeserializeOwned>(path: &Path) -> Result<Checkpoint<T>> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    decode_checkpoint(&path.display().to_string(), &bytes)
}

/// Checks and decodes a checkpoint's bytes (`what` names the file in errors; a damaged
/// checkpoint's message says how to go on, looking for `checkpoint.prev.bin` beside it).
pub fn decode_checkpoint<T: DeserializeOwned>(what: &str, bytes: &[u8]) -> Result<Checkpoint<T>> {
    let path = Path::new(what);
    let body = match crate::run::integrity::open_bytes(what, bytes, CHECKPOINT_MAGIC) {
        Ok(Some(body)) => body,
        Ok(None) => bytes
            .strip_prefix(CHECKPOINT_MAGIC_V1.as_slice())
            .with_context(|| format!("{what} is not a faultflow checkpoint"))?,
        Err(e) => {
            let prev = path.with_file_name("checkpoint.prev.bin");
            let how = if prev.exists() {
                format!(
                    "continue from the one before it ({} → checkpoint.bin) with --resume, or                      start afresh in another --out",
                    prev.display()
                )
            } else {
                "start afresh in another --out (or remove the run folder)".to_string()
            };
            bail!("{e}; {how}");
        }
    };
    postcard::from_bytes(body).with_context(|| {
        format!(
            "{} does not hold a checkpoint of this kind (another algorithm or version?)",
            path.display()
        )
    })
}

/// Reads a run folder's `config.json`.
pub fn read_config(dir: &Path) -> Result<serde_json::Value> {
    let p = dir.join("config.json");
    let text =
        std::fs::read_to_string(&p).with_context(|| format!("cannot read {}", p.display()))?;
    crate::run::integrity::open_json(&p.display().to_string(), &text)
}

fn diff_keys(a: &serde_json::Value, b: &serde_json::Value) -> Vec<String> {
    let empty = serde_json::Map::new();
    let (ao, bo) = (
        a.as_object().unwrap_or(&empty),
        b.as_object().unwrap_or(&empty),
    );
    let mut keys: Vec<String> = ao
        .keys()
        .chain(bo.keys())
        .filter(|k| ao.get(*k) != bo.get(*k))
        .cloned()
        .collect();
    keys.sort();
    keys.dedup();
    if keys.is_empty() {
        keys.push("(whole value)".into());
    }
    keys
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn tmp(name: &str) -> PathBuf {
        let d = std::env::temp_dir().join(format!("ff-run-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&d);
        d
    }

    #[test]
    fn fresh_resume_and_config_check() {
        let d = tmp("resume");
        let cfg = json!({"algo": "td3", "seed": 1, "lr": 3e-4, "quiet": false, "steps": 10});
        let mut run = RunDir::create(&d, &cfg, false).unwrap();
        run.push_eval(EvalRow {
            env_steps: 5000,
            wall_s: 1.5,
            return_mean: -10.0,
            return_std: 2.0,
            distance_mean: 0.1,
        })
        .unwrap();
        run.save_checkpoint(&(7u32, vec![1.0f32, 2.0])).unwrap();
        drop(run);
        // Same folder again without --resume: refused.
        let e = RunDir::create(&d, &cfg, false).err().unwrap().to_string();
        assert!(e.contains("--resume"), "{e}");
        // Another config: refused with the one-line message.
        let other = json!({"algo": "td3", "seed": 2, "lr": 3e-4, "quiet": false, "steps": 10});
        let e = RunDir::create(&d, &other, true).err().unwrap().to_string();
        assert!(e.starts_with("checkpoint is from another config"), "{e}");
        assert!(e.contains("seed") && !e.contains('\n'), "{e}");
        // Ignored keys may differ.
        let same = json!({"algo": "td3", "seed": 1, "lr": 3e-4, "quiet": true, "steps": 10, "resume": true});
        let mut again = RunDir::create(&d, &same, true).unwrap();
        let st: (u32, Vec<f32>) = again.load_checkpoint().unwrap().unwrap();
        assert_eq!(st, (7, vec![1.0, 2.0]));
        assert_eq!(again.rows().len(), 1);
        let saved: Checkpoint<(u32, Vec<f32>)> =
            read_checkpoint(&d.join("checkpoint.bin")).unwrap();
        assert!(again.wall_s() >= saved.wall_s);
        let csv = std::fs::read_to_string(d.join("evals.csv")).unwrap();
        assert_eq!(csv.lines().next().unwrap(), EVALS_HEADER);
        assert!(csv.lines().nth(1).unwrap().starts_with("5000,"));
        // A checkpoint of another type is refused, not misread.
        let bad: Result<Option<String>> = again.load_checkpoint();
        assert!(bad.is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn files_are_replaced_whole() {
        let d = tmp("atomic");
        let cfg = json!({"algo": "sac"});
        let mut run = RunDir::create(&d, &cfg, false).unwrap();
        assert!(run.load_checkpoint::<u8>().unwrap().is_none());
        for i in 0..3u64 {
            run.push_eval(EvalRow {
                env_steps: i,
                wall_s: 0.0,
                return_mean: 0.0,
                return_std: 0.0,
                distance_mean: 0.0,
            })
            .unwrap();
            run.save_checkpoint(&vec![i; 1000]).unwrap();
        }
        // No temp files left behind; the checkpoint before the last is kept.
        let mut names: Vec<String> = std::fs::read_dir(&d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(
            names,
            [
                "checkpoint.bin",
                "checkpoint.prev.bin",
                "config.json",
                "evals.csv",
                "run.lock"
            ]
        );
        let prev: Checkpoint<Vec<u64>> = read_checkpoint(&d.join("checkpoint.prev.bin")).unwrap();
        assert_eq!(prev.state, vec![1u64; 1000]);
        // A second writer on the same folder is refused while the first holds it.
        let e = RunDir::create(&d, &cfg, true).err().unwrap().to_string();
        assert!(e.contains("in use by another faultflow process"), "{e}");
        drop(run);
        let mut run = RunDir::create(&d, &cfg, true).unwrap();
        let ck: Checkpoint<Vec<u64>> = read_checkpoint(&d.join("checkpoint.bin")).unwrap();
        assert_eq!(ck.state, vec![2; 1000]);
        assert_eq!(ck.rows.len(), 3);
        std::fs::write(d.join("checkpoint.bin"), b"garbage").unwrap();
        assert!(run.load_checkpoint::<Vec<u64>>().is_err());
        std::fs::remove_dir_all(&d).unwrap();
    }

    #[test]
    fn evals_csv_is_read_strictly() {
        let d = std::env::temp_dir().join(format!("ff-run-evals-{}", std::process::id()));
        std::fs::create_dir_all(&d).unwrap();
        assert!(read_evals(&d).unwrap().is_empty());
        std::fs::write(
            d.join("evals.csv"),
            format!("{EVALS_HEADER}\n5000,1.5,-10,2,0.1\n10000,3,-8,1,0.05\n"),
        )
        .unwrap();
        let r = read_evals(&d).unwrap();
        assert_eq!(r.len(), 2);
        assert_eq!(r[1].env_steps, 10000);
        assert_eq!(r[1].return_mean, -8.0);
        std::fs::write(
            d.join("evals.csv"),
            format!("{EVALS_HEADER}\n5000,x,1,2,3\n"),
        )
        .unwrap();
        let e = read_evals(&d).unwrap_err().to_string();
        assert!(e.contains("line 2"), "{e}");
        std::fs::remove_dir_all(&d).unwrap();
    }
}
