//! `faultflow env`.

use anyhow::{Result, bail};
use faultflow_core::ReacherParams;
use faultflow_core::env::TARGET_DISC;
use faultflow_core::fault::{FIELD_NAMES, FaultKind, Preset};
use faultflow_core::reacher::reach;
use faultflow_host::arm;
use faultflow_host::env_name::{parse_env, resolve_env};
use std::process::ExitCode;

/// Show the arm an env name (or arm file) resolves to, as JSON: every parameter, the spec it
/// stands for, and the fraction of gymnasium's targets the arm can reach. `--list` shows
/// every fault name and parameter instead.
#[derive(clap::Args)]
pub struct Args {
    /// Env name or arm file, e.g. `rom`, `damping@0.5+actuator`, `gear[0]=150`, `arm.toml`.
    #[arg(required_unless_present = "list")]
    name: Option<String>,
    /// Env steps after the fault's onset (for progressive faults).
    #[arg(long, default_value_t = 0)]
    after: u64,
    /// List the fault kinds, the study's coded presets and the parameters edits can set.
    #[arg(long)]
    list: bool,
}

pub fn run(args: Args) -> Result<ExitCode> {
    if args.list {
        print!("{}", listing());
        return Ok(ExitCode::SUCCESS);
    }
    let Some(name) = args.name else {
        bail!("give an env name or --list");
    };
    let spec = parse_env(&name)?;
    let resolved = resolve_env(&name)?;
    let p = spec.params_at(&ReacherParams::HEALTHY, args.after);
    let [near, far] = reach::radius_range(&p);
    println!(
        "{}",
        serde_json::to_string_pretty(&serde_json::json!({
            "env": spec.to_string(),
            "resolved_from": (resolved != name).then_some(&name),
            "steps_after_onset": args.after,
            "settle_steps": spec.settle_steps(),
            "targets": format!("{:?}", spec.targets()).to_lowercase(),
            "reachable_fraction": reach::fraction_in_disc(&p, TARGET_DISC),
            "fingertip_distance_range_m": [near, far],
            "joint_range": p.joint_range,
            "damping": p.damping,
            "armature": p.armature,
            "gear": p.gear,
            "link1_bend_rad": p.link1_bend,
            "fingertip_pos_in_link1": p.fingertip_in_link1(),
            "params": arm::to_json(&p),
        }))?
    );
    Ok(ExitCode::SUCCESS)
}

/// The `--list` text.
fn listing() -> String {
    let mut s =
        String::from("The study's faults as its text describes them (KIND[@SEVERITY][~RAMP]):\n");
    for k in FaultKind::ALL {
        s += &format!(
            "  {:<18} {} (severity 0 to {})\n",
            k.name(),
            k.description(),
            k.max_severity()
        );
    }
    s += "\nThe study's faults as its code has them (PRESET[@SEVERITY][~RAMP]):\n";
    for p in Preset::ALL {
        let edits: Vec<String> = p.edits().iter().map(|e| e.to_string()).collect();
        s += &format!(
            "  {:<18} {}\n  {:<18}   = {}\n",
            p.name(),
            p.description(),
            "",
            edits.join("+")
        );
    }
    s += "\nParameters (FIELD[INDEX]=VALUE[@SEVERITY][~RAMP]; no index = every entry):\n";
    let healthy = ReacherParams::HEALTHY;
    for name in FIELD_NAMES {
        let (shape, value) = field_help(name, &healthy);
        s += &format!("  {name:<18} {shape:<40} healthy {value}\n");
    }
    s += "\n  targets=reachable  redraw gymnasium's targets the faulted arm cannot reach\n";
    s += "  ARM-FILE           a .json or .toml file with any of the parameters above \
          (ReacherParams names)\n";
    s
}

fn field_help(name: &str, h: &ReacherParams) -> (&'static str, String) {
    match name {
        "range" => ("[0|1]=lo:hi | none (rad)", format!("{:?}", h.joint_range)),
        "damping" => ("[0|1]=N·m·s/rad, or =d0,d1", format!("{:?}", h.damping)),
        "armature" => ("[0|1]=kg·m², or =a0,a1", format!("{:?}", h.armature)),
        "gear" => ("[0|1]=N·m (< 0: wired backwards)", format!("{:?}", h.gear)),
        "ctrl_limit" => ("=control clip", format!("{}", h.ctrl_limit)),
        "link0_length" => ("=m", format!("{}", h.link0_length)),
        "link1_length" => ("=m", format!("{}", h.link1_length)),
        "link_radius" => (
            "=m (both capsules; mass from it)",
            format!("{}", h.link_radius),
        ),
        "fingertip_radius" => ("=m", format!("{}", h.fingertip_radius)),
        "fingertip_pos" => (
            "[0|1]=m, or =x,y (before the bend)",
            format!("{:?}", h.fingertip_pos),
        ),
        "bend" => (
            "=rad or =DEGdeg (link1 and fingertip)",
            format!("{}", h.link1_bend),
        ),
        "kink" => ("=fraction:angle | none (L-shaped link1)", "none".into()),
        "density" => ("=kg/m³", format!("{}", h.density)),
        "solref" => ("[0|1]=, or =timeconst,dampratio", format!("{:?}", h.solref)),
        "solimp" => ("[0..4]=", format!("{:?}", h.solimp)),
        "timestep" => ("=s (physics step)", format!("{}", h.timestep)),
        "frame_skip" => ("=physics steps per env step", format!("{}", h.frame_skip)),
        _ => ("", String::new()),
    }
}
