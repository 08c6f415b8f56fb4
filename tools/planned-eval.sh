#!/usr/bin/env bash
# The study's question asked with the same identified plant for every algorithm: each model
# (trained on the healthy arm) evaluated alone, with the device's identification and planning
# around it (`--plan identified`, the firmware's default planner), and planning on the arm's
# true model (`--plan oracle`), on 100 fixed episodes (seed 1000) of every env.
#
#   tools/planned-eval.sh OUT.csv MODEL...      (models: blobs, model.json or run folders)
#
# Needs `cargo build --release -p faultflow-host`.
set -euo pipefail
cd "$(dirname "$0")/.."
out=$1
shift
bin=target/release/faultflow
envs=(normal rom@1 damping@2 actuator@1 structural@0.9 structural@2
  rom+damping+actuator+structural rom-xml damping-xml actuator-xml
  "gear[0]=-200" gear=25 damping=20)
echo "model,plan,env,return_mean,return_ci95,distance_mean" >"$out"
for m in "$@"; do
  for e in "${envs[@]}"; do
    for p in none identified oracle; do
      flags=()
      [ "$p" = none ] || flags=(--plan "$p")
      j=$("$bin" eval --model "$m" --env "$e" --episodes 100 --seed 1000 --json "${flags[@]}")
      python3 - "$m" "$p" "$e" "$j" >>"$out" <<'PY'
import json, sys
m, p, e, j = sys.argv[1:]
d = json.loads(j)
print(f'{m},{p},"{e}",{d["ret"]["mean"]:.4f},{d["ret"]["ci95"]:.4f},{d["distance"]["mean"]:.5f}')
PY
    done
  done
  echo "done $m" >&2
done
