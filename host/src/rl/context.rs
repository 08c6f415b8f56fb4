//! Conditioned baselines: the off-policy learners trained over the CFlowNets' arm
//! distribution ([`crate::cfn::arms`]) with the fault context `c` appended to their
//! observation ([`crate::cfn::conditioned`]), so the study can ask whether a conditioned
//! CFlowNet's gain is the flow network's or the context's.
//!
//! - [`ContextInput`]: the `c` an evaluated actor reads (oracle or healthy, clamped to the
//!   range it trained on) and the state it makes;
//! - [`ContextExport`]: what a conditioned `model.json` records about its context.

use crate::cfn::conditioned::compose;
use crate::cfn::policy::ContextSource;
use anyhow::{Result, bail};
use faultflow_core::context::{BOUNDS, CTX, Context, LAYOUT};
use faultflow_core::{OBS, ReacherParams};
use serde::{Deserialize, Serialize};

/// The context section of a conditioned actor's `model.json` (absent for an unconditioned
/// one, whose file is unchanged).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ContextExport {
    /// The context layout ([`LAYOUT`]) the actor was trained with.
    pub layout: u16,
    /// The range of `c` it trained on; an evaluation clamps `c` into it.
    pub bounds: [[f32; 2]; CTX],
}

impl ContextExport {
    /// This build's layout with `bounds`.
    pub fn new(bounds: [[f32; 2]; CTX]) -> Self {
        Self {
            layout: LAYOUT,
            bounds,
        }
    }

    /// Refuses a context this build cannot feed (`what` names the file).
    pub fn check(&self, what: &str) -> Result<()> {
        if self.layout != LAYOUT {
            bail!(
                "{what} is conditioned on context layout {}, this build feeds layout {LAYOUT}",
                self.layout
            );
        }
        Ok(())
    }
}

/// The `c` a conditioned actor reads while evaluated: the arm's own (oracle) or the healthy
/// arm's, clamped into `bounds`. Unconditioned actors read none ([`ContextInput::NONE`]).
#[derive(Clone, Copy, Debug)]
pub struct ContextInput {
    conditioned: bool,
    source: ContextSource,
    bounds: [[f32; 2]; CTX],
    c: [f32; CTX],
}

impl ContextInput {
    /// No context (an unconditioned actor).
    pub const NONE: ContextInput = ContextInput {
        conditioned: false,
        source: ContextSource::Healthy,
        bounds: BOUNDS,
        c: [0.0; CTX],
    };

    /// A conditioned actor's context from `source`, clamped into `bounds`; the healthy `c`
    /// until the first [`see_arm`](Self::see_arm).
    pub fn new(source: ContextSource, bounds: [[f32; 2]; CTX]) -> Self {
        let mut c = Context::healthy();
        c.clamp_to(&bounds);
        Self {
            conditioned: true,
            source,
            bounds,
            c: c.0,
        }
    }

    /// True when the next action reads the arm it moves (a conditioned actor, oracle).
    pub fn wants_arm(&self) -> bool {
        self.conditioned && self.source == ContextSource::Oracle
    }

    /// The arm the next action moves (read only by the oracle).
    pub fn see_arm(&mut self, arm: &ReacherParams) {
        if self.wants_arm() {
            let mut c = Context::of(arm);
            c.clamp_to(&self.bounds);
            self.c = c.0;
        }
    }

    /// The actor's input of width `S`: `obs`, then `c` when conditioned.
    pub fn state<const S: usize>(&self, obs: &[f32; OBS]) -> [f32; S] {
        compose::<S>(obs, &self.c)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use faultflow_core::FaultSpec;
    use faultflow_core::context::CONDITIONED_STATE;

    #[test]
    fn the_oracle_reads_the_arm_clamped_and_healthy_never_moves() {
        let bent = FaultSpec::parse("structural@2")
            .unwrap()
            .params_at(&ReacherParams::HEALTHY, 0);
        let healthy = Context::healthy().0;
        let mut o = ContextInput::new(ContextSource::Oracle, BOUNDS);
        assert!(o.wants_arm());
        assert_eq!(o.state::<CONDITIONED_STATE>(&[0.0; OBS])[OBS..], healthy);
        o.see_arm(&bent);
        let s = o.state::<CONDITIONED_STATE>(&[1.0; OBS]);
        assert_eq!(s[..OBS], [1.0; OBS]);
        assert_eq!(s[OBS..], Context::of(&bent).0);
        assert_ne!(s[OBS..], healthy);
        // A range of the healthy point clamps any arm to it.
        let mut r = ContextInput::new(ContextSource::Oracle, healthy.map(|x| [x, x]));
        r.see_arm(&bent);
        assert_eq!(r.state::<CONDITIONED_STATE>(&[0.0; OBS])[OBS..], healthy);
        let mut h = ContextInput::new(ContextSource::Healthy, BOUNDS);
        assert!(!h.wants_arm());
        h.see_arm(&bent);
        assert_eq!(h.state::<CONDITIONED_STATE>(&[0.0; OBS])[OBS..], healthy);
        let n = ContextInput::NONE;
        assert!(!n.wants_arm());
        assert_eq!(n.state::<OBS>(&[2.0; OBS]), [2.0; OBS]);
    }

    #[test]
    fn a_foreign_layout_is_refused() {
        let e = ContextExport::new(BOUNDS);
        assert!(e.check("m").is_ok());
        let bad = ContextExport {
            layout: LAYOUT + 1,
            ..e
        };
        let err = bad.check("m.json").unwrap_err().to_string();
        assert!(err.contains("layout"), "{err}");
    }
}
