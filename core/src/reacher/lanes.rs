//! libm's `sincos` and `hypot` for `N` values at once, bit for bit.
//!
//! The batched plant ([`super::BatchPlant`]) must compute exactly what the scalar plant does,
//! and the scalar plant calls `libm::sincos` and `libm::hypot` (fdlibm's algorithms). These
//! are the same algorithms written as straight-line code over lanes, so the compiler can
//! keep all lanes in vector registers: fdlibm's Cody–Waite reduction by π/2 (the fixed
//! multiples for |x| ≤ 9π/4, the rounded quotient up to 2²⁰·π/2), its degree-13/14 kernel
//! polynomials, and hypot's split squares. Lanes that need the rare paths (a second
//! reduction round, huge or non-finite arguments, hypot's rescaling) are recomputed with
//! libm itself, so every input gets libm's answer.

use crate::real::Real;

// fdlibm's reduction constants: 2/π, and π/2 split into a 33-bit head and its tail.
const INV_PIO2: f64 = f64::from_bits(0x3FE4_5F30_6DC9_C883);
const PIO2_1: f64 = f64::from_bits(0x3FF9_21FB_5440_0000);
const PIO2_1T: f64 = f64::from_bits(0x3DD0_B461_1A62_6331);
/// 1.5·2⁵²: adding and subtracting it rounds to an integer (round to nearest).
const TO_INT: f64 = 1.5 / f64::EPSILON;

// fdlibm's minimax coefficients of sin on [−π/4, π/4].
const S1: f64 = f64::from_bits(0xBFC5_5555_5555_5549);
const S2: f64 = f64::from_bits(0x3F81_1111_1110_F8A6);
const S3: f64 = f64::from_bits(0xBF2A_01A0_19C1_61D5);
const S4: f64 = f64::from_bits(0x3EC7_1DE3_57B1_FE7D);
const S5: f64 = f64::from_bits(0xBE5A_E5E6_8A2B_9CEB);
const S6: f64 = f64::from_bits(0x3DE5_D93A_5ACF_D57C);
// ... and of cos.
const C1: f64 = f64::from_bits(0x3FA5_5555_5555_554C);
const C2: f64 = f64::from_bits(0xBF56_C16C_16C1_5177);
const C3: f64 = f64::from_bits(0x3EFA_01A0_19CB_1590);
const C4: f64 = f64::from_bits(0xBE92_7E4F_809C_52AD);
const C5: f64 = f64::from_bits(0x3E21_EE9E_BDB4_B1C4);
const C6: f64 = f64::from_bits(0xBDA8_FAE9_BE88_38D4);

/// `(sin x, cos x)` of every lane, equal bit for bit to `libm::sincos`.
///
/// Written without branches (`&`/`|` on booleans, selects) so the loop vectorises.
#[inline(always)]
pub fn sin_cos<const N: usize>(x: &[f64; N]) -> ([f64; N], [f64; N]) {
    let mut s = [0.0; N];
    let mut c = [0.0; N];
    let mut slow = [false; N];
    for l in 0..N {
        let xl = x[l];
        let bits = xl.to_bits();
        let ix = (bits >> 32) & 0x7fff_ffff;
        let negative = (bits >> 63) != 0;
        // |x| ≤ π/4: no reduction; below 2⁻²⁷·√2 the answer is (x, 1).
        let small = ix <= 0x3fe9_21fb;
        let tiny = ix < 0x3e46_a09e;
        // Up to 9π/4 fdlibm subtracts a fixed multiple k·π/2 chosen from the high word,
        // except near multiples of π/2 where it takes the general (medium) path.
        let fixed = (ix <= 0x401c_463b)
            & !((ix <= 0x400f_6a7a) & ((ix & 0xfffff) == 0x921fb))
            & (ix != 0x4012_d97c)
            & (ix != 0x4019_21fb);
        let k = if ix > 0x4002_d97c { 2.0 } else { 1.0 };
        let k = if ix > 0x400f_6a7a { 3.0 } else { k };
        let k = if ix > 0x4015_fdbc { 4.0 } else { k };
        let k = if negative { -k } else { k };
        let rounded = (xl * INV_PIO2 + TO_INT) - TO_INT;
        let f_n = if fixed { k } else { rounded };
        let f_n = if small { 0.0 } else { f_n };
        // One Cody–Waite round (x − n·π/2 good to 85 bits); the medium path checks whether
        // cancellation asks for more, and such lanes are left to libm.
        let r = xl - f_n * PIO2_1;
        let w = f_n * PIO2_1T;
        let red0 = r - w;
        let red1 = (r - red0) - w;
        let ex = ix >> 20;
        let ey = (red0.to_bits() >> 52) & 0x7ff;
        slow[l] = !small & !fixed & ((ix >= 0x4139_21fb) | (ex > ey + 16));
        let y0 = if small { xl } else { red0 };
        let y1 = if small { 0.0 } else { red1 };
        // The kernels (fdlibm's __kernel_sin with iy = 0 or 1, and __kernel_cos).
        let z = y0 * y0;
        let w = z * z;
        let rs = S2 + z * (S3 + z * S4) + z * w * (S5 + z * S6);
        let v = z * y0;
        let sin_exact = y0 + v * (S1 + z * rs);
        let sin_tail = y0 - ((z * (0.5 * y1 - v * rs) - y1) - v * S1);
        let ks = if small { sin_exact } else { sin_tail };
        let rc = z * (C1 + z * (C2 + z * C3)) + w * w * (C4 + z * (C5 + z * C6));
        let hz = 0.5 * z;
        let one_hz = 1.0 - hz;
        let kc = one_hz + (((1.0 - one_hz) - hz) + (z * rc - y0 * y1));
        // Quadrant n mod 4: (s, c), (c, −s), (−s, −c), (−c, s). n is a whole number below
        // 2²⁰ in magnitude (or a slow lane), so n + 1.5·2⁵² is exact and its low mantissa
        // bits are n mod 4 in two's complement.
        let n = (f_n + TO_INT).to_bits();
        let swap = (n & 1) != 0;
        let sl = if swap { kc } else { ks };
        let cl = if swap { ks } else { kc };
        let sl = if (n & 2) != 0 { -sl } else { sl };
        let cl = if (n.wrapping_add(1) & 2) != 0 {
            -cl
        } else {
            cl
        };
        s[l] = if tiny { xl } else { sl };
        c[l] = if tiny { 1.0 } else { cl };
    }
    if slow.iter().any(|&b| b) {
        for l in 0..N {
            if slow[l] {
                (s[l], c[l]) = libm::sincos(x[l]);
            }
        }
    }
    (s, c)
}

/// fdlibm's exact square of `x` as `hi + lo` (Dekker's split at 2²⁷ + 1).
#[inline(always)]
fn square(x: f64) -> (f64, f64) {
    const SPLIT: f64 = 134_217_728.0 + 1.0;
    let xc = x * SPLIT;
    let xh = x - xc + xc;
    let xl = x - xh;
    let hi = x * x;
    let lo = xh * xh - hi + 2.0 * xh * xl + xl * xl;
    (hi, lo)
}

/// `sqrt(x² + y²)` of every lane, equal bit for bit to `libm::hypot`.
#[inline(always)]
pub fn hypot<const N: usize>(x: &[f64; N], y: &[f64; N]) -> [f64; N] {
    let mut out = [0.0; N];
    let mut slow = [false; N];
    for l in 0..N {
        let ua = x[l].to_bits() & (u64::MAX >> 1);
        let ub = y[l].to_bits() & (u64::MAX >> 1);
        let (ux, uy) = if ua < ub { (ub, ua) } else { (ua, ub) };
        let ex = ux >> 52;
        let ey = uy >> 52;
        // Non-finite, zero, very unequal or rescaled arguments: libm's own paths.
        slow[l] = (ey == 0x7ff)
            | (ex == 0x7ff)
            | (uy == 0)
            | (ex > ey + 64)
            | (ex > 0x3ff + 510)
            | (ey < 0x3ff - 450);
        let (hx, lx) = square(f64::from_bits(ux));
        let (hy, ly) = square(f64::from_bits(uy));
        out[l] = Real::sqrt(ly + lx + hy + hx);
    }
    if slow.iter().any(|&b| b) {
        for l in 0..N {
            if slow[l] {
                out[l] = libm::hypot(x[l], y[l]);
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::SplitMix64;

    fn check_sin_cos(xs: &[f64; 8]) {
        let (s, c) = sin_cos(xs);
        for l in 0..8 {
            let (es, ec) = libm::sincos(xs[l]);
            assert_eq!(s[l].to_bits(), es.to_bits(), "sin({:e})", xs[l]);
            assert_eq!(c[l].to_bits(), ec.to_bits(), "cos({:e})", xs[l]);
        }
    }

    /// Random angles of every size, the boundaries of fdlibm's ranges and its special
    /// inputs (±0, subnormals, near multiples of π/2, huge, infinite, NaN).
    #[test]
    fn sin_cos_is_libm_bit_for_bit() {
        let mut rng = SplitMix64::new(11);
        let mut xs = [0.0; 8];
        for i in 0..200_000 {
            for x in xs.iter_mut() {
                let scale = [0.5, 1.0, 4.0, 8.0, 30.0, 1e3, 1e6, 1e7][i % 8];
                *x = rng.uniform(-scale, scale);
            }
            check_sin_cos(&xs);
        }
        let mut special = std::vec![
            0.0,
            -0.0,
            1e-300,
            -5e-324,
            1e-9,
            f64::MIN_POSITIVE,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            1e300,
            -1e20,
            1.6e6,
            1.7e6,
        ];
        // High words at and around every threshold, and multiples of π/2 ± a few ulps.
        for hw in [
            0x3e46_a09eu64,
            0x3fe9_21fb,
            0x4002_d97c,
            0x400f_6a7a,
            0x4012_d97c,
            0x4015_fdbc,
            0x4019_21fb,
            0x401c_463b,
            0x4139_21fb,
            0x3ff9_21fb,
            0x4009_21fb,
        ] {
            for d in [-1i64, 0, 1] {
                for lo in [0u64, 0x5444_2d18, 0xffff_ffff, 0x8000_0000] {
                    let b = (((hw as i64 + d) as u64) << 32) | lo;
                    special.push(f64::from_bits(b));
                    special.push(-f64::from_bits(b));
                }
            }
        }
        for k in 1..200 {
            let m = k as f64 * core::f64::consts::FRAC_PI_2;
            for u in -3i64..=3 {
                special.push(f64::from_bits((m.to_bits() as i64 + u) as u64));
                special.push(-f64::from_bits((m.to_bits() as i64 + u) as u64));
            }
        }
        for chunk in special.chunks(8) {
            let mut xs = [0.3; 8];
            xs[..chunk.len()].copy_from_slice(chunk);
            check_sin_cos(&xs);
        }
    }

    #[test]
    fn hypot_is_libm_bit_for_bit() {
        let mut rng = SplitMix64::new(12);
        let check = |a: &[f64; 8], b: &[f64; 8]| {
            let h = hypot(a, b);
            for l in 0..8 {
                let e = libm::hypot(a[l], b[l]);
                assert_eq!(h[l].to_bits(), e.to_bits(), "hypot({:e}, {:e})", a[l], b[l]);
            }
        };
        for i in 0..200_000 {
            let mut a = [0.0; 8];
            let mut b = [0.0; 8];
            for l in 0..8 {
                let scale = [0.4, 1e-3, 1e-8, 1.0, 1e3][(i + l) % 5];
                a[l] = rng.uniform(-scale, scale);
                b[l] = rng.uniform(-0.4, 0.4) * [1.0, 1e-20, 1e-5][l % 3];
            }
            check(&a, &b);
        }
        let sp = [
            0.0,
            -0.0,
            f64::INFINITY,
            f64::NAN,
            1e300,
            1e-300,
            5e-324,
            3.0,
            -4.0,
        ];
        for &p in &sp {
            for &q in &sp {
                check(&[p; 8], &[q; 8]);
            }
        }
    }
}
