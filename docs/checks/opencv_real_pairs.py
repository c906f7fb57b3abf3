#!/usr/bin/env python3
"""OpenCV's SIFT and ORB + RANSAC on real pairs in the Oxford layout that `homnet eval-pairs`
reads (a scene folder with img1.*, imgN.* and H1toNp, or a folder of such folders), scored the
same way: the mean distance between where the estimate and the truth send image 1's four
corners (0,0), (W,0), (W,H), (0,H), and the share of pairs within 1, 3 and 5 px. A pair without
an estimate scores as the identity, as in eval-pairs.

Settings: SIFT (OpenCV's defaults), ORB with 5,000 features; brute-force matching (L2 for SIFT,
Hamming for ORB), Lowe's ratio test 0.8, findHomography RANSAC 3 px. Images are read as grey.

    python3 docs/checks/opencv_real_pairs.py DIR [--json OUT]
"""
import argparse
import glob
import json
import os
import sys
import time

import cv2
import numpy as np


def find_pairs(d):
    def scene(s):
        imgs = {}
        for p in glob.glob(os.path.join(s, "img*.*")):
            stem = os.path.splitext(os.path.basename(p))[0][3:]
            if stem.isdigit():
                imgs[int(stem)] = p
        out = []
        for n in sorted(imgs):
            h = os.path.join(s, f"H1to{n}p")
            if n > 1 and 1 in imgs and os.path.exists(h):
                out.append((os.path.basename(s.rstrip("/")), n, imgs[1], imgs[n], np.loadtxt(h).reshape(3, 3)))
        return out

    pairs = scene(d)
    if not pairs:
        for s in sorted(p for p in glob.glob(os.path.join(d, "*")) if os.path.isdir(p)):
            pairs += scene(s)
    return pairs


def corner_error(h, truth, w, hh):
    c = np.array([[0, 0, 1], [w, 0, 1], [w, hh, 1], [0, hh, 1]], float).T
    p, q = h @ c, truth @ c
    p, q = p[:2] / p[2], q[:2] / q[2]
    e = float(np.mean(np.hypot(*(p - q))))
    return e if np.isfinite(e) else float("inf")


def estimate(kind, a, b):
    det = cv2.SIFT_create() if kind == "sift" else cv2.ORB_create(nfeatures=5000)
    ka, da = det.detectAndCompute(a, None)
    kb, db = det.detectAndCompute(b, None)
    if da is None or db is None or len(ka) < 4 or len(kb) < 2:
        return None
    m = cv2.BFMatcher(cv2.NORM_L2 if kind == "sift" else cv2.NORM_HAMMING).knnMatch(da, db, k=2)
    good = [x[0] for x in m if len(x) == 2 and x[0].distance < 0.8 * x[1].distance]
    if len(good) < 4:
        return None
    src = np.float32([ka[g.queryIdx].pt for g in good])
    dst = np.float32([kb[g.trainIdx].pt for g in good])
    h, _ = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
    return h


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("dir")
    ap.add_argument("--json")
    args = ap.parse_args()
    pairs = find_pairs(args.dir)
    if not pairs:
        sys.exit(f"{args.dir}: no scene found")
    methods = {"opencv-sift": "sift", "opencv-orb": "orb"}
    out = {"dir": args.dir, "pairs": len(pairs), "opencv": cv2.__version__, "methods": []}
    ident = np.eye(3)
    for name, kind in methods.items():
        per, t = [], 0.0
        for scene, n, pa, pb, truth in pairs:
            a = cv2.imread(pa, cv2.IMREAD_GRAYSCALE)
            b = cv2.imread(pb, cv2.IMREAD_GRAYSCALE)
            t0 = time.perf_counter()
            h = estimate(kind, a, b)
            t += time.perf_counter() - t0
            hh, w = a.shape
            e = corner_error(h, truth, w, hh) if h is not None else float("inf")
            if not np.isfinite(e):
                e = corner_error(ident, truth, w, hh)
            per.append({"scene": scene, "n": n, "corner_error": e})
        errs = [p["corner_error"] for p in per]
        row = {
            "name": name,
            "mean_corner_error": float(np.mean(errs)),
            "correct_1px": float(np.mean([e <= 1 for e in errs])),
            "correct_3px": float(np.mean([e <= 3 for e in errs])),
            "correct_5px": float(np.mean([e <= 5 for e in errs])),
            "ms_per_pair": 1e3 * t / len(pairs),
            "per_pair": per,
        }
        out["methods"].append(row)
        print(
            f"{name:12} mean {row['mean_corner_error']:9.2f} px   within 1/3/5 px: "
            f"{100 * row['correct_1px']:5.1f} / {100 * row['correct_3px']:5.1f} / {100 * row['correct_5px']:5.1f}%   "
            f"{row['ms_per_pair']:.1f} ms/pair"
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
