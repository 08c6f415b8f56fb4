//! The arm's geometry from its readings: link 0's length and the fingertip's vector in link
//! 1's frame, by recursive least squares.
//!
//! The fingertip is `tip = R(q0)·(p1 + R(q1)·f)` with `p1 = (L0, 0)`, so turning the reading
//! back by `q0` gives two equations linear in `x = (L0, fx, fy)`:
//! `R(−q0)·tip = (L0 + cos q1·fx − sin q1·fy, sin q1·fx + cos q1·fy)`. The normal equations
//! are summed with exponential forgetting and solved each time (3×3, with a small ridge
//! toward the current estimate so that a pose that never changes `q1` still gives an answer).
//! (The plant's reading of the fingertip is the kinematics of the last RK4 stage, which
//! differs from that of the final angles by `h²/6·(a0 − 2a1 + a2)`: negligible.)

/// Geometry estimate and its normal equations.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Kinematics {
    /// `(L0, fx, fy)` (m).
    x: [f32; 3],
    // f64: with `q1` barely moving the system is near rank two, and Cramer's rule in f32
    // loses the answer.
    a: [[f64; 3]; 3],
    b: [f64; 3],
}

/// The 3×3 symmetric solve by Cramer's rule; `None` when singular.
fn solve3(a: &[[f64; 3]; 3], b: &[f64; 3]) -> Option<[f64; 3]> {
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(a);
    if !(d.abs() > 1e-30 && d.is_finite()) {
        return None;
    }
    let mut out = [0.0; 3];
    for (k, o) in out.iter_mut().enumerate() {
        let mut m = *a;
        for (row, &bi) in m.iter_mut().zip(b) {
            row[k] = bi;
        }
        *o = det(&m) / d;
    }
    out.iter().all(|v| v.is_finite()).then_some(out)
}

impl Kinematics {
    /// Starts at `(L0, fx, fy)`, with no evidence.
    pub fn new(x: [f32; 3]) -> Self {
        Self {
            x,
            a: [[0.0; 3]; 3],
            b: [0.0; 3],
        }
    }

    /// The estimate `(L0, fx, fy)`.
    pub fn estimate(&self) -> [f32; 3] {
        self.x
    }

    /// The fingertip the estimate predicts at joint angles `q`.
    pub fn predict(&self, q: [f32; 2]) -> [f32; 2] {
        let [l0, fx, fy] = self.x;
        let (s1, c1) = libm::sincosf(q[1]);
        let (s0, c0) = libm::sincosf(q[0]);
        let x = l0 + c1 * fx - s1 * fy;
        let y = s1 * fx + c1 * fy;
        [c0 * x - s0 * y, s0 * x + c0 * y]
    }

    /// Keeps `keep` of the evidence (0 after a detected change: the next readings decide).
    pub fn forget(&mut self, keep: f64) {
        self.a.iter_mut().flatten().for_each(|v| *v *= keep);
        self.b.iter_mut().for_each(|v| *v *= keep);
    }

    /// Adds one reading (angles, fingertip) with forgetting factor `lambda` and ridge `ridge`.
    pub fn push(&mut self, q: [f32; 2], tip: [f32; 2], lambda: f32, ridge: f32) {
        let (lambda, ridge) = (f64::from(lambda), f64::from(ridge));
        let (s0, c0) = libm::sincos(f64::from(q[0]));
        let (s1, c1) = libm::sincos(f64::from(q[1]));
        let tip = tip.map(f64::from);
        // R(−q0)·tip.
        let y = [c0 * tip[0] + s0 * tip[1], -s0 * tip[0] + c0 * tip[1]];
        let rows = [[1.0, c1, -s1], [0.0, s1, c1]];
        self.forget(lambda);
        for (row, yi) in rows.iter().zip(y) {
            for i in 0..3 {
                for j in 0..3 {
                    self.a[i][j] += row[i] * row[j];
                }
                self.b[i] += row[i] * yi;
            }
        }
        let mut a = self.a;
        let mut b = self.b;
        for i in 0..3 {
            a[i][i] += ridge;
            b[i] += ridge * f64::from(self.x[i]);
        }
        if let Some(x) = solve3(&a, &b) {
            self.x = x.map(|v| v as f32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recovers_link0_and_a_bent_fingertip() {
        let truth = Kinematics::new([0.13, 0.08, 0.05]);
        let mut k = Kinematics::new([0.1, 0.11, 0.0]);
        for i in 0..60 {
            let q = [0.3 * i as f32, 1.7 * libm::sinf(0.4 * i as f32)];
            k.push(q, truth.predict(q), 0.99, 1e-4);
        }
        for (a, b) in k.estimate().iter().zip(truth.estimate()) {
            assert!((a - b).abs() < 1e-4, "{:?}", k.estimate());
        }
        // One pose repeated cannot separate L0 from fx: the ridge keeps the answer finite.
        let mut k = Kinematics::new([0.1, 0.11, 0.0]);
        for _ in 0..50 {
            k.push([0.2, 0.0], truth.predict([0.2, 0.0]), 0.99, 1e-4);
        }
        assert!(k.estimate().iter().all(|v| v.is_finite()));
        let p = k.predict([0.2, 0.0]);
        let t = truth.predict([0.2, 0.0]);
        assert!((p[0] - t[0]).abs() < 1e-3 && (p[1] - t[1]).abs() < 1e-3);
    }
}
