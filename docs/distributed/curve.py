#!/usr/bin/env python3
"""The batch-norm comparison of docs/distributed.md from three runs' metrics.jsonl:
mean loss per 50 iterations and validation MACE every 100, side by side.
Usage: curve.py ONE.jsonl TWO_SYNC.jsonl TWO_LOCAL.jsonl"""
import json
import sys

names = ["1 process, batch 32", "2 ranks x 16, whole-batch BN", "2 ranks x 16, per-rank BN (--local-bn)"]
runs = [[json.loads(l) for l in open(p)] for p in sys.argv[1:4]]
print("| iterations | " + " | ".join(f"{n}: loss" for n in names) + " |")
print("|---|" + "---:|" * len(names))
for lo in range(0, len(runs[0]), 50):
    cells = [sum(r["loss"] for r in run[lo:lo + 50]) / len(run[lo:lo + 50]) for run in runs]
    print(f"| {lo + 1}-{lo + 50} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
print()
print("| iteration | " + " | ".join(f"{n}: validation MACE (px)" for n in names) + " |")
print("|---:|" + "---:|" * len(names))
for it in sorted({r["iteration"] for r in runs[0] if "val_mace" in r}):
    cells = [next(r["val_mace"] for r in run if r["iteration"] == it) for run in runs]
    print(f"| {it} | " + " | ".join(f"{c:.2f}" for c in cells) + " |")
print()
for n, run in zip(names, runs):
    last = run[-1]
    print(f"{n}: {last['samples_per_s']} samples/s, {last['time_s']} s" +
          (f", {last['exchange_s']} s exchanging" if "exchange_s" in last else ""))
