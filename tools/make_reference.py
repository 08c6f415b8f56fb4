#!/usr/bin/env python3
"""Write a `reacher-reference/1` file for any Reacher variant, with your own MuJoCo.

The file can then be checked with `faultflow sim-check FILE`. The variant is a text edit of
gymnasium's `reacher.xml`, as in tests/data/reacher/README.md; each case is replayed through
`gymnasium.make("Reacher-v5", xml_file=...)`, so obs and rewards are gymnasium's own.

Needs: pip install mujoco gymnasium imageio packaging

Example (the four study faults at once, plus a limit on joint0):
    python3 tools/make_reference.py --variant coupled --range1 -1 1 --damping 1 5 \
        --gear 100 100 --bend-deg 45 --range0 -2 2 --out coupled.json
"""
import argparse
import json
import math
import os
import re
import sys
import tempfile

import numpy as np


def variant_xml(base, a):
    x = base
    if a.tolerance is not None:
        x = x.replace('<option ', '<option tolerance="%r" ' % a.tolerance)
    if a.range0 is not None:
        x = x.replace('limited="false" name="joint0"',
                      'limited="true" range="%r %r" name="joint0"' % tuple(a.range0))
    x = re.sub(r'range="-3\.0 3\.0"', 'range="%r %r"' % tuple(a.range1), x)
    x = x.replace('name="joint0"', 'name="joint0" damping="%r"' % a.damping[0])
    x = x.replace('name="joint1"', 'name="joint1" damping="%r"' % a.damping[1])
    gears = iter(a.gear)
    x = re.sub(r'gear="200\.0"', lambda m: 'gear="%r"' % next(gears), x)
    b = math.radians(a.bend_deg)
    x = x.replace('<geom fromto="0 0 0 0.1 0 0" name="link1"',
                  '<geom fromto="0 0 0 %r %r 0" name="link1"' % (0.1 * math.cos(b), 0.1 * math.sin(b)))
    x = x.replace('<body name="fingertip" pos="0.11 0 0">',
                  '<body name="fingertip" pos="%r %r 0">' % (0.11 * math.cos(b), 0.11 * math.sin(b)))
    return x


def cases(rng, n, hi1):
    out = []
    out.append(("A_random", rng.uniform(-1, 1, (n, 2)), None))
    signs = [(1, 1), (-1, 1), (1, -1), (-1, -1)]
    out.append(("B_bangbang", np.array([signs[(k * 4) // n] for k in range(n)], float), None))
    k = np.arange(n)
    out.append(("C_sine", np.stack([0.3 * np.sin(2 * np.pi * k / 25),
                                    0.2 * np.sin(2 * np.pi * k / 15 + 0.5)], 1), None))
    out.append(("D_zero", np.zeros((n, 2)), None))
    near = np.array([(0.2, 1.0) if i < 40 else (0.0, 0.0) for i in range(n)])
    out.append(("E_near_limit", near, hi1 - 0.05))
    out.append(("F_saturated_random", rng.choice([-1.0, 1.0], (n, 2)), None))
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", required=True)
    p.add_argument("--range0", type=float, nargs=2, default=None, help="joint0 range (default unlimited)")
    p.add_argument("--range1", type=float, nargs=2, default=[-3.0, 3.0])
    p.add_argument("--damping", type=float, nargs=2, default=[1.0, 1.0])
    p.add_argument("--gear", type=float, nargs=2, default=[200.0, 200.0])
    p.add_argument("--bend-deg", type=float, default=0.0)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tolerance", type=float, default=None,
                   help="MuJoCo solver tolerance (default: MuJoCo's 1e-8)")
    p.add_argument("--out", required=True)
    a = p.parse_args()

    import gymnasium as gym
    import mujoco

    base = open(os.path.join(os.path.dirname(gym.__file__), "envs/mujoco/assets/reacher.xml")).read()
    xml = variant_xml(base, a)
    with tempfile.NamedTemporaryFile("w", suffix=".xml", delete=False) as f:
        f.write(xml)
        xml_path = f.name
    env = gym.make("Reacher-v5", xml_file=xml_path)
    u = env.unwrapped
    m, d = u.model, u.data
    rng = np.random.default_rng(a.seed)
    out_cases = []
    for i, (name, actions, q1_start) in enumerate(cases(rng, a.steps, a.range1[1])):
        env.reset(seed=a.seed * 100 + i)
        qpos, qvel = d.qpos.copy(), d.qvel.copy()
        if q1_start is not None:
            qpos[1] = q1_start
        u.set_state(qpos, qvel)
        tip = lambda: d.body("fingertip").xpos[:2].tolist()
        tgt = lambda: d.body("target").xpos[:2]
        init = {"qpos": qpos.tolist(), "qvel": qvel.tolist(), "obs": u._get_obs().tolist(),
                "fingertip_xy": tip(),
                "reward_dist": -float(np.linalg.norm(d.body("fingertip").xpos[:2] - tgt()))}
        steps = {k: [] for k in ["qpos", "qvel", "obs", "fingertip_xy", "reward_dist",
                                 "reward_dist_prestep", "reward_ctrl"]}
        prev = init["reward_dist"]
        for act in actions:
            obs, _, _, _, info = env.step(act)
            steps["qpos"].append(d.qpos.tolist())
            steps["qvel"].append(d.qvel.tolist())
            steps["obs"].append(obs.tolist())
            steps["fingertip_xy"].append(tip())
            steps["reward_dist"].append(float(info["reward_dist"]))
            steps["reward_dist_prestep"].append(prev)
            steps["reward_ctrl"].append(float(info["reward_ctrl"]))
            prev = float(info["reward_dist"])
        out_cases.append({"name": name, "initial": init, "actions": actions.tolist(), "steps": steps})
    b = math.radians(a.bend_deg)
    doc = {
        "format": "reacher-reference/1",
        "variant": a.variant,
        "variant_description": "made by tools/make_reference.py " + " ".join(sys.argv[1:]),
        "generator": {"engine": "MuJoCo", "mujoco_version": mujoco.__version__,
                      "gymnasium_version": gym.__version__, "numpy_version": np.__version__,
                      "significant_digits": 17},
        "sim": {"timestep": float(m.opt.timestep), "frame_skip": int(u.frame_skip),
                "env_dt": float(u.dt), "n_steps": a.steps, "integrator": "RK4",
                "ctrl_clip": [-1.0, 1.0]},
        "params": {"joint_range": [a.range0, a.range1], "damping": a.damping,
                   "armature": m.dof_armature[:2].tolist(), "gear": a.gear,
                   "fingertip_pos_in_link1": [0.11 * math.cos(b), 0.11 * math.sin(b)],
                   "link1_bend_rad": b},
        "xml": xml,
        "model": {"jnt_solref": m.jnt_solref.tolist(), "jnt_solimp": m.jnt_solimp.tolist(),
                  "dof_invweight0": m.dof_invweight0.tolist()},
        "cases": out_cases,
    }
    with open(a.out, "w") as f:
        json.dump(doc, f)
    os.unlink(xml_path)
    print("wrote", a.out, "with", len(out_cases), "cases")


if __name__ == "__main__":
    main()
