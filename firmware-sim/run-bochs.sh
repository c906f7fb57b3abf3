#!/usr/bin/env bash
# Builds the x86-vnni board profile (a bare-metal x86_64 program with homnet-core's AVX-512 VNNI
# int8 kernel compiled in), boots it under Bochs' Tiger Lake CPU model (AVX-512 VNNI; QEMU's TCG
# has no AVX-512) with the bundled compact int8 model and the test pairs on its disk, and checks
# what it printed on Bochs' port 0xE9 console: the VNNI kernel selected, 120 random shapes equal
# to the portable kernel, and `kernel_check`, every pair's offsets and the arena size equal to the
# host int8 engine's, bit for bit. Exit status 0 only if all hold.
#
#   firmware-sim/run-bochs.sh
#
# Needs: bochs and bochsbios (Debian packages bochs, bochsbios, vgabios, bochs-term), gcc and ld
# for the boot sector, objcopy.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
root="$(cd "$here/.." && pwd)"
model="${HOMNET_FW_MODEL:-$root/models/compact-regression.int8.safetensors}"
pairs="${HOMNET_FW_PAIRS:-$here/assets/pairs.bin}"
board="$here/boards/x86-vnni"
work="$(mktemp -d)"; trap 'rm -rf "$work"' EXIT; [ -n "${HOMNET_BOCHS_KEEP:-}" ] && trap - EXIT && echo "work dir: $work"
(cd "$board" && cargo build --release --quiet)
elf="$board/target/x86_64-unknown-linux-gnu/release/homnet-fw-x86-vnni"
objcopy -O binary "$elf" "$work/payload.bin"
size=$(stat -c %s "$work/payload.bin")
if [ "$size" -gt $((1024 * 512)) ]; then
    echo "run-bochs.sh: the program is $size bytes; boot.S loads 512 KiB" >&2
    exit 1
fi
gcc -c "$board/boot.S" -o "$work/boot.o"
ld -m elf_x86_64 -e _boot -Ttext 0x7c00 --oformat binary "$work/boot.o" -o "$work/boot.bin"
# Disk: boot sector; the program from LBA 1; from LBA 1025 a header sector (HNDATA01, model and
# pairs sizes as u32 LE), the model, the pairs (each from a sector boundary); padded to whole
# 16-head x 63-sector cylinders.
ms=$(stat -c %s "$model"); ps=$(stat -c %s "$pairs")
le32() { printf '\\x%02x\\x%02x\\x%02x\\x%02x' $(($1 & 255)) $((($1 >> 8) & 255)) $((($1 >> 16) & 255)) $((($1 >> 24) & 255)); }
{ printf 'HNDATA01'; printf "$(le32 "$ms")"; printf "$(le32 "$ps")"; } > "$work/head"
cp "$model" "$work/model"; cp "$pairs" "$work/pairs"
truncate -s 512 "$work/head"
truncate -s $(( (ms + 511) / 512 * 512 )) "$work/model"
truncate -s $(( (ps + 511) / 512 * 512 )) "$work/pairs"
cat "$work/head" "$work/model" "$work/pairs" > "$work/blob"
blob=$(stat -c %s "$work/blob")
cyl=$(( (512 * 1025 + blob + 16 * 63 * 512 - 1) / (16 * 63 * 512) ))
truncate -s $((cyl * 16 * 63 * 512)) "$work/disk.img"
dd if="$work/boot.bin" of="$work/disk.img" conv=notrunc status=none
dd if="$work/payload.bin" of="$work/disk.img" bs=512 seek=1 conv=notrunc status=none
dd if="$work/blob" of="$work/disk.img" bs=512 seek=1025 conv=notrunc status=none
cat > "$work/bochsrc" <<RC
megs: 64
cpu: model=tigerlake, count=1, ips=100000000, reset_on_triple_fault=0
romimage: file=/usr/share/bochs/BIOS-bochs-latest
vgaromimage: file=/usr/share/bochs/VGABIOS-lgpl-latest
ata0-master: type=disk, path="$work/disk.img", mode=flat, cylinders=$cyl, heads=16, spt=63
boot: disk
display_library: term
port_e9_hack: enabled=1
log: $work/bochs.log
panic: action=fatal
error: action=report
RC
# Bochs' Debian build has its debugger compiled in: the command file starts the simulation.
echo c > "$work/cmds"
timeout 600 script -qec "bochs -q -f $work/bochsrc -rc $work/cmds" /dev/null < /dev/null > "$work/out.raw" 2>&1 || true
tr -d '\r' < "$work/out.raw" | sed 's/\x1b\[[0-9;?]*[a-zA-Z]//g' \
    | grep -aE '^(vnni_selected|vnni_dots|kernel_check|pair|arena_bytes|heap_used|tsc_ticks|layer_tsc_ticks|tsc_end|error|panic)' > "$work/out" || true
(cd "$root" && cargo run --release --quiet -p homnet-firmware-sim --bin host-reference -- "$model" "$pairs") > "$work/ref"
fail() {
    echo "run-bochs.sh: $1 (Bochs log kept in ${work}.log)" >&2
    cp "$work/bochs.log" "${work}.log" 2>/dev/null || true
    tail -20 "$work/out.raw" >&2
    exit 1
}
grep -q '^vnni_selected yes' "$work/out" || fail "the VNNI kernel was not selected"
grep -q '^vnni_dots ok' "$work/out" || fail "the VNNI kernel differs from the portable one"
if ! diff <(grep -E '^(kernel_check|pair|arena_bytes)' "$work/out") "$work/ref"; then
    fail "x86-vnni and the host disagree (above: < board, > host)"
fi
count="$(grep -a 'Shutdown port' -A3 "$work/out.raw" | grep -aoE '^\(0\)\.\[[0-9]+\]' | tr -dc '0-9' | sed 's/^0//')"
echo "board x86-vnni: $(grep '^vnni_dots' "$work/out"); outputs equal the host int8 engine bit for bit ($(grep -c '^pair' "$work/ref") pairs, model $ms bytes, $(grep '^heap_used' "$work/out"))"
echo "board x86-vnni: $(grep -m1 '^tsc_ticks' "$work/out" | awk '{print $2}') instructions per inference (time-stamp counter; Bochs counts one per instruction: $(grep '^tsc_end' "$work/out" | awk '{print $2}') at power-off against Bochs' own count ${count:-?})"
echo "board x86-vnni: per layer (first pair, instructions): $(grep '^layer_tsc_ticks' "$work/out" | awk '{printf "%s %d, ", $2, $3}' | sed 's/, $//')"
