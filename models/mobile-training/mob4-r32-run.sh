#!/bin/bash
# The mob4 board network's stage 1 at rho 32 (docs/training.md, "The mobile preset"), from the
# repository's root with the shared data beside it (../shared/data) and `target/release/homnet`
# built. THREADS (default 1) threads. RESUME=1 continues runs/mob4-r32, first restoring it from
# the committed checkpoint (models/mobile-training/mob4-r32-checkpoint-*.safetensors, its
# config and log up to that iteration) when runs/mob4-r32 has none.
set -euo pipefail
cd "$(dirname "$0")/../.."
if [ "${RESUME:-0}" = 1 ] && ! ls runs/mob4-r32/checkpoint-*.safetensors > /dev/null 2>&1; then
    mkdir -p runs/mob4-r32
    ck=$(ls models/mobile-training/mob4-r32-checkpoint-*.safetensors | tail -1)
    cp "$ck" "runs/mob4-r32/${ck##*/mob4-r32-}"
    cp models/mobile-training/mob4-r32-config.json runs/mob4-r32/config.json
    cp models/mobile-training/mob4-r32-metrics.jsonl runs/mob4-r32/metrics.jsonl
fi
VT=$(ls ../shared/data/bsds500/val/* | grep -v -F -f <(sed 's/^/\//' data/splits/bsds500-val-dev.txt) | sed 's/^/--images /' | tr '\n' ' ')
VD=$(sed 's|^|--val-images ../shared/data/bsds500/val/|' data/splits/bsds500-val-dev.txt | tr '\n' ' ')
EXTRA=""
if [ "${RESUME:-0}" = 1 ]; then EXTRA="--resume"; else EXTRA="--init-from models/mobile-training/mob4-r16-model.safetensors"; fi
exec target/release/homnet train --images ../shared/data/bsds500/train $VT $VD --preset mobile \
  --convs 16,32,64,64,128,128,256,256,64 --batch 32 --dropout 0 --checkpoint-every 250 --keep 2 --val-pairs 300 \
  --threads ${THREADS:-1} --val-every 500 --out runs/mob4-r32 --rho 32 --iterations 20000 --seed 85 --real-photo \
  --cosine 20000 --lr-floor 0.02 $EXTRA
