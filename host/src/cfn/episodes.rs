//! The host's ring of whole episodes: the core's [`Ring`] on the heap with a run-time
//! capacity, the trainer's minibatch draw from it, and its layout in a checkpoint.

use anyhow::{Result, anyhow, bail};
use faultflow_core::env::EPISODE_LEN;
use faultflow_core::replay::{Episode, Ring, Slot};
use faultflow_core::{ACT, OBS, SplitMix64};

/// A stored Reacher episode.
pub type Ep = Episode<f32, OBS, ACT, EPISODE_LEN>;

/// The ring of a training run (or of retrieval pre-training).
pub type EpisodeRing = Ring<f32, OBS, ACT, EPISODE_LEN, Vec<Slot<f32, OBS, ACT, EPISODE_LEN>>>;

/// An empty ring of `cap` episodes (at least one).
pub fn episode_ring(cap: usize) -> EpisodeRing {
    Ring::from_storage(vec![Slot::EMPTY; cap.max(1)])
}

/// `n` episodes uniformly with replacement, each drawn by slot ([`Ring::sample_by_slot`]):
/// the draws of the trainer's seeded runs. None from an empty ring.
pub fn minibatch<'a>(ring: &'a EpisodeRing, rng: &mut SplitMix64, n: usize) -> Vec<&'a Ep> {
    (0..n)
        .map_while(|_| ring.sample_by_slot(rng).ok())
        .collect()
}

/// Values of one episode in a checkpoint: `s_0`, then the next observations, the actions and
/// the rewards, each flattened.
const FLAT_LEN: usize = OBS + (OBS + ACT + 1) * EPISODE_LEN;

/// The episodes as a checkpoint stores them: oldest first, each flattened.
pub fn to_flat(ring: &EpisodeRing) -> Vec<Vec<f32>> {
    ring.iter()
        .map(|e| {
            let mut v = Vec::with_capacity(FLAT_LEN);
            v.extend_from_slice(&e.first_obs);
            v.extend_from_slice(e.next_obs.as_flattened());
            v.extend_from_slice(e.actions.as_flattened());
            v.extend_from_slice(&e.rewards);
            v
        })
        .collect()
}

/// A ring of `cap` episodes holding a checkpoint's episodes (the newest `cap` of them).
pub fn from_flat(cap: usize, flat: &[Vec<f32>]) -> Result<EpisodeRing> {
    let mut ring = episode_ring(cap);
    let (obs, next, act) = (OBS, OBS * EPISODE_LEN, ACT * EPISODE_LEN);
    for v in flat {
        if v.len() != FLAT_LEN {
            bail!("checkpoint episode has {} values", v.len());
        }
        let mut e = Ep::zeroed();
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
        assert!(minibatch(&episode_ring(2), &mut rng, 4).is_empty());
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
        let small = from_flat(2, &flat).unwrap();
        let tags: Vec<f32> = small.iter().map(|e| e.first_obs[0]).collect();
        assert_eq!(tags, [4.0, 5.0]);
        assert!(from_flat(4, &[vec![0.0; 659]]).is_err());
    }
}
