#!/usr/bin/env bash
# Builds a board profile, runs it under QEMU, and compares every printed offset bit for bit with
# the host's int8 engine on the same embedded model and pairs. Prints the profile's flash and RAM
# use and the instructions per inference. Exit status 0 only if the outputs agree.
#
#   firmware-sim/run-qemu.sh cortex-m7
#
# On cortex-m7 the default model is the bundled board cascade, all three int8 stages
# (models/board-regression{,-stage2,-stage3}.int8.safetensors); the compact network runs with
# HOMNET_FW_MODEL=models/compact-regression.int8.safetensors.
# HOMNET_FW_MODEL may name a mobile int8 file (infer::mobile_int8); per layer its dw<n>/out<n> tensors.
# It may also list a cascade's int8 stages separated by ':' (stage 1 first; cortex-m7): the board
# then runs the whole cascade (homnet_firmware_sim::run_cascade) and prints its instructions per
# pair and per stage.
# Needs: rustup targets thumbv7em-none-eabihf / aarch64-unknown-none, qemu-system-arm (Debian's
# qemu-system-arm package has qemu-system-aarch64 too). Model and pairs: firmware-sim/assets/
# (or HOMNET_FW_MODEL / HOMNET_FW_PAIRS).
#   firmware-sim/run-qemu.sh cortex-a53
set -euo pipefail
board="${1:-cortex-m7}"
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/.." && pwd)"
pairs="${HOMNET_FW_PAIRS:-$here/assets/pairs.bin}"
case "$board" in
  cortex-m7)
    target=thumbv7em-none-eabihf
    board_cascade="$root/models/board-regression.int8.safetensors:$root/models/board-regression-stage2.int8.safetensors:$root/models/board-regression-stage3.int8.safetensors"
    model="${HOMNET_FW_MODEL:-$board_cascade}"
    qemu=(qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -nographic
          -semihosting-config enable=on,target=native -icount shift=0)
    per_tick=40   # 25 MHz SysTick, 1 instruction = 1 ns
    tick_name=systick_ticks
    ;;
  cortex-a53)
    target=aarch64-unknown-none
    model="${HOMNET_FW_MODEL:-$here/assets/generated/paper.int8.safetensors}"
    if [ ! -f "$model" ]; then
        # No trained paper model is bundled (137 MB in f32): an untrained one, quantised.
        mkdir -p "$(dirname "$model")"
        (cd "$root" && cargo run --release --quiet -p homnet-train --bin homnet -- random-model --preset paper \
            --out "$here/assets/generated/paper.f32.safetensors" \
            && cargo run --release --quiet -p homnet-train --bin homnet -- quantize \
            --model "$here/assets/generated/paper.f32.safetensors" --calib-images data/cc0 --calib-pairs 16 --out "$model")
    fi
    qemu=(qemu-system-aarch64 -machine virt -cpu cortex-a53 -m 512M -nographic -nic none
          -semihosting-config enable=on,target=native -icount shift=0)
    per_tick=16   # 62.5 MHz generic timer, 1 instruction = 1 ns
    tick_name=timer_ticks
    ;;
  *) echo "run-qemu.sh: unknown board '$board' (cortex-m7, cortex-a53)" >&2; exit 2 ;;
esac
export HOMNET_FW_MODEL="$model" HOMNET_FW_PAIRS="$pairs"
(cd "$here/boards/$board" && cargo build --release --quiet)
elf="$here/boards/$board/target/$target/release/homnet-fw-$board"
out="$(mktemp)"; ref="$(mktemp)"; trap 'rm -f "$out" "$ref"' EXIT
timeout 900 "${qemu[@]}" -kernel "$elf" 2>&1 | tr -d '\r' > "$out"
(cd "$root" && cargo run --release --quiet -p homnet-firmware-sim --bin host-reference -- "${model//:/,}" "$pairs") > "$ref"
if ! diff <(grep -E '^(kernel_check|pair|arena_bytes)' "$out") "$ref"; then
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
ticks="$(grep -m1 "^$tick_name" "$out" | awk '{print $2}')"
echo "board $board: outputs equal the host int8 engine bit for bit ($(grep -c '^pair' "$ref") pairs)"
echo "board $board: flash ${flash} bytes, static RAM ${ram} bytes (arena $(grep '^arena_bytes' "$ref" | awk '{print $2}'), heap used $(grep '^heap_used' "$out" | awk '{print $2}'))"
echo "board $board: ${ticks} timer ticks per inference = $((ticks * per_tick)) instructions (qemu -icount shift=0: 1 instruction = 1 ns; ${per_tick} ns per tick)"
if grep -q "^stage_$tick_name" "$out"; then
  echo "board $board: per stage (first pair; timer ticks x ${per_tick} = instructions): $(grep "^stage_$tick_name" "$out" | awk -v k="$per_tick" 'NR <= 4 && !seen[$2]++ {printf "stage %s %d, ", $2, $3 * k}' | sed 's/, $//')"
fi
echo "board $board: per layer (first pair; timer ticks x ${per_tick} = instructions): $(grep "^layer_$tick_name" "$out" | awk -v k="$per_tick" '{printf "%s %d, ", $2, $3 * k}' | sed 's/, $//')"
