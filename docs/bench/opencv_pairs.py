#!/usr/bin/env python3
"""OpenCV's SIFT + RANSAC and ORB + RANSAC timed per pair on real pairs of full-size photographs,
printing the JSON lines `homnet bench pairs` prints (a "pairs" line per method and round, then a
"pairs_summary" line per method), so that the two can be read side by side; docs/bench/vs_opencv.sh
interleaves them. Detection, description, matching and findHomography are timed; decoding is
not (the images are read before the clock starts, as in `homnet bench pairs`). The estimators and
the scoring (corner error of image 1's corners, the identity's where no estimate) are those of
docs/checks/opencv_real_pairs.py.

    python3 docs/bench/opencv_pairs.py DIR [--rounds 3] [--threads N]
"""
import argparse
import json
import os
import statistics
import sys
import time

import cv2
import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "checks"))
from opencv_real_pairs import corner_error, estimate, find_pairs  # noqa: E402


def cpu_id():
    fields = {}
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if ":" in line:
                    k, v = (s.strip() for s in line.split(":", 1))
                    fields.setdefault(k, v)
    except OSError:
        pass
    return f"{fields.get('vendor_id', 'unknown')} {fields.get('cpu family', '?')}/{fields.get('model', '?')}"


def emit(d):
    d["cpu_id"] = CPU
    print(json.dumps(d, sort_keys=True), flush=True)


CPU = cpu_id()


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--threads", type=int, default=os.cpu_count())
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)
    pairs = find_pairs(args.dir)
    if not pairs:
        sys.exit(f"{args.dir}: no scene found")
    t0 = time.perf_counter()
    images = [(cv2.imread(pa, cv2.IMREAD_GRAYSCALE), cv2.imread(pb, cv2.IMREAD_GRAYSCALE)) for _, _, pa, pb, _ in pairs]
    decode = 1e3 * (time.perf_counter() - t0) / len(pairs)
    for (a, b), (scene, n, pa, pb, _) in zip(images, pairs):
        if a is None or b is None:
            sys.exit(f"{scene} 1-{n}: OpenCV could not read {pa if a is None else pb}")
    emit({"bench": "pairs_input", "pairs": len(pairs), "decode_ms_per_pair": round(decode, 2),
          "threads": args.threads, "opencv": cv2.__version__})
    methods = [("opencv-sift", "sift"), ("opencv-orb", "orb")]
    for name, kind in methods:
        estimate(kind, *images[0])  # one untimed pass, as homnet's bench does
    rounds = {name: [] for name, _ in methods}
    errors = {}
    ident = np.eye(3)
    for r in range(args.rounds):
        for k in range(len(methods)):
            name, kind = methods[(k + r) % len(methods)]
            ms, errs, failed = [], [], 0
            for (a, b), (_, _, _, _, truth) in zip(images, pairs):
                t = time.perf_counter()
                h = estimate(kind, a, b)
                ms.append(1e3 * (time.perf_counter() - t))
                hh, w = a.shape
                e = corner_error(h, truth, w, hh) if h is not None else float("inf")
                if not np.isfinite(e):
                    failed += 1
                    e = corner_error(ident, truth, w, hh)
                errs.append(e)
            errors[name] = float(np.mean(errs))
            rounds[name].append(float(np.mean(ms)))
            emit({"bench": "pairs", "method": name, "round": r + 1, "pairs": len(pairs), "threads": args.threads,
                  "batch": 1, "ms_per_pair": round(float(np.mean(ms)), 2),
                  "ms_median_pair": round(float(np.median(ms)), 2),
                  "corner_error_px": round(errors[name], 2), "no_estimate": failed})
    for name, _ in methods:
        v = rounds[name]
        emit({"bench": "pairs_summary", "method": name, "rounds": len(v), "threads": args.threads,
              "ms_per_pair_median": round(statistics.median(v), 2), "ms_per_pair_min": round(min(v), 2),
              "ms_per_pair_max": round(max(v), 2), "corner_error_px": round(errors[name], 2)})


if __name__ == "__main__":
    main()
