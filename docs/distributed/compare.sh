#!/bin/sh
# One process x 2 threads against 2 MPI ranks x 1 thread (batch norm over the whole batch, then
# per rank) on the compact preset, batch 32, Adam 1e-3, from scratch (docs/distributed.md).
# Usage, from the repository root, with homnet built with --features mpi:
#   docs/distributed/compare.sh 150            # no validation (the throughput figures)
#   docs/distributed/compare.sh 500 100        # validation MACE every 100 iterations (the curve)
set -e
H=${HOMNET:-target/release/homnet}
N=${1:-150}
VAL=${2:-0}
OUT=${OUT:-runs/dp-$N}
A="--images ../shared/data/bsds500/train --preset compact --rho 32 --dropout 0 --batch 32 --optimizer adam --lr 1e-3
   --iterations $N --val-every $VAL --val-pairs 200 --val-images data/cc0 --checkpoint-every 1000 --seed 3"
export OMPI_ALLOW_RUN_AS_ROOT=1 OMPI_ALLOW_RUN_AS_ROOT_CONFIRM=1
rm -rf "$OUT" && mkdir -p "$OUT"
echo "== 1 process x 2 threads, batch 32"
$H train $A --threads 2 --out "$OUT/one" 2>&1 | tail -2
echo "== 2 ranks x 1 thread, batch 32 (16 per rank), batch norm over the whole batch"
mpirun --oversubscribe -np 2 $H train $A --threads 1 --out "$OUT/two-sync" 2>&1 | tail -3
echo "== 2 ranks x 1 thread, batch 32 (16 per rank), batch norm per rank (--local-bn)"
mpirun --oversubscribe -np 2 $H train $A --threads 1 --local-bn --out "$OUT/two-local" 2>&1 | tail -3
for r in one two-sync two-local; do echo "$r: $(tail -1 "$OUT/$r/metrics.jsonl")"; done
