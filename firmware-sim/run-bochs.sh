#!/usr/bin/env bash
# Builds the x86-vnni board profile (a bare-metal x86_64 program with homnet-core's AVX-512 VNNI
# int8 kernel compiled in), boots it under Bochs' Tiger Lake CPU model (AVX-512 VNNI; QEMU's TCG
# has no AVX-512) and checks what it printed on Bochs' port 0xE9 console: the VNNI kernel selected,
# `kernels::int8::self_check` and 120 random shapes equal to the portable kernel. Exit status 0
# only if all three hold.
#
#   firmware-sim/run-bochs.sh
#
# Needs: bochs and bochsbios (Debian packages bochs, bochsbios, vgabios, bochs-term), gcc and ld
# for the boot sector, objcopy.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
board="$here/boards/x86-vnni"
work="$(mktemp -d)"; trap 'rm -rf "$work"' EXIT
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
# Disk: boot sector, the program from LBA 1, padded to 32 whole 16-head x 63-sector cylinders.
truncate -s $((32 * 16 * 63 * 512)) "$work/disk.img"
dd if="$work/boot.bin" of="$work/disk.img" conv=notrunc status=none
dd if="$work/payload.bin" of="$work/disk.img" bs=512 seek=1 conv=notrunc status=none
cat > "$work/bochsrc" <<RC
megs: 64
cpu: model=tigerlake, count=1, ips=100000000, reset_on_triple_fault=0
romimage: file=/usr/share/bochs/BIOS-bochs-latest
vgaromimage: file=/usr/share/bochs/VGABIOS-lgpl-latest
ata0-master: type=disk, path="$work/disk.img", mode=flat, cylinders=32, heads=16, spt=63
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
tr -d '\r' < "$work/out.raw" | sed 's/\x1b\[[0-9;?]*[a-zA-Z]//g' | grep -aE '^(vnni_selected|kernel_check|vnni_dots|panic)' > "$work/out" || true
cat "$work/out"
if grep -q '^vnni_selected yes' "$work/out" && grep -q '^kernel_check ok' "$work/out" && grep -q '^vnni_dots ok' "$work/out"; then
    echo "board x86-vnni: the AVX-512 VNNI int8 kernel equals the portable kernel under Bochs (model tigerlake)"
else
    echo "run-bochs.sh: x86-vnni did not pass (Bochs log: kept in ${work}.log)" >&2
    cp "$work/bochs.log" "${work}.log" 2>/dev/null || true
    tail -20 "$work/out.raw" >&2
    exit 1
fi
