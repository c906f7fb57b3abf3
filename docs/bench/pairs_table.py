#!/usr/bin/env python3
"""The markdown table of a docs/bench/vs_opencv.sh output file: per thread count and method, the
median over rounds of the time per pair (range in brackets), the corner error on the pairs, and
per round the OpenCV methods' time over the method's (the median of those ratios, and their range).

    python3 docs/bench/pairs_table.py docs/bench/vs-opencv-DATE.txt
"""
import json
import statistics
import sys
from collections import defaultdict


def main():
    rows = defaultdict(list)  # (threads, method) -> [(round, ms, error)]
    cpu = set()
    pairs = set()
    rnd = 0
    for line in open(sys.argv[1]):
        if line.startswith("# round"):
            rnd = int(line.split()[2].rstrip(","))
            continue
        if not line.startswith("{"):
            continue
        d = json.loads(line)
        cpu.add(d.get("cpu_id", "?"))
        if d.get("bench") == "pairs":
            rows[(d["threads"], d["method"])].append((rnd, d["ms_per_pair"], d["corner_error_px"]))
            pairs.add(d["pairs"])
    print(f"CPU {', '.join(sorted(cpu))}; {', '.join(map(str, sorted(pairs)))} pairs per round\n")
    print("| threads | method | ms per pair, median (range) | corner error (px) | OpenCV ORB / it, per round | OpenCV SIFT / it, per round |")
    print("|---:|---|---:|---:|---:|---:|")
    for t in sorted({t for t, _ in rows}):
        peer = {m: dict((r, ms) for r, ms, _ in rows[(t, m)]) for m in ("opencv-orb", "opencv-sift")}
        for (tt, m), v in rows.items():
            if tt != t:
                continue
            ms = [x[1] for x in v]
            cell = f"{statistics.median(ms):.2f} ({min(ms):.2f}-{max(ms):.2f})"
            ratios = []
            for p in ("opencv-orb", "opencv-sift"):
                rs = [peer[p][r] / x for r, x, _ in v if r in peer[p] and x > 0]
                ratios.append(f"{statistics.median(rs):.2f}x ({min(rs):.2f}-{max(rs):.2f})" if rs else "-")
            print(f"| {t} | {m} | {cell} | {v[-1][2]:.2f} | {ratios[0]} | {ratios[1]} |")


if __name__ == "__main__":
    main()
