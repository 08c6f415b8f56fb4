#!/usr/bin/env bash
# The fault table of issue 14: for each of the study's faults as its text has them and as its
# code (the authors' XML files) has them, the shipped device blob's unadapted return on 100
# evaluation episodes (`faultflow eval`, seed 1000, the blob's own read-out) and the fraction
# of gymnasium's targets the faulted arm can reach (`faultflow env`); for the restrictive
# faults also with `targets=reachable`. Writes OUT/faults.csv and prints a markdown table.
# Usage: tools/fault-table.sh [OUT_DIR]   (default docs/results/faults)
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-docs/results/faults}
mkdir -p "$out"
cargo build --release -q -p faultflow-host
ff=${CARGO_TARGET_DIR:-target}/release/faultflow
blob=firmware-sim/blobs/reacher-h56-log.ffpb
faults=(normal rom damping actuator structural
        rom-xml damping-xml actuator-xml structural-xml structural-l-xml
        rom+targets=reachable rom-xml+targets=reachable)
csv="$out/faults.csv"
echo "env,source,reachable_fraction,return_mean,return_ci95,final_distance_mean" > "$csv"
for f in "${faults[@]}"; do
  case "$f" in
    *-xml*) src=code ;;
    normal) src=healthy ;;
    *) src=text ;;
  esac
  frac=$("$ff" env "$f" | python3 -c 'import json,sys; print(json.load(sys.stdin)["reachable_fraction"])')
  "$ff" eval --model "$blob" --env "$f" --episodes 100 --seed 1000 --json | python3 -c '
import json, sys
d = json.load(sys.stdin)
f, src, frac = sys.argv[1:4]
r, dist = d["ret"], d["distance"]
print("%s,%s,%.4f,%.3f,%.3f,%.4f" % (f, src, float(frac), r["mean"], r["ci95"], dist["mean"]))
' "$f" "$src" "$frac" >> "$csv"
done
python3 - "$csv" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
print("| env | from | reachable targets | unadapted return (100 eps, ±95 %) | final distance (m) |")
print("|---|---|---|---|---|")
for r in rows:
    print(f"| `{r['env']}` | {r['source']} | {100*float(r['reachable_fraction']):.1f} % | "
          f"{float(r['return_mean']):.2f} ± {float(r['return_ci95']):.2f} | {float(r['final_distance_mean']):.3f} |")
PY
