#!/bin/bash
# The fourth round's CFlowNet search: the bench ttq preset (with --eval-candidates 4096) plus
# each setting's flags, which replace the preset's own; one thread per run, two runs at once.
# usage: FF=path/to/faultflow search.sh SETTINGS-FILE SEED... (rows: name|extra flags)
FF=${FF:-faultflow}
P="--log-flow --residual --time-feature --observed-parent --update-every 1 --step-beta 30 --terminal-reward exp:30 --hidden 32 --flow-lr 2e-3 --batch-episodes 8 --ema 0.99 --eval-candidates 4096"
file=$1; shift; seeds="$*"
while IFS='|' read -r name extra; do
  [ -z "$name" ] && continue
  base="$P"
  for f in $(echo "$extra" | grep -o -- '--[a-z-]*'); do
    base=$(echo "$base" | sed -E "s/$f [^ ]+//")
  done
  for s in $seeds; do
    d=$name-s$s
    [ -f $d/done.json ] && continue
    rm -rf $d
    RAYON_NUM_THREADS=1 "$FF" train --algo cfn $base $extra --seed $s --steps 90000 --eval-every 2000 --eval-episodes 100 --stop-at-return -6 --quiet --out $d > $d.log 2>&1 &
  done
  wait
done < "$file"
