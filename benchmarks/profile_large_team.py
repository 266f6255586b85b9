"""Where a large TD-FALCON team's step goes: collecting (the acting readout, the env and TorchRL)
against the update (the target's readout, the resonance search and learn).

Loads a finished run folder, repeats each network's committed nodes ``--copies`` times (as
``bench_large_team.py`` does, so a 2,000-node team stands for the 10,000-15,000 of the Figs.
12-14 all-bearing run's second half), then steps ``--steps`` collector batches, each one env
step of every seed and agent and its learn. Wall-clock timers wrap the pieces (no profiler
overhead): ``FusionART.q_values`` inside the collector's policy call (acting) and inside the
update (the TD target's ``Q(s, ·)``, kept from acting, and ``Q(s', ·)``), and
``FusionART.learn``. The table gives each piece's ms per batch and share of the whole, for
each ``--copies``.

Run: ``python benchmarks/profile_large_team.py RUN [--copies 1 5 7] [--steps 40] [--patch-readout off|on|both]
[--out FILE]``,
with ``RUN`` a finished pursuit run folder (the fixture command is in ``bench_large_team.py``).
"""
from __future__ import annotations

import argparse
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import torch

from _machine import cpu_name, emit, load_average, time_calls  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from bench_large_team import inflate  # noqa: E402

from torchrl_falcon.trainers.trial_loop import Trainer

PIECES = ("acting readout", "env, collector and TorchRL", "target readouts", "resonance search and learn",
          "update, the rest")


def profile(run: Path, copies: int, steps: int, patch: bool = True) -> tuple[float, dict[str, float]]:
    """``(nodes per agent, {piece: ms per batch})`` of ``steps`` batches of ``run`` copied ``copies``x
    (``patch``: ``FusionART.patch_readout``)."""
    tmp = Path(tempfile.mkdtemp())
    trainer = None
    try:
        shutil.copytree(run, tmp / "run")
        trainer = Trainer.from_run(tmp / "run")
        net = trainer.learner.policy.net
        inflate(net, copies)
        net.patch_readout = patch
        it = iter(trainer.collector)
        for _ in range(2):  # warm-up: caches built at the new size
            trainer.learner.update(next(it))
        clock: dict[str, float] = {}
        where = {"now": "collect"}
        time_calls(clock, lambda: f"{where['now']} q_values", net, "q_values")
        time_calls(clock, lambda: f"{where['now']} learn", net, "learn")
        collect = update = 0.0
        for _ in range(steps):
            where["now"] = "collect"
            start = time.perf_counter()
            batch = next(it)
            mid = time.perf_counter()
            where["now"] = "update"
            trainer.learner.update(batch)
            collect, update = collect + mid - start, update + time.perf_counter() - mid
        nodes = net.num_committed.float().mean().item()
    finally:
        if trainer is not None:
            trainer.collector.shutdown()
        shutil.rmtree(tmp, ignore_errors=True)
    acting, target, learn = (clock.get(k, 0.0) for k in ("collect q_values", "update q_values", "update learn"))
    parts = dict(zip(PIECES, (acting, collect - acting, target, learn, update - target - learn), strict=True))
    return nodes, {k: 1e3 * v / steps for k, v in parts.items()}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("run", help="a finished TD-FALCON run folder (config.json and checkpoint/)")
    parser.add_argument("--copies", type=int, nargs="+", default=[1, 5, 7])
    parser.add_argument("--steps", type=int, default=40, help="collector batches timed per size")
    parser.add_argument("--patch-readout", choices=("off", "on", "both"), default="on",
                        help="FusionART.patch_readout (on: the default, used from its size); both: off, then on")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    args = parser.parse_args()
    if min(args.copies) < 1 or args.steps < 1:
        parser.error(f"--copies={args.copies} and --steps={args.steps} must be >= 1")
    if not (Path(args.run) / "checkpoint").is_dir():
        parser.error(f"{args.run!r} is not a run folder with a checkpoint")
    header = f"Machine: {cpu_name()}; {os.cpu_count()} cores; torch {torch.__version__}, 1 thread; {load_average()}"
    patches = {"off": [False], "on": [True], "both": [False, True]}[args.patch_readout]
    results = [(c, p, *profile(Path(args.run), c, args.steps, p)) for c in args.copies for p in patches]
    lines = [header, "", f"`{Path(args.run).name}` copied; {args.steps} batches per size, ms per batch (share).", "",
             "| copies | patch_readout | nodes per agent | total | " + " | ".join(PIECES) + " |",
             "|---:|---|---:|---:|" + "---:|" * len(PIECES)]
    for c, p, nodes, ms in results:
        total = sum(ms.values())
        lines.append(f"| {c} | {'on' if p else 'off'} | {nodes:,.0f} | {total:.1f} | "
                     + " | ".join(f"{ms[p]:.1f} ({100 * ms[p] / total:.0f}%)" for p in PIECES) + " |")
    emit("`python benchmarks/profile_large_team.py " + " ".join(sys.argv[1:]) + "`\n\n" + "\n".join(lines), args.out,
         "Where a large TD-FALCON team's step goes")


if __name__ == "__main__":
    main()
