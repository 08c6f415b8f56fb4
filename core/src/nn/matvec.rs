//! Register-blocked matrix–vector kernels: the dense layers' products over several rows and
//! several samples at once, with every output summed in exactly the order of the one-row,
//! one-sample kernels [`dot`](super::dot) and [`axpy`](super::axpy), so results are
//! bit-identical to them.
//!
//! Why blocking: a Cortex-M4F has no fused multiply-add and one load per value, so a plain
//! `dot` costs two loads and a multiply-accumulate (`vmla`) per two FLOPs, and an `axpy` two
//! loads, a `vmla` and a store. Holding a block of accumulators in the 32 FP registers lets
//! one loaded weight serve several samples and one loaded input several rows: 4 rows × 4
//! samples is 8 loads per 16 `vmla` (32 FLOPs). `vmla` rounds the product before adding,
//! exactly like a multiply then an add, so the compiler may use it without changing results.
//!
//! Summation orders kept (per output, over inputs or rows):
//! - [`dots`]: `dot`'s four interleaved chains (`i ≡ 0, 1, 2, 3 mod 4`), each sequential from
//!   zero, a sequential tail, combined as `((c0 + c1) + (c2 + c3)) + tail`. The chains are
//!   run one after another, so only one chain's block of accumulators is live.
//! - [`add_outer`]: each gradient element gets its samples' products in sample order.
//! - [`transposed`]: each output sums its rows in row order, starting from zero.
//!
//! The sizes of a block are chosen per group of samples (groups of 4, then 2, then 1) so a
//! block holds at most 16 accumulators; all loops have compile-time bounds.

use crate::math::Float;

/// Samples a caller should hand the kernels at once: the largest group a block serves from
/// one loaded weight (the sampler's candidates, the fine-tuner's flow terms).
pub const BLOCK_SAMPLES: usize = 4;

/// Rows per block for a group of `NS` samples (16 accumulators at most; 8 rows suffice
/// when a weight serves one or two samples, and divide the device's hidden width 56).
macro_rules! per_group {
    ($x:expr, |$g:ident, $s0:ident, $ns:tt, $rb:tt| $body:expr) => {{
        let mut $s0 = 0usize;
        while let Some($g) = $x.get($s0..).and_then(|r| r.first_chunk::<4>()) {
            {
                const $ns: usize = 4;
                const $rb: usize = 4;
                $body;
            }
            $s0 += 4;
        }
        if let Some($g) = $x.get($s0..).and_then(|r| r.first_chunk::<2>()) {
            {
                const $ns: usize = 2;
                const $rb: usize = 8;
                $body;
            }
            $s0 += 2;
        }
        if let Some($g) = $x.get($s0..).and_then(|r| r.first_chunk::<1>()) {
            const $ns: usize = 1;
            const $rb: usize = 8;
            $body;
        }
    }};
}

/// `emit(s, o, dot(w[o], x[s]))` for every row `o` of `w` and sample `s`, bit-identical to
/// [`dot`](super::dot). Each `(s, o)` is emitted once.
#[inline]
pub fn dots<T: Float, const I: usize, const N: usize>(
    w: &[[T; I]],
    x: [&[T; I]; N],
    mut emit: impl FnMut(usize, usize, T),
) {
    per_group!(x, |g, s0, NS, RB| dots_rows::<T, I, NS, RB>(
        w,
        g,
        &mut |s, o, v| emit(s0 + s, o, v)
    ));
}

#[inline]
fn dots_rows<T: Float, const I: usize, const NS: usize, const RB: usize>(
    w: &[[T; I]],
    x: &[&[T; I]; NS],
    emit: &mut impl FnMut(usize, usize, T),
) {
    let (blocks, rest) = w.as_chunks::<RB>();
    for (b, rows) in blocks.iter().enumerate() {
        dots_block(rows, x, &mut |r, s, v| emit(s, b * RB + r, v));
    }
    let o0 = blocks.len() * RB;
    for (r, row) in rest.iter().enumerate() {
        dots_block(core::array::from_ref(row), x, &mut |_, s, v| {
            emit(s, o0 + r, v)
        });
    }
}

/// `RB` rows × `NS` samples; `emit(r, s, value)`.
#[inline(always)]
fn dots_block<T: Float, const I: usize, const NS: usize, const RB: usize>(
    rows: &[[T; I]; RB],
    x: &[&[T; I]; NS],
    emit: &mut impl FnMut(usize, usize, T),
) {
    let wc: [&[[T; 4]]; RB] = core::array::from_fn(|r| rows[r].as_chunks::<4>().0);
    let xc: [&[[T; 4]]; NS] = core::array::from_fn(|s| x[s].as_chunks::<4>().0);
    let mut chain = [[[T::ZERO; NS]; RB]; 4];
    for (c, out) in chain.iter_mut().enumerate() {
        let mut acc = [[T::ZERO; NS]; RB];
        for k in 0..I / 4 {
            for r in 0..RB {
                let wv = wc[r][k][c];
                for s in 0..NS {
                    acc[r][s] += wv * xc[s][k][c];
                }
            }
        }
        *out = acc;
    }
    for r in 0..RB {
        let wt = rows[r].as_chunks::<4>().1;
        for s in 0..NS {
            let mut tail = T::ZERO;
            for (a, b) in wt.iter().zip(x[s].as_chunks::<4>().1) {
                tail += *a * *b;
            }
            let c = |j: usize| chain[j][r][s];
            emit(r, s, (c(0) + c(1)) + (c(2) + c(3)) + tail);
        }
    }
}

/// `g[o][i] += dy[s][o]·x[s][i]` for every sample `s` in order: the gradient of a dense
/// layer's weights, bit-identical to one [`axpy`](super::axpy) per row and sample.
#[inline]
pub fn add_outer<T: Float, const I: usize, const O: usize, const N: usize>(
    dy: [&[T; O]; N],
    x: [&[T; I]; N],
    g: &mut [[T; I]; O],
) {
    per_group!(x, |xg, s0, NS, RB| {
        if let Some(dg) = dy.get(s0..).and_then(|r| r.first_chunk::<NS>()) {
            add_outer_rows::<T, I, O, NS, RB>(dg, xg, g)
        }
    });
}

#[inline]
fn add_outer_rows<T: Float, const I: usize, const O: usize, const NS: usize, const RB: usize>(
    dy: &[&[T; O]; NS],
    x: &[&[T; I]; NS],
    g: &mut [[T; I]; O],
) {
    let (blocks, rest) = g.as_chunks_mut::<RB>();
    for (b, rows) in blocks.iter_mut().enumerate() {
        let d: [[T; NS]; RB] =
            core::array::from_fn(|r| core::array::from_fn(|s| dy[s][b * RB + r]));
        add_outer_block(rows, &d, x);
    }
    let o0 = blocks.len() * RB;
    for (r, row) in rest.iter_mut().enumerate() {
        let d = [core::array::from_fn(|s| dy[s][o0 + r])];
        add_outer_block(core::array::from_mut(row), &d, x);
    }
}

#[inline(always)]
fn add_outer_block<T: Float, const I: usize, const NS: usize, const RB: usize>(
    rows: &mut [[T; I]; RB],
    d: &[[T; NS]; RB],
    x: &[&[T; I]; NS],
) {
    for i in 0..I {
        for r in 0..RB {
            let mut v = rows[r][i];
            for s in 0..NS {
                v += d[r][s] * x[s][i];
            }
            rows[r][i] = v;
        }
    }
}

/// `dx[s] = Wᵀ dy[s]` (overwrites `dx`): each `dx[s][i]` is `0 + Σ_o dy[s][o]·w[o][i]` in row
/// order, bit-identical to zeroing `dx` and one [`axpy`](super::axpy) per row.
#[inline]
pub fn transposed<T: Float, const I: usize, const O: usize, const N: usize>(
    w: &[[T; I]; O],
    dy: [&[T; O]; N],
    dx: &mut [[T; I]; N],
) {
    per_group!(dy, |dg, s0, NS, RB| {
        if let Some(out) = dx.get_mut(s0..).and_then(|r| r.first_chunk_mut::<NS>()) {
            transposed_cols::<T, I, O, NS, RB>(w, dg, out)
        }
    });
}

#[inline]
fn transposed_cols<T: Float, const I: usize, const O: usize, const NS: usize, const CB: usize>(
    w: &[[T; I]; O],
    dy: &[&[T; O]; NS],
    dx: &mut [[T; I]; NS],
) {
    for b in 0..I / CB {
        let mut acc = [[T::ZERO; CB]; NS];
        for o in 0..O {
            let d: [T; NS] = core::array::from_fn(|s| dy[s][o]);
            let wc = &w[o].as_chunks::<CB>().0[b];
            for j in 0..CB {
                for s in 0..NS {
                    acc[s][j] += d[s] * wc[j];
                }
            }
        }
        for s in 0..NS {
            dx[s][b * CB..][..CB].copy_from_slice(&acc[s]);
        }
    }
    for i in I / CB * CB..I {
        let mut acc = [T::ZERO; NS];
        for o in 0..O {
            for s in 0..NS {
                acc[s] += dy[s][o] * w[o][i];
            }
        }
        for s in 0..NS {
            dx[s][i] = acc[s];
        }
    }
}

#[cfg(test)]
mod tests {
    //! Each kernel against the plain reference it replaces — one [`dot`] or [`axpy`] per row
    //! and sample — compared bit for bit, at shapes that exercise every block size, partial
    //! row and column blocks, input tails and sample groups of 4, 2 and 1.
    use super::super::{axpy, dot};
    use super::*;
    use crate::rng::SplitMix64;
    use rand_core::Rng;

    /// Values spread over many binades with both signs and some (signed) zeros, so any
    /// change of summation order shows in the bits.
    fn value(rng: &mut SplitMix64) -> f32 {
        let r = rng.next_u64();
        match r % 16 {
            0 => 0.0,
            1 => -0.0,
            _ => {
                let m = ((r >> 8) % 1_000_000) as f32 / 1_000_000.0 + 0.5;
                let e = ((r >> 32) % 24) as i32 - 12;
                let v = m * libm::powf(2.0, e as f32);
                if r >> 63 == 1 { -v } else { v }
            }
        }
    }

    fn fill<const L: usize>(rng: &mut SplitMix64) -> [f32; L] {
        core::array::from_fn(|_| value(rng))
    }

    fn bits<const L: usize>(x: &[f32; L]) -> [u32; L] {
        x.map(f32::to_bits)
    }

    fn check<const I: usize, const O: usize, const N: usize>(seed: u64) {
        let mut rng = SplitMix64::new(seed);
        let w: [[f32; I]; O] = core::array::from_fn(|_| fill(&mut rng));
        let x: [[f32; I]; N] = core::array::from_fn(|_| fill(&mut rng));
        let dy: [[f32; O]; N] = core::array::from_fn(|_| fill(&mut rng));
        let g0: [[f32; I]; O] = core::array::from_fn(|_| fill(&mut rng));

        // dots
        let mut got = [[f32::NAN; O]; N];
        let mut seen = [[0u8; O]; N];
        dots(&w, x.each_ref(), |s, o, v| {
            got[s][o] = v;
            seen[s][o] += 1;
        });
        assert!(seen.iter().flatten().all(|&c| c == 1), "each output once");
        for s in 0..N {
            let want: [f32; O] = core::array::from_fn(|o| dot(&w[o], &x[s]));
            assert_eq!(
                bits(&got[s]),
                bits(&want),
                "dots I {I} O {O} N {N} sample {s}"
            );
        }

        // add_outer
        let mut got = g0;
        add_outer(dy.each_ref(), x.each_ref(), &mut got);
        let mut want = g0;
        for s in 0..N {
            for o in 0..O {
                axpy(dy[s][o], &x[s], &mut want[o]);
            }
        }
        for o in 0..O {
            assert_eq!(
                bits(&got[o]),
                bits(&want[o]),
                "add_outer I {I} O {O} N {N} row {o}"
            );
        }

        // transposed
        let mut got = [[f32::NAN; I]; N];
        transposed(&w, dy.each_ref(), &mut got);
        for s in 0..N {
            let mut want = [0.0f32; I];
            for o in 0..O {
                axpy(dy[s][o], &w[o], &mut want);
            }
            assert_eq!(
                bits(&got[s]),
                bits(&want),
                "transposed I {I} O {O} N {N} sample {s}"
            );
        }
    }

    macro_rules! shapes {
        ($($i:literal $o:literal $n:literal),* $(,)?) => {
            $(check::<$i, $o, $n>(($i * 1000 + $o * 10 + $n) as u64);)*
        };
    }

    #[test]
    fn kernels_are_bit_identical_to_dot_and_axpy() {
        shapes!(
            56 56 1, 56 56 2, 56 56 3, 56 56 4, 56 56 5, 56 56 7, 56 56 9,
            56 1 1, 56 1 4, 1 56 4, 2 56 1, 2 56 4, 10 56 4, 10 56 1, 3 13 4,
            13 13 2, 13 20 3, 20 13 6, 5 7 1, 4 4 4, 1 1 1, 7 3 8, 64 12 4,
        );
    }

    /// The data above is sensitive to summation order: a plain left-to-right sum, and `dot`
    /// with its chains combined in another order, differ from `dot` in some output.
    #[test]
    fn the_test_data_tells_summation_orders_apart() {
        let mut rng = SplitMix64::new(9);
        let (mut seq_differs, mut comb_differs) = (false, false);
        for _ in 0..64 {
            let a: [f32; 56] = fill(&mut rng);
            let b: [f32; 56] = fill(&mut rng);
            let d = dot(&a, &b);
            let seq = a.iter().zip(&b).fold(0.0f32, |s, (x, y)| s + x * y);
            let mut c = [0.0f32; 4];
            for (k, (x, y)) in a.iter().zip(&b).enumerate() {
                c[k % 4] += x * y;
            }
            let comb = ((c[0] + c[2]) + (c[1] + c[3])) + 0.0;
            seq_differs |= seq.to_bits() != d.to_bits();
            comb_differs |= comb.to_bits() != d.to_bits();
        }
        assert!(seq_differs && comb_differs);
    }
}
