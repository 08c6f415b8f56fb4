#!/usr/bin/env bash
# Behaviour fingerprint: proves that a change (e.g. the issue-16 refactor) does not change what
# faultflow computes. Runs a fixed list of small seeded runs, hashes every deterministic output
# file and compares the hashes with a manifest recorded before the change.
#
#   tools/behaviour-check.sh record FILE [SCRATCH] [--qemu]   # on the old commit
#   tools/behaviour-check.sh check  FILE [SCRATCH] [--qemu]   # on the new commit
#
# record writes the manifest to FILE; check recomputes it and diffs against FILE, exiting 1 and
# listing the files that differ (or are missing / new). Either way the manifest is also left in
# SCRATCH/manifest.txt (SCRATCH defaults to runs/behaviour/; it is wiped first, so it must be
# empty, missing, or a folder this script made). The manifest has one line per compared file,
# `sha256  relative/path`, hashed after the normalisation below. Run logs are in SCRATCH/logs/.
# To see what differs in a file, run both commits into two scratch folders and diff them.
#
# What runs (about a minute on 2 free cores, 2-3 with the cores shared; each step prints
# its time):
#   1. cargo build --release -p faultflow-host -p faultflow-firmware-desktop (once)
#   2. faultflow sim-check --json; faultflow env (one fault spec's resolved parameters)
#      faultflow train --algo cfn --preset device      (CFlowNet reference form, H 32, short)
#      faultflow train --algo cfn --preset device-log  (log-flow form, H 56, EMA, short)
#      faultflow train --algo td3 | sac | ppo          (short; TD3 at 64-64)
#      faultflow adapt --from <cfn reference run> --transfer none | params | params+buffer
#      faultflow adapt --from <td3 run> --transfer params+buffer, --from <ppo run> params
#      faultflow export of the cfn log-flow run and of the sac run (into SCRATCH/export/)
#      faultflow eval --json of the exported cfn blob and of the exported sac model
#      faultflow sweep of a tiny experiment file (SCRATCH/sweep.toml: cfn + td3, one seed,
#        one fault, both stages; cfn with two transfers), then faultflow report on it
#      faultflow demo --seeds 1 --episodes 20 --healthy-episodes 5 --faults structural@2
#      faultflow-firmware-desktop --pretrain --pretrain-episodes 30 (and --save-blob)
#      faultflow-firmware-desktop with the shipped blob
#   3. with --qemu: the last (JSON) line of tools/qemu-firmware.sh (thumbv7em build, QEMU),
#      split into SCRATCH/stdout/qemu-behaviour.json (returns, counters, status: what the
#      firmware did) and qemu-code.json (flash/RAM sizes, stack seen, instruction counts:
#      deterministic for one build, but they move with any change to the firmware's compiled
#      code); both together are the whole line. Needs the thumbv7em-none-eabihf target and
#      qemu-system-arm (the script installs them when missing, as .ci/run does) and takes
#      2-3 minutes more. A manifest recorded with --qemu must be checked with --qemu.
#
# Compared: every file the runs write (evals.csv, config.json, train_stats.json, done.json,
# the models and blobs, sweep.json, the firmware's returns.csv and summary.json, the demo's
# CSV/JSON, the PNG figures, ...) and the stdout of the commands whose stdout is their result
# (sim-check, env, eval --json, demo, the firmware runs, QEMU: SCRATCH/stdout/), except
#   - checkpoint.bin and checkpoint.prev.bin: they store the eval rows with their wall_s and the wall-clock offset of
#     the run (host/src/run/dir.rs, Checkpoint), so it differs on every run; the trainer state in
#     it is covered by the exports from it and by the adapt runs that start from it;
#   - run.lock, sweep.lock: empty lock files;
#   - logs/ (the sweep's per-cell logs) and SCRATCH/logs/ (stderr): progress and timings;
#   - report/report.md, time.csv, memory.csv, convergence.png: wall time and memory tables
#     (the bar chart prints the wall time above each bar).
# Normalised (the only fields dropped; all wall clock or process memory):
#   - evals.csv: the wall_s column (training wall-clock seconds at each evaluation);
#   - done.json: wall_s and peak_rss_mb (the run's wall time, the process's VmHWM);
#   - report/runs.csv: converged_wall_s, wall_s, peak_rss_mb; report/convergence.csv: the
#     "FAULT wall" columns (wall time to converge);
#   - demo stdout: the "(N s)" elapsed time on its last line.
# Runs use relative paths inside SCRATCH, so no absolute path lands in config.json or
# sweep.json and two scratch folders give the same bytes.
#
# The runs pin RAYON_NUM_THREADS=2 and MATMUL_NUM_THREADS=2 so the manifest does not depend on
# the machine's core count. Host binaries are built with -C target-cpu=native
# (.cargo/config.toml), so compare manifests made on the same machine (CPU).
set -euo pipefail

usage() {
  sed -n '2,13p' "$0" | sed 's/^# \{0,1\}//' >&2
  exit 2
}

[ $# -ge 2 ] || usage
mode=$1
manifest_arg=$2
shift 2
case "$mode" in record | check) ;; *) usage ;; esac
qemu=0
scratch=""
for a in "$@"; do
  case "$a" in
    --qemu) qemu=1 ;;
    -h | --help) usage ;;
    -*) echo "unknown flag $a" >&2; usage ;;
    *) [ -z "$scratch" ] || usage; scratch=$a ;;
  esac
done

root=$(cd "$(dirname "$0")/.." && pwd)
abspath() { case "$1" in /*) printf '%s\n' "$1" ;; *) printf '%s/%s\n' "$PWD" "$1" ;; esac; }
manifest_file=$(abspath "$manifest_arg")
scratch=$(abspath "${scratch:-$root/runs/behaviour}")
if [ "$mode" = check ]; then
  if [ ! -f "$manifest_file" ]; then
    echo "no manifest $manifest_file" >&2
    exit 2
  fi
  # The QEMU line is in the manifest exactly when it was recorded with --qemu.
  if grep -q '  stdout/qemu-behaviour.json$' "$manifest_file"; then recorded_qemu=1; else recorded_qemu=0; fi
  if [ "$recorded_qemu" != "$qemu" ]; then
    how=with
    [ "$recorded_qemu" = 1 ] || how=without
    echo "$manifest_file was recorded $how --qemu; check it the same way" >&2
    exit 2
  fi
fi

# The scratch folder is wiped: only when it is empty, missing or ours.
if [ -e "$scratch" ]; then
  if [ -f "$scratch/.behaviour-check" ]; then
    rm -rf "$scratch"
  elif [ -d "$scratch" ] && [ -z "$(ls -A "$scratch")" ]; then
    rmdir "$scratch"
  else
    echo "$scratch exists and was not made by this script; give an empty or new folder" >&2
    exit 2
  fi
fi
mkdir -p "$scratch/logs" "$scratch/stdout" "$scratch/export"
touch "$scratch/.behaviour-check"

export RAYON_NUM_THREADS=2 MATMUL_NUM_THREADS=2
t_start=$SECONDS

echo "== build (release)" >&2
(cd "$root" && cargo build --release -q -p faultflow-host -p faultflow-firmware-desktop)
target=${CARGO_TARGET_DIR:-target}
case "$target" in /*) ;; *) target=$root/$target ;; esac
ff=$target/release/faultflow
fw=$target/release/faultflow-firmware-desktop
t_runs=$SECONDS

# Relative paths from here on (see the header).
cd "$scratch"

# step [-o] NAME CMD...: runs CMD with stderr in logs/NAME.log and stdout in logs/NAME.out, or
# with -o in stdout/NAME.txt, which is compared: -o marks the commands whose stdout is their
# result (JSON, the demo's table). The other commands print human summaries with wall times
# (and issue 16 merges the CFlowNet and RL summaries), so their stdout is only kept as a log.
step() {
  local dest=logs/$1.out t0=$SECONDS
  if [ "$1" = -o ]; then
    shift
    dest=stdout/$1.txt
  fi
  local name=$1
  shift
  if ! "$@" >"$dest" 2>"logs/$name.log"; then
    echo "FAIL: $name: $*" >&2
    tail -n 20 "logs/$name.log" >&2
    exit 1
  fi
  printf '  %-24s %3ds\n' "$name" $((SECONDS - t0)) >&2
}

echo "== runs (in $scratch)" >&2
# The simulator against the bundled MuJoCo references, and one env's resolved parameters.
step -o sim-check "$ff" sim-check --json
step -o env "$ff" env rom@1.2+structural~20000 --after 5000
# CFlowNet, reference form (device preset, H 32): 5,000 steps = 100 episodes, 80 past the 20
# warm-up episodes; retrieval pre-training cut from 20,000 to 2,000 random steps.
step cfn-ref "$ff" train --algo cfn --preset device --seed 1 --steps 5000 --pretrain-steps 2000 \
  --eval-every 1000 --eval-episodes 4 --checkpoint-episodes 20 --out cfn-ref --quiet
# CFlowNet, log-flow form (device-log preset: H 56, one update per step, EMA 0.999).
step cfn-log "$ff" train --algo cfn --preset device-log --seed 2 --steps 3000 \
  --pretrain-steps 1000 --warmup-episodes 10 --eval-every 1000 --eval-episodes 4 --out cfn-log --quiet
# The baselines: past their random warm-up, a thousand or so updates each (SAC at its own
# 256-256 networks, TD3 at 64-64, PPO four rollouts).
step td3 "$ff" train --algo td3 --seed 3 --steps 2500 --start-steps 1000 --hidden 64,64 \
  --eval-every 500 --eval-episodes 3 --out td3 --quiet
step sac "$ff" train --algo sac --seed 4 --steps 2000 --start-steps 1000 \
  --eval-every 500 --eval-episodes 3 --out sac --quiet
step ppo "$ff" train --algo ppo --seed 5 --steps 4096 --n-steps 1024 \
  --eval-every 1024 --eval-episodes 3 --out ppo --quiet
# Stage 3: each transfer of the CFlowNet (none: fresh networks, 10 warm-up episodes and its own
# retrieval pre-training), and the RL adapts (TD3 with its buffer, PPO with its parameters).
for t in none params params+buffer; do
  step "adapt-cfn-${t/+/_}" "$ff" adapt --from cfn-ref --env rom --transfer "$t" --seed 6 \
    --steps 2000 --pretrain-steps 500 --warmup-episodes 10 --out "adapt-cfn-${t/+/_}" --quiet
done
step adapt-td3 "$ff" adapt --from td3 --env damping@0.5 --transfer params+buffer --seed 7 \
  --steps 1000 --out adapt-td3 --quiet
step adapt-ppo "$ff" adapt --from ppo --env actuator --transfer params --seed 8 \
  --steps 2048 --out adapt-ppo --quiet
# Export (from the latest checkpoint) and evaluate the exported models.
step export-cfn "$ff" export --run cfn-log --out export/cfn-log.ffpb
step export-sac "$ff" export --run sac --out export/sac.json
step -o eval-cfn "$ff" eval --model export/cfn-log.ffpb --env actuator --episodes 5 --seed 11 --json
step -o eval-sac "$ff" eval --model export/sac.json --env structural --episodes 5 --seed 12 --json
# A tiny sweep: Stage 1 of cfn and td3, then Stage 3 on one fault (cfn: two transfers).
cat >sweep.toml <<'EOF'
# Written by tools/behaviour-check.sh: the smallest sweep that has both stages.
name = "behaviour"
algos = ["cfn", "td3"]
seeds = [0]
faults = ["actuator"]
transfers = ["params+buffer"]
[stage1]
steps = 1500
[stage3]
steps = 500
[eval]
every = 500
episodes = 3
[metrics]
asymptote_evals = 2
window = 2
variance_threshold = 1.0
[algo.cfn]
transfers = ["params", "params+buffer"]
train_args = ["--pretrain-steps", "1000", "--warmup-episodes", "10"]
[algo.td3]
train_args = ["--start-steps", "500", "--hidden", "32,32"]
EOF
step sweep "$ff" sweep sweep.toml --out sweep --jobs 1 --quiet
step report "$ff" report sweep --out report
# The demo on the shipped blob, one fault, one seed, few episodes.
step -o demo "$ff" demo --out demo --seeds 1 --episodes 20 --healthy-episodes 5 \
  --faults structural@2 --quiet
# The firmware on the desktop board: a blob pre-trained by the firmware's own loop, then the
# shipped blob.
step -o fw-pretrain "$fw" --pretrain --pretrain-episodes 30 --episodes 60 --fault-at-episode 20 \
  --fault damping@2 --seed 3 --save-blob fw-pretrain/blob.ffpb --out fw-pretrain
step -o fw-shipped "$fw" --episodes 60 --fault-at-episode 20 --fault rom --seed 4 --out fw-shipped
if [ "$qemu" = 1 ]; then
  t0=$SECONDS
  if ! (cd "$root" && tools/qemu-firmware.sh) >stdout/qemu-all.txt 2>logs/qemu.log; then
    echo "FAIL: tools/qemu-firmware.sh" >&2
    tail -n 20 logs/qemu.log >&2
    exit 1
  fi
  # The JSON line in two parts, so a check says which one moved: what the firmware did
  # (returns, counters, status) and what the build is (sizes, stack high-water mark, the
  # instruction counts of selection and fine-tuning). Both are deterministic for one build;
  # the second moves with any change to the firmware's compiled code.
  tail -n 1 stdout/qemu-all.txt | python3 -c '
import json, sys
d = json.loads(sys.stdin.read())
CODE = {"text", "data", "bss", "flash", "ram_total", "stack_seen_bytes", "select_instructions",
        "slice_instructions", "max_slice_instructions", "step_instructions", "run_instructions"}
code = lambda k: k in CODE
for name, part in (("behaviour", False), ("code", True)):
    with open(f"stdout/qemu-{name}.json", "w") as f:
        json.dump({k: v for k, v in d.items() if code(k) == part}, f, indent=1)
        f.write("\n")
'
  rm stdout/qemu-all.txt
  printf '  %-24s %3ds\n' qemu $((SECONDS - t0)) >&2
fi
t_done=$SECONDS

# The manifest: sha256 of each compared file after normalisation, sorted by path.
python3 - "$scratch" >"$scratch/manifest.txt" <<'EOF'
import csv, hashlib, io, json, os, re, sys

root = sys.argv[1]
SKIP_NAMES = {"checkpoint.bin", "checkpoint.prev.bin", "run.lock", "sweep.lock", ".behaviour-check", "manifest.txt"}
SKIP_DIRS = {"logs"}  # SCRATCH/logs and the sweep's OUT/logs: progress bars and timings
# The report's wall-clock and memory outputs (see the header); its other tables and figures
# are compared.
SKIP_PATHS = {"report/report.md", "report/time.csv", "report/memory.csv", "report/convergence.png"}


def drop_columns(b, drop):
    # Drop the CSV columns whose header is in `drop`; the rest are kept as written.
    rows = list(csv.reader(io.StringIO(b.decode())))
    keep = [i for i, h in enumerate(rows[0]) if not drop(h)]
    assert len(keep) < len(rows[0]), "no column to drop: has the format changed?"
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    for r in rows:
        w.writerow([r[i] for i in keep])
    return out.getvalue().encode()


def done_json(b):
    # wall_s: the run's wall time; peak_rss_mb: the process's VmHWM.
    d = json.loads(b)
    for k in ("wall_s", "peak_rss_mb"):
        d.pop(k, None)
    return json.dumps(d, sort_keys=True).encode()


def normalise(rel, b):
    name = os.path.basename(rel)
    if name == "evals.csv":
        # wall_s: training wall-clock seconds at each evaluation.
        return drop_columns(b, lambda h: h == "wall_s")
    if name == "done.json":
        return done_json(b)
    if rel == "report/runs.csv":
        # Wall seconds to converge, the run's wall seconds, its peak memory.
        return drop_columns(b, lambda h: h in ("converged_wall_s", "wall_s", "peak_rss_mb"))
    if rel == "report/convergence.csv":
        # The "FAULT wall" columns: wall time to converge.
        return drop_columns(b, lambda h: h.endswith(" wall"))
    if rel == "stdout/demo.txt":
        # The last line ends with the elapsed time, "(12 s)".
        return re.sub(rb"\(\d+ s\)", b"(N s)", b)
    return b


for dirpath, dirnames, filenames in os.walk(root):
    dirnames[:] = sorted(d for d in dirnames if d not in SKIP_DIRS)
    for f in sorted(filenames):
        p = os.path.join(dirpath, f)
        rel = os.path.relpath(p, root)
        if f in SKIP_NAMES or rel in SKIP_PATHS:
            continue
        with open(p, "rb") as fh:
            b = normalise(rel, fh.read())
        print(f"{hashlib.sha256(b).hexdigest()}  {rel}")
EOF
n=$(wc -l <"$scratch/manifest.txt")
echo "== $n files; build $((t_runs - t_start))s, runs $((t_done - t_runs))s" >&2

if [ "$mode" = record ]; then
  if [ "$manifest_file" != "$scratch/manifest.txt" ]; then
    mkdir -p "$(dirname "$manifest_file")"
    cp "$scratch/manifest.txt" "$manifest_file"
  fi
  echo "recorded $manifest_file" >&2
  exit 0
fi

# check: the files whose hash differs, that are missing, or that are new.
if python3 - "$manifest_file" "$scratch/manifest.txt" <<'EOF'; then
import sys

def load(p):
    m = {}
    for line in open(p):
        if line.strip():
            h, rel = line.rstrip("\n").split("  ", 1)
            m[rel] = h
    return m

want, got = load(sys.argv[1]), load(sys.argv[2])
bad = 0
for rel in sorted(set(want) | set(got)):
    if rel not in got:
        print(f"missing  {rel}")
    elif rel not in want:
        print(f"new      {rel}")
    elif want[rel] != got[rel]:
        print(f"differs  {rel}")
    else:
        continue
    bad += 1
print(f"{len(want)} files recorded, {len(got)} now, {bad} differ", file=sys.stderr)
sys.exit(1 if bad else 0)
EOF
  echo "behaviour unchanged" >&2
else
  echo "BEHAVIOUR CHANGED (see above; scratch: $scratch)" >&2
  exit 1
fi
