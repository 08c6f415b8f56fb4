//! The env names that existed before per-parameter edits resolve to bit-identical arms, so
//! old run folders resume and old results stay comparable.
//!
//! `data/fault-params-3f12bcc.txt` was written by main at 3f12bcc (before edits existed):
//! per line `name|steps after onset|` and the f64 bits of every `ReacherParams` field
//! (ranges as lo, hi or NaN, NaN when unlimited).

use faultflow_core::{FaultSpec, ReacherParams};

fn fields(p: &ReacherParams) -> Vec<f64> {
    let mut v = Vec::new();
    for r in p.joint_range {
        v.extend(r.unwrap_or([f64::NAN, f64::NAN]));
    }
    v.extend(p.damping);
    v.extend(p.armature);
    v.extend(p.gear);
    v.extend([
        p.ctrl_limit,
        p.link0_length,
        p.link1_length,
        p.link_radius,
        p.fingertip_radius,
    ]);
    v.extend(p.fingertip_pos);
    v.extend([p.link1_bend, p.density]);
    v.extend(p.solref);
    v.extend(p.solimp);
    v.extend([p.timestep, p.frame_skip as f64]);
    v
}

#[test]
fn old_env_names_resolve_to_the_same_arms() {
    let text = include_str!("data/fault-params-3f12bcc.txt");
    let mut checked = 0;
    for line in text.lines() {
        let mut parts = line.split('|');
        let name = parts.next().expect("name");
        let steps: u64 = parts.next().expect("steps").parse().expect("steps");
        let want: Vec<u64> = parts
            .map(|h| u64::from_str_radix(h, 16).expect("hex"))
            .collect();
        let p = FaultSpec::parse(name)
            .unwrap_or_else(|e| panic!("{name}: {e}"))
            .params_at(&ReacherParams::HEALTHY, steps);
        assert_eq!(p.link1_kink, None, "{name}");
        let got: Vec<u64> = fields(&p).iter().map(|x| x.to_bits()).collect();
        assert_eq!(got, want, "{name} at {steps}");
        checked += 1;
    }
    assert_eq!(checked, 160);
}
