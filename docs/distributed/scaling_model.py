#!/usr/bin/env python3
"""Expected samples/s of data-parallel `homnet train` on N machines (docs/distributed.md).

Model of one step at global batch B over N machines (one rank per machine, 2 threads each):
    t = B / (N * s)                      compute: each machine trains B/N pairs at s samples/s
      + 2 * bytes / bw                   the gradient sum: the chain sends the vector once,
                                         the broadcast delivers it once (both pipelined)
      + m * (N - 1 + log2 N) * lat       latency: m small sums per step (16 batch-norm sums,
                                         the stop flag), each N - 1 chain hops and a
                                         log2 N-deep broadcast
Compute and exchange do not overlap (homnet sums after the backward pass). Per-rank batches
of B/N are assumed to train at the same samples/s as larger ones (optimistic for B/N < 8).
"""
import math

B = 64
SMALL_SUMS = 17
PRESETS = {
    # preset: (parameters, samples/s of one 2-core machine at 2 threads, measured in docs/distributed.md)
    "compact": (1_410_000, float(__import__("sys").argv[1]) if len(__import__("sys").argv) > 1 else 69.8),
    "paper": (34_200_000, float(__import__("sys").argv[2]) if len(__import__("sys").argv) > 2 else 8.18),
}
LINKS = {"1 Gbit/s": (117e6, 50e-6), "10 Gbit/s": (1170e6, 15e-6)}

print(f"global batch {B}; one 2-core machine per rank; links: " +
      ", ".join(f"{k} = {bw / 1e6:.0f} MB/s, {lat * 1e6:.0f} us" for k, (bw, lat) in LINKS.items()))
for name, (params, s) in PRESETS.items():
    nbytes = params * 4
    print(f"\n{name}: {params / 1e6:.2f} M parameters, {nbytes / 1e6:.1f} MB per sum, one machine {s:.2f} samples/s")
    print("| machines | " + " | ".join(f"{k}: samples/s (exchange share)" for k in LINKS) + " |")
    print("|---:|" + "---:|" * len(LINKS))
    for n in [1, 2, 4, 8, 16]:
        cells = []
        for bw, lat in LINKS.values():
            compute = B / (n * s)
            exchange = 0.0 if n == 1 else 2 * nbytes / bw + SMALL_SUMS * (n - 1 + math.log2(n)) * lat
            t = compute + exchange
            cells.append(f"{B / t:.1f} ({100 * exchange / t:.0f}%)")
        print(f"| {n} | " + " | ".join(cells) + " |")
