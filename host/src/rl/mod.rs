//! RL baselines.
