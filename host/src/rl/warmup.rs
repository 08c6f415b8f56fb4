//! Warm-up: the env steps a baseline run takes before its first gradient update, their
//! default, and whether a run's budget reaches that first update at all. A run that never
//! updates still writes evaluations, all of its initial policy, so it looks like training
//! that did not work; [`no_update_reason`] says so instead.

use super::hyper::{Hyper, OffCommon};

/// The 0-based env step of the first update of an off-policy loop resumed at env step
/// `env_steps` with `replay` transitions in its buffer (none if it can never update: the
/// buffer cannot hold a minibatch). The loop updates after env step `t` once
/// `t ≥ start_steps` and the buffer holds `batch` transitions.
pub fn first_off_update(
    common: &OffCommon,
    batch: usize,
    env_steps: u64,
    replay: usize,
) -> Option<u64> {
    if batch > common.buffer_size {
        return None;
    }
    // After step t the buffer holds replay + (t − env_steps) + 1 transitions (below capacity).
    let short = batch.saturating_sub(replay + 1) as u64;
    Some(env_steps.max(common.start_steps).max(env_steps + short))
}

/// Why a run with hyperparameters `hyper` and `steps` env steps in all, now at env step
/// `env_steps` with `replay` transitions replayed (off-policy) and no update done yet, will
/// end without any gradient update; `None` if it will update.
pub fn no_update_reason(
    hyper: &Hyper,
    steps: u64,
    env_steps: u64,
    replay: usize,
) -> Option<String> {
    match hyper {
        Hyper::Td3 { common, hp } => off_reason(common, hp.batch, steps, env_steps, replay),
        Hyper::Sac { common, hp } => off_reason(common, hp.batch, steps, env_steps, replay),
        Hyper::Ppo { hp, .. } => (steps < hp.n_steps as u64).then(|| {
            format!(
                "--steps {steps} is less than one rollout (--n-steps {}): PPO never updates \
                 and every evaluation scores its initial policy",
                hp.n_steps
            )
        }),
    }
}

fn off_reason(
    common: &OffCommon,
    batch: usize,
    steps: u64,
    env_steps: u64,
    replay: usize,
) -> Option<String> {
    let first = first_off_update(common, batch, env_steps, replay);
    let Some(first) = first else {
        let cap = common.buffer_size;
        return Some(format!(
            "--batch {batch} is larger than --buffer-size {cap}: the run never updates"
        ));
    };
    if first < steps {
        None
    } else if common.start_steps >= steps {
        Some(format!(
            "--start-steps {} is not below --steps {steps}: the run never updates and every \
             evaluation scores its initial policy",
            common.start_steps
        ))
    } else {
        Some(format!(
            "--steps {steps} collects fewer transitions than --batch {batch}: the run never \
             updates and every evaluation scores its initial policy"
        ))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rl::HyperArgs;
    use crate::rl::hyper::default_start_steps;
    use crate::train_loop::Algo;

    fn hyper(algo: Algo, steps: u64, args: HyperArgs) -> Hyper {
        args.resolve(algo, steps).unwrap()
    }

    #[test]
    fn default_warm_up_leaves_room_to_learn() {
        assert_eq!(default_start_steps(Algo::Td3, 20_000), 1_000);
        assert_eq!(default_start_steps(Algo::Ddpg, 1_000_000), 1_000);
        assert_eq!(default_start_steps(Algo::Td3, 2_000), 200);
        assert_eq!(default_start_steps(Algo::Sac, 20_000), 100);
        assert_eq!(default_start_steps(Algo::Sac, 500), 50);
        for algo in [Algo::Td3, Algo::Ddpg, Algo::Sac] {
            for steps in [300, 5_000, 20_000, 100_000] {
                let h = hyper(algo, steps, HyperArgs::default());
                let (Hyper::Td3 { common, .. } | Hyper::Sac { common, .. }) = h else {
                    panic!("{algo:?} is off-policy");
                };
                assert_eq!(common.start_steps, default_start_steps(algo, steps));
                assert_eq!(no_update_reason(&h, steps, 0, 0), None, "{algo:?} {steps}");
            }
        }
        let ppo = hyper(Algo::Ppo, 20_000, HyperArgs::default());
        assert_eq!(no_update_reason(&ppo, 20_000, 0, 0), None);
    }

    #[test]
    fn first_update_waits_for_warm_up_and_a_minibatch() {
        let c = |start_steps, buffer_size| OffCommon {
            hidden: [16, 16],
            start_steps,
            buffer_size,
        };
        // The loop updates after step t when t ≥ start and t + 1 transitions ≥ batch.
        assert_eq!(first_off_update(&c(1000, 1 << 20), 256, 0, 0), Some(1000));
        assert_eq!(first_off_update(&c(0, 1 << 20), 256, 0, 0), Some(255));
        assert_eq!(first_off_update(&c(0, 1 << 20), 256, 0, 5000), Some(0));
        assert_eq!(first_off_update(&c(0, 1 << 20), 256, 100, 100), Some(255));
        assert_eq!(first_off_update(&c(0, 100), 256, 0, 0), None);
    }

    #[test]
    fn impossible_budgets_are_named() {
        let args = |start: Option<u64>, batch: Option<usize>, buffer: Option<usize>| HyperArgs {
            start_steps: start,
            batch,
            buffer_size: buffer,
            ..HyperArgs::default()
        };
        let td3 = hyper(Algo::Td3, 20_000, args(Some(25_000), None, None));
        let why = no_update_reason(&td3, 20_000, 0, 0).unwrap();
        assert!(why.contains("--start-steps 25000"), "{why}");
        let sac = hyper(Algo::Sac, 20_000, args(None, Some(512), Some(300)));
        let why = no_update_reason(&sac, 20_000, 0, 0).unwrap();
        assert!(why.contains("--buffer-size 300"), "{why}");
        let small = hyper(Algo::Ddpg, 200, args(Some(0), None, None));
        let why = no_update_reason(&small, 200, 0, 0).unwrap();
        assert!(why.contains("--batch 256"), "{why}");
        // A transferred replay supplies the minibatch from the first step.
        assert_eq!(no_update_reason(&small, 200, 0, 10_000), None);
        let ppo = hyper(Algo::Ppo, 1_000, HyperArgs::default());
        let why = no_update_reason(&ppo, 1_000, 0, 0).unwrap();
        assert!(why.contains("--n-steps 2048"), "{why}");
    }
}
