#!/usr/bin/env bash
# The desktop-board table of issue 6: for each seed, pre-train a blob on the healthy arm with
# the firmware's own loop (--pretrain, in the device's log-flow form; the runner's default
# would be the shipped blob), then for each of the study's four faults run the firmware with
# on-device adaptation and without (same blob, seeds and episodes); print a markdown table of
# the last-10-episode mean returns next to the study's CFlowNet figures.
# Usage: tools/firmware-desktop-table.sh [OUT_DIR] [extra runner flags...]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/firmware-table}
shift || true
cargo build --release -q -p faultflow-firmware-desktop
mkdir -p "$out"
# A private copy, so rebuilding while the table runs does not change the binary under it.
bin="$out/faultflow-firmware-desktop"
cp target/release/faultflow-firmware-desktop "$bin"

seeds=(0 1 2)
faults=(rom damping actuator structural)
declare -A study=([rom]=-4.6 [damping]=-4.9 [actuator]=-6.8 [structural]=-3.9)
for s in "${seeds[@]}"; do
  # A blob already in OUT_DIR is reused (e.g. copied from a table with the same pre-training).
  [ -f "$out/blob-seed$s.ffpb" ] || "$bin" --seed "$s" --fault rom --episodes 21 --fault-at-episode 20 \
    --no-baseline --pretrain --save-blob "$out/blob-seed$s.ffpb" --out "$out/pretrain-seed$s" "$@" >/dev/null
  for f in "${faults[@]}"; do
    "$bin" --blob "$out/blob-seed$s.ffpb" --seed "$s" --fault "$f" --out "$out/$f-seed$s" "$@" >/dev/null
  done
done
field() { grep -o "\"$2\": [-0-9.e]*" "$1" | grep -o '[-0-9.e]*$'; }
echo "| fault | seed | pre-fault (last 10 healthy) | unadapted, last 10 | adapted, last 10 | adapted − unadapted | updates | rollbacks | study CFlowNet |"
echo "|---|---|---|---|---|---|---|---|---|"
for f in "${faults[@]}"; do
  for s in "${seeds[@]}"; do
    j="$out/$f-seed$s/summary.json"
    pre=$(field "$j" return_before_fault); u=$(field "$j" unadapted_last10); a=$(field "$j" adapted_last10)
    d=$(awk -v a="$a" -v u="$u" 'BEGIN { printf "%+.2f", a - u }')
    printf '| %s | %s | %.2f | %.2f | %.2f | %s | %s | %s | %s |\n' "$f" "$s" "$pre" "$u" "$a" "$d" \
      "$(field "$j" updates)" "$(field "$j" rollbacks)" "${study[$f]}"
  done
  us=$(for s in "${seeds[@]}"; do field "$out/$f-seed$s/summary.json" unadapted_last10; done | awk '{ s += $1 } END { printf "%.2f", s / NR }')
  as=$(for s in "${seeds[@]}"; do field "$out/$f-seed$s/summary.json" adapted_last10; done | awk '{ s += $1 } END { printf "%.2f", s / NR }')
  echo "| **$f** | mean of 3 | | **$us** | **$as** | $(awk -v a="$as" -v u="$us" 'BEGIN { printf "%+.2f", a - u }') | | | ${study[$f]} |"
done
