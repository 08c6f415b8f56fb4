#!/usr/bin/env python3
"""Compare the masses MuJoCo compiled for reference files with the closed form of the Rust plant.

For every `reacher-reference/1` file given, the stored `xml` is compiled with MuJoCo and its
body masses, centres of mass and z-inertias are compared with the closed form built from the
file's `params` alone (capsule of length L, radius r, density rho: mass = rho*pi*r^2*L +
rho*(4/3)*pi*r^3, z-inertia about its centre = cyl*(3r^2 + L^2)/12 + spheres*(2r^2/5 + L^2/4 +
3Lr/8); fingertip sphere mass rho*(4/3)*pi*rf^3, inertia 0.4*m*rf^2; the capsules of a kinked
link1 are summed as separate solids, as MuJoCo does). Body 1 here is MuJoCo's body1 plus the
welded fingertip body. Also checks that the file's `model.body_*` equal the live compile.

Needs: pip install mujoco

    python3 tools/check_reference_mass.py tests/data/reacher-xml/*.json
"""
import json
import math
import sys

import numpy as np


def capsule(p, q, r, rho):
    """(mass, centre, z-inertia about the centre) of a capsule lying in the xy plane."""
    p, q = np.asarray(p, float), np.asarray(q, float)
    L = float(np.linalg.norm(q - p))
    cyl = rho * math.pi * r * r * L
    sph = rho * 4.0 / 3.0 * math.pi * r ** 3
    izz = cyl * (3 * r * r + L * L) / 12 + sph * (2 * r * r / 5 + L * L / 4 + 3 * L * r / 8)
    return cyl + sph, (p + q) / 2, izz


def combine(parts):
    m = sum(pm for pm, _, _ in parts)
    c = sum(pm * pc for pm, pc, _ in parts) / m
    i = sum(pi + pm * float(np.sum((pc - c) ** 2)) for pm, pc, pi in parts)
    return m, c, i


def rot(b, p):
    return np.array([math.cos(b) * p[0] - math.sin(b) * p[1], math.sin(b) * p[0] + math.cos(b) * p[1]])


def closed_form(pr):
    rho, r, rf = pr.get("density", 1000.0), pr.get("link_radius", 0.01), pr.get("fingertip_radius", 0.01)
    L0, L1 = pr.get("link0_length", 0.1), pr.get("link1_length", 0.1)
    b, kink = pr["link1_bend_rad"], pr.get("link1_kink")
    body0 = combine([capsule((0, 0), (L0, 0), r, rho)])
    if kink is None:
        segs = [((0, 0), rot(b, (L1, 0)))]
    else:
        f, k = kink
        K = np.array([f * L1, 0.0])
        E = K + (1 - f) * L1 * np.array([math.cos(k), math.sin(k)])
        segs = [((0, 0), rot(b, K)), (rot(b, K), rot(b, E))]
    mf = rho * 4.0 / 3.0 * math.pi * rf ** 3
    tip = (mf, np.asarray(pr["fingertip_pos_in_link1"], float), 0.4 * mf * rf * rf)
    body1 = combine([capsule(p, q, r, rho) for p, q in segs] + [tip])
    return body0, body1


def izz_body(m, i):
    """z-inertia about the body's centre of mass, in the body frame."""
    w, x, y, z = m.body_iquat[i]
    # third row of the rotation matrix of (w, x, y, z): R[2, :]
    r2 = np.array([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)])
    return float(np.sum(r2 * r2 * m.body_inertia[i]))


def mujoco_side(m):
    b0, b1, bt = (m.body(n).id for n in ("body0", "body1", "fingertip"))
    body0 = (float(m.body_mass[b0]), m.body_ipos[b0][:2].copy(), izz_body(m, b0))
    tip_c = m.body_pos[bt][:2] + m.body_ipos[bt][:2]  # fingertip body_quat is identity
    body1 = combine([(float(m.body_mass[b1]), m.body_ipos[b1][:2].copy(), izz_body(m, b1)),
                     (float(m.body_mass[bt]), tip_c, izz_body(m, bt))])
    return body0, body1


def rel(a, b):
    return abs(a - b) / abs(b)


def main():
    import mujoco
    worst = 0.0
    for path in sys.argv[1:]:
        d = json.load(open(path))
        m = mujoco.MjModel.from_xml_string(d["xml"])
        stored = d.get("model", {})
        keys = [k for k in ("body_mass", "body_ipos", "body_inertia") if k in stored]
        same = all(np.array_equal(np.asarray(stored[k]), getattr(m, k)) for k in keys) if keys \
            else "n/a (not stored)"
        print("%s (%s)  file model.body_* == live compile: %s" % (path, d["variant"], same))
        print("  MuJoCo body_mass:", " ".join("%s=%.17g" % (m.body(i).name, m.body_mass[i])
                                            for i in range(m.nbody)))
        for name, mj, cf in zip(("body0", "body1+fingertip"), mujoco_side(m), closed_form(d["params"])):
            dm, di = rel(mj[0], cf[0]), rel(mj[2], cf[2])
            dc = float(np.max(np.abs(mj[1] - cf[1])))
            worst = max(worst, dm, di)
            print("  %-16s mass mj=%.17g cf=%.17g rel=%.2e | com |d|=%.1e m | Izz mj=%.17g cf=%.17g rel=%.2e"
                  % (name, mj[0], cf[0], dm, dc, mj[2], cf[2], di))
    print("worst relative difference (mass, Izz): %.2e -> %s" % (worst, "match to 1e-9" if worst <= 1e-9 else "MISMATCH"))


if __name__ == "__main__":
    main()
