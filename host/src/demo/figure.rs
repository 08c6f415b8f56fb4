//! The demo's figure: one panel per fault, the seeds' mean return per episode.

use super::runs::Traces;
use super::runs::mean;
use crate::plot::{Chart, Curve};

/// A 10-episode moving mean of the per-episode mean over seeds.
fn smoothed(per_seed: &[&[f32]]) -> Vec<(f64, f64)> {
    let n = per_seed.iter().map(|v| v.len()).min().unwrap_or(0);
    let avg: Vec<f64> = (0..n)
        .map(|i| per_seed.iter().map(|v| f64::from(v[i])).sum::<f64>() / per_seed.len() as f64)
        .collect();
    (0..n)
        .map(|i| {
            let lo = i.saturating_sub(9);
            let s = &avg[lo..=i];
            (i as f64, s.iter().sum::<f64>() / s.len() as f64)
        })
        .collect()
}

pub(super) fn chart(fault: &str, ts: &[Traces], healthy: u32) -> Chart {
    let line = |label: &str, from: usize, get: &dyn Fn(&Traces) -> Option<&[f32]>| {
        let v: Option<Vec<&[f32]>> = ts.iter().map(get).collect();
        v.map(|v| Curve {
            label: label.into(),
            points: smoothed(&v).split_off(from.min(v.iter().map(|x| x.len()).min().unwrap_or(0))),
            band: Vec::new(),
        })
    };
    let h = healthy as usize;
    // Uniform random torques pay ≈ 0.67 of control cost a step: far below the rest, so the
    // legend carries its level instead of a line that would flatten the others.
    let random = ts.iter().map(|t| mean(&t.random[h..])).sum::<f64>() / ts.len().max(1) as f64;
    let curves = [
        // The oracle first: the defaults, drawn over it, mostly hide it (identification
        // costs almost nothing).
        line("oracle (plans on the true arm)", 0, &|t| Some(&t.oracle)),
        line("firmware defaults (identify + plan)", 0, &|t| {
            Some(&t.adapted)
        }),
        line("old fine-tuning loop", 0, &|t| Some(&t.fine_tune)),
        line("frozen (same blob)", 0, &|t| Some(&t.frozen)),
        line("healthy arm (same blob)", 0, &|t| Some(&t.healthy)),
        line("R* (host's policy for this arm, frozen)", h, &|t| {
            t.rstar.as_deref()
        }),
        line("zero action", 0, &|t| Some(&t.zero)),
        Some(Curve {
            label: format!("random action: {random:.1} (off the scale)"),
            ..Curve::default()
        }),
    ];
    Chart {
        title: format!("{fault} ({} seeds)", ts.len()),
        x_label: "episode (1 s of robot time each)".into(),
        y_label: "dense return, 10-episode mean".into(),
        curves: curves.into_iter().flatten().collect(),
        markers: detection_marker(ts, healthy),
    }
}

/// The fault's episode, and where the firmware noticed it (the median over seeds; a tick is
/// 1/`EPISODE_LEN` of an episode, so a detection within the episode shares the fault's line).
fn detection_marker(ts: &[Traces], healthy: u32) -> Vec<(f64, String)> {
    let len = faultflow_core::device::EPISODE_LEN as u32;
    let fault = f64::from(healthy);
    let mut d: Vec<u32> = ts.iter().filter_map(|t| t.detection).collect();
    d.sort_unstable();
    match d.get(d.len() / 2) {
        None => vec![(fault, "fault (never detected)".into())],
        Some(&ticks) if ticks < len => {
            vec![(fault, format!("fault, detected {ticks} ticks later"))]
        }
        Some(&ticks) => {
            let at = fault + f64::from(super::runs::FAULT_AT_TICK + ticks) / f64::from(len);
            vec![
                (fault, "fault".into()),
                (at, format!("detected (+{ticks} ticks)")),
            ]
        }
    }
}
