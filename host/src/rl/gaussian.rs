//! Diagonal Gaussian policies: SAC's tanh-squashed Gaussian (reparameterised) and PPO's plain
//! Gaussian, each dimension separately, with their gradients written out by hand.

/// `½·ln(2π)`.
pub const HALF_LN_2PI: f32 = 0.918_938_5;

/// `ln(1 + eˣ)` without overflow.
pub fn softplus(x: f32) -> f32 {
    if x > 0.0 {
        x + (-x).exp().ln_1p()
    } else {
        x.exp().ln_1p()
    }
}

/// `ln(1 − tanh²u)` computed stably as `2·(ln 2 − u − softplus(−2u))`.
pub fn log1m_tanh2(u: f32) -> f32 {
    2.0 * (std::f32::consts::LN_2 - u - softplus(-2.0 * u))
}

/// One dimension of SAC's squashed Gaussian: the pre-squash sample `u = μ + σ·ε`, the action
/// `a = tanh u` and `ln π(a|s)` (Haarnoja et al. 2018, appendix C, eq. 21).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Squashed {
    /// Pre-squash sample.
    pub u: f32,
    /// Action `tanh u`.
    pub a: f32,
    /// Log-density of `a` (this dimension's term).
    pub log_prob: f32,
}

/// Samples dimension `(mu, log_std)` with standard-normal noise `eps`.
pub fn squashed(mu: f32, log_std: f32, eps: f32) -> Squashed {
    let u = mu + log_std.exp() * eps;
    Squashed {
        u,
        a: u.tanh(),
        log_prob: -0.5 * eps * eps - log_std - HALF_LN_2PI - log1m_tanh2(u),
    }
}

/// Gradients of `L = g_a·a + c·ln π` for one [`squashed`] dimension with respect to
/// `(μ, log σ)`, holding the noise `ε` fixed (the reparameterisation trick):
/// `∂a/∂u = 1 − a²`, `∂ln π/∂u = 2·tanh u` and `∂u/∂log σ = σ·ε`, while the Gaussian term
/// `−ε²/2 − log σ` contributes `−1` to `∂ln π/∂log σ` only.
pub fn squashed_grad(s: &Squashed, log_std: f32, eps: f32, g_a: f32, c: f32) -> (f32, f32) {
    let du = g_a * (1.0 - s.a * s.a) + c * 2.0 * s.a;
    (du, du * log_std.exp() * eps - c)
}

/// `ln N(x; μ, σ)` for one dimension.
pub fn normal_log_prob(x: f32, mu: f32, log_std: f32) -> f32 {
    let z = (x - mu) * (-log_std).exp();
    -0.5 * z * z - log_std - HALF_LN_2PI
}

/// `(∂/∂μ, ∂/∂log σ)` of [`normal_log_prob`].
pub fn normal_log_prob_grad(x: f32, mu: f32, log_std: f32) -> (f32, f32) {
    let inv = (-log_std).exp();
    let z = (x - mu) * inv;
    (z * inv, z * z - 1.0)
}

/// Entropy of one Gaussian dimension, `½ + ½ln 2π + log σ` (its log σ-gradient is 1).
pub fn normal_entropy(log_std: f32) -> f32 {
    0.5 + HALF_LN_2PI + log_std
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn squashed_log_prob_matches_reference_formula() {
        // Reference: change of variables in f64, ln N(u; μ, σ) − ln(1 − tanh²u).
        for &(mu, ls, eps) in &[
            (0.3f64, -0.5f64, 0.7f64),
            (-1.2, 0.4, -1.1),
            (0.0, -2.0, 0.0),
            (2.0, 0.1, 1.5),
        ] {
            let s = squashed(mu as f32, ls as f32, eps as f32);
            let u = mu + ls.exp() * eps;
            let z = (u - mu) / ls.exp();
            let want = -0.5 * z * z
                - ls
                - 0.5 * (2.0 * std::f64::consts::PI).ln()
                - (1.0 - u.tanh().powi(2)).ln();
            assert!(
                (s.log_prob as f64 - want).abs() < 1e-5,
                "{} {want}",
                s.log_prob
            );
            assert!((s.a as f64 - u.tanh()).abs() < 1e-6);
        }
        // Stable where the naive formula overflows to −ln 0: u = 12.
        let s = squashed(12.0, -3.0, 0.0);
        assert!(s.log_prob.is_finite() && s.log_prob > 15.0);
        assert!((log1m_tanh2(12.0) - (4.0f32.ln() - 24.0)).abs() < 1e-4);
    }

    #[test]
    fn squashed_gradient_matches_central_differences() {
        // L(μ, log σ) = g·tanh(μ + σε) + c·ln π, ε fixed; f64 central differences of the
        // reference formula, tolerance 1e-3 relative (f32 analytic side).
        let l = |mu: f64, ls: f64, eps: f64, g: f64, c: f64| {
            let u = mu + ls.exp() * eps;
            let lp = -0.5 * eps * eps
                - ls
                - 0.5 * (2.0 * std::f64::consts::PI).ln()
                - (1.0 - u.tanh().powi(2)).ln();
            g * u.tanh() + c * lp
        };
        for &(mu, ls, eps, g, c) in &[
            (0.3, -0.5, 0.7, 1.3, 0.1),
            (-0.8, 0.2, -1.4, -0.7, 0.5),
            (1.1, -1.0, 0.3, 0.0, 1.0),
        ] {
            let s = squashed(mu as f32, ls as f32, eps as f32);
            let (gm, gl) = squashed_grad(&s, ls as f32, eps as f32, g as f32, c as f32);
            let h = 1e-6;
            let fm = (l(mu + h, ls, eps, g, c) - l(mu - h, ls, eps, g, c)) / (2.0 * h);
            let fl = (l(mu, ls + h, eps, g, c) - l(mu, ls - h, eps, g, c)) / (2.0 * h);
            assert!(
                (gm as f64 - fm).abs() < 1e-3 * (1.0 + fm.abs()),
                "{gm} {fm}"
            );
            assert!(
                (gl as f64 - fl).abs() < 1e-3 * (1.0 + fl.abs()),
                "{gl} {fl}"
            );
        }
    }

    #[test]
    fn normal_log_prob_and_gradient() {
        let (x, mu, ls) = (0.4f32, -0.3f32, -0.7f32);
        let sd = (ls as f64).exp();
        let want = -0.5 * ((x - mu) as f64 / sd).powi(2)
            - sd.ln()
            - 0.5 * (2.0 * std::f64::consts::PI).ln();
        assert!((normal_log_prob(x, mu, ls) as f64 - want).abs() < 1e-5);
        let h = 1e-3f32;
        let (gm, gl) = normal_log_prob_grad(x, mu, ls);
        let fm = (normal_log_prob(x, mu + h, ls) - normal_log_prob(x, mu - h, ls)) / (2.0 * h);
        let fl = (normal_log_prob(x, mu, ls + h) - normal_log_prob(x, mu, ls - h)) / (2.0 * h);
        assert!((gm - fm).abs() < 2e-3 * (1.0 + fm.abs()), "{gm} {fm}");
        assert!((gl - fl).abs() < 2e-3 * (1.0 + fl.abs()), "{gl} {fl}");
        assert!((normal_entropy(0.0) - 1.418_938_5).abs() < 1e-6);
    }
}
