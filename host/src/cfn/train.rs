//! The CFlowNet training loop (Stage 1 on the healthy arm, Stage 3 after a fault), following
//! the reference code: 50-step episodes with actions sampled ∝ F, whole episodes in a ring,
//! after a warm-up one flow-matching update every `update_every` env steps (at episode steps
//! 0, 7, …, 42 for 7), the retrieval network fine-tuned on every `retrieval_every`-th
//! episode's updates, greedy (argmax) evaluation every `eval_every` env steps.
//!
//! All randomness is forked from the run's seed by episode and update index, and
//! checkpoints are taken between episodes, so a resumed run is bit-identical to an
//! uninterrupted one.

use super::episodes::{Ep, EpisodeRing, episode_ring, from_flat, minibatch, to_flat};
use super::select::BatchedSampler;
use super::step::{BatchStats, BatchedTuner, StepConfig, observe};
use crate::eval::{Policy, evaluate};
use crate::run::RunDir;
use crate::train_loop::{Progress, RunSummary, Transfer, record_eval};
use crate::width::{self, with_width};
use anyhow::{Context, Result, anyhow, bail};
use faultflow_core::SplitMix64;
use faultflow_core::bundle::{BundleError, ObsNorm, PolicyBundle, SamplerParams};
use faultflow_core::env::EPISODE_LEN as LEN;
use faultflow_core::env::{EnvConfig, ReacherEnv, RewardConvention, RewardKind};
use faultflow_core::nn::{FlowNet, Params, RetrievalNet};
use faultflow_core::sampler::{ActionBox, SampleMode};
use faultflow_core::{ACT, FaultSpec, FlowForm, OBS, ReacherParams};
use rand_core::Rng;
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};

/// Every hyperparameter of a CFlowNet run (written to `config.json`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CfnConfig {
    /// Always "cfn".
    pub algo: String,
    /// Preset the defaults came from.
    pub preset: String,
    /// Env (fault spec).
    pub env: String,
    /// Seed of everything.
    pub seed: u64,
    /// Env steps to train.
    pub steps: u64,
    /// Hidden width of both networks.
    pub hidden: usize,
    /// Flow-matching step settings (K, rewards, optimisers).
    pub step: StepConfig,
    /// Candidates per action selection while training (∝ F).
    pub explore_candidates: u32,
    /// Candidates per action selection in evaluation (argmax).
    pub eval_candidates: u32,
    /// Episodes per minibatch.
    pub batch_episodes: usize,
    /// Ring capacity in episodes.
    pub buffer_episodes: usize,
    /// One update every this many env steps.
    pub update_every: usize,
    /// Episodes before the first update.
    pub warmup_episodes: usize,
    /// The retrieval network is fine-tuned on episodes whose index is a multiple of this.
    pub retrieval_every: usize,
    /// Random-action env steps of retrieval pre-training (0: none).
    pub pretrain_steps: u64,
    /// Evaluate every this many env steps.
    pub eval_every: u64,
    /// Episodes per evaluation.
    pub eval_episodes: usize,
    /// Seed of the evaluation episodes (the same at every evaluation).
    pub eval_seed: u64,
    /// Checkpoint every this many episodes.
    pub checkpoint_episodes: u64,
    /// Stage 3: what is taken over from `from`.
    pub transfer: Transfer,
    /// Stage 3: the Stage 1 run folder.
    pub from: Option<String>,
    /// Polyak average of the flow network, `w̄ ← τ·w̄ + (1 − τ)·w` after every update
    /// (0: off). Evaluations, the exported model and a transfer use `w̄`: flow matching's
    /// targets are Monte-Carlo log-sum-exps, so the live weights wander around the fixed point
    /// and the average sits closer to it. Left out of `config.json` when off, so runs made
    /// before it existed resume unchanged.
    #[serde(default, skip_serializing_if = "is_off")]
    pub ema: f32,
}

fn is_off(x: &f32) -> bool {
    *x == 0.0
}

impl CfnConfig {
    /// The study's settings (H 256, K 99, M 10,000, 128 episodes per batch, ...).
    pub fn paper() -> Self {
        Self {
            algo: "cfn".into(),
            preset: "paper".into(),
            env: "normal".into(),
            seed: 0,
            steps: 100_000,
            hidden: 256,
            step: StepConfig::reference(99, 3e-4, 3e-5),
            explore_candidates: 10_000,
            eval_candidates: 10_000,
            batch_episodes: 128,
            buffer_episodes: 2000,
            update_every: 7,
            warmup_episodes: 150,
            retrieval_every: 5,
            pretrain_steps: 100_000,
            eval_every: 5000,
            eval_episodes: 10,
            eval_seed: 12345,
            checkpoint_episodes: 100,
            transfer: Transfer::None,
            from: None,
            ema: 0.0,
        }
    }

    /// The device preset: the core's default sizes (H 32, K 15, B 4, ring 8 on the device;
    /// the host ring is larger so Stage 1 sees enough data), trains in minutes here.
    pub fn device() -> Self {
        Self {
            preset: "device".into(),
            hidden: 32,
            step: StepConfig::reference(15, 1e-3, 3e-4),
            explore_candidates: 256,
            eval_candidates: 256,
            batch_episodes: 16,
            buffer_episodes: 500,
            warmup_episodes: 20,
            pretrain_steps: 20_000,
            ..Self::paper()
        }
    }

    /// The device's recipe, the log-flow form that learns Reacher (README, "Does the CFlowNet
    /// learn Reacher?"): log flows in reward units with the residual, the observed parent and
    /// the time step, `β_s = 30`, `R = exp(30·r)`, one update per env step, at the device's
    /// flow width ([`faultflow_core::device::HIDDEN`], 56: the device has no retrieval
    /// network, so its blob loads there as exported) with a Polyak average of 0.999.
    pub fn device_log() -> Self {
        let mut c = Self::device();
        c.preset = "device-log".into();
        c.hidden = faultflow_core::device::HIDDEN;
        c.ema = 0.999;
        c.step.form = FlowForm {
            step_beta: 30.0,
            terminal_beta: 30.0,
            ..FlowForm::LOG_RESIDUAL
        };
        c.step.reward_shift = 0.0;
        c.update_every = 1;
        c
    }

    /// The config in the `config.json` of the run folder `dir` (read as JSON `v`).
    pub fn from_json(dir: &Path, v: serde_json::Value) -> Result<Self> {
        serde_json::from_value(v)
            .with_context(|| format!("{} is not a CFlowNet run", dir.display()))
    }

    /// A preset by name.
    pub fn preset(name: &str) -> Result<Self> {
        match name {
            "paper" => Ok(Self::paper()),
            "device" => Ok(Self::device()),
            "device-log" => Ok(Self::device_log()),
            _ => bail!("unknown preset {name:?} (expected paper, device or device-log)"),
        }
    }

    fn check(&self) -> Result<()> {
        width::CFN.check([self.hidden])?;
        if self.batch_episodes == 0 || self.buffer_episodes == 0 || self.update_every == 0 {
            bail!("--batch-episodes, --buffer-episodes and --update-every must be positive");
        }
        if self.explore_candidates == 0 || self.eval_candidates == 0 || self.retrieval_every == 0 {
            bail!("--explore-candidates, --eval-candidates and --retrieval-every must be positive");
        }
        if self.eval_every == 0 || self.eval_episodes == 0 {
            bail!("--eval-every and --eval-episodes must be positive");
        }
        if !(self.step.flow_adam.lr >= 0.0 && self.step.retrieval_adam.lr >= 0.0) {
            bail!("learning rates must be non-negative");
        }
        FaultSpec::parse(&self.env).map_err(|e| anyhow!("invalid env {:?}: {e}", self.env))?;
        if !(0.0..1.0).contains(&self.ema) {
            bail!("--ema must be in [0, 1) (got {})", self.ema);
        }
        let form = &self.step.form;
        if (form.residual || form.observed_parent) && !form.log_flow {
            bail!("--residual and --observed-parent need --log-flow");
        }
        Ok(())
    }

    fn env_config(&self, kind: RewardKind) -> Result<EnvConfig> {
        Ok(EnvConfig {
            base: ReacherParams::HEALTHY,
            faults: FaultSpec::parse(&self.env)
                .map_err(|e| anyhow!("invalid env {:?}: {e}", self.env))?,
            kind,
            ..EnvConfig::default()
        })
    }
}

/// Networks and optimiser state of one width.
pub struct Agent<const H: usize> {
    /// Edge-flow network.
    pub flow: Box<FlowNet<f32, OBS, ACT, H>>,
    /// Retrieval network.
    pub retrieval: Box<RetrievalNet<f32, OBS, ACT, H>>,
    /// Optimisers and buffers of the batched step.
    pub tuner: BatchedTuner<OBS, ACT, H>,
    /// Polyak average of `flow` ([`CfnConfig::ema`]), when on.
    pub ema: Option<Box<FlowNet<f32, OBS, ACT, H>>>,
}

impl<const H: usize> Agent<H> {
    /// Fresh networks (PyTorch's default initialisation) from `seed`.
    pub fn new(seed: u64) -> Self {
        let mut rng = SplitMix64::new(seed);
        let mut flow = Box::new(FlowNet::zeroed());
        flow.init(&mut rng);
        let mut retrieval = Box::new(RetrievalNet::zeroed());
        retrieval.init(&mut rng);
        Self {
            flow,
            retrieval,
            tuner: BatchedTuner::new(),
            ema: None,
        }
    }

    /// The flow network that is evaluated and exported: the average when there is one.
    pub fn policy_flow(&self) -> &FlowNet<f32, OBS, ACT, H> {
        self.ema.as_deref().unwrap_or(&self.flow)
    }

    /// `w̄ ← τ·w̄ + (1 − τ)·w` (after an update).
    fn average(&mut self, tau: f32) {
        if let Some(ema) = self.ema.as_deref_mut() {
            for i in 0..<FlowNet<f32, OBS, ACT, H> as Params<f32>>::BLOCKS {
                let w = self.flow.block(i);
                for (a, &x) in ema.block_mut(i).iter_mut().zip(w) {
                    *a = tau * *a + (1.0 - tau) * x;
                }
            }
        }
    }

    /// The model blob of these networks. An observed-parent form never reads the retrieval
    /// network, so its blob has none (`HR = 0`, format version 3): that is what lets the
    /// device spend the memory on a wider flow network.
    pub fn bundle_bytes(&self, cfg: &CfnConfig) -> Result<Vec<u8>> {
        if cfg.step.form.observed_parent {
            let b = Box::new(PolicyBundle::<OBS, ACT, H, 0> {
                sampler: self.sampler_params(cfg),
                form: cfg.step.form,
                flow: self.policy_flow().clone(),
                retrieval: RetrievalNet::zeroed(),
                obs_norm: ObsNorm::IDENTITY,
            });
            return encode_bundle(&*b);
        }
        let b = Box::new(PolicyBundle::<OBS, ACT, H, H> {
            sampler: self.sampler_params(cfg),
            form: cfg.step.form,
            flow: self.policy_flow().clone(),
            retrieval: (*self.retrieval).clone(),
            obs_norm: ObsNorm::IDENTITY,
        });
        encode_bundle(&*b)
    }

    fn sampler_params(&self, cfg: &CfnConfig) -> SamplerParams {
        SamplerParams {
            explore_candidates: cfg.explore_candidates,
            eval_candidates: cfg.eval_candidates,
            flow_actions: cfg.step.flow_actions as u32,
            reward_shift: cfg.step.reward_shift,
            ..SamplerParams::DEFAULT
        }
    }
}

fn encode_bundle<const H: usize, const HR: usize>(
    b: &PolicyBundle<OBS, ACT, H, HR>,
) -> Result<Vec<u8>> {
    let mut buf = vec![0u8; PolicyBundle::<OBS, ACT, H, HR>::MAX_ENCODED_LEN];
    let n = b
        .encode(&mut buf)
        .map_err(|e| anyhow!("cannot encode model: {e}"))?;
    buf.truncate(n);
    Ok(buf)
}

/// How the evaluation policy reads an action out of the flow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Readout {
    /// The candidate with the largest flow (the study's evaluation).
    Argmax,
    /// The flow-weighted mean of the candidates (extension; see `BatchedSampler::last_mean`).
    Mean,
    /// A sample ∝ F (the training policy).
    Sample,
}

/// The CFlowNet policy for evaluation (argmax over `m` candidates unless told otherwise).
pub struct FlowPolicy<'a, const H: usize> {
    net: &'a FlowNet<f32, OBS, ACT, H>,
    /// Read-out of the action.
    pub readout: Readout,
    sampler: BatchedSampler,
    m: u32,
    rng: SplitMix64,
    /// Selections that failed (non-finite flows); the action was zero.
    pub failures: u64,
    /// How the network is read (and whether it sees the time step).
    form: FlowForm,
    /// Step within the episode (episodes have a fixed length).
    t: usize,
    /// Local refinement of the argmax: this many more candidates in a box of half-width
    /// `refine_width` around it (0: none).
    pub refine: u32,
    /// Half-width of the refinement box.
    pub refine_width: f32,
}

impl<'a, const H: usize> FlowPolicy<'a, H> {
    /// Argmax over `m` candidates, candidates drawn from `seed`.
    pub fn new(net: &'a FlowNet<f32, OBS, ACT, H>, m: u32, seed: u64) -> Self {
        Self {
            net,
            readout: Readout::Argmax,
            sampler: BatchedSampler::default(),
            m,
            rng: SplitMix64::new(seed),
            failures: 0,
            form: FlowForm::REFERENCE,
            t: 0,
            refine: 0,
            refine_width: 0.25,
        }
    }
}

impl<const H: usize> FlowPolicy<'_, H> {
    /// Reads the network in the form it was trained in (log-flow, residual, time step).
    pub fn flow_form(mut self, form: &FlowForm) -> Self {
        self.sampler = BatchedSampler::for_form(form);
        self.form = *form;
        self
    }
}

impl<const H: usize> Policy for FlowPolicy<'_, H> {
    fn act(&mut self, obs: &[f32; OBS]) -> [f32; ACT] {
        let boxa = ActionBox::uniform(-1.0, 1.0);
        let mut obs = *obs;
        self.form.observe(&mut obs, self.t, LEN);
        let obs = &obs;
        self.t = (self.t + 1) % LEN;
        let mode = match self.readout {
            Readout::Sample => SampleMode::Proportional,
            _ => SampleMode::Argmax,
        };
        let first = match self
            .sampler
            .select(self.net, obs, &boxa, self.m, mode, &mut self.rng)
        {
            Ok(s) => s,
            Err(_) => {
                self.failures += 1;
                return [0.0; ACT];
            }
        };
        if self.refine > 0 && self.readout != Readout::Sample {
            // The local refinement: more candidates around the argmax, and then their
            // flow-weighted mean or the better of the two argmaxes (as the firmware does).
            let near = boxa.around(&first.action, self.refine_width);
            return match self
                .sampler
                .select(self.net, obs, &near, self.refine, mode, &mut self.rng)
            {
                Ok(r) if self.readout == Readout::Mean => r.mean,
                Ok(r) if r.flow > first.flow => r.action,
                _ => first.action,
            };
        }
        if self.readout == Readout::Mean {
            first.mean
        } else {
            first.action
        }
    }
}

/// What a checkpoint holds (between episodes): the trainer's state and, when on, the
/// average of the flow network.
#[derive(Serialize, Deserialize)]
#[serde(bound = "")]
pub struct State<const H: usize> {
    base: Saved<H>,
    ema: Option<Box<FlowNet<f32, OBS, ACT, H>>>,
}

/// The trainer's state, all that checkpoints held before [`CfnConfig::ema`] existed. postcard
/// lays a nested struct out as its fields in order, so a [`State`] checkpoint starts with
/// this one, and an older checkpoint reads as a `Saved` (postcard has no optional trailing
/// fields).
#[derive(Serialize, Deserialize)]
#[serde(bound = "")]
struct Saved<const H: usize> {
    flow: Box<FlowNet<f32, OBS, ACT, H>>,
    retrieval: Box<RetrievalNet<f32, OBS, ACT, H>>,
    flow_m: Box<FlowNet<f32, OBS, ACT, H>>,
    flow_v: Box<FlowNet<f32, OBS, ACT, H>>,
    flow_t: u32,
    retrieval_m: Box<RetrievalNet<f32, OBS, ACT, H>>,
    retrieval_v: Box<RetrievalNet<f32, OBS, ACT, H>>,
    retrieval_t: u32,
    store: Vec<Vec<f32>>,
    episode: u64,
    env_steps: u64,
    updates: u64,
    since_onset: u64,
    last: Option<LastStats>,
}

impl<const H: usize> From<Saved<H>> for State<H> {
    fn from(base: Saved<H>) -> Self {
        Self { base, ema: None }
    }
}

/// Training diagnostics of the latest update.
#[derive(Clone, Copy, Debug, Default, Serialize, Deserialize)]
pub struct LastStats {
    /// Flow-matching loss.
    pub flow_loss: f64,
    /// Terminal part of it.
    pub terminal_loss: f64,
    /// Retrieval MSE (last retrieval update).
    pub retrieval_loss: f64,
}

impl<const H: usize> State<H> {
    fn capture(agent: &Agent<H>, store: &EpisodeRing, c: Counters) -> Self {
        let base = Saved {
            flow: agent.flow.clone(),
            retrieval: agent.retrieval.clone(),
            flow_m: Box::new(agent.tuner.flow_adam.m.clone()),
            flow_v: Box::new(agent.tuner.flow_adam.v.clone()),
            flow_t: agent.tuner.flow_adam.steps(),
            retrieval_m: Box::new(agent.tuner.retrieval_adam.m.clone()),
            retrieval_v: Box::new(agent.tuner.retrieval_adam.v.clone()),
            retrieval_t: agent.tuner.retrieval_adam.steps(),
            store: to_flat(store),
            episode: c.episode,
            env_steps: c.env_steps,
            updates: c.updates,
            since_onset: c.since_onset,
            last: c.last,
        };
        Self {
            base,
            ema: agent.ema.clone(),
        }
    }

    fn restore(self, agent: &mut Agent<H>, cap: usize) -> Result<(EpisodeRing, Counters)> {
        agent.ema = self.ema;
        let saved = self.base;
        agent.flow = saved.flow;
        agent.retrieval = saved.retrieval;
        agent.tuner.flow_adam.m = *saved.flow_m;
        agent.tuner.flow_adam.v = *saved.flow_v;
        agent.tuner.flow_adam.set_steps(saved.flow_t);
        agent.tuner.retrieval_adam.m = *saved.retrieval_m;
        agent.tuner.retrieval_adam.v = *saved.retrieval_v;
        agent.tuner.retrieval_adam.set_steps(saved.retrieval_t);
        let store = from_flat(cap, &saved.store)?;
        Ok((
            store,
            Counters {
                episode: saved.episode,
                env_steps: saved.env_steps,
                updates: saved.updates,
                since_onset: saved.since_onset,
                last: saved.last,
            },
        ))
    }
}

#[derive(Clone, Copy, Debug, Default)]
struct Counters {
    episode: u64,
    env_steps: u64,
    updates: u64,
    since_onset: u64,
    last: Option<LastStats>,
}

/// How a run is driven (not part of its config).
#[derive(Clone, Debug)]
pub struct RunOptions {
    /// Run folder.
    pub out: PathBuf,
    /// Continue the run in `out`.
    pub resume: bool,
    /// No progress bar.
    pub quiet: bool,
    /// A pre-trained retrieval network (checkpoint of `pretrain-retrieval`).
    pub retrieval: Option<PathBuf>,
}

/// Trains (Stage 1, or Stage 3 when `cfg.from` is set) and returns the summary.
pub fn train(cfg: &CfnConfig, opts: &RunOptions) -> Result<RunSummary> {
    cfg.check()?;
    with_width!(CFN, cfg.hidden, train_h(cfg, opts))
}

/// Loads a Stage 1 checkpoint for transfer.
fn load_from<const H: usize>(from: &Path) -> Result<State<H>> {
    let p = from.join("checkpoint.bin");
    let state = match crate::run::read_checkpoint::<State<H>>(&p) {
        Ok(ck) => ck.state,
        Err(e) => match crate::run::read_checkpoint::<Saved<H>>(&p) {
            Ok(ck) => ck.state.into(),
            Err(_) => return Err(e.context(format!("cannot transfer from {}", from.display()))),
        },
    };
    Ok(state)
}

fn train_h<const H: usize>(cfg: &CfnConfig, opts: &RunOptions) -> Result<RunSummary> {
    let config_json = serde_json::to_value(cfg)?;
    // The CFlowNet loop has no schedule over the run's length, so a finished run can be
    // extended with a larger --steps.
    let mut run = RunDir::create_ignoring(&opts.out, &config_json, opts.resume, &["steps"])?;
    let mut agent = Agent::<H>::new(SplitMix64::new(cfg.seed).fork(1).next_u64());
    let mut store = episode_ring(cfg.buffer_episodes);
    let mut c = Counters::default();
    let saved = match run.load_checkpoint::<State<H>>() {
        Ok(st) => st,
        Err(e) => match run.load_checkpoint::<Saved<H>>() {
            Ok(st) => st.map(State::from),
            Err(_) => return Err(e),
        },
    };
    let resumed = match saved {
        Some(st) => {
            let (s, cc) = st.restore(&mut agent, cfg.buffer_episodes)?;
            store = s;
            c = cc;
            true
        }
        None => false,
    };
    if !resumed {
        let transfer_from = cfg.from.as_ref().filter(|_| cfg.transfer != Transfer::None);
        if let Some(from) = transfer_from {
            let src = run_config(Path::new(from))?.step;
            let (a, b) = (src.form, cfg.step.form);
            if !a.reads_like(&b) {
                bail!(
                    "{from} was trained in the flow form {}, this run would read it as {}: \
                     pass the same flow-form flags to adapt",
                    a,
                    b
                );
            }
            let st = load_from::<H>(Path::new(from))?;
            // The source's policy is its average when it kept one.
            agent.flow = st.ema.unwrap_or(st.base.flow);
            agent.retrieval = st.base.retrieval;
            if cfg.transfer == Transfer::ParamsBuffer {
                store = from_flat(cfg.buffer_episodes, &st.base.store)?;
            }
        } else if let Some(p) = &opts.retrieval {
            *agent.retrieval = super::pretrain::load::<H>(p)?;
        } else if cfg.pretrain_steps > 0 {
            let lr = cfg.step.retrieval_adam.lr.max(3e-4);
            let r = super::pretrain::pretrain::<H>(&cfg.env, cfg.pretrain_steps, cfg.seed, lr)?;
            *agent.retrieval = *r.net;
        }
    }

    if cfg.ema > 0.0 && agent.ema.is_none() {
        agent.ema = Some(agent.flow.clone());
    }

    let base = SplitMix64::new(cfg.seed);
    let mut env =
        ReacherEnv::<f64>::new(cfg.env_config(RewardKind::Dense)?, base.fork(2).next_u64())
            .map_err(|e| anyhow!("env: {e}"))?;
    env.set_steps_since_onset(c.since_onset);
    let eval_cfg = cfg.env_config(RewardKind::Dense)?;
    let boxa = ActionBox::<f32, ACT>::uniform(-1.0, 1.0);
    let mut sampler = BatchedSampler::for_form(&cfg.step.form);

    let progress = Progress::new(cfg.steps, opts.quiet);
    progress.set(c.env_steps, run.rows().last());

    let eval_now = |run: &mut RunDir, agent: &Agent<H>, steps: u64| -> Result<()> {
        let mut pol = FlowPolicy::new(
            agent.policy_flow(),
            cfg.eval_candidates,
            cfg.eval_seed ^ 0x5eed,
        )
        .flow_form(&cfg.step.form);
        let (n, seed) = (cfg.eval_episodes, cfg.eval_seed);
        let row = record_eval(run, &mut pol, &eval_cfg, n, seed, steps)?;
        progress.set(steps, Some(&row));
        Ok(())
    };

    if c.env_steps == 0 && run.rows().is_empty() {
        eval_now(&mut run, &agent, 0)?;
    }

    while c.env_steps < cfg.steps {
        let ep_base = base.fork(1000 + c.episode);
        let mut act_rng = ep_base.fork(0);
        let mut obs64 = env.reset_with_seed(ep_base.fork(1).next_u64());
        let mut ep = Ep::zeroed();
        ep.first_obs = observe(&cfg.step, obs64.map(|x| x as f32), 0, LEN);
        let train_now = c.episode >= cfg.warmup_episodes as u64 && !store.is_empty();
        let mut complete = false;
        for t in 0..LEN {
            let obs = observe(&cfg.step, obs64.map(|x| x as f32), t, LEN);
            let sel = sampler.select(
                &agent.flow,
                &obs,
                &boxa,
                cfg.explore_candidates,
                SampleMode::Proportional,
                &mut act_rng,
            )?;
            let out = env
                .step(sel.action.map(f64::from))
                .map_err(|e| anyhow!("env: {e}"))?;
            ep.actions[t] = sel.action;
            ep.rewards[t] = out.reward_dist as f32;
            ep.next_obs[t] = observe(&cfg.step, out.obs.map(|x| x as f32), t + 1, LEN);
            obs64 = out.obs;
            c.env_steps += 1;
            c.since_onset += 1;
            if train_now && t % cfg.update_every == 0 {
                let mut up = base.fork(1 << 40 | c.updates);
                let batch = minibatch(&store, &mut up, cfg.batch_episodes);
                let mut step_cfg = cfg.step;
                step_cfg.train_retrieval =
                    cfg.step.train_retrieval && c.episode % cfg.retrieval_every as u64 == 0;
                let seed = SplitMix64::new(up.next_u64());
                let s: BatchStats = agent
                    .tuner
                    .step(
                        &step_cfg,
                        &mut agent.flow,
                        &mut agent.retrieval,
                        &batch,
                        seed,
                    )
                    .with_context(|| format!("update {} failed", c.updates))?;
                let mut last = c.last.unwrap_or_default();
                last.flow_loss = s.flow_loss;
                last.terminal_loss = s.terminal_loss;
                if step_cfg.train_retrieval {
                    last.retrieval_loss = s.retrieval_loss;
                }
                c.last = Some(last);
                c.updates += 1;
                agent.average(cfg.ema);
            }
            complete = t + 1 == LEN;
            if c.env_steps % cfg.eval_every == 0 {
                eval_now(&mut run, &agent, c.env_steps)?;
            }
            if c.env_steps >= cfg.steps {
                break;
            }
        }
        // Only whole episodes are stored (an episode cut by the step budget is dropped).
        if complete {
            store
                .push_episode(&ep)
                .map_err(|e| anyhow!("episode {}: {e}", c.episode))?;
        }
        c.episode += 1;
        progress.set(c.env_steps, None);
        if c.episode % cfg.checkpoint_episodes == 0 || c.env_steps >= cfg.steps {
            run.save_checkpoint(&State::capture(&agent, &store, c))?;
        }
    }
    progress.finish();
    let model = run.write_model("model.ffpb", &agent.bundle_bytes(cfg)?)?;
    run.finish(c.env_steps)?;
    if let Some(l) = c.last {
        crate::atomic::write_json(
            &run.path().join("train_stats.json"),
            &serde_json::json!({
                "updates": c.updates, "episodes": c.episode, "env_steps": c.env_steps,
                "last_flow_loss": l.flow_loss, "last_terminal_loss": l.terminal_loss,
                "last_retrieval_loss": l.retrieval_loss,
            }),
        )?;
    }
    Ok(RunSummary::of(&run, c.env_steps, c.updates, model))
}

/// The config of a CFlowNet run folder.
fn run_config(run_dir: &Path) -> Result<CfnConfig> {
    CfnConfig::from_json(run_dir, crate::run::read_config(run_dir)?)
}

/// Writes the model blob of the latest checkpoint of the run `cfg` in `run_dir` to `out`.
pub fn export(cfg: &CfnConfig, run_dir: &Path, out: &Path) -> Result<usize> {
    let bytes = with_width!(CFN, cfg.hidden, export_h(run_dir, cfg))?;
    crate::atomic::write(out, &bytes)?;
    Ok(bytes.len())
}

fn export_h<const H: usize>(run_dir: &Path, cfg: &CfnConfig) -> Result<Vec<u8>> {
    let st = load_from::<H>(run_dir)?;
    let agent = Agent::<H> {
        flow: st.base.flow,
        retrieval: st.base.retrieval,
        tuner: BatchedTuner::new(),
        ema: st.ema,
    };
    agent.bundle_bytes(cfg)
}

/// How an evaluation reads actions out of a blob's flow network.
#[derive(Clone, Copy, Debug)]
pub struct ReadoutOpts {
    /// Argmax, flow-weighted mean or a sample.
    pub readout: Readout,
    /// Candidates per selection (None: the blob's evaluation M).
    pub candidates: Option<u32>,
    /// Argmax only: this many more candidates around the argmax (0: none).
    pub refine: u32,
    /// Half-width of the refinement box.
    pub refine_width: f32,
}

/// Evaluates a model blob on `env`: the argmax policy over the blob's eval candidates
/// unless `opts` says otherwise.
pub fn eval_model(
    model: &Path,
    env: &str,
    convention: RewardConvention,
    episodes: usize,
    seed: u64,
    opts: ReadoutOpts,
) -> Result<crate::eval::Evaluation> {
    if opts.candidates == Some(0) {
        bail!("--candidates must be positive");
    }
    if !(opts.refine_width > 0.0 && opts.refine_width.is_finite()) {
        bail!("--refine-width must be positive");
    }
    let bytes =
        std::fs::read(model).with_context(|| format!("cannot read model {}", model.display()))?;
    let (header, _) = PolicyBundle::<OBS, ACT, 32, 32>::peek_header(&bytes)
        .map_err(|e| anyhow!("{}: {e}", model.display()))?;
    let cfg = EnvConfig {
        faults: FaultSpec::parse(env).map_err(|e| anyhow!("invalid env {env:?}: {e}"))?,
        convention,
        ..EnvConfig::default()
    };
    let h = header.dims.hidden as usize;
    with_width!(CFN, h, eval_h(&bytes, model, &cfg, episodes, seed, opts))
        .with_context(|| format!("cannot evaluate {}", model.display()))
}

fn eval_h<const H: usize>(
    bytes: &[u8],
    path: &Path,
    cfg: &EnvConfig,
    episodes: usize,
    seed: u64,
    opts: ReadoutOpts,
) -> Result<crate::eval::Evaluation> {
    let (flow, sampler, form) =
        decode_flow::<H>(bytes).map_err(|e| anyhow!("{}: {e}", path.display()))?;
    let m = opts.candidates.unwrap_or(sampler.eval_candidates);
    let mut pol = FlowPolicy::new(&flow, m, seed ^ 0x5eed).flow_form(&form);
    pol.readout = opts.readout;
    pol.refine = opts.refine;
    pol.refine_width = opts.refine_width;
    evaluate(&mut pol, cfg, episodes, seed)
}

/// The flow network, sampler parameters and form of a blob with or without a retrieval
/// network (`HR = H`, or 0 for observed-parent forms).
pub fn decode_flow<const H: usize>(
    bytes: &[u8],
) -> Result<(Box<FlowNet<f32, OBS, ACT, H>>, SamplerParams, FlowForm), BundleError> {
    let (header, _) = PolicyBundle::<OBS, ACT, H, 0>::peek_header(bytes)?;
    if header.dims.retrieval_hidden == 0 {
        let b = Box::new(PolicyBundle::<OBS, ACT, H, 0>::decode(bytes)?);
        Ok((Box::new(b.flow), b.sampler, b.form))
    } else {
        let b = Box::new(PolicyBundle::<OBS, ACT, H, H>::decode(bytes)?);
        Ok((Box::new(b.flow), b.sampler, b.form))
    }
}

/// Terminal-reward flag syntax, `linear` or `exp:BETA`, as the form's terminal β (0: linear).
pub fn parse_terminal(s: &str) -> Result<f32> {
    if s == "linear" {
        return Ok(0.0);
    }
    if let Some(b) = s.strip_prefix("exp:") {
        let beta: f32 = b
            .parse()
            .map_err(|_| anyhow!("invalid --terminal-reward {s:?}: BETA is not a number"))?;
        if !beta.is_finite() || beta <= 0.0 {
            bail!("invalid --terminal-reward {s:?}: BETA must be positive");
        }
        return Ok(beta);
    }
    bail!("invalid --terminal-reward {s:?} (expected linear or exp:BETA)")
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A checkpoint's state is the older layout followed by the average, so checkpoints
    /// written before `--ema` existed read back (as a state without an average), and the
    /// average survives a round trip.
    #[test]
    fn checkpoints_keep_the_older_layout_as_their_front() {
        let mut agent = Agent::<16>::new(3);
        let mut store = episode_ring(4);
        let mut ep = Ep::zeroed();
        ep.actions[3] = [0.5, -0.25];
        store.push_episode(&ep).unwrap();
        let c = Counters {
            episode: 7,
            env_steps: 350,
            ..Counters::default()
        };
        let old = State::capture(&agent, &store, c);
        assert!(old.ema.is_none());
        let old_bytes = postcard::to_stdvec(&old.base).unwrap();
        // An older checkpoint: the trainer's state alone.
        let back: Saved<16> = postcard::from_bytes(&old_bytes).unwrap();
        let back = State::from(back);
        assert!(back.ema.is_none());
        assert_eq!(back.base.flow, agent.flow);
        assert_eq!(back.base.episode, 7);
        // A new one starts with the same bytes and adds the average.
        let mut ema = agent.flow.clone();
        ema.l3.b[0] = 1.5;
        agent.ema = Some(ema);
        let new = State::capture(&agent, &store, c);
        let new_bytes = postcard::to_stdvec(&new).unwrap();
        assert_eq!(&new_bytes[..old_bytes.len()], &old_bytes[..]);
        let read: State<16> = postcard::from_bytes(&new_bytes).unwrap();
        assert_eq!(read.ema.as_deref(), agent.ema.as_deref());
        // An older checkpoint is not mistaken for a new one.
        assert!(postcard::from_bytes::<State<16>>(&old_bytes).is_err());
    }
}
