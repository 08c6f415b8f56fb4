//! The study's published figures, as `../shared/reference/peers.md` quotes them from its text.

/// The four faults in the study's order.
pub const FAULTS: [&str; 4] = ["rom", "damping", "actuator", "structural"];

/// Asymptotic return after adaptation, per fault in [`FAULTS`] order.
pub fn asymptote(algo: &str, fault: &str) -> Option<f64> {
    let row: [f64; 4] = match algo {
        "cfn" => [-4.6, -4.9, -6.8, -3.9],
        "td3" => [-7.0, -7.1, -10.2, -5.6],
        "sac" => [-6.2, -12.2, -9.7, -7.1],
        "ddpg" => [-13.5, -14.1, -15.8, -14.8],
        "ppo" => [-4.9, -4.7, -6.5, -4.9],
        _ => return None,
    };
    FAULTS.iter().position(|f| *f == fault).map(|i| row[i])
}

/// Env steps to converge after the fault (the study's figures are in millions).
pub fn converge_steps(algo: &str, fault: &str) -> Option<f64> {
    let row: [f64; 4] = match algo {
        "cfn" => [0.10, 0.10, 1.20, 0.18],
        "td3" => [0.20, 0.60, 0.22, 0.40],
        "ddpg" => [5.70, 5.90, 6.10, 5.52],
        "ppo" => [3.45, 4.17, 3.50, 4.60],
        "sac" => [0.50, 2.00, 0.90, 2.30],
        _ => return None,
    };
    FAULTS
        .iter()
        .position(|f| *f == fault)
        .map(|i| row[i] * 1e6)
}

/// Wall seconds per 1 M env steps (CFlowNets only: 5 h 39 min on an RTX A6000).
pub fn seconds_per_million(algo: &str) -> Option<f64> {
    (algo == "cfn").then_some(5.0 * 3600.0 + 39.0 * 60.0)
}

/// Memory (MiB; CFlowNets only: 17.9 GB of GPU memory).
pub fn memory_mb(algo: &str) -> Option<f64> {
    (algo == "cfn").then_some(17.9e9 / (1024.0 * 1024.0))
}

/// The study's names for the algorithms.
pub fn display_name(algo: &str) -> &str {
    match algo {
        "cfn" => "CFlowNets",
        "td3" => "TD3",
        "sac" => "SAC",
        "ddpg" => "DDPG",
        "ppo" => "PPO",
        a => a,
    }
}
