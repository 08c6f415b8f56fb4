//! The register-blocked kernels change no result: whole fine-tuning steps and selections,
//! in every flow form and at sizes with remainders (partial row blocks, input tails, term
//! counts not a multiple of the block), hash bit for bit to the values the one-row,
//! one-sample code gave (recorded from commit a6eb2fb, before blocking).

use faultflow_core::form::FlowForm;
use faultflow_core::math::Float;
use faultflow_core::nn::{FlowNet, Params, RetrievalNet};
use faultflow_core::sampler::{ActionBox, SampleMode, SamplerScratch, select_action_in};
use faultflow_core::{FineTuneConfig, FineTuner, Replay, SplitMix64};

/// FNV-1a over the bits of every value.
#[derive(Default)]
struct Hash(u64);

impl Hash {
    fn bits(&mut self, b: u64) {
        for byte in b.to_le_bytes() {
            self.0 = (self.0 ^ byte as u64).wrapping_mul(0x100_0000_01b3);
        }
    }

    fn f<T: Float>(&mut self, x: T) {
        self.bits(x.to_f64().to_bits());
    }

    fn params<T: Float, P: Params<T>>(&mut self, p: &P) {
        for i in 0..P::BLOCKS {
            for x in p.block(i) {
                self.f(*x);
            }
        }
    }
}

/// Runs two whole fine-tuning steps on a filled ring and hashes the gradients, losses and
/// updated weights.
fn step_hash<
    T: Float,
    const S: usize,
    const H: usize,
    const HR: usize,
    const LEN: usize,
    const B: usize,
    const K: usize,
>(
    form: FlowForm,
    seed: u64,
) -> u64 {
    let mut rng = SplitMix64::new(seed);
    let mut flow = Box::new(FlowNet::<T, S, 2, H>::zeroed());
    let mut retrieval = Box::new(RetrievalNet::<T, S, 2, HR>::zeroed());
    flow.init(&mut rng);
    retrieval.init(&mut rng);
    let mut replay = Box::new(Replay::<T, S, 2, LEN, 6>::new());
    let mut x = 0.37f64;
    let mut next = move || {
        x = (x * 3.7 + 0.11).fract();
        T::from_f64(2.0 * x - 1.0)
    };
    for _ in 0..5 {
        let s0: [T; S] = core::array::from_fn(|_| next());
        replay.begin_episode(&s0).expect("begins");
        for _ in 0..LEN {
            let a = [next(), next()];
            let s: [T; S] = core::array::from_fn(|_| next());
            let r = next() * T::from_f64(0.5) - T::from_f64(0.5);
            replay.record(&a, r, &s).expect("records");
        }
    }
    let mut cfg = FineTuneConfig::<T, 2>::new();
    cfg.form = form;
    cfg.train_retrieval = HR > 0;
    let mut tuner = Box::new(FineTuner::<T, S, 2, H, HR, LEN, B, K>::new());
    let mut h = Hash::default();
    for _ in 0..2 {
        let st = tuner
            .step(&cfg, &mut flow, &mut retrieval, &replay, &mut rng)
            .expect("steps");
        let (lf, lr) = tuner.losses();
        h.f(lf);
        h.f(lr);
        h.f(st.flow_grad_norm);
        h.bits(st.flop);
        h.params(tuner.flow_grad());
        h.params(tuner.retrieval_grad());
        h.params(&*flow);
        h.params(&*retrieval);
    }
    h.0
}

/// Hashes selections at a few states, candidate counts and both modes.
fn select_hash<T: Float, const S: usize, const H: usize>(form: FlowForm, seed: u64) -> u64 {
    let mut rng = SplitMix64::new(seed);
    let mut net = Box::new(FlowNet::<T, S, 2, H>::zeroed());
    net.init(&mut rng);
    let mut scratch = Box::new(SamplerScratch::<T, 2, H>::new());
    let boxa = ActionBox::uniform(-T::ONE, T::ONE);
    let mut h = Hash::default();
    for trial in 0..4u64 {
        let s: [T; S] =
            core::array::from_fn(|i| T::from_f64(((trial * 7 + i as u64) as f64 * 0.3).sin()));
        for m in [1, 3, 4, 7, 64] {
            for mode in [SampleMode::Proportional, SampleMode::Argmax] {
                let sel =
                    select_action_in(&form, &*net, &mut scratch, &s, &boxa, m, mode, &mut rng)
                        .expect("selects");
                sel.action.iter().chain(&sel.mean).for_each(|x| h.f(*x));
                h.f(sel.flow);
                h.f(sel.total_flow);
                h.bits(sel.index as u64);
            }
        }
    }
    h.0
}

fn log_retrieved() -> FlowForm {
    FlowForm {
        log_flow: true,
        step_beta: 2.0,
        ..FlowForm::REFERENCE
    }
}

#[test]
fn fine_tuning_steps_are_bit_identical_to_the_unblocked_code() {
    let got = [
        // The device's form and widths (observed parent: one single in-term, 16 out-terms).
        step_hash::<f32, 10, 56, 0, 6, 4, 15>(FlowForm::LOG_RESIDUAL, 1),
        // The reference with retrieved parents: 16 in-terms in blocks.
        step_hash::<f32, 10, 24, 16, 5, 2, 15>(FlowForm::REFERENCE, 2),
        // 6 terms a side (a block and two singles), 20 rows (partial 8-row blocks).
        step_hash::<f32, 10, 20, 12, 4, 2, 5>(FlowForm::REFERENCE, 3),
        // Log form with retrieval, 7 terms, odd widths (input tails, single-row rests).
        step_hash::<f32, 7, 13, 9, 3, 3, 6>(log_retrieved(), 4),
        // f64 (the gradient tests' scalar).
        step_hash::<f64, 10, 12, 8, 3, 2, 5>(FlowForm::REFERENCE, 5),
    ];
    println!("{got:#018x?}");
    assert_eq!(got, STEP_HASHES);
}

#[test]
fn selections_are_bit_identical_to_the_unblocked_code() {
    let got = [
        select_hash::<f32, 10, 56>(FlowForm::LOG_RESIDUAL, 1),
        select_hash::<f32, 10, 56>(FlowForm::REFERENCE, 2),
        select_hash::<f32, 7, 13>(log_retrieved(), 3),
        select_hash::<f64, 10, 20>(FlowForm::REFERENCE, 4),
    ];
    println!("{got:#018x?}");
    assert_eq!(got, SELECT_HASHES);
}

/// Recorded from the unblocked code (commit a6eb2fb).
const STEP_HASHES: [u64; 5] = [
    0xc02a9489d9510b48,
    0xf2b26e07c73ad560,
    0xe8d8c5fc0e7b05e6,
    0x7f355e52299f0d99,
    0x809bafb18ae1e8cb,
];
/// Recorded from the unblocked code (commit a6eb2fb).
const SELECT_HASHES: [u64; 4] = [
    0x3a1e26729a3f262b,
    0x6bdc98bba016b95c,
    0x79fe18c5c8b0ebbf,
    0x567c88e3ebda924e,
];
