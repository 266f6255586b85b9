"""The readout's competition summed and by action group, and the value overlap, side by side in one run.

``FusionART`` picks, for each action, the first node of highest choice. Summed, that is one
``[G, A, N]`` sum of the other channels' choice and the action terms, then its max
(``grouped_readout=False``); by action group it is a max over each action's own nodes, the
first largest of the rest and the uncommitted node
(:mod:`~torchrl_falcon.modules.fusion_art_groups`, the default). The first table times
``FusionART.action_winners`` both ways for G = 80 networks (8 predators × 10 seeds) of N
committed nodes, all-bearing sized (80 state dims, A = 9 actions), the templates inserted
directly (sparse 0/1 states, one-hot actions), one 0/1 query with 16 ones whose overlaps are
cached (as the acting step finds them), and checks that the winners are equal. The grouped
side runs at every size here (``_GROUPED_ABOVE`` set to 0), so the table shows where it pays:
``FusionART`` uses it from ``S · A · rows >= _GROUPED_ABOVE``.

The second table times the value channel's overlap ``|x ∧ w_j|`` over ``D = 2`` in learn's
resonance search: the minimum then a sum over the last dim, against the sum of the two minima
(``fusion_art._overlap``, the same values: one addition either way).

Each time is the best of 10 repeats. Run:
``python benchmarks/bench_readout_groups.py [--out docs/results/bench_readout_groups.md]``.
"""
from __future__ import annotations

import argparse
import os

import torch

from _machine import best_ms, cpu_name, emit, load_average  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

import torchrl_falcon.modules.fusion_art as fusion_art
from torchrl_falcon.modules import FusionART
from torchrl_falcon.modules.fusion_art import _overlap

G, D, A = 80, 80, 9


#: timed calls per measurement (the fastest is kept)
REPEATS = 10


def network(n: int, gen: torch.Generator) -> FusionART:
    """80 networks of ``n`` committed nodes each, inserted directly."""
    net = FusionART((D, A, 2), 0.001, 1.0, (0.5, 0.5, 0.0), (0.9, 0.9, 0.9), num_networks=G,
                    initial_capacity=n + 64)
    with torch.no_grad():
        net.weights_0[:, :n] = (torch.rand(G, n, D, generator=gen) < 0.2).float()
        net.weights_1[:, :n] = torch.nn.functional.one_hot(torch.randint(0, A, (G, n), generator=gen), A).float()
        q = torch.rand(G, n, 1, generator=gen)
        net.weights_2[:, :n] = torch.cat((q, 1 - q), -1)
    net.num_committed.fill_(n)
    return net


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    parser.add_argument("--nodes", type=int, nargs="*", default=[220, 500, 1000, 2000, 10000])
    args = parser.parse_args()
    if any(n < 1 for n in args.nodes):
        parser.error(f"--nodes={args.nodes} must all be >= 1")
    torch.set_num_threads(1)
    fusion_art._GROUPED_ABOVE = 0  # the grouped side at every size
    gen = torch.Generator().manual_seed(0)
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; torch {torch.__version__}, 1 thread; {load_average()}",
             "", f"Readout winners, {G} networks × N nodes, {D} state dims, {A} actions:", "",
             "| nodes | summed ms | grouped ms | speed-up | same winners |", "|---:|---:|---:|---:|---|"]
    for n in args.nodes:
        net = network(n, gen)
        x = torch.zeros(G, D)
        x.scatter_(1, torch.rand(G, D, generator=gen).argsort(-1)[:, :16], 1.0)
        times, winners = {}, {}
        for grouped in (False, True):
            net.grouped_readout = grouped

            def read():
                net._winners_cache = None  # the winners anew; the state overlaps stay cached
                return net.action_winners([x, None, None])
            winners[grouped] = read()
            times[grouped] = best_ms(read, REPEATS)
        same = torch.equal(winners[False], winners[True])
        lines.append(f"| {n:,} | {times[False]:.2f} | {times[True]:.2f} | {times[False] / times[True]:.2f}x | "
                     f"{'yes' if same else 'NO'} |")
    lines += ["", f"Value-channel overlap in learn, [{G}, 1, N, 2]:", "",
              "| nodes | min then sum ms | two minima added ms | speed-up | same values |", "|---:|---:|---:|---:|---|"]
    for n in args.nodes:
        w = torch.rand(G, 2 * n, 2, generator=gen)[:, :n]  # a slice of the capacity, as learn reads it
        x = torch.rand(G, 1, 2, generator=gen)
        summed = lambda: torch.minimum(x[:, :, None, :], w[:, None]).sum(-1)  # noqa: E731
        split = lambda: _overlap(x, w)  # noqa: E731
        a, b = best_ms(summed, REPEATS), best_ms(split, REPEATS)
        same = torch.equal(summed(), split())
        lines.append(f"| {n:,} | {a:.3f} | {b:.3f} | {a / b:.2f}x | {'yes' if same else 'NO'} |")
    emit("`python benchmarks/bench_readout_groups.py --out docs/results/bench_readout_groups.md`\n\n"
         + "\n".join(lines), args.out, "The readout's competition by action group; the value overlap")


if __name__ == "__main__":
    main()
