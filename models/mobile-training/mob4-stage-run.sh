#!/bin/bash
# Stages 2 and 3 of the mob4 board cascade (docs/training.md, "The mobile preset"), trained on
# residual pairs after the earlier stages, and (STAGE=1) a longer continuation of its stage 1
# (mob4-r32: 20,000 iterations of SGD at 2e-3 on a cosine, seed 89, run mob4-r32-long; a new
# stage 1 needs stages 2 and 3 trained again after it). From the repository's root with the
# shared data beside it (../shared/data) and `target/release/homnet` built (or HOMNET=path).
# STAGE=1, 2 or 3 (required), THREADS (default 1), ITERATIONS (the cosine's length too; default
# 8000, 20000 for STAGE=1), CLIP=1 for --clip-residuals (run name mob4-s<STAGE>c; NAME
# overrides it), S1 the stage-1 run stages 2 and 3 follow (default mob4-r32; its model file
# models/mobile-training/<S1>-model.safetensors), S2 the stage-2 run stage 3 follows (default
# mob4-s2). For STAGE=1, FROM names the run it continues (default mob4-r32) and SEED its pair
# seed (default 89): `STAGE=1 FROM=mob4-r32-long SEED=90 NAME=mob4-r32-long2` continues the
# continuation.
# RESUME=1 continues runs/<name>, first restoring it
# from the committed checkpoint (models/mobile-training/<name>-checkpoint-*.safetensors, its
# config and log up to that iteration) when runs/<name> has none.
set -euo pipefail
cd "$(dirname "$0")/../.."
M=models/mobile-training
S=${STAGE:?STAGE=1, 2 or 3}
S1=${S1:-mob4-r32}
case "$S" in
    1) SEED=${SEED:-89}; STAGES=""; INIT=$M/${FROM:-mob4-r32}-model.safetensors ;;
    2) SEED=86; STAGES="--stage-of $M/$S1-model.safetensors"; INIT=$M/$S1-model.safetensors ;;
    3) SEED=87; S2=${S2:-mob4-s2}
       STAGES="--stage-of $M/$S1-model.safetensors --stage-of $M/$S2-model.safetensors"
       INIT=$M/$S2-model.safetensors ;;
    *) echo "STAGE must be 1, 2 or 3, not $S" >&2; exit 2 ;;
esac
DEFAULT=mob4-s$S
CLIPFLAG=""
if [ "${CLIP:-0}" = 1 ]; then
    [ "$S" = 1 ] && { echo "CLIP=1 clips a later stage's residual labels: not for STAGE=1" >&2; exit 2; }
    DEFAULT=${DEFAULT}c; CLIPFLAG="--clip-residuals"
fi
if [ "$S" = 1 ]; then
    DEFAULT=mob4-r32-long
    N=${ITERATIONS:-20000}
    OPT="--lr 0.002 --cosine $N --lr-floor 0.02"
else
    N=${ITERATIONS:-8000}
    OPT="--optimizer adam --lr 0.0003 --cosine $N --warmup 300 --lr-floor 0.03"
fi
NAME=${NAME:-$DEFAULT}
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
if [ "${RESUME:-0}" = 1 ]; then EXTRA="--resume"; else EXTRA="--init-from $INIT"; fi
exec ${HOMNET:-target/release/homnet} train --images ../shared/data/bsds500/train $VT $VD --preset mobile \
  --convs 16,32,64,64,128,128,256,256,64 --batch 32 --dropout 0 --checkpoint-every 250 --keep 2 --val-pairs 300 \
  --threads ${THREADS:-1} --val-every 500 --out $OUT --rho 32 --iterations $N $OPT \
  --seed $SEED --real-photo $STAGES $CLIPFLAG $EXTRA
