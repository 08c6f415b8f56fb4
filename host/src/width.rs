//! Hidden widths. The networks are const-generic, so a width chosen at run time must be one
//! of a list built into the binary, one list per network family:
//!
//! - [`CFN`]: a CFlowNet's flow and retrieval networks (one width for both; 56 is the
//!   device's flow network, the widest whose full adaptation state fits the chip);
//! - [`RL`]: a baseline's two hidden layers (TD3/SAC 256-256, DDPG 400-300, PPO 64-64, and
//!   smaller ones for tests and sweeps).
//!
//! `with_width!` turns a run-time width into the const arguments of a call, with one error
//! for a width that is not built in ([`Family::not_built_in`]).

/// `$f::<W…>(args…)` for the run-time width `$h` of family `CFN` (a `usize`) or `RL` (a
/// `[usize; 2]`), whose result is an `anyhow::Result`; a width not in the family's list is
/// that result's `Err` (an expression, not an early return, so a caller's `.with_context`
/// applies to it too).
///
/// Each family's list is written once, in its `@list` rule; the family's constant
/// ([`CFN`], [`RL`]) is expanded from the same rule. Exported (as `faultflow_host::with_width`)
/// for the Python bindings, which load the same blobs.
#[macro_export]
macro_rules! with_width {
    // The one list of each family.
    (@list CFN, $($then:tt)*) => {
        $crate::width::with_width!(@ $($then)* CFN [16] [32] [56] [64] [128] [256])
    };
    (@list RL, $($then:tt)*) => {
        $crate::width::with_width!(@ $($then)* RL [256, 256] [400, 300] [64, 64] [32, 32] [16, 16])
    };
    // The list as an array (the family's constant).
    (@ array $fam:ident $([$($w:literal),+])+) => {
        [$([$($w),+]),+]
    };
    // The call for the width `$h` (an array of the family's arity).
    (@ call ($h:expr, $f:ident $args:tt) $fam:ident $([$($w:literal),+])+) => {
        match $h {
            $([$($w),+] => $f::<$($w),+> $args,)+
            w => Err($crate::width::$fam.not_built_in(w)),
        }
    };
    (CFN, $h:expr, $f:ident $args:tt) => {
        $crate::width::with_width!(@list CFN, call ([$h], $f $args))
    };
    (RL, $h:expr, $f:ident $args:tt) => {
        $crate::width::with_width!(@list RL, call ($h, $f $args))
    };
}
pub use with_width;

/// The built-in widths of a network family (`N` hidden sizes each) and how its messages name
/// a width.
#[derive(Clone, Copy, Debug)]
pub struct Family<const N: usize> {
    /// What one width is called ("hidden width", "hidden sizes").
    pub what: &'static str,
    /// The widths, in the order `--help` texts list them.
    pub widths: &'static [[usize; N]],
}

/// A CFlowNet's width (flow and retrieval networks).
pub const CFN: Family<1> = Family {
    what: "hidden width",
    widths: &with_width!(@list CFN, array),
};

/// A baseline's two hidden layers.
pub const RL: Family<2> = Family {
    what: "hidden sizes",
    widths: &with_width!(@list RL, array),
};

fn show(w: &[usize]) -> String {
    w.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
}

impl<const N: usize> Family<N> {
    /// Whether `w` is built in.
    pub fn has(&self, w: [usize; N]) -> bool {
        self.widths.contains(&w)
    }

    /// The error for a width that is not built in.
    pub fn not_built_in(&self, w: [usize; N]) -> anyhow::Error {
        let list: Vec<String> = self.widths.iter().map(|w| show(w)).collect();
        anyhow::anyhow!(
            "{} {} {} not built in (built in: {})",
            self.what,
            show(&w),
            if N == 1 { "is" } else { "are" },
            list.join(" ")
        )
    }

    /// `Ok` when `w` is built in, else [`not_built_in`](Self::not_built_in).
    pub fn check(&self, w: [usize; N]) -> anyhow::Result<()> {
        if self.has(w) {
            Ok(())
        } else {
            Err(self.not_built_in(w))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn one<const H: usize>() -> anyhow::Result<[usize; 1]> {
        Ok([H])
    }

    fn two<const A: usize, const B: usize>() -> anyhow::Result<[usize; 2]> {
        Ok([A, B])
    }

    fn cfn(h: usize) -> anyhow::Result<[usize; 1]> {
        with_width!(CFN, h, one())
    }

    fn rl(h: [usize; 2]) -> anyhow::Result<[usize; 2]> {
        with_width!(RL, h, two())
    }

    /// Every listed width dispatches to itself, and nothing else dispatches.
    #[test]
    fn the_lists_are_what_dispatches() {
        assert_eq!(CFN.widths, [[16], [32], [56], [64], [128], [256]]);
        for h in 0..=300 {
            match cfn(h) {
                Ok(w) => assert!(w == [h] && CFN.has(w), "{h}"),
                Err(e) => {
                    assert!(!CFN.has([h]) && e.to_string() == CFN.not_built_in([h]).to_string())
                }
            }
        }
        let sizes = [8, 16, 32, 64, 256, 300, 400];
        for a in sizes {
            for b in sizes {
                match rl([a, b]) {
                    Ok(w) => assert!(w == [a, b] && RL.has(w)),
                    Err(_) => assert!(!RL.has([a, b])),
                }
            }
        }
        assert_eq!(RL.widths.len(), 5);
    }

    #[test]
    fn one_message_style() {
        assert_eq!(
            CFN.not_built_in([48]).to_string(),
            "hidden width 48 is not built in (built in: 16 32 56 64 128 256)"
        );
        assert_eq!(
            RL.not_built_in([7, 7]).to_string(),
            "hidden sizes 7,7 are not built in (built in: 256,256 400,300 64,64 32,32 16,16)"
        );
    }

    /// An unlisted width is the dispatch's value, not an early return: context added to
    /// it by the caller (e.g. which file was being evaluated) stays on the error.
    #[test]
    fn a_callers_context_reaches_the_width_error() {
        use anyhow::Context;
        let e = with_width!(CFN, 48, one())
            .context("cannot evaluate m.ffpb")
            .unwrap_err();
        assert_eq!(
            format!("{e:#}"),
            "cannot evaluate m.ffpb: hidden width 48 is not built in (built in: 16 32 56 64 128 256)"
        );
    }
}
