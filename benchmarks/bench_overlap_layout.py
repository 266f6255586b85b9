"""The binary state overlap ``|x ∧ w_j|`` as a matrix product, by template layout, side by side in one run.

``FusionART`` takes 0/1 overlaps as one product of the queries with the templates
(``binary_matmul``). This compares the layouts and ways that product can read the templates,
for G = 80 networks (8 predators × 10 seeds) and one query each, as a step of the Figs. 12-14
runs reads them (80 dims for the all-bearing state, 33 for CAT; the first table's queries
have half their dims ones, the states have fewer, see the second table):

* ``x @ w^T`` (nodes-first view): the product against the ``[G, N, D]`` weights, transposed
  as a view (what ``FusionART`` did before it cached its templates dims-first);
* ``x @ wt`` (dims-first): against a ``[G, D, capacity]`` copy sliced to N nodes, as
  ``FusionART._overlaps`` reads it now;
* for a subset of S networks (the networks whose trial began anew, read alone):
  ``index_select`` of their dims-first templates then one product, against one product per
  network on the templates in place; the last column names the one ``FusionART._overlaps``
  takes (it copies where ``D · N <= _COPY_SUBSET_BELOW``).

A second table times ``FusionART._overlaps`` on sparse 0/1 queries (10 ones in the CAT
state's 33 dims, 16 in the all-bearing state's 80) with ``bag_overlaps`` off and on: on, it
sums the templates' rows at the query's ones (``_bag_overlaps``) where that reads at most
half of what the product reads.

Every way gives the same values (each is an exact count of ones); the tables check that, and
time each as the best of 5 repeats.

Run: ``python benchmarks/bench_overlap_layout.py [--out docs/results/bench_overlap_layout.md]``.
"""
from __future__ import annotations

import argparse
import os
import time

import torch

from _machine import cpu_name, load_average  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from torchrl_falcon.modules import FusionART
from torchrl_falcon.modules.fusion_art import _COPY_SUBSET_BELOW

G = 80


def best_ms(fn, repeats: int = 5) -> tuple[float, torch.Tensor]:
    out = fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - start)
    return 1e3 * min(times), out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    parser.add_argument("--nodes", type=int, nargs="*", default=[100, 300, 600, 2000, 9000])
    parser.add_argument("--dims", type=int, nargs="*", default=[33, 80])
    args = parser.parse_args()
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; torch {torch.__version__}, 1 thread; {load_average()}",
             "", "| dims | nodes per network | x @ w^T view ms | x @ wt dims-first ms | speed-up | subset S | "
             "index_select + product ms | per network in place ms | copy ÷ in place | same values | FusionART takes |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for D, N in [(D, N) for D in args.dims for N in args.nodes]:
        cap = 1 << (N - 1).bit_length()  # capacity doubles as the network grows
        w = torch.ones(G, cap, D)
        w[:, :N] = (torch.rand(G, N, D, generator=gen) < 0.5).float()
        wt = w.transpose(1, 2).contiguous()
        x = (torch.rand(G, 1, D, generator=gen) < 0.5).float()
        view_ms, ref = best_ms(lambda: torch.matmul(x, w[:, :N].transpose(-1, -2)))
        first_ms, got = best_ms(lambda: torch.matmul(x, wt[:, :, :N]))
        same = torch.equal(ref, got)
        for S in (8, 24):
            nets = torch.arange(0, G, G // S)[:S]
            copy_ms, a = best_ms(lambda: torch.matmul(x[nets], wt[:, :, :N].index_select(0, nets)))
            loop_ms, b = best_ms(lambda: torch.stack([torch.matmul(x[g], wt[g, :, :N]) for g in nets.tolist()]))
            ok = same and torch.equal(a, ref[nets]) and torch.equal(b, ref[nets])
            takes = "copy" if D * N <= _COPY_SUBSET_BELOW else "in place"
            lines.append(f"| {D} | {N:,} | {view_ms:.2f} | {first_ms:.2f} | {view_ms / first_ms:.2f}x | {S} | {copy_ms:.2f} "
                         f"| {loop_ms:.2f} | {copy_ms / loop_ms:.2f}x | {'yes' if ok else 'NO'} | {takes} |")
    lines += ["", "Sparse queries (the pursuit states' ones), `FusionART._overlaps` with `bag_overlaps` off "
              "(the product) and on (sums of template rows where `_bag_overlaps` takes them):", "",
              "| dims | ones | nodes per network | networks read | product ms | with row sums ms | speed-up | "
              "row sums taken | same values |", "|---:|---:|---:|---:|---:|---:|---:|---|---|"]
    for (D, ones), N in [(d, N) for d in ((33, 10), (80, 16)) for N in args.nodes]:
        cap = 1 << N.bit_length()
        net = FusionART((D, 9), 0.1, 1.0, (0.5, 0.5), 0.5, num_networks=G, initial_capacity=cap)
        net.weights_0[:, :N] = (torch.rand(G, N, D, generator=gen) < 0.5).float()
        x = torch.zeros(G, 1, D).scatter_(2, torch.rand(G, 1, D, generator=gen).argsort(-1)[..., :ones], 1.0)
        for nets in (None, torch.arange(0, G, G // 8)[:8]):
            q = x if nets is None else x[nets]
            times, outs = [], []
            for flag in (False, True):
                net.bag_overlaps = flag
                ms, out = best_ms(lambda: net._overlaps(0, q, N, nets))
                times.append(ms)
                outs.append(out)
            taken = net._bag_overlaps(net._weights_t(0, N), q, N, nets) is not None
            lines.append(f"| {D} | {ones} | {N:,} | {G if nets is None else len(nets)} | {times[0]:.2f} | "
                         f"{times[1]:.2f} | {times[0] / times[1]:.2f}x | {'yes' if taken else 'no'} | "
                         f"{'yes' if torch.equal(*outs) else 'NO'} |")
    table = "\n".join(lines)
    print(table)
    if args.out:
        with open(args.out, "w") as f:
            f.write("# The binary state overlap by template layout\n\n"
                    "`python benchmarks/bench_overlap_layout.py --out docs/results/bench_overlap_layout.md`\n\n"
                    f"{table}\n")


if __name__ == "__main__":
    main()
