"""The readout's pick of the first largest node: ``argmax(-1)`` against ``max(-1).indices``, side by side in one run.

``FusionART`` picks each action's winning node from its ``[G, (M,) A, N]`` choice values, and
learn picks the first resonant node from ``[G, N]``. Both functions are documented to return
the first of tied maxima; this checks that they agree on values with many ties and ``-inf``
rows, and times each (best of 20 repeats) for G = 80 networks and A = 9 actions, with
``amax`` (the values alone) for scale.

Run: ``python benchmarks/bench_first_max.py [--out docs/results/bench_first_max.md]``.
"""
from __future__ import annotations

import argparse
import os

import torch

from _machine import best_ms, cpu_name, emit, load_average  # noqa: E402  (benchmarks/ is on sys.path when run as a script)


#: timed calls per measurement (the fastest is kept)
REPEATS = 20


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    parser.add_argument("--nodes", type=int, nargs="*", default=[220, 2000, 9000])
    args = parser.parse_args()
    if any(n < 1 for n in args.nodes):
        parser.error(f"--nodes={args.nodes} must all be >= 1")
    torch.set_num_threads(1)
    gen = torch.Generator().manual_seed(0)
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; torch {torch.__version__}, 1 thread; {load_average()}",
             "", "| shape | argmax ms | max indices ms | speed-up | amax ms | same indices |",
             "|---|---:|---:|---:|---:|---|"]
    for shape in [s for n in args.nodes for s in ((80, 9, n), (80, n))]:
        t = (torch.rand(*shape, generator=gen) * 64).round() / 64  # many ties
        t.view(-1, shape[-1])[::7, : shape[-1] // 2] = float("-inf")
        t.view(-1, shape[-1])[3] = float("-inf")  # a row of -inf only
        same = torch.equal(t.argmax(-1), t.max(-1).indices)
        a, m = best_ms(lambda: t.argmax(-1), REPEATS), best_ms(lambda: t.max(-1).indices, REPEATS)
        am = best_ms(lambda: t.amax(-1), REPEATS)
        lines.append(f"| {list(shape)} | {a:.3f} | {m:.3f} | {a / m:.2f}x | {am:.3f} | "
                     f"{'yes' if same else 'NO'} |")
    emit("`python benchmarks/bench_first_max.py --out docs/results/bench_first_max.md`\n\n" + "\n".join(lines),
         args.out, "The first largest node: argmax against max")


if __name__ == "__main__":
    main()
