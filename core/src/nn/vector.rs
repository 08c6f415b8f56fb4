//! The vector kernels every layer is written with (one home, fixed summation order).

use crate::math::Float;
use rand_core::Rng;

/// Uniform in `[0, 1)` from 24 random bits, so `f32` and `f64` runs draw identical numbers.
#[inline]
pub fn unit<T: Float, R: Rng + ?Sized>(rng: &mut R) -> T {
    // Exact in f32 (24 bits, a power-of-two scale), so the same value as forming it in f64;
    // and without f64, which a Cortex-M4F only has in software.
    T::from_f32((rng.next_u64() >> 40) as u32 as f32 * (1.0 / (1u32 << 24) as f32))
}

/// `Σ a[i]·b[i]` with four independent accumulators: fixed summation order (so results are
/// reproducible bit for bit), and no loop-carried dependency on one register, which lets the
/// compiler pipeline or vectorise it.
#[inline]
pub fn dot<T: Float>(a: &[T], b: &[T]) -> T {
    let n = a.len().min(b.len());
    let (a, b) = (&a[..n], &b[..n]);
    let mut acc = [T::ZERO; 4];
    let mut ca = a.chunks_exact(4);
    let mut cb = b.chunks_exact(4);
    for (x, y) in (&mut ca).zip(&mut cb) {
        acc[0] += x[0] * y[0];
        acc[1] += x[1] * y[1];
        acc[2] += x[2] * y[2];
        acc[3] += x[3] * y[3];
    }
    let mut tail = T::ZERO;
    for (x, y) in ca.remainder().iter().zip(cb.remainder()) {
        tail += *x * *y;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3]) + tail
}

/// `y[i] += alpha·x[i]`.
#[inline]
pub fn axpy<T: Float>(alpha: T, x: &[T], y: &mut [T]) {
    for (yi, xi) in y.iter_mut().zip(x) {
        *yi += alpha * *xi;
    }
}
