#!/usr/bin/env bash
# What bounds the batched plant: the plant alone (`core/examples/batch_plant_speed.rs`) as
# shipped, and with its sin/cos replaced by a ~20-operation stand-in (cheap-sincos.patch:
# wrong by up to ~1e-3, an experiment, never shipped), each with the default joint limits
# and with none; the two builds alternate twice so the machine's drift shows.
# usage (from the repo root): docs/results/speed/round6/plant-bound/run.sh [OUT-FILE]
set -euo pipefail
here=$(cd "$(dirname "$0")" && pwd)
root=$(git -C "$here" rev-parse --show-toplevel)
out=${1:-$here/results.txt}
work=$(mktemp -d)
trap 'git -C "$root" worktree remove --force "$work/tree" >/dev/null 2>&1 || true; rm -rf "$work"' EXIT
git -C "$root" worktree add -q --detach "$work/tree" HEAD
build() {
    (cd "$work/tree" && CARGO_TARGET_DIR="$work/target" cargo build -q --release \
        -p faultflow-core --example batch_plant_speed)
    cp "$work/target/release/examples/batch_plant_speed" "$work/$1"
}
build shipped
git -C "$work/tree" apply "$here/cheap-sincos.patch"
build cheap
. "$root/tools/peers/machine.sh"
{
    machine_line
    echo "commit $(git -C "$root" rev-parse --short HEAD), $(date -u +%FT%TZ)"
    for round in 1 2; do
        for b in shipped cheap; do
            for limits in "" --no-limits; do
                echo "== $b sin/cos, ${limits:-joint limits on} (round $round)"
                "$work/$b" $limits
            done
        done
    done
    date -u +%FT%TZ
} | tee "$out"
