//! Uniform access to a network's parameters as a few contiguous blocks, which is all that
//! Adam, gradient clipping, zeroing and the finite-difference tests need.

use crate::math::Float;

/// A value made of `BLOCKS` contiguous runs of scalars (a layer: weights and biases; a
/// network: its layers' blocks in order). The same type serves as parameters, gradient and
/// optimiser moments.
pub trait Params<T: Float> {
    /// Number of blocks; `block(i)` for `i ≥ BLOCKS` is empty.
    const BLOCKS: usize;

    /// A value with every scalar zero.
    fn zeroed() -> Self
    where
        Self: Sized;

    /// Block `i` (empty when out of range).
    fn block(&self, i: usize) -> &[T];

    /// Block `i`, mutable (empty when out of range).
    fn block_mut(&mut self, i: usize) -> &mut [T];

    /// Total number of scalars.
    fn param_count(&self) -> usize {
        (0..Self::BLOCKS).map(|i| self.block(i).len()).sum()
    }

    /// Sets every scalar to `v` (e.g. zeroing a gradient before accumulating).
    fn fill(&mut self, v: T) {
        for i in 0..Self::BLOCKS {
            self.block_mut(i).fill(v);
        }
    }

    /// Copies all scalars from `other`.
    fn copy_from(&mut self, other: &Self) {
        for i in 0..Self::BLOCKS {
            self.block_mut(i).copy_from_slice(other.block(i));
        }
    }

    /// `Σ x²` over all scalars.
    fn sq_norm(&self) -> T {
        let mut s = T::ZERO;
        for i in 0..Self::BLOCKS {
            s += super::dot(self.block(i), self.block(i));
        }
        s
    }

    /// Multiplies every scalar by `k`.
    fn scale(&mut self, k: T) {
        for i in 0..Self::BLOCKS {
            for x in self.block_mut(i).iter_mut() {
                *x *= k;
            }
        }
    }

    /// True when no scalar is NaN or infinite.
    fn all_finite(&self) -> bool {
        (0..Self::BLOCKS).all(|i| self.block(i).iter().all(|x| x.is_finite()))
    }

    /// Scalar number `idx` in block order, if it exists.
    fn get(&self, mut idx: usize) -> Option<T> {
        for i in 0..Self::BLOCKS {
            let b = self.block(i);
            if idx < b.len() {
                return Some(b[idx]);
            }
            idx -= b.len();
        }
        None
    }

    /// Sets scalar number `idx` in block order; false when out of range.
    fn set(&mut self, mut idx: usize, v: T) -> bool {
        for i in 0..Self::BLOCKS {
            let b = self.block_mut(i);
            if idx < b.len() {
                b[idx] = v;
                return true;
            }
            idx -= b.len();
        }
        false
    }
}
