//! `faultflow identify`: its flags; the study itself is `faultflow_host::identify`.

use anyhow::{Context, Result};
use faultflow_core::identify::IdentifyConfig;
use faultflow_host::identify::{self, Study};
use std::path::PathBuf;
use std::process::ExitCode;

/// The firmware's identifier and change detector (the core's code) beside a device blob's
/// policy on the host: each fault injected unannounced at a random tick mid-episode, after
/// healthy episodes. Prints, per fault, the ticks from the fault to the first alarm (median,
/// worst), false alarms, and how far the estimated context ĉ is from the true one after 1, 5
/// and 20 episodes; then alarms on the healthy arm alone. Writes detection.csv,
/// context_error.csv, identify.json and summary.md.
#[derive(clap::Args)]
pub struct Args {
    /// Output folder.
    #[arg(long, default_value = "runs/identify")]
    out: PathBuf,
    /// Device blob whose policy acts (default: the shipped one).
    #[arg(long, value_name = "FILE")]
    blob: Option<PathBuf>,
    /// Faults (spec syntax, comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "rom@1,damping@2,actuator@1,structural@0.9,structural@2,rom+damping+actuator+structural,rom-xml,damping-xml,actuator-xml,gear[0]=-200"
    )]
    faults: Vec<String>,
    /// Seeds 0..N per fault.
    #[arg(long, default_value_t = 5, value_name = "N")]
    seeds: u64,
    /// Healthy episodes before the fault's episode.
    #[arg(long, default_value_t = 5, value_name = "N")]
    before: u32,
    /// Episodes after the fault's episode.
    #[arg(long, default_value_t = 21, value_name = "N")]
    after: u32,
    /// Seeds of the healthy-only run (false alarms).
    #[arg(long, default_value_t = 10, value_name = "N")]
    healthy_seeds: u64,
    /// Episodes per seed of the healthy-only run.
    #[arg(long, default_value_t = 100, value_name = "N")]
    healthy_episodes: u32,
    /// Expected velocity prediction error under the right model (rad/s; default the
    /// firmware's).
    #[arg(long, value_name = "RAD_PER_S")]
    sigma_v: Option<f32>,
    /// Expected fingertip prediction error (m; default the firmware's).
    #[arg(long, value_name = "M")]
    sigma_tip: Option<f32>,
    /// Sensor noise on what the identifier reads, as `ANGLE,VELOCITY,TIP` standard
    /// deviations (rad, rad/s, m), seeded; default exact readings.
    #[arg(long, value_name = "Q,V,TIP", value_delimiter = ',')]
    noise: Option<Vec<f32>>,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let blob = match &args.blob {
        Some(p) => std::fs::read(p).with_context(|| format!("cannot read {}", p.display()))?,
        None => faultflow_host::demo::SHIPPED_BLOB.to_vec(),
    };
    let mut cfg = IdentifyConfig::default();
    if let Some(s) = args.sigma_v {
        anyhow::ensure!(s > 0.0 && s.is_finite(), "--sigma-v must be positive");
        cfg.sigma_v = s;
    }
    if let Some(s) = args.sigma_tip {
        anyhow::ensure!(s > 0.0 && s.is_finite(), "--sigma-tip must be positive");
        cfg.sigma_tip = s;
    }
    let noise = match args.noise.as_deref() {
        None => [0.0; 3],
        Some(&[q, v, t]) => [q, v, t],
        Some(_) => anyhow::bail!("--noise takes three values: angle, velocity, tip"),
    };
    anyhow::ensure!(
        noise.iter().all(|x| x.is_finite() && *x >= 0.0),
        "--noise values must be finite and not negative"
    );
    anyhow::ensure!(args.seeds > 0, "--seeds must be at least 1");
    let study = Study {
        faults: args.faults,
        seeds: args.seeds,
        before: args.before,
        after: args.after,
        healthy_seeds: args.healthy_seeds,
        healthy_episodes: args.healthy_episodes,
        cfg,
        noise,
    };
    eprintln!(
        "identify: {} faults x {} seeds, then {} healthy episodes",
        study.faults.len(),
        study.seeds,
        study.healthy_seeds * u64::from(study.healthy_episodes)
    );
    let o = identify::run(&blob, &study)?;
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    let table = identify::table(&o, &study.faults);
    let write = |name: &str, text: &str| {
        faultflow_host::run::atomic::write(&args.out.join(name), text.as_bytes())
    };
    write("detection.csv", &identify::detection_csv(&o))?;
    write("context_error.csv", &identify::context_csv(&o))?;
    write("identify.json", &serde_json::to_string_pretty(&o)?)?;
    write("summary.md", &table)?;
    print!("{table}");
    Ok(ExitCode::SUCCESS)
}
