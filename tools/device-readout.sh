#!/usr/bin/env bash
# How the device's action read-out scores: `faultflow eval` of a blob on 100 fixed episodes
# (seed 1000) for argmax over M candidates, the flow-weighted mean, and the local refinement
# around the argmax (M + M2 evaluations). One CSV row per read-out.
# Usage: tools/device-readout.sh BLOB [OUT.csv]
set -euo pipefail
cd "$(dirname "$0")/.."
blob=${1:?usage: tools/device-readout.sh BLOB [OUT.csv]}
out=${2:-/dev/stdout}
cargo build --release -q -p faultflow-host
bin=target/release/faultflow
{
  echo "blob,readout,candidates,refine,refine_width,evaluations,episodes,seed,return_mean,return_ci95,distance_mean"
  # readout M M2 W
  while read -r r m m2 w; do
    "$bin" eval --model "$blob" --episodes 100 --seed 1000 --readout "$r" --candidates "$m" \
      --refine "$m2" --refine-width "$w" --json |
      python3 -c "import json,sys; e=json.load(sys.stdin); print('$(basename "$blob"),$r,$m,$m2,$w,$((m + m2)),100,1000,%.3f,%.3f,%.4f' % (e['ret']['mean'], e['ret']['ci95'], e['distance']['mean']))"
  done <<'LIST'
argmax 32 0 0.15
argmax 64 0 0.15
argmax 128 0 0.15
argmax 256 0 0.15
argmax 4096 0 0.15
mean 64 0 0.15
mean 256 0 0.15
mean 4096 0 0.15
argmax 32 32 0.15
argmax 64 32 0.15
argmax 64 64 0.15
argmax 96 32 0.15
mean 64 32 0.3
mean 64 32 0.5
LIST
} > "$out"
