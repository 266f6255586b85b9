"""Pursuit under turns: how throughput grows with the number of seeds batched in one run.

Under ``env.move_order=turns`` one predator of each field moves per env step, so every step
of a 10-seed run acts and learns for 10 agents only. The cost of such a step is mostly
fixed (Python, dispatch, the TorchRL collector), not proportional to the agents, so the
lever for the 10,000-trial reproduction is more fields per step: more seeds in one run.
This benchmark trains the recommended turns command of ``docs/results/pursuit.md``
("Recommendation for the 10,000-trial reproduction", with the probes' fast ε decay so that
a short run reaches the greedy phase's node counts sooner) for ``--trials`` trials at each
``--seeds`` count, each run fresh in this process, and prints the wall time, the
agent-steps/s, the wall time per trial per seed and the nodes per agent at the end. It also
splits each run's time into the learner's acting (``forward``), its learning (``update``),
the env's step and the rest (the collector, tensordict, logging), by timing those calls.

The seed axis is the field axis: seed ``s`` of a 40-seed run is field ``s`` of the batch,
seeded ``seed + s``, so the first 10 seeds of a 40-seed run are the 10 seeds of the
10-seed run (their metrics differ only through the shared ε-greedy generator).

Run: ``python benchmarks/bench_pursuit_seeds.py [--seeds 10 40 160] [--trials 40]
[--state non_cooperative|cat] [--out docs/results/bench_pursuit_seeds.md]``.
"""
from __future__ import annotations

import argparse
import os
import tempfile
import time
from collections import defaultdict

import torch

from _machine import cpu_name, time_calls, write_markdown  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from torchrl_falcon.trainers.config import apply_overrides, load_config
from torchrl_falcon.trainers.trial_loop import Trainer

#: the recommended turns command's switches (docs/results/pursuit.md), fast ε decay
COMMAND = [
    "learner.params=pursuit", "learner.complement_dims=none", "learner.value_learning=replace",
    "learner.epsilon_decay=0.002", "learner.rho=0.95,0.9,0.9", "env.move_order=turns", "env.prey_policy=stationary",
    "env.num_predators=8", "env.capture_neighbours=8", "learner.td_learning_schedule=visits",
    "learner.td_learning_rate=0.05", "learner.part_vigilance=sonar[*]:1.0,prey_bearing:1.0,distance_bins:1.0",
    "learner.readout_action_vigilance=true", "learner.readout_part_fallback=true",
    "learner.readout_fallback_keep=sonar[@?],prey_bearing,distance_bins", "env.distance_bins=4",
]
STATES = {"non_cooperative": ("pursuit_non_cooperative", []), "cat": ("pursuit_cat", ["env.cat_position=mean"])}
PARTS = ("forward", "update", "env step")


def run(state: str, seeds: int, trials: int, out: str) -> dict:
    """Train the command for ``trials`` trials with ``seeds`` seeds: wall s, summary and the time split."""
    config, extra = STATES[state]
    cfg = apply_overrides(load_config(config), COMMAND + extra + [
        f"trials={trials}", f"window={min(100, trials)}", f"seeds={seeds}", "seed=0", "threads=1",
        "progress=false", "logging.figures=false", f"out={out}"])
    spent: dict = defaultdict(float)

    class TimedTrainer(Trainer):
        def _build(self):  # the env, the learner and the collector are built at the start of train()
            super()._build()
            time_calls(spent, "forward", self.learner.policy, "forward")
            time_calls(spent, "update", self.learner, "update")
            time_calls(spent, "env step", self.env, "_step")

    trainer = TimedTrainer(cfg)
    start = time.perf_counter()
    summary = trainer.train()
    return dict(wall=time.perf_counter() - start, summary=summary, spent=dict(spent))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[10, 40, 160], help="seed counts, one run each")
    parser.add_argument("--trials", type=int, default=40, help="trials per run")
    parser.add_argument("--state", choices=sorted(STATES), default="non_cooperative")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    args = parser.parse_args()
    for name, values in (("--seeds", args.seeds), ("--trials", [args.trials])):
        if min(values) < 1:
            parser.error(f"{name}={values} must be >= 1")
    torch.set_num_threads(1)
    load = os.getloadavg()
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; CPU, 1 thread; torch {torch.__version__}; "
             f"load average before the runs {load[0]:.1f}, {load[1]:.1f}, {load[2]:.1f}", "",
             f"State `{args.state}`, {args.trials} trials per run, 8 predators, 16×16, the recommended turns command.", "",
             "| seeds | wall s | agent-steps/s | ms per trial per seed | nodes/agent at the end | success (last window) "
             "| forward | update | env step | the rest |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    print("\n".join(lines), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for seeds in args.seeds:
            r = run(args.state, seeds, args.trials, os.path.join(tmp, f"s{seeds}"))
            s, wall = r["summary"], r["wall"]
            shares = [r["spent"].get(p, 0.0) / wall for p in PARTS]
            lines.append(f"| {seeds} | {wall:,.1f} | {s['agent_steps_per_s']:,.0f} | "
                         f"{1000 * wall / (args.trials * seeds):,.1f} | {s['nodes']:.0f} | {s['success']:.1%} | "
                         + " | ".join(f"{x:.0%}" for x in shares) + f" | {1 - sum(shares):.0%} |")
            print(lines[-1], flush=True)
    lines += ["", "Each run is fresh and alone in this process; other processes may share the machine (the load "
              "average above). `forward` is the policy's acting, `update` the learner's TD-FALCON learning "
              "(its Q(s') reads included), `env step` the env's own `_step`; the rest is the collector, "
              "tensordict and logging."]
    print(lines[-1])
    write_markdown("\n".join(lines), args.out, "Pursuit under turns: seeds batched in one run (`benchmarks/bench_pursuit_seeds.py`)")


if __name__ == "__main__":
    main()
