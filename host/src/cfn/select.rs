//! Action selection, batched for the host: the core sampler's draws and choice rule
//! ([`faultflow_core::sampler`]), with the `M` candidate flows computed as GEMMs in chunks.
//! Memory stays bounded by the chunk, not by `M`.

use crate::kernels::{dense_forward_relu_1, serial, spread_narrow_relu, threads, transposed};
use anyhow::{Result, bail};
use faultflow_core::form::{dense_reward_at, fingertip_distance};
use faultflow_core::math::Float;
use faultflow_core::nn::{FlowNet, unit};
use faultflow_core::sampler::log_reservoir;
use faultflow_core::sampler::{ActionBox, SampleMode, Selection};
use faultflow_core::{FlowForm, SplitMix64};
use rand_core::Rng;

const CHUNK: usize = 2048;

/// Rows of a tile of candidates one thread scores at once: its two activations (2 × 256 ×
/// H floats, 512 KB at H 256) stay in a core's L2.
pub const TILE: usize = 256;

/// Narrowest flow network whose candidates are spread over the threads: below it a tile is
/// too little work for a hand-off.
const PARALLEL_MIN_H: usize = 64;

/// Buffers of [`BatchedSampler::select`].
#[derive(Default)]
pub struct BatchedSampler {
    sp: Vec<f32>,
    xa: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    z: Vec<f32>,
    /// The action weights transposed ([`spread_narrow_relu`]'s layout).
    wa_t: Vec<f32>,
    mean: Vec<f64>,
    total: f64,
    log_form: Option<LogForm>,
}

/// How a network trained in the log-flow form (`--log-flow`) is read: each candidate's
/// log-flow is `scale·z + residual_beta·r(s, a)` ([`FlowForm`]).
#[derive(Clone, Copy, Debug, PartialEq)]
struct LogForm {
    scale: f32,
    residual_beta: f32,
}

impl BatchedSampler {
    /// A sampler reading the network in `form`: softplus flows (the reference), or
    /// log-flows weighted in the log domain, whose argmax compares log-flows.
    pub fn for_form(form: &FlowForm) -> Self {
        Self {
            log_form: form.log_flow.then(|| LogForm {
                scale: form.log_scale(),
                residual_beta: form.residual_beta(),
            }),
            ..Self::default()
        }
    }

    /// Chooses an action at `state` from `m` uniform candidates, drawing exactly what
    /// [`faultflow_core::sampler::select_action`] draws from `rng`.
    pub fn select<const S: usize, const A: usize, const H: usize>(
        &mut self,
        net: &FlowNet<f32, S, A, H>,
        state: &[f32; S],
        actions: &ActionBox<f32, A>,
        m: u32,
        mode: SampleMode,
        rng: &mut SplitMix64,
    ) -> Result<Selection<f32, A>> {
        if m == 0 {
            bail!("need at least one candidate action");
        }
        if !state.iter().all(|x| x.is_finite()) {
            bail!("state is not finite");
        }
        let base = SplitMix64::new(rng.next_u64());
        let mut cand = base.fork(0);
        let mut choice = base.fork(1);
        self.sp.clear();
        self.sp.resize(H, 0.0);
        net.state_part(state, (&mut self.sp[..]).try_into()?);
        let mut best = Selection {
            action: [0.0; A],
            flow: 0.0,
            index: 0,
            total_flow: 0.0,
            mean: [0.0; A],
        };
        self.mean.clear();
        self.mean.resize(A, 0.0);
        self.total = 0.0;
        // The kept candidate's (log-)flow before softplus, and the log-flow the mean's weights
        // are relative to in the log-flow form.
        let (mut best_z, mut z_ref) = (f32::MIN, 0.0f32);
        // The state's part of every candidate's dense reward (`dense_reward`'s bits).
        let dist = fingertip_distance(state);
        // The action weights in the narrow layer's layout, once for every chunk.
        self.wa_t.clear();
        self.wa_t.extend(transposed(net.l1.wa.as_flattened(), H, A));
        let mut done = 0u32;
        while done < m {
            let n = (m - done).min(CHUNK as u32) as usize;
            self.xa.resize(n * A, 0.0);
            for row in self.xa.chunks_exact_mut(A).take(n) {
                let mut a = [0.0; A];
                actions.draw(&mut cand, &mut a);
                row.copy_from_slice(&a);
            }
            self.flows(net, n);
            for (j, &z) in self.z[..n].iter().enumerate() {
                let i = done + j as u32;
                let cand = &self.xa[j * A..(j + 1) * A];
                let (z, f, keep) = if let Some(form) = self.log_form {
                    let mut z = form.scale * z;
                    if form.residual_beta != 0.0 {
                        let a: &[f32; A] = cand.try_into()?;
                        z += form.residual_beta * dense_reward_at(dist, a);
                    }
                    if !z.is_finite() {
                        bail!("flow network produced a non-finite log-flow");
                    }
                    // best.total_flow holds ln Σ e^z; the mean uses e^{z − z_0}.
                    let u = match mode {
                        SampleMode::Proportional if i > 0 => unit::<f32, _>(&mut choice),
                        _ => 0.0,
                    };
                    let (lt, sampled) = log_reservoir(i == 0, best.total_flow, z, u);
                    best.total_flow = lt;
                    let keep = match mode {
                        SampleMode::Proportional => sampled,
                        SampleMode::Argmax => i == 0 || z > best_z,
                    };
                    // The mean's weights are e^{z − z_ref}, z_ref the largest log-flow so
                    // far: the sums are rescaled when it grows, so no weight overflows.
                    if i == 0 {
                        z_ref = z;
                    } else if z > z_ref {
                        let c = ((z_ref - z) as f64).exp();
                        self.total *= c;
                        for acc in self.mean.iter_mut() {
                            *acc *= c;
                        }
                        z_ref = z;
                    }
                    (z, (z - z_ref).exp(), keep)
                } else {
                    let f = z.softplus();
                    if !f.is_finite() {
                        bail!("flow network produced a non-finite flow");
                    }
                    best.total_flow += f;
                    let keep = match mode {
                        SampleMode::Proportional => {
                            i == 0 || unit::<f32, _>(&mut choice) * best.total_flow < f
                        }
                        // Softplus is monotone, so this is the core's `f > best.flow`, minus
                        // the ties of flows that underflow to 0.
                        SampleMode::Argmax => i == 0 || z > best_z,
                    };
                    (z, f, keep)
                };
                self.total += f as f64;
                for (acc, a) in self.mean.iter_mut().zip(cand) {
                    *acc += f as f64 * *a as f64;
                }
                if keep {
                    best_z = z;
                    best.action.copy_from_slice(cand);
                    best.flow = if self.log_form.is_some() { z } else { f };
                    best.index = i;
                }
            }
            done += n as u32;
        }
        best.mean = self.last_mean();
        Ok(best)
    }

    /// `z[..n]`, the network's outputs before the flow form for the candidates `xa[..n]` at
    /// the state whose first-layer part is `sp`. Large chunks go in tiles of [`TILE`] rows
    /// over the threads, each tile's GEMM on its own thread while its activations stay in
    /// cache; a row's arithmetic is the same either way (the GEMM splits rows, never the
    /// inner sum), so the flows do not depend on the thread count.
    fn flows<const S: usize, const A: usize, const H: usize>(
        &mut self,
        net: &FlowNet<f32, S, A, H>,
        n: usize,
    ) {
        let tiled = n >= 2 * TILE && H >= PARALLEL_MIN_H && threads() > 1;
        self.flows_tiled(net, n, tiled);
    }

    fn flows_tiled<const S: usize, const A: usize, const H: usize>(
        &mut self,
        net: &FlowNet<f32, S, A, H>,
        n: usize,
        tiled: bool,
    ) {
        self.h1.resize(n * H, 0.0);
        self.h2.resize(n * H, 0.0);
        self.z.resize(n, 0.0);
        let (sp, wa_t) = (&self.sp[..], &self.wa_t[..]);
        let tile = |xa: &[f32], h1: &mut [f32], h2: &mut [f32], z: &mut [f32]| {
            let rows = z.len();
            spread_narrow_relu(sp, rows, xa, wa_t, A, H, h1);
            dense_forward_relu_1(
                h1,
                net.l2.w.as_flattened(),
                &net.l2.b,
                H,
                H,
                h2,
                &net.l3.w[0],
                net.l3.b[0],
                z,
            );
        };
        let (xa, h1, h2, z) = (
            &self.xa[..n * A],
            &mut self.h1[..n * H],
            &mut self.h2[..n * H],
            &mut self.z[..n],
        );
        if tiled {
            use rayon::prelude::*;
            xa.par_chunks(TILE * A)
                .zip(h1.par_chunks_mut(TILE * H))
                .zip(h2.par_chunks_mut(TILE * H))
                .zip(z.par_chunks_mut(TILE))
                .for_each(|(((xa, h1), h2), z)| serial(|| tile(xa, h1, h2, z)));
        } else {
            tile(xa, h1, h2, z);
        }
    }

    /// The flow-weighted mean `Σ F(s, a_i)·a_i / Σ F` of the candidates of the last
    /// [`select`](Self::select): the mean action of the policy ∝ F (a read-out that, unlike
    /// the argmax, does not favour the corners of the action box when the flow is flat).
    pub fn last_mean<const A: usize>(&self) -> [f32; A] {
        core::array::from_fn(|i| {
            let m = self.mean.get(i).copied().unwrap_or(0.0);
            if self.total > 0.0 {
                (m / self.total) as f32
            } else {
                0.0
            }
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::sampler::{SamplerScratch, select_action_in};
    use faultflow_core::{ACT, OBS};

    /// The core sampler's selection and `bs`'s (reused across calls, as in training) at `s`,
    /// from generators with the same seed.
    fn core_and_batched<const H: usize>(
        form: &FlowForm,
        bs: &mut BatchedSampler,
        net: &FlowNet<f32, OBS, ACT, H>,
        s: &[f32; OBS],
        m: u32,
        mode: SampleMode,
        seed: u64,
    ) -> (Selection<f32, ACT>, Selection<f32, ACT>) {
        let boxa = ActionBox::uniform(-1.0, 1.0);
        let a = select_action_in(
            form,
            net,
            &mut SamplerScratch::new(),
            s,
            &boxa,
            m,
            mode,
            &mut SplitMix64::new(seed),
        )
        .unwrap();
        let b = bs
            .select(net, s, &boxa, m, mode, &mut SplitMix64::new(seed))
            .unwrap();
        (a, b)
    }

    #[test]
    fn matches_the_core_sampler() {
        let mut net = Box::new(FlowNet::<f32, OBS, ACT, 32>::zeroed());
        net.init(&mut SplitMix64::new(1));
        let form = FlowForm::REFERENCE;
        let mut bs = BatchedSampler::for_form(&form);
        let mut same = 0;
        for trial in 0..40u64 {
            let s: [f32; OBS] =
                core::array::from_fn(|i| ((trial as f32) * 0.1 + i as f32 * 0.05).sin());
            for mode in [SampleMode::Argmax, SampleMode::Proportional] {
                let m = 300 + 2000 * (trial % 2) as u32; // one chunk and several
                let (a, b) = core_and_batched(&form, &mut bs, &net, &s, m, mode, trial);
                assert!((a.total_flow - b.total_flow).abs() <= 1e-4 * a.total_flow);
                for k in 0..ACT {
                    assert!((a.mean[k] - b.mean[k]).abs() < 1e-4, "{a:?} vs {b:?}");
                }
                // GEMM rounding can swap near-ties; the chosen flow is then equal within rounding.
                assert!(
                    (a.flow - b.flow).abs() <= 1e-5 * a.flow.max(1.0),
                    "{a:?} vs {b:?}"
                );
                same += (a.index == b.index) as u32;
            }
        }
        assert!(same >= 76, "{same} of 80 selections identical");
    }

    /// In the residual log-flow form the argmax is over `scale·z + β_s·r(s, a)`: checked
    /// against the core network's own forward pass on the same candidates, and the whole
    /// selection (both modes) against the core sampler reading the same form.
    #[test]
    fn log_flow_reads_the_residual_form_as_the_core_does() {
        use faultflow_core::nn::FlowTrace;
        let mut net = Box::new(FlowNet::<f32, OBS, ACT, 16>::zeroed());
        net.init(&mut SplitMix64::new(3));
        let boxa = ActionBox::uniform(-1.0, 1.0);
        let form = FlowForm::LOG_RESIDUAL;
        let mut bs = BatchedSampler::for_form(&form);
        let mut same = 0;
        for trial in 0..20u64 {
            let s: [f32; OBS] = core::array::from_fn(|i| ((trial + i as u64) as f32 * 0.3).cos());
            let m = 50;
            let sel = bs
                .select(
                    &net,
                    &s,
                    &boxa,
                    m,
                    SampleMode::Argmax,
                    &mut SplitMix64::new(trial),
                )
                .unwrap();
            // The candidates select draws: stream 0 of a generator seeded from `rng`.
            let base = SplitMix64::new(SplitMix64::new(trial).next_u64());
            let mut cand = base.fork(0);
            let mut tr = FlowTrace::new();
            let (mut best, mut best_i) = (f32::MIN, 0);
            let d = (s[8] * s[8] + s[9] * s[9]).sqrt();
            for i in 0..m {
                let mut a = [0.0; ACT];
                boxa.draw(&mut cand, &mut a);
                net.forward(&s, &a, &mut tr);
                let v = 10.0 * tr.z[0] - 10.0 * (d + a[0] * a[0] + a[1] * a[1]);
                if v > best {
                    (best, best_i) = (v, i);
                }
            }
            assert_eq!(sel.index, best_i, "trial {trial}");
            assert!((sel.flow - best).abs() < 1e-3 * best.abs().max(1.0));
            for mode in [SampleMode::Argmax, SampleMode::Proportional] {
                let m = 300 + 2000 * (trial % 2) as u32;
                let (a, b) = core_and_batched(&form, &mut bs, &net, &s, m, mode, trial);
                assert!((a.total_flow - b.total_flow).abs() <= 1e-4 * a.total_flow.abs().max(1.0));
                for k in 0..ACT {
                    assert!((a.mean[k] - b.mean[k]).abs() < 1e-3, "{a:?} vs {b:?}");
                }
                assert!(
                    (a.flow - b.flow).abs() <= 1e-4 * a.flow.abs().max(1.0),
                    "{a:?} vs {b:?}"
                );
                same += (a.index == b.index) as u32;
            }
        }
        assert!(same >= 38, "{same} of 40 selections identical");
    }

    /// Tiles over the threads give every candidate the bits of one GEMM over the chunk, with
    /// a partial last tile.
    #[test]
    fn tiles_score_candidates_as_one_product() {
        let mut net = Box::new(FlowNet::<f32, OBS, ACT, 256>::zeroed());
        net.init(&mut SplitMix64::new(7));
        let s: [f32; OBS] = core::array::from_fn(|i| (i as f32 * 0.37).sin());
        let mut bs = BatchedSampler::for_form(&FlowForm::REFERENCE);
        let n = 2 * TILE + 77;
        let mut rng = SplitMix64::new(9);
        bs.sp.resize(256, 0.0);
        net.state_part(&s, (&mut bs.sp[..]).try_into().unwrap());
        bs.xa = (0..n * ACT)
            .map(|_| 2.0 * unit::<f32, _>(&mut rng) - 1.0)
            .collect();
        bs.wa_t = transposed(net.l1.wa.as_flattened(), 256, ACT);
        bs.flows_tiled(&net, n, false);
        let whole = bs.z.clone();
        bs.flows_tiled(&net, n, true);
        assert_eq!(whole.len(), n);
        for (i, (a, b)) in whole.iter().zip(&bs.z).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "candidate {i}: {a} vs {b}");
        }
        assert!(whole.iter().any(|z| *z != whole[0]));
    }

    /// The flow-weighted mean stays finite for log-flows whose exponentials overflow, and for
    /// a sharp flow it is the argmax candidate.
    #[test]
    fn mean_read_out_of_sharp_log_flows() {
        let mut net = Box::new(FlowNet::<f32, OBS, ACT, 16>::zeroed());
        net.init(&mut SplitMix64::new(5));
        let mut form = FlowForm::LOG_RESIDUAL;
        form.residual = false;
        form.step_beta = 5000.0;
        let mut bs = BatchedSampler::for_form(&form);
        let boxa = ActionBox::uniform(-1.0, 1.0);
        for trial in 0..10u64 {
            let s: [f32; OBS] = core::array::from_fn(|i| ((trial + i as u64) as f32 * 0.7).sin());
            let sel = bs
                .select(
                    &net,
                    &s,
                    &boxa,
                    500,
                    SampleMode::Argmax,
                    &mut SplitMix64::new(trial),
                )
                .unwrap();
            let mean: [f32; ACT] = bs.last_mean();
            for (m, a) in mean.iter().zip(&sel.action) {
                assert!(
                    m.is_finite() && (m - a).abs() < 0.1,
                    "{mean:?} vs {:?}",
                    sel.action
                );
            }
        }
    }
}
