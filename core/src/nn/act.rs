//! Activation functions. ReLU works in place on a layer's output; softplus (the flow
//! network's output, keeping F ≥ 0) is scalar and lives on [`Float`].

use crate::math::Float;

/// `x ← max(x, 0)` elementwise.
#[inline]
pub fn relu<T: Float, const N: usize>(x: &mut [T; N]) {
    for v in x.iter_mut() {
        *v = relu1(*v);
    }
}

/// `max(x, 0)` of one value (what [`relu`] does to each; the dense layers apply it as they
/// store an output).
#[inline]
pub fn relu1<T: Float>(x: T) -> T {
    // `<=` rather than `max` so a NaN propagates instead of being hidden as 0.
    if x <= T::ZERO { T::ZERO } else { x }
}

/// Back-propagates through [`relu`] given its *output* `y`: `dy ← dy · [y > 0]`.
/// (The output suffices because ReLU's output is positive exactly where it passes.)
#[inline]
pub fn relu_backward<T: Float, const N: usize>(y: &[T; N], dy: &mut [T; N]) {
    for (d, v) in dy.iter_mut().zip(y) {
        if v.partial_cmp(&T::ZERO) != Some(core::cmp::Ordering::Greater) {
            *d = T::ZERO;
        }
    }
}
