//! The streamed CFlowNet sampler: choice frequencies ∝ F, argmax, refusals.

use faultflow_core::SplitMix64;
use faultflow_core::nn::{FlowNet, FlowTrace};
use faultflow_core::sampler::{
    ActionBox, SampleMode, SamplerError, SamplerScratch, select_action, select_action_split,
};

type Net = FlowNet<f32, 3, 2, 8>;

fn net(seed: u64) -> Box<Net> {
    let mut n = Box::new(Net::zeroed());
    n.init(&mut SplitMix64::new(seed));
    // Spread the flows apart so the test distinguishes "∝ F" from "uniform".
    for w in n.l3.w[0].iter_mut() {
        *w *= 6.0;
    }
    n
}

/// The candidates a given candidate stream produces, and their flows.
fn candidates(n: &Net, s: &[f32; 3], m: usize, seed: u64) -> (Vec<[f32; 2]>, Vec<f64>) {
    let boxa = ActionBox::<f32, 2>::uniform(-1.0, 1.0);
    let mut rng = SplitMix64::new(seed);
    let mut tr = FlowTrace::new();
    let mut acts = Vec::new();
    let mut flows = Vec::new();
    for _ in 0..m {
        let mut a = [0.0; 2];
        boxa.draw(&mut rng, &mut a);
        flows.push(n.forward(s, &a, &mut tr) as f64);
        acts.push(a);
    }
    (acts, flows)
}

#[test]
fn proportional_frequencies_match_the_flows() {
    let n = net(1);
    let s = [0.3, -0.2, 0.5];
    let m = 6;
    let (acts, flows) = candidates(&n, &s, m, 42);
    let total: f64 = flows.iter().sum();
    let p: Vec<f64> = flows.iter().map(|f| f / total).collect();
    let pmax = p.iter().cloned().fold(0.0, f64::max);
    let pmin = p.iter().cloned().fold(1.0, f64::min);
    assert!(
        pmax > 2.0 * pmin,
        "flows too flat for a meaningful test: {p:?}"
    );

    let draws = 200_000u32;
    let mut counts = vec![0u32; m];
    let mut choice = SplitMix64::new(7);
    let mut scratch = SamplerScratch::new();
    let boxa = ActionBox::uniform(-1.0, 1.0);
    for _ in 0..draws {
        let sel = select_action_split(
            &faultflow_core::form::FlowForm::REFERENCE,
            &*n,
            &mut scratch,
            &s,
            &boxa,
            m as u32,
            SampleMode::Proportional,
            &mut SplitMix64::new(42),
            &mut choice,
        )
        .unwrap();
        assert_eq!(sel.action, acts[sel.index as usize]);
        counts[sel.index as usize] += 1;
    }
    // Each frequency within 5 binomial standard deviations (all six hold together with
    // probability > 0.99999), and a chi-square over the six cells below its 0.999 quantile
    // for 5 degrees of freedom (20.5).
    let mut chi2 = 0.0;
    for (c, pi) in counts.iter().zip(&p) {
        let expect = pi * draws as f64;
        let sd = (draws as f64 * pi * (1.0 - pi)).sqrt();
        assert!(
            (*c as f64 - expect).abs() < 5.0 * sd,
            "counts {counts:?}, p {p:?}"
        );
        chi2 += (*c as f64 - expect).powi(2) / expect;
    }
    println!("counts {counts:?}, expected p {p:?}, chi2 {chi2:.2}");
    assert!(chi2 < 20.5, "chi2 {chi2}");
}

#[test]
fn argmax_returns_the_best_candidate() {
    let n = net(2);
    let mut scratch = SamplerScratch::new();
    let boxa = ActionBox::uniform(-1.0, 1.0);
    for trial in 0..20u64 {
        let s = [0.1 * trial as f32, -0.3, 0.2];
        let (acts, flows) = candidates(&n, &s, 256, trial);
        let best = flows.iter().enumerate().fold(
            (0, f64::MIN),
            |b, (i, f)| if *f > b.1 { (i, *f) } else { b },
        );
        let sel = select_action_split(
            &faultflow_core::form::FlowForm::REFERENCE,
            &*n,
            &mut scratch,
            &s,
            &boxa,
            256,
            SampleMode::Argmax,
            &mut SplitMix64::new(trial),
            &mut SplitMix64::new(0),
        )
        .unwrap();
        assert_eq!(sel.index as usize, best.0);
        assert_eq!(sel.flow as f64, best.1);
        let total: f64 = flows.iter().sum();
        assert!((sel.total_flow as f64 - total).abs() < 1e-4 * total);
        // The flow-weighted mean, against its definition.
        for k in 0..2 {
            let mean: f64 = acts
                .iter()
                .zip(&flows)
                .map(|(a, f)| a[k] as f64 * f)
                .sum::<f64>()
                / total;
            assert!(
                (sel.mean[k] as f64 - mean).abs() < 1e-4,
                "{k}: {sel:?} vs {mean}"
            );
        }
    }
}

/// In the log form the mean weighs each candidate by `e^{ln F}` (a soft argmax), without
/// forming `e^{ln F}`: it stays finite where the exponentials overflow.
#[test]
fn the_log_form_mean_is_the_softmax_weighted_mean() {
    let n = net(4);
    let mut scratch = SamplerScratch::new();
    let boxa = ActionBox::uniform(-1.0, 1.0);
    let mut form = faultflow_core::form::FlowForm::REFERENCE;
    form.log_flow = true;
    for (trial, scale) in [(0u64, 1.0f32), (1, 200.0)] {
        form.step_beta = scale;
        let s = [0.2, -0.1, 0.3];
        let sel = select_action_split(
            &form,
            &*n,
            &mut scratch,
            &s,
            &boxa,
            64,
            SampleMode::Argmax,
            &mut SplitMix64::new(trial),
            &mut SplitMix64::new(0),
        )
        .unwrap();
        let mut rng = SplitMix64::new(trial);
        let mut tr = FlowTrace::new();
        let (mut us, mut acts) = (Vec::new(), Vec::new());
        for _ in 0..64 {
            let mut a = [0.0f32; 2];
            boxa.draw(&mut rng, &mut a);
            us.push(form.log_scale() as f64 * n.logit(&s, &a, &mut tr) as f64);
            acts.push(a);
        }
        let max = us.iter().cloned().fold(f64::MIN, f64::max);
        let w: Vec<f64> = us.iter().map(|u| (u - max).exp()).collect();
        let sum: f64 = w.iter().sum();
        for k in 0..2 {
            let mean: f64 = acts
                .iter()
                .zip(&w)
                .map(|(a, w)| a[k] as f64 * w)
                .sum::<f64>()
                / sum;
            assert!(sel.mean[k].is_finite());
            assert!(
                (sel.mean[k] as f64 - mean).abs() < 1e-3,
                "scale {scale}: {sel:?} vs {mean}"
            );
        }
    }
}

#[test]
fn actions_stay_in_the_box_and_runs_are_reproducible() {
    let n = net(3);
    let mut scratch = SamplerScratch::new();
    let boxa = ActionBox {
        lo: [-0.5, 0.0],
        hi: [0.25, 1.0],
    };
    let s = [0.0, 0.1, -0.1];
    let mut r1 = SplitMix64::new(5);
    let mut r2 = SplitMix64::new(5);
    for _ in 0..100 {
        let a = select_action(
            &*n,
            &mut scratch,
            &s,
            &boxa,
            32,
            SampleMode::Proportional,
            &mut r1,
        )
        .unwrap();
        let b = select_action(
            &*n,
            &mut scratch,
            &s,
            &boxa,
            32,
            SampleMode::Proportional,
            &mut r2,
        )
        .unwrap();
        assert_eq!(a, b);
        assert!((-0.5..=0.25).contains(&a.action[0]) && (0.0..=1.0).contains(&a.action[1]));
    }
}

#[test]
fn bad_inputs_are_refused() {
    let n = net(4);
    let mut scratch = SamplerScratch::new();
    let boxa = ActionBox::uniform(-1.0, 1.0);
    let mut rng = SplitMix64::new(0);
    let s = [0.0; 3];
    let go = |scr: &mut SamplerScratch<f32, 2, 8>,
              s: &[f32; 3],
              b: &ActionBox<f32, 2>,
              m,
              r: &mut SplitMix64| {
        select_action(&*n, scr, s, b, m, SampleMode::Argmax, r).map(|_| ())
    };
    assert_eq!(
        go(&mut scratch, &s, &boxa, 0, &mut rng),
        Err(SamplerError::NoCandidates)
    );
    assert_eq!(
        go(&mut scratch, &[f32::NAN, 0.0, 0.0], &boxa, 8, &mut rng),
        Err(SamplerError::NonFiniteState)
    );
    let bad = ActionBox {
        lo: [1.0, -1.0],
        hi: [-1.0, 1.0],
    };
    assert_eq!(
        go(&mut scratch, &s, &bad, 8, &mut rng),
        Err(SamplerError::InvalidActionBox)
    );
    let mut broken = net(4);
    broken.l3.b[0] = f32::NAN;
    let r = select_action(
        &*broken,
        &mut scratch,
        &s,
        &boxa,
        8,
        SampleMode::Argmax,
        &mut rng,
    );
    assert_eq!(r.map(|_| ()), Err(SamplerError::NonFiniteFlow));
}

/// The log-domain reservoir keeps candidate `j` with probability `e^{z_j} / Σ e^z`, also
/// for log-weights whose exponentials overflow f32.
#[test]
fn log_reservoir_samples_in_proportion() {
    for offset in [0.0f32, 500.0, -500.0] {
        let z = [0.0f32, 2f32.ln(), 3f32.ln(), 0.0].map(|x| x + offset);
        let mut rng = SplitMix64::new(7);
        let mut counts = [0u32; 4];
        let n = 60_000;
        for _ in 0..n {
            let (mut lt, mut kept) = (0.0, 0);
            for (i, &zi) in z.iter().enumerate() {
                let u = faultflow_core::nn::unit::<f32, _>(&mut rng);
                let (l, keep) = faultflow_core::sampler::log_reservoir(i == 0, lt, zi, u);
                lt = l;
                if keep {
                    kept = i;
                }
            }
            assert!((lt - (offset + 7f32.ln())).abs() < 1e-3 * offset.abs().max(1.0));
            counts[kept] += 1;
        }
        for (c, w) in counts.iter().zip([1.0, 2.0, 3.0, 1.0]) {
            let p = *c as f64 / n as f64;
            assert!((p - w / 7.0).abs() < 0.01, "offset {offset}: {counts:?}");
        }
    }
}

/// The refinement box: `w` either side of the centre, clipped to the box it comes from.
#[test]
fn the_box_around_an_action_stays_inside() {
    let boxa = ActionBox {
        lo: [-1.0f32, 0.0],
        hi: [1.0, 2.0],
    };
    let near = boxa.around(&[0.9, 1.0], 0.25);
    assert_eq!(near.lo, [0.65, 0.75]);
    assert_eq!(near.hi, [1.0, 1.25]);
    assert!(near.is_valid());
}
