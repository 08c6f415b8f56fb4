//! Metrics computed from runs' evaluation curves (`evals.csv`), all pure functions.
//!
//! - [`study`]: the study's own metrics (asymptote, convergence step, time per 1 M steps,
//!   retention), re-exported here;
//! - [`recovery`]: how a Stage-3 run recovers from a fault — the step-0 return R(0), the
//!   drop H − R(0), recovery y(t) = (R(t) − R(0)) / (R* − R(0)), T50/T90, normalised area
//!   under y, asymptote, final distance, CPU-minutes to T90 — and the fault's best-known
//!   return R*;
//! - [`bootstrap`]: seed-paired and plain percentile-bootstrap 95 % intervals of means;
//! - [`verdict`]: the stated decision rule ("CFlowNets adapt faster") applied to per-seed
//!   nAUCs, as a structured verdict a report can print.

pub mod bootstrap;
pub mod recovery;
pub mod study;
pub mod verdict;

pub use study::{
    CurveMetrics, MetricConfig, asymptote, convergence_index, curve_metrics, retention,
    seconds_per_million,
};
