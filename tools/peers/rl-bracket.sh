#!/usr/bin/env bash
# Our TD3 400-300 and SAC 256-256 training speed against Stable-Baselines3's, measured within
# two minutes: SB3 before, `faultflow bench rl`, SB3 after. This machine's speed drifts by up
# to 2x over tens of minutes (outside the VM, invisible to the load figures), so a ratio
# against peers.md's fixed figures, or across a half-hour run, can be off by that much.
#
# usage: tools/peers/rl-bracket.sh PYTHON-WITH-SB3 [FAULTFLOW] [OUT-DIR]
# PYTHON: one with tools/peers/requirements.txt installed (pip install -r it, in a venv).
# SB3 runs 3,000 env steps per algorithm (its learning_starts steps, without updates, are
# counted as free: that flatters SB3); ours `bench rl --repeats 3`.
set -euo pipefail
py=${1:?usage: rl-bracket.sh PYTHON-WITH-SB3 [FAULTFLOW] [OUT-DIR]}
ff=${2:-faultflow}
out=${3:-$(mktemp -d)}
here=$(cd "$(dirname "$0")" && pwd)
mkdir -p "$out"
sb3() {
    for a in sac td3; do
        "$py" "$here/sb3_ttq.py" --algo "$a" --max-steps 3000 --eval-every 1000000 --json --quiet \
            > "$out/sb3-$a-$1.json"
    done
}
. "$here/machine.sh"
machine_line > "$out/times.txt"
date -u +%FT%TZ >> "$out/times.txt"
sb3 before
date -u +%FT%TZ >> "$out/times.txt"
"$ff" bench rl --repeats 3 --json > "$out/bench-rl.json"
date -u +%FT%TZ >> "$out/times.txt"
sb3 after
date -u +%FT%TZ >> "$out/times.txt"
"$py" - "$out" <<'PY'
import json, sys
out = sys.argv[1]
ours = json.load(open(f"{out}/bench-rl.json"))
pairs = {"td3": ("td3_400_300", 1000), "sac": ("sac", 100)}
summary = {}
for algo, (key, starts) in pairs.items():
    rates = []
    for when in ("before", "after"):
        e = json.load(open(f"{out}/sb3-{algo}-{when}.json"))["evals"][-1]
        rates.append((e["env_steps"] - starts) / e["train_wall_s"])
    sb3 = sum(rates) / len(rates)
    mine = ours[key]["train_env_steps_per_s"]
    summary[algo] = {"ours_env_steps_per_s": mine, "sb3_update_steps_per_s": rates,
                     "ratio": mine / sb3, "ours_config": ours[key]["config"]}
    print(f"{ours[key]['config']}: ours {mine:.1f} env steps/s, SB3 "
          f"{rates[0]:.1f} before / {rates[1]:.1f} after -> {mine / sb3:.2f}x")
json.dump(summary, open(f"{out}/summary.json", "w"), indent=1)
PY
echo "outputs in $out"
