#!/usr/bin/env python3
"""Recovery on the desktop board: unannounced faults, adapted vs frozen vs R*.

Runs `faultflow-firmware-desktop` for every fault and seed with the fault injected
unannounced at a seeded tick of episode FAULT_AT, and scores episodes [FROM, TO) after it:
adapted (the firmware with the given flags) against frozen (the same blob, no
adaptation, no planning: the runner's baseline) and R* (the fault's host-adapted specialist,
frozen on the board, on the same episodes). y = (adapted - frozen) / (R* - frozen).

  tools/recovery.py --out DIR [--seeds 5] [--first-seed 0] [--faults rom@1,...] -- [desktop flags ...]

Writes DIR/runs.csv (a row per fault and seed) and DIR/table.csv (a row per fault) and
prints the table. Needs `cargo build --release -p faultflow-firmware-desktop`.
"""
import argparse, csv, json, os, subprocess, sys, statistics
from concurrent.futures import ThreadPoolExecutor

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
BIN = os.path.join(ROOT, "target", "release", "faultflow-firmware-desktop")
RSTAR = os.path.join(ROOT, "docs", "results", "device", "rstar")
# The fault, its R* blob's stem in docs/results/device/rstar/.
FAULTS = {
    "rom@1": "rom1",
    "damping@2": "damping2",
    "actuator@1": "actuator1",
    "structural@0.9": "structural0.9",
    "structural@2": "structural2",
    "rom+damping+actuator+structural": "all1",
    "rom-xml": "romxml",
    "damping-xml": "dampingxml",
    "actuator-xml": "actuatorxml",
}
# Faults with an R* that are not in the default list.
MORE_RSTAR = {
    # Progressive faults: the settled arm's R* (all four settle after 5,000 steps, damping
    # too; structural~10000 only at episode 200, so over 150-200 its R* is the end state's).
    "damping~5000": "damping1",
    "structural~10000": "structural1",
    "rom~5000+damping~5000+actuator~5000+structural~5000": "all1",
}


def run(args, out, fault, seed, extra, blob=None, baseline=True):
    os.makedirs(out, exist_ok=True)
    tick = 1 + (seed * 7919 + 13) % 48  # a seeded tick inside the episode
    cmd = [BIN, "--fault", fault, "--fault-at-episode", str(args.fault_at),
           "--fault-at-tick", str(tick), "--unannounced",
           "--episodes", str(args.fault_at + args.to), "--seed", str(seed), "--out", out]
    if blob:
        cmd += ["--blob", blob, "--no-fine-tune", "--no-plan"]
    if not baseline:
        cmd += ["--no-baseline"]
    cmd += extra
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    rows = list(csv.DictReader(open(os.path.join(out, "returns.csv"))))
    sl = rows[args.fault_at + args.start: args.fault_at + args.to]
    a = statistics.fmean(float(r["return_adapted"]) for r in sl)
    b = statistics.fmean(float(r["return_unadapted"]) for r in sl) if baseline else None
    healthy = statistics.fmean(float(r["return_adapted"]) for r in rows[:args.fault_at])
    summary = json.load(open(os.path.join(out, "summary.json")))
    fb = summary.get("fallback_episode")
    # Episodes after the fault's episode at which the fine-tuning fallback started.
    fallback = None if fb is None else fb - args.fault_at
    return a, b, healthy, tick, fallback


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", required=True)
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--first-seed", type=int, default=0, help="seeds FIRST .. FIRST+SEEDS-1")
    p.add_argument("--faults", default=",".join(FAULTS))
    p.add_argument("--fault-at", type=int, default=20, help="episode of the fault")
    p.add_argument("--start", type=int, default=5, help="first scored episode after the fault")
    p.add_argument("--to", type=int, default=26, help="end of the scored episodes after the fault (exclusive)")
    p.add_argument("--jobs", type=int, default=2)
    p.add_argument("extra", nargs="*", help="flags for the adapted run (after --)")
    args = p.parse_args()
    faults = [f for f in args.faults.split(",") if f]
    jobs = []
    with ThreadPoolExecutor(args.jobs) as ex:
        for f in faults:
            stem = FAULTS.get(f) or MORE_RSTAR.get(f)
            blob = os.path.join(RSTAR, f"{stem}.ffpb") if stem else None
            for s in range(args.first_seed, args.first_seed + args.seeds):
                d = os.path.join(args.out, "runs", f"{f}-s{s}")
                ja = ex.submit(run, args, d, f, s, args.extra)
                jr = ex.submit(run, args, d + "-rstar", f, s, [], blob, False) if blob and os.path.exists(blob) else None
                jobs.append((f, s, ja, jr))
        rows = []
        for f, s, ja, jr in jobs:
            a, b, h, tick, fb = ja.result()
            r = jr.result()[0] if jr else None
            rows.append(dict(fault=f, seed=s, fault_tick=tick, healthy=h, adapted=a, frozen=b, rstar=r,
                             fallback_after=fb))
    with open(os.path.join(args.out, "runs.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    table = []
    for f in faults:
        rs = [r for r in rows if r["fault"] == f]
        m = lambda k: statistics.fmean(r[k] for r in rs) if all(r[k] is not None for r in rs) else None
        a, b, r = m("adapted"), m("frozen"), m("rstar")
        y = (a - b) / (r - b) if r is not None and abs(r - b) >= 0.2 else None
        better = sum(x["adapted"] > x["frozen"] for x in rs)
        fbs = [x["fallback_after"] for x in rs if x["fallback_after"] is not None]
        table.append(dict(fault=f, healthy=m("healthy"), adapted=a, frozen=b, rstar=r,
                          gap=None if r is None else r - b, y=y, seeds_better=f"{better}/{len(rs)}",
                          fallback=f"{len(fbs)}/{len(rs)}" + (f" (after {statistics.median(fbs):g})" if fbs else "")))
    with open(os.path.join(args.out, "table.csv"), "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    fmt = lambda x: "" if x is None else (f"{x:.2f}" if isinstance(x, float) else str(x))
    print("| fault | healthy | adapted | frozen | R* | R*-frozen | y | better | fine-tuning fallback |")
    print("|---|---|---|---|---|---|---|---|---|")
    for t in table:
        print("| " + " | ".join(fmt(v) for v in t.values()) + " |")


if __name__ == "__main__":
    sys.exit(main())
