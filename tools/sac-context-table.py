#!/usr/bin/env python3
"""The table of docs/results/sac-context/: per fault, the frozen healthy blob, R*, and each
method's mean return with its recovery y = (method - frozen) / (R* - frozen), all on the same
100 episodes (seed 1000).

    tools/sac-context-table.py EVAL.csv [EVAL.csv ...] --rstar RSTAR.csv COLUMN...

EVAL.csv files have the rows of tools/conditioned-eval.sh
(label,model,context,context_noise,env,return_mean,return_ci95,distance_mean); the row
labelled `frozen` is the frozen policy. RSTAR.csv: fault,model,return_mean,return_ci95.
Each COLUMN is LABEL:CONTEXT (CONTEXT as the CSV spells it: oracle, healthy, "as is").
y is left out (–) where R* - frozen < 0.2, as docs/results/device/ does: the gap is then
within the evaluation's noise.
"""

import csv
import sys

FAULTS = ["rom@1", "damping@2", "actuator@1", "structural@0.9", "structural@2",
          "rom+damping+actuator+structural", "rom-xml", "damping-xml", "actuator-xml"]
MIN_GAP = 0.2


def main(argv):
    if "--rstar" not in argv:
        sys.exit(__doc__)
    i = argv.index("--rstar")
    evals, rstar_path, columns = argv[:i], argv[i + 1], argv[i + 2:]
    rows = {}
    for path in evals:
        with open(path) as f:
            for r in csv.DictReader(f):
                if r["context_noise"] not in ("0", ""):
                    continue
                rows[(r["label"], r["context"], r["env"])] = float(r["return_mean"])
    rstar = {}
    with open(rstar_path) as f:
        for r in csv.DictReader(f):
            rstar[r["fault"]] = float(r["return_mean"])
    cols = [c.rsplit(":", 1) for c in columns]
    head = ["fault", "frozen", "R*"]
    for label, ctx in cols:
        head += [f"{label} ({ctx})", "y"]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    ys = {i: [] for i in range(len(cols))}
    means = {i: [] for i in range(len(cols))}
    frozen_all, rstar_all = [], []
    for fault in FAULTS:
        frozen = rows[("frozen", "as is", fault)]
        r = rstar[fault]
        gap = r - frozen
        frozen_all.append(frozen)
        rstar_all.append(r)
        line = [f"`{fault}`", f"{frozen:.2f}", f"{r:.2f}"]
        for k, (label, ctx) in enumerate(cols):
            m = rows.get((label, ctx, fault))
            if m is None:
                line += ["", ""]
                continue
            means[k].append(m)
            if gap < MIN_GAP:
                line += [f"{m:.2f}", "–"]
            else:
                y = (m - frozen) / gap
                ys[k].append(y)
                line += [f"{m:.2f}", f"{y:.2f}"]
        print("| " + " | ".join(line) + " |")
    mean = lambda v: sum(v) / len(v) if v else float("nan")
    line = ["mean of the 9 faults (y: where R* − frozen ≥ 0.2)",
            f"{mean(frozen_all):.2f}", f"{mean(rstar_all):.2f}"]
    for k in range(len(cols)):
        line += [f"{mean(means[k]):.2f}", f"{mean(ys[k]):.2f}"]
    print("| " + " | ".join(line) + " |")
    # The healthy arm, for reference (no y: no fault).
    line = ["`normal` (no fault)", f"{rows[('frozen', 'as is', 'normal')]:.2f}", ""]
    for label, ctx in cols:
        m = rows.get((label, ctx, "normal"))
        line += ["" if m is None else f"{m:.2f}", ""]
    print("| " + " | ".join(line) + " |")


if __name__ == "__main__":
    main(sys.argv[1:])
