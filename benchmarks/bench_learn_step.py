"""The learn step with and without the read of ``Q(s', ·)`` where it plays no part, end to end.

Under Q-learning with ``reward_as_target`` (the lab set's immediate rule, ``Q_new = r``) or
``td_discount = 0`` (the ``rays_*`` sets' sample-mean ``Q = r``), ``γ · max Q(s', ·)`` does not
enter the update. :class:`~torchrl_falcon.modules.TDFalconPolicy` then reads only ``Q(s, ·)``,
whose winners the acting step already found (``TDFalconPolicy.skip_unused_next``). This
benchmark trains the same experiment twice in one process with the read (``skip_unused_next
= False``, a ``[G, 2, A]`` readout per learn step) and without it, in the order read / skip /
skip / read so that a change of load on a shared machine hits both sides alike, and prints
the faster of the two times of each side, the agent-steps/s and whether every logged metric
except the timings is identical (it must be: the skipped read changes no value).

Run: ``python benchmarks/bench_learn_step.py [--quick] [--out docs/results/bench_learn_step.md]``.
"""
from __future__ import annotations

import argparse
import os
import tempfile

import torch

from _machine import cpu_name, emit  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from bench_turns import fresh, paired  # noqa: E402

from torchrl_falcon.trainers.sweep import minefield_params

#: (label, named config, overrides, trials, quick trials)
CASES = [
    ("minefield 16×16, 4 AV, `rays_near`, immediate (γ 0)", "minefield_immediate",
     minefield_params("rays_near", "immediate") + ["agents=4"], 150, 10),
    ("minefield 16×16, 4 AV, lab set, immediate (`reward_as_target`)", "minefield_immediate",
     minefield_params("lab", "immediate") + ["agents=4"], 150, 10),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a few trials per case")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; CPU, 1 thread per run; torch {torch.__version__}",
             "", "| experiment (10 seeds) | trials | nodes/agent at the end | read Q(s', ·): s | skip it: s "
             "| speed-up | agent-steps/s (read / skip) | metrics identical (4 runs) |",
             "|---|---:|---:|---:|---:|---:|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, config, overrides, trials, quick) in enumerate(CASES):
            n = quick if args.quick else trials
            w_read, s_read, w_skip, s_skip, diff = paired(
                lambda tag: fresh(config, overrides, n, os.path.join(tmp, f"{i}_{tag}")), "skip_unused_next", False, True)
            lines.append(f"| {label} | {n} | {s_skip['nodes']:.0f} | {w_read:.1f} | {w_skip:.1f} "
                         f"| {w_read / w_skip:.2f}x | {s_read['agent_steps_per_s']:,.0f} / "
                         f"{s_skip['agent_steps_per_s']:,.0f} | {'yes' if diff == 0 else 'NO'} |")
            print(lines[-1], flush=True)
    lines += ["", "Wall time is the whole `Trainer.train()` (env, collector, learner, logging), the faster of two "
              "runs per side, each run alone in this process; other processes may share the machine."]
    emit("\n".join(lines), args.out, "The learn step without the unused read of Q(s', ·) (`benchmarks/bench_learn_step.py`)")


if __name__ == "__main__":
    main()
