//! A ring of whole episodes, overwriting the oldest, sampled uniformly.
//!
//! # Indexing
//!
//! An episode of `LEN` steps is stored as its observations `s_0 … s_LEN`, actions
//! `a_0 … a_{LEN−1}` and rewards `r_0 … r_{LEN−1}`. Transition `t` is
//! `(s_t, a_t, r_t, s_{t+1}, done = (t == LEN − 1))`. Each observation is stored once
//! (`s'_t = s_{t+1}`), which halves the ring compared with storing `(s, a, r, s', done)`
//! tuples; `done` is implicit because Reacher episodes always run their full length.
//!
//! Episodes are written in place one step at a time ([`Ring::begin_episode`], then
//! [`Ring::record`] `LEN` times), so the device needs no separate episode buffer. Starting
//! an episode when the ring is full evicts the oldest one at once; a slot being written is
//! never sampled. Every slot carries a generation counter so a sampled [`EpisodeHandle`]
//! detects that its episode was overwritten since.
//!
//! One implementation for any storage ([`Storage`]): [`Replay`] is the device's ring over a
//! fixed array, and a host passes a `Vec` of run-time length ([`Ring::from_storage`]).

use crate::math::Float;
use crate::rng::below;
use core::fmt;
use core::marker::PhantomData;
use rand_core::Rng;

/// One stored episode.
#[derive(Clone, Debug, PartialEq)]
pub struct Episode<T, const S: usize, const A: usize, const LEN: usize> {
    /// `s_0`, the observation after reset.
    pub first_obs: [T; S],
    /// `next_obs[t] = s_{t+1}`.
    pub next_obs: [[T; S]; LEN],
    /// `actions[t] = a_t`.
    pub actions: [[T; A]; LEN],
    /// `rewards[t] = r_t`.
    pub rewards: [T; LEN],
}

/// Transition `t` of an episode, by reference.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition<'a, T, const S: usize, const A: usize> {
    /// `s_t`.
    pub s: &'a [T; S],
    /// `a_t`.
    pub a: &'a [T; A],
    /// `r_t`.
    pub r: T,
    /// `s_{t+1}`.
    pub s_next: &'a [T; S],
    /// True for the episode's last transition.
    pub done: bool,
}

impl<T: Float, const S: usize, const A: usize, const LEN: usize> Episode<T, S, A, LEN> {
    /// Bytes of one episode.
    pub const BYTES: usize = core::mem::size_of::<Self>();

    /// All zeros.
    pub const fn zeroed() -> Self {
        Self {
            first_obs: [T::ZERO; S],
            next_obs: [[T::ZERO; S]; LEN],
            actions: [[T::ZERO; A]; LEN],
            rewards: [T::ZERO; LEN],
        }
    }

    /// `s_t` for `t` in `0..=LEN`.
    #[inline]
    pub fn state(&self, t: usize) -> Option<&[T; S]> {
        if t == 0 {
            Some(&self.first_obs)
        } else {
            self.next_obs.get(t - 1)
        }
    }

    /// `a_t` for `t` in `0..LEN`.
    #[inline]
    pub fn action(&self, t: usize) -> Option<&[T; A]> {
        self.actions.get(t)
    }

    /// Transition `t` for `t` in `0..LEN`.
    pub fn transition(&self, t: usize) -> Option<Transition<'_, T, S, A>> {
        Some(Transition {
            s: self.state(t)?,
            a: self.actions.get(t)?,
            r: *self.rewards.get(t)?,
            s_next: self.next_obs.get(t)?,
            done: t + 1 == LEN,
        })
    }

    /// `r_{LEN−1}`, the reward of the last transition (the only non-zero one when rewards
    /// are sparse).
    pub fn terminal_reward(&self) -> T {
        self.rewards.last().copied().unwrap_or(T::ZERO)
    }
}

/// Refers to a stored episode as it was when sampled.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct EpisodeHandle {
    slot: usize,
    generation: u32,
}

impl EpisodeHandle {
    /// A handle that matches no episode until a slot has been written.
    pub const NONE: Self = Self {
        slot: 0,
        generation: 0,
    };
}

/// Why the ring refused a call.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ReplayError {
    /// [`Ring::record`] without [`Ring::begin_episode`] (or after the episode ended).
    NotRecording,
    /// An observation, action or reward is NaN or infinite; nothing was stored.
    NonFinite,
    /// Sampling from a ring with no complete episode.
    Empty,
    /// The ring has no slots (`CAP == 0`).
    NoCapacity,
}

impl fmt::Display for ReplayError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Self::NotRecording => "no episode is being recorded",
            Self::NonFinite => "non-finite value refused",
            Self::Empty => "no complete episode to sample",
            Self::NoCapacity => "replay ring has zero capacity",
        })
    }
}

impl core::error::Error for ReplayError {}

/// A ring slot: an episode and the generation that tells a handle whether the slot still
/// holds the episode it sampled.
#[derive(Clone, Debug, PartialEq)]
pub struct Slot<T, const S: usize, const A: usize, const LEN: usize> {
    episode: Episode<T, S, A, LEN>,
    generation: u32,
}

impl<T: Float, const S: usize, const A: usize, const LEN: usize> Slot<T, S, A, LEN> {
    /// A slot never written (what a ring's storage starts as).
    pub const EMPTY: Self = Self {
        episode: Episode::zeroed(),
        generation: 0,
    };
}

/// What a [`Ring`] can keep its slots in: anything that lends them as a slice (a fixed array
/// on the device, a `Vec` or `&mut [_]` on a host). Implemented for all such types.
pub trait Storage<T, const S: usize, const A: usize, const LEN: usize>:
    AsRef<[Slot<T, S, A, LEN>]> + AsMut<[Slot<T, S, A, LEN>]>
{
}

impl<T, const S: usize, const A: usize, const LEN: usize, B> Storage<T, S, A, LEN> for B where
    B: AsRef<[Slot<T, S, A, LEN>]> + AsMut<[Slot<T, S, A, LEN>]>
{
}

/// A ring of episodes of `LEN` steps in the storage `B`, as many as it has slots.
///
/// ```
/// use faultflow_core::SplitMix64;
/// use faultflow_core::replay::{Episode, Replay, ReplayError, Ring, Slot};
///
/// // The device's ring: 4 episodes of 3 steps (observations of 2, actions of 1) in an array.
/// let mut ring = Replay::<f32, 2, 1, 3, 4>::new();
/// let mut ep = Episode::zeroed();
/// for k in 0..6 {
///     ep.first_obs[0] = k as f32;
///     ring.push_episode(&ep)?; // a full ring overwrites its oldest
/// }
/// let kept: Vec<f32> = ring.iter().map(|e| e.first_obs[0]).collect();
/// assert_eq!(kept, [2.0, 3.0, 4.0, 5.0]);
/// let h = ring.sample(&mut SplitMix64::new(1))?;
/// assert!(ring.episode(h).is_some_and(|e| e.first_obs[0] >= 2.0));
///
/// // The same ring over a heap storage of run-time capacity (a host).
/// let mut heap = Ring::from_storage(vec![Slot::<f32, 2, 1, 3>::EMPTY; 100]);
/// heap.push_episode(&ep)?;
/// assert_eq!((heap.len(), heap.capacity()), (1, 100));
/// # Ok::<(), ReplayError>(())
/// ```
#[derive(Clone, Debug)]
pub struct Ring<T, const S: usize, const A: usize, const LEN: usize, B> {
    slots: B,
    /// Slot the next episode is (or is being) written to.
    head: usize,
    /// Complete episodes stored.
    len: usize,
    /// Steps recorded into slot `head`, when an episode is being recorded.
    recording: Option<usize>,
    completed: u64,
    _scalar: PhantomData<T>,
}

/// The device's ring: `CAP` episodes in a fixed array.
pub type Replay<T, const S: usize, const A: usize, const LEN: usize, const CAP: usize> =
    Ring<T, S, A, LEN, [Slot<T, S, A, LEN>; CAP]>;

fn all_finite<T: Float>(xs: &[T]) -> bool {
    xs.iter().all(|x| x.is_finite())
}

impl<T: Float, const S: usize, const A: usize, const LEN: usize, const CAP: usize>
    Replay<T, S, A, LEN, CAP>
{
    /// An empty ring.
    pub const fn new() -> Self {
        Self {
            slots: [const { Slot::EMPTY }; CAP],
            head: 0,
            len: 0,
            recording: None,
            completed: 0,
            _scalar: PhantomData,
        }
    }
}

impl<T: Float, const S: usize, const A: usize, const LEN: usize, B: Storage<T, S, A, LEN>>
    Ring<T, S, A, LEN, B>
{
    /// An empty ring over `slots` (filled with [`Slot::EMPTY`]; what they hold is
    /// overwritten as episodes come).
    pub fn from_storage(slots: B) -> Self {
        Self {
            slots,
            head: 0,
            len: 0,
            recording: None,
            completed: 0,
            _scalar: PhantomData,
        }
    }

    /// Empties the ring in place (no large temporary on the stack).
    pub fn clear(&mut self) {
        for s in self.slots.as_mut() {
            s.generation = s.generation.wrapping_add(1);
        }
        self.head = 0;
        self.len = 0;
        self.recording = None;
    }

    /// Capacity in episodes.
    pub fn capacity(&self) -> usize {
        self.slots.as_ref().len()
    }

    /// Complete episodes stored.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when no complete episode is stored.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// True while an episode is being recorded.
    pub fn is_recording(&self) -> bool {
        self.recording.is_some()
    }

    /// Episodes completed since creation (including overwritten ones).
    pub fn completed(&self) -> u64 {
        self.completed
    }

    /// `i` modulo the capacity (0 for a ring without slots, where no slot is read).
    fn wrap(&self, i: usize) -> usize {
        i.checked_rem(self.capacity()).unwrap_or(0)
    }

    fn slot_of(&self, i: usize) -> usize {
        // Complete episodes occupy the `len` slots just before `head` (oldest first).
        self.wrap(self.head + self.capacity() - self.len + i)
    }

    /// Complete episode `i`, 0 being the oldest.
    pub fn get(&self, i: usize) -> Option<&Episode<T, S, A, LEN>> {
        if i >= self.len {
            return None;
        }
        self.slots.as_ref().get(self.slot_of(i)).map(|s| &s.episode)
    }

    /// The complete episodes, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = &Episode<T, S, A, LEN>> {
        (0..self.len).filter_map(|i| self.get(i))
    }

    /// Starts recording an episode at observation `s_0`, evicting the oldest episode if the
    /// ring is full. A partially recorded episode is discarded.
    pub fn begin_episode(&mut self, s0: &[T; S]) -> Result<(), ReplayError> {
        if self.capacity() == 0 {
            return Err(ReplayError::NoCapacity);
        }
        if !all_finite(s0) {
            return Err(ReplayError::NonFinite);
        }
        if self.recording.is_none() && self.len == self.capacity() {
            self.len -= 1; // the oldest lives in `head`
        }
        if let Some(slot) = self.slots.as_mut().get_mut(self.head) {
            slot.generation = slot.generation.wrapping_add(1);
            slot.episode.first_obs = *s0;
        }
        self.recording = Some(0);
        Ok(())
    }

    /// Records step `(a_t, r_t, s_{t+1})` of the episode being recorded. Returns true when
    /// this completed the episode (it is then sampleable).
    pub fn record(&mut self, a: &[T; A], r: T, s_next: &[T; S]) -> Result<bool, ReplayError> {
        let t = self.recording.ok_or(ReplayError::NotRecording)?;
        if !all_finite(a) || !r.is_finite() || !all_finite(s_next) {
            return Err(ReplayError::NonFinite);
        }
        let ep = &mut self
            .slots
            .as_mut()
            .get_mut(self.head)
            .ok_or(ReplayError::NoCapacity)?
            .episode;
        if let (Some(aa), Some(rr), Some(ss)) = (
            ep.actions.get_mut(t),
            ep.rewards.get_mut(t),
            ep.next_obs.get_mut(t),
        ) {
            *aa = *a;
            *rr = r;
            *ss = *s_next;
        }
        if t + 1 >= LEN {
            self.recording = None;
            self.head = self.wrap(self.head + 1);
            self.len = (self.len + 1).min(self.capacity());
            self.completed = self.completed.wrapping_add(1);
            Ok(true)
        } else {
            self.recording = Some(t + 1);
            Ok(false)
        }
    }

    /// Stores a whole episode (begin + `LEN` records). Nothing is stored when it is refused,
    /// and the caller keeps `ep` either way.
    pub fn push_episode(&mut self, ep: &Episode<T, S, A, LEN>) -> Result<(), ReplayError> {
        let finite = all_finite(&ep.first_obs)
            && all_finite(ep.next_obs.as_flattened())
            && all_finite(ep.actions.as_flattened())
            && all_finite(&ep.rewards);
        if !finite {
            return Err(ReplayError::NonFinite);
        }
        self.begin_episode(&ep.first_obs)?;
        for t in 0..LEN {
            self.record(&ep.actions[t], ep.rewards[t], &ep.next_obs[t])?;
        }
        Ok(())
    }

    /// One complete episode, uniformly.
    pub fn sample<R: Rng + ?Sized>(&self, rng: &mut R) -> Result<EpisodeHandle, ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::Empty);
        }
        Ok(self.handle(self.slot_of(below(rng, self.len as u64) as usize)))
    }

    /// One complete episode, uniformly, the draw `j` naming the `j`-th complete slot in
    /// storage order rather than the `j`-th oldest episode as in [`sample`](Self::sample):
    /// the same distribution and random numbers, another episode per draw once the ring has
    /// wrapped. The host trainer samples this way, as it did before it shared this ring.
    pub fn sample_by_slot<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
    ) -> Result<&Episode<T, S, A, LEN>, ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::Empty);
        }
        let j = below(rng, self.len as u64) as usize;
        // The complete slots are `oldest..oldest + len` modulo the capacity.
        let oldest = self.slot_of(0);
        let slot = if oldest + self.len <= self.capacity() {
            oldest + j
        } else if j < self.head {
            j
        } else {
            j + self.capacity() - self.len
        };
        self.slots
            .as_ref()
            .get(slot)
            .map(|s| &s.episode)
            .ok_or(ReplayError::Empty)
    }

    /// A handle to what slot `slot` holds now.
    fn handle(&self, slot: usize) -> EpisodeHandle {
        EpisodeHandle {
            slot,
            generation: self.slots.as_ref().get(slot).map_or(0, |s| s.generation),
        }
    }

    /// A minibatch of episodes, uniformly and independently (with replacement, as the
    /// reference's `randint` does).
    pub fn sample_batch<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        out: &mut [EpisodeHandle],
    ) -> Result<(), ReplayError> {
        self.sample_batch_sparing(rng, out, 0)
    }

    /// [`sample_batch`](Self::sample_batch) among all but the `spare` oldest episodes (all
    /// of them when there are no more than `spare`): the next `spare` episodes recorded into
    /// a full ring then evict none that the minibatch reads. With `spare = 0` the same draws
    /// as `sample_batch`.
    pub fn sample_batch_sparing<R: Rng + ?Sized>(
        &self,
        rng: &mut R,
        out: &mut [EpisodeHandle],
        spare: usize,
    ) -> Result<(), ReplayError> {
        if self.len == 0 {
            return Err(ReplayError::Empty);
        }
        let skip = if self.len > spare { spare } else { 0 };
        for h in out.iter_mut() {
            *h = self.handle(self.slot_of(skip + below(rng, (self.len - skip) as u64) as usize));
        }
        Ok(())
    }

    /// The episode the next [`begin_episode`](Self::begin_episode) evicts (the oldest, when
    /// the ring is full).
    pub fn next_evicted(&self) -> Option<EpisodeHandle> {
        (self.len == self.capacity() && self.capacity() > 0).then(|| self.handle(self.head))
    }

    /// The episode `h` refers to, unless it has been overwritten since it was sampled.
    pub fn episode(&self, h: EpisodeHandle) -> Option<&Episode<T, S, A, LEN>> {
        // A slot being recorded has a fresh generation, so it never matches an old handle.
        let slot = self.slots.as_ref().get(h.slot)?;
        (slot.generation == h.generation).then_some(&slot.episode)
    }
}

impl<T: Float, const S: usize, const A: usize, const LEN: usize, const CAP: usize> Default
    for Replay<T, S, A, LEN, CAP>
{
    fn default() -> Self {
        Self::new()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::SplitMix64;

    type R = Replay<f32, 2, 1, 3, 4>;

    fn ep(tag: f32) -> Episode<f32, 2, 1, 3> {
        let mut e = Episode::zeroed();
        e.first_obs = [tag, 0.0];
        for t in 0..3 {
            e.next_obs[t] = [tag, t as f32 + 1.0];
            e.actions[t] = [tag + 0.5];
            e.rewards[t] = if t == 2 { -tag } else { 0.0 };
        }
        e
    }

    #[test]
    fn indexing_of_transitions() {
        let e = ep(7.0);
        let tr = e.transition(1).unwrap();
        assert_eq!(tr.s, &[7.0, 1.0]);
        assert_eq!(tr.s_next, &[7.0, 2.0]);
        assert!(!tr.done);
        assert!(e.transition(2).unwrap().done);
        assert!(e.transition(3).is_none());
        assert_eq!(e.state(3), Some(&[7.0, 3.0]));
        assert_eq!(e.state(4), None);
        assert_eq!(e.terminal_reward(), -7.0);
    }

    #[test]
    fn wraps_around_overwriting_oldest() {
        let mut r = R::new();
        assert_eq!(r.sample(&mut SplitMix64::new(0)), Err(ReplayError::Empty));
        for k in 0..6 {
            r.push_episode(&ep(k as f32)).unwrap();
            assert_eq!(r.len(), (k + 1).min(4));
        }
        // Oldest first: episodes 2, 3, 4, 5 survive.
        let tags: [f32; 4] = core::array::from_fn(|i| r.get(i).unwrap().first_obs[0]);
        assert_eq!(tags, [2.0, 3.0, 4.0, 5.0]);
        assert!(r.get(4).is_none());
        assert_eq!(r.completed(), 6);
    }

    /// A sparing minibatch never holds the `spare` oldest episodes, so recording that many
    /// more never evicts one it reads; `next_evicted` names the one that goes next; spare 0
    /// draws exactly what `sample_batch` draws.
    #[test]
    fn sparing_batches_survive_the_next_recordings() {
        let mut r = R::new();
        r.push_episode(&ep(0.0)).unwrap();
        assert_eq!(r.next_evicted(), None, "not full");
        let mut one = [EpisodeHandle::NONE; 3];
        // Fewer episodes than spared: all of them are sampled.
        r.sample_batch_sparing(&mut SplitMix64::new(1), &mut one, 2)
            .unwrap();
        assert!(one.iter().all(|h| r.episode(*h).is_some()));
        for k in 1..4 {
            r.push_episode(&ep(k as f32)).unwrap();
        }
        let oldest = r.next_evicted().unwrap();
        assert_eq!(r.episode(oldest).unwrap().first_obs[0], 0.0);
        let (mut a, mut b) = ([EpisodeHandle::NONE; 8], [EpisodeHandle::NONE; 8]);
        r.sample_batch(&mut SplitMix64::new(2), &mut a).unwrap();
        r.sample_batch_sparing(&mut SplitMix64::new(2), &mut b, 0)
            .unwrap();
        assert_eq!(a, b);
        let mut rng = SplitMix64::new(3);
        let mut seen = [false; 4];
        for _ in 0..50 {
            let mut batch = [EpisodeHandle::NONE; 4];
            r.sample_batch_sparing(&mut rng, &mut batch, 2).unwrap();
            let tags = batch.map(|h| r.episode(h).unwrap().first_obs[0] as usize);
            for t in tags {
                assert!(t >= 2, "a spared episode was sampled: {tags:?}");
                seen[t] = true;
            }
            // Two more episodes evict the two spared ones and nothing the batch reads.
            let mut r2 = r.clone();
            for k in 0..2 {
                let ev = r2.next_evicted().unwrap();
                assert!(!batch.contains(&ev));
                r2.push_episode(&ep(10.0 + k as f32)).unwrap();
            }
            assert!(batch.iter().all(|h| r2.episode(*h).is_some()));
        }
        assert_eq!(seen, [false, false, true, true]);
    }

    #[test]
    fn recording_evicts_and_invalidates_handles() {
        let mut r = R::new();
        for k in 0..4 {
            r.push_episode(&ep(k as f32)).unwrap();
        }
        // Find a handle to the oldest episode (tag 0).
        let mut rng = SplitMix64::new(5);
        let h = loop {
            let h = r.sample(&mut rng).unwrap();
            if r.episode(h).unwrap().first_obs[0] == 0.0 {
                break h;
            }
        };
        r.begin_episode(&[9.0, 0.0]).unwrap();
        assert_eq!(r.len(), 3, "oldest is evicted as soon as recording starts");
        assert!(r.episode(h).is_none(), "stale handle detected");
        // The slot being recorded is never sampled.
        for _ in 0..200 {
            let e = r.episode(r.sample(&mut rng).unwrap()).unwrap();
            assert_ne!(e.first_obs[0], 9.0);
        }
        assert_eq!(r.record(&[1.0], 0.0, &[9.0, 1.0]), Ok(false));
        assert_eq!(
            r.record(&[f32::NAN], 0.0, &[9.0, 1.0]),
            Err(ReplayError::NonFinite)
        );
        assert_eq!(r.record(&[1.0], 0.0, &[9.0, 2.0]), Ok(false));
        assert_eq!(r.record(&[1.0], -1.0, &[9.0, 3.0]), Ok(true));
        assert_eq!(
            r.record(&[1.0], 0.0, &[9.0, 3.0]),
            Err(ReplayError::NotRecording)
        );
        assert_eq!(r.get(3).unwrap().first_obs[0], 9.0);
        assert_eq!(r.get(3).unwrap().terminal_reward(), -1.0);
    }

    /// A ring over a borrowed slice stores and samples as the array ring does; a draw by
    /// slot names the `j`-th complete slot in storage order, also while one is recorded.
    #[test]
    fn storages_agree_and_draws_by_slot_name_slots() {
        let mut storage: [Slot<f32, 2, 1, 3>; 4] = [const { Slot::EMPTY }; 4];
        let mut view = Ring::from_storage(&mut storage[..]);
        let mut r = R::new();
        for k in 0..6 {
            r.push_episode(&ep(k as f32)).unwrap();
            view.push_episode(&ep(k as f32)).unwrap();
        }
        assert!(view.iter().eq(r.iter()));
        let mut a = [EpisodeHandle::NONE; 16];
        let mut b = [EpisodeHandle::NONE; 16];
        r.sample_batch(&mut SplitMix64::new(8), &mut a).unwrap();
        view.sample_batch(&mut SplitMix64::new(8), &mut b).unwrap();
        assert_eq!(a, b);
        // Six episodes in four slots: slots 0..4 hold episodes 4, 5, 2, 3.
        let check = |r: &R, in_slots: &[f32]| {
            let mut rng = SplitMix64::new(9);
            let mut draws = rng.clone();
            for _ in 0..40 {
                let e = r.sample_by_slot(&mut rng).unwrap();
                let j = draws.below(in_slots.len() as u64) as usize;
                assert_eq!(e.first_obs[0], in_slots[j]);
            }
        };
        check(&r, &[4.0, 5.0, 2.0, 3.0]);
        // Recording into slot 2 evicts episode 2; the complete slots are 0, 1 and 3.
        r.begin_episode(&[9.0, 0.0]).unwrap();
        check(&r, &[4.0, 5.0, 3.0]);
        let mut fresh = R::new();
        assert_eq!(
            fresh.sample_by_slot(&mut SplitMix64::new(0)),
            Err(ReplayError::Empty)
        );
        fresh.push_episode(&ep(7.0)).unwrap();
        check(&fresh, &[7.0]);
    }

    #[test]
    fn sampling_is_uniform() {
        let mut r = R::new();
        for k in 0..7 {
            r.push_episode(&ep(k as f32)).unwrap();
        }
        let mut rng = SplitMix64::new(11);
        let mut counts = [0u32; 7];
        let n = 40_000;
        let mut batch = [EpisodeHandle::default(); 8];
        for _ in 0..n / 8 {
            r.sample_batch(&mut rng, &mut batch).unwrap();
            for h in batch {
                counts[r.episode(h).unwrap().first_obs[0] as usize] += 1;
            }
        }
        assert_eq!(&counts[..3], &[0, 0, 0]);
        // 10,000 expected each; binomial sd ≈ 87, allow 5 sd.
        for c in &counts[3..] {
            assert!((*c as i64 - 10_000).abs() < 435, "{counts:?}");
        }
    }
}
