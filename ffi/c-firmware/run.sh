#!/usr/bin/env bash
# The C example (main.c) against homnet's static library, twice: on the host (gcc) and as
# bare-metal firmware for a Cortex-M7 (Debian's gcc-arm-none-eabi) under QEMU mps2-an500.
# The two outputs must agree bit for bit. Then f32_host.c (the f32 engine from C, host only)
# against homnet-core's f32 engine, and align_host.c (the default estimator for two photographs,
# host only) against homnet-train's Aligner. Prints the firmware's flash and RAM use.
#
#   ffi/c-firmware/run.sh
#
# Needs: gcc, gcc-arm-none-eabi, qemu-system-arm, the thumbv7em-none-eabihf Rust target. Model
# and pairs: HOMNET_FW_MODEL / HOMNET_FW_PAIRS (default: the bundled int8 stage 1 and
# firmware-sim/assets/pairs.bin). HOMNET_FW_MODEL=s1:s2[:s3] embeds a cascade of up to three
# int8 stage files (the board's mobile stages: every prefix of the cascade is estimated); with
# a model given, only the host / board comparison runs (the f32 and aligner checks below are
# the bundled compact models').
#
#   HOMNET_FW_MODEL=models/mobile-training/mob3-r32-model.int8.safetensors:models/mobile-training/mob3-s2c-model.int8.safetensors \
#       ffi/c-firmware/run.sh
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/../.." && pwd)"
given_model="${HOMNET_FW_MODEL:-}"
IFS=: read -r -a models <<< "${HOMNET_FW_MODEL:-$root/models/compact-regression.int8.safetensors}"
if [ ${#models[@]} -gt 3 ]; then
    echo "c-firmware: HOMNET_FW_MODEL names ${#models[@]} stage files; the example embeds at most 3" >&2
    exit 1
fi
# Absolute paths for the assembler's .incbin (relative ones are the caller's).
abs() { (cd "$(dirname "$1")" && echo "$PWD/$(basename "$1")"); }
for k in "${!models[@]}"; do
    [ -f "${models[$k]}" ] || { echo "c-firmware: no model file '${models[$k]}' (HOMNET_FW_MODEL)" >&2; exit 1; }
    models[$k]="$(abs "${models[$k]}")"
done
pairs="$(abs "${HOMNET_FW_PAIRS:-$root/firmware-sim/assets/pairs.bin}")"
out="$(mktemp -d)"; trap 'rm -rf "$out"' EXIT
cd "$root"
cargo build --release --quiet -p homnet-ffi
cargo build --release --quiet -p homnet-ffi --no-default-features --features bare-metal,arm-dsp --target thumbv7em-none-eabihf
defs=(-I "$root/ffi/include" "-DHOMNET_MODEL_PATH=\"${models[0]}\"" "-DHOMNET_PAIRS_PATH=\"$pairs\"")
if [ ${#models[@]} -ge 2 ]; then defs+=("-DHOMNET_MODEL2_PATH=\"${models[1]}\""); fi
if [ ${#models[@]} -ge 3 ]; then defs+=("-DHOMNET_MODEL3_PATH=\"${models[2]}\""); fi
warn=(-std=c11 -O2 -Wall -Wextra -Werror)
gcc "${warn[@]}" "${defs[@]}" "$here/main.c" "$here/host.c" "$here/assets.S" \
    "$root/target/release/libhomnet_ffi.a" -lpthread -ldl -lm -o "$out/host"
arm-none-eabi-gcc "${warn[@]}" "${defs[@]}" -mcpu=cortex-m7 -mthumb -mfloat-abi=hard -mfpu=fpv4-sp-d16 \
    -ffreestanding -nostdlib -Wl,--gc-sections -Wl,-z,noexecstack -ffunction-sections -fdata-sections -T "$here/link.ld" \
    -fno-builtin "$here/main.c" "$here/board_m7.c" "$here/assets.S" \
    "$root/target/thumbv7em-none-eabihf/release/libhomnet_ffi.a" -lgcc -o "$out/board.elf"
"$out/host" > "$out/host.txt"
timeout 900 qemu-system-arm -cpu cortex-m7 -machine mps2-an500 -nographic \
    -semihosting-config enable=on,target=native -kernel "$out/board.elf" 2>&1 | tr -d '\r' > "$out/board.txt"
if ! diff "$out/board.txt" "$out/host.txt"; then
    echo "c-firmware: the Cortex-M7 and the host disagree (above: < board, > host)" >&2
    exit 1
fi
grep -q '^done$' "$out/host.txt" || { echo "c-firmware: the example did not finish" >&2; cat "$out/host.txt" >&2; exit 1; }
cat "$out/host.txt"
read -r text data bss _ < <(arm-none-eabi-size "$out/board.elf" | tail -1)
summary() {
    echo "c-firmware: host and Cortex-M7 agree bit for bit ($(grep -c '^pair' "$out/host.txt") estimates, ${#models[@]} stage file(s))"
    echo "c-firmware: flash $((text + data)) bytes, static RAM $((data + bss)) bytes (profile: 2 MB flash, 1 MB RAM)"
}
if [ -n "$given_model" ]; then
    summary
    exit 0
fi
# The f32 engine from C (host only: the f32 model does not fit the board's flash) against
# homnet-core's f32 engine, bit for bit.
f32s=("$root/models/compact-regression.safetensors" "$root/models/compact-regression-stage2.safetensors"
      "$root/models/compact-regression-stage3.safetensors")
gcc "${warn[@]}" -I "$root/ffi/include" "$here/f32_host.c" "$root/target/release/libhomnet_ffi.a" -lpthread -ldl -lm -o "$out/f32_host"
"$out/f32_host" "${f32s[@]}" "$pairs" > "$out/f32_host.txt"
cargo run --release --quiet -p homnet-ffi --example f32_reference -- "${f32s[@]}" "$pairs" > "$out/f32_reference.txt"
if ! diff "$out/f32_host.txt" "$out/f32_reference.txt"; then
    echo "c-firmware: the C program's f32 estimates differ from homnet-core's f32 engine (< C, > Rust)" >&2
    exit 1
fi
cat "$out/f32_host.txt"
echo "c-firmware: f32 from C equals homnet-core's f32 engine bit for bit ($(grep -c '^pair' "$out/f32_host.txt") estimates, 1 to 3 stages)"
# The default estimator for two photographs from C (host only: it reads the bundled f32 models
# from disk) against homnet-train's Aligner on the same two files, bit for bit.
gcc "${warn[@]}" -I "$root/ffi/include" "$here/align_host.c" "$root/target/release/libhomnet_ffi.a" -lpthread -ldl -lm -o "$out/align_host"
cargo run --release --quiet -p homnet-ffi --example align_reference -- "$root" "$out" > "$out/align_reference.txt"
"$out/align_host" "$root" "$out/a.pgm" "$out/b.pgm" > "$out/align_host.txt"
if ! diff "$out/align_host.txt" "$out/align_reference.txt"; then
    echo "c-firmware: the C program's default estimate differs from homnet-train's Aligner (< C, > Rust)" >&2
    exit 1
fi
cat "$out/align_host.txt"
echo "c-firmware: the default estimator from C equals homnet-train's Aligner bit for bit"
summary
