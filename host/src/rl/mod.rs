//! The RL baselines of the study: TD3, DDPG, SAC and PPO on the Reacher arm, trained on the
//! dense reward, evaluated greedily like the CFlowNet runs, in the same run-folder layout
//! ([`crate::run`]).
//!
//! - [`mlp`]: two-hidden-layer networks over the core's `Dense`, batched through the kernels;
//! - [`buffer`]: transition replay; [`noise`]: checkpoint-proof random streams;
//! - [`gaussian`]: squashed and plain Gaussian policies with their gradients;
//! - [`td3`], [`ddpg`], [`sac`] with the loop in [`offpolicy`]; [`ppo`].

// Per-dimension math over small fixed arrays reads clearest with index loops.
#![allow(clippy::needless_range_loop)]

pub mod buffer;
pub mod ddpg;
pub mod gaussian;
pub mod mlp;
pub mod noise;
pub mod offpolicy;
pub mod ppo;
pub mod sac;
pub mod td3;
pub mod twin;

use crate::eval::{Policy, evaluate};
use crate::run::{EvalRow, RunDir, read_checkpoint, read_config};
use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::SplitMix64;
use faultflow_core::env::{EnvConfig, ReacherEnv};
use mlp::{Act, Mlp};
use noise::{Stream, stream};
use offpolicy::{OffPolicyAgent, OffState};
use ppo::{Ppo, PpoHyper, PpoState};
use sac::{Sac, SacHyper};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use td3::{Td3, Td3Hyper};

/// `--algo`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Algo {
    /// CFlowNets (the cfn module).
    Cfn,
    /// TD3 (Fujimoto et al. 2018).
    Td3,
    /// DDPG, "our DDPG" of Fujimoto et al. 2018.
    Ddpg,
    /// SAC (Haarnoja et al. 2018).
    Sac,
    /// PPO (Schulman et al. 2017), as Stable-Baselines3 runs it.
    Ppo,
}

impl Algo {
    /// The lowercase name.
    pub fn name(self) -> &'static str {
        match self {
            Algo::Cfn => "cfn",
            Algo::Td3 => "td3",
            Algo::Ddpg => "ddpg",
            Algo::Sac => "sac",
            Algo::Ppo => "ppo",
        }
    }
}

/// `--transfer` for `adapt`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize, Deserialize)]
pub enum Transfer {
    /// Fresh networks on the faulted env (the from-scratch reference).
    #[value(name = "none")]
    #[serde(rename = "none")]
    None,
    /// The Stage-1 networks (and PPO's observation statistics); fresh optimisers, empty buffer.
    #[value(name = "params")]
    #[serde(rename = "params")]
    Params,
    /// The networks and the Stage-1 replay buffer (off-policy only).
    #[value(name = "params+buffer")]
    #[serde(rename = "params+buffer")]
    ParamsBuffer,
}

/// TD3's defaults (Fujimoto et al.'s `TD3.py` and `main.py`).
pub fn td3_defaults() -> Td3Hyper {
    Td3Hyper {
        lr_actor: 3e-4,
        lr_critic: 3e-4,
        gamma: 0.99,
        tau: 0.005,
        batch: 256,
        expl_noise: 0.1,
        policy_noise: 0.2,
        noise_clip: 0.5,
        policy_delay: 2,
        twin: true,
    }
}

/// SAC's defaults (the study: α₀ = 0.1, lr 1e-4; Stable-Baselines3 otherwise).
pub fn sac_defaults() -> SacHyper {
    SacHyper {
        lr: 1e-4,
        gamma: 0.99,
        tau: 0.005,
        batch: 256,
        alpha_init: 0.1,
        target_entropy: -2.0,
    }
}

/// Hyperparameter flags; unset ones take the algorithm's default.
#[derive(Clone, Debug, Default, clap::Args)]
pub struct HyperArgs {
    /// Hidden layer sizes (TD3/SAC 256,256; DDPG 400,300; PPO 64,64). Built in: 256,256
    /// 400,300 64,64 32,32 16,16.
    #[arg(long, value_name = "H1,H2")]
    pub hidden: Option<String>,
    /// Learning rate of all networks (TD3/DDPG 3e-4, SAC 1e-4, PPO 3e-4 decaying linearly).
    #[arg(long)]
    pub lr: Option<f32>,
    /// Actor learning rate (TD3/DDPG; default --lr).
    #[arg(long)]
    pub lr_actor: Option<f32>,
    /// Critic learning rate (TD3/DDPG; default --lr).
    #[arg(long)]
    pub lr_critic: Option<f32>,
    /// Minibatch (off-policy 256, PPO 64).
    #[arg(long)]
    pub batch: Option<usize>,
    /// Discount (0.99).
    #[arg(long)]
    pub gamma: Option<f32>,
    /// Target Polyak factor (0.005).
    #[arg(long)]
    pub tau: Option<f32>,
    /// Exploration noise std (TD3/DDPG 0.1).
    #[arg(long)]
    pub expl_noise: Option<f32>,
    /// Target policy noise std (TD3 0.2).
    #[arg(long)]
    pub policy_noise: Option<f32>,
    /// Target policy noise clip (TD3 0.5).
    #[arg(long)]
    pub noise_clip: Option<f32>,
    /// Policy delay (TD3 2).
    #[arg(long)]
    pub policy_delay: Option<u32>,
    /// Uniform random actions for this many first env steps, updates from then on
    /// (TD3/DDPG 25000 as in Fujimoto et al.'s main.py; SAC 100 as in Stable-Baselines3;
    /// `adapt` with a transfer: 0).
    #[arg(long)]
    pub start_steps: Option<u64>,
    /// Replay capacity (1,000,000).
    #[arg(long)]
    pub buffer_size: Option<usize>,
    /// SAC initial temperature (0.1).
    #[arg(long)]
    pub alpha_init: Option<f32>,
    /// SAC target entropy (−2 = −|A|).
    #[arg(long, allow_hyphen_values = true)]
    pub target_entropy: Option<f32>,
    /// PPO rollout length (2048).
    #[arg(long)]
    pub n_steps: Option<usize>,
    /// PPO epochs per rollout (10).
    #[arg(long)]
    pub n_epochs: Option<usize>,
    /// PPO GAE λ (0.95).
    #[arg(long)]
    pub gae_lambda: Option<f32>,
    /// PPO clip range (0.2).
    #[arg(long)]
    pub clip_range: Option<f32>,
    /// PPO value clip range (off).
    #[arg(long)]
    pub clip_range_vf: Option<f32>,
    /// PPO entropy coefficient (0).
    #[arg(long)]
    pub ent_coef: Option<f32>,
    /// PPO value coefficient (0.5).
    #[arg(long)]
    pub vf_coef: Option<f32>,
    /// PPO gradient-norm clip (0.5).
    #[arg(long)]
    pub max_grad_norm: Option<f32>,
    /// PPO: keep the learning rate constant instead of decaying it linearly to 0.
    #[arg(long)]
    pub no_lr_decay: bool,
    /// PPO: no observation normalisation.
    #[arg(long)]
    pub no_obs_norm: bool,
}

/// Off-policy loop settings.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OffCommon {
    /// Hidden sizes.
    pub hidden: [usize; 2],
    /// Random-action steps before learning.
    pub start_steps: u64,
    /// Replay capacity.
    pub buffer_size: usize,
}

/// Resolved hyperparameters of a run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Hyper {
    /// TD3 or DDPG.
    Td3 {
        /// Loop settings.
        common: OffCommon,
        /// Learner.
        hp: Td3Hyper,
    },
    /// SAC.
    Sac {
        /// Loop settings.
        common: OffCommon,
        /// Learner.
        hp: SacHyper,
    },
    /// PPO.
    Ppo {
        /// Hidden sizes.
        hidden: [usize; 2],
        /// Learner.
        hp: PpoHyper,
    },
}

fn parse_hidden(s: &str) -> Result<[usize; 2]> {
    let v: Vec<usize> = s
        .split(',')
        .map(|x| x.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .map_err(|_| anyhow!("invalid --hidden {s:?}: expected H1,H2"))?;
    match v[..] {
        [a, b] => Ok([a, b]),
        _ => bail!("invalid --hidden {s:?}: expected H1,H2"),
    }
}

impl HyperArgs {
    /// The hyperparameters of `algo` with these flags applied.
    pub fn resolve(&self, algo: Algo) -> Result<Hyper> {
        let hidden = self.hidden.as_deref().map(parse_hidden).transpose()?;
        let off = |def_hidden: [usize; 2], def_start: u64| OffCommon {
            hidden: hidden.unwrap_or(def_hidden),
            start_steps: self.start_steps.unwrap_or(def_start),
            buffer_size: self.buffer_size.unwrap_or(1_000_000),
        };
        let positive = |v: Option<usize>, name: &str| -> Result<()> {
            if v == Some(0) {
                bail!("--{name} must be positive");
            }
            Ok(())
        };
        positive(self.batch, "batch")?;
        positive(self.buffer_size, "buffer-size")?;
        positive(self.n_steps, "n-steps")?;
        Ok(match algo {
            Algo::Cfn => bail!("cfn training lives in the cfn module"),
            Algo::Td3 | Algo::Ddpg => {
                let d = if algo == Algo::Td3 {
                    td3_defaults()
                } else {
                    ddpg::defaults_with(256)
                };
                let lr = self.lr;
                let hp = Td3Hyper {
                    lr_actor: self.lr_actor.or(lr).unwrap_or(d.lr_actor),
                    lr_critic: self.lr_critic.or(lr).unwrap_or(d.lr_critic),
                    gamma: self.gamma.unwrap_or(d.gamma),
                    tau: self.tau.unwrap_or(d.tau),
                    batch: self.batch.unwrap_or(d.batch),
                    expl_noise: self.expl_noise.unwrap_or(d.expl_noise),
                    policy_noise: self.policy_noise.unwrap_or(d.policy_noise),
                    noise_clip: self.noise_clip.unwrap_or(d.noise_clip),
                    policy_delay: self.policy_delay.unwrap_or(d.policy_delay).max(1),
                    twin: d.twin,
                };
                let h = if algo == Algo::Td3 {
                    [256, 256]
                } else {
                    [ddpg::HIDDEN.0, ddpg::HIDDEN.1]
                };
                Hyper::Td3 {
                    common: off(h, 25_000),
                    hp,
                }
            }
            Algo::Sac => {
                let d = sac_defaults();
                Hyper::Sac {
                    common: off([256, 256], 100),
                    hp: SacHyper {
                        lr: self.lr.unwrap_or(d.lr),
                        gamma: self.gamma.unwrap_or(d.gamma),
                        tau: self.tau.unwrap_or(d.tau),
                        batch: self.batch.unwrap_or(d.batch),
                        alpha_init: self.alpha_init.unwrap_or(d.alpha_init),
                        target_entropy: self.target_entropy.unwrap_or(d.target_entropy),
                    },
                }
            }
            Algo::Ppo => {
                let d = ppo::defaults();
                Hyper::Ppo {
                    hidden: hidden.unwrap_or([64, 64]),
                    hp: PpoHyper {
                        lr: self.lr.unwrap_or(d.lr),
                        lr_decay: !self.no_lr_decay,
                        n_steps: self.n_steps.unwrap_or(d.n_steps),
                        batch: self.batch.unwrap_or(d.batch),
                        n_epochs: self.n_epochs.unwrap_or(d.n_epochs),
                        gamma: self.gamma.unwrap_or(d.gamma),
                        gae_lambda: self.gae_lambda.unwrap_or(d.gae_lambda),
                        clip_range: self.clip_range.unwrap_or(d.clip_range),
                        clip_range_vf: self.clip_range_vf.or(d.clip_range_vf),
                        ent_coef: self.ent_coef.unwrap_or(d.ent_coef),
                        vf_coef: self.vf_coef.unwrap_or(d.vf_coef),
                        max_grad_norm: self.max_grad_norm.unwrap_or(d.max_grad_norm),
                        obs_norm: !self.no_obs_norm,
                        ..d
                    },
                }
            }
        })
    }
}

/// Everything `config.json` records about a baseline run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunSpec {
    /// Algorithm.
    pub algo: Algo,
    /// Env name.
    pub env: String,
    /// Reward convention (`v2` or `v5`).
    pub reward: crate::env::RewardArg,
    /// Seed.
    pub seed: u64,
    /// Env steps in all.
    pub steps: u64,
    /// Evaluate every this many env steps.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Seed of the evaluation episodes (the same for every evaluation).
    pub eval_seed: u64,
    /// Hyperparameters.
    pub hyper: Hyper,
    /// Stage-1 run adapted from (`adapt`), if any.
    pub from: Option<PathBuf>,
    /// Transfer from `from`.
    pub transfer: Option<Transfer>,
    /// faultflow version.
    pub faultflow_version: String,
}

impl RunSpec {
    /// The env configuration (dense reward).
    pub fn env_config(&self) -> Result<EnvConfig> {
        Ok(EnvConfig {
            faults: crate::env::parse_env(&self.env)?,
            convention: self.reward.into(),
            ..EnvConfig::default()
        })
    }

    fn loop_config(&self) -> Result<LoopConfig> {
        if self.eval_every == 0 {
            bail!("--eval-every must be positive");
        }
        if self.eval_episodes == 0 {
            bail!("--eval-episodes must be positive");
        }
        Ok(LoopConfig {
            env: self.env_config()?,
            seed: self.seed,
            steps: self.steps,
            eval_every: self.eval_every,
            eval_episodes: self.eval_episodes,
            eval_seed: self.eval_seed,
        })
    }
}

/// What the training loops need.
#[derive(Clone, Copy, Debug)]
pub struct LoopConfig {
    /// Training env.
    pub env: EnvConfig,
    /// Seed.
    pub seed: u64,
    /// Total env steps.
    pub steps: u64,
    /// Evaluation period.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Evaluation seed.
    pub eval_seed: u64,
}

/// A progress bar (steps/s, last evaluation) or nothing with `--quiet`.
pub struct Progress(Option<indicatif::ProgressBar>);

impl Progress {
    /// A bar over `total` env steps, hidden when `quiet`.
    pub fn new(total: u64, quiet: bool) -> Self {
        if quiet {
            return Self(None);
        }
        let bar = indicatif::ProgressBar::new(total);
        if let Ok(style) = indicatif::ProgressStyle::with_template(
            "{elapsed_precise} [{bar:30}] {pos}/{len} env steps, {per_sec} {msg}",
        ) {
            bar.set_style(style.progress_chars("=> "));
        }
        Self(Some(bar))
    }

    /// Sets the position and, when given, the last evaluation's return.
    pub fn set(&mut self, pos: u64, last_return: Option<f64>) {
        if let Some(b) = &self.0 {
            b.set_position(pos);
            if let Some(r) = last_return {
                b.set_message(format!("last eval return {r:.2}"));
            }
        }
    }

    /// Ends the bar.
    pub fn finish(&self) {
        if let Some(b) = &self.0 {
            b.finish();
        }
    }
}

/// One evaluation row: `eval_episodes` greedy episodes from the fixed evaluation seed.
pub fn evaluate_row(
    policy: &mut dyn Policy,
    cfg: &LoopConfig,
    env_steps: u64,
    wall_s: f64,
) -> Result<EvalRow> {
    let e = evaluate(policy, &cfg.env, cfg.eval_episodes, cfg.eval_seed)?;
    Ok(EvalRow {
        env_steps,
        wall_s,
        return_mean: e.ret.mean,
        return_std: e.ret.std,
        distance_mean: e.distance.mean,
    })
}

/// Brings a fresh env's fault clock to `env_steps` steps after onset (only the clock of a
/// progressive fault matters; the episode is reset by the caller afterwards).
pub fn fast_forward_env(env: &mut ReacherEnv<f64>, env_steps: u64) -> Result<()> {
    let settle = env.config().faults.settle_steps();
    if settle == 0 {
        return Ok(());
    }
    for _ in 0..env_steps.min(settle + 1) {
        if env.episode_step() >= env.config().episode_len {
            env.reset();
        }
        env.step([0.0, 0.0]).map_err(|e| anyhow!("env: {e}"))?;
    }
    Ok(())
}

/// The exported actor (`model.json`).
#[derive(Clone, Debug, Serialize, Deserialize)]
pub struct ActorExport<N> {
    /// `faultflow-actor/1`.
    pub format: String,
    /// Algorithm that trained it.
    pub algo: Algo,
    /// Hidden sizes.
    pub hidden: [usize; 2],
    /// Hidden activation.
    pub activation: Act,
    /// `tanh` (TD3/DDPG: tanh of the output), `tanh_mean` (SAC: tanh of the first two
    /// outputs, the mean), `clip_mean` (PPO: the mean clipped to [−1, 1]).
    pub head: String,
    /// Observation normalisation `clip((o − mean)/√(var + eps), ±clip)` (PPO).
    pub obs_norm: Option<ppo::ObsNormExport>,
    /// The network (core `Dense` layers).
    pub net: N,
}

/// The export format name.
pub const ACTOR_FORMAT: &str = "faultflow-actor/1";

/// An exported actor as a policy.
pub struct ExportedPolicy<const H1: usize, const H2: usize, const O: usize> {
    e: ActorExport<Mlp<10, H1, H2, O>>,
}

impl<const H1: usize, const H2: usize, const O: usize> Policy for ExportedPolicy<H1, H2, O> {
    fn act(&mut self, obs: &[f32; 10]) -> [f32; 2] {
        let o = match &self.e.obs_norm {
            Some(n) => n.apply(obs),
            None => *obs,
        };
        let y = self.e.net.forward_one(self.e.activation, &o);
        match self.e.head.as_str() {
            "clip_mean" => [y[0].clamp(-1.0, 1.0), y[1].clamp(-1.0, 1.0)],
            _ => [y[0].tanh(), y[1].tanh()],
        }
    }
}

macro_rules! with_hidden {
    ($h:expr, $f:ident ( $($args:expr),* )) => {
        match $h {
            [256, 256] => $f::<256, 256>($($args),*),
            [400, 300] => $f::<400, 300>($($args),*),
            [64, 64] => $f::<64, 64>($($args),*),
            [32, 32] => $f::<32, 32>($($args),*),
            [16, 16] => $f::<16, 16>($($args),*),
            [a, b] => bail!("hidden sizes {a},{b} are not built in (choose 256,256 400,300 64,64 32,32 or 16,16)"),
        }
    };
}

fn load_exported<const H1: usize, const H2: usize>(
    v: serde_json::Value,
    head: &str,
) -> Result<Box<dyn Policy>> {
    Ok(if head == "tanh_mean" {
        let e: ActorExport<Mlp<10, H1, H2, 4>> =
            serde_json::from_value(v).context("model file does not match its header")?;
        Box::new(ExportedPolicy { e })
    } else {
        let e: ActorExport<Mlp<10, H1, H2, 2>> =
            serde_json::from_value(v).context("model file does not match its header")?;
        Box::new(ExportedPolicy { e })
    })
}

/// Loads an exported actor (`model.json`) as a policy.
pub fn load_model(path: &Path) -> Result<Box<dyn Policy>> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let v: serde_json::Value =
        serde_json::from_str(&text).with_context(|| format!("{} is not JSON", path.display()))?;
    if v["format"].as_str() != Some(ACTOR_FORMAT) {
        bail!("{} is not a {ACTOR_FORMAT} model", path.display());
    }
    let hidden: [usize; 2] = serde_json::from_value(v["hidden"].clone())
        .with_context(|| format!("{}: bad \"hidden\"", path.display()))?;
    let head = v["head"].as_str().unwrap_or("tanh").to_string();
    with_hidden!(hidden, load_exported(v, &head))
}

/// Summary of a finished run.
#[derive(Clone, Debug, Serialize)]
pub struct RunSummary {
    /// Run folder.
    pub dir: PathBuf,
    /// Evaluations.
    pub evals: Vec<EvalRow>,
    /// Exported model.
    pub model: PathBuf,
}

impl RunSummary {
    /// Prints every evaluation and where the run and its model are (`faultflow train`/`adapt`).
    pub fn print(&self) {
        for r in &self.evals {
            println!(
                "{:>9} env steps  return {:>8.3} ± {:.3}  distance {:.4} m  ({:.0} s)",
                r.env_steps, r.return_mean, r.return_std, r.distance_mean, r.wall_s
            );
        }
        println!(
            "run {} done; model {}",
            self.dir.display(),
            self.model.display()
        );
    }
}

/// Where a run starts from: nothing (fresh), or a Stage-1 checkpoint and a transfer.
struct Start<'a> {
    from: Option<(&'a Path, Transfer)>,
}

#[allow(clippy::too_many_arguments)]
fn off_run<A: OffPolicyAgent + Exportable>(
    spec: &RunSpec,
    out: &Path,
    resume: bool,
    quiet: bool,
    start: Start,
    common: OffCommon,
    batch: usize,
    fresh: impl FnOnce(&mut SplitMix64) -> A,
) -> Result<RunSummary> {
    let lc = spec.loop_config()?;
    let mut run = RunDir::create(out, &serde_json::to_value(spec)?, resume)?;
    let mut st = match run.load_checkpoint::<OffState<A>>()? {
        Some(st) => st,
        None => {
            let mut rng = stream(spec.seed, Stream::Init, 0);
            let mut st = OffState {
                agent: fresh(&mut rng),
                buffer: buffer::Buffer::new(common.buffer_size),
                env_steps: 0,
                episodes: 0,
                updates: 0,
            };
            if let Some((src, transfer)) = start.from
                && transfer != Transfer::None
            {
                let ck = read_checkpoint::<OffState<A>>(&src.join("checkpoint.bin"))?;
                st.agent = ck.state.agent;
                st.agent.reset_optimisers();
                if transfer == Transfer::ParamsBuffer {
                    st.buffer = ck.state.buffer;
                }
            }
            st
        }
    };
    let mut progress = Progress::new(spec.steps, quiet);
    offpolicy::train(
        &mut run,
        &lc,
        common.start_steps,
        batch,
        &mut st,
        &mut progress,
    )?;
    progress.finish();
    let model = run.write_model(
        "model.json",
        serde_json::to_string(&st.agent.export(spec.algo))?.as_bytes(),
    )?;
    run.finish(st.env_steps)?;
    Ok(RunSummary {
        dir: out.to_path_buf(),
        evals: run.rows().to_vec(),
        model,
    })
}

/// An actor that can be exported.
pub trait Exportable {
    /// The export as JSON.
    fn export(&self, algo: Algo) -> serde_json::Value;
}

impl<const H1: usize, const H2: usize> Exportable for Td3<H1, H2> {
    fn export(&self, algo: Algo) -> serde_json::Value {
        serde_json::to_value(ActorExport {
            format: ACTOR_FORMAT.into(),
            algo,
            hidden: [H1, H2],
            activation: Act::Relu,
            head: "tanh".into(),
            obs_norm: None,
            net: &self.actor,
        })
        .unwrap_or_default()
    }
}

impl<const H1: usize, const H2: usize> Exportable for Sac<H1, H2> {
    fn export(&self, algo: Algo) -> serde_json::Value {
        serde_json::to_value(ActorExport {
            format: ACTOR_FORMAT.into(),
            algo,
            hidden: [H1, H2],
            activation: Act::Relu,
            head: "tanh_mean".into(),
            obs_norm: None,
            net: &self.actor,
        })
        .unwrap_or_default()
    }
}

fn td3_run<const H1: usize, const H2: usize>(
    spec: &RunSpec,
    out: &Path,
    resume: bool,
    quiet: bool,
    start: Start,
) -> Result<RunSummary> {
    let Hyper::Td3 { common, hp } = spec.hyper else {
        bail!("internal: not a TD3 config");
    };
    off_run(spec, out, resume, quiet, start, common, hp.batch, |r| {
        Td3::<H1, H2>::new(hp, r)
    })
}

fn sac_run<const H1: usize, const H2: usize>(
    spec: &RunSpec,
    out: &Path,
    resume: bool,
    quiet: bool,
    start: Start,
) -> Result<RunSummary> {
    let Hyper::Sac { common, hp } = spec.hyper else {
        bail!("internal: not a SAC config");
    };
    off_run(spec, out, resume, quiet, start, common, hp.batch, |r| {
        Sac::<H1, H2>::new(hp, r)
    })
}

fn ppo_run<const H1: usize, const H2: usize>(
    spec: &RunSpec,
    out: &Path,
    resume: bool,
    quiet: bool,
    start: Start,
) -> Result<RunSummary> {
    let Hyper::Ppo { hp, .. } = spec.hyper else {
        bail!("internal: not a PPO config");
    };
    let lc = spec.loop_config()?;
    let mut run = RunDir::create(out, &serde_json::to_value(spec)?, resume)?;
    let mut st = match run.load_checkpoint::<PpoState<H1, H2>>()? {
        Some(st) => st,
        None => {
            let mut rng = stream(spec.seed, Stream::Init, 0);
            let mut st = PpoState::new(Ppo::<H1, H2>::new(hp, &mut rng));
            if let Some((src, transfer)) = start.from {
                match transfer {
                    Transfer::None => {}
                    Transfer::Params => {
                        let ck = read_checkpoint::<PpoState<H1, H2>>(&src.join("checkpoint.bin"))?;
                        st.agent.take_params(ck.state.agent);
                    }
                    Transfer::ParamsBuffer => {
                        bail!(
                            "--transfer params+buffer is for the off-policy algorithms; PPO keeps no buffer"
                        )
                    }
                }
            }
            st
        }
    };
    let mut progress = Progress::new(spec.steps, quiet);
    ppo::train(&mut run, &lc, &mut st, &mut progress)?;
    progress.finish();
    let model = run.write_model(
        "model.json",
        serde_json::to_string(&st.agent.export())?.as_bytes(),
    )?;
    run.finish(st.env_steps)?;
    Ok(RunSummary {
        dir: out.to_path_buf(),
        evals: run.rows().to_vec(),
        model,
    })
}

fn dispatch(
    spec: &RunSpec,
    out: &Path,
    resume: bool,
    quiet: bool,
    start: Start,
) -> Result<RunSummary> {
    match spec.hyper {
        Hyper::Td3 { common, .. } => {
            with_hidden!(common.hidden, td3_run(spec, out, resume, quiet, start))
        }
        Hyper::Sac { common, .. } => {
            with_hidden!(common.hidden, sac_run(spec, out, resume, quiet, start))
        }
        Hyper::Ppo { hidden, .. } => with_hidden!(hidden, ppo_run(spec, out, resume, quiet, start)),
    }
}

/// `faultflow train --algo td3|ddpg|sac|ppo`.
pub fn train(spec: &RunSpec, out: &Path, resume: bool, quiet: bool) -> Result<RunSummary> {
    dispatch(spec, out, resume, quiet, Start { from: None })
}

/// `faultflow adapt --from RUN`: the Stage-1 run's algorithm and hyperparameters on a new
/// env, starting from its final state as `transfer` says. `start_steps` overrides the random
/// warm-up (default: none when transferring, the algorithm's otherwise).
#[allow(clippy::too_many_arguments)]
pub fn adapt(
    from: &Path,
    env: &str,
    seed: u64,
    steps: u64,
    transfer: Transfer,
    start_steps: Option<u64>,
    out: &Path,
    resume: bool,
    quiet: bool,
) -> Result<RunSummary> {
    let src: RunSpec = serde_json::from_value(read_config(from)?).with_context(|| {
        format!(
            "{} is not a td3/ddpg/sac/ppo run (cfn runs adapt in the cfn module)",
            from.display()
        )
    })?;
    if !from.join("checkpoint.bin").exists() {
        bail!("{} has no checkpoint.bin to adapt from", from.display());
    }
    let mut hyper = src.hyper;
    let warm = |c: &mut OffCommon| {
        c.start_steps = start_steps.unwrap_or(if transfer == Transfer::None {
            c.start_steps
        } else {
            0
        })
    };
    match &mut hyper {
        Hyper::Td3 { common, .. } | Hyper::Sac { common, .. } => warm(common),
        Hyper::Ppo { .. } => {}
    }
    let spec = RunSpec {
        env: env.to_string(),
        seed,
        steps,
        hyper,
        from: Some(from.to_path_buf()),
        transfer: Some(transfer),
        ..src
    };
    dispatch(
        &spec,
        out,
        resume,
        quiet,
        Start {
            from: Some((from, transfer)),
        },
    )
}

/// `faultflow export`: writes `out` (an actor `model.json`) from a run's latest checkpoint.
pub fn export(run_dir: &Path, out: &Path) -> Result<()> {
    let spec: RunSpec = serde_json::from_value(read_config(run_dir)?)
        .with_context(|| format!("{} is not a td3/ddpg/sac/ppo run", run_dir.display()))?;
    let ck = run_dir.join("checkpoint.bin");
    fn off<A: OffPolicyAgent + Exportable>(ck: &Path, algo: Algo) -> Result<serde_json::Value> {
        Ok(read_checkpoint::<OffState<A>>(ck)?.state.agent.export(algo))
    }
    fn td3e<const H1: usize, const H2: usize>(ck: &Path, a: Algo) -> Result<serde_json::Value> {
        off::<Td3<H1, H2>>(ck, a)
    }
    fn sace<const H1: usize, const H2: usize>(ck: &Path, a: Algo) -> Result<serde_json::Value> {
        off::<Sac<H1, H2>>(ck, a)
    }
    fn ppoe<const H1: usize, const H2: usize>(ck: &Path) -> Result<serde_json::Value> {
        Ok(read_checkpoint::<PpoState<H1, H2>>(ck)?
            .state
            .agent
            .export())
    }
    let v = match spec.hyper {
        Hyper::Td3 { common, .. } => with_hidden!(common.hidden, td3e(&ck, spec.algo))?,
        Hyper::Sac { common, .. } => with_hidden!(common.hidden, sace(&ck, spec.algo))?,
        Hyper::Ppo { hidden, .. } => with_hidden!(hidden, ppoe(&ck))?,
    };
    crate::atomic::write(out, serde_json::to_string(&v)?.as_bytes())
}
