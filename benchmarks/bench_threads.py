"""Torch intra-op threads for a small-batch run: 1 thread against torch's default, end to end.

The learners' tensors are small (10 seeds × a few hundred nodes), so a run is bound by op
overhead, not by arithmetic, and a second intra-op thread has little to share. When another
process holds a core, each op also waits for that thread. This benchmark trains the same
command with ``threads=1`` and ``threads=0`` (torch's default: one per core), in the order
1 / default / default / 1 so that a change of load hits both alike, and prints the faster
time of each and the load average before the runs: run it alone, and beside a training run,
to see both cases. Every logged metric is compared too (threads change the order of no
reduction these runs depend on, so they must match).

Run: ``python benchmarks/bench_threads.py [--trials 20] [--out docs/results/bench_threads.md]``.
"""
from __future__ import annotations

import os
import tempfile

import torch

from _machine import cpu_name, emit, load_average, trials_parser  # noqa: E402  (benchmarks/ on sys.path)
from bench_turns import alternate, train_timed  # noqa: E402

from torchrl_falcon.trainers.config import apply_overrides, load_config
from torchrl_falcon.trainers.trial_loop import Trainer

#: the non-cooperative turns command of docs/results/pursuit.md (fast decay)
COMMAND = ["learner.params=pursuit", "learner.complement_dims=none", "learner.value_learning=replace",
           "learner.epsilon_decay=0.002", "learner.rho=0.95,0.9,0.9", "env.move_order=turns",
           "env.prey_policy=stationary", "env.num_predators=8", "env.capture_neighbours=8",
           "learner.td_learning_schedule=visits", "learner.td_learning_rate=0.05",
           "learner.part_vigilance=sonar[*]:1.0,prey_bearing:1.0,distance_bins:1.0",
           "learner.readout_action_vigilance=true", "learner.readout_part_fallback=true",
           "learner.readout_fallback_keep=sonar[@?],prey_bearing,distance_bins", "env.distance_bins=4"]


def run(threads: int, trials: int, out: str) -> tuple[float, dict, list]:
    """:func:`~bench_turns.train_timed` of the command with ``trainer.threads=threads``."""
    default = torch.get_num_threads()
    cfg = apply_overrides(load_config("pursuit_non_cooperative"), COMMAND + [
        f"trials={trials}", f"window={trials}", "seeds=10", "seed=0", f"threads={threads}", "progress=false",
        "logging.figures=false", f"out={out}"])
    try:
        return train_timed(Trainer(cfg))
    finally:
        torch.set_num_threads(default)  # the trainer sets it for the process


def main() -> None:
    args = trials_parser(__doc__, 20).parse_args()
    default = torch.get_num_threads()
    load = load_average()
    with tempfile.TemporaryDirectory() as tmp:  # in the order 1 / default / default / 1
        w1, s1, w0, s0, diff = alternate(lambda n, tag: run(n, args.trials, os.path.join(tmp, tag)), 1, 0)
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; CPU; torch {torch.__version__} (default threads "
             f"{default}); {load}", "",
             f"Pursuit, non-cooperative state, 8 predators, turns, stationary prey (the fast-decay level command); "
             f"{args.trials} trials, 10 seeds.", "",
             "| torch intra-op threads | wall s | agent-steps/s | speed-up of 1 thread |", "|---|---:|---:|---:|",
             f"| torch's default ({default}, `threads=0`) | {w0:.1f} | {s0['agent_steps_per_s']:,.0f} | 1.00x |",
             f"| 1 (`threads=1`) | {w1:.1f} | {s1['agent_steps_per_s']:,.0f} | {w0 / w1:.2f}x |", "",
             f"Largest difference of any logged metric between the four runs: {diff:.3g}. Wall time is the whole "
             "`Trainer.train()`, the faster of two runs per side; the load average says what else was running."]
    emit("\n".join(lines), args.out, "Torch threads for a small-batch run (`benchmarks/bench_threads.py`)")


if __name__ == "__main__":
    main()
