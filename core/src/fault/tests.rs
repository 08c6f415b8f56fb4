use super::*;
use core::f64::consts::{FRAC_PI_2, FRAC_PI_4, PI};
use std::string::{String, ToString};

const H: ReacherParams = ReacherParams::HEALTHY;

fn params(spec: &str) -> ReacherParams {
    FaultSpec::parse(spec).unwrap().params_at(&H, 0)
}

fn reason(spec: &str) -> Reason {
    FaultSpec::parse(spec).unwrap_err().reason
}

#[test]
fn presets_are_the_studys() {
    assert_eq!(params("rom").joint_range[1], Some([-1.0, 1.0]));
    assert_eq!(params("damping").damping, [1.0, 5.0]);
    assert_eq!(params("actuator").gear, [100.0, 100.0]);
    let p = params("structural");
    assert_eq!(p.link1_bend, FRAC_PI_4);
    let f = p.fingertip_in_link1();
    assert!((f[0] - 0.0777817459305).abs() < 1e-12 && (f[1] - 0.0777817459305).abs() < 1e-12);
    assert_eq!(params("normal"), H);
}

#[test]
fn coded_presets_are_the_authors_xml() {
    assert_eq!(params("rom-xml").joint_range, [None, Some([-0.5, 0.5])]);
    assert_eq!(params("damping-xml").damping, [10.0, 10.0]);
    assert_eq!(params("actuator-xml").gear, [50.0, 50.0]);
    assert_eq!(params("structural-xml").link_radius, 0.1);
    assert_eq!(
        params("structural-l-xml").link1_kink,
        Some([0.5, FRAC_PI_2])
    );
    // Severity interpolates every edit of the preset from the arm it applies to.
    assert_eq!(params("damping-xml@0.5").damping, [5.5, 5.5]);
    assert_eq!(params("rom-xml@0.5").joint_range[1], Some([-1.75, 1.75]));
    for p in Preset::ALL {
        let spec = FaultSpec::parse(p.name()).unwrap();
        assert_eq!(spec.to_string(), p.name());
    }
}

#[test]
fn severity_coupling_and_progression() {
    let s = FaultSpec::parse("damping@0.5 + actuator~100").unwrap();
    let p0 = s.params_at(&H, 0);
    assert_eq!(p0.damping[1], 3.0);
    assert_eq!(p0.gear, [200.0, 200.0]);
    assert_eq!(s.params_at(&H, 50).gear, [150.0, 150.0]);
    assert_eq!(s.params_at(&H, 1000).gear, [100.0, 100.0]);
    assert_eq!(s.settle_steps(), 100);
    assert_eq!(s.to_string(), "damping@0.5+actuator~100");
    assert_eq!(FaultSpec::parse(&s.to_string()).unwrap(), s);
    assert_eq!(params("rom@0"), H);
}

#[test]
fn edits_set_what_they_name() {
    let p = params("gear[0]=150");
    assert_eq!(p.gear, [150.0, 200.0]);
    assert_eq!(params("damping=10").damping, [10.0, 10.0]);
    assert_eq!(params("damping=2,7").damping, [2.0, 7.0]);
    assert_eq!(
        params("range[1]=-0.5:0.5").joint_range[1],
        Some([-0.5, 0.5])
    );
    assert_eq!(params("range[0]=-2:2").joint_range[0], Some([-2.0, 2.0]));
    assert_eq!(params("range[1]=none").joint_range[1], None);
    assert_eq!(params("range=-1:1").joint_range, [Some([-1.0, 1.0]); 2]);
    assert_eq!(params("link_radius=0.1").link_radius, 0.1);
    assert_eq!(params("bend=-30deg").link1_bend, -30.0 * PI / 180.0);
    assert_eq!(params("link1_bend=0.5").link1_bend, 0.5);
    assert_eq!(params("kink=0.5:90deg").link1_kink, Some([0.5, FRAC_PI_2]));
    assert_eq!(
        params("fingertip_pos=0.12,0.01").fingertip_pos,
        [0.12, 0.01]
    );
    assert_eq!(params("fingertip_pos[1]=0.02").fingertip_pos, [0.11, 0.02]);
    assert_eq!(params("solimp[2]=0.002").solimp[2], 0.002);
    assert_eq!(params("frame_skip=4").frame_skip, 4);
    assert_eq!(params("gear=2e+2+density=1.5e3").density, 1500.0);
    // Severity moves the parameter part of the way; a ramp makes it gradual.
    assert_eq!(params("gear[1]=100@0.5").gear, [200.0, 150.0]);
    let s = FaultSpec::parse("link_radius=0.1~100").unwrap();
    assert_eq!(s.params_at(&H, 0).link_radius, 0.01);
    assert!((s.params_at(&H, 50).link_radius - 0.055).abs() < 1e-15);
    assert_eq!(s.params_at(&H, 100).link_radius, 0.1);
    // A limit the joint did not have appears whole once the severity is above 0.
    let s = FaultSpec::parse("range[0]=-2:2~10").unwrap();
    assert_eq!(s.params_at(&H, 0).joint_range[0], None);
    assert_eq!(s.params_at(&H, 1).joint_range[0], Some([-2.0, 2.0]));
    // A kink grows from straight.
    let s = FaultSpec::parse("kink=0.5:1@0.5").unwrap();
    assert_eq!(s.params_at(&H, 0).link1_kink, Some([0.5, 0.5]));
}

#[test]
fn items_apply_left_to_right() {
    assert_eq!(params("damping=10+damping").damping, [10.0, 50.0]);
    assert_eq!(params("damping+damping=10").damping, [10.0, 10.0]);
    assert_eq!(params("gear=100+gear[0]=150").gear, [150.0, 100.0]);
    // The text's kinds touch different fields, so their order never mattered.
    assert_eq!(params("structural+rom"), params("rom+structural"));
}

#[test]
fn display_round_trips() {
    for s in [
        "normal",
        "rom",
        "gear[0]=150+damping=10@0.5",
        "range[1]=-0.5:0.5~200+structural-l-xml",
        "bend=-30deg+kink=0.25:45deg",
        "fingertip_pos=0.1,0.02+solref=0.03,1.5+solimp[0]=0.8",
        "frame_skip=3+timestep=0.005",
        "range[0]=none+kink=none",
        "targets=reachable",
        "rom-xml+targets=reachable",
        "damping@0.3~77+gear=1e-3",
    ] {
        let spec = FaultSpec::parse(s).unwrap();
        let text = spec.to_string();
        assert_eq!(FaultSpec::parse(&text).unwrap(), spec, "{s} -> {text}");
    }
    assert_eq!(
        FaultSpec::parse("targets=reachable").unwrap().targets(),
        Targets::Reachable
    );
    assert!(FaultSpec::parse("targets=reachable").unwrap().is_healthy());
}

#[test]
fn between_makes_the_arm_it_was_given() {
    let mut t = H;
    t.damping = [3.0, 7.0];
    t.gear[1] = -50.0;
    t.joint_range = [Some([-2.0, 2.5]), None];
    t.link_radius = 0.05;
    t.link1_kink = Some([0.3, 1.0]);
    t.link1_bend = -0.4;
    t.solimp[3] = 0.4;
    t.frame_skip = 5;
    t.fingertip_pos = [0.12, 0.0];
    let spec = FaultSpec::between(&H, &t).unwrap();
    assert_eq!(spec.params_at(&H, 0), t);
    let again = FaultSpec::parse(&spec.to_string()).unwrap();
    assert_eq!(again.params_at(&H, 0), t);
    assert_eq!(FaultSpec::between(&H, &H).unwrap(), FaultSpec::HEALTHY);
    let mut bad = H;
    bad.density = -1.0;
    assert_eq!(
        FaultSpec::between(&H, &bad),
        Err(Reason::Params(ParamError::NotPositive("density")))
    );
}

#[test]
fn bad_specs_are_rejected() {
    assert_eq!(reason(""), Reason::Empty);
    assert_eq!(reason("romm"), Reason::UnknownFault);
    assert_eq!(reason("rom+"), Reason::Empty);
    assert_eq!(reason("rom@x"), Reason::BadSeverity);
    assert_eq!(reason("rom@nan"), Reason::SeverityOutOfRange(1.4));
    assert_eq!(reason("rom@1.5"), Reason::SeverityOutOfRange(1.4));
    assert_eq!(reason("damping@-1"), Reason::SeverityOutOfRange(20.0));
    assert_eq!(reason("rom~-3"), Reason::BadRamp);
    assert_eq!(reason("rom+rom@0.5"), Reason::Duplicate);
    assert_eq!(reason("damping-xml+damping-xml"), Reason::Duplicate);
    assert_eq!(reason("dampng=3"), Reason::Edit(EditError::UnknownField));
    assert_eq!(
        reason("link_radius[0]=3"),
        Reason::Edit(EditError::UnknownField)
    );
    assert_eq!(
        reason("gear[2]=3"),
        Reason::Edit(EditError::BadIndex(Field::Gear(Which::One(2))))
    );
    assert_eq!(reason("gear=nan"), Reason::Edit(EditError::NotFinite));
    assert_eq!(reason("gear=inf"), Reason::Edit(EditError::NotFinite));
    assert_eq!(
        reason("range[1]=1"),
        Reason::Edit(EditError::BadValue(Field::Range(Which::One(1))))
    );
    assert_eq!(
        reason("gear[0]=1,2"),
        Reason::Edit(EditError::BadValue(Field::Gear(Which::One(0))))
    );
    assert_eq!(
        reason("solimp=0.9"),
        Reason::Edit(EditError::BadValue(Field::Solimp(Which::All)))
    );
    assert_eq!(
        reason("frame_skip=2.5"),
        Reason::Edit(EditError::BadValue(Field::FrameSkip))
    );
    assert_eq!(
        reason("frame_skip=2@0.5"),
        Reason::NotGradual(Field::FrameSkip)
    );
    assert_eq!(reason("targets=near"), Reason::BadTargets);
    assert_eq!(
        reason("targets=reachable+targets=gymnasium"),
        Reason::Duplicate
    );
    assert_eq!(
        reason("range[1]=1:-1"),
        Reason::Params(ParamError::BadRange("range[1]"))
    );
    assert_eq!(
        reason("link_radius=0"),
        Reason::Params(ParamError::NotPositive("link_radius"))
    );
    assert_eq!(
        reason("damping[0]=-1"),
        Reason::Params(ParamError::Negative("damping[0]"))
    );
    assert_eq!(reason("kink=1.5:1"), Reason::Params(ParamError::BadKink));
    let many: String = (0..17).map(|_| "gear=1+").collect::<String>() + "gear=1";
    assert_eq!(reason(&many), Reason::TooMany);
    // The error quotes the item it is about.
    let e = FaultSpec::parse("rom+dampng=3").unwrap_err();
    let msg = e.in_context("rom+dampng=3").to_string();
    assert!(msg.starts_with("\"dampng=3\": unknown parameter"), "{msg}");
}

#[test]
fn every_valid_severity_is_simulable() {
    for k in FaultKind::ALL {
        for i in 0..=10 {
            let f = Fault {
                change: Change::Kind(k),
                severity: k.max_severity() * i as f64 / 10.0,
                ramp_steps: 0,
            };
            let p = FaultSpec::HEALTHY.with(f).unwrap().params_at(&H, 0);
            assert_eq!(p.validate(), Ok(()), "{k:?} {i}");
        }
    }
}

#[test]
fn edits_built_by_hand_never_panic() {
    // Public fields allow indices the parser refuses; applying them must not panic.
    let mut p = H;
    for field in [
        Field::Gear(Which::One(9)),
        Field::Range(Which::One(7)),
        Field::Solimp(Which::All),
        Field::Solimp(Which::One(200)),
    ] {
        for value in [Value::Num(1.0), Value::Two([1.0, 2.0]), Value::Off] {
            Edit { field, value }.apply(&mut p, 0.5);
        }
    }
}
