#!/usr/bin/env bash
# Time to −6.0 for one of ours against one SB3 peer, with the machine's drift bracketed:
# ours, SB3, ours, SB3, ours, back to back. This machine's speed has drifted by 2x within
# twenty minutes (outside the VM, invisible to the load figures), and `bench ttq` runs the
# peers after all of ours, so its ratios can be off by that much; here each SB3 run has one
# of ours on either side, and the ratio is taken against the mean of its neighbours. The
# first line of times.txt names the CPU and the boot time: a ratio holds on one machine.
#
# usage: tools/peers/ttq-bracket.sh PYTHON-WITH-SB3 [FAULTFLOW] [OUT-DIR] [OURS] [PEER]
# PYTHON: one with tools/peers/requirements.txt installed (pip install -r it, in a venv).
#   OURS: a `bench ttq --algos` name (default cfn, at its preset); PEER: sac or td3 (default sac)
set -euo pipefail
py=${1:?usage: ttq-bracket.sh PYTHON-WITH-SB3 [FAULTFLOW] [OUT-DIR] [OURS] [PEER]}
ff=${2:-faultflow}
out=${3:-$(mktemp -d)}
ours=${4:-cfn}
peer=${5:-sac}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"
. "$here/machine.sh"
machine_line > "$out/times.txt"
# The machine's speed between runs (the one-env plant, M env steps/s; `bench ttq` records the
# same probe around each of its runs).
probe() {
    "$ff" bench sim --steps 300000 --repeats 3 --no-gymnasium --json > "$out/probe-$1.json"
}
mine() {
    echo "ours-$1 $(date -u +%FT%TZ)" >> "$out/times.txt"
    "$ff" bench ttq --algos "$ours" --targets=-6 --peers none --quiet --json > "$out/ours-$1.json"
}
sb3() {
    echo "sb3-$1 $(date -u +%FT%TZ)" >> "$out/times.txt"
    "$py" "$here/sb3_ttq.py" --algo "$peer" --targets=-6 --json --quiet > "$out/sb3-$1.json"
}
probe 1; mine 1; probe 2; sb3 1; probe 3; mine 2; probe 4; sb3 2; probe 5; mine 3; probe 6
echo "end $(date -u +%FT%TZ)" >> "$out/times.txt"
"$py" - "$out" "$ours" "$peer" <<'PY'
import json, sys
out, ours, peer = sys.argv[1:]
def wall(f, key):
    d = json.load(open(f"{out}/{f}.json"))
    r = (d["ours"][0] if key == "ours" else d)["reached"][0]
    return r["train_wall_s"], r["env_steps"]
o = [wall(f"ours-{i}", "ours") for i in (1, 2, 3)]
s = [wall(f"sb3-{i}", "sb3") for i in (1, 2)]
rows = []
for i, (sw, ss) in enumerate(s):
    left, right = o[i][0], o[i + 1][0]
    ratio = None if None in (sw, left, right) else sw / ((left + right) / 2)
    rows.append({"sb3_wall_s": sw, "sb3_env_steps": ss, "ours_wall_s_either_side": [left, right],
                 "ratio": ratio})
    print(f"{ours} vs sb3 {peer} to -6.0: ours {left} / {right} s either side, SB3 {sw} s "
          f"({ss} env steps) -> {ratio and round(ratio, 2)}x")
probes = [json.load(open(f"{out}/probe-{i}.json"))["env_steps_per_s_best"] / 1e6
          for i in range(1, 7)]
print("machine speed between runs (M env steps/s): " + ", ".join(f"{p:.2f}" for p in probes))
summary = {"ours": ours, "peer": f"sb3 {peer}", "target": -6.0,
           "ours_wall_s": [x[0] for x in o], "ours_env_steps": [x[1] for x in o],
           "brackets": rows, "speed_probe_between_runs": probes}
json.dump(summary, open(f"{out}/summary.json", "w"), indent=1)
PY
echo "outputs in $out"
