//! Metrics computed from runs' evaluation curves (`evals.csv`), all pure functions.
//!
//! - [`study`]: the study's own metrics (asymptote, convergence step, time per 1 M steps,
//!   retention), re-exported here.

pub mod study;

pub use study::{
    CurveMetrics, MetricConfig, asymptote, convergence_index, curve_metrics, retention,
    seconds_per_million,
};
