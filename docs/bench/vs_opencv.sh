#!/usr/bin/env bash
# Time per pair of what users call, homnet and OpenCV side by side on the same real pairs of
# full-size photographs: ROUNDS rounds, each running `homnet bench pairs --rounds 1` and
# docs/bench/opencv_pairs.py --rounds 1 back to back on the same thread count, so that the
# machine's drifts hit both alike. Prints every command's raw output after a
# `# round R, threads T: COMMAND` line. Needs a venv with opencv-python-headless and numpy (VENV,
# default ./venv) and a release build of homnet (HOMNET, default target/release/homnet).
#
#   docs/bench/vs_opencv.sh DIR 3 "1 2" > docs/bench/vs-opencv-DATE.txt
set -euo pipefail
dir=${1:?usage: vs_opencv.sh DIR [ROUNDS] [THREADS...]}
rounds=${2:-3}
threads=${3:-"1 2"}
homnet=${HOMNET:-target/release/homnet}
python=${VENV:-venv}/bin/python
for r in $(seq 1 "$rounds"); do
    for t in $threads; do
        echo "# round $r, threads $t: homnet bench pairs --dir $dir --rounds 1 --threads $t"
        "$homnet" bench pairs --dir "$dir" --rounds 1 --threads "$t"
        echo "# round $r, threads $t: python3 docs/bench/opencv_pairs.py $dir --rounds 1 --threads $t"
        "$python" docs/bench/opencv_pairs.py "$dir" --rounds 1 --threads "$t"
    done
done
