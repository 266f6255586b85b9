"""This checkout against an earlier git revision, end to end: the same trainings, in one run.

Speed work must change nothing but the time. This benchmark checks out ``--base`` (a commit
of this repository) into a temporary git worktree and trains the same experiment with
each side in a subprocess (the side's package first on ``PYTHONPATH``), in the order
base / head / head / base so that a change of load on a shared machine hits both sides
alike. It prints the faster of the two wall times of each side, the speed-up, and whether
the logged metrics of all four trainings (every column but the timings) are identical.

Cases:

* ``fresh``: the pursuit turns command of :mod:`bench_turns` (8 CAT predators, stationary
  prey), ``--trials`` trials from trial 0 on 10 seeds; few nodes.
* ``--extend RUN ...``: a copy of each finished run folder is extended by ``--trials``
  trials from its checkpoint (e.g. a pursuit turns run at 1,800 trials, about 1,700 nodes
  per agent, where the readout dominates).

Run: ``python benchmarks/bench_revision.py --base REV [--trials 10] [--extend RUN ...] [--out FILE]``.
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
TIMING = ("wall_time", "agent_steps_per_s")
FRESH = ("pursuit_cat", ["learner.params=pursuit", "learner.complement_dims=none", "learner.value_learning=replace",
                         "learner.epsilon_decay=0.002", "learner.rho=0.95,0.9,0.9", "env.move_order=turns",
                         "env.prey_policy=stationary"])


def child(case: str, trials: int) -> None:
    """Train one case with the ``torchrl_falcon`` on ``sys.path``; print a JSON line
    ``{"wall": s, "digest": md5 of the metrics rows without the timings, "package": dir}``."""
    import torch

    import torchrl_falcon
    from torchrl_falcon.trainers.config import ExperimentConfig, apply_overrides, load_config
    from torchrl_falcon.trainers.trial_loop import Trainer

    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp())
    out = tmp / "run"
    try:
        if case == "fresh":
            config, overrides = FRESH
            trainer = Trainer(apply_overrides(load_config(config), overrides + [
                f"trials={trials}", f"window={min(100, trials)}", "seeds=10", "seed=0", "threads=1",
                "progress=false", "logging.figures=false", f"out={out}"]))
        else:
            shutil.copytree(case, out)
            cfg = ExperimentConfig()
            cfg.trainer.resume = str(out)
            trainer = Trainer(cfg, trials=Trainer(cfg).cfg.trainer.trials + trials)
            trainer.cfg.trainer.progress = False
        start = time.perf_counter()
        trainer.train()
        wall = time.perf_counter() - start
        with open(out / "metrics.csv") as f:
            rows = [{k: v for k, v in r.items() if k not in TIMING} for r in csv.DictReader(f)]
        print(json.dumps({"wall": wall, "digest": hashlib.md5(repr(rows).encode()).hexdigest(),
                          "package": os.path.dirname(torchrl_falcon.__file__)}))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def side(root: Path, case: str, trials: int) -> dict:
    """Run :func:`child` in a subprocess with ``root``'s package first on the path."""
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, __file__, "--child", case, "--trials", str(trials)], env=env,
                         capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"the {root} side of {case!r} failed (exit {res.returncode}):\n{res.stderr[-3000:]}")
    got = json.loads(res.stdout.strip().splitlines()[-1])
    if Path(got["package"]).resolve() != (root / "torchrl_falcon").resolve():
        raise RuntimeError(f"the {root} side imported torchrl_falcon from {got['package']}")
    return got


def compare(base_root: Path, case: str, trials: int) -> tuple[float, float, bool]:
    """``(best base wall, best head wall, identical metrics)`` over base / head / head / base."""
    walls = {"base": [], "head": []}
    digests = set()
    for who in ("base", "head", "head", "base"):
        got = side(base_root if who == "base" else ROOT, case, trials)
        walls[who].append(got["wall"])
        digests.add(got["digest"])
    return min(walls["base"]), min(walls["head"]), len(digests) == 1


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--base", help="the git revision to compare against (e.g. HEAD~3)")
    ap.add_argument("--trials", type=int, default=10, help="trials per training (default 10)")
    ap.add_argument("--extend", nargs="*", default=[], help="finished run folders to extend by --trials")
    ap.add_argument("--no-fresh", action="store_true", help="skip the fresh case")
    ap.add_argument("--out", default=None, help="also write the table to this markdown file")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.trials < 1:
        ap.error(f"--trials={args.trials} must be at least 1")
    if args.child is not None:
        return child(args.child, args.trials)
    if not args.base:
        ap.error("--base REV is required")
    for run in args.extend:
        if not (Path(run) / "checkpoint").is_dir():
            ap.error(f"--extend {run!r} is not a run folder with a checkpoint")
    sys.path.insert(0, str(Path(__file__).parent))
    from _machine import cpu_name, emit

    rev = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", args.base], capture_output=True,
                         text=True, check=False)
    if rev.returncode != 0:
        ap.error(f"--base {args.base!r} is not a revision of {ROOT}: {rev.stderr.strip()}")
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True,
                          text=True, check=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, check=True).stdout.strip()
    tmp = Path(tempfile.mkdtemp())
    base_root = tmp / "base"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(base_root), args.base],
                   check=True)
    cases = ([] if args.no_fresh else [("fresh", "pursuit 16×16, 8 CAT predators, turns, from trial 0")]) + [
        (os.path.abspath(r), f"extend `{Path(r).name}`") for r in args.extend]
    lines = [f"Machine: {cpu_name()}, torch threads 1. Base `{rev.stdout.strip()}` against this checkout "
             f"(`{head}`{' with uncommitted changes' if dirty else ''}); {args.trials} trials, 10 seeds; "
             f"best of 2 each, alternated base / head / head / base.", "",
             "| case | base s | this checkout s | speed-up | metrics identical |", "|---|---:|---:|---:|---|"]
    try:
        for case, label in cases:
            b, h, same = compare(base_root, case, args.trials)
            lines.append(f"| {label} | {b:.1f} | {h:.1f} | {b / h:.2f}x | {'yes' if same else 'NO'} |")
            print(lines[-1], flush=True)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_root)], check=False)
        shutil.rmtree(tmp, ignore_errors=True)
    emit("`python benchmarks/bench_revision.py " + " ".join(sys.argv[1:]) + "`\n\n" + "\n".join(lines), args.out,
         "This checkout against an earlier revision")


if __name__ == "__main__":
    main()
