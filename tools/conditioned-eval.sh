#!/usr/bin/env bash
# The table of docs/results/conditioned/: models on the study's evaluation envs, each with
# `faultflow eval` on 100 episodes of the evaluation seed 1000 (the default read-out: argmax
# over the blob's evaluation candidates).
#
#   tools/conditioned-eval.sh OUT.csv LABEL:MODEL[:CONTEXT[:NOISE]] ...
#
# CONTEXT is `oracle` or `healthy` for a conditioned model (omitted: the model as it is, for
# an unconditioned one or a conditioned one with its default, the oracle); NOISE is
# `--context-noise`. Writes OUT.csv with one row per model and env:
# label,model,context,context_noise,env,return_mean,return_ci95,distance_mean.
# FAULTFLOW names the binary (default: target/release/faultflow of this checkout).
set -euo pipefail
[ $# -ge 2 ] || { sed -n '2,12p' "$0" | sed 's/^# \{0,1\}//' >&2; exit 2; }
root=$(cd "$(dirname "$0")/.." && pwd)
ff=${FAULTFLOW:-$root/target/release/faultflow}
out=$1
shift
envs=(normal rom@1 damping@2 actuator@1 structural@0.9 structural@2
  rom+damping+actuator+structural rom-xml damping-xml actuator-xml)
echo "label,model,context,context_noise,env,return_mean,return_ci95,distance_mean" >"$out"
for spec in "$@"; do
  IFS=: read -r label model context noise <<<"$spec"
  args=()
  [ -z "${context:-}" ] || args+=(--context "$context")
  [ -z "${noise:-}" ] || args+=(--context-noise "$noise")
  for env in "${envs[@]}"; do
    "$ff" eval --model "$model" --env "$env" --episodes 100 --seed 1000 --json "${args[@]}" |
      python3 -c '
import json, sys
label, model, context, noise, env = sys.argv[1:6]
e = json.load(sys.stdin)
mean, ci, dist = e["ret"]["mean"], e["ret"]["ci95"], e["distance"]["mean"]
quoted = "\"" + env + "\""
row = [label, model, context or "as is", noise or "0", quoted,
       "%.4f" % mean, "%.4f" % ci, "%.5f" % dist]
print(",".join(row))
' "$label" "$model" "${context:-}" "${noise:-}" "$env" >>"$out"
  done
  echo "  $label done" >&2
done
