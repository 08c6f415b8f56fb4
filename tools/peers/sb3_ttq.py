"""Time to quality of Stable-Baselines3 on gymnasium's Reacher-v5: `faultflow bench ttq`'s peer.

    python tools/peers/sb3_ttq.py --algo sac --targets -6,-5 --eval-every 2000 --json

Trains SB3 SAC or TD3 from scratch with SB3's defaults (TD3: Gaussian action noise σ 0.1 and
1,000 random warm-up steps, the TD3 paper's Reacher setting; SAC: SB3's defaults throughout).
Every `--eval-every` env steps training pauses and the deterministic policy plays the same
`--eval-episodes` episodes (`reset(seed=EVAL_SEED + i)`, 50 steps each). The evaluation is
off the training clock (wall and CPU). It stops once the mean return reaches the last
(highest) target or at `--max-steps`.

Returns are scored two ways:
- `return_v2`, the study's (gym Reacher-v2): each step's distance is the one *before* the step.
  It is read from the observation's fingertip − target. faultflow trains and evaluates with
  this one, so the bench compares on it.
- `return_v5`, gymnasium's own reward (the distance after the step).

Output: a progress line per evaluation on stderr. With `--json`, one JSON object on stdout:
the settings, every evaluation, and per target the first env steps, training wall seconds and
training CPU seconds at which the mean reached it (null if never).
"""

import argparse
import json
import os
import sys
import time

import gymnasium as gym
import numpy as np
import torch
from stable_baselines3 import SAC, TD3
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.noise import NormalActionNoise

EVAL_SEED = 100_000


def evaluate(model, episodes, seed):
    """Mean v2 and v5 returns and final distance of the deterministic policy."""
    env = gym.make("Reacher-v5")
    v2s, v5s, dists = [], [], []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed + i)
        v2 = v5 = 0.0
        done = False
        while not done:
            action, _ = model.predict(obs, deterministic=True)
            pre = float(np.linalg.norm(obs[8:10]))
            obs, r, terminated, truncated, info = env.step(action)
            ctrl = float(info["reward_ctrl"])
            v2 += -pre + ctrl
            v5 += float(r)
            done = terminated or truncated
        v2s.append(v2)
        v5s.append(v5)
        dists.append(float(np.linalg.norm(obs[8:10])))
    env.close()
    return float(np.mean(v2s)), float(np.mean(v5s)), float(np.mean(dists))


class Clocked(BaseCallback):
    """Evaluates every `every` steps off the training clock; stops at the last target."""

    def __init__(self, every, episodes, seed, targets, max_steps, quiet):
        super().__init__()
        self.every, self.episodes, self.seed = every, episodes, seed
        self.targets, self.max_steps, self.quiet = sorted(targets), max_steps, quiet
        self.rows, self.reached = [], {t: None for t in self.targets}
        self.train_wall = self.train_cpu = 0.0

    def _on_training_start(self):
        self.t_wall, self.t_cpu = time.perf_counter(), time.process_time()

    def _on_step(self):
        n = self.num_timesteps
        if n % self.every != 0 and n < self.max_steps:
            return True
        self.train_wall += time.perf_counter() - self.t_wall
        self.train_cpu += time.process_time() - self.t_cpu
        v2, v5, dist = evaluate(self.model, self.episodes, self.seed)
        row = {
            "env_steps": n,
            "train_wall_s": self.train_wall,
            "train_cpu_s": self.train_cpu,
            "return_v2": v2,
            "return_v5": v5,
            "distance": dist,
        }
        self.rows.append(row)
        for t in self.targets:
            if self.reached[t] is None and v2 >= t:
                self.reached[t] = row
        if not self.quiet:
            print(
                f"{n:>7} steps  {self.train_wall:7.1f} s  return (v2) {v2:7.3f}  "
                f"(v5) {v5:7.3f}  distance {dist:.3f}",
                file=sys.stderr,
                flush=True,
            )
        self.t_wall, self.t_cpu = time.perf_counter(), time.process_time()
        return self.reached[self.targets[-1]] is None and n < self.max_steps


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algo", choices=["sac", "td3"], required=True)
    p.add_argument("--targets", default="-6,-5", help="mean returns to time (comma-separated)")
    p.add_argument("--eval-every", type=int, default=2000)
    p.add_argument("--eval-episodes", type=int, default=100)
    p.add_argument("--eval-seed", type=int, default=EVAL_SEED)
    p.add_argument("--max-steps", type=int, default=60_000)
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    p.add_argument("--quiet", action="store_true", help="no progress lines")
    a = p.parse_args()
    targets = [float(t) for t in a.targets.split(",") if t.strip()]
    if not targets or a.eval_every <= 0 or a.eval_episodes <= 0 or a.max_steps <= 0:
        p.error("need at least one target and positive --eval-every/--eval-episodes/--max-steps")
    torch.set_num_threads(a.threads)
    t_start = time.perf_counter()
    env = gym.make("Reacher-v5")
    if a.algo == "sac":
        model = SAC("MlpPolicy", env, seed=a.seed, verbose=0)
        settings = "SB3 defaults (256-256, batch 256, lr 3e-4, learning_starts 100)"
    else:
        noise = NormalActionNoise(np.zeros(2), 0.1 * np.ones(2))
        model = TD3("MlpPolicy", env, seed=a.seed, action_noise=noise, learning_starts=1000,
                    verbose=0)
        settings = "SB3 defaults (400-300, batch 256, lr 1e-3) + N(0, 0.1) noise, learning_starts 1000"
    cb = Clocked(a.eval_every, a.eval_episodes, a.eval_seed, targets, a.max_steps, a.quiet)
    model.learn(total_timesteps=a.max_steps, callback=cb)
    out = {
        "peer": f"stable-baselines3 {a.algo}",
        "versions": {
            "stable_baselines3": __import__("stable_baselines3").__version__,
            "torch": torch.__version__,
            "gymnasium": gym.__version__,
            "mujoco": __import__("mujoco").__version__,
        },
        "settings": settings,
        "env": "gymnasium Reacher-v5",
        "seed": a.seed,
        "threads": a.threads,
        "cpus": os.cpu_count(),
        "eval_every": a.eval_every,
        "eval_episodes": a.eval_episodes,
        "eval_seed": a.eval_seed,
        "max_steps": a.max_steps,
        "evals": cb.rows,
        # Whole run, evaluations included: lets the caller tell this process's load from
        # other processes' on the machine.
        "process_wall_s": time.perf_counter() - t_start,
        "process_cpu_s": time.process_time(),
        "reached": [
            {
                "target": t,
                "env_steps": r and r["env_steps"],
                "train_wall_s": r and r["train_wall_s"],
                "train_cpu_s": r and r["train_cpu_s"],
            }
            for t, r in cb.reached.items()
        ],
    }
    if a.json:
        print(json.dumps(out))
    else:
        for r in out["reached"]:
            got = "not reached" if r["env_steps"] is None else (
                f"{r['env_steps']} steps, {r['train_wall_s']:.1f} s")
            print(f"SB3 {a.algo} to {r['target']}: {got}")


if __name__ == "__main__":
    main()
