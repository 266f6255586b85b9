"""What the readout and part-vigilance switches cost per agent-step, side by side in one run.

The minefield's best single-vehicle set adds ``readout_action_vigilance`` and a vigilance of
its own for each mine-sonar ray (0.6) and for the bearing one-hot (1.0) to the lab set
(``docs/results/minefield.md``). This measures what each costs per agent-step, with
the node count held fixed, against the plain lab-style FusionART:

* ``plain``: match tracking and the overwrite rule, as the ``lab`` set;
* ``+ readout_action_vigilance``;
* ``+ part_vigilance`` (5 rays at 0.6, the bearing at 1.0) with ``readout_action_vigilance``.

One agent-step is ``FusionART.q_values`` for one state (all actions) plus one
``FusionART.learn``, for G networks at once (G = 10: one vehicle × 10 seeds; G = 40: four
vehicles × 10 seeds), on N committed nodes inserted directly (random templates, capped at N
so that timing does not grow them), divided by G, the best of 3 timings. The states rotate
over 8 inputs, so the part-match cache of the last 3 queries mostly misses, as in training
where the state changes every step. The templates are random boxes, not a trained network's: the resonance
search may scan more (or fewer) candidates than in training, so the table is the cost of
the mechanics at a given node count, not a training throughput (a training run's wall time
also grows with the node count, which these switches raise: see the minefield README).

Run: ``python benchmarks/bench_part_vigilance.py [--quick] [--threads 1] [--out docs/results/bench_part_vigilance.md]``.
"""
from __future__ import annotations

import argparse
import os

import torch

from _machine import cpu_name  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from bench_falcon import agent_step, filled_net, timeit  # noqa: E402

LAB = dict(alpha=0.1, beta=1.0, gamma=(0.5, 0.5, 0.0), rho=(0.2, 0.2, 0.5), match_tracking=True,
           overwrite_on_state_match=True, uncommitted_value=0.0)
# the state layout of bench_falcon.random_state: 10 sonar values (5 mine, 5 vehicle), their complements, 8 bearing dims
RAYS = [((i, 10 + i), 0.6) for i in range(5)]
BEARING = [(tuple(range(20, 28)), 1.0)]
CASES = {
    "plain (lab)": {},
    "+ readout_action_vigilance": dict(readout_action_vigilance=True),
    "+ part_vigilance (rays 0.6, bearing 1.0) + readout_action_vigilance":
        dict(readout_action_vigilance=True, part_vigilance=RAYS + BEARING),
}


def agent_step_us(G: int, N: int, repeats: int = 3, **switches) -> float:
    """The best of ``repeats`` timings (a shared machine's noise only adds time)."""
    step = agent_step(filled_net(G, N, "cpu", params=LAB, **switches), G, "cpu")
    return min(timeit(step) for _ in range(repeats)) / G * 1e6


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="one node count")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    nodes = (1000,) if args.quick else (500, 1000, 2000)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    names = list(CASES)
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; CPU, {args.threads} threads; torch "
             f"{torch.__version__}; load average {load:.1f} at the start", "",
             "| G | nodes | " + " | ".join(f"{n} µs/agent-step" for n in names) + " | parts cost (× plain) |",
             "|---|---|" + "---|" * len(names) + "---|"]
    for G in (10, 40):
        for N in nodes:
            t = [agent_step_us(G, N, **CASES[n]) for n in names]
            lines.append(f"| {G} | {N} | " + " | ".join(f"{x:.1f}" for x in t) + f" | {t[-1] / t[0]:.2f} |")
            print(lines[-1], flush=True)
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write("# Readout and part-vigilance cost (`benchmarks/bench_part_vigilance.py`)\n\n" + text + "\n")


if __name__ == "__main__":
    main()
