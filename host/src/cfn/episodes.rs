//! The host's ring of whole episodes: the core's [`Ring`] on the heap with a run-time
//! capacity, the trainer's minibatch draw from it, and its layout in a checkpoint. States are
//! `S` wide: [`OBS`] for an unconditioned run (the default), the observation and the context
//! for a conditioned one.

use anyhow::{Result, anyhow, bail};
use faultflow_core::env::EPISODE_LEN;
use faultflow_core::replay::{Episode, Ring, Slot};
use faultflow_core::{ACT, OBS, SplitMix64};

/// A stored Reacher episode with `S`-wide states.
pub type Ep<const S: usize = OBS> = Episode<f32, S, ACT, EPISODE_LEN>;

/// The ring of a training run (or of retrieval pre-training).
pub type EpisodeRing<const S: usize = OBS> =
    Ring<f32, S, ACT, EPISODE_LEN, Vec<Slot<f32, S, ACT, EPISODE_LEN>>>;

/// An empty ring of `cap` episodes (at least one).
pub fn episode_ring<const S: usize>(cap: usize) -> EpisodeRing<S> {
    Ring::from_storage(vec![Slot::EMPTY; cap.max(1)])
}

/// `n` episodes uniformly with replacement, each drawn by slot ([`Ring::sample_by_slot`]):
/// the draws of the trainer's seeded runs. None from an empty ring.
pub fn minibatch<'a, const S: usize>(
    ring: &'a EpisodeRing<S>,
    rng: &mut SplitMix64,
    n: usize,
) -> Vec<&'a Ep<S>> {
    (0..n)
        .map_while(|_| ring.sample_by_slot(rng).ok())
        .collect()
}

/// Values of one episode in a checkpoint: `s_0`, then the next states, the actions and the
/// rewards, each flattened.
const fn flat_len(s: usize) -> usize {
    s + (s + ACT + 1) * EPISODE_LEN
}

/// The episodes as a checkpoint stores them: oldest first, each flattened.
pub fn to_flat<const S: usize>(ring: &EpisodeRing<S>) -> Vec<Vec<f32>> {
    ring.iter()
        .map(|e| {
            let mut v = Vec::with_capacity(flat_len(S));
            v.extend_from_slice(&e.first_obs);
            v.extend_from_slice(e.next_obs.as_flattened());
            v.extend_from_slice(e.actions.as_flattened());
            v.extend_from_slice(&e.rewards);
            v
        })
        .collect()
}

/// A ring of `cap` episodes holding a checkpoint's episodes (the newest `cap` of them).
pub fn from_flat<const S: usize>(cap: usize, flat: &[Vec<f32>]) -> Result<EpisodeRing<S>> {
    let mut ring = episode_ring(cap);
    let (obs, next, act) = (S, S * EPISODE_LEN, ACT * EPISODE_LEN);
    for v in flat {
        if v.len() != flat_len(S) {
            bail!("checkpoint episode has {} values", v.len());
        }
        let mut e = Ep::<S>::zeroed();
        e.first_obs.copy_from_slice(&v[..obs]);
        e.next_obs
            .as_flattened_mut()
            .copy_from_slice(&v[obs..obs + next]);
        e.actions
            .as_flattened_mut()
            .copy_from_slice(&v[obs + next..obs + next + act]);
        e.rewards.copy_from_slice(&v[obs + next + act..]);
        ring.push_episode(&e)
            .map_err(|err| anyhow!("checkpoint episode: {err}"))?;
    }
    Ok(ring)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tagged(k: usize) -> Ep {
        let mut e = Ep::zeroed();
        e.first_obs[0] = k as f32;
        e.actions[3] = [0.5, -0.25];
        e.rewards[EPISODE_LEN - 1] = -(k as f32);
        e
    }

    /// A minibatch draw `j` names storage slot `j`: a ring of 3 that has seen 5 episodes
    /// holds 3, 4, 2 in its slots.
    #[test]
    fn minibatches_draw_by_slot() {
        let mut ring = episode_ring(3);
        for k in 0..5 {
            ring.push_episode(&tagged(k)).unwrap();
        }
        let mut rng = SplitMix64::new(4);
        let mut draws = rng.clone();
        let batch = minibatch(&ring, &mut rng, 40);
        for e in batch {
            let j = draws.below(3) as usize;
            assert_eq!(e.first_obs[0], [3.0, 4.0, 2.0][j]);
        }
        assert!(minibatch(&episode_ring::<OBS>(2), &mut rng, 4).is_empty());
    }

    /// The checkpoint layout round-trips, oldest first, and keeps the newest `cap` episodes.
    #[test]
    fn checkpoint_layout_round_trips() {
        let mut ring = episode_ring(4);
        for k in 0..6 {
            ring.push_episode(&tagged(k)).unwrap();
        }
        let flat = to_flat(&ring);
        assert_eq!(flat.len(), 4);
        assert_eq!(flat[0].len(), 660);
        assert_eq!(flat[0][0], 2.0);
        let back = from_flat(4, &flat).unwrap();
        assert!(back.iter().eq(ring.iter()));
        let small = from_flat::<OBS>(2, &flat).unwrap();
        let tags: Vec<f32> = small.iter().map(|e| e.first_obs[0]).collect();
        assert_eq!(tags, [4.0, 5.0]);
        assert!(from_flat::<OBS>(4, &[vec![0.0; 659]]).is_err());
    }

    /// Conditioned states are stored whole (22 values each) and refused at the other width.
    #[test]
    fn conditioned_episodes_round_trip() {
        use faultflow_core::context::CONDITIONED_STATE as CS;
        let mut ring = episode_ring::<CS>(3);
        let mut e = Ep::<CS>::zeroed();
        e.first_obs[CS - 1] = 0.5;
        e.next_obs[7][12] = -2.0;
        ring.push_episode(&e).unwrap();
        let flat = to_flat(&ring);
        assert_eq!(flat[0].len(), 22 + (22 + 2 + 1) * 50);
        let back = from_flat::<CS>(3, &flat).unwrap();
        assert!(back.iter().eq(ring.iter()));
        assert!(from_flat::<OBS>(3, &flat).is_err());
    }
}
