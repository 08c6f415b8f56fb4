//! Which targets an arm can reach: some pose within its joint ranges puts the fingertip's
//! centre within one fingertip radius of the target.
//!
//! With joint 0 unlimited (every arm the study uses) the reachable set is an annulus about
//! the base, computed exactly. With joint 0 limited it is computed on a grid of joint-1
//! angles ([`GRID`] samples plus both limits), to within a couple of millimetres.

use super::params::ReacherParams;
use core::f64::consts::{PI, TAU};

/// Joint-1 samples for arms whose joint 0 is limited.
pub const GRID: usize = 256;

/// True when some `x + 2πk` lies in `[lo, hi]`.
fn contains_angle(lo: f64, hi: f64, x: f64) -> bool {
    let k = libm::ceil((lo - x) / TAU);
    x + TAU * k <= hi
}

/// The fingertip in body 0's frame at joint-1 angle `q1`.
fn fingertip(p: &ReacherParams, q1: f64) -> [f64; 2] {
    let f = p.fingertip_in_link1();
    let (s, c) = libm::sincos(q1);
    [p.link0_length + c * f[0] - s * f[1], s * f[0] + c * f[1]]
}

/// Joint 1's range, the full turn when unlimited.
fn joint1_range(p: &ReacherParams) -> [f64; 2] {
    p.joint_range[1].unwrap_or([-PI, PI])
}

/// The fingertip's distances from the base over joint 1's range, `[nearest, farthest]`.
pub fn radius_range(p: &ReacherParams) -> [f64; 2] {
    let f = p.fingertip_in_link1();
    let l0 = p.link0_length;
    let fl2 = f[0] * f[0] + f[1] * f[1];
    // r²(q1) = l0² + |f|² + 2·l0·|f|·cos(q1 + φ).
    let phi = libm::atan2(f[1], f[0]);
    let [lo, hi] = joint1_range(p);
    let r2 = |cos: f64| l0 * l0 + fl2 + 2.0 * l0 * libm::sqrt(fl2) * cos;
    let ends = [libm::cos(lo + phi), libm::cos(hi + phi)];
    let cmax = if contains_angle(lo, hi, -phi) {
        1.0
    } else {
        ends[0].max(ends[1])
    };
    let cmin = if contains_angle(lo, hi, PI - phi) {
        -1.0
    } else {
        ends[0].min(ends[1])
    };
    [libm::sqrt(r2(cmin).max(0.0)), libm::sqrt(r2(cmax).max(0.0))]
}

/// The closest the fingertip's centre can come to `target` (m).
pub fn distance_to_reach(p: &ReacherParams, target: [f64; 2]) -> f64 {
    let rho = libm::hypot(target[0], target[1]);
    let Some([a, b]) = p.joint_range[0] else {
        let [rmin, rmax] = radius_range(p);
        return (rmin - rho).max(rho - rmax).max(0.0);
    };
    let theta = libm::atan2(target[1], target[0]);
    let [lo, hi] = joint1_range(p);
    let mut best = f64::INFINITY;
    for k in 0..=GRID {
        let q1 = lo + (hi - lo) * k as f64 / GRID as f64;
        let tip = fingertip(p, q1);
        let r = libm::hypot(tip[0], tip[1]);
        let psi = libm::atan2(tip[1], tip[0]);
        let d = if contains_angle(a, b, theta - psi) {
            libm::fabs(rho - r)
        } else {
            // Nearest end of the arc the fingertip sweeps with joint 0.
            let end = |q0: f64| {
                let (s, c) = libm::sincos(q0);
                let w = [c * tip[0] - s * tip[1], s * tip[0] + c * tip[1]];
                libm::hypot(w[0] - target[0], w[1] - target[1])
            };
            end(a).min(end(b))
        };
        best = best.min(d);
    }
    best
}

/// Whether the arm can touch `target` with its fingertip.
pub fn reachable(p: &ReacherParams, target: [f64; 2]) -> bool {
    distance_to_reach(p, target) <= p.fingertip_radius
}

/// The fraction of targets uniform in the disc of radius `disc` (gymnasium's draw, 0.2)
/// that the arm can reach: exact with joint 0 unlimited, on an equal-area grid otherwise.
pub fn fraction_in_disc(p: &ReacherParams, disc: f64) -> f64 {
    if p.joint_range[0].is_none() {
        let [rmin, rmax] = radius_range(p);
        let tol = p.fingertip_radius;
        let lo = (rmin - tol).clamp(0.0, disc);
        let hi = (rmax + tol).clamp(0.0, disc);
        return ((hi * hi - lo * lo) / (disc * disc)).max(0.0);
    }
    const RINGS: usize = 48;
    const SPOKES: usize = 96;
    let mut hit = 0usize;
    for i in 0..RINGS {
        // Ring radii at equal-area midpoints.
        let r = disc * libm::sqrt((i as f64 + 0.5) / RINGS as f64);
        for j in 0..SPOKES {
            let a = TAU * (j as f64 + 0.5) / SPOKES as f64;
            let (s, c) = libm::sincos(a);
            hit += reachable(p, [r * c, r * s]) as usize;
        }
    }
    hit as f64 / (RINGS * SPOKES) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    const H: ReacherParams = ReacherParams::HEALTHY;

    #[test]
    fn healthy_arm_reaches_its_annulus() {
        let [rmin, rmax] = radius_range(&H);
        // Joint 1 stops at ±3 rad, short of folding back (π): nearest is r(3).
        let want_min = libm::sqrt(0.01 + 0.0121 + 2.0 * 0.1 * 0.11 * libm::cos(3.0));
        assert!((rmin - want_min).abs() < 1e-15, "{rmin} {want_min}");
        assert!((rmax - 0.21).abs() < 1e-15);
        assert!(reachable(&H, [0.15, 0.0]));
        assert!(reachable(&H, [0.0, 0.0195]));
        assert!(!reachable(&H, [0.0, 0.005]));
        assert!(fraction_in_disc(&H, 0.2) > 0.99);
    }

    #[test]
    fn reduced_range_leaves_the_rim() {
        let mut p = H;
        p.joint_range[1] = Some([-1.0, 1.0]);
        let [rmin, _] = radius_range(&p);
        let want = libm::sqrt(0.0221 + 0.022 * libm::cos(1.0));
        assert!((rmin - want).abs() < 1e-15);
        let f = fraction_in_disc(&p, 0.2);
        let exact = (0.04 - (want - 0.01) * (want - 0.01)) / 0.04;
        assert!((f - exact).abs() < 1e-12, "{f}");
        assert!(!reachable(&p, [0.1, 0.0]));
        assert!(reachable(&p, [0.0, 0.19]));
    }

    #[test]
    fn the_grid_agrees_with_the_annulus() {
        // A joint-0 limit of the whole turn reaches what no limit reaches.
        let mut p = H;
        p.joint_range[1] = Some([-1.0, 1.0]);
        let exact = fraction_in_disc(&p, 0.2);
        p.joint_range[0] = Some([-PI, PI]);
        let grid = fraction_in_disc(&p, 0.2);
        assert!((grid - exact).abs() < 0.02, "{grid} {exact}");
        // Half a turn of joint 0 reaches half of that annulus, plus what joint 1 sweeps
        // sideways (the fingertip's bearing moves with joint 1 by up to ~0.5 rad each way).
        p.joint_range[0] = Some([-PI / 2.0, PI / 2.0]);
        let half = fraction_in_disc(&p, 0.2);
        assert!(half > 0.5 * exact && half < 0.8 * exact, "{half} {exact}");
        assert!(!reachable(&p, [-0.19, 0.0]));
        assert!(reachable(&p, [0.19, 0.0]));
    }

    #[test]
    fn bent_link_moves_the_annulus() {
        let mut p = H;
        p.link1_bend = PI / 4.0;
        p.joint_range[1] = Some([-1.0, 1.0]);
        let [rmin, rmax] = radius_range(&p);
        // The bend shifts joint 1's zero: r(q1) with cos(q1 + π/4), max at q1 = −π/4.
        assert!((rmax - 0.21).abs() < 1e-12);
        let want = libm::sqrt(0.0221 + 0.022 * libm::cos(1.0 + PI / 4.0));
        assert!((rmin - want).abs() < 1e-12);
    }
}
