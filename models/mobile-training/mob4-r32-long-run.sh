#!/bin/bash
# A longer continuation of the board's stage 1 (mob4-r32, the bundled board-regression), after the
# 3,000-iteration plain fine-tune (mob4-r32-ft, docs/training.md) lowered its validation by 1%:
# 20,000 iterations of SGD at 2e-3 on a cosine, seed 89, the real-photograph changes. From the
# repository's root with the shared data beside it (../shared/data) and `target/release/homnet`
# built (or HOMNET=path); THREADS (default 1). Runs into runs/mob4-r32-long; RESUME=1 continues
# it, first restoring it from the committed checkpoint
# (models/mobile-training/mob4-r32-long-checkpoint-*.safetensors, its config and log) when
# runs/mob4-r32-long has none. A new stage 1 needs stages 2 and 3 trained again after it.
set -euo pipefail
cd "$(dirname "$0")/../.."
M=models/mobile-training
NAME=mob4-r32-long
OUT=runs/$NAME
if [ "${RESUME:-0}" = 1 ] && ! ls $OUT/checkpoint-*.safetensors > /dev/null 2>&1; then
    mkdir -p $OUT
    ck=$(ls $M/$NAME-checkpoint-*.safetensors | tail -1)
    cp "$ck" "$OUT/${ck##*/$NAME-}"
    cp $M/$NAME-config.json $OUT/config.json
    cp $M/$NAME-metrics.jsonl $OUT/metrics.jsonl
fi
VT=$(ls ../shared/data/bsds500/val/* | grep -v -F -f <(sed 's/^/\//' data/splits/bsds500-val-dev.txt) | sed 's/^/--images /' | tr '\n' ' ')
VD=$(sed 's|^|--val-images ../shared/data/bsds500/val/|' data/splits/bsds500-val-dev.txt | tr '\n' ' ')
if [ "${RESUME:-0}" = 1 ]; then EXTRA="--resume"; else EXTRA="--init-from $M/mob4-r32-model.safetensors"; fi
exec ${HOMNET:-target/release/homnet} train --images ../shared/data/bsds500/train $VT $VD --preset mobile \
  --convs 16,32,64,64,128,128,256,256,64 --batch 32 --dropout 0 --checkpoint-every 250 --keep 2 --val-pairs 300 \
  --threads ${THREADS:-1} --val-every 500 --out $OUT --rho 32 --iterations 20000 --seed 89 --real-photo \
  --lr 0.002 --cosine 20000 --lr-floor 0.02 $EXTRA
