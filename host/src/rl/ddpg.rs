//! DDPG as Fujimoto et al. (2018) re-tuned it ("our DDPG", reference `OurDDPG.py`): the
//! TD3 machinery with one critic, no target policy smoothing and no policy delay; 400-300
//! networks, Adam 3e-4 for both, batch 256, τ = 0.005, exploration noise 0.1.

use super::td3::Td3Hyper;

/// DDPG's hyperparameters with minibatch `batch`.
pub fn defaults_with(batch: usize) -> Td3Hyper {
    Td3Hyper {
        lr_actor: 3e-4,
        lr_critic: 3e-4,
        gamma: 0.99,
        tau: 0.005,
        batch,
        expl_noise: 0.1,
        policy_noise: 0.0,
        noise_clip: 0.0,
        policy_delay: 1,
        twin: false,
    }
}

/// Hidden sizes of `OurDDPG.py`.
pub const HIDDEN: (usize, usize) = (400, 300);
