#!/bin/bash
# Distillation A/B on the board network's stage 1 (docs/training.md, "Distillation"): both arms
# continue mob4-r32 (the bundled stage 1) with the same seed, samples, schedule and iterations;
# DISTILL=1 mixes the bundled int8 compact cascade's offsets into each target (weight W, default
# 0.5), DISTILL=0 is the plain arm. From the repository's root with the shared data beside it
# (../shared/data) and `target/release/homnet` built (or HOMNET=path). THREADS (default 1),
# ITERATIONS (default 3000, the cosine's length too). Runs into runs/mob4-r32-ft (plain) or
# runs/mob4-r32-kd (distilled); RESUME=1 continues one.
set -euo pipefail
cd "$(dirname "$0")/../.."
M=models/mobile-training
N=${ITERATIONS:-3000}
if [ "${DISTILL:?DISTILL=0 or DISTILL=1}" = 1 ]; then
    NAME=mob4-r32-kd
    TEACH="--teacher models/compact-regression.int8.safetensors --teacher models/compact-regression-stage2.int8.safetensors --teacher models/compact-regression-stage3.int8.safetensors --distill-weight ${W:-0.5}"
else
    NAME=mob4-r32-ft
    TEACH=""
fi
VT=$(ls ../shared/data/bsds500/val/* | grep -v -F -f <(sed 's/^/\//' data/splits/bsds500-val-dev.txt) | sed 's/^/--images /' | tr '\n' ' ')
VD=$(sed 's|^|--val-images ../shared/data/bsds500/val/|' data/splits/bsds500-val-dev.txt | tr '\n' ' ')
if [ "${RESUME:-0}" = 1 ]; then EXTRA="--resume"; else EXTRA="--init-from $M/mob4-r32-model.safetensors"; fi
exec ${HOMNET:-target/release/homnet} train --images ../shared/data/bsds500/train $VT $VD --preset mobile \
  --convs 16,32,64,64,128,128,256,256,64 --batch 32 --dropout 0 --checkpoint-every 250 --keep 2 --val-pairs 300 \
  --threads ${THREADS:-1} --val-every 500 --out runs/$NAME --rho 32 --iterations $N --seed 88 --real-photo \
  --lr 0.001 --cosine $N --lr-floor 0.02 $TEACH $EXTRA
