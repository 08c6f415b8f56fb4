//! The returns plot: adapted and unadapted dense return per episode, a 10-episode moving
//! mean, and a marker at the fault.

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::Path;
use std::sync::Once;

fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        // Bundled font, so the PNG renders the same on any machine.
        let _ = register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

fn moving_mean(xs: &[f32], w: usize) -> Vec<(f64, f64)> {
    (0..xs.len())
        .map(|i| {
            let lo = (i + 1).saturating_sub(w);
            let s = &xs[lo..=i];
            (
                i as f64,
                s.iter().map(|&x| f64::from(x)).sum::<f64>() / s.len() as f64,
            )
        })
        .collect()
}

/// Writes the plot to `path` (PNG, 1000×560).
pub fn returns_png(
    path: &Path,
    title: &str,
    fault_at: usize,
    adapted: &[f32],
    unadapted: Option<&[f32]>,
) -> Result<()> {
    fonts();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let root = BitMapBackend::new(path, (1000, 560)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let all = adapted.iter().chain(unadapted.unwrap_or(&[])).copied();
    let (lo, hi) = all
        .filter(|v| v.is_finite())
        .fold((f32::INFINITY, f32::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    let (lo, hi) = if lo.is_finite() {
        (f64::from(lo), f64::from(hi))
    } else {
        (-1.0, 0.0)
    };
    let pad = ((hi - lo) * 0.05).max(1e-3);
    let n = adapted.len().max(1) as f64;
    let mut ctx = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0.0..n, (lo - pad)..(hi + pad))
        .map_err(|e| err(&e))?;
    ctx.configure_mesh()
        .x_desc("episode (50 steps = 1 s of robot time each)")
        .y_desc("dense return")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    let series: [(&str, Option<&[f32]>, RGBColor); 2] = [
        (
            "on-device adaptation",
            Some(adapted),
            RGBColor(31, 119, 180),
        ),
        ("unadapted", unadapted, RGBColor(214, 39, 40)),
    ];
    for (label, xs, color) in series {
        let Some(xs) = xs else { continue };
        ctx.draw_series(
            xs.iter()
                .enumerate()
                .map(|(i, &y)| Circle::new((i as f64, f64::from(y)), 1, color.mix(0.35).filled())),
        )
        .map_err(|e| err(&e))?;
        ctx.draw_series(LineSeries::new(moving_mean(xs, 10), color.stroke_width(2)))
            .map_err(|e| err(&e))?
            .label(format!("{label} (10-episode mean)"))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2))
            });
    }
    let f = fault_at as f64;
    ctx.draw_series(LineSeries::new(
        [(f, lo - pad), (f, hi + pad)],
        BLACK.mix(0.5),
    ))
    .map_err(|e| err(&e))?;
    ctx.draw_series(std::iter::once(Text::new(
        "fault announced",
        (f + 1.0, hi),
        ("sans-serif", 13).into_font(),
    )))
    .map_err(|e| err(&e))?;
    ctx.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::LowerRight)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}
