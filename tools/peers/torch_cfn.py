"""The CFlowNet reference's update and action selection, timed in PyTorch on this machine.

A same-run yardstick for `faultflow bench cfn`: peers.md's reference times were measured once,
and this machine's speed drifts by up to 2x over tens of minutes. This script does the work
the reference's `train()` and `select_action` do (Li et al.'s CFlowNets code, as peers.md
describes it), written here after reading it, not copied, on random data of Reacher's shapes:

update: draw `episodes` whole episodes from a replay of random episodes (numpy, as the
reference's list-of-episodes buffer), draw K uniform actions per step (numpy), retrieve the K
parent states with the retrieval network (no gradient), add the taken transition as the
(K+1)-th inflow edge; outflow edges are K uniform actions from the next state plus the next
taken action; flows are softplus outputs of the flow network; loss is the squared log
in/out-flow mismatch (terminal steps against the log reward); backward; one Adam step.
The retrieval network is not trained (the reference trains it on one update in five;
`bench cfn` leaves it out on our side too).

select: `candidates` uniform actions (numpy), the state repeated, one flow-network forward
without gradient, then a categorical draw proportional to the flows (or the argmax).

usage: python torch_cfn.py [--threads 2] [--repeats 5] [--skip-paper-update] --json
"""

import argparse
import json
import os
import statistics
import sys
import time

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

STATE, ACTION, STEPS = 11, 2, 50


class Flow(nn.Module):
    def __init__(self, h):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(STATE + ACTION, h), nn.ReLU(), nn.Linear(h, h),
                                 nn.ReLU(), nn.Linear(h, 1), nn.Softplus())

    def forward(self, s, a):
        return self.net(torch.cat([s, a], -1))


class Retrieval(nn.Module):
    def __init__(self, h):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(STATE + ACTION, h), nn.ReLU(), nn.Linear(h, h),
                                 nn.ReLU(), nn.Linear(h, h), nn.ReLU(), nn.Linear(h, STATE))

    def forward(self, s, a):
        return self.net(torch.cat([s, a], -1))


def replay(n, rng):
    """n random episodes: states, actions, rewards, next states (numpy, float64 like gym's)."""
    s = rng.standard_normal((n, STEPS, STATE))
    a = rng.uniform(-1, 1, (n, STEPS, ACTION))
    r = np.zeros((n, STEPS))
    r[:, -1] = rng.uniform(0, 1, n)
    s2 = np.concatenate([s[:, 1:], rng.standard_normal((n, 1, STATE))], 1)
    return s, a, r, s2


class Update:
    def __init__(self, h, retrieval_h, episodes, k, rng):
        self.flow, self.retr = Flow(h), Retrieval(retrieval_h)
        self.opt = torch.optim.Adam(self.flow.parameters(), lr=3e-4)
        self.b, self.k, self.rng = episodes, k, rng
        self.data = replay(max(2 * episodes, 256), rng)
        self.last = torch.zeros(episodes, STEPS)
        self.last[:, -1] = 1.0

    def __call__(self):
        b, k, rng = self.b, self.k, self.rng
        idx = rng.choice(len(self.data[0]), b, replace=False)
        s, a, r, s2 = (torch.as_tensor(x[idx], dtype=torch.float32) for x in self.data)
        with torch.no_grad():
            ua = torch.as_tensor(rng.uniform(-1, 1, (b, STEPS, k, ACTION)), dtype=torch.float32)
            here = s2.unsqueeze(2).expand(b, STEPS, k, STATE)
            parents = torch.cat([self.retr(here, ua), s.unsqueeze(2)], 2)
            in_actions = torch.cat([ua, a.unsqueeze(2)], 2)
        inflow = torch.log(self.flow(parents, in_actions).squeeze(-1).sum(-1) + 1.0)
        with torch.no_grad():
            ua = torch.as_tensor(rng.uniform(-1, 1, (b, STEPS, k, ACTION)), dtype=torch.float32)
            nxt = torch.cat([a[:, 1:], torch.zeros(b, 1, ACTION)], 1)
            out_actions = torch.cat([ua, nxt.unsqueeze(2)], 2)
            here = s2.unsqueeze(2).expand(b, STEPS, k + 1, STATE)
        outflow = torch.log(self.flow(here, out_actions).squeeze(-1).sum(-1) + 1.0)
        live = 1.0 - self.last
        target = torch.log(r * (k + 1) + 1.0)
        loss = ((inflow - outflow) * live) ** 2 + ((inflow - target) * self.last) ** 2
        loss = loss.sum(1).mean()
        self.opt.zero_grad()
        loss.backward()
        self.opt.step()


class Select:
    def __init__(self, h, candidates, argmax, rng):
        self.flow, self.m, self.argmax, self.rng = Flow(h), candidates, argmax, rng
        self.state = rng.standard_normal(STATE)

    def __call__(self):
        with torch.no_grad():
            a = torch.as_tensor(self.rng.uniform(-1, 1, (self.m, ACTION)), dtype=torch.float32)
            s = torch.as_tensor(self.state, dtype=torch.float32).reshape(1, -1).repeat(self.m, 1)
            f = self.flow(s, a).reshape(-1)
            i = f.argmax() if self.argmax else torch.multinomial(f, 1)[0]
            return a[i].numpy()


def timed(work, repeats, per, warmup=2):
    for _ in range(warmup):
        work()
    samples = []
    for _ in range(repeats):
        t = time.perf_counter()
        for _ in range(per):
            work()
        samples.append((time.perf_counter() - t) / per)
    return {"median_s": statistics.median(samples), "min_s": min(samples), "samples_s": samples}


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--skip-paper-update", action="store_true", help="skip the 0.7 TFLOP update")
    p.add_argument("--json", action="store_true", help="one JSON object on stdout")
    a = p.parse_args()
    if a.threads < 1 or a.repeats < 1:
        p.error("--threads and --repeats must be positive")
    torch.set_num_threads(a.threads)
    torch.manual_seed(a.seed)
    rng = np.random.default_rng(a.seed)
    t0, c0 = time.perf_counter(), time.process_time()
    out = {"torch": torch.__version__, "threads": a.threads, "cpus": os.cpu_count()}
    work = {
        "update_reduced": (Update(64, 64, 16, 31, rng), 10),
        "select_paper": (Select(256, 10_000, False, rng), 20),
        "select_reduced_argmax": (Select(64, 256, True, rng), 200),
        "select_reduced_sampled": (Select(64, 256, False, rng), 200),
    }
    if not a.skip_paper_update:
        work["update_paper"] = (Update(256, 256, 128, 99, rng), 1)
    for name, (w, per) in work.items():
        reps = min(a.repeats, 3) if name == "update_paper" else a.repeats
        out[name] = timed(w, reps, per, warmup=1 if name == "update_paper" else 2)
        if not a.json:
            print(f"{name}: {out[name]['median_s'] * 1e3:.3f} ms", file=sys.stderr, flush=True)
    # Lets the caller tell this process's load from other processes'.
    out["process_wall_s"] = time.perf_counter() - t0
    out["process_cpu_s"] = time.process_time() - c0
    if a.json:
        print(json.dumps(out))


if __name__ == "__main__":
    main()
