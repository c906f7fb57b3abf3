#!/usr/bin/env python3
"""PyTorch's figures for HomographyNet on this machine, to compare with `homnet bench engine`
on the same machine, interleaved: a training step at batch 64 (SGD momentum, MSE on the regression head),
NCHW and channels_last, and batch-1 inference. Prints JSON lines (median of --reps).

    python3 docs/bench/torch_homographynet.py --threads 2 --reps 3
"""
import argparse
import json
import statistics
import time

import torch
import torch.nn as nn


def net():
    layers, cin = [], 2
    for i, c in enumerate([64, 64, 64, 64, 128, 128, 128, 128]):
        layers += [nn.Conv2d(cin, c, 3, padding=1, bias=False), nn.BatchNorm2d(c), nn.ReLU(inplace=True)]
        if i in (1, 3, 5):
            layers.append(nn.MaxPool2d(2))
        cin = c
    layers += [nn.Dropout(0.5), nn.Flatten(), nn.Linear(128 * 16 * 16, 1024), nn.ReLU(inplace=True),
               nn.Dropout(0.5), nn.Linear(1024, 8)]
    return nn.Sequential(*layers)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--reps", type=int, default=3)
    ap.add_argument("--batch", type=int, default=64)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    torch.manual_seed(0)
    for layout in ["nchw", "channels_last"]:
        m = net()
        fmt = torch.channels_last if layout == "channels_last" else torch.contiguous_format
        m = m.to(memory_format=fmt)
        opt = torch.optim.SGD(m.parameters(), lr=0.005, momentum=0.9)
        x = torch.rand(a.batch, 2, 128, 128).to(memory_format=fmt)
        y = torch.randn(a.batch, 8)
        times = []
        for r in range(a.reps + 1):
            t = time.perf_counter()
            opt.zero_grad()
            loss = nn.functional.mse_loss(m(x), y)
            loss.backward()
            opt.step()
            if r:
                times.append(time.perf_counter() - t)
        step = statistics.median(times)
        print(json.dumps({"bench": "torch_train_step", "layout": layout, "batch": a.batch, "threads": a.threads,
                          "step_s": round(step, 3), "samples_per_s": round(a.batch / step, 2),
                          "torch": torch.__version__}), flush=True)
        m.eval()
        xi = torch.rand(1, 2, 128, 128).to(memory_format=fmt)
        with torch.no_grad():
            m(xi)
            ts = []
            for _ in range(2 * a.reps + 1):
                t = time.perf_counter()
                m(xi)
                ts.append(time.perf_counter() - t)
        print(json.dumps({"bench": "torch_infer", "layout": layout, "batch": 1, "threads": a.threads,
                          "ms": round(1e3 * statistics.median(ts), 2)}), flush=True)


if __name__ == "__main__":
    main()
