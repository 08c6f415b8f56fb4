//! Finite-difference checks of every gradient in `faultflow-core`, in `f64` through the same
//! generic code the device runs in `f32`.
//!
//! Each check compares the analytic gradient `g` with central differences `d` (step 1e-6) and
//! requires `‖g − d‖ / ‖d‖ ≤ 1e-3` overall and, per component, `|g − d| ≤ 1e-3·max(|g|, |d|)`
//! once the component is not negligible (`> 1e-7·‖d‖∞`). ReLU kinks are the only source of
//! disagreement; with random inputs and this step they are essentially never crossed.

use faultflow_core::FlowForm;
use faultflow_core::finetune::{FineTuneConfig, FineTuner};
use faultflow_core::nn::{
    Dense, FlowNet, FlowTrace, Params, RetrievalNet, RetrievalTrace, SplitDense,
};
use faultflow_core::replay::{Episode, Replay};
use faultflow_core::{AdamConfig, SplitMix64};

const STEP: f64 = 1e-6;

fn rand_vec<const N: usize>(rng: &mut SplitMix64, scale: f64) -> [f64; N] {
    core::array::from_fn(|_| rng.uniform(-scale, scale))
}

/// Compares `grad` with central differences of `loss` over every scalar of `params`.
fn check<P: Params<f64>>(what: &str, params: &mut P, grad: &P, mut loss: impl FnMut(&P) -> f64) {
    let n = params.param_count();
    assert_eq!(n, grad.param_count());
    let mut num = vec![0.0; n];
    for (i, d) in num.iter_mut().enumerate() {
        let x = params.get(i).expect("index in range");
        params.set(i, x + STEP);
        let up = loss(params);
        params.set(i, x - STEP);
        let down = loss(params);
        params.set(i, x);
        *d = (up - down) / (2.0 * STEP);
    }
    let ana: Vec<f64> = (0..n)
        .map(|i| grad.get(i).expect("index in range"))
        .collect();
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let diff: Vec<f64> = ana.iter().zip(&num).map(|(a, b)| a - b).collect();
    let rel = norm(&diff) / norm(&num).max(1e-300);
    let big = num.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    assert!(
        big > 0.0,
        "{what}: gradient is identically zero, the check would be vacuous"
    );
    let mut worst = 0.0f64;
    for (i, (a, d)) in ana.iter().zip(&num).enumerate() {
        let scale = a.abs().max(d.abs());
        if scale > 1e-7 * big {
            let r = (a - d).abs() / scale;
            worst = worst.max(r);
            assert!(
                r <= 1e-3,
                "{what}: parameter {i}: analytic {a:e}, numeric {d:e}"
            );
        }
    }
    println!(
        "{what}: {n} parameters, relative error {rel:.2e} overall, {worst:.2e} worst component"
    );
    assert!(rel <= 1e-3, "{what}: relative error {rel:e}");
}

#[test]
fn dense_layer() {
    let mut rng = SplitMix64::new(1);
    let mut layer = Dense::<f64, 5, 4>::zeroed();
    layer.init(&mut rng);
    let x: [f64; 5] = rand_vec(&mut rng, 1.0);
    let c: [f64; 4] = rand_vec(&mut rng, 1.0);
    let loss = |l: &Dense<f64, 5, 4>| {
        let mut y = [0.0; 4];
        l.forward(&x, &mut y);
        y.iter().zip(&c).map(|(y, c)| c * y * y).sum::<f64>()
    };
    let mut y = [0.0; 4];
    layer.forward(&x, &mut y);
    let dy: [f64; 4] = core::array::from_fn(|o| 2.0 * c[o] * y[o]);
    let mut grad = Dense::zeroed();
    layer.backward(&x, &dy, &mut grad);
    check("dense weights", &mut layer, &grad, loss);

    // Input gradient, against differences in x.
    let mut dx = [0.0; 5];
    layer.backward_input(&dy, &mut dx);
    for i in 0..5 {
        let f = |xi: f64| {
            let mut xx = x;
            xx[i] = xi;
            let mut y = [0.0; 4];
            layer.forward(&xx, &mut y);
            y.iter().zip(&c).map(|(y, c)| c * y * y).sum::<f64>()
        };
        let d = (f(x[i] + STEP) - f(x[i] - STEP)) / (2.0 * STEP);
        assert!(
            (dx[i] - d).abs() <= 1e-6 * d.abs().max(1.0),
            "dx[{i}]: {} vs {d}",
            dx[i]
        );
    }
}

#[test]
fn split_first_layer() {
    let mut rng = SplitMix64::new(2);
    let mut layer = SplitDense::<f64, 4, 2, 6>::zeroed();
    layer.init(&mut rng);
    let s: [f64; 4] = rand_vec(&mut rng, 1.0);
    let a: [f64; 2] = rand_vec(&mut rng, 1.0);
    let c: [f64; 6] = rand_vec(&mut rng, 1.0);
    let loss = |l: &SplitDense<f64, 4, 2, 6>| {
        let mut y = [0.0; 6];
        l.forward(&s, &a, &mut y);
        y.iter().zip(&c).map(|(y, c)| c * y.powi(3)).sum::<f64>()
    };
    let mut y = [0.0; 6];
    layer.forward(&s, &a, &mut y);
    // Split and joint forward agree: state part once, then the action columns.
    let mut y2 = [0.0; 6];
    layer.state_part(&s, &mut y2);
    layer.add_action(&a, &mut y2);
    assert_eq!(y, y2);
    let dy: [f64; 6] = core::array::from_fn(|o| 3.0 * c[o] * y[o] * y[o]);
    let mut grad = SplitDense::zeroed();
    layer.backward(&s, &a, &dy, &mut grad);
    check("split first layer", &mut layer, &grad, loss);
}

#[test]
fn flow_network() {
    let mut rng = SplitMix64::new(3);
    let mut net = FlowNet::<f64, 5, 2, 8>::zeroed();
    net.init(&mut rng);
    let s: [f64; 5] = rand_vec(&mut rng, 1.0);
    let acts: [[f64; 2]; 3] = core::array::from_fn(|_| rand_vec(&mut rng, 1.0));
    let w = [0.7, -1.3, 0.4];
    // L = ln(1 + Σ_j w_j F(s, a_j)): several actions sharing one state, as the outflow does.
    let loss = |n: &FlowNet<f64, 5, 2, 8>| {
        let mut tr = FlowTrace::new();
        let sum: f64 = acts
            .iter()
            .zip(&w)
            .map(|(a, w)| w * n.forward(&s, a, &mut tr))
            .sum();
        (1.0 + sum * sum).ln()
    };
    let mut tr = FlowTrace::new();
    let sum: f64 = acts
        .iter()
        .zip(&w)
        .map(|(a, w)| w * net.forward(&s, a, &mut tr))
        .sum();
    let dsum = 2.0 * sum / (1.0 + sum * sum);

    // Shared-state path.
    let mut grad = FlowNet::zeroed();
    let mut sp = [0.0; 8];
    let mut sg = [0.0; 8];
    net.state_part(&s, &mut sp);
    for (a, wj) in acts.iter().zip(&w) {
        let f = net.forward_from_state_part(&sp, a, &mut tr);
        assert_eq!(
            f,
            net.forward(&s, a, &mut FlowTrace::new()),
            "split forward differs"
        );
        net.forward_from_state_part(&sp, a, &mut tr);
        net.backward_shared_state(a, &tr, dsum * wj, &mut grad, &mut sg);
    }
    net.finish_shared_state(&s, &sg, &mut grad);

    // Plain per-pair path gives the same gradient.
    let mut grad2 = FlowNet::zeroed();
    for (a, wj) in acts.iter().zip(&w) {
        net.forward(&s, a, &mut tr);
        net.backward(&s, a, &tr, dsum * wj, &mut grad2);
    }
    for i in 0..grad.param_count() {
        let (g1, g2) = (grad.get(i).unwrap(), grad2.get(i).unwrap());
        assert!(
            (g1 - g2).abs() <= 1e-12 * g1.abs().max(1.0),
            "paths differ at {i}"
        );
    }
    // F ≥ 0 everywhere (softplus output).
    assert!(acts.iter().all(|a| net.forward(&s, a, &mut tr) >= 0.0));
    check("flow network", &mut net, &grad, loss);
}

#[test]
fn retrieval_network() {
    let mut rng = SplitMix64::new(4);
    let mut net = RetrievalNet::<f64, 5, 2, 7>::zeroed();
    net.init(&mut rng);
    let s_next: [f64; 5] = rand_vec(&mut rng, 1.0);
    let a: [f64; 2] = rand_vec(&mut rng, 1.0);
    let target: [f64; 5] = rand_vec(&mut rng, 1.0);
    let loss = |n: &RetrievalNet<f64, 5, 2, 7>| {
        let mut tr = RetrievalTrace::new();
        n.forward(&s_next, &a, &mut tr);
        tr.out
            .iter()
            .zip(&target)
            .map(|(o, t)| (o - t) * (o - t))
            .sum::<f64>()
    };
    let mut tr = RetrievalTrace::new();
    net.forward(&s_next, &a, &mut tr);
    let d: [f64; 5] = core::array::from_fn(|i| 2.0 * (tr.out[i] - target[i]));
    let mut grad = RetrievalNet::zeroed();
    net.backward(&s_next, &a, &mut tr, &d, &mut grad);
    check("retrieval network", &mut net, &grad, loss);
}

// The full flow-matching step on a small configuration: S 3, A 2, H 8, episodes of 4 steps,
// minibatch of 2, K 3 uniform actions per state.
type Tuner = FineTuner<f64, 3, 2, 8, 8, 4, 2, 3>;
type Ring = Replay<f64, 3, 2, 4, 5>;

fn small_ring(rng: &mut SplitMix64) -> Ring {
    let mut ring = Ring::new();
    for _ in 0..5 {
        let mut ep = Episode::<f64, 3, 2, 4>::zeroed();
        ep.first_obs = rand_vec(rng, 1.0);
        for t in 0..4 {
            ep.next_obs[t] = rand_vec(rng, 1.0);
            ep.actions[t] = rand_vec(rng, 1.0);
            ep.rewards[t] = -rng.uniform(0.0, 0.5);
        }
        ring.push_episode(&ep).unwrap();
    }
    ring
}

/// The small ring and both networks, initialised from one seeded stream.
fn fixture(seed: u64) -> (Ring, FlowNet<f64, 3, 2, 8>, RetrievalNet<f64, 3, 2, 8>) {
    let mut rng = SplitMix64::new(seed);
    let ring = small_ring(&mut rng);
    let mut flow = FlowNet::zeroed();
    flow.init(&mut rng);
    let mut retr = RetrievalNet::zeroed();
    retr.init(&mut rng);
    (ring, flow, retr)
}

/// Runs one step with learning rate 0 (the networks stay put) and returns the tuner.
fn step_at(
    flow: &FlowNet<f64, 3, 2, 8>,
    retr: &RetrievalNet<f64, 3, 2, 8>,
    ring: &Ring,
) -> Box<Tuner> {
    step_in(FlowForm::REFERENCE, flow, retr, ring)
}

/// [`step_at`] in a flow form.
fn step_in(
    form: FlowForm,
    flow: &FlowNet<f64, 3, 2, 8>,
    retr: &RetrievalNet<f64, 3, 2, 8>,
    ring: &Ring,
) -> Box<Tuner> {
    let mut cfg = FineTuneConfig::<f64, 2>::new();
    cfg.form = form;
    cfg.flow_adam = AdamConfig {
        lr: 0.0,
        ..AdamConfig::DEFAULT
    };
    cfg.retrieval_adam = cfg.flow_adam;
    let mut tuner = Box::new(Tuner::new());
    let (mut f, mut r) = (flow.clone(), retr.clone());
    tuner
        .step(&cfg, &mut f, &mut r, ring, &mut SplitMix64::new(99))
        .unwrap();
    assert_eq!(&f, flow, "lr 0 must not move the weights");
    tuner
}

#[test]
fn flow_matching_loss() {
    let (ring, mut flow, mut retr) = fixture(5);
    let tuner = step_at(&flow, &retr, &ring);
    let (flow_loss, retr_loss) = tuner.losses();
    assert!(flow_loss > 0.0 && retr_loss > 0.0);
    let grad = tuner.flow_grad().clone();
    check("flow-matching loss", &mut flow, &grad, |f| {
        step_at(f, &retr, &ring).losses().0
    });
    let rgrad = tuner.retrieval_grad().clone();
    check("retrieval MSE", &mut retr, &rgrad, |r| {
        step_at(&flow, r, &ring).losses().1
    });
}

/// The gradient of every flow form's loss (step rewards, exponential terminal reward, flow
/// scale, log flows, residual, observed parent) against finite differences.
#[test]
fn flow_matching_loss_in_every_form() {
    let mut softplus_ext = FlowForm::REFERENCE;
    softplus_ext.step_beta = 2.0;
    softplus_ext.terminal_beta = 3.0;
    softplus_ext.flow_scale = 2.0;
    let mut log = FlowForm::REFERENCE;
    log.log_flow = true;
    let mut log_steps = log;
    log_steps.step_beta = 4.0;
    log_steps.terminal_beta = 5.0;
    let mut residual_retrieved = FlowForm::LOG_RESIDUAL;
    residual_retrieved.observed_parent = false;
    // `check` restores every weight it perturbs, so one set of networks serves every form.
    let (ring, mut flow, retr) = fixture(15);
    for form in [
        softplus_ext,
        log,
        log_steps,
        FlowForm::LOG_RESIDUAL,
        residual_retrieved,
    ] {
        let tuner = step_in(form, &flow, &retr, &ring);
        assert!(tuner.losses().0 > 0.0, "{form}");
        let grad = tuner.flow_grad().clone();
        let what = std::format!("flow-matching loss, {form}");
        check(&what, &mut flow, &grad, |f| {
            step_in(form, f, &retr, &ring).losses().0
        });
    }
    // The forms differ in their loss.
    let l = |f| step_in(f, &flow, &retr, &ring).losses().0;
    assert_ne!(l(FlowForm::REFERENCE), l(softplus_ext));
    assert_ne!(l(log), l(log_steps));
    assert_ne!(l(FlowForm::LOG_RESIDUAL), l(residual_retrieved));
}

/// The loss written out directly from its definition (module docs of `flow`), with the same
/// random draws, so the fine-tuner's bookkeeping (indexing of s_{t−1}, a_t, the terminal
/// target, λ = K + 1) is checked, not only its derivative.
#[test]
fn flow_matching_loss_matches_its_definition() {
    use faultflow_core::sampler::ActionBox;
    let (ring, flow, retr) = fixture(6);
    let tuner = step_at(&flow, &retr, &ring);

    // Replay the tuner's draws: batch from the step rng, then per-state forks of its seed.
    let mut step_rng = SplitMix64::new(99);
    let mut handles = [Default::default(); 2];
    ring.sample_batch(&mut step_rng, &mut handles).unwrap();
    let seed = SplitMix64::new(rand_core::Rng::next_u64(&mut step_rng));
    let boxa = ActionBox::<f64, 2>::uniform(-1.0, 1.0);
    let mut tr = FlowTrace::new();
    let mut rt = RetrievalTrace::new();
    let (len, k) = (4usize, 3usize);
    let mut loss = 0.0;
    for (b, h) in handles.iter().enumerate() {
        let ep = ring.episode(*h).unwrap();
        for t in 1..=len {
            let mut r = seed.fork((b * (len + 1) + t) as u64);
            let s = ep.state(t).unwrap();
            let mut sum_in =
                flow.forward(ep.state(t - 1).unwrap(), ep.action(t - 1).unwrap(), &mut tr);
            let mut us = [[0.0; 2]; 3];
            for u in us.iter_mut() {
                boxa.draw(&mut r, u);
            }
            for u in &us {
                retr.forward(s, u, &mut rt);
                sum_in += flow.forward(&rt.out, u, &mut tr);
            }
            let inflow = sum_in.ln_1p();
            let other = if t == len {
                let big_r = (1.0 + ep.rewards[len - 1]).max(0.0);
                ((k + 1) as f64 * big_r).ln_1p()
            } else {
                let mut sum_out = flow.forward(s, ep.action(t).unwrap(), &mut tr);
                for _ in 0..k {
                    let mut v = [0.0; 2];
                    boxa.draw(&mut r, &mut v);
                    sum_out += flow.forward(s, &v, &mut tr);
                }
                sum_out.ln_1p()
            };
            loss += (inflow - other).powi(2) / 2.0;
        }
    }
    let got = tuner.losses().0;
    assert!(
        (got - loss).abs() <= 1e-12 * loss,
        "tuner {got}, definition {loss}"
    );
}

/// Slicing a step changes nothing: a step run in many small slices leaves bit-identical
/// weights to one run whole.
#[test]
fn slicing_does_not_change_the_result() {
    let (ring, flow, retr) = fixture(7);
    let cfg = FineTuneConfig::<f64, 2>::new();

    let (mut f1, mut r1) = (flow.clone(), retr.clone());
    let mut whole = Box::new(Tuner::new());
    let s1 = whole
        .step(&cfg, &mut f1, &mut r1, &ring, &mut SplitMix64::new(3))
        .unwrap();

    let (mut f2, mut r2) = (flow.clone(), retr.clone());
    let mut sliced = Box::new(Tuner::new());
    sliced.begin(&cfg, &ring, &mut SplitMix64::new(3)).unwrap();
    let mut slices = 0;
    let s2 = loop {
        slices += 1;
        match sliced.run_slice(&cfg, &mut f2, &mut r2, &ring, 1).unwrap() {
            faultflow_core::SliceOutcome::Done(s) => break s,
            faultflow_core::SliceOutcome::Running { done, total } => assert!(done < total),
        }
    };
    assert_eq!(
        slices,
        Tuner::UNITS,
        "a budget of 1 FLOP runs one unit per slice"
    );
    assert_eq!(f1, f2);
    assert_eq!(r1, r2);
    assert_eq!(s1, s2);
    assert_ne!(f1, flow, "the step moved the weights");
    assert_eq!(
        s1.flop,
        Tuner::step_flop(true, true),
        "FLOP count is the documented one"
    );
}

/// Without a retrieval network (`HR = 0`) the observed-parent form trains the flow network
/// exactly as with one (it never reads it), costs no retrieval work, and a form that reads
/// retrieved parents is refused.
#[test]
fn no_retrieval_network_in_the_observed_parent_form() {
    type Bare = FineTuner<f64, 3, 2, 8, 0, 4, 2, 3>;
    let (ring, flow, retr) = fixture(21);
    let mut cfg = FineTuneConfig::<f64, 2>::new();
    cfg.form = FlowForm::LOG_RESIDUAL;
    let mut with = Box::new(Tuner::new());
    let (mut f1, mut r1) = (flow.clone(), retr.clone());
    cfg.train_retrieval = false;
    let s1 = with
        .step(&cfg, &mut f1, &mut r1, &ring, &mut SplitMix64::new(5))
        .unwrap();
    cfg.train_retrieval = true; // asked for, but there is nothing to train
    let mut bare = Box::new(Bare::new());
    let mut f2 = flow.clone();
    let mut none = RetrievalNet::<f64, 3, 2, 0>::zeroed();
    let s2 = bare
        .step(&cfg, &mut f2, &mut none, &ring, &mut SplitMix64::new(5))
        .unwrap();
    assert_eq!(f1, f2, "the same flow update");
    assert_ne!(f1, flow, "the step moved the weights");
    assert_eq!(s1.flop, s2.flop, "no retrieval work is counted either way");
    assert_eq!(s2.flop, Bare::step_flop_in(true, true, true));
    assert_eq!(s2.retrieval_loss, 0.0);
    cfg.form.observed_parent = false;
    assert_eq!(
        bare.step(&cfg, &mut f2, &mut none, &ring, &mut SplitMix64::new(5)),
        Err(faultflow_core::FineTuneError::InvalidConfig)
    );
}
