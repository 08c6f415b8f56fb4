//! The scalar type of the plant: `f64` on the desktop, `f32` on the device.
//!
//! All transcendental functions go through `libm`, so the host and the target compute the
//! same numbers (method syntax such as `x.sin()` would silently pick `std` on the host).

use core::fmt::Debug;
use core::ops::{Add, AddAssign, Div, Mul, MulAssign, Neg, Sub, SubAssign};

/// A floating-point scalar the plant can be computed in.
pub trait Real:
    Copy
    + Debug
    + Default
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// Converts from `f64` (rounding to nearest).
    fn from_f64(x: f64) -> Self;
    /// Converts to `f64` (exact).
    fn to_f64(self) -> f64;
    /// Sine and cosine of `self` (radians).
    fn sin_cos(self) -> (Self, Self);
    /// Square root.
    fn sqrt(self) -> Self;
    /// `sqrt(self² + other²)` without undue overflow.
    fn hypot(self, other: Self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// `self` raised to `p`.
    fn powf(self, p: Self) -> Self;
    /// True when neither NaN nor infinite.
    fn is_finite(self) -> bool;

    /// The larger of two values (`self` when `other` is NaN).
    #[inline]
    fn max(self, other: Self) -> Self {
        if other > self { other } else { self }
    }
    /// The smaller of two values (`self` when `other` is NaN).
    #[inline]
    fn min(self, other: Self) -> Self {
        if other < self { other } else { self }
    }
    /// Clamps into `[lo, hi]`.
    #[inline]
    fn clamp(self, lo: Self, hi: Self) -> Self {
        self.max(lo).min(hi)
    }
}

impl Real for f64 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline]
    fn from_f64(x: f64) -> Self {
        x
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self
    }
    #[inline]
    fn sin_cos(self) -> (Self, Self) {
        libm::sincos(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        #[cfg(feature = "std")]
        {
            std::primitive::f64::sqrt(self)
        }
        #[cfg(not(feature = "std"))]
        {
            libm::sqrt(self)
        }
    }
    #[inline]
    fn hypot(self, other: Self) -> Self {
        libm::hypot(self, other)
    }
    #[inline]
    fn abs(self) -> Self {
        libm::fabs(self)
    }
    #[inline]
    fn powf(self, p: Self) -> Self {
        libm::pow(self, p)
    }
    #[inline]
    fn is_finite(self) -> bool {
        f64::is_finite(self)
    }
}

impl Real for f32 {
    const ZERO: Self = 0.0;
    const ONE: Self = 1.0;
    #[inline]
    fn from_f64(x: f64) -> Self {
        x as f32
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self as f64
    }
    #[inline]
    fn sin_cos(self) -> (Self, Self) {
        libm::sincosf(self)
    }
    #[inline]
    fn sqrt(self) -> Self {
        #[cfg(feature = "std")]
        {
            std::primitive::f32::sqrt(self)
        }
        #[cfg(not(feature = "std"))]
        {
            libm::sqrtf(self)
        }
    }
    #[inline]
    fn hypot(self, other: Self) -> Self {
        libm::hypotf(self, other)
    }
    #[inline]
    fn abs(self) -> Self {
        libm::fabsf(self)
    }
    #[inline]
    fn powf(self, p: Self) -> Self {
        libm::powf(self, p)
    }
    #[inline]
    fn is_finite(self) -> bool {
        f32::is_finite(self)
    }
}

/// `f32` whose transcendental functions are computed in `f32` alone: for rollouts that need
/// not match MuJoCo bit for bit (the planner's, [`crate::plan`]). `libm`'s `sincosf` and
/// `hypotf` evaluate in `f64`, which a Cortex-M4F emulates in software; here `sin_cos`
/// reduces by `π/2` in two parts and sums degree-9/10 Taylor polynomials (error below
/// `1e-6` for `|x| < 1e3`, see the tests), `hypot` is `sqrt(x² + y²)` (the plant's
/// distances are far from overflow), `powf` is `libm`'s (only model building calls it).
#[derive(Clone, Copy, Debug, Default, PartialEq, PartialOrd)]
pub struct Fast32(pub f32);

macro_rules! fast32_ops {
    ($($tr:ident $f:ident $op:tt, $tra:ident $fa:ident $opa:tt;)*) => {$(
        impl core::ops::$tr for Fast32 {
            type Output = Self;
            #[inline]
            fn $f(self, o: Self) -> Self {
                Self(self.0 $op o.0)
            }
        }
        impl core::ops::$tra for Fast32 {
            #[inline]
            fn $fa(&mut self, o: Self) {
                self.0 $opa o.0;
            }
        }
    )*};
}

fast32_ops! {
    Add add +, AddAssign add_assign +=;
    Sub sub -, SubAssign sub_assign -=;
    Mul mul *, MulAssign mul_assign *=;
}

impl Div for Fast32 {
    type Output = Self;
    #[inline]
    fn div(self, o: Self) -> Self {
        Self(self.0 / o.0)
    }
}

impl Neg for Fast32 {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self(-self.0)
    }
}

/// `sin` and `cos` of `x` in `f32` (see [`Fast32`]).
#[inline]
pub fn sin_cos_f32(x: f32) -> (f32, f32) {
    if !x.is_finite() {
        return (f32::NAN, f32::NAN);
    }
    // x = k·π/2 + r, |r| ≤ π/4; π/2 split so that k·PIO2_HI is exact for |k| < 2¹².
    const PIO2_HI: f32 = 1.570_312_5;
    const PIO2_LO: f32 = 4.838_268e-4;
    let k = libm::rintf(x * core::f32::consts::FRAC_2_PI);
    let r = (x - k * PIO2_HI) - k * PIO2_LO;
    let r2 = r * r;
    // Horner forms of the Taylor series to r⁹ and r¹⁰.
    let s = r
        * (1.0
            + r2 * (-1.0 / 6.0
                + r2 * (1.0 / 120.0 + r2 * (-1.0 / 5040.0 + r2 * (1.0 / 362_880.0)))));
    let c = 1.0
        + r2 * (-0.5
            + r2 * (1.0 / 24.0
                + r2 * (-1.0 / 720.0 + r2 * (1.0 / 40_320.0 + r2 * (-1.0 / 3_628_800.0)))));
    match (k as i64).rem_euclid(4) {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

impl Real for Fast32 {
    const ZERO: Self = Self(0.0);
    const ONE: Self = Self(1.0);
    #[inline]
    fn from_f64(x: f64) -> Self {
        Self(x as f32)
    }
    #[inline]
    fn to_f64(self) -> f64 {
        self.0 as f64
    }
    #[inline]
    fn sin_cos(self) -> (Self, Self) {
        let (s, c) = sin_cos_f32(self.0);
        (Self(s), Self(c))
    }
    #[inline]
    fn sqrt(self) -> Self {
        Self(Real::sqrt(self.0))
    }
    #[inline]
    fn hypot(self, other: Self) -> Self {
        Self(Real::sqrt(self.0 * self.0 + other.0 * other.0))
    }
    #[inline]
    fn abs(self) -> Self {
        Self(libm::fabsf(self.0))
    }
    #[inline]
    fn powf(self, p: Self) -> Self {
        Self(libm::powf(self.0, p.0))
    }
    #[inline]
    fn is_finite(self) -> bool {
        self.0.is_finite()
    }
}

#[cfg(test)]
mod tests {
    use super::Real;

    fn check<R: Real>(tol: f64) {
        for i in -50..50 {
            let x = i as f64 * 0.37;
            let (s, c) = R::from_f64(x).sin_cos();
            assert!((s.to_f64() - std::primitive::f64::sin(x)).abs() < tol);
            assert!((c.to_f64() - std::primitive::f64::cos(x)).abs() < tol);
        }
        assert_eq!(R::from_f64(3.0).hypot(R::from_f64(4.0)).to_f64(), 5.0);
        assert_eq!(R::from_f64(-2.0).abs().to_f64(), 2.0);
        assert_eq!(R::from_f64(5.0).clamp(R::ZERO, R::ONE).to_f64(), 1.0);
        assert!(!R::from_f64(f64::NAN).is_finite());
    }

    #[test]
    fn libm_matches_std_reference() {
        check::<f64>(1e-15);
        check::<f32>(2e-6);
    }

    /// The `std` feature's square roots are libm's bit for bit (both correctly rounded), so
    /// a host build computes exactly what the device does.
    #[test]
    fn std_and_libm_square_roots_are_bit_identical() {
        let mut x = 1e-30f32;
        while x < 1e30 {
            for y in [x, x * 1.000_001, f32::from_bits(x.to_bits() + 1)] {
                assert_eq!(Real::sqrt(y).to_bits(), libm::sqrtf(y).to_bits(), "{y}");
                let z = y as f64 * 1.000_000_000_1;
                assert_eq!(Real::sqrt(z).to_bits(), libm::sqrt(z).to_bits(), "{z}");
            }
            x *= 1.37;
        }
        for y in [
            0.0f32,
            -0.0,
            f32::MIN_POSITIVE,
            1e-45,
            f32::MAX,
            f32::INFINITY,
        ] {
            assert_eq!(Real::sqrt(y).to_bits(), libm::sqrtf(y).to_bits(), "{y}");
        }
        assert!(Real::sqrt(-1.0f32).is_nan() && libm::sqrtf(-1.0).is_nan());
    }

    #[test]
    fn fast32_sin_cos_is_close_to_libm() {
        let mut worst: f64 = 0.0;
        let mut x = -1000.0f64;
        while x < 1000.0 {
            let (s, c) = super::sin_cos_f32(x as f32);
            let (rs, rc) = libm::sincos(x as f32 as f64);
            worst = worst.max((s as f64 - rs).abs()).max((c as f64 - rc).abs());
            x += 0.0137;
        }
        assert!(worst < 1e-6, "worst error {worst:e}");
        assert!(super::sin_cos_f32(f32::NAN).0.is_nan());
        assert!(super::sin_cos_f32(f32::INFINITY).1.is_nan());
    }
}
