"""Stable-Baselines3 SAC on a faulted faultflow arm: the Python package's example at work.

    python tools/sb3_sac_fault.py --fault rom@1 --steps 15000 --seed 0

Needs the `faultflow` wheel (tools/python-check.sh builds one), stable-baselines3 and torch.
Prints the mean return of the policy over 100 fixed episodes (seed 1000, as `faultflow eval`)
before training (random initial actor) and after, on the faulted arm, and the wall time.
"""

import argparse
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC

import faultflow  # noqa: F401  (registers faultflow/Reacher-v0)


def evaluate(model, fault, episodes=100, seed=1000):
    env = faultflow.ReacherEnv(fault=fault, reward="v5", seed=seed)
    returns = []
    obs, _ = env.reset()
    for _ in range(episodes):
        ret, done = 0.0, False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            obs, r, terminated, truncated, _ = env.step(action)
            ret += r
            done = terminated or truncated
        returns.append(ret)
        obs, _ = env.reset()
    return float(np.mean(returns)), float(np.std(returns, ddof=1) * 1.96 / np.sqrt(episodes))


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--fault", default="rom@1")
    p.add_argument("--steps", type=int, default=15000)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    env = gym.make("faultflow/Reacher-v0", fault=a.fault, reward="v5")
    model = SAC("MlpPolicy", env, seed=a.seed, learning_starts=1000, verbose=0)
    before = evaluate(model, a.fault)
    t0 = time.time()
    model.learn(total_timesteps=a.steps)
    wall = time.time() - t0
    after = evaluate(model, a.fault)
    print(
        f"SB3 SAC on {a.fault} (v5 reward), seed {a.seed}, {a.steps} steps in {wall:.0f} s "
        f"({a.steps / wall:.0f} steps/s, {a.threads} torch thread(s)): 100-episode return "
        f"{before[0]:.2f} ± {before[1]:.2f} before, {after[0]:.2f} ± {after[1]:.2f} after"
    )


if __name__ == "__main__":
    main()
