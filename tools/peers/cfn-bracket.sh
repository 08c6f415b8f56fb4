#!/usr/bin/env bash
# Our CFlowNet update and selection against the same work in PyTorch (tools/peers/torch_cfn.py),
# measured within minutes: PyTorch before, `faultflow bench cfn`, PyTorch after. This machine's
# speed drifts by 2x and more over tens of minutes (outside the VM, invisible to the load
# figures), so `bench cfn`'s ratios against peers.md's fixed reference times move with it;
# these do not.
#
# usage: tools/peers/cfn-bracket.sh PYTHON-WITH-TORCH [FAULTFLOW] [OUT-DIR]
# PYTHON: one with tools/peers/requirements.txt installed (pip install -r it, in a venv).
set -euo pipefail
py=${1:?usage: cfn-bracket.sh PYTHON-WITH-TORCH [FAULTFLOW] [OUT-DIR]}
ff=${2:-faultflow}
out=${3:-$(mktemp -d)}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"
. "$here/machine.sh"
machine_line > "$out/times.txt"
torch() {
    echo "torch-$1 $(date -u +%FT%TZ)" >> "$out/times.txt"
    "$py" "$here/torch_cfn.py" --repeats 5 --json > "$out/torch-$1.json"
}
torch before
echo "ours $(date -u +%FT%TZ)" >> "$out/times.txt"
"$ff" bench cfn --repeats 5 --json > "$out/bench-cfn.json"
torch after
echo "end $(date -u +%FT%TZ)" >> "$out/times.txt"
"$py" - "$out" <<'PY'
import json, sys
out = sys.argv[1]
ours = json.load(open(f"{out}/bench-cfn.json"))
t = [json.load(open(f"{out}/torch-{w}.json")) for w in ("before", "after")]
work = {  # torch key: (our median, s; our GFLOP/s or None)
    "update_paper": (ours["update_ms_paper"] and ours["update_ms_paper"] / 1e3,
                     ours["update_gflop_per_s_paper"]),
    "update_reduced": (ours["update_ms_reduced"] / 1e3, None),
    "select_paper": (ours["select_ms_paper"] / 1e3, ours["select_gflop_per_s_paper"]),
    "select_reduced_argmax": (ours["select_us_reduced_argmax"] / 1e6, None),
    "select_reduced_sampled": (ours["select_us_reduced_sampled"] / 1e6, None),
}
summary = {"torch": t[0]["torch"]}
for k, (mine, gflops) in work.items():
    if mine is None or k not in t[0]:
        continue
    ref = [x[k]["median_s"] for x in t]
    ratio = (sum(ref) / 2) / mine
    summary[k] = {"ours_s": mine, "torch_s_before_after": ref, "ratio": ratio,
                  "ours_gflop_per_s": gflops}
    print(f"{k}: ours {mine * 1e3:.3f} ms, PyTorch {ref[0] * 1e3:.3f} / {ref[1] * 1e3:.3f} ms "
          f"before / after -> {ratio:.2f}x")
json.dump(summary, open(f"{out}/summary.json", "w"), indent=1)
PY
echo "outputs in $out"
