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
}
