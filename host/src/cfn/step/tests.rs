//! The batched step against the core's fine-tuner and against finite differences.

use super::*;
use faultflow_core::finetune::{FineTuneConfig, FineTuner};
use faultflow_core::replay::{EpisodeHandle, Replay};
use rand_core::Rng;

const LEN: usize = 6;
type Ring<const S: usize = OBS> = Replay<f32, S, ACT, LEN, 6>;

fn ring<const S: usize>(rng: &mut SplitMix64) -> Box<Ring<S>> {
    let mut r = Box::new(Ring::<S>::new());
    for _ in 0..6 {
        let mut ep = Episode::<f32, S, ACT, LEN>::zeroed();
        ep.first_obs = core::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32);
        for t in 0..LEN {
            ep.next_obs[t] = core::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32);
            ep.actions[t] = core::array::from_fn(|_| rng.uniform(-1.0, 1.0) as f32);
            ep.rewards[t] = -rng.uniform(0.0, 0.4) as f32;
        }
        r.push_episode(&ep).unwrap();
    }
    r
}

/// The batched step computes the core's per-sample step: same loss, same gradients,
/// same updated weights, within f32 rounding, in the reference form and in every
/// extension (the core's `FlowForm` is the host's `StepConfig::form`).
#[test]
fn matches_the_core_fine_tuner() {
    let reference = StepConfig::reference(5, 1e-3, 1e-3);
    let mut softplus_ext = reference;
    softplus_ext.form.step_beta = 2.0;
    softplus_ext.form.terminal_beta = 3.0;
    softplus_ext.form.flow_scale = 2.0;
    let mut log = reference;
    log.form.log_flow = true;
    let mut log_steps = log;
    log_steps.form.step_beta = 5.0;
    log_steps.form.terminal_beta = 10.0;
    let mut log_residual = log_steps;
    log_residual.form.residual = true;
    log_residual.form.observed_parent = true;
    log_residual.form.time_feature = true;
    let mut log_residual_retrieved = log_residual;
    log_residual_retrieved.form.observed_parent = false;
    for cfg in [
        reference,
        softplus_ext,
        log,
        log_steps,
        log_residual,
        log_residual_retrieved,
    ] {
        matches_the_core_in(cfg);
    }
}

fn matches_the_core_in(cfg: StepConfig) {
    // One tile for the whole minibatch, and one state per tile (18 tiles in 4 parts).
    matches_the_core_tiled::<OBS>(cfg, TILE_VALUES);
    matches_the_core_tiled::<OBS>(cfg, 1);
    // A conditioned state (the observation, then the context): the dense reward still reads
    // the observation's fingertip − target vector, as the core's does.
    matches_the_core_tiled::<{ faultflow_core::context::CONDITIONED_STATE }>(cfg, TILE_VALUES);
}

fn matches_the_core_tiled<const S: usize>(cfg: StepConfig, tile_values: usize) {
    let form = cfg.form;
    let mut rng = SplitMix64::new(1);
    let ring = ring::<S>(&mut rng);
    let mut flow = Box::new(FlowNet::<f32, S, ACT, 16>::zeroed());
    let mut retr = Box::new(RetrievalNet::<f32, S, ACT, 16>::zeroed());
    flow.init(&mut rng);
    retr.init(&mut rng);

    let mut core_cfg = FineTuneConfig::<f32, ACT>::new();
    core_cfg.form = form;
    core_cfg.flow_adam.lr = 1e-3;
    core_cfg.retrieval_adam.lr = 1e-3;
    let mut tuner = Box::new(FineTuner::<f32, S, ACT, 16, 16, LEN, 3, 5>::new());
    let (mut f1, mut r1) = (flow.clone(), retr.clone());
    let s1 = tuner
        .step(&core_cfg, &mut f1, &mut r1, &ring, &mut SplitMix64::new(9))
        .unwrap();

    // Same minibatch and seed as FineTuner::begin draws them.
    let mut step_rng = SplitMix64::new(9);
    let mut handles = [EpisodeHandle::NONE; 3];
    ring.sample_batch(&mut step_rng, &mut handles).unwrap();
    let seed = SplitMix64::new(step_rng.next_u64());
    let batch: Vec<_> = handles.iter().map(|h| ring.episode(*h).unwrap()).collect();
    let mut bt = BatchedTuner::<S, ACT, 16>::new();
    bt.tile_values = tile_values;
    let (mut f2, mut r2) = (flow.clone(), retr.clone());
    let s2 = bt.step(&cfg, &mut f2, &mut r2, &batch, seed).unwrap();

    let close = |a: f64, b: f64, tol: f64| (a - b).abs() <= tol * a.abs().max(b.abs()).max(1e-30);
    assert!(
        close(s1.flow_loss as f64, s2.flow_loss, 1e-4),
        "{form}: {} vs {}",
        s1.flow_loss,
        s2.flow_loss
    );
    assert!(close(s1.retrieval_loss as f64, s2.retrieval_loss, 1e-4));
    let cmp = |a: &dyn Fn(usize) -> Option<f32>,
               b: &dyn Fn(usize) -> Option<f32>,
               n: usize,
               what: &str| {
        let mut num = 0.0f64;
        let mut den = 0.0f64;
        for i in 0..n {
            let (x, y) = (a(i).unwrap() as f64, b(i).unwrap() as f64);
            num += (x - y).powi(2);
            den += x * x;
        }
        let rel = (num / den).sqrt();
        assert!(rel < 1e-4, "{form}: {what}: relative difference {rel:e}");
    };
    let n = tuner.flow_grad().param_count();
    cmp(
        &|i| tuner.flow_grad().get(i),
        &|i| bt.flow_grad().get(i),
        n,
        "flow gradient",
    );
    let n = tuner.retrieval_grad().param_count();
    cmp(
        &|i| tuner.retrieval_grad().get(i),
        &|i| bt.retrieval_grad().get(i),
        n,
        "retrieval gradient",
    );
    let n = f1.param_count();
    cmp(&|i| f1.get(i), &|i| f2.get(i), n, "updated flow weights");
    assert_ne!(f1, flow);
}

#[test]
fn step_reward_weights_change_the_loss_only_when_enabled() {
    let mut rng = SplitMix64::new(2);
    let ring = ring::<OBS>(&mut rng);
    let mut flow = Box::new(FlowNet::<f32, OBS, ACT, 8>::zeroed());
    let mut retr = Box::new(RetrievalNet::<f32, OBS, ACT, 8>::zeroed());
    flow.init(&mut rng);
    retr.init(&mut rng);
    let batch: Vec<_> = (0..2).map(|i| ring.get(i).unwrap()).collect();
    let mut cfg = StepConfig::reference(3, 0.0, 0.0);
    let mut bt = BatchedTuner::<OBS, ACT, 8>::new();
    let (mut f, mut r) = (flow.clone(), retr.clone());
    let a = bt
        .step(&cfg, &mut f, &mut r, &batch, SplitMix64::new(3))
        .unwrap();
    cfg.form.step_beta = 1.0;
    let b = bt
        .step(&cfg, &mut f, &mut r, &batch, SplitMix64::new(3))
        .unwrap();
    assert_ne!(a.flow_loss, b.flow_loss);
    assert!(transition_reward(&[0.0; OBS], &[0.0, 0.0]) == 0.0);
    let mut p = [0.0; OBS];
    p[8] = 0.3;
    p[9] = 0.4;
    assert!((transition_reward(&p, &[1.0, 0.0]) + 1.5).abs() < 1e-6);
}

/// Loss and flow gradient of one step, weights unchanged (learning rates 0).
fn loss_and_grad(
    cfg: &StepConfig,
    flow: &FlowNet<f32, OBS, ACT, 8>,
    retr: &RetrievalNet<f32, OBS, ACT, 8>,
    batch: &[&Episode<f32, OBS, ACT, LEN>],
) -> (f64, FlowNet<f32, OBS, ACT, 8>) {
    let mut bt = BatchedTuner::<OBS, ACT, 8>::new();
    let (mut f, mut r) = (flow.clone(), retr.clone());
    let s = bt
        .step(cfg, &mut f, &mut r, batch, SplitMix64::new(5))
        .unwrap();
    (s.flow_loss, bt.flow_grad().clone())
}

/// The extensions' gradients (step rewards, log flows, residual form, observed parent)
/// against central finite differences of their loss, in every combination.
#[test]
fn log_flow_gradients_match_finite_differences() {
    let mut rng = SplitMix64::new(4);
    let ring = ring::<OBS>(&mut rng);
    let mut flow = Box::new(FlowNet::<f32, OBS, ACT, 8>::zeroed());
    let mut retr = Box::new(RetrievalNet::<f32, OBS, ACT, 8>::zeroed());
    flow.init(&mut rng);
    retr.init(&mut rng);
    // Nonzero biases: with zero ones, a row whose ReLUs are all off puts the next layer
    // exactly on its kink, where a central difference sees half the derivative.
    for i in 0..flow.param_count() {
        let w = flow.get(i).unwrap();
        flow.set(i, w + 0.1 * rng.uniform(-1.0, 1.0) as f32);
    }
    let batch: Vec<_> = (0..2).map(|i| ring.get(i).unwrap()).collect();
    for (log, residual, observed, beta) in [
        (false, false, false, 2.0),
        (true, false, false, 0.0),
        (true, false, false, 2.0),
        (true, true, false, 2.0),
        (true, true, true, 2.0),
        (true, false, true, 0.0),
    ] {
        let mut cfg = StepConfig::reference(3, 0.0, 0.0);
        cfg.form.log_flow = log;
        cfg.form.residual = residual;
        cfg.form.observed_parent = observed;
        cfg.form.step_beta = beta;
        cfg.form.terminal_beta = 2.0;
        cfg.train_retrieval = false;
        let (loss, grad) = loss_and_grad(&cfg, &flow, &retr, &batch);
        assert!(loss > 0.0);
        // Directional derivatives (along the gradient and three random unit directions):
        // a whole-vector step moves the loss far above its f32 rounding, which
        // per-coordinate differences of small entries do not.
        let n = grad.param_count();
        let gv: Vec<f64> = (0..n).map(|i| grad.get(i).unwrap() as f64).collect();
        let gnorm = gv.iter().map(|x| x * x).sum::<f64>().sqrt();
        assert!(gnorm > 0.0);
        let mut dirs = vec![gv.iter().map(|x| x / gnorm).collect::<Vec<_>>()];
        for _ in 0..3 {
            let d: Vec<f64> = (0..n).map(|_| rng.uniform(-1.0, 1.0)).collect();
            let dn = d.iter().map(|x| x * x).sum::<f64>().sqrt();
            dirs.push(d.iter().map(|x| x / dn).collect());
        }
        for (k, d) in dirs.iter().enumerate() {
            let h = 1e-2;
            let shifted = |sign: f64| {
                let mut f = flow.clone();
                for (i, di) in d.iter().enumerate() {
                    f.set(i, (flow.get(i).unwrap() as f64 + sign * h * di) as f32);
                }
                loss_and_grad(&cfg, &f, &retr, &batch).0
            };
            let fd = (shifted(1.0) - shifted(-1.0)) / (2.0 * h);
            let g: f64 = gv.iter().zip(d).map(|(a, b)| a * b).sum();
            assert!(
                (fd - g).abs() <= 1e-2 * gnorm,
                "log {log} residual {residual} observed {observed} β {beta}, direction {k}: \
                 analytic {g}, finite difference {fd} (|∇| {gnorm})"
            );
        }
    }
}

/// The flow update's tiles are shared out by the minibatch's size alone and their gradients
/// summed in a fixed order: the same bits on one thread as on several.
#[test]
fn threads_do_not_change_the_numbers() {
    let mut rng = SplitMix64::new(6);
    let ring = ring::<OBS>(&mut rng);
    let mut flow = Box::new(FlowNet::<f32, OBS, ACT, 16>::zeroed());
    let mut retr = Box::new(RetrievalNet::<f32, OBS, ACT, 16>::zeroed());
    flow.init(&mut rng);
    retr.init(&mut rng);
    let batch: Vec<_> = (0..6).map(|i| ring.get(i % 4).unwrap()).collect();
    let mut cfg = StepConfig::reference(5, 1e-3, 1e-3);
    cfg.form.log_flow = true;
    let run = |threads: usize| {
        let mut bt = BatchedTuner::<OBS, ACT, 16>::new();
        bt.tile_values = 16 * 12 * 2;
        bt.threads = threads;
        let (mut f, mut r) = (flow.clone(), retr.clone());
        let s = bt
            .step(&cfg, &mut f, &mut r, &batch, SplitMix64::new(7))
            .unwrap();
        (s, f, bt.flow_grad().clone())
    };
    let (s1, f1, g1) = run(1);
    let (s2, f2, g2) = run(2);
    assert!(s1.flow_loss > 0.0);
    assert_eq!(s1, s2);
    assert_eq!(g1, g2);
    assert_eq!(f1, f2);
}

/// One share below four tiles, two from four (both cores busy on a small network's update),
/// then one per four tiles up to eight.
#[test]
fn shares_of_an_update() {
    let got: Vec<usize> = [1, 3, 4, 7, 8, 11, 12, 31, 32, 1000]
        .iter()
        .map(|&t| super::parts_of(t))
        .collect();
    assert_eq!(got, [1, 1, 2, 2, 2, 2, 3, 7, 8, 8]);
}

/// Two shares get the same number of tiles, and every state is in a tile.
#[test]
fn tiles_of_two_shares_are_even() {
    // H 32, 8 episodes of 50: 60 states per tile would give 7 tiles, 4 against 3.
    assert_eq!(super::tiling(400, 60), (50, 8, 2));
    assert_eq!(super::tiling(400, 50), (50, 8, 2));
    // Layouts of one share, or of three and more, are left as they were.
    assert_eq!(super::tiling(100, 60), (60, 2, 1));
    assert_eq!(super::tiling(800, 30), (30, 27, 6));
    for n in 1..300 {
        for max in 1..40 {
            let (per, tiles, parts) = super::tiling(n, max);
            assert!(
                per <= max && per * tiles >= n && per * (tiles - 1) < n,
                "{n} {max}"
            );
            let before = n.div_ceil(max);
            assert_eq!(parts, super::parts_of(before));
            if parts != 2 || before.is_multiple_of(2) {
                assert_eq!((per, tiles), (max, before));
            }
        }
    }
}
