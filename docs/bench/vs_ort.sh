#!/usr/bin/env bash
# homnet and ONNX Runtime side by side on the paper preset at batch 1: ROUNDS rounds, each running
# `homnet bench infer` and docs/bench/ort_homographynet.py back to back on the same thread count,
# so that the machine's drifts hit both alike. Prints every command's raw output after a
# `# round R, threads T: COMMAND` line. Needs a venv with onnxruntime and torch (VENV, default
# ./venv) and a release build of homnet (HOMNET, default target/release/homnet).
#
#   docs/bench/vs_ort.sh 3 > docs/bench/vs-ort-DATE.txt
set -euo pipefail
rounds=${1:-3}
homnet=${HOMNET:-target/release/homnet}
python=${VENV:-venv}/bin/python
for r in $(seq 1 "$rounds"); do
    for t in 1 2; do
        echo "# round $r, threads $t: homnet bench infer --threads $t --reps 21 --presets paper"
        "$homnet" bench infer --threads "$t" --reps 21 --presets paper
        echo "# round $r, threads $t: python3 docs/bench/ort_homographynet.py --threads $t --reps 21"
        "$python" docs/bench/ort_homographynet.py --threads "$t" --reps 21 2> /dev/null
    done
done
