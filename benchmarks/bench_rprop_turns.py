"""RPROP under turns: its full-batch step on the agents' own rows of the memory, against every row.

Under ``env.move_order=turns`` one predator of each field is active per env step, so the
RPROP baseline's memory of its last 1,000 env steps holds about 1000 / K transitions of
each network, and its full-batch loss ran the networks over all 1,000 rows, ``K - 1`` in
``K`` of them masked out. ``QLearner._active_rows`` now moves each agent's own rows to the
front and cuts the rest before the loss (each network's mean loss is unchanged). This
benchmark trains the same pursuit command (CAT, 8 predators, turns, stationary prey) with
``QLearner.pack_fraction = 0`` (never pack: every row, as before) and with the default, in
the order every / own / own / every so that a change of load on a shared machine hits
both sides alike, and prints the faster time of each side, the agent-steps/s and the
largest difference of any logged metric between the four runs (the packed loss sums in
another order, so the runs may part after many Rprop steps).

Run: ``python benchmarks/bench_rprop_turns.py [--trials 10] [--out docs/results/bench_rprop_turns.md]``.
"""
from __future__ import annotations

import os
import tempfile

import torch

from _machine import cpu_name, emit, load_average, trials_parser  # noqa: E402  (benchmarks/ is on sys.path when run as a script)
from bench_turns import paired  # noqa: E402

from torchrl_falcon.trainers.config import apply_overrides, load_config
from torchrl_falcon.trainers.q_learner import QLearner
from torchrl_falcon.trainers.trial_loop import Trainer

COMMAND = ["learner=rprop", "learner.epsilon=0.6", "learner.epsilon_decay=0.002", "learner.discount=0.01",
           "env.move_order=turns", "env.prey_policy=stationary", "env.num_predators=8", "env.capture_neighbours=8",
           "env.distance_bins=4", "env.cat_position=mean"]


def fresh(trials: int, out: str) -> Trainer:
    """A fresh trainer of the benchmark's command, ``trials`` trials, 10 seeds, at ``out``."""
    return Trainer(apply_overrides(load_config("pursuit_cat"), COMMAND + [
        f"trials={trials}", f"window={trials}", "seeds=10", "seed=0", "threads=1", "progress=false",
        "logging.figures=false", f"out={out}"]))


def main() -> None:
    args = trials_parser(__doc__, 10).parse_args()
    torch.set_num_threads(1)
    load = load_average()
    with tempfile.TemporaryDirectory() as tmp:
        w0, s0, w1, s1, diff = paired(lambda tag: fresh(args.trials, os.path.join(tmp, tag)), "pack_fraction",
                                      0.0, QLearner.pack_fraction, cls=QLearner)
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; CPU, 1 thread; torch {torch.__version__}; "
             f"{load}", "",
             f"RPROP, pursuit CAT (exact centre, distance bins), 8 predators, turns, stationary prey; "
             f"{args.trials} trials, 10 seeds.", "",
             "| rows in the full-batch loss | wall s | agent-steps/s | speed-up |", "|---|---:|---:|---:|",
             f"| every row of the memory (`pack_fraction=0`) | {w0:.1f} | {s0['agent_steps_per_s']:,.0f} | 1.00x |",
             f"| each agent's own rows (default) | {w1:.1f} | {s1['agent_steps_per_s']:,.0f} | {w0 / w1:.2f}x |", "",
             f"Largest difference of any logged metric between the four runs: {diff:.3g}. Wall time is the whole "
             "`Trainer.train()`, the faster of two runs per side; other processes may share the machine."]
    emit("\n".join(lines), args.out,
         "RPROP under turns: the full-batch loss on each agent's own rows (`benchmarks/bench_rprop_turns.py`)")


if __name__ == "__main__":
    main()
