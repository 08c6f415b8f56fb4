#!/usr/bin/env python3
"""Our Reacher (the `faultflow` Python package) against gymnasium + MuJoCo Reacher-v5.

1. Step for step: for each fault, MuJoCo runs `reacher.xml` with the same edit
   (tools/make_reference.py writes it from the arm's parameters, solver tolerance 1e-14 as
   in tests/data/reacher-xml/), started from our reset state (qpos, qvel), fed the same
   actions (random, bang-bang, beyond the ±1 clip); reports the largest difference of obs,
   reward, reward_dist, reward_ctrl and qpos/qvel (and of reward="v2" against MuJoCo's
   distance before the step). The same with a fault switch in
   mid-episode (MuJoCo: the state moves to the other XML's model).
2. Policies in MuJoCo: our exported policy acts in MuJoCo's env on the episodes of
   `faultflow eval --seed S` (MuJoCo starts from our reset states) and the returns are
   compared with `faultflow eval --json`'s, episode by episode.
3. Throughput of our env, single and vector, against gymnasium's Reacher-v5.

Needs: the faultflow wheel (python/README.md), gymnasium, mujoco, numpy; for 2. the
`faultflow` binary (--bin). Exits 1 if a difference exceeds its tolerance.

    python3 tools/gym_crosscheck.py --policy firmware-sim/blobs/reacher-h56-log.ffpb
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.dont_write_bytecode = True  # no __pycache__ in tools/ from importing make_reference

import gymnasium as gym  # noqa: E402

import faultflow  # noqa: E402
import make_reference  # noqa: E402

# The ±1 clip, both reward terms and the limit constraint all matter; MuJoCo's solver at
# 1e-14 and our closed form agree to rounding (tests/data/reacher-xml/README.md).
TOL = 1e-9
RETURN_TOL = 1e-6

HEALTHY = faultflow.ReacherEnv("normal").params()


def xml_args(p):
    """make_reference.py options for the arm `p` (a `params()` dict), or None if it changes
    something that tool cannot write (control limit, solver, timestep)."""
    for k in ("ctrl_limit", "solref", "solimp", "timestep", "frame_skip"):
        if p[k] != HEALTHY[k]:
            return None
    r0, r1 = p["joint_range"]
    if r1 is None:
        return None
    a = ["--range1", repr(r1[0]), repr(r1[1])]
    if r0 is not None:
        a += ["--range0", repr(r0[0]), repr(r0[1])]
    a += ["--damping"] + [repr(x) for x in p["damping"]]
    a += ["--gear"] + [repr(x) for x in p["gear"]]
    a += ["--armature"] + [repr(x) for x in p["armature"]]
    a += ["--link-radius", repr(p["link_radius"])]
    a += ["--link-lengths", repr(p["link0_length"]), repr(p["link1_length"])]
    a += ["--density", repr(p["density"])]
    a += ["--fingertip-pos"] + [repr(x) for x in p["fingertip_pos"]]
    a += ["--fingertip-radius", repr(p["fingertip_radius"])]
    a += ["--bend-deg", repr(math.degrees(p["link1_bend"]))]
    if p["link1_kink"] is not None:
        a += ["--kink", repr(p["link1_kink"][0]), repr(math.degrees(p["link1_kink"][1]))]
    return a


_BASE = None
_XML_FILES = []


def mujoco_env(fault):
    """gymnasium's Reacher-v5 on the XML of `fault` (unwrapped: we step past nothing)."""
    global _BASE
    if _BASE is None:
        path = os.path.join(os.path.dirname(gym.__file__), "envs/mujoco/assets/reacher.xml")
        with open(path) as f:
            _BASE = f.read()
    # A ramp changes the arm every step; one XML is one arm.
    if "~" in faultflow.check_fault(fault):
        return None
    args = xml_args(faultflow.ReacherEnv(fault).params())
    if args is None:
        return None
    ns = make_reference.parse_args(args + ["--variant", fault, "--tolerance", "1e-14",
                                           "--out", "-"])
    with tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False) as f:
        f.write(make_reference.variant_xml(_BASE, ns))
    _XML_FILES.append(f.name)
    return gym.make("Reacher-v5", xml_file=f.name).unwrapped


def actions(rng, n):
    """Random, bang-bang and beyond-the-clip actions (float32, as the action space)."""
    a = rng.uniform(-1, 1, (n, 2))
    k = rng.integers(0, 4, n)
    a[k == 1] = rng.choice([-1.0, 1.0], (int((k == 1).sum()), 2))
    a[k == 2] *= 1.4  # MuJoCo clips ctrl at ±1; reward_ctrl sees the action as given
    return a.astype(np.float32)


class Diff:
    def __init__(self):
        self.m = {k: 0.0 for k in ("obs", "reward", "reward_dist", "reward_ctrl", "qpos", "qvel",
                                   "v2_reward_dist")}
        self.steps = 0
        self.prev = None  # MuJoCo's reward_dist before the next step

    def add(self, key, a, b):
        self.m[key] = max(self.m[key], float(np.max(np.abs(np.asarray(a) - np.asarray(b)))))

    def worst(self):
        return max(self.m.values())

    def text(self):
        return "  ".join(f"{k} {v:.1e}" for k, v in self.m.items())


def mj_reward_dist(mj):
    """−|fingertip − target| of MuJoCo's state now (Reacher-v5's reward_dist)."""
    return -float(np.linalg.norm(mj.get_body_com("fingertip") - mj.get_body_com("target")))


def compare_step(d, ours, ours_v2, mj, a):
    """One step of both; `ours_v2` (reward="v2") must report the distance before the step:
    MuJoCo's reward_dist of the step before (its body positions after `mj_step` are those
    of the last stage, which a fresh `mj_forward` at a fault switch would not reproduce)."""
    before = d.prev
    o1, r1, _, _, i1 = ours.step(a)
    # gymnasium squares the action in its own dtype (float32: reward_ctrl off by ~1e-7); we
    # and `faultflow eval` widen it to float64 first, so MuJoCo gets the widened values.
    o2, r2, _, _, i2 = mj.step(a.astype(np.float64))
    d.add("obs", o1, o2)
    d.add("reward", r1, r2)
    d.add("reward_dist", i1["reward_dist"], i2["reward_dist"])
    d.add("reward_ctrl", i1["reward_ctrl"], i2["reward_ctrl"])
    q, v = ours.state()
    d.add("qpos", q, mj.data.qpos)
    d.add("qvel", v, mj.data.qvel)
    _, r3, _, _, i3 = ours_v2.step(a)
    d.add("v2_reward_dist", i3["reward_dist"], before)
    d.add("reward", r3, before + i2["reward_ctrl"])
    d.prev = i2["reward_dist"]
    d.steps += 1


def start_both(d, ours, ours_v2, mj, seed):
    """Our next episode, and MuJoCo's set to its start state; the start obs compared."""
    o, _ = ours.reset()
    o_v2, _ = ours_v2.reset()
    q, v = ours.state()
    mj.reset(seed=seed)
    mj.set_state(q, v)
    d.add("obs", o, mj._get_obs())
    d.add("obs", o_v2, mj._get_obs())
    d.prev = mj_reward_dist(mj)


def crosscheck(fault, episodes, seed, switch_to=None):
    """Max differences over `episodes` episodes; with `switch_to`, the fault switches at
    step 25 of each episode (and back at its reset)."""
    mj = mujoco_env(fault)
    mj2 = mujoco_env(switch_to) if switch_to else None
    if mj is None or (switch_to and mj2 is None):
        return None
    ours = faultflow.ReacherEnv(fault, reward="v5", seed=seed)
    ours_v2 = faultflow.ReacherEnv(fault, reward="v2", seed=seed)
    rng = np.random.default_rng(seed)
    d = Diff()
    for ep in range(episodes):
        if switch_to:
            ours.set_fault(fault)
            ours_v2.set_fault(fault)
        start_both(d, ours, ours_v2, mj, ep)
        env_mj = mj
        for t, a in enumerate(actions(rng, faultflow.EPISODE_LEN)):
            if switch_to and t == 25:
                ours.set_fault(switch_to)
                ours_v2.set_fault(switch_to)
                mj2.reset(seed=ep)
                mj2.set_state(mj.data.qpos.copy(), mj.data.qvel.copy())
                env_mj = mj2
            compare_step(d, ours, ours_v2, env_mj, a)
    return d


def run_eval(bin_path, model, fault, episodes, seed, reward="v5"):
    out = subprocess.run([bin_path, "eval", "--model", model, "--env", fault, "--episodes",
                          str(episodes), "--seed", str(seed), "--reward", reward, "--json"],
                         check=True, capture_output=True, text=True).stdout
    return json.loads(out)["returns"]


def policy_in_mujoco(model, fault, episodes, seed, widen=True):
    """Returns of `model` in MuJoCo's env on the episodes of `faultflow eval --seed seed`
    (`widen`: float32 actions passed as float64, as `faultflow eval` steps with them)."""
    mj = mujoco_env(fault)
    ours = faultflow.ReacherEnv(fault, reward="v5", seed=seed)
    pol = faultflow.load_policy(model, seed=seed)
    rets = []
    for ep in range(episodes):
        ours.reset()
        q, v = ours.state()
        mj.reset(seed=ep)
        mj.set_state(q, v)
        obs = mj._get_obs()
        ret = 0.0
        for _ in range(faultflow.EPISODE_LEN):
            act = pol(obs)
            obs, r, _, _, _ = mj.step(act.astype(np.float64) if widen else act)
            ret += r
        rets.append(ret)
    return rets


def policy_in_ours(model, fault, episodes, seed, reward):
    """Returns of `model` in our Python env: episode k after construction is episode k of
    `faultflow eval --seed seed`."""
    env = faultflow.ReacherEnv(fault, reward=reward, seed=seed)
    pol = faultflow.load_policy(model, seed=seed)
    rets = []
    for _ in range(episodes):
        obs, _ = env.reset()
        ret, trunc = 0.0, False
        while not trunc:
            obs, r, _, trunc, _ = env.step(pol(obs))
            ret += r
        rets.append(ret)
    return rets


def compare_policy(report, bin_path, model, fault, episodes, seed):
    name = os.path.basename(model)
    rec = report["policies"].setdefault(f"{model} on {fault}", {})
    bad = False
    if mujoco_env(fault) is None:
        print(f"policy {name} on {fault}: MuJoCo skipped (not one reacher.xml edit)")
    else:
        ours = run_eval(bin_path, model, fault, episodes, seed)
        theirs = policy_in_mujoco(model, fault, episodes, seed)
        diff = float(np.max(np.abs(np.array(ours) - np.array(theirs))))
        f32 = policy_in_mujoco(model, fault, episodes, seed, widen=False)
        diff32 = float(np.max(np.abs(np.array(ours) - np.array(f32))))
        rec.update({"faultflow_eval_mean": float(np.mean(ours)),
                    "mujoco_mean": float(np.mean(theirs)), "max_episode_diff": diff,
                    "max_episode_diff_float32_actions": diff32})
        bad |= diff > RETURN_TOL
        print(f"policy {name} on {fault}, {episodes} episodes (seed {seed}): faultflow eval "
              f"--reward v5 {np.mean(ours):.6f}, MuJoCo {np.mean(theirs):.6f}, max per-episode "
              f"|diff| {diff:.2e}{'  FAIL' if diff > RETURN_TOL else ''} (float32 actions into "
              f"gymnasium: {diff32:.1e})")
    # The study's convention, in our Python env: the same code as `faultflow eval`, so equal.
    ours_v2 = run_eval(bin_path, model, fault, episodes, seed, reward="v2")
    py_v2 = policy_in_ours(model, fault, episodes, seed, "v2")
    diff_v2 = float(np.max(np.abs(np.array(ours_v2) - np.array(py_v2))))
    rec["python_env_v2_max_episode_diff"] = diff_v2
    bad |= diff_v2 > 1e-12
    print(f"policy {name} on {fault}: faultflow.ReacherEnv(reward=\"v2\") {np.mean(py_v2):.6f}, "
          f"faultflow eval --reward v2 {np.mean(ours_v2):.6f}, max per-episode |diff| "
          f"{diff_v2:.1e}{'  FAIL' if diff_v2 > 1e-12 else ''}")
    return not bad


def throughput(make, steps, batch=1):
    env = make()
    rng = np.random.default_rng(0)
    shape = (batch, 2) if batch > 1 else (2,)
    acts = rng.uniform(-1, 1, (256,) + shape).astype(np.float32)
    env.reset(seed=0)
    n, t0 = 0, time.perf_counter()
    while n < steps:
        for a in acts:
            _, _, term, trunc, _ = env.step(a)
            if batch == 1 and (term or trunc):
                env.reset()
            n += batch
    return n / (time.perf_counter() - t0)


def main():
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--faults", nargs="*", default=None,
                   help="faults to cross-check (default: every preset of `faultflow env --list` and "
                        "damping@0.5, rom+actuator, gear[0]=150)")
    p.add_argument("--episodes", type=int, default=10, help="episodes per fault")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--policy", action="append", default=[],
                   help="exported model (*.ffpb or model.json) to run in MuJoCo (repeatable)")
    p.add_argument("--policy-faults", nargs="+", default=["normal", "rom-xml"],
                   help="faults the policies are evaluated on")
    p.add_argument("--policy-episodes", type=int, default=20)
    p.add_argument("--bin", default=None,
                   help="the faultflow binary (default: $CARGO_TARGET_DIR or target, release)")
    p.add_argument("--bench-steps", type=int, default=0,
                   help="throughput: env steps per measurement (0: skip)")
    p.add_argument("--json", default=None, help="also write the numbers here")
    a = p.parse_args()
    # The presets, a severity, a combination and a single edit.
    extra = ["damping@0.5", "rom+actuator", "gear[0]=150"]
    faults = a.faults if a.faults is not None else faultflow.PRESET_FAULTS + extra
    report = {"tolerance": TOL, "faults": {}, "switch": {}, "policies": {}}
    ok = True

    print(f"step-for-step vs gymnasium Reacher-v5 + MuJoCo ({a.episodes} episodes of 50 steps each, reward v5)")
    for f in faults:
        d = crosscheck(f, a.episodes, a.seed)
        if d is None:
            print(f"  {f:<18} skipped: not one reacher.xml edit (a ramp, or solver/control fields)")
            continue
        bad = d.worst() > TOL
        ok &= not bad
        report["faults"][f] = d.m
        print(f"  {f:<18} max |diff| {d.worst():.2e} ({d.text()}){'  FAIL' if bad else ''}")
    print("fault switch at step 25 (from -> to)")
    for f in faults:
        if f == "normal":
            continue
        for frm, to in (("normal", f), (f, "normal")):
            d = crosscheck(frm, max(1, a.episodes // 2), a.seed + 1, switch_to=to)
            if d is None:
                continue
            bad = d.worst() > TOL
            ok &= not bad
            report["switch"][f"{frm}->{to}"] = d.m
            print(f"  {frm + ' -> ' + to:<30} max |diff| {d.worst():.2e}{'  FAIL' if bad else ''}")

    if a.policy:
        bin_path = a.bin or os.path.join(os.environ.get("CARGO_TARGET_DIR", "target"),
                                         "release", "faultflow")
        seed = faultflow.EVAL_SEED
        for model in a.policy:
            for fault in a.policy_faults:
                ok &= compare_policy(report, bin_path, model, fault, a.policy_episodes, seed)

    if a.bench_steps:
        n = a.bench_steps
        rates = {
            "faultflow.ReacherEnv": throughput(lambda: faultflow.ReacherEnv("normal", seed=0), n),
            "gym.make(faultflow/Reacher-v0)": throughput(
                lambda: gym.make(faultflow.ENV_ID, fault="normal"), n),
            "gym.make(Reacher-v5)": throughput(lambda: gym.make("Reacher-v5"), n),
            "Reacher-v5 unwrapped": throughput(lambda: gym.make("Reacher-v5").unwrapped, n),
        }
        for k in (16, 256):
            rates[f"faultflow.ReacherVectorEnv({k})"] = throughput(
                lambda: faultflow.ReacherVectorEnv(k, seed=0), 20 * n, batch=k)
        rates["SyncVectorEnv(16 x Reacher-v5)"] = throughput(
            lambda: gym.vector.SyncVectorEnv([lambda: gym.make("Reacher-v5")] * 16), n, batch=16)
        report["steps_per_s"] = rates
        print("throughput (env steps/s, this machine, one thread)")
        for k, v in rates.items():
            print(f"  {k:<36} {v:>12,.0f}")

    for f in _XML_FILES:
        os.unlink(f)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(report, fh, indent=1)
    print("crosscheck", "ok" if ok else "FAILED")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
