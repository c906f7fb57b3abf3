#!/usr/bin/env python3
"""homnet's pure-Rust ORB + RANSAC baseline against OpenCV's on the same test pairs.

    homnet eval --test T.safetensors --baselines orb --json homnet_orb.json
    python3 docs/checks/orb_vs_opencv.py T.safetensors homnet_orb.json

OpenCV side, as the paper's baseline: ORB_create() defaults, BFMatcher(NORM_HAMMING,
crossCheck=True), the 25 best matches, findHomography(RANSAC, 3.0), the identity when there is no
homography, offsets (label direction: inverse(H_ab) at the corners) clipped to [-P/4, P/4].
Prints both MACEs and their relative difference; exits 1 if homnet is more than 15% worse.
"""
import json
import struct
import sys
import time

import cv2
import numpy as np

test, ours_json = sys.argv[1], sys.argv[2]
with open(test, "rb") as f:
    n = struct.unpack("<Q", f.read(8))[0]
    header = json.loads(f.read(n))
    data = f.read()
N, _, P, _ = header["patches"]["shape"]
p0, p1 = header["patches"]["data_offsets"]
pat = np.frombuffer(data[p0:p1], np.uint8).reshape(N, 2, P, P)
o0, o1 = header["offsets"]["data_offsets"]
off = np.frombuffer(data[o0:o1], np.float32).reshape(N, 4, 2)
corners = np.array([[0, 0], [P, 0], [P, P], [0, P]], np.float32).reshape(-1, 1, 2)
rho = P / 4
orb = cv2.ORB_create()
bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
errors, fallbacks = [], 0
start = time.time()
for i in range(N):
    ka, da = orb.detectAndCompute(pat[i, 0], None)
    kb, db = orb.detectAndCompute(pat[i, 1], None)
    h = None
    if da is not None and db is not None:
        m = sorted(bf.match(da, db), key=lambda x: x.distance)[:25]
        if len(m) >= 4:
            src = np.float32([ka[x.queryIdx].pt for x in m])
            dst = np.float32([kb[x.trainIdx].pt for x in m])
            h, _ = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
    if h is None:
        h, fallbacks = np.eye(3), fallbacks + 1
    d = cv2.perspectiveTransform(corners, np.linalg.inv(h)).reshape(-1, 2) - corners.reshape(-1, 2)
    errors.append(np.mean(np.linalg.norm(np.clip(d, -rho, rho) - off[i], axis=1)))
ms = (time.time() - start) * 1e3 / N
opencv = float(np.mean(errors))
ours = next(m for m in json.load(open(ours_json))["methods"] if m["name"] == "orb")
rel = (ours["mace"] - opencv) / opencv
print(json.dumps({"pairs": N, "opencv": cv2.__version__, "opencv_orb_mace": round(opencv, 3),
                  "opencv_median": round(float(np.median(errors)), 3), "opencv_fallbacks": fallbacks,
                  "opencv_ms_per_pair": round(ms, 2), "homnet_orb_mace": round(ours["mace"], 3),
                  "homnet_median": round(ours["median"], 3), "homnet_ms_per_pair": round(ours["ms_per_pair"], 2),
                  "relative_difference": round(rel, 4)}))
sys.exit(1 if rel > 0.15 else 0)
