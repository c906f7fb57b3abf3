#!/usr/bin/env python3
"""Independent check of the label direction of a homnet data set with OpenCV: ORB + RANSAC on
each pair (patch A -> patch B), compared with the label read both ways. Only the right reading
gives a low corner error (DESIGN.md: about 11-12 px right, about 96 px inverted).

    python3 docs/checks/orb_direction_opencv.py pairs.safetensors [max_pairs]
"""
import json
import struct
import sys

import cv2
import numpy as np

path = sys.argv[1]
limit = int(sys.argv[2]) if len(sys.argv) > 2 else 500
with open(path, "rb") as f:
    n = struct.unpack("<Q", f.read(8))[0]
    header = json.loads(f.read(n))
    data = f.read()
N, _, P, _ = header["patches"]["shape"]
pat = np.frombuffer(data, np.uint8, count=N * 2 * P * P).reshape(N, 2, P, P)
o0, o1 = header["offsets"]["data_offsets"]
off = np.frombuffer(data[o0:o1], np.float32).reshape(N, 4, 2)
corners = np.array([[0, 0], [P, 0], [P, P], [0, P]], np.float32)
orb = cv2.ORB_create()
bf = cv2.BFMatcher(cv2.NORM_HAMMING, crossCheck=True)
err_right, err_inverted = [], []
for i in range(min(N, limit)):
    ka, da = orb.detectAndCompute(pat[i, 0], None)
    kb, db = orb.detectAndCompute(pat[i, 1], None)
    h = None
    if da is not None and db is not None and len(ka) >= 4 and len(kb) >= 4:
        m = sorted(bf.match(da, db), key=lambda x: x.distance)[:25]
        if len(m) >= 4:
            src = np.float32([ka[x.queryIdx].pt for x in m])
            dst = np.float32([kb[x.trainIdx].pt for x in m])
            h, _ = cv2.findHomography(src, dst, cv2.RANSAC, 3.0)
    if h is None:
        h = np.eye(3)
    # ORB finds A -> B. As documented, the label d satisfies H_b_to_a(c) = c + d, so the
    # estimated offsets are inverse(h)(c) - c. Read the other way, they would be h(c) - c.
    # Offsets are clipped to [-rho, rho] = [-P/4, P/4] as in the paper's protocol.
    rho = P / 4
    d_doc = np.clip(cv2.perspectiveTransform(corners.reshape(-1, 1, 2), np.linalg.inv(h)).reshape(-1, 2) - corners, -rho, rho)
    d_inv = np.clip(cv2.perspectiveTransform(corners.reshape(-1, 1, 2), h).reshape(-1, 2) - corners, -rho, rho)
    err_right.append(np.mean(np.linalg.norm(d_doc - off[i], axis=1)))
    err_inverted.append(np.mean(np.linalg.norm(d_inv - off[i], axis=1)))
print(json.dumps({"pairs": len(err_right), "orb_mace_label_as_documented": float(np.mean(err_right)),
                  "orb_mace_label_inverted": float(np.mean(err_inverted)),
                  "identity_mace": float(np.mean(np.linalg.norm(off[: len(err_right)], axis=2))), "opencv": cv2.__version__}))
