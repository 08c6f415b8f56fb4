//! `faultflow._native`: the Reacher arm of `faultflow-core` and the policy loaders of
//! `faultflow eval`, for Python. The gymnasium classes around it live in `faultflow/`.
//!
//! Every argument that can be wrong comes back as a `ValueError` with our one-line message;
//! arrays arrive as float64 (the Python side converts) and their shapes are checked here.

use faultflow_core::FlowNet;
use faultflow_core::env::{EnvConfig, ReacherEnv, RewardConvention, RewardKind, StepOutcome};
use faultflow_core::fault::{FaultKind, Preset};
use faultflow_core::reacher::PlantState;
use faultflow_core::{ACT, OBS, ReacherParams};
use faultflow_host::cfn::policy::{FlowPolicy, Readout, decode_flow};
use faultflow_host::eval::Policy as HostPolicy;
use faultflow_host::with_width;
use numpy::ndarray::{Array1, Array2};
use numpy::{IntoPyArray, PyArray1, PyArray2, PyReadonlyArrayDyn};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use std::fmt::Display;
use std::path::Path;

fn bad(e: impl Display) -> PyErr {
    PyValueError::new_err(e.to_string())
}

/// anyhow errors with their context, on one line.
fn bad_chain(e: anyhow::Error) -> PyErr {
    PyValueError::new_err(format!("{e:#}"))
}

fn convention(reward: &str) -> PyResult<RewardConvention> {
    match reward {
        "v2" => Ok(RewardConvention::V2Prestep),
        "v5" => Ok(RewardConvention::V5),
        r => Err(bad(format!(
            "reward must be \"v2\" (distance before the step) or \"v5\" (after), not {r:?}"
        ))),
    }
}

fn make_env(fault: &str, reward: &str, seed: u64) -> PyResult<ReacherEnv<f64>> {
    let cfg = EnvConfig {
        faults: faultflow_host::env_name::parse_env(fault).map_err(bad_chain)?,
        convention: convention(reward)?,
        kind: RewardKind::Dense,
        ..EnvConfig::default()
    };
    ReacherEnv::new(cfg, seed).map_err(|e| bad(format!("env {fault:?}: {e}")))
}

/// `shape` of an array as Python writes it.
fn shape_text(s: &[usize]) -> String {
    match s {
        [n] => format!("({n},)"),
        _ => format!(
            "({})",
            s.iter()
                .map(usize::to_string)
                .collect::<Vec<_>>()
                .join(", ")
        ),
    }
}

/// The values of a float64 array of exactly `shape`, finite.
fn values(a: &PyReadonlyArrayDyn<'_, f64>, what: &str, shape: &[usize]) -> PyResult<Vec<f64>> {
    let view = a.as_array();
    if view.shape() != shape {
        return Err(bad(format!(
            "{what} must have shape {}, got {}",
            shape_text(shape),
            shape_text(view.shape())
        )));
    }
    let v: Vec<f64> = view.iter().copied().collect();
    if v.iter().any(|x| !x.is_finite()) {
        return Err(bad(format!("{what} holds NaN or infinite values")));
    }
    Ok(v)
}

fn action_of(v: &[f64]) -> [f64; ACT] {
    [v[0], v[1]]
}

/// The preset fault names `faultflow env --list` shows, healthy arm first.
#[pyfunction]
fn preset_faults() -> Vec<&'static str> {
    let mut v = vec!["normal"];
    v.extend(FaultKind::ALL.iter().map(|k| k.name()));
    v.extend(Preset::ALL.iter().map(|p| p.name()));
    v
}

/// The canonical text of a fault name (ValueError if it is not one).
#[pyfunction]
fn check_fault(fault: &str) -> PyResult<String> {
    let spec = faultflow_host::env_name::parse_env(fault).map_err(bad_chain)?;
    Ok(spec.to_string())
}

/// One arm: episodes of the core env, with the step count and reset semantics of
/// `faultflow eval` (the first reset after construction is the episode `new` drew).
#[pyclass(module = "faultflow._native")]
struct Arm {
    env: ReacherEnv<f64>,
    fault: String,
    fresh: bool,
}

/// One step as Python gets it: (obs, reward, reward_dist, reward_ctrl, done).
type Step<'py> = (Bound<'py, PyArray1<f64>>, f64, f64, f64, bool);

fn outcome<'py>(py: Python<'py>, o: &StepOutcome<f64>) -> Step<'py> {
    (
        o.obs.to_vec().into_pyarray(py),
        o.reward,
        o.reward_dist,
        o.reward_ctrl,
        o.done,
    )
}

fn params_json(p: &ReacherParams) -> String {
    faultflow_host::arm::to_json(p).to_string()
}

#[pymethods]
impl Arm {
    #[new]
    #[pyo3(signature = (fault="normal", reward="v2", seed=0))]
    fn new(fault: &str, reward: &str, seed: u64) -> PyResult<Self> {
        Ok(Self {
            env: make_env(fault, reward, seed)?,
            fault: fault.to_string(),
            fresh: true,
        })
    }

    /// A new episode: from `seed`'s stream if given, else the next of the current stream.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyArray1<f64>> {
        let obs = match seed {
            Some(s) => self.env.reset_with_seed(s),
            None if self.fresh => self.env.plant().observation(),
            None => self.env.reset(),
        };
        self.fresh = false;
        obs.to_vec().into_pyarray(py)
    }

    /// One env step: (obs, reward, reward_dist, reward_ctrl, done).
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        action: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<Step<'py>> {
        let a = values(&action, "action", &[ACT])?;
        self.fresh = false;
        let o = self.env.step(action_of(&a)).map_err(bad)?;
        Ok(outcome(py, &o))
    }

    /// Replaces the faults from now on; the episode and the state continue.
    fn set_fault(&mut self, fault: &str) -> PyResult<()> {
        let spec = faultflow_host::env_name::parse_env(fault).map_err(bad_chain)?;
        self.env
            .inject(spec)
            .map_err(|e| bad(format!("env {fault:?}: {e}")))?;
        self.fault = fault.to_string();
        Ok(())
    }

    /// The fault name in effect.
    #[getter]
    fn fault(&self) -> &str {
        &self.fault
    }

    /// Steps taken in the current episode.
    #[getter]
    fn episode_step(&self) -> u32 {
        self.env.episode_step()
    }

    /// (qpos, qvel) as MuJoCo orders them: joint0, joint1, target x, target y.
    fn state<'py>(
        &self,
        py: Python<'py>,
    ) -> (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>) {
        let s = self.env.plant().state();
        (
            s.qpos.to_vec().into_pyarray(py),
            s.qvel.to_vec().into_pyarray(py),
        )
    }

    /// Starts an episode from a given state (as MuJoCo's `set_state`); returns the observation.
    fn set_state<'py>(
        &mut self,
        py: Python<'py>,
        qpos: PyReadonlyArrayDyn<'py, f64>,
        qvel: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f64>>> {
        let p = values(&qpos, "qpos", &[4])?;
        let v = values(&qvel, "qvel", &[4])?;
        let state = PlantState {
            qpos: [p[0], p[1], p[2], p[3]],
            qvel: [v[0], v[1], v[2], v[3]],
        };
        let obs = self.env.reset_to(state).map_err(bad)?;
        self.fresh = false;
        Ok(obs.to_vec().into_pyarray(py))
    }

    /// The arm's parameters now (ramps included), as JSON (`faultflow env NAME --json`'s).
    fn params_json(&self) -> String {
        params_json(&self.env.plant().model().params)
    }

    /// Fingertip-target distance now.
    fn distance(&self) -> f64 {
        self.env.plant().distance()
    }
}

/// N arms stepped in one call, with gymnasium's next-step autoreset: a sub-env that ended
/// on the last call is reset by this one (its action ignored, reward 0).
#[pyclass(module = "faultflow._native")]
struct Arms {
    envs: Vec<ReacherEnv<f64>>,
    autoreset: Vec<bool>,
    fresh: bool,
}

type Batch<'py> = (
    Bound<'py, PyArray2<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
);

impl Arms {
    fn observations<'py>(&self, py: Python<'py>) -> Bound<'py, PyArray2<f64>> {
        let mut o = Array2::<f64>::zeros((self.envs.len(), OBS));
        for (i, e) in self.envs.iter().enumerate() {
            for (j, x) in e.plant().observation().into_iter().enumerate() {
                o[[i, j]] = x;
            }
        }
        o.into_pyarray(py)
    }
}

#[pymethods]
impl Arms {
    /// `num_envs` arms; arm `i` uses the stream of `seed + i` (as gymnasium's SyncVectorEnv
    /// seeds its sub-envs).
    #[new]
    #[pyo3(signature = (num_envs, fault="normal", reward="v2", seed=0))]
    fn new(num_envs: usize, fault: &str, reward: &str, seed: u64) -> PyResult<Self> {
        if num_envs == 0 {
            return Err(bad("num_envs must be positive"));
        }
        let envs = (0..num_envs)
            .map(|i| make_env(fault, reward, seed.wrapping_add(i as u64)))
            .collect::<PyResult<Vec<_>>>()?;
        Ok(Self {
            autoreset: vec![false; num_envs],
            envs,
            fresh: true,
        })
    }

    #[getter]
    fn num_envs(&self) -> usize {
        self.envs.len()
    }

    /// Resets every arm (from `seed + i` if `seed` is given); returns the (N, 10) observations.
    #[pyo3(signature = (seed=None))]
    fn reset<'py>(&mut self, py: Python<'py>, seed: Option<u64>) -> Bound<'py, PyArray2<f64>> {
        for (i, e) in self.envs.iter_mut().enumerate() {
            match seed {
                Some(s) => {
                    e.reset_with_seed(s.wrapping_add(i as u64));
                }
                None if self.fresh => {}
                None => {
                    e.reset();
                }
            }
        }
        self.fresh = false;
        self.autoreset.fill(false);
        self.observations(py)
    }

    /// One step of every arm: (obs, reward, reward_dist, reward_ctrl, truncated, stepped);
    /// `stepped[i]` is false where arm `i` was reset instead. Should an arm diverge, the
    /// error names it and the arms before it have stepped: reset before going on.
    fn step<'py>(
        &mut self,
        py: Python<'py>,
        actions: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<Batch<'py>> {
        let n = self.envs.len();
        let a = values(&actions, "actions", &[n, ACT])?;
        self.fresh = false;
        let (mut r, mut rd, mut rc) = (Array1::zeros(n), Array1::zeros(n), Array1::zeros(n));
        let mut done = Array1::from_elem(n, false);
        let mut stepped = Array1::from_elem(n, false);
        // `values` refused non-finite actions above, before any arm moved.
        for (i, e) in self.envs.iter_mut().enumerate() {
            if self.autoreset[i] {
                e.reset();
                continue;
            }
            let o = e
                .step(action_of(&a[i * ACT..(i + 1) * ACT]))
                .map_err(|err| bad(format!("arm {i}: {err}")))?;
            r[i] = o.reward;
            rd[i] = o.reward_dist;
            rc[i] = o.reward_ctrl;
            done[i] = o.done;
            stepped[i] = true;
        }
        for i in 0..n {
            self.autoreset[i] = done[i];
        }
        Ok((
            self.observations(py),
            r.into_pyarray(py),
            rd.into_pyarray(py),
            rc.into_pyarray(py),
            done.into_pyarray(py),
            stepped.into_pyarray(py),
        ))
    }

    /// Replaces the faults of every arm from now on.
    fn set_fault(&mut self, fault: &str) -> PyResult<()> {
        let spec = faultflow_host::env_name::parse_env(fault).map_err(bad_chain)?;
        // All or none: a spec one arm refuses, every arm refuses (they share the base arm).
        for e in &mut self.envs {
            e.inject(spec)
                .map_err(|err| bad(format!("env {fault:?}: {err}")))?;
        }
        Ok(())
    }
}

/// One of our exported policies: `faultflow eval`'s read-out of it, step for step.
#[pyclass(module = "faultflow._native", unsendable)]
struct Policy {
    inner: Box<dyn HostPolicy>,
    kind: &'static str,
}

fn flow_policy<const H: usize>(
    bytes: &[u8],
    seed: u64,
    readout: Readout,
    candidates: Option<u32>,
) -> anyhow::Result<Box<dyn HostPolicy>> {
    // Unconditioned blobs only: a conditioned one (format 4) is refused by its context.
    let d = decode_flow::<OBS, H>(bytes)?;
    let m = candidates.unwrap_or(d.sampler.eval_candidates);
    // FlowPolicy borrows its network; a loaded policy keeps it for the life of the process
    // (a few hundred KB at most, and scripts load a handful).
    let net: &'static FlowNet<f32, OBS, ACT, H> = Box::leak(d.flow);
    // `seed ^ 0x5eed` is the candidate stream `faultflow eval --seed` gives the policy
    // (host/src/cfn/policy.rs, eval_h), so the same seed reads the same actions.
    let mut p = FlowPolicy::new(net, m, seed ^ 0x5eed).flow_form(&d.form);
    p.readout = readout;
    Ok(Box::new(p))
}

/// [`flow_policy`] at the run-time width `h`: one of the CFlowNet widths built into
/// `faultflow` (its one list, `faultflow_host::width::CFN`).
fn flow_policy_of_width(
    h: usize,
    bytes: &[u8],
    seed: u64,
    readout: Readout,
    m: Option<u32>,
) -> anyhow::Result<Box<dyn HostPolicy>> {
    with_width!(CFN, h, flow_policy(bytes, seed, readout, m))
}

/// The shipped device blob, built into the module so that scripts find it from any folder
/// (the file in the repository is the one the firmware embeds).
const SHIPPED: &[u8] = include_bytes!("../../firmware-sim/blobs/reacher-h56-log.ffpb");
/// Its file name, for messages and `faultflow.SHIPPED_BLOB`.
const SHIPPED_NAME: &str = "reacher-h56-log.ffpb";

fn load(path: &Path, seed: u64, readout: Readout, m: Option<u32>) -> anyhow::Result<Policy> {
    use anyhow::Context;
    let bytes =
        std::fs::read(path).with_context(|| format!("cannot read model {}", path.display()))?;
    load_bytes(path, &bytes, seed, readout, m)
}

/// A model's bytes, named by `path` in messages: a CFlowNet blob by its magic, else an actor.
fn load_bytes(
    path: &Path,
    bytes: &[u8],
    seed: u64,
    readout: Readout,
    m: Option<u32>,
) -> anyhow::Result<Policy> {
    use anyhow::Context;
    if !bytes.starts_with(&faultflow_core::bundle::MAGIC) {
        let inner = faultflow_host::rl::model_from_bytes(path, bytes)?;
        return Ok(Policy {
            inner,
            kind: "actor",
        });
    }
    let (header, _) = faultflow_core::PolicyBundle::<OBS, ACT, 32, 32>::peek_header(bytes)
        .map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let h = header.dims.hidden as usize;
    let inner = flow_policy_of_width(h, bytes, seed, readout, m)
        .with_context(|| format!("cannot load {}", path.display()))?;
    Ok(Policy {
        inner,
        kind: "cflownet",
    })
}

/// A policy's read-out options, checked (one place for a file's and the shipped blob's).
fn read_options(readout: &str, candidates: Option<u32>) -> PyResult<Readout> {
    let readout = match readout {
        "argmax" => Readout::Argmax,
        "mean" => Readout::Mean,
        "sample" => Readout::Sample,
        r => {
            return Err(bad(format!(
                "readout must be argmax, mean or sample, not {r:?}"
            )));
        }
    };
    if candidates == Some(0) {
        return Err(bad("candidates must be positive"));
    }
    Ok(readout)
}

#[pymethods]
impl Policy {
    /// Loads a CFlowNet blob (`*.ffpb`) or an exported actor (`model.json`); `seed` is
    /// `faultflow eval --seed` (CFlowNets draw their candidates from it).
    #[new]
    #[pyo3(signature = (path, seed=faultflow_host::eval::EVAL_SEED, readout="argmax", candidates=None))]
    fn new(path: &str, seed: u64, readout: &str, candidates: Option<u32>) -> PyResult<Self> {
        let readout = read_options(readout, candidates)?;
        load(Path::new(path), seed, readout, candidates).map_err(bad_chain)
    }

    /// The shipped device blob (built into the module), read out as [`Policy::new`] reads a
    /// file.
    #[staticmethod]
    #[pyo3(signature = (seed=faultflow_host::eval::EVAL_SEED, readout="argmax", candidates=None))]
    fn shipped(seed: u64, readout: &str, candidates: Option<u32>) -> PyResult<Self> {
        let readout = read_options(readout, candidates)?;
        load_bytes(Path::new(SHIPPED_NAME), SHIPPED, seed, readout, candidates).map_err(bad_chain)
    }

    /// "cflownet" or "actor".
    #[getter]
    fn kind(&self) -> &str {
        self.kind
    }

    /// The action for one observation, as `faultflow eval` computes it (the observation is
    /// read as float32, as there).
    fn act<'py>(
        &mut self,
        py: Python<'py>,
        obs: PyReadonlyArrayDyn<'py, f64>,
    ) -> PyResult<Bound<'py, PyArray1<f32>>> {
        let o = values(&obs, "observation", &[OBS])?;
        let o32: [f32; OBS] = std::array::from_fn(|i| o[i] as f32);
        Ok(self.inner.act(&o32).to_vec().into_pyarray(py))
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<Arm>()?;
    m.add_class::<Arms>()?;
    m.add_class::<Policy>()?;
    m.add_function(wrap_pyfunction!(preset_faults, m)?)?;
    m.add_function(wrap_pyfunction!(check_fault, m)?)?;
    m.add("EVAL_SEED", faultflow_host::eval::EVAL_SEED)?;
    m.add("EPISODE_LEN", faultflow_core::env::EPISODE_LEN)?;
    m.add("SHIPPED_BLOB", SHIPPED_NAME)?;
    Ok(())
}
