#!/usr/bin/env python3
"""Write a `reacher-reference/1` file for any Reacher variant, with your own MuJoCo.

The file can then be checked with `faultflow sim-check FILE`. The variant is a text edit of
gymnasium's `reacher.xml`, as in tests/data/reacher/README.md; each case is replayed through
`gymnasium.make("Reacher-v5", xml_file=...)`, so obs and rewards are gymnasium's own.
The `params` block lists every arm parameter (joint ranges, damping, armature, gear, control
limit, link lengths and radius, fingertip radius and position, density, bend and kink of link1),
so a simulator can build the arm from it alone.

Needs: pip install mujoco gymnasium imageio packaging

Options that are left at their defaults do not touch the XML (so an old command line writes the
same XML as before; --damping is always written, as it always was). Geometry options:
  --link-lengths L0 L1   link0 capsule 0->L0 (body1 sits at L0), link1 capsule length L1
  --link-radius R        radius of both link capsules
  --fingertip-pos X Y    fingertip body in link1's frame before the bend
  --fingertip-radius R   fingertip sphere radius
  --density RHO          default geom density (MuJoCo's default 1000)
  --armature A0 A1       joint armature
  --kink FRAC DEG        link1 as two capsules, link1a (0,0)->K=FRAC*L1*(1,0) and
                         link1b K->K+(1-FRAC)*L1*(cos DEG, sin DEG); --bend-deg then rotates
                         both capsules and the fingertip about joint1

Examples:
    # the four study faults at once, plus a limit on joint0
    python3 tools/make_reference.py --variant coupled --range1 -1 1 --damping 1 5 \
        --gear 100 100 --bend-deg 45 --range0 -2 2 --out coupled.json
    # the authors' L-shaped link1 (capsules (0,0)->(0.05,0)->(0.05,0.05), fingertip at (0.11,0))
    python3 tools/make_reference.py --variant structural-l-xml --kink 0.5 90 \
        --tolerance 1e-14 --out structural-l-xml.json
    # thick links, weaker joint1 armature, bent link, mixed faults
    python3 tools/make_reference.py --variant mixed --link-radius 0.03 --damping 2 6 \
        --gear 150 200 --range1 -1.5 1.5 --bend-deg 20 --armature 1 0.5 --out mixed.json
"""
import argparse
import json
import math
import os
import re
import sys
import tempfile

import numpy as np

# gymnasium's reacher.xml, as the defaults of the options below.
HEALTHY = {"armature": [1.0, 1.0], "link_radius": 0.01, "link_lengths": [0.1, 0.1],
           "density": 1000.0, "fingertip_pos": [0.11, 0.0], "fingertip_radius": 0.01}


def sub1(pattern, repl, text, count=1):
    """re.sub that insists on exactly `count` matches (the edit must not silently miss)."""
    out, n = re.subn(pattern, repl, text)
    if n != count:
        raise SystemExit("reacher.xml edit %r matched %d times, expected %d" % (pattern, n, count))
    return out


def rot(b, p):
    """p rotated by b (rad) about z, as the Rust plant does."""
    c, s = math.cos(b), math.sin(b)
    return (c * p[0] - s * p[1], s * p[0] + c * p[1])


def fingertip_after_bend(a):
    b = math.radians(a.bend_deg)
    x, y = a.fingertip_pos
    if y == 0.0:  # the original formula, so old commands write the same digits
        return (x * math.cos(b), x * math.sin(b))
    return rot(b, (x, y))


def link1_segments(a):
    """link1's capsules in body1's frame after the bend: [(name, start, end)]."""
    b = math.radians(a.bend_deg)
    L1 = a.link_lengths[1]
    if a.kink is None:
        # the original formula, so old commands write the same digits
        return [("link1", (0.0, 0.0), (L1 * math.cos(b), L1 * math.sin(b)))]
    frac, deg = a.kink
    k = math.radians(deg)
    K = (frac * L1, 0.0)
    E = (K[0] + (1.0 - frac) * L1 * math.cos(k), K[1] + (1.0 - frac) * L1 * math.sin(k))
    return [("link1a", (0.0, 0.0), rot(b, K)), ("link1b", rot(b, K), rot(b, E))]


def fromto(p, q):
    start = "0 0 0" if p == (0.0, 0.0) else "%r %r 0" % p
    return start + " %r %r 0" % q


def variant_xml(base, a):
    x = base
    if a.tolerance is not None:
        x = sub1(r'<option ', '<option tolerance="%r" ' % a.tolerance, x)
    if a.range0 is not None:
        x = sub1(r'limited="false" name="joint0"',
                 'limited="true" range="%r %r" name="joint0"' % tuple(a.range0), x)
    x = sub1(r'range="-3\.0 3\.0"', 'range="%r %r"' % tuple(a.range1), x)
    arm = a.armature != HEALTHY["armature"]
    for j in (0, 1):
        extra = ' armature="%r"' % a.armature[j] if arm else ''
        x = sub1(r'name="joint%d"' % j, 'name="joint%d" damping="%r"%s' % (j, a.damping[j], extra), x)
    gears = iter(a.gear)
    x = sub1(r'gear="200\.0"', lambda m: 'gear="%r"' % next(gears), x, count=2)
    if a.density != HEALTHY["density"]:
        x = sub1(r'(<default>\s*<joint [^>]*/>\s*<geom )', r'\g<1>density="%r" ' % a.density, x)
    L0 = a.link_lengths[0]
    if L0 != HEALTHY["link_lengths"][0]:
        x = sub1(r'<geom fromto="0 0 0 0\.1 0 0" name="link0"',
                 '<geom fromto="0 0 0 %r 0 0" name="link0"' % L0, x)
        x = sub1(r'<body name="body1" pos="0\.1 0 0">', '<body name="body1" pos="%r 0 0">' % L0, x)
    # link1: one capsule (bent as a whole) or two (kink); the rest of the element is kept
    m = re.search(r'([ \t]*)(<geom fromto=")0 0 0 0\.1 0 0(" name=")link1("[^>]*/>)', x)
    if m is None:
        raise SystemExit("reacher.xml: link1 geom not found")
    ind, g0, g1, g2 = m.groups()
    segs = link1_segments(a)
    geoms = "\n".join(ind + g0 + fromto(p, q) + g1 + name + g2 for name, p, q in segs)
    x = x[:m.start()] + geoms + x[m.end():]
    fx, fy = fingertip_after_bend(a)
    x = sub1(r'<body name="fingertip" pos="0\.11 0 0">',
             '<body name="fingertip" pos="%r %r 0">' % (fx, fy), x)
    if a.link_radius != HEALTHY["link_radius"]:
        names = ["link0"] + [n for n, _, _ in segs]
        for n in names:
            x = sub1(r'(name="%s" [^>]*size=")\.01(")' % n, r'\g<1>%r\g<2>' % a.link_radius, x)
    if a.fingertip_radius != HEALTHY["fingertip_radius"]:
        x = sub1(r'(<geom contype="0" name="fingertip" [^>]*size=")\.01(")',
                 r'\g<1>%r\g<2>' % a.fingertip_radius, x)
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


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--variant", required=True)
    p.add_argument("--range0", type=float, nargs=2, default=None, help="joint0 range (default unlimited)")
    p.add_argument("--range1", type=float, nargs=2, default=[-3.0, 3.0])
    p.add_argument("--damping", type=float, nargs=2, default=[1.0, 1.0])
    p.add_argument("--gear", type=float, nargs=2, default=[200.0, 200.0])
    p.add_argument("--bend-deg", type=float, default=0.0,
                   help="rotation of link1 and the fingertip about joint1 (deg)")
    p.add_argument("--armature", type=float, nargs=2, default=list(HEALTHY["armature"]))
    p.add_argument("--link-radius", type=float, default=HEALTHY["link_radius"],
                   help="radius of both link capsules (m)")
    p.add_argument("--link-lengths", type=float, nargs=2, default=list(HEALTHY["link_lengths"]),
                   metavar=("L0", "L1"), help="link0 length (= body1 position), link1 length (m)")
    p.add_argument("--density", type=float, default=HEALTHY["density"],
                   help="density of every geom (kg/m^3; default MuJoCo's 1000)")
    p.add_argument("--fingertip-pos", type=float, nargs=2, default=list(HEALTHY["fingertip_pos"]),
                   metavar=("X", "Y"), help="fingertip body in link1's frame before the bend (m)")
    p.add_argument("--fingertip-radius", type=float, default=HEALTHY["fingertip_radius"])
    p.add_argument("--kink", type=float, nargs=2, default=None, metavar=("FRAC", "DEG"),
                   help="link1 as two capsules kinked by DEG at FRAC of its length")
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--tolerance", type=float, default=None,
                   help="MuJoCo solver tolerance (default: MuJoCo's 1e-8)")
    p.add_argument("--out", required=True)
    a = p.parse_args(argv)
    if a.kink is not None and not 0.0 < a.kink[0] < 1.0:
        p.error("--kink FRAC must lie in (0, 1)")
    return a


def main():
    a = parse_args()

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
                   "armature": a.armature, "gear": a.gear,
                   "ctrl_limit": 1.0,
                   "link0_length": a.link_lengths[0], "link1_length": a.link_lengths[1],
                   "link_radius": a.link_radius, "fingertip_radius": a.fingertip_radius,
                   "density": a.density,
                   "fingertip_pos_in_link1": list(fingertip_after_bend(a)),
                   "link1_bend_rad": b,
                   "link1_kink": None if a.kink is None else [a.kink[0], math.radians(a.kink[1])]},
        "xml": xml,
        "model": {"jnt_solref": m.jnt_solref.tolist(), "jnt_solimp": m.jnt_solimp.tolist(),
                  "dof_invweight0": m.dof_invweight0.tolist(),
                  "body_names": [m.body(i).name for i in range(m.nbody)],
                  "body_mass": m.body_mass.tolist(), "body_ipos": m.body_ipos.tolist(),
                  "body_inertia": m.body_inertia.tolist(), "body_iquat": m.body_iquat.tolist()},
        "cases": out_cases,
    }
    with open(a.out, "w") as f:
        json.dump(doc, f)
    os.unlink(xml_path)
    print("wrote", a.out, "with", len(out_cases), "cases")


if __name__ == "__main__":
    main()
