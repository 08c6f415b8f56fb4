#!/usr/bin/env sh
# The blob-loader fuzz run of issue 13: DeviceBundle::decode and the firmware's load_into on
# FAULTFLOW_FUZZ_CASES (default 1,000,000) seeded mutated and random inputs of the device type
# (and a quarter as many of its decode-only twin of the other HR); prints the times and
# the outcome histograms, fails on a panic, a disagreement or an accepted invalid blob.
# Builds only faultflow-core and faultflow-firmware (release). Extra arguments go to cargo.
set -eu
cd "$(dirname "$0")/.."
FAULTFLOW_FUZZ_CASES="${FAULTFLOW_FUZZ_CASES:-1000000}" \
  exec nice -n 5 cargo test --release -p faultflow-firmware --test fuzz_blob "$@" -- --nocapture
