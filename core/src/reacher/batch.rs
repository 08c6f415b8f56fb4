//! `N` arms stepped together: the scalar plant's arithmetic, lane by lane, in f64.
//!
//! Each lane has its own model (a fault per lane) and state. The state is kept as structure
//! of arrays (`[f64; N]` per quantity) and every formula of [`Plant`] is written as a loop
//! over lanes, in the same order of operations, so the compiler vectorises across arms and
//! every lane's result is the scalar plant's bit for bit. The rare branches fall back to the
//! scalar code for the lanes that take them: joint-limit contact ([`limit_forces`]), libm's
//! slow argument ranges (see [`lanes`]), and a lane whose `frame_skip` differs from lane 0's.

// Lane loops index several arrays by the same lane on purpose: that is what vectorises.
#![allow(clippy::needless_range_loop)]

use super::lanes::{hypot, sin_cos};
use super::model::ReacherModel;
use super::plant::{ACT, OBS, Plant, PlantError, PlantState, limit_forces};

/// Two lane arrays (a 2-vector per lane).
type Pair<const N: usize> = [[f64; N]; 2];

/// The models' constants as lane arrays.
#[derive(Clone, Debug)]
struct LaneModels<const N: usize> {
    m1: [f64; N],
    m00: [f64; N],
    m01: [f64; N],
    m11: [f64; N],
    p1: Pair<N>,
    c1: Pair<N>,
    fingertip: Pair<N>,
    gear: Pair<N>,
    damping: Pair<N>,
    ctrl_limit: [f64; N],
    /// Joint range per lane; ±∞ where the joint is unlimited (never in contact then).
    lo: Pair<N>,
    hi: Pair<N>,
    h: [f64; N],
}

impl<const N: usize> LaneModels<N> {
    fn new(models: &[ReacherModel<f64>; N]) -> Self {
        let mut s = Self {
            m1: [0.0; N],
            m00: [0.0; N],
            m01: [0.0; N],
            m11: [0.0; N],
            p1: [[0.0; N]; 2],
            c1: [[0.0; N]; 2],
            fingertip: [[0.0; N]; 2],
            gear: [[0.0; N]; 2],
            damping: [[0.0; N]; 2],
            ctrl_limit: [0.0; N],
            lo: [[f64::NEG_INFINITY; N]; 2],
            hi: [[f64::INFINITY; N]; 2],
            h: [0.0; N],
        };
        for (l, m) in models.iter().enumerate() {
            s.set(l, m);
        }
        s
    }

    fn set(&mut self, l: usize, m: &ReacherModel<f64>) {
        self.m1[l] = m.m1;
        self.m00[l] = m.m00;
        self.m01[l] = m.m01;
        self.m11[l] = m.m11;
        self.ctrl_limit[l] = m.ctrl_limit;
        self.h[l] = m.h;
        for i in 0..2 {
            self.p1[i][l] = m.p1[i];
            self.c1[i][l] = m.c1[i];
            self.fingertip[i][l] = m.fingertip[i];
            self.gear[i][l] = m.gear[i];
            self.damping[i][l] = m.damping[i];
            let (lo, hi) = m.limits[i].map_or((f64::NEG_INFINITY, f64::INFINITY), |j| (j.lo, j.hi));
            self.lo[i][l] = lo;
            self.hi[i][l] = hi;
        }
    }
}

/// `N` simulated arms (f64), each with its own model; lane `l` computes exactly what a
/// [`Plant`] with that lane's model and state does.
#[derive(Clone, Debug)]
pub struct BatchPlant<const N: usize> {
    models: [ReacherModel<f64>; N],
    lm: LaneModels<N>,
    q: Pair<N>,
    v: Pair<N>,
    target: Pair<N>,
    tip: Pair<N>,
    /// `(sin, cos)` of `q[0]` and of `q[1]` (libm's values): the observation's, and the first
    /// RK4 stage's `sin_cos(q1)`, computed once when `q` changes.
    sc: [Pair<N>; 2],
}

/// `(sin, cos)` lane arrays.
type SinCos<const N: usize> = ([f64; N], [f64; N]);

#[inline]
fn all_lanes<const N: usize>(f: impl FnMut(usize) -> f64) -> [f64; N] {
    core::array::from_fn(f)
}

impl<const N: usize> BatchPlant<N> {
    /// Lanes that are copies of `plants` (models, states and fingertips).
    pub fn from_plants(plants: &[Plant<f64>; N]) -> Self {
        let models = core::array::from_fn(|l| *plants[l].model());
        let mut b = Self {
            lm: LaneModels::new(&models),
            models,
            q: [[0.0; N]; 2],
            v: [[0.0; N]; 2],
            target: [[0.0; N]; 2],
            tip: [[0.0; N]; 2],
            sc: [[[0.0; N]; 2]; 2],
        };
        for (l, p) in plants.iter().enumerate() {
            b.load(l, p);
        }
        b
    }

    fn load(&mut self, l: usize, p: &Plant<f64>) {
        let s = p.state();
        let tip = p.fingertip();
        for i in 0..2 {
            self.q[i][l] = s.qpos[i];
            self.v[i][l] = s.qvel[i];
            self.target[i][l] = s.qpos[2 + i];
            self.tip[i][l] = tip[i];
            let (sn, cs) = libm::sincos(s.qpos[i]);
            self.sc[i][0][l] = sn;
            self.sc[i][1][l] = cs;
        }
    }

    /// Lane `lane` as a scalar plant (model, state and fingertip); `None` past `N`.
    pub fn lane(&self, lane: usize) -> Option<Plant<f64>> {
        let m = *self.models.get(lane)?;
        let two = |a: &Pair<N>| [a[0][lane], a[1][lane]];
        Some(Plant::from_parts(
            m,
            two(&self.q),
            two(&self.v),
            two(&self.target),
            two(&self.tip),
        ))
    }

    /// Makes lane `lane` a copy of `plant`; `None` past `N`.
    pub fn set_lane(&mut self, lane: usize, plant: &Plant<f64>) -> Option<()> {
        self.set_model(lane, *plant.model())?;
        self.load(lane, plant);
        Some(())
    }

    /// Lane `lane`'s model; `None` past `N`.
    pub fn model(&self, lane: usize) -> Option<&ReacherModel<f64>> {
        self.models.get(lane)
    }

    /// Replaces lane `lane`'s model, keeping its state; `None` past `N`.
    pub fn set_model(&mut self, lane: usize, model: ReacherModel<f64>) -> Option<()> {
        *self.models.get_mut(lane)? = model;
        self.lm.set(lane, &model);
        Some(())
    }

    /// Sets lane `lane`'s state as [`Plant::set_state`] does; `None` past `N`.
    pub fn set_state(
        &mut self,
        lane: usize,
        state: PlantState<f64>,
    ) -> Option<Result<(), PlantError>> {
        let mut p = self.lane(lane)?;
        let r = p.set_state(state);
        self.load(lane, &p);
        Some(r)
    }

    /// Lane `lane`'s state; `None` past `N`.
    pub fn state(&self, lane: usize) -> Option<PlantState<f64>> {
        (lane < N).then(|| PlantState {
            qpos: [
                self.q[0][lane],
                self.q[1][lane],
                self.target[0][lane],
                self.target[1][lane],
            ],
            qvel: [self.v[0][lane], self.v[1][lane], 0.0, 0.0],
        })
    }

    /// Every lane's fingertip ([`Plant::fingertip`]) as `[x, y]` lane arrays.
    pub fn fingertips(&self) -> [[f64; N]; 2] {
        self.tip
    }

    /// Every lane's fingertip–target distance ([`Plant::distance`]).
    pub fn distances(&self) -> [f64; N] {
        let dx = all_lanes(|l| self.tip[0][l] - self.target[0][l]);
        let dy = all_lanes(|l| self.tip[1][l] - self.target[1][l]);
        hypot(&dx, &dy)
    }

    /// Every lane's observation ([`Plant::observation`]).
    pub fn observations(&self) -> [[f64; OBS]; N] {
        let mut out = [[0.0; OBS]; N];
        self.observations_into(&mut out);
        out
    }

    /// [`Self::observations`] written into `out`.
    pub fn observations_into(&self, out: &mut [[f64; OBS]; N]) {
        let [[s0, c0], [s1, c1]] = &self.sc;
        for l in 0..N {
            out[l] = [
                c0[l],
                c1[l],
                s0[l],
                s1[l],
                self.target[0][l],
                self.target[1][l],
                self.v[0][l],
                self.v[1][l],
                self.tip[0][l] - self.target[0][l],
                self.tip[1][l] - self.target[1][l],
            ];
        }
    }

    /// [`Plant::forward_kinematics`] of every lane, given `sin_cos(q1)`.
    #[inline(always)]
    fn forward_kinematics(&self, q: &Pair<N>, sc1: &SinCos<N>) -> Pair<N> {
        let m = &self.lm;
        let (s1, c1) = sc1;
        let (s0, c0) = sin_cos(&q[0]);
        let mut out = [[0.0; N]; 2];
        for l in 0..N {
            let (fx, fy) = (m.fingertip[0][l], m.fingertip[1][l]);
            let x = m.p1[0][l] + c1[l] * fx - s1[l] * fy;
            let y = m.p1[1][l] + s1[l] * fx + c1[l] * fy;
            out[0][l] = c0[l] * x - s0[l] * y;
            out[1][l] = s0[l] * x + c0[l] * y;
        }
        out
    }

    /// [`Plant::forces`]' accelerations of every lane, given `sin_cos(q1)`.
    // Inlined so the four stages keep their lane arrays in registers, not on the stack.
    #[inline(always)]
    fn accel(&self, q: &Pair<N>, v: &Pair<N>, tau: &Pair<N>, sc1: &SinCos<N>) -> Pair<N> {
        let m = &self.lm;
        let two = 1.0 + 1.0;
        let (s, c) = sc1;
        let mut minv = [[0.0; N]; 3];
        let mut acc = [[0.0; N]; 2];
        let mut contact = [false; N];
        for l in 0..N {
            let (cx, cy) = (m.c1[0][l], m.c1[1][l]);
            let (px, py) = (m.p1[0][l], m.p1[1][l]);
            let (s, c) = (s[l], c[l]);
            let g = px * (c * cx - s * cy) + py * (s * cx + c * cy);
            let dg = px * (-s * cx - c * cy) + py * (c * cx - s * cy);
            let m1 = m.m1[l];
            let m00 = m.m00[l] + two * m1 * g;
            let m01 = m.m01[l] + m1 * g;
            let m11 = m.m11[l];
            let (v0, v1) = (v[0][l], v[1][l]);
            let bias0 = m1 * dg * (two * v0 * v1 + v1 * v1);
            let bias1 = -(m1 * dg * v0 * v0);
            let passive0 = -(m.damping[0][l] * v0);
            let passive1 = -(m.damping[1][l] * v1);
            let f0 = tau[0][l] + passive0 - bias0;
            let f1 = tau[1][l] + passive1 - bias1;
            let inv_det = 1.0 / (m00 * m11 - m01 * m01);
            let i00 = m11 * inv_det;
            let i01 = -(m01 * inv_det);
            let i11 = m00 * inv_det;
            minv[0][l] = i00;
            minv[1][l] = i01;
            minv[2][l] = i11;
            acc[0][l] = i00 * f0 + i01 * f1;
            acc[1][l] = i01 * f0 + i11 * f1;
            let (q0, q1) = (q[0][l], q[1][l]);
            // `|`, not `||`: no branches, so the loop vectorises.
            contact[l] =
                (q0 < m.lo[0][l]) | (q0 > m.hi[0][l]) | (q1 < m.lo[1][l]) | (q1 > m.hi[1][l]);
        }
        let mut fc = [[0.0; N]; 2];
        if contact.iter().any(|&b| b) {
            for l in 0..N {
                if contact[l] {
                    let mi = [[minv[0][l], minv[1][l]], [minv[1][l], minv[2][l]]];
                    let f = limit_forces(
                        &self.models[l],
                        [q[0][l], q[1][l]],
                        [v[0][l], v[1][l]],
                        &mi,
                        [acc[0][l], acc[1][l]],
                    );
                    fc[0][l] = f[0];
                    fc[1][l] = f[1];
                }
            }
        }
        let mut out = [[0.0; N]; 2];
        for l in 0..N {
            out[0][l] = acc[0][l] + minv[0][l] * fc[0][l] + minv[1][l] * fc[1][l];
            out[1][l] = acc[1][l] + minv[1][l] * fc[0][l] + minv[2][l] * fc[1][l];
        }
        out
    }

    /// One env step of every lane ([`Plant::step`] per lane); a lane's error leaves that lane
    /// as it was and touches no other lane.
    pub fn step(&mut self, ctrl: &[[f64; ACT]; N]) -> [Result<(), PlantError>; N] {
        self.step_lanes(ctrl, &[true; N])
    }

    /// [`Self::step`] of the lanes marked `active`; the others are left as they are (`Ok`).
    pub fn step_lanes(
        &mut self,
        ctrl: &[[f64; ACT]; N],
        active: &[bool; N],
    ) -> [Result<(), PlantError>; N] {
        // Eight lanes take the step compiled in this crate ([`step_lanes_8`]).
        let plant: &mut dyn core::any::Any = self;
        if let (Some(p), Ok(c), Ok(a)) = (
            plant.downcast_mut::<BatchPlant<8>>(),
            <&[[f64; ACT]; 8]>::try_from(ctrl.as_slice()),
            <&[bool; 8]>::try_from(active.as_slice()),
        ) {
            let res = step_lanes_8(p, c, a);
            return core::array::from_fn(|l| res.get(l).copied().unwrap_or(Ok(())));
        }
        self.step_lanes_here(ctrl, active)
    }

    /// [`Self::step_lanes`], compiled in the crate that instantiates it.
    #[inline(always)]
    fn step_lanes_here(
        &mut self,
        ctrl: &[[f64; ACT]; N],
        active: &[bool; N],
    ) -> [Result<(), PlantError>; N] {
        let mut res = [Ok(()); N];
        let frame_skip = self.models.first().map_or(0, |m| m.frame_skip);
        // Lanes the vector code leaves alone: inactive, refused, or another frame_skip.
        let mut skip = [false; N];
        for l in 0..N {
            let finite = ctrl[l].iter().all(|x| x.is_finite());
            if active[l] && !finite {
                res[l] = Err(PlantError::NonFiniteControl);
            }
            skip[l] = !active[l] || !finite || self.models[l].frame_skip != frame_skip;
        }
        let m = &self.lm;
        let mut tau = [[0.0; N]; 2];
        for i in 0..2 {
            for l in 0..N {
                // Real::clamp's order of comparisons (−lim first, then lim).
                let lim = m.ctrl_limit[l];
                let x = if skip[l] { 0.0 } else { ctrl[l][i] };
                let x = if -lim > x { -lim } else { x };
                let x = if lim < x { lim } else { x };
                tau[i][l] = m.gear[i][l] * x;
            }
        }
        let two = 1.0 + 1.0;
        let half_h: [f64; N] = all_lanes(|l| m.h[l] / two);
        let sixth_h: [f64; N] = all_lanes(|l| m.h[l] / 6.0);
        let h = m.h;
        let (mut q, mut v) = (self.q, self.v);
        let mut stage_q = q;
        // sin_cos(q1) at the start of each physics step (the cache for the first).
        let mut sc_q1: SinCos<N> = (self.sc[1][0], self.sc[1][1]);
        let mut sc_stage = sc_q1;
        let mut q1 = [[0.0; N]; 2];
        let mut v1 = [[0.0; N]; 2];
        let mut q2 = [[0.0; N]; 2];
        let mut v2 = [[0.0; N]; 2];
        let mut q3 = [[0.0; N]; 2];
        let mut v3 = [[0.0; N]; 2];
        for _ in 0..frame_skip {
            let a0 = self.accel(&q, &v, &tau, &sc_q1);
            for i in 0..2 {
                for l in 0..N {
                    q1[i][l] = q[i][l] + half_h[l] * v[i][l];
                    v1[i][l] = v[i][l] + half_h[l] * a0[i][l];
                }
            }
            let a1 = self.accel(&q1, &v1, &tau, &sin_cos(&q1[1]));
            for i in 0..2 {
                for l in 0..N {
                    q2[i][l] = q[i][l] + half_h[l] * v1[i][l];
                    v2[i][l] = v[i][l] + half_h[l] * a1[i][l];
                }
            }
            let a2 = self.accel(&q2, &v2, &tau, &sin_cos(&q2[1]));
            for i in 0..2 {
                for l in 0..N {
                    q3[i][l] = q[i][l] + h[l] * v2[i][l];
                    v3[i][l] = v[i][l] + h[l] * a2[i][l];
                }
            }
            sc_stage = sin_cos(&q3[1]);
            let a3 = self.accel(&q3, &v3, &tau, &sc_stage);
            stage_q = q3;
            for i in 0..2 {
                for l in 0..N {
                    let dq = v[i][l] + two * v1[i][l] + two * v2[i][l] + v3[i][l];
                    let dv = a0[i][l] + two * a1[i][l] + two * a2[i][l] + a3[i][l];
                    q[i][l] += sixth_h[l] * dq;
                    v[i][l] += sixth_h[l] * dv;
                }
            }
            sc_q1 = sin_cos(&q[1]);
        }
        let tip = self.forward_kinematics(&stage_q, &sc_stage);
        let sc_q0 = sin_cos(&q[0]);
        for l in 0..N {
            if skip[l] {
                continue;
            }
            let finite = q[0][l].is_finite()
                && q[1][l].is_finite()
                && v[0][l].is_finite()
                && v[1][l].is_finite();
            if !finite {
                res[l] = Err(PlantError::Diverged);
                continue;
            }
            for i in 0..2 {
                self.q[i][l] = q[i][l];
                self.v[i][l] = v[i][l];
                self.tip[i][l] = tip[i][l];
            }
            self.sc[0][0][l] = sc_q0.0[l];
            self.sc[0][1][l] = sc_q0.1[l];
            self.sc[1][0][l] = sc_q1.0[l];
            self.sc[1][1][l] = sc_q1.1[l];
        }
        // A lane with its own frame_skip takes the scalar plant's step.
        for l in 0..N {
            if active[l]
                && res[l].is_ok()
                && self.models[l].frame_skip != frame_skip
                && let Some(mut p) = self.lane(l)
            {
                res[l] = p.step(ctrl[l]);
                self.load(l, &p);
            }
        }
        res
    }
}

/// The 8-lane step, compiled once, here: a generic step is compiled in the crate that uses
/// it, and in the host's release build (four codegen units, crate-local ThinLTO) LLVM left
/// its lane loops, the sin/cos among them, scalar for AVX2, while in one codegen unit they
/// vectorise, the same bits (docs/speed.md, "Many arms at once"). The core is built in one
/// unit (`Cargo.toml`), so every user of `BatchPlant<8>` gets the vector code.
#[inline(never)]
fn step_lanes_8(
    plant: &mut BatchPlant<8>,
    ctrl: &[[f64; ACT]; 8],
    active: &[bool; 8],
) -> [Result<(), PlantError>; 8] {
    plant.step_lanes_here(ctrl, active)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fault::{FaultKind, FaultSpec};
    use crate::reacher::ReacherParams;
    use crate::rng::SplitMix64;

    const N: usize = 8;

    /// A different arm per lane: healthy, each study fault, a narrow range (contact on
    /// most steps), limits on both joints, and another frame_skip.
    fn lane_params(l: usize) -> ReacherParams {
        let h = ReacherParams::HEALTHY;
        let fault = |k: FaultKind, s: f64| {
            let mut p = h;
            k.apply(&mut p, s);
            p
        };
        match l % 8 {
            0 => h,
            1 => fault(FaultKind::ReducedRange, 1.0),
            2 => fault(FaultKind::IncreasedDamping, 1.0),
            3 => {
                // Another solimp power (libm's general pow in the contact forces).
                let mut p = fault(FaultKind::ActuatorDamage, 1.0);
                p.solimp[4] = 3.0;
                p
            }
            4 => fault(FaultKind::StructuralDamage, 1.0),
            5 => {
                let mut p = fault(FaultKind::ReducedRange, 1.4);
                p.joint_range[0] = Some([-0.3, 0.4]);
                p
            }
            6 => FaultSpec::parse("rom@0.7 + damping@0.5 + actuator@0.3 + structural@0.5")
                .unwrap()
                .params_at(&h, 0),
            _ => {
                let mut p = fault(FaultKind::ReducedRange, 1.2);
                p.frame_skip = 3;
                p
            }
        }
    }

    fn plants(rng: &mut SplitMix64) -> [Plant<f64>; N] {
        core::array::from_fn(|l| {
            let m = ReacherModel::new(&lane_params(l)).unwrap();
            let s = PlantState {
                qpos: [
                    rng.uniform(-3.0, 3.0),
                    rng.uniform(-0.5, 0.5),
                    rng.uniform(-0.2, 0.2),
                    rng.uniform(-0.2, 0.2),
                ],
                qvel: [rng.uniform(-5.0, 5.0), rng.uniform(-5.0, 5.0), 0.0, 0.0],
            };
            Plant::new(m, s).unwrap()
        })
    }

    fn same_bits(a: &[f64], b: &[f64]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// Lane by lane against independent scalar plants over thousands of steps: random and
    /// saturating controls (joint-limit contact on both joints), NaN and infinite controls
    /// in some lanes, occasional new states, per-lane faults. States, fingertips,
    /// observations, distances and errors must be bit-identical.
    #[test]
    fn lanes_match_scalar_plants_bit_for_bit() {
        let mut rng = SplitMix64::new(3);
        let mut single = plants(&mut rng);
        let mut batch = BatchPlant::<N>::from_plants(&single);
        let (mut contacts, mut refused) = (0, 0);
        for step in 0..4000 {
            let ctrl: [[f64; ACT]; N] = core::array::from_fn(|_| {
                let big = if rng.uniform(0.0, 1.0) < 0.3 {
                    4.0
                } else {
                    1.0
                };
                let mut a = [rng.uniform(-big, big), rng.uniform(-big, big)];
                let u = rng.uniform(0.0, 1.0);
                if u < 0.01 {
                    a[0] = f64::NAN;
                } else if u < 0.02 {
                    a[1] = f64::NEG_INFINITY;
                }
                a
            });
            let got = batch.step(&ctrl);
            for l in 0..N {
                let want = single[l].step(ctrl[l]);
                assert_eq!(got[l], want, "step {step} lane {l}");
                refused += usize::from(want.is_err());
                let b = batch.lane(l).unwrap();
                let (sb, ss) = (b.state(), single[l].state());
                assert!(same_bits(&sb.qpos, &ss.qpos), "step {step} lane {l}");
                assert!(same_bits(&sb.qvel, &ss.qvel), "step {step} lane {l}");
                assert!(same_bits(&b.fingertip(), &single[l].fingertip()));
                let lim = single[l].model().limits[1].unwrap();
                contacts += usize::from(ss.qpos[1] < lim.lo || ss.qpos[1] > lim.hi);
            }
            let obs = batch.observations();
            let dist = batch.distances();
            for l in 0..N {
                assert!(same_bits(&obs[l], &single[l].observation()), "step {step}");
                assert!(
                    same_bits(&[dist[l]], &[single[l].distance()]),
                    "step {step}"
                );
            }
            if step % 97 == 0 {
                let l = step % N;
                let s = PlantState {
                    qpos: [rng.uniform(-9.0, 9.0), 0.1, 0.05, -0.1],
                    qvel: [rng.uniform(-50.0, 50.0), 20.0, 0.0, 0.0],
                };
                assert_eq!(batch.set_state(l, s), Some(single[l].set_state(s)));
            }
        }
        // The test exercised what it claims to.
        assert!(contacts > 1000, "{contacts}");
        assert!(refused > 200, "{refused}");
    }

    /// Another lane count takes the generic step, not [`step_lanes_8`]: the same bits.
    #[test]
    fn three_lanes_match_scalar_plants_bit_for_bit() {
        let mut rng = SplitMix64::new(5);
        let eight = plants(&mut rng);
        let mut single = [eight[0].clone(), eight[1].clone(), eight[5].clone()];
        let mut batch = BatchPlant::<3>::from_plants(&single);
        for step in 0..2000 {
            let ctrl: [[f64; ACT]; 3] =
                core::array::from_fn(|_| [rng.uniform(-3.0, 3.0), rng.uniform(-3.0, 3.0)]);
            let got = batch.step(&ctrl);
            for l in 0..3 {
                assert_eq!(got[l], single[l].step(ctrl[l]), "step {step} lane {l}");
                let (sb, ss) = (batch.state(l).unwrap(), single[l].state());
                assert!(same_bits(&sb.qpos, &ss.qpos), "step {step} lane {l}");
                assert!(same_bits(&sb.qvel, &ss.qvel), "step {step} lane {l}");
            }
        }
    }

    #[test]
    fn inactive_and_out_of_range_lanes() {
        let mut rng = SplitMix64::new(4);
        let single = plants(&mut rng);
        let mut batch = BatchPlant::<N>::from_plants(&single);
        let mut active = [true; N];
        active[2] = false;
        let res = batch.step_lanes(&[[0.5, -0.5]; N], &active);
        assert!(res.iter().all(|r| r.is_ok()));
        assert_eq!(batch.state(2), Some(single[2].state()));
        assert_ne!(batch.state(1), Some(single[1].state()));
        assert!(batch.lane(N).is_none() && batch.state(N).is_none());
        assert!(batch.set_model(N, *single[0].model()).is_none());
        let bad = PlantState {
            qpos: [f64::NAN; 4],
            qvel: [0.0; 4],
        };
        let before = batch.state(3);
        assert_eq!(
            batch.set_state(3, bad),
            Some(Err(PlantError::NonFiniteState))
        );
        assert_eq!(batch.state(3), before);
    }
}
