//! Action selection, batched for the host: the core sampler's draws and choice rule
//! ([`faultflow_core::sampler`]), with the `M` candidate flows computed as GEMMs in chunks.
//! Memory stays bounded by the chunk, not by `M`.

use crate::kernels::{dense_forward, dense_forward_1, narrow_accumulate, relu};
use anyhow::{Result, bail};
use faultflow_core::SplitMix64;
use faultflow_core::math::Float;
use faultflow_core::nn::{FlowNet, unit};
use faultflow_core::sampler::{ActionBox, SampleMode, Selection};
use rand_core::Rng;

const CHUNK: usize = 2048;

/// Buffers of [`BatchedSampler::select`].
#[derive(Default)]
pub struct BatchedSampler {
    sp: Vec<f32>,
    xa: Vec<f32>,
    h1: Vec<f32>,
    h2: Vec<f32>,
    z: Vec<f32>,
    mean: Vec<f64>,
    total: f64,
}

impl BatchedSampler {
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
        };
        self.mean.clear();
        self.mean.resize(A, 0.0);
        self.total = 0.0;
        let mut done = 0u32;
        while done < m {
            let n = (m - done).min(CHUNK as u32) as usize;
            self.xa.resize(n * A, 0.0);
            for row in self.xa.chunks_exact_mut(A).take(n) {
                let mut a = [0.0; A];
                actions.draw(&mut cand, &mut a);
                row.copy_from_slice(&a);
            }
            self.h1.resize(n * H, 0.0);
            for row in self.h1.chunks_exact_mut(H).take(n) {
                row.copy_from_slice(&self.sp);
            }
            narrow_accumulate(
                &self.xa[..n * A],
                net.l1.wa.as_flattened(),
                A,
                H,
                &mut self.h1[..n * H],
            );
            relu(&mut self.h1[..n * H]);
            self.h2.resize(n * H, 0.0);
            dense_forward(
                &self.h1[..n * H],
                net.l2.w.as_flattened(),
                &net.l2.b,
                H,
                H,
                &mut self.h2[..n * H],
            );
            relu(&mut self.h2[..n * H]);
            self.z.resize(n, 0.0);
            dense_forward_1(
                &self.h2[..n * H],
                &net.l3.w[0],
                net.l3.b[0],
                &mut self.z[..n],
            );
            for (j, z) in self.z[..n].iter().enumerate() {
                let f = z.softplus();
                if !f.is_finite() {
                    bail!("flow network produced a non-finite flow");
                }
                let i = done + j as u32;
                best.total_flow += f;
                self.total += f as f64;
                for (acc, a) in self.mean.iter_mut().zip(&self.xa[j * A..(j + 1) * A]) {
                    *acc += f as f64 * *a as f64;
                }
                let keep = match mode {
                    SampleMode::Proportional => {
                        i == 0 || unit::<f32, _>(&mut choice) * best.total_flow < f
                    }
                    SampleMode::Argmax => i == 0 || f > best.flow,
                };
                if keep {
                    best.action.copy_from_slice(&self.xa[j * A..(j + 1) * A]);
                    best.flow = f;
                    best.index = i;
                }
            }
            done += n as u32;
        }
        Ok(best)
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
    use faultflow_core::sampler::{SamplerScratch, select_action};

    #[test]
    fn matches_the_core_sampler() {
        let mut net = Box::new(FlowNet::<f32, 10, 2, 32>::zeroed());
        net.init(&mut SplitMix64::new(1));
        let boxa = ActionBox::uniform(-1.0, 1.0);
        let mut scratch = SamplerScratch::new();
        let mut bs = BatchedSampler::default();
        let mut same = 0;
        for trial in 0..40u64 {
            let s: [f32; 10] =
                core::array::from_fn(|i| ((trial as f32) * 0.1 + i as f32 * 0.05).sin());
            for mode in [SampleMode::Argmax, SampleMode::Proportional] {
                let m = 300 + 2000 * (trial % 2) as u32; // one chunk and several
                let a = select_action(
                    &*net,
                    &mut scratch,
                    &s,
                    &boxa,
                    m,
                    mode,
                    &mut SplitMix64::new(trial),
                )
                .unwrap();
                let b = bs
                    .select(&net, &s, &boxa, m, mode, &mut SplitMix64::new(trial))
                    .unwrap();
                assert!((a.total_flow - b.total_flow).abs() <= 1e-4 * a.total_flow);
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
}
