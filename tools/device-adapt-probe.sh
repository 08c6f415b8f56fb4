#!/usr/bin/env bash
# On-device adaptation at faults that hurt, on the desktop board with the firmware's defaults
# and the shipped blob: per fault and seed, 20 healthy episodes, the fault, 200 episodes of
# adaptation, and the frozen baseline on the same episodes. Prints one CSV row per run: the
# mean dense return of episodes 150–200 after the fault, adapted and frozen.
# Usage: tools/device-adapt-probe.sh [OUT_DIR] [extra runner flags, e.g. --replay clear]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/adapt-probe}
shift || true
cargo build --release -q -p faultflow-firmware-desktop
mkdir -p "$out"
bin="$out/faultflow-firmware-desktop"
cp target/release/faultflow-firmware-desktop "$bin"
faults=(rom@1.4 damping@4 actuator@1.6 structural@2 rom+damping+actuator+structural)
echo "fault,seed,pre_fault_mean20,frozen_first10,frozen_ep150_200,adapted_ep150_200,adapted_minus_frozen,updates,rollbacks"
for f in "${faults[@]}"; do
  for s in 0 1 2; do
    dir="$out/${f//[@+]/_}-seed$s"
    "$bin" --fault "$f" --fault-at-episode 20 --episodes 220 --seed "$s" --out "$dir" "$@" >/dev/null
    python3 - "$dir/returns.csv" "$f" "$s" <<'PY'
import csv, sys
rows = list(csv.DictReader(open(sys.argv[1])))
def mean(lo, hi, key):
    w = rows[lo:hi]
    return sum(float(r[key]) for r in w) / len(w)
pre = mean(0, 20, "return_adapted")
first = mean(20, 30, "return_unadapted")
frozen = mean(170, 220, "return_unadapted")
adapted = mean(170, 220, "return_adapted")
last = rows[-1]
print(f"{sys.argv[2]},{sys.argv[3]},{pre:.2f},{first:.2f},{frozen:.2f},{adapted:.2f},{adapted - frozen:+.2f},{last['updates']},{last['rollbacks']}")
PY
  done
done
