//! Learning-curve plots as PNG (pure-Rust rendering, DejaVu Sans embedded).

use anyhow::{Result, anyhow};
use plotters::prelude::*;
use plotters::style::{FontStyle, register_font};
use std::path::Path;
use std::sync::Once;

/// One line, with an optional band (e.g. a 95% CI over seeds).
#[derive(Clone, Debug, Default)]
pub struct Curve {
    /// Legend label.
    pub label: String,
    /// `(x, y)` points, x increasing.
    pub points: Vec<(f64, f64)>,
    /// `(x, lo, hi)` band, same x as `points` (may be empty).
    pub band: Vec<(f64, f64, f64)>,
}

/// A chart of curves.
#[derive(Clone, Debug, Default)]
pub struct Chart {
    /// Title.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// Y axis label.
    pub y_label: String,
    /// The curves.
    pub curves: Vec<Curve>,
    /// Vertical marker lines `(x, label)`, e.g. the fault onset.
    pub markers: Vec<(f64, String)>,
}

const PALETTE: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
];

fn fonts() {
    static ONCE: Once = Once::new();
    ONCE.call_once(|| {
        let _ = register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular());
    });
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = vals
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
            (a.min(v), b.max(v))
        });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.05).max(1e-9);
    (lo - pad, hi + pad)
}

/// Draws `chart` into a PNG of `size` pixels at `path`.
pub fn write_png(chart: &Chart, path: &Path, size: (u32, u32)) -> Result<()> {
    fonts();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let xs = chart
        .curves
        .iter()
        .flat_map(|c| c.points.iter().map(|p| p.0));
    let (x0, x1) = range(xs.chain(chart.markers.iter().map(|m| m.0)));
    let ys = chart.curves.iter().flat_map(|c| {
        c.points
            .iter()
            .map(|p| p.1)
            .chain(c.band.iter().flat_map(|b| [b.1, b.2]))
    });
    let (y0, y1) = range(ys);
    let mut ctx = ChartBuilder::on(&root)
        .caption(&chart.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| err(&e))?;
    ctx.configure_mesh()
        .x_desc(&chart.x_label)
        .y_desc(&chart.y_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    for (i, c) in chart.curves.iter().enumerate() {
        let color = PALETTE[i % PALETTE.len()];
        if !c.band.is_empty() {
            let mut poly: Vec<(f64, f64)> = c.band.iter().map(|b| (b.0, b.2)).collect();
            poly.extend(c.band.iter().rev().map(|b| (b.0, b.1)));
            ctx.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.18))))
                .map_err(|e| err(&e))?;
        }
        ctx.draw_series(LineSeries::new(
            c.points.iter().copied(),
            color.stroke_width(2),
        ))
        .map_err(|e| err(&e))?
        .label(&c.label)
        .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], color.stroke_width(2)));
    }
    for (x, label) in &chart.markers {
        ctx.draw_series(LineSeries::new([(*x, y0), (*x, y1)], BLACK.mix(0.5)))
            .map_err(|e| err(&e))?;
        ctx.draw_series(std::iter::once(Text::new(
            label.clone(),
            (*x, y1),
            ("sans-serif", 13).into_font(),
        )))
        .map_err(|e| err(&e))?;
    }
    if chart.curves.iter().any(|c| !c.label.is_empty()) {
        ctx.configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK.mix(0.3))
            .label_font(("sans-serif", 13))
            .position(SeriesLabelPosition::LowerRight)
            .draw()
            .map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_a_png() {
        let path = std::env::temp_dir().join(format!("ff-plot-{}.png", std::process::id()));
        let chart = Chart {
            title: "t".into(),
            x_label: "x".into(),
            y_label: "y".into(),
            curves: vec![Curve {
                label: "a".into(),
                points: (0..10).map(|i| (i as f64, (i * i) as f64)).collect(),
                band: (0..10)
                    .map(|i| (i as f64, (i * i) as f64 - 1.0, (i * i) as f64 + 1.0))
                    .collect(),
            }],
            markers: vec![(4.0, "fault".into())],
        };
        write_png(&chart, &path, (400, 300)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        std::fs::remove_file(path).unwrap();
    }
}
