"""A large TD-FALCON team's step, readout summed and by action group: two copies of one run, in turn.

The Figs. 12-14 all-bearing team grows to ~9,000 nodes per agent by trial 4,400 and ~17,000 by
10,000; no run folder that large is kept. This loads a finished run folder twice, repeats
each network's committed nodes ``--copies`` times in both (so a 2,000-node team holds 10,000;
the copies tie with their originals, which then win), sets ``FusionART.grouped_readout`` on
in one and off in the other, and trains both on from the checkpoint in blocks of ``--steps``
collector batches, in the order grouped / summed / summed / grouped / ... . The two
readouts pick the same nodes, so both follow one trajectory and each block of one side
replays the other's; a change of load on the machine hits both alike. The table gives the
mean ms per batch (one env step of every seed and agent, its learn included) of each side and
checks that both ended with the same nodes and weights.

Run: ``python benchmarks/bench_large_team.py RUN [--copies 5] [--steps 8] [--blocks 12] [--out FILE]``,
with ``RUN`` a finished pursuit run folder, e.g. ``torchrl-falcon train config=pursuit_all_bearing
env.move_order=predators_first trials=500 seeds=10 seed=0 window=100 threads=1 progress=false
out=runs/bench_allbearing_spec_500``.
"""
from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import torch

from _machine import cpu_name, emit, load_average  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from torchrl_falcon.trainers.trial_loop import Trainer


def inflate(net, copies: int) -> None:
    """Repeat each network's committed nodes ``copies`` times, in place (1: as they are)."""
    if copies == 1:
        return
    n = net.num_committed.clone()
    net._resize(int(n.max()) * copies + 2048)
    with torch.no_grad():
        for w in net.weights:
            for g, ng in enumerate(n.tolist()):
                w[g, ng:copies * ng] = w[g, :ng].repeat(copies - 1, 1)
    net.num_committed.copy_(n * copies)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", help="a finished TD-FALCON run folder (config.json and checkpoint/)")
    parser.add_argument("--copies", type=int, default=5)
    parser.add_argument("--steps", type=int, default=8, help="collector batches per block")
    parser.add_argument("--blocks", type=int, default=12, help="blocks of each side")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    args = parser.parse_args()
    for name in ("copies", "steps", "blocks"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}={getattr(args, name)} is too small")
    if not (Path(args.run) / "checkpoint").is_dir():
        parser.error(f"{args.run!r} is not a run folder with a checkpoint")
    tmp = Path(tempfile.mkdtemp())
    sides = {}
    try:
        for grouped in (True, False):
            shutil.copytree(args.run, tmp / str(grouped))
            trainer = Trainer.from_run(tmp / str(grouped))
            net = trainer.learner.policy.net
            before = net.num_committed.float().mean().item()
            inflate(net, args.copies)
            net.grouped_readout = grouped
            it = iter(trainer.collector)
            for _ in range(2):  # warm-up: caches built at the new size
                trainer.learner.update(next(it))
            sides[grouped] = (trainer, it)
        total, count = {True: 0.0, False: 0.0}, {True: 0, False: 0}
        for block in range(2 * args.blocks):
            grouped = block % 4 in (0, 3)
            trainer, it = sides[grouped]
            start = time.perf_counter()
            for _ in range(args.steps):
                trainer.learner.update(next(it))
            total[grouped] += time.perf_counter() - start
            count[grouped] += args.steps
        nets = [sides[g][0].learner.policy.net for g in (True, False)]
        after = nets[0].num_committed.float().mean().item()
        same = torch.equal(nets[0].num_committed, nets[1].num_committed) and all(
            torch.equal(a, b) for a, b in zip(nets[0].weights, nets[1].weights, strict=True))
        for trainer, _ in sides.values():
            trainer.collector.shutdown()
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    summed, grouped = (1e3 * total[k] / count[k] for k in (False, True))
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; torch {torch.__version__}, 1 thread; {load_average()}",
             "", f"`{Path(args.run).name}`: {before:,.0f} nodes per agent copied {args.copies}x, {after:,.0f} after "
             f"the blocks; {args.blocks} blocks of {args.steps} batches each side, in turn; same nodes and weights "
             f"at the end: {'yes' if same else 'NO'}.", "",
             "| readout | ms per batch | speed-up |", "|---|---:|---:|",
             f"| summed `[G, A, N]` | {summed:.1f} | 1.00x |",
             f"| by action group | {grouped:.1f} | {summed / grouped:.2f}x |"]
    emit("`python benchmarks/bench_large_team.py " + " ".join(os.sys.argv[1:]) + "`\n\n" + "\n".join(lines), args.out,
         "A 10,000-node team's step: the readout summed and by action group")


if __name__ == "__main__":
    main()
