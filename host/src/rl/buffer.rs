//! Transition replay for the off-policy baselines: a ring of `(s, a, r, s', not_done)` in
//! flat arrays, uniformly sampled (Fujimoto et al.'s `ReplayBuffer`, here structure-of-arrays
//! so a minibatch is gathered straight into the networks' input layout).

use faultflow_core::SplitMix64;
use serde::{Deserialize, Serialize};

pub use faultflow_core::{ACT, OBS};

/// The ring of transitions whose states are `S` wide (the observation, or it and a fault
/// context). Grows up to `capacity`, then overwrites the oldest transition.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Buffer<const S: usize = OBS> {
    capacity: usize,
    next: usize,
    obs: Vec<f32>,
    act: Vec<f32>,
    rew: Vec<f32>,
    next_obs: Vec<f32>,
    not_done: Vec<f32>,
}

/// A sampled minibatch in network layout: critic inputs `[s, a]` (`B × (S + 2)`), next
/// states (`B × S`), states (`B × S`), rewards and not-done flags.
#[derive(Clone, Debug, Default)]
pub struct Batch {
    /// `B × (S + ACT)`: state then action, row by row.
    pub sa: Vec<f32>,
    /// `B × S`.
    pub s: Vec<f32>,
    /// `B × S`.
    pub s2: Vec<f32>,
    /// `B`.
    pub r: Vec<f32>,
    /// `B`: 0 where the episode terminated (never for Reacher's time limit).
    pub nd: Vec<f32>,
}

impl<const S: usize> Buffer<S> {
    /// An empty ring of `capacity` transitions.
    pub fn new(capacity: usize) -> Self {
        Self {
            capacity: capacity.max(1),
            next: 0,
            obs: Vec::new(),
            act: Vec::new(),
            rew: Vec::new(),
            next_obs: Vec::new(),
            not_done: Vec::new(),
        }
    }

    /// Transitions held.
    pub fn len(&self) -> usize {
        self.rew.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.rew.is_empty()
    }

    /// Capacity.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Adds a transition (overwrites the oldest when full).
    pub fn push(&mut self, s: &[f32; S], a: &[f32; ACT], r: f32, s2: &[f32; S], done: bool) {
        let nd = if done { 0.0 } else { 1.0 };
        if self.len() < self.capacity {
            self.obs.extend_from_slice(s);
            self.act.extend_from_slice(a);
            self.rew.push(r);
            self.next_obs.extend_from_slice(s2);
            self.not_done.push(nd);
        } else {
            let i = self.next;
            self.obs[i * S..(i + 1) * S].copy_from_slice(s);
            self.act[i * ACT..(i + 1) * ACT].copy_from_slice(a);
            self.rew[i] = r;
            self.next_obs[i * S..(i + 1) * S].copy_from_slice(s2);
            self.not_done[i] = nd;
        }
        self.next = (self.next + 1) % self.capacity;
    }

    /// Samples `n` transitions uniformly with replacement into `out`.
    pub fn sample(&self, n: usize, rng: &mut SplitMix64, out: &mut Batch) {
        let len = self.len() as u64;
        out.sa.clear();
        out.s.clear();
        out.s2.clear();
        out.r.clear();
        out.nd.clear();
        for _ in 0..n {
            let i = rng.below(len) as usize;
            let s = &self.obs[i * S..(i + 1) * S];
            out.sa.extend_from_slice(s);
            out.sa.extend_from_slice(&self.act[i * ACT..(i + 1) * ACT]);
            out.s.extend_from_slice(s);
            out.s2.extend_from_slice(&self.next_obs[i * S..(i + 1) * S]);
            out.r.push(self.rew[i]);
            out.nd.push(self.not_done[i]);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ring_overwrites_oldest_and_samples_rows_intact() {
        let mut b = Buffer::<OBS>::new(3);
        for k in 0..5 {
            let v = k as f32;
            b.push(&[v; OBS], &[v; ACT], v, &[v + 0.5; OBS], k == 4);
        }
        assert_eq!(b.len(), 3);
        // Slots hold 3, 4, 2 (0 and 1 overwritten).
        let mut seen = std::collections::BTreeSet::new();
        let mut batch = Batch::default();
        b.sample(200, &mut SplitMix64::new(1), &mut batch);
        for j in 0..200 {
            let r = batch.r[j];
            seen.insert(r as i32);
            assert!(batch.sa[j * 12..j * 12 + 12].iter().all(|x| *x == r));
            assert!(batch.s2[j * 10..j * 10 + 10].iter().all(|x| *x == r + 0.5));
            assert_eq!(batch.nd[j], if r == 4.0 { 0.0 } else { 1.0 });
        }
        assert_eq!(seen.into_iter().collect::<Vec<_>>(), [2, 3, 4]);
    }
}
