#!/usr/bin/env bash
# Training throughput of the board network (the mobile preset, --convs 16,32,64,64,128,128,256,256,64,
# batch 32, --real-photo pairs from bsds500/train) under two builds of homnet, interleaved:
# each round trains ITERATIONS iterations from scratch with each binary and prints the last
# iteration's samples/s from its metrics.jsonl (the pair generator and augmentations included).
#
#   docs/bench/train_mobile_ab.sh OLD_BINARY NEW_BINARY [ROUNDS] [THREADS]
#
# From the repository's root, with ../shared/data beside it. Pause other work on the machine
# first: the figures are wall-clock.
set -euo pipefail
old=${1:?old binary}; new=${2:?new binary}; rounds=${3:-3}; threads=${4:-1}
iters=${ITERATIONS:-30}
out=$(mktemp -d); trap 'rm -rf "$out"' EXIT
grep -m1 "model name" /proc/cpuinfo; grep -m1 "^cpu family" /proc/cpuinfo; grep -m1 "^model[[:space:]]" /proc/cpuinfo
echo "threads $threads, $iters iterations per run, $rounds rounds"
for r in $(seq 1 "$rounds"); do
  for which in old new; do
    bin=$old; [ "$which" = new ] && bin=$new
    rm -rf "$out/run"
    "$bin" train --images ../shared/data/bsds500/train --preset mobile --convs 16,32,64,64,128,128,256,256,64 \
      --batch 32 --dropout 0 --iterations "$iters" --threads "$threads" --out "$out/run" --rho 32 --lr 0.002 \
      --real-photo --seed 3 --val-every 100000 > /dev/null 2>&1
    echo "round $r $which $(tail -1 "$out/run/metrics.jsonl" | grep -o '"samples_per_s":[0-9.]*')"
  done
done
