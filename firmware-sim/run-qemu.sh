#!/usr/bin/env bash
# Builds a board profile, runs it under QEMU, and compares every printed offset bit for bit with
# the host's int8 engine on the same embedded model and pairs. Prints the profile's flash and RAM
# use and the instructions per inference. Exit status 0 only if the outputs agree.
#
#   firmware-sim/run-qemu.sh cortex-m7
#
# Needs: rustup target thumbv7em-none-eabihf, qemu-system-arm (Debian: apt-get install
# qemu-system-arm). Model and pairs: firmware-sim/assets/ (or HOMNET_FW_MODEL / HOMNET_FW_PAIRS).
set -euo pipefail
board="${1:-cortex-m7}"
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/.." && pwd)"
model="${HOMNET_FW_MODEL:-$here/assets/compact.int8.safetensors}"
pairs="${HOMNET_FW_PAIRS:-$here/assets/pairs.bin}"
export HOMNET_FW_MODEL="$model" HOMNET_FW_PAIRS="$pairs"
case "$board" in
  cortex-m7)
    target=thumbv7em-none-eabihf
    qemu=(qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -nographic
          -semihosting-config enable=on,target=native -icount shift=0)
    ;;
  *) echo "run-qemu.sh: unknown board '$board' (cortex-m7)" >&2; exit 2 ;;
esac
(cd "$here/boards/$board" && cargo build --release --quiet)
elf="$here/boards/$board/target/$target/release/homnet-fw-$board"
out="$(mktemp)"; ref="$(mktemp)"; trap 'rm -f "$out" "$ref"' EXIT
timeout 900 "${qemu[@]}" -kernel "$elf" > "$out"
(cd "$root" && cargo run --release --quiet -p homnet-firmware-sim --bin host-reference -- "$model" "$pairs") > "$ref"
if ! diff <(grep -E '^(pair|arena_bytes)' "$out") "$ref"; then
  echo "run-qemu.sh: $board and the host disagree (above: < board, > host)" >&2
  exit 1
fi
# Flash: sections loaded from flash; RAM: .data, .bss, .uninit (from the ELF's section table).
read -r flash ram < <(readelf -SW "$elf" | sed 's/\[ */[/' | while read -r _ name _ _ _ size _; do
  case "$name" in
    .vector_table|.text|.rodata) echo "f $((16#$size))" ;;
    .data) echo "f $((16#$size))"; echo "r $((16#$size))" ;;
    .bss|.uninit) echo "r $((16#$size))" ;;
  esac
done | awk '$1 == "f" { f += $2 } $1 == "r" { r += $2 } END { print f + 0, r + 0 }')
ticks="$(grep -m1 '^systick_ticks' "$out" | awk '{print $2}')"
echo "board $board: outputs equal the host int8 engine bit for bit ($(grep -c '^pair' "$ref") pairs)"
echo "board $board: flash ${flash} bytes, static RAM ${ram} bytes (arena $(grep '^arena_bytes' "$ref" | awk '{print $2}'), heap used $(grep '^heap_used' "$out" | awk '{print $2}'))"
echo "board $board: ${ticks} SysTick ticks per inference = $((ticks * 40)) instructions (qemu -icount shift=0, 25 MHz SysTick)"
