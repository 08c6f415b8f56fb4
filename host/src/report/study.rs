//! The study's published figures, as `../shared/reference/peers.md` quotes them from its text.

use crate::train_loop::Algo;

/// The four faults in the study's order.
pub const FAULTS: [&str; 4] = ["rom", "damping", "actuator", "structural"];

/// Asymptotic return after adaptation, per fault in [`FAULTS`] order.
pub fn asymptote(algo: Algo, fault: &str) -> Option<f64> {
    let row: [f64; 4] = match algo {
        Algo::Cfn => [-4.6, -4.9, -6.8, -3.9],
        Algo::Td3 => [-7.0, -7.1, -10.2, -5.6],
        Algo::Sac => [-6.2, -12.2, -9.7, -7.1],
        Algo::Ddpg => [-13.5, -14.1, -15.8, -14.8],
        Algo::Ppo => [-4.9, -4.7, -6.5, -4.9],
    };
    FAULTS.iter().position(|f| *f == fault).map(|i| row[i])
}

/// Env steps to converge after the fault (the study's figures are in millions).
pub fn converge_steps(algo: Algo, fault: &str) -> Option<f64> {
    let row: [f64; 4] = match algo {
        Algo::Cfn => [0.10, 0.10, 1.20, 0.18],
        Algo::Td3 => [0.20, 0.60, 0.22, 0.40],
        Algo::Ddpg => [5.70, 5.90, 6.10, 5.52],
        Algo::Ppo => [3.45, 4.17, 3.50, 4.60],
        Algo::Sac => [0.50, 2.00, 0.90, 2.30],
    };
    FAULTS
        .iter()
        .position(|f| *f == fault)
        .map(|i| row[i] * 1e6)
}

/// Wall seconds per 1 M env steps (CFlowNets only: 5 h 39 min on an RTX A6000).
pub fn seconds_per_million(algo: Algo) -> Option<f64> {
    (algo == Algo::Cfn).then_some(5.0 * 3600.0 + 39.0 * 60.0)
}

/// Memory (MiB; CFlowNets only: 17.9 GB of GPU memory).
pub fn memory_mb(algo: Algo) -> Option<f64> {
    (algo == Algo::Cfn).then_some(17.9e9 / (1024.0 * 1024.0))
}

/// The study's names for the algorithms.
pub fn display_name(algo: Algo) -> &'static str {
    match algo {
        Algo::Cfn => "CFlowNets",
        Algo::Td3 => "TD3",
        Algo::Sac => "SAC",
        Algo::Ddpg => "DDPG",
        Algo::Ppo => "PPO",
    }
}
