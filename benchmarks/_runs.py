"""Helpers of the end-to-end benchmarks: train a run and time it, alternate two sides, compare their logs."""
from __future__ import annotations

import csv
import json
import os
import shutil
import time

from torchrl_falcon.trainers.config import apply_overrides, load_config
from torchrl_falcon.trainers.trial_loop import Trainer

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
