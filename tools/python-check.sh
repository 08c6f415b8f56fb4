#!/usr/bin/env bash
# The Python package end to end, from a clean clone: builds the wheel (maturin), installs it
# into a throw-away venv that sees the system's numpy/gymnasium/mujoco, and runs
#   python/tests/check_faultflow.py   check_env on every preset, vector env, errors, policies
#   tools/gym_crosscheck.py           step for step vs gymnasium+MuJoCo Reacher-v5 (1e-9), and
#                                     a CFlowNet blob and a TD3 actor in MuJoCo vs `faultflow eval`
# Needs: cargo, python3 with pip (numpy, gymnasium[mujoco] are installed when missing).
# Exits non-zero on any failure.
#   tools/python-check.sh [PYTHON]   (CARGO_TARGET_DIR and CARGO_BUILD_JOBS are honoured;
#                                     default ./target)
# PYTHON: run the checks with this interpreter and the packages it has (a venv of yours, say):
# nothing is installed into it (the wheel goes to a throw-away folder on its path), and a
# missing package is an error naming it. Without it: a throw-away venv over python3's.
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
export CARGO_TARGET_DIR="${CARGO_TARGET_DIR:-$root/target}"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT

python3 -m venv --system-site-packages "$tmp/venv"
# Its own maturin: the system's (if any) has no script inside the venv.
"$tmp/venv/bin/python" -m pip install -q --ignore-installed 'maturin>=1.5,<2'
needs='import numpy, gymnasium, mujoco, imageio, packaging'
if [ $# -ge 1 ]; then
    py=$1
    "$py" -c "$needs" || {
        echo "python-check: $py lacks numpy, gymnasium or mujoco (pip install numpy 'gymnasium[mujoco]')" >&2
        exit 1
    }
else
    py="$tmp/venv/bin/python"
    # A fresh machine may lack them: install into the venv (the system's are used when present).
    # gymnasium's MuJoCo envs also import imageio and packaging (its `mujoco` extra).
    "$py" -c "$needs" 2>/dev/null ||
        "$py" -m pip install -q numpy 'gymnasium[mujoco]>=1.0'
    "$py" -c "$needs" || {
        echo "python-check: needs numpy, gymnasium and mujoco (pip install numpy 'gymnasium[mujoco]')" >&2
        exit 1
    }
fi

echo "== wheel"
# Built for the given interpreter, else the system's (the wheel is abi3): a new venv path
# each run would make pyo3 rebuild.
base_py=$("${1:-python3}" -c 'import sys; print(sys.executable)')
if ! "$tmp/venv/bin/maturin" build --release -i "$base_py" -m python/Cargo.toml -o "$tmp/dist" >"$tmp/maturin.log" 2>&1; then
    tail -n 40 "$tmp/maturin.log"
    echo "python-check: the wheel does not build" >&2
    exit 1
fi
tail -n 1 "$tmp/maturin.log"
if [ $# -ge 1 ]; then
    "$py" -m pip install -q --no-deps --target "$tmp/site" "$tmp"/dist/faultflow-*.whl
    export PYTHONPATH="$tmp/site${PYTHONPATH:+:$PYTHONPATH}"
else
    "$py" -m pip install -q --no-deps "$tmp"/dist/faultflow-*.whl
fi

echo "== faultflow binary and a small TD3 actor"
cargo build --release -q -p faultflow-host --bin faultflow
bin="$CARGO_TARGET_DIR/release/faultflow"
"$bin" train --algo td3 --hidden 64,64 --steps 3000 --out "$tmp/td3" --quiet
blob=firmware-sim/blobs/reacher-h56-log.ffpb

# Run from outside the repo, so `import faultflow` is the installed wheel.
cd "$tmp"
echo "== python/tests/check_faultflow.py"
"$py" "$root/python/tests/check_faultflow.py" --blob "$root/$blob" --actor "$tmp/td3/model.json"
echo "== tools/gym_crosscheck.py"
"$py" "$root/tools/gym_crosscheck.py" --episodes 10 --bin "$bin" --policy-episodes 50 \
    --policy "$root/$blob" --policy "$tmp/td3/model.json"
