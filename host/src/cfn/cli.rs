//! Command-line flags of the CFlowNet runs. Every hyperparameter is a flag; unset flags take
//! the preset's value, and the resolved values are written to the run's `config.json`.

use super::arms::{ArmDistribution, Family};
use super::conditioned::ContextFeed;
use super::config::{CfnConfig, parse_terminal};
use super::train::{RunOptions, train};
use crate::train_loop::Transfer;
use anyhow::Result;

/// CFlowNet hyperparameters (`faultflow train --algo cfn`, `faultflow adapt`).
#[derive(Clone, Debug, Default, clap::Args)]
#[command(next_help_heading = "CFlowNet options (defaults from --preset)")]
pub struct CfnArgs {
    /// Preset: `device` (the reference recipe at the earlier device sizes: H 32, K 15, M 256,
    /// 16 episodes per batch; trains in minutes), `device-log` (the device's recipe: the
    /// log-flow form that learns Reacher, --log-flow --residual --observed-parent
    /// --time-feature, β_s 30, exp:30, one update per env step, at the device's H 56 with
    /// --ema 0.999; its blob loads on the firmware as exported), `device-ctx` (device-log
    /// conditioned on the fault context over the study's arms: --arms study --context true,
    /// 400,000 env steps; under 30 minutes here, docs/conditioned.md) or `paper` (the study's: H 256, K 99,
    /// M 10,000, 128 episodes per batch, 2,000-episode buffer, lr 3e-4 / 3e-5, update every 7
    /// steps, 150 warm-up episodes). Default: `device` for train, `device-log` for demo; adapt
    /// without --preset starts from the source run's config (its preset and every flag it was
    /// trained with), so unset flags keep the source's values.
    #[arg(long)]
    pub preset: Option<String>,
    /// Hidden width of both networks (16, 32, 64, 128, 256); set from the command's
    /// `--hidden`, which the baselines share.
    #[arg(skip)]
    pub hidden: Option<usize>,
    /// K: uniform actions per state in the flow-matching loss (λ = K + 1).
    #[arg(long)]
    pub flow_actions: Option<usize>,
    /// M: candidate actions per selection while training (sampled ∝ F).
    #[arg(long)]
    pub explore_candidates: Option<u32>,
    /// M: candidate actions per selection in evaluation (argmax).
    #[arg(long)]
    pub eval_candidates: Option<u32>,
    /// Episodes per flow-matching minibatch.
    #[arg(long)]
    pub batch_episodes: Option<usize>,
    /// Replay capacity in episodes.
    #[arg(long)]
    pub buffer_episodes: Option<usize>,
    /// One update every this many env steps.
    #[arg(long)]
    pub update_every: Option<usize>,
    /// Episodes before the first update.
    #[arg(long)]
    pub warmup_episodes: Option<usize>,
    /// Fine-tune the retrieval network on every N-th episode's updates.
    #[arg(long)]
    pub retrieval_every: Option<usize>,
    /// Adam learning rate of the flow network.
    #[arg(long)]
    pub flow_lr: Option<f32>,
    /// Adam learning rate of the retrieval network.
    #[arg(long)]
    pub retrieval_lr: Option<f32>,
    /// Clip the flow network's gradient to this global norm.
    #[arg(long)]
    pub clip_norm: Option<f32>,
    /// Random env steps of retrieval pre-training before Stage 1 (0: none).
    #[arg(long)]
    pub pretrain_steps: Option<u64>,
    /// A retrieval network from `faultflow pretrain-retrieval` (skips pre-training).
    #[arg(long, value_name = "FILE")]
    pub retrieval: Option<std::path::PathBuf>,
    /// Terminal reward: `linear` (R = 1 + reward_dist, the reference) or `exp:BETA`
    /// (R = exp(BETA·reward_dist)).
    #[arg(long, value_name = "linear|exp:BETA")]
    pub terminal_reward: Option<String>,
    /// Extension: weight of the intermediate (dense) rewards in the flow (0 = the reference).
    /// See `faultflow_host::cfn::step`.
    #[arg(long)]
    pub step_beta: Option<f32>,
    /// Extension: scale Z of the terminal target ln(1 + λ·Z·R) (1 = the reference).
    #[arg(long)]
    pub flow_scale: Option<f32>,
    /// Extension: the flow network's output is ln F and flow matching compares
    /// log-sum-exps, so sharp rewards (`--step-beta`, `exp:BETA`) stay representable.
    /// See `faultflow_host::cfn::step`.
    #[arg(long)]
    pub log_flow: bool,
    /// Extension (needs --log-flow): the network learns only the forward-looking residual
    /// ln F − β_s·r; the dense reward of each edge is added analytically.
    #[arg(long, requires = "log_flow")]
    pub residual: bool,
    /// Extension (needs --log-flow): a state's inflow is its observed parent edge alone
    /// (no retrieved parents).
    #[arg(long, requires = "log_flow")]
    pub observed_parent: bool,
    /// Extension: the flow network sees the time step in place of the target coordinates
    /// (which the fingertip − target vector repeats), so states form a DAG.
    #[arg(long)]
    pub time_feature: bool,
    /// Checkpoint every this many episodes.
    #[arg(long)]
    pub checkpoint_episodes: Option<u64>,
    /// Polyak average of the flow network's weights (e.g. 0.999; 0: off): evaluations, the
    /// exported blob and a transfer use the average.
    #[arg(long, value_name = "TAU")]
    pub ema: Option<f32>,
    /// Training arms: `study` (every episode a fresh arm from the study distribution: healthy,
    /// the four faults at a random severity, the coded presets, combinations and random
    /// edits; docs/conditioned.md), `none` (every episode on --env), or env names separated by
    /// `;`, one drawn uniformly per episode. With a distribution, --env is the evaluations'
    /// arm. adapt trains on its --env unless given --arms. Also for td3, ddpg and sac
    /// (each episode the arm a cfn run of the same seed draws).
    #[arg(long, value_name = "study|none|ENV;ENV...")]
    pub arms: Option<String>,
    /// Leave one fault family out of `--arms study` (its kind, preset and edits), for an
    /// out-of-distribution test.
    #[arg(long, value_enum, value_name = "FAMILY")]
    pub leave_out: Option<Family>,
    /// Condition the flow network on the fault context c (its state: the observation, then
    /// c): `true` (the arm's true c), `noisy:SIGMA` (plus Gaussian noise of std SIGMA per
    /// episode and per step), `robust` (always the healthy c: the same network without the
    /// context), or `none` (unconditioned). Needs --observed-parent. Also for td3, ddpg and
    /// sac: c appended to the actor's and the critics' observation.
    #[arg(long, value_name = "none|true|noisy:SIGMA|robust")]
    pub context: Option<String>,
}

/// Run settings every algorithm shares.
#[derive(Clone, Debug)]
pub struct Common {
    /// Env name (fault spec).
    pub env: String,
    /// Seed.
    pub seed: u64,
    /// Env steps (None: preset default).
    pub steps: Option<u64>,
    /// Evaluate every this many steps (None: preset default).
    pub eval_every: Option<u64>,
    /// Episodes per evaluation (None: preset default).
    pub eval_episodes: Option<usize>,
    /// Seed of the evaluation episodes (None: the default, [`crate::eval::EVAL_SEED`]).
    pub eval_seed: Option<u64>,
    /// Fresh episodes of the evaluation at the end (None: the default, 0).
    pub final_episodes: Option<usize>,
}

/// Resolves flags over `--preset`, or without one over `base` (`adapt`: the source run's
/// config, so a fresh learner has the source's hyperparameters), or over `device`.
pub fn config(
    common: &Common,
    a: &CfnArgs,
    base: Option<&CfnConfig>,
    transfer: Transfer,
    from: Option<String>,
) -> Result<CfnConfig> {
    let mut c = match (a.preset.as_deref(), base) {
        (Some(p), _) => CfnConfig::preset(p)?,
        (None, Some(b)) => b.clone(),
        (None, None) => CfnConfig::device(),
    };
    c.env = common.env.clone();
    c.seed = common.seed;
    macro_rules! set {
        ($($field:ident).+ = $v:expr) => {
            if let Some(v) = $v {
                c.$($field).+ = v;
            }
        };
    }
    set!(steps = common.steps);
    set!(eval_every = common.eval_every);
    set!(eval_episodes = common.eval_episodes);
    set!(eval_seed = common.eval_seed);
    set!(final_episodes = common.final_episodes);
    set!(hidden = a.hidden);
    set!(step.flow_actions = a.flow_actions);
    set!(explore_candidates = a.explore_candidates);
    set!(eval_candidates = a.eval_candidates);
    set!(batch_episodes = a.batch_episodes);
    set!(buffer_episodes = a.buffer_episodes);
    set!(update_every = a.update_every);
    set!(warmup_episodes = a.warmup_episodes);
    set!(retrieval_every = a.retrieval_every);
    set!(step.flow_adam.lr = a.flow_lr);
    set!(step.retrieval_adam.lr = a.retrieval_lr);
    set!(pretrain_steps = a.pretrain_steps);
    set!(step.form.step_beta = a.step_beta);
    set!(step.form.flow_scale = a.flow_scale);
    set!(checkpoint_episodes = a.checkpoint_episodes);
    set!(ema = a.ema);
    c.step.form.log_flow |= a.log_flow;
    c.step.form.residual |= a.residual;
    c.step.form.observed_parent |= a.observed_parent;
    c.step.form.time_feature |= a.time_feature;
    if a.clip_norm.is_some() {
        c.step.flow_adam.clip_norm = a.clip_norm;
    }
    if let Some(t) = &a.terminal_reward {
        c.step.form.terminal_beta = parse_terminal(t)?;
    }
    if c.step.form.terminal_beta > 0.0 {
        // R = exp(β·r) needs no shift.
        c.step.reward_shift = 0.0;
    }
    if from.is_some() && a.arms.is_none() {
        // Stage 3 adapts to its fault, not to the source's distribution.
        c.arms = None;
    }
    if let Some(arms) = &a.arms {
        c.arms = ArmDistribution::parse(arms, a.leave_out)?;
    } else if let Some(l) = a.leave_out {
        match &mut c.arms {
            Some(ArmDistribution::Study { leave_out }) => *leave_out = Some(l),
            _ => anyhow::bail!("--leave-out needs --arms study"),
        }
    }
    if let Some(x) = &a.context {
        c.context = ContextFeed::parse(x)?;
    }
    c.transfer = transfer;
    c.from = from;
    if c.from.is_some() && transfer != Transfer::None {
        c.pretrain_steps = 0;
        // Stage 3 starts updating as soon as a minibatch can be drawn.
        if a.warmup_episodes.is_none() {
            c.warmup_episodes = match transfer {
                Transfer::ParamsBuffer => 0,
                Transfer::Params => 1,
                Transfer::None => c.warmup_episodes,
            };
        }
    }
    Ok(c)
}

/// `--hidden` of `faultflow train` for a CFlowNet run (the flag the baselines share as a
/// list): one width for both networks.
pub fn hidden_flag(h: Option<&str>) -> Result<Option<usize>> {
    h.map(|h| {
        h.trim()
            .parse::<usize>()
            .map_err(|_| anyhow::anyhow!("--hidden for cfn is one width, e.g. 32 (got {h:?})"))
    })
    .transpose()
}

/// The CFlowNet run `cfg` (resolved by [`config`] from the flags `a`) of `faultflow train`
/// or `faultflow adapt`, into `out`; prints its summary.
pub fn run(
    cfg: &CfnConfig,
    a: &CfnArgs,
    out: &std::path::Path,
    resume: bool,
    quiet: bool,
) -> Result<()> {
    train(
        cfg,
        &RunOptions {
            out: out.to_path_buf(),
            resume,
            quiet,
            retrieval: a.retrieval.clone(),
        },
    )?
    .print();
    Ok(())
}
