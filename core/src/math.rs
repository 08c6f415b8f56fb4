//! The scalar type of the networks and the transcendental functions they need.
//!
//! [`Float`] extends the plant's [`Real`] with `exp`, `ln_1p`, softplus and the logistic
//! function. `f64` always uses `libm`; it exists so gradient tests can run the *same* generic
//! network code as an exact reference. `f32` uses `libm` by default; with the `micromath`
//! feature its `exp`/`ln` family switches to `micromath`'s bit-level approximations, which
//! are several times cheaper on a Cortex-M4F without a hardware `exp`.
//!
//! Measured error of the `micromath` path (test `micromath_error_table`, over a dense grid;
//! relative to an `f64` libm reference):
//!
//! | function            | range            | max error          |
//! |---------------------|------------------|--------------------|
//! | `exp`               | [−20, 20]        | 2.4e-3 relative    |
//! | `ln`                | [1e-6, 1e6]      | 6.2e-5 absolute    |
//! | `softplus`          | [−20, 20]        | 2.4e-3 relative    |
//! | `ln_1p`             | [0, 1e4]         | 6.2e-5 absolute    |
//!
//! (`ln` values cross zero, so their error is absolute.) Two fixes over raw `micromath`
//! are needed to get there: its `ln` of x < 1 goes through a bit-hack reciprocal (0.12
//! absolute error), and `ln(1 + x)` for small x loses all relative accuracy (6 % on
//! softplus(−5)); see [`fast`].
//! That is far below the noise of a flow-matching minibatch, but it is *not* exact: the
//! finite-difference gradient tests therefore run in `f64`, and a bundle evaluated with and
//! without the feature gives slightly different flows. The plant never uses this module.

use crate::real::Real;

/// A network scalar: [`Real`] plus the functions of the flow-matching loss.
pub trait Float: Real {
    /// `e^self`.
    fn exp(self) -> Self;
    /// Natural logarithm (`self > 0`).
    fn ln(self) -> Self;
    /// `ln(1 + self)` for `self > −1`, accurate near 0 on the exact path.
    fn ln_1p(self) -> Self;
    /// Converts from `f32` (exact for `f64`).
    fn from_f32(x: f32) -> Self;
    /// Converts to `f32` (rounding).
    fn to_f32(self) -> f32;

    /// Softplus `ln(1 + e^x)`, computed without overflow for large `x`.
    #[inline]
    fn softplus(self) -> Self {
        // For x > 0 use x + ln(1 + e^{−x}) so e^x never overflows.
        if self > Self::ZERO {
            self + (-self).exp().ln_1p()
        } else {
            self.exp().ln_1p()
        }
    }

    /// The logistic function `1 / (1 + e^{−x})`, the derivative of softplus.
    #[inline]
    fn sigmoid(self) -> Self {
        if self >= Self::ZERO {
            Self::ONE / (Self::ONE + (-self).exp())
        } else {
            let e = self.exp();
            e / (Self::ONE + e)
        }
    }
}

impl Float for f64 {
    #[inline]
    fn exp(self) -> Self {
        libm::exp(self)
    }
    #[inline]
    fn ln(self) -> Self {
        libm::log(self)
    }
    #[inline]
    fn ln_1p(self) -> Self {
        libm::log1p(self)
    }
    #[inline]
    fn from_f32(x: f32) -> Self {
        x as f64
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self as f32
    }
}

impl Float for f32 {
    #[inline]
    fn exp(self) -> Self {
        #[cfg(feature = "micromath")]
        {
            fast::exp(self)
        }
        #[cfg(not(feature = "micromath"))]
        {
            libm::expf(self)
        }
    }
    #[inline]
    fn ln(self) -> Self {
        #[cfg(feature = "micromath")]
        {
            fast::ln(self)
        }
        #[cfg(not(feature = "micromath"))]
        {
            libm::logf(self)
        }
    }
    #[inline]
    fn ln_1p(self) -> Self {
        #[cfg(feature = "micromath")]
        {
            fast::ln_1p(self)
        }
        #[cfg(not(feature = "micromath"))]
        {
            libm::log1pf(self)
        }
    }
    #[inline]
    fn from_f32(x: f32) -> Self {
        x
    }
    #[inline]
    fn to_f32(self) -> f32 {
        self
    }
}

/// The `micromath` approximations, called through the trait path explicitly: method syntax
/// would resolve to `std` in host builds and hide the approximation from the tests.
#[cfg(any(feature = "micromath", test))]
pub mod fast {
    use micromath::F32Ext;

    /// Approximate `e^x`.
    #[inline]
    pub fn exp(x: f32) -> f32 {
        // micromath returns garbage far outside the f32 range; saturate like libm does.
        if x < -87.0 {
            0.0
        } else if x > 88.0 {
            f32::INFINITY
        } else {
            F32Ext::exp(x)
        }
    }

    /// Approximate natural logarithm.
    #[inline]
    pub fn ln(x: f32) -> f32 {
        // micromath maps x < 1 through a bit-hack reciprocal that is off by up to 12 %;
        // a real division costs 14 cycles on the M4F and keeps the polynomial's accuracy.
        if x > 0.0 && x < 1.0 {
            -F32Ext::ln(1.0 / x)
        } else {
            F32Ext::ln(x)
        }
    }

    /// Approximate `ln(1 + x)`. For |x| < 1/16 a four-term series (error < x⁵/5) beats the
    /// polynomial's absolute error of ~1e-4, which would be a large *relative* error here.
    #[inline]
    pub fn ln_1p(x: f32) -> f32 {
        if x.abs() < 0.0625 {
            x * (1.0 - x * (0.5 - x * (1.0 / 3.0 - 0.25 * x)))
        } else {
            ln(1.0 + x)
        }
    }

    /// Approximate softplus, by the same formula as [`Float::softplus`](super::Float).
    #[inline]
    pub fn softplus(x: f32) -> f32 {
        if x > 0.0 {
            x + ln_1p(exp(-x))
        } else {
            ln_1p(exp(x))
        }
    }
}

#[cfg(test)]
mod tests {
    use super::Float;
    use std::println;

    fn grid(lo: f64, hi: f64, n: usize) -> impl Iterator<Item = f64> {
        (0..=n).map(move |i| lo + (hi - lo) * i as f64 / n as f64)
    }

    #[test]
    fn exact_path_matches_std() {
        for x in grid(-30.0, 30.0, 2000) {
            let sp = (std::primitive::f64::exp(x)).ln_1p();
            assert!((Float::softplus(x) - sp).abs() <= 1e-12 * sp.max(1e-300) + 1e-300);
            let s = 1.0 / (1.0 + std::primitive::f64::exp(-x));
            assert!((Float::sigmoid(x) - s).abs() < 1e-15);
            let xf = x as f32;
            let sp32 = Float::softplus(xf) as f64;
            let sp_ref = Float::softplus(xf as f64);
            assert!((sp32 - sp_ref).abs() <= 2e-7 * sp_ref.max(1e-30), "{x}");
        }
        // No overflow at the extremes.
        assert_eq!(Float::softplus(1000.0f32), 1000.0);
        assert!(Float::softplus(-1000.0f32) >= 0.0);
        assert_eq!(Float::sigmoid(-1000.0f32), 0.0);
        assert_eq!(Float::sigmoid(1000.0f32), 1.0);
    }

    /// Measures (and bounds) the error of the `micromath` path; the bounds are the measured
    /// maxima rounded up, so a change in `micromath` that makes it worse fails here.
    #[test]
    fn micromath_error_table() {
        let max_rel =
            |f: &dyn Fn(f32) -> f32, r: &dyn Fn(f64) -> f64, xs: &mut dyn Iterator<Item = f64>| {
                xs.map(|x| {
                    let got = f(x as f32) as f64;
                    let want = r(x as f32 as f64);
                    (got - want).abs() / want.abs().max(1e-30)
                })
                .fold(0.0f64, f64::max)
            };
        let max_abs =
            |f: &dyn Fn(f32) -> f32, r: &dyn Fn(f64) -> f64, xs: &mut dyn Iterator<Item = f64>| {
                xs.map(|x| (f(x as f32) as f64 - r(x as f32 as f64)).abs())
                    .fold(0.0f64, f64::max)
            };
        let exp = max_rel(
            &super::fast::exp,
            &libm::exp,
            &mut grid(-20.0, 20.0, 40_000),
        );
        let ln = max_abs(
            &super::fast::ln,
            &libm::log,
            &mut grid(-6.0, 6.0, 40_000).map(|e| libm::pow(10.0, e)),
        );
        let sp = max_rel(
            &super::fast::softplus,
            &Float::softplus,
            &mut grid(-20.0, 20.0, 40_000),
        );
        let l1p = max_abs(
            &super::fast::ln_1p,
            &libm::log1p,
            &mut grid(0.0, 1e4, 40_000),
        );
        println!(
            "micromath error: exp rel {exp:.2e}, ln abs {ln:.2e}, softplus rel {sp:.2e}, ln_1p abs {l1p:.2e}"
        );
        assert!(exp < 3e-3, "exp {exp}");
        assert!(ln < 1e-4, "ln {ln}");
        assert!(sp < 3e-3, "softplus {sp}");
        assert!(l1p < 1e-4, "ln_1p {l1p}");
        assert!(super::fast::exp(-200.0) == 0.0 && super::fast::exp(200.0).is_infinite());
    }
}
