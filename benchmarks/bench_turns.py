"""Turns: reading every agent's network against reading only the mover's, end to end.

Under ``move_order="turns"`` one agent in ``K`` moves per env step, and only its transition
is learned. :class:`~torchrl_falcon.modules.TDFalconPolicy` then reads and learns only the
networks of the agents in ``("agents", "mask")`` when at most half of them are active
(``subset_fraction``) and the read skips at least ``subset_min_skipped`` (network, node)
rows (below that the indexing costs more than it saves). This benchmark trains the same experiment twice in
one process with ``subset_fraction = 0`` (every network read, as before) and with the
default, in the order every / movers / movers / every so that a change of load on a shared
machine hits both sides alike, and prints the faster of the two times of each side, the
agent-steps/s and whether every logged metric except the timings is identical (it must be:
the subset changes nothing for the movers).

Fresh runs hold few nodes. ``--extend RUN ...`` adds a row per finished turns run folder
(e.g. ``runs/minefield_figs3_5/lab_turns_facing_immediate_4av`` of
``examples/minefield_figs3_5.py --params lab_turns_facing``, about 550 nodes per agent): a
copy of it is extended by ``--extend-trials`` trials from its checkpoint, the same four
times.

Run: ``python benchmarks/bench_turns.py [--quick] [--extend RUN ...] [--out docs/results/bench_turns.md]``.
"""
from __future__ import annotations

import argparse
import csv
import functools
import json
import os
import shutil
import tempfile
import time

import torch

from _machine import cpu_name  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from torchrl_falcon.modules import TDFalconPolicy
from torchrl_falcon.trainers.config import apply_overrides, load_config
from torchrl_falcon.trainers.trial_loop import Trainer

#: (label, named config, overrides, trials, quick trials)
CASES = [
    ("minefield 16×16, 4 AV, lab set", "minefield_immediate",
     ["learner.params=lab", "env.move_order=turns", "agents=4"], 100, 10),
    ("minefield 16×16, 8 AV, lab set", "minefield_immediate",
     ["learner.params=lab", "env.move_order=turns", "agents=8"], 60, 6),
    ("pursuit 16×16, 8 CAT predators, stationary prey", "pursuit_cat",
     ["learner.params=pursuit", "learner.complement_dims=none", "learner.value_learning=replace",
      "learner.epsilon_decay=0.002", "learner.rho=0.95,0.9,0.9", "env.move_order=turns",
      "env.prey_policy=stationary"], 60, 6),
]
TIMING = ("wall_time", "agent_steps_per_s")


def parse_number(v: str):
    """A logged metric's text as a float where it parses as one, else the text."""
    try:
        return float(v)
    except ValueError:
        return v


def train_timed(trainer: Trainer) -> tuple[float, dict, list]:
    """Train ``trainer``: ``(wall s, summary, metrics rows without the timing columns)``, each
    value a float where it parses as one."""
    start = time.perf_counter()
    summary = trainer.train()
    wall = time.perf_counter() - start
    with open(trainer.out / "metrics.csv") as f:
        rows = [{k: parse_number(v) for k, v in row.items() if k not in TIMING} for row in csv.DictReader(f)]
    return wall, summary, rows


def timed(trainer: Trainer, value, attr: str = "subset_fraction", cls: type = TDFalconPolicy) -> tuple[float, dict, list]:
    """:func:`train_timed` with ``cls.<attr> = value``."""
    setattr(cls, attr, value)
    return train_timed(trainer)


def largest_difference(runs: list[list[dict]]) -> float:
    """The largest absolute difference of any logged metric between each run and the first
    (``inf`` where the runs logged other rows, columns or a differing non-number; two NaNs,
    as before a first capture, count as equal).

    >>> largest_difference([[{"a": 1.0, "b": float("nan")}], [{"a": 1.5, "b": float("nan")}]])
    0.5
    """
    ref, diff = runs[0], 0.0
    for rows in runs[1:]:
        if len(rows) != len(ref) or any(a.keys() != b.keys() for a, b in zip(rows, ref)):
            return float("inf")
        for a, b in zip(rows, ref):
            for k, x in a.items():
                y = b[k]
                if isinstance(x, float) and isinstance(y, float):
                    if (x != x) != (y != y):  # NaN in one run only
                        return float("inf")
                    if x == x:
                        diff = max(diff, abs(x - y))
                elif x != y:
                    return float("inf")
    return diff


def alternate(run, before, after) -> tuple[float, dict, float, dict, float]:
    """``run(value, tag)`` (a :func:`train_timed` result) four times, with ``before`` / ``after`` /
    ``after`` / ``before``, so that a change of load hits both sides alike: ``(wall s, summary)``
    of the faster run of each side, and the largest difference of any logged metric except the
    timings between the four runs (:func:`largest_difference`; 0 when all four logged the same)."""
    order = [(before, "before_a"), (after, "after_a"), (after, "after_b"), (before, "before_b")]
    res = {tag: run(value, tag) for value, tag in order}
    (w_b, s_b, _), (w_a, s_a, _) = (min((res[f"{side}_a"], res[f"{side}_b"]), key=lambda r: r[0])
                                    for side in ("before", "after"))
    return w_b, s_b, w_a, s_a, largest_difference([r[2] for r in res.values()])


def paired(make, attr: str, before, after, cls: type = TDFalconPolicy) -> tuple[float, dict, float, dict, float]:
    """:func:`alternate` on ``make(tag)`` (a fresh trainer per run, ``tag`` naming the run) with
    ``cls.<attr>`` set to each value, then restore the attribute."""
    default = getattr(cls, attr)
    try:
        return alternate(lambda value, tag: timed(make(tag), value, attr, cls), before, after)
    finally:
        setattr(cls, attr, default)


def fresh(config: str, overrides: list[str], trials: int, out: str) -> Trainer:
    return Trainer(apply_overrides(load_config(config), overrides + [
        f"trials={trials}", f"window={min(100, trials)}", "seeds=10", "seed=0", "threads=1", "progress=false",
        "logging.figures=false", f"out={out}"]))


def extended(run_dir: str, trials: int, out: str) -> Trainer:
    """A copy of the finished run ``run_dir`` at ``out``, to be extended by ``trials``."""
    from torchrl_falcon.trainers.config import ExperimentConfig

    with open(os.path.join(run_dir, "config.json")) as f:
        configured = json.load(f)["trainer"]["trials"]
    with open(os.path.join(run_dir, "metrics.csv")) as f:
        logged = max((int(float(r["trial"])) for r in csv.DictReader(f)), default=0)
    if logged < configured:  # an unfinished run would first be trained to its configured trials
        raise ValueError(f"{run_dir} has logged {logged} of its {configured} trials; extend a finished run, or a "
                         f"copy whose config.json 'trials' is the trial its checkpoint was saved at")
    shutil.copytree(run_dir, out)
    cfg = ExperimentConfig()
    cfg.trainer.resume = out
    return Trainer(cfg, trials=Trainer(cfg).cfg.trainer.trials + trials)


def rate(summary: dict, extension: bool) -> str:
    # an extended run's agent-steps/s covers the whole run, not this extension
    return "–" if extension else f"{summary['agent_steps_per_s']:,.0f}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--quick", action="store_true", help="a tenth of the trials")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    parser.add_argument("--extend", nargs="*", default=[], metavar="RUN",
                        help="finished turns run folders to extend (a copy of each) as further rows")
    parser.add_argument("--extend-trials", type=int, default=100, help="trials each --extend run is extended by")
    parser.add_argument("--skip-fresh", action="store_true", help="only the --extend rows")
    args = parser.parse_args()
    torch.set_num_threads(1)
    default = TDFalconPolicy.subset_fraction
    lines = [f"Machine: {cpu_name()}; {os.cpu_count()} cores; CPU, 1 thread per run; torch {torch.__version__}",
             "", "| experiment (10 seeds) | trials | nodes/agent at the end | every network: s | movers only: s "
             "| speed-up | agent-steps/s (every / movers) | metrics identical (4 runs) |",
             "|---|---:|---:|---:|---:|---:|---|---|"]
    cases = [] if args.skip_fresh else [
        (label, n, False, functools.partial(fresh, config, overrides, n))
        for label, config, overrides, trials, quick in CASES for n in [quick if args.quick else trials]]
    cases += [(f"`{r}` extended", f"+{args.extend_trials}", True, functools.partial(extended, r, args.extend_trials))
              for r in args.extend]
    with tempfile.TemporaryDirectory() as tmp:
        for i, (label, n, extension, make) in enumerate(cases):
            w_all, s_all, w_sub, s_sub, diff = paired(lambda tag: make(os.path.join(tmp, f"{i}_{tag}")),
                                                      "subset_fraction", 0.0, default)
            lines.append(f"| {label} | {n} | {s_sub['nodes']:.0f} | {w_all:.1f} | {w_sub:.1f} | {w_all / w_sub:.2f}x "
                         f"| {rate(s_all, extension)} / {rate(s_sub, extension)} "
                         f"| {'yes' if diff == 0 else 'NO'} |")
            print(lines[-1], flush=True)
    lines += ["", "Wall time is the whole `Trainer.train()` (env, collector, learner, logging), the faster of two "
              "runs per side, each run alone in this process; other processes may share the machine. An extended run's "
              "agent-steps/s is not shown: its summary counts the whole run."]
    text = "\n".join(lines)
    print(text)
    if args.out:
        with open(args.out, "w") as f:
            f.write("# Turns: reading only the movers' networks (`benchmarks/bench_turns.py`)\n\n" + text + "\n")


if __name__ == "__main__":
    main()
