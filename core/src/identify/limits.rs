//! Where a joint stops: joint-range evidence from transitions the model did not expect.
//!
//! A range shows only where the arm meets it, and a single transition cannot tell a limit
//! from a dynamics change (a stiff soft limit placed at the right depth explains any push
//! back). What tells them apart is place: a limit stops the joint at the *same angle* again
//! and again, a weaker motor or more damping slows it everywhere. So a transition counts as a
//! *stop* when the model predicted the joint to keep moving and it lost most of that speed;
//! [`STOPS`] stops in one direction within [`CLUSTER`] rad of each other (and none of the
//! joint moving freely past them since) make a limit at the nearest of them. A joint seen
//! past its estimated limit moves that limit out again.

/// Stops in one direction that make a limit.
pub const STOPS: usize = 3;
/// Largest spread of the stops of one limit (rad).
pub const CLUSTER: f32 = 0.1;
/// Predicted speed below which a transition says nothing about a limit (rad/s).
const MOVING: f32 = 0.3;
/// A stop kept less than this share of the predicted speed.
const KEPT: f32 = 0.3;
/// How far inside the free extent a stop still counts as at its frontier (rad).
const FRONTIER: f32 = 0.05;

/// Recent stops of one joint in one direction.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Stops {
    at: [f32; STOPS],
    n: usize,
}

impl Stops {
    const fn new() -> Self {
        Self {
            at: [0.0; STOPS],
            n: 0,
        }
    }

    /// Adds a stop at `q`; the limit (nearest stop, in the direction `s`) once the last
    /// [`STOPS`] lie within [`CLUSTER`].
    fn push(&mut self, q: f32, s: f32) -> Option<f32> {
        self.at.copy_within(1.., 0);
        self.at[STOPS - 1] = q;
        self.n = (self.n + 1).min(STOPS);
        if self.n < STOPS {
            return None;
        }
        let lo = self.at.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = self.at.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        if hi - lo > CLUSTER {
            return None;
        }
        self.n = 0;
        Some(if s > 0.0 { lo } else { hi })
    }
}

/// Stop evidence for both joints, both directions.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LimitEvidence {
    stops: [[Stops; 2]; 2],
    /// Per joint, `[min, max]` of the angles reached moving freely (NaN: none yet).
    extent: [[f32; 2]; 2],
}

impl Default for LimitEvidence {
    fn default() -> Self {
        Self::new()
    }
}

/// What one transition says about joint `j`'s range.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum LimitNews {
    /// Nothing.
    None,
    /// The transition looks like a stop (kept out of the dynamics fit).
    Stop,
    /// A limit at this angle (rad): `hi` when `upper`, else `lo`.
    Limit {
        /// Which end.
        upper: bool,
        /// Where.
        at: f32,
    },
}

impl LimitEvidence {
    /// No evidence.
    pub const fn new() -> Self {
        Self {
            stops: [[Stops::new(); 2]; 2],
            extent: [[f32::NAN; 2]; 2],
        }
    }

    /// Forgets where the joints moved freely (after a detected change: a range may have
    /// shrunk inside it). The stops themselves stay: each contact with a limit raises an
    /// alarm of its own, and clearing them there would keep a limit the arm only touches in
    /// passing from ever gathering its stops.
    pub fn clear(&mut self) {
        self.extent = [[f32::NAN; 2]; 2];
    }

    /// Judges joint `j`'s transition: predicted next velocity `pred_v`, observed `obs_v` and
    /// observed next angle `q`.
    pub fn push(&mut self, j: usize, pred_v: f32, obs_v: f32, q: f32) -> LimitNews {
        if !(pred_v.is_finite() && obs_v.is_finite() && q.is_finite()) {
            return LimitNews::None;
        }
        let s = pred_v.signum();
        let [lo, hi] = self.extent[j];
        let stopped = pred_v.abs() >= MOVING && s * obs_v <= KEPT * s * pred_v;
        if lo.is_nan() {
            // The first angle after the evidence was cleared is the frontier itself.
            self.extent[j] = [q, q];
        } else if !stopped {
            self.extent[j] = [lo.min(q), hi.max(q)];
        }
        if !stopped {
            return LimitNews::None;
        }
        let [lo, hi] = self.extent[j];
        let frontier = if s > 0.0 {
            q >= hi - FRONTIER
        } else {
            q <= lo + FRONTIER
        };
        if !frontier {
            return LimitNews::None;
        }
        let dir = usize::from(s > 0.0);
        match self.stops[j][dir].push(q, s) {
            Some(at) => LimitNews::Limit { upper: s > 0.0, at },
            None => LimitNews::Stop,
        }
    }

    /// Joint `j` moved freely to `q`: stops behind it in either direction are no longer a
    /// cluster it could not pass.
    pub fn moved_past(&mut self, j: usize, q: f32) {
        for (dir, st) in self.stops[j].iter_mut().enumerate() {
            // The newest `n` stops are at the end of the window.
            let recent = &st.at[STOPS - st.n.min(STOPS)..];
            let past = if dir == 1 {
                recent.iter().any(|&a| q > a + CLUSTER)
            } else {
                recent.iter().any(|&a| q < a - CLUSTER)
            };
            if past {
                *st = Stops::new();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn three_stops_at_one_place_make_a_limit() {
        let mut e = LimitEvidence::new();
        // Moving freely from 0 to 1 rad first.
        for q in [0.0, 0.5, 0.98] {
            assert_eq!(e.push(1, 2.0, 2.0, q), LimitNews::None);
        }
        assert_eq!(e.push(1, 2.0, 1.9, 0.5), LimitNews::None, "kept its speed");
        assert_eq!(e.push(1, 0.1, 0.0, 0.5), LimitNews::None, "barely moving");
        assert_eq!(e.push(1, 2.0, 0.1, 1.02), LimitNews::Stop);
        assert_eq!(e.push(1, 1.0, -0.2, 1.05), LimitNews::Stop);
        assert_eq!(
            e.push(1, 0.5, 0.0, 1.01),
            LimitNews::Limit {
                upper: true,
                at: 1.01
            }
        );
        // Stops at scattered angles are not a limit (a weaker motor slows everywhere), and
        // inside the free extent they are not stops at all.
        let mut e = LimitEvidence::new();
        e.push(0, -2.0, -2.0, 1.5);
        for (i, q) in [1.3f32, 0.9, 0.5, 0.1, -0.4].into_iter().enumerate() {
            assert_eq!(e.push(0, -2.0, -0.1, q), LimitNews::Stop, "{i}");
            e.push(0, -2.0, -2.0, q - 0.2);
        }
        assert_eq!(e.push(0, -2.0, -0.1, 1.0), LimitNews::None, "inside");
        // Moving away from a stop keeps it; moving past it clears it.
        let mut e = LimitEvidence::new();
        e.push(1, 2.0, 2.0, 1.0);
        e.push(1, 2.0, 0.0, 1.0);
        e.moved_past(1, -0.5);
        e.push(1, 2.0, 0.0, 1.0);
        assert_eq!(
            e.push(1, 2.0, 0.0, 1.0),
            LimitNews::Limit {
                upper: true,
                at: 1.0
            }
        );
        let mut e = LimitEvidence::new();
        e.push(1, 2.0, 2.0, 1.0);
        e.push(1, 2.0, 0.0, 1.0);
        e.push(1, 2.0, 0.0, 1.0);
        e.moved_past(1, 1.5);
        assert_eq!(e.push(1, 2.0, 0.0, 1.0), LimitNews::Stop);
    }
}
