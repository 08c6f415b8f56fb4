//! `faultflow plot`.

use anyhow::{Result, bail};
use faultflow_host::plot::{Chart, Curve, write_png};
use std::path::PathBuf;
use std::process::ExitCode;

/// Plot the evals.csv of run folders as learning curves (PNG).
#[derive(clap::Args)]
pub struct Args {
    /// Run folders.
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// What to plot.
    #[arg(long, value_parser = ["return", "distance"], default_value = "return")]
    metric: String,
    /// Output PNG.
    #[arg(long)]
    out: PathBuf,
    /// Title.
    #[arg(long, default_value = "learning curves")]
    title: String,
}

pub fn run(args: Args) -> Result<ExitCode> {
    let Args {
        runs,
        metric,
        out,
        title,
    } = args;
    let mut curves = Vec::new();
    for r in &runs {
        let p = r.join("evals.csv");
        if !p.exists() {
            bail!("cannot read {}", p.display());
        }
        let rows = faultflow_host::run::dir::read_evals(r)?;
        let mut c = Curve {
            label: r.file_name().map_or_else(
                || r.display().to_string(),
                |n| n.to_string_lossy().into_owned(),
            ),
            ..Curve::default()
        };
        for e in &rows {
            let x = e.env_steps as f64;
            if metric == "return" {
                c.points.push((x, e.return_mean));
                c.band.push((
                    x,
                    e.return_mean - e.return_std,
                    e.return_mean + e.return_std,
                ));
            } else {
                c.points.push((x, e.distance_mean));
            }
        }
        curves.push(c);
    }
    let chart = Chart {
        title,
        x_label: "env steps".into(),
        y_label: if metric == "return" {
            "greedy dense return (mean ± sd over eval episodes)".into()
        } else {
            "mean final fingertip distance (m)".into()
        },
        curves,
        markers: Vec::new(),
    };
    write_png(&chart, &out, (1000, 600))?;
    println!("wrote {}", out.display());
    Ok(ExitCode::SUCCESS)
}
