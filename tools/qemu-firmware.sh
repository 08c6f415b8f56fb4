#!/usr/bin/env bash
# Build the faultflow firmware for the STM32F405 (thumbv7em-none-eabihf), check its flash and
# RAM against the budget, run it under QEMU (netduinoplus2) — healthy episodes, then a fault
# injected mid-episode and never announced, twice on the same episodes: frozen, then with
# on-device adaptation (the JSON's return_after_adaptation vs return_frozen_same_episodes, and
# `recovers`) — then boot a corrupted blob and expect safe mode. The firmware fails the run on
# an overrun of the tick, when its detector never notices the fault (`detection_tick` −1), or
# when adaptation does not recover (`recovers` false).
# Installs what it needs when missing (rustup target, qemu-system-arm, arm-none-eabi-size).
# Exit status: the firmware's (0 = behaved as expected), or 1 when a check fails.
# Last line of output: one JSON object (sizes, RAM total, returns, instruction counts).
set -euo pipefail
cd "$(dirname "$0")/.."
root=$PWD
crate=firmware-sim/cortex-m
target_dir="$root/target/cortex-m"
elf="$target_dir/thumbv7em-none-eabihf/release/faultflow-firmware-cortex-m"

# Budget (issue 6): flash (text + data) <= 512 KiB; RAM (data + bss + stack reserve) <= 128 KiB.
flash_budget=$((512 * 1024))
ram_budget=$((128 * 1024))
stack_reserve=$((16 * 1024))

as_root() { if [ "$(id -u)" = 0 ]; then "$@"; else sudo "$@"; fi; }

rustup target list --installed 2>/dev/null | grep -qx thumbv7em-none-eabihf \
  || rustup target add thumbv7em-none-eabihf
if ! command -v qemu-system-arm >/dev/null || ! command -v arm-none-eabi-size >/dev/null; then
  echo "installing qemu-system-arm and binutils-arm-none-eabi" >&2
  as_root apt-get update -qq
  as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq qemu-system-arm binutils-arm-none-eabi >/dev/null
fi

run_qemu() {
  # -icount shift=0: one guest instruction = 1 ns of virtual time, so SysTick counts are
  # deterministic instruction counts (see ../shared/embedded.md and the firmware README).
  timeout 900 qemu-system-arm -machine netduinoplus2 -cpu cortex-m4 -nographic \
    -semihosting-config enable=on,target=native -icount shift=0,align=off,sleep=off \
    -kernel "$1"
}

build() {
  (cd "$crate" && cargo build --release --target thumbv7em-none-eabihf \
    --target-dir "$target_dir" "$@")
}

echo "== build (corrupt-blob variant)" >&2
build --features corrupt-blob
cp "$elf" "$target_dir/faultflow-firmware-cortex-m-corrupt"
echo "== run: corrupted blob must boot into safe mode" >&2
set +e
corrupt_log=$(run_qemu "$target_dir/faultflow-firmware-cortex-m-corrupt")
corrupt_rc=$?
set -e
echo "$corrupt_log" >&2
if [ "$corrupt_rc" != 0 ] || ! grep -q "SAFE MODE" <<<"$corrupt_log"; then
  echo "FAIL: corrupted blob did not give safe mode (status $corrupt_rc)" >&2
  exit 1
fi

echo "== build" >&2
build
read -r text data bss _ < <(arm-none-eabi-size "$elf" | awk 'NR == 2')
flash=$((text + data))
ram=$((data + bss + stack_reserve))
echo "sizes: text $text, data $data, bss $bss; flash $flash / $flash_budget; RAM $ram / $ram_budget (stack reserve $stack_reserve)" >&2
size_ok=1
if [ "$flash" -gt "$flash_budget" ]; then echo "FAIL: flash $flash > $flash_budget" >&2; size_ok=0; fi
if [ "$ram" -gt "$ram_budget" ]; then echo "FAIL: RAM $ram > $ram_budget" >&2; size_ok=0; fi

echo "== run: healthy, fault, on-device adaptation" >&2
set +e
log=$(run_qemu "$elf")
rc=$?
set -e
echo "$log" >&2
result=$(grep '^RESULT ' <<<"$log" | tail -1 | sed 's/^RESULT //')
if [ -z "$result" ]; then
  echo "FAIL: no RESULT line from the firmware (status $rc)" >&2
  [ "$rc" != 0 ] || rc=1
fi
stack_seen=$(grep -o '"stack_seen_bytes": [0-9]*' <<<"$result" | grep -o '[0-9]*$' || echo 0)
if [ "${stack_seen:-0}" -gt "$stack_reserve" ]; then
  echo "FAIL: stack seen $stack_seen > reserve $stack_reserve" >&2
  size_ok=0
fi
# Cost per FLOP of the chip's kernels (issue 17): QEMU instructions over the firmware's own
# FLOP counts (`Tuner::step_flop_in`, `select_flop`), for a whole fine-tuning step and for a
# selection as the firmware acts (argmax, then the refinement).
field() { grep -o "\"$1\": [0-9]*" <<<"$result" | grep -o '[0-9]*$' || echo 0; }
per_flop() { awk -v i="$1" -v f="$2" 'BEGIN { if (f > 0) printf "%.3f", i / f; else print "null" }'; }
step_per_flop=$(per_flop "$(field step_instructions)" "$(field step_flop)")
select_per_flop=$(per_flop "$(field select_instructions)" "$(field select_flop)")
echo "fine-tuning step: $(field step_instructions) instructions / $(field step_flop) FLOP = $step_per_flop per FLOP" >&2
echo "selection: $(field select_instructions) instructions / $(field select_flop) FLOP = $select_per_flop per FLOP" >&2
[ "$size_ok" = 1 ] || { [ "$rc" != 0 ] || rc=1; }
echo "{\"text\": $text, \"data\": $data, \"bss\": $bss, \"flash\": $flash, \"flash_budget\": $flash_budget, \"ram_total\": $ram, \"ram_budget\": $ram_budget, \"stack_reserve\": $stack_reserve, \"corrupt_blob_safe_mode\": true, \"status\": $rc, \"step_instructions_per_flop\": $step_per_flop, \"select_instructions_per_flop\": $select_per_flop${result:+, $result}}"
exit "$rc"
