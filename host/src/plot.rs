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

const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(214, 39, 40),
    RGBColor(44, 160, 44),
    RGBColor(255, 127, 14),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(23, 190, 207),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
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
    write_grid_png(std::slice::from_ref(chart), 1, path, size)
}

/// Draws `charts` in a grid of `cols` columns into one PNG of `size` pixels.
pub fn write_grid_png(charts: &[Chart], cols: usize, path: &Path, size: (u32, u32)) -> Result<()> {
    fonts();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let cols = cols.max(1);
    let rows = charts.len().div_ceil(cols).max(1);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    for (chart, area) in charts.iter().zip(root.split_evenly((rows, cols))) {
        draw_chart(chart, &area).map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

fn draw_chart(chart: &Chart, root: &Area) -> std::result::Result<(), String> {
    let err = |e: &dyn std::fmt::Display| e.to_string();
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
    let mut ctx = ChartBuilder::on(root)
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
        let band: Vec<_> = c
            .band
            .iter()
            .filter(|b| b.1.is_finite() && b.2.is_finite())
            .collect();
        if !band.is_empty() {
            let mut poly: Vec<(f64, f64)> = band.iter().map(|b| (b.0, b.2)).collect();
            poly.extend(band.iter().rev().map(|b| (b.0, b.1)));
            ctx.draw_series(std::iter::once(Polygon::new(poly, color.mix(0.18))))
                .map_err(|e| err(&e))?;
        }
        ctx.draw_series(LineSeries::new(
            c.points.iter().copied().filter(|p| p.1.is_finite()),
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
    Ok(())
}

/// A grouped bar chart: one group per x label, one bar per series; each bar may carry a
/// text label above it (e.g. the wall time).
#[derive(Clone, Debug, Default)]
pub struct Bars {
    /// Title.
    pub title: String,
    /// Y axis label.
    pub y_label: String,
    /// Group labels along x.
    pub groups: Vec<String>,
    /// `(series label, value per group, text above each bar)`; `None` draws no bar.
    pub series: Vec<(String, Vec<Option<f64>>, Vec<String>)>,
}

/// Draws `bars` into a PNG of `size` pixels at `path`.
pub fn write_bars_png(bars: &Bars, path: &Path, size: (u32, u32)) -> Result<()> {
    fonts();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    let g = bars.groups.len().max(1);
    let k = bars.series.len().max(1);
    let top = bars
        .series
        .iter()
        .flat_map(|s| s.1.iter().flatten().copied())
        .filter(|v| v.is_finite())
        .fold(0.0f64, f64::max);
    let top = if top > 0.0 { top * 1.18 } else { 1.0 };
    let groups = bars.groups.clone();
    let mut ctx = ChartBuilder::on(&root)
        .caption(&bars.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..g as f64, 0.0..top)
        .map_err(|e| err(&e))?;
    ctx.configure_mesh()
        .disable_x_mesh()
        .x_labels(g * 2 + 1)
        .x_label_formatter(&|x| {
            let i = x.floor() as usize;
            if (x - i as f64 - 0.5).abs() < 1e-6 && i < groups.len() {
                groups[i].clone()
            } else {
                String::new()
            }
        })
        .y_desc(&bars.y_label)
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(|e| err(&e))?;
    let w = 0.8 / k as f64;
    for (j, (label, vals, texts)) in bars.series.iter().enumerate() {
        let color = PALETTE[j % PALETTE.len()];
        let rects = vals.iter().enumerate().filter_map(|(i, v)| {
            let v = (*v)?;
            let x = i as f64 + 0.1 + j as f64 * w;
            Some(Rectangle::new(
                [(x, 0.0), (x + w * 0.92, v)],
                color.filled(),
            ))
        });
        ctx.draw_series(rects)
            .map_err(|e| err(&e))?
            .label(label)
            .legend(move |(x, y)| Rectangle::new([(x, y - 5), (x + 14, y + 5)], color.filled()));
        let labels = vals
            .iter()
            .zip(texts)
            .enumerate()
            .filter_map(|(i, (v, t))| {
                let v = (*v)?;
                let x = i as f64 + 0.1 + j as f64 * w;
                Some(Text::new(
                    t.clone(),
                    (x, v + top * 0.01),
                    ("sans-serif", 11).into_font(),
                ))
            });
        ctx.draw_series(labels).map_err(|e| err(&e))?;
    }
    ctx.configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK.mix(0.3))
        .label_font(("sans-serif", 13))
        .position(SeriesLabelPosition::UpperLeft)
        .draw()
        .map_err(|e| err(&e))?;
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

/// A forest plot: one horizontal interval per row around its estimate, a line at 0.
#[derive(Clone, Debug, Default)]
pub struct Forest {
    /// Title.
    pub title: String,
    /// X axis label.
    pub x_label: String,
    /// `(label, estimate, lo, hi)`, drawn top to bottom; non-finite rows are left blank.
    pub rows: Vec<(String, f64, f64, f64)>,
}

/// Draws `panels` side by side into one PNG of `size` pixels (height: grow it with rows).
pub fn write_forest_png(panels: &[Forest], path: &Path, size: (u32, u32)) -> Result<()> {
    fonts();
    let err = |e: &dyn std::fmt::Display| anyhow!("plot {}: {e}", path.display());
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(|e| err(&e))?;
    for (f, area) in panels
        .iter()
        .zip(root.split_evenly((1, panels.len().max(1))))
    {
        draw_forest(f, &area).map_err(|e| err(&e))?;
    }
    root.present().map_err(|e| err(&e))?;
    Ok(())
}

fn draw_forest(f: &Forest, root: &Area) -> std::result::Result<(), String> {
    let err = |e: &dyn std::fmt::Display| e.to_string();
    let n = f.rows.len().max(1);
    let (x0, x1) = range(
        f.rows
            .iter()
            .flat_map(|r| [r.1, r.2, r.3])
            .chain(std::iter::once(0.0)),
    );
    let labels: Vec<String> = f.rows.iter().map(|r| r.0.clone()).collect();
    let widest = labels.iter().map(|l| l.chars().count()).max().unwrap_or(4) as u32;
    // Row i sits at y = n − 1 − i, so the first row is on top.
    let mut ctx = ChartBuilder::on(root)
        .caption(&f.title, ("sans-serif", 18))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(12 + 7 * widest)
        .build_cartesian_2d(x0..x1, -0.5..(n as f64 - 0.5))
        .map_err(|e| err(&e))?;
    ctx.configure_mesh()
        .disable_y_mesh()
        .y_labels(n)
        .y_label_formatter(&|y| {
            let k = y.round();
            if (y - k).abs() > 1e-6 || k < 0.0 || k as usize >= n {
                return String::new();
            }
            labels.get(n - 1 - k as usize).cloned().unwrap_or_default()
        })
        .x_desc(&f.x_label)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| err(&e))?;
    ctx.draw_series(LineSeries::new(
        [(0.0, -0.5), (0.0, n as f64 - 0.5)],
        BLACK.mix(0.6),
    ))
    .map_err(|e| err(&e))?;
    for (i, (_, est, lo, hi)) in f.rows.iter().enumerate() {
        if !(est.is_finite() && lo.is_finite() && hi.is_finite()) {
            continue;
        }
        let y = (n - 1 - i) as f64;
        // Blue when the interval excludes 0 above it, red below, grey across.
        let color = if *lo > 0.0 {
            PALETTE[0]
        } else if *hi < 0.0 {
            PALETTE[1]
        } else {
            PALETTE[8]
        };
        ctx.draw_series(LineSeries::new([(*lo, y), (*hi, y)], color.stroke_width(2)))
            .map_err(|e| err(&e))?;
        ctx.draw_series(std::iter::once(Circle::new((*est, y), 4, color.filled())))
            .map_err(|e| err(&e))?;
    }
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
        write_grid_png(&[chart.clone(), chart], 2, &path, (800, 300)).unwrap();
        let forest = Forest {
            title: "f".into(),
            x_label: "difference".into(),
            rows: vec![
                ("a − b".into(), 0.2, 0.1, 0.3),
                ("a − c".into(), -0.1, -0.3, 0.1),
                ("nan".into(), f64::NAN, 0.0, 0.0),
            ],
        };
        write_forest_png(&[forest.clone(), forest], &path, (900, 300)).unwrap();
        assert_eq!(&std::fs::read(&path).unwrap()[..8], b"\x89PNG\r\n\x1a\n");
        let bars = Bars {
            title: "b".into(),
            y_label: "steps".into(),
            groups: vec!["rom".into(), "damping".into()],
            series: vec![
                (
                    "cfn".into(),
                    vec![Some(1.0), None],
                    vec!["1 s".into(), String::new()],
                ),
                (
                    "td3".into(),
                    vec![Some(2.0), Some(3.0)],
                    vec!["2 s".into(), "3 s".into()],
                ),
            ],
        };
        write_bars_png(&bars, &path, (500, 300)).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n");
        std::fs::remove_file(path).unwrap();
    }
}
