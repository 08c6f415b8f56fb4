//! `eval --plan`: any model with the device's identification and planning around it.

use faultflow_core::env::RewardConvention;
use faultflow_core::plan::PlanConfig;
use faultflow_host::cfn::policy::ReadoutOpts;
use faultflow_host::planned::{PlanEval, PlanModel};
use faultflow_host::run::model_file;
use std::path::Path;

const BLOB: &str = "../firmware-sim/blobs/reacher-h56-log.ffpb";

fn eval(env: &str, plan: Option<PlanModel>, episodes: usize) -> f64 {
    let opts = ReadoutOpts {
        plan: plan.map(|model| PlanEval {
            plan: PlanConfig::DEFAULT,
            model,
            seed: 7,
        }),
        ..ReadoutOpts::default()
    };
    let (_, ev) = model_file::evaluate(
        Path::new(BLOB),
        env,
        RewardConvention::V2Prestep,
        0,
        episodes,
        1000,
        opts,
    )
    .expect("evaluates");
    ev.ret.mean
}

/// A reversed motor defeats the healthy policy; the identifier finds the gear's sign within
/// the first episode and the planner acts on it. Fails when identification, the model the
/// planner reads or the planner itself breaks.
#[test]
fn planning_on_the_identified_arm_recovers_a_reversed_motor() {
    let alone = eval("gear[0]=-200", None, 20);
    let identified = eval("gear[0]=-200", Some(PlanModel::Identified), 20);
    let oracle = eval("gear[0]=-200", Some(PlanModel::Oracle), 20);
    eprintln!("reversed motor: alone {alone:.2}, identified {identified:.2}, oracle {oracle:.2}");
    assert!(
        identified > alone + 3.0,
        "alone {alone} identified {identified}"
    );
    assert!(oracle > alone + 3.0, "alone {alone} oracle {oracle}");
    // Identification costs little once it has converged.
    assert!(
        identified > oracle - 1.0,
        "identified {identified} oracle {oracle}"
    );
}

/// On the healthy arm planning must not cost the policy its quality.
#[test]
fn planning_keeps_the_healthy_arm() {
    let alone = eval("normal", None, 30);
    let planned = eval("normal", Some(PlanModel::Identified), 30);
    assert!(planned > alone - 0.3, "alone {alone} planned {planned}");
    // Same inputs, same numbers.
    assert_eq!(
        planned.to_bits(),
        eval("normal", Some(PlanModel::Identified), 30).to_bits()
    );
}
