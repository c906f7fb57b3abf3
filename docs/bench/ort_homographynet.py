#!/usr/bin/env python3
"""ONNX Runtime's batch-1 latency for HomographyNet (paper preset) on this machine, f32 and int8
(static QDQ, per-channel weights), to run beside `homnet bench infer` on the same machine, interleaved.
Prints JSON lines in the shape `homnet bench infer` uses (median of --reps).

    python3 docs/bench/ort_homographynet.py --threads 1 2 --reps 15

Calibration uses random uniform pairs: latency does not depend on the scales. Weights are random
(PyTorch's default init); the graph and its shapes are HomographyNet's.
"""
import argparse
import json
import os
import statistics
import sys
import tempfile
import time

import numpy as np
import onnxruntime as ort
import torch
from onnxruntime.quantization import CalibrationDataReader, QuantFormat, QuantType, quantize_static
from onnxruntime.quantization.shape_inference import quant_pre_process

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from torch_homographynet import net  # noqa: E402


class Calib(CalibrationDataReader):
    def __init__(self, n):
        rng = np.random.default_rng(0)
        self.items = iter([{"x": rng.random((1, 2, 128, 128), dtype=np.float32)} for _ in range(n)])

    def get_next(self):
        return next(self.items, None)


def bench(path, threads, reps):
    so = ort.SessionOptions()
    so.intra_op_num_threads = threads
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    s = ort.InferenceSession(path, so, providers=["CPUExecutionProvider"])
    x = np.random.default_rng(1).random((1, 2, 128, 128), dtype=np.float32)
    for _ in range(3):
        s.run(None, {"x": x})
    times = []
    for _ in range(reps):
        t = time.perf_counter()
        s.run(None, {"x": x})
        times.append((time.perf_counter() - t) * 1e3)
    return statistics.median(times)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--reps", type=int, default=15)
    ap.add_argument("--calib", type=int, default=16)
    a = ap.parse_args()
    torch.manual_seed(0)
    m = net().eval()
    d = tempfile.mkdtemp()
    f32 = os.path.join(d, "hn.onnx")
    pre = os.path.join(d, "hn.pre.onnx")
    i8 = os.path.join(d, "hn.int8.onnx")
    torch.onnx.export(m, torch.zeros(1, 2, 128, 128), f32, input_names=["x"], output_names=["y"],
                      opset_version=17, dynamo=False)
    quant_pre_process(f32, pre)
    quantize_static(pre, i8, Calib(a.calib), quant_format=QuantFormat.QDQ, per_channel=True,
                    activation_type=QuantType.QUInt8, weight_type=QuantType.QInt8)
    for threads in a.threads:
        for prec, path in [("f32", f32), ("int8", i8)]:
            ms = bench(path, threads, a.reps)
            print(json.dumps({"bench": "infer", "engine": "onnxruntime " + ort.__version__, "precision": prec,
                              "preset": "paper", "batch": 1, "threads": threads, "ms": round(ms, 3)}), flush=True)


if __name__ == "__main__":
    main()
