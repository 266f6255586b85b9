"""This checkout against an earlier git revision, end to end: the same trainings, in one run.

Speed work must change nothing but the time. This benchmark checks out ``--base`` (a commit
of this repository) into a temporary git worktree and trains the same experiment with
each side in a subprocess (the side's package first on ``PYTHONPATH``), in the order
base / head / head / base so that a change of load on a shared machine hits both sides
alike (:func:`_runs.alternate`). It prints the faster of the two wall times of each
side, the speed-up, and the largest difference of any logged metric but the timings between
the four trainings (0: identical).

Cases, each ``--trials`` trials from trial 0 on 10 seeds (``--cases`` picks them, default
``fresh``):

* ``fresh``: a pursuit turns command (8 CAT predators, stationary prey, :data:`TURNS`); few nodes.
* ``lab``, ``paper``, ``default``, ``best``: 4 vehicles on the 16×16 minefield, immediate reward,
  with the authors' lab set, the paper's set, the default experiment (``config=minefield``, the
  best set) and ``rays_near`` (:data:`~torchrl_falcon.trainers.sweep.MINEFIELD_VARIANTS`);
  ``best8``: ``rays_near`` with 8.
* ``pursuit``: the paper-rule pursuit, 8 CAT predators (``config=pursuit_cat``).
* ``bp``, ``rprop``: the BP and RPROP Q-learners on the lab-set minefield task.
* ``--extend RUN ...``: a copy of each finished run folder is extended by ``--trials``
  trials from its checkpoint (e.g. a pursuit turns run at 1,800 trials, about 1,700 nodes
  per agent, where the readout dominates).

``--together`` runs each case's two sides at the same time, one process per core, once (for
trainings too long to run four times), and adds the number of collector steps taken.

Run: ``python benchmarks/bench_revision.py --base REV [--cases lab,best] [--trials 10] [--together] [--extend RUN ...]
[--out FILE]``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
from pathlib import Path

from _machine import (cpu_name, emit, head_label, load_average, revision_worktree, run_side,  # noqa: E402
                      short_revision, trials_parser)

ROOT = Path(__file__).resolve().parents[1]


def _minefield(params: str, agents: int = 4) -> tuple[str, list[str]]:
    from torchrl_falcon.trainers.sweep import minefield_params

    return "minefield_immediate", minefield_params(params, "immediate") + [f"agents={agents}"]


#: the "fresh" case: 8 CAT predators taking turns against a stationary prey, few nodes
TURNS = ("pursuit_cat", ["learner.params=pursuit", "learner.complement_dims=none", "learner.value_learning=replace",
                         "learner.epsilon_decay=0.002", "learner.rho=0.95,0.9,0.9", "env.move_order=turns",
                         "env.prey_policy=stationary"])

#: case -> (label, function giving (named config, overrides))
CASES = {
    "lab": ("minefield 16×16, 4 AV, immediate, lab set", lambda: _minefield("lab")),
    "paper": ("minefield 16×16, 4 AV, immediate, paper set", lambda: _minefield("paper")),
    "default": ("minefield 16×16, 4 AV, immediate, the default (best) set", lambda: ("minefield", ["agents=4"])),
    "best": ("minefield 16×16, 4 AV, immediate, best set (rays_near)", lambda: _minefield("rays_near")),
    "best8": ("minefield 16×16, 8 AV, immediate, best set (rays_near)", lambda: _minefield("rays_near", 8)),
    "pursuit": ("pursuit 16×16, 8 CAT predators, paper rules", lambda: ("pursuit_cat", [])),
    "bp": ("minefield 16×16, 4 AV, immediate, BP", lambda: ("minefield_immediate", ["learner=bp"])),
    "rprop": ("minefield 16×16, 4 AV, immediate, RPROP", lambda: ("minefield_immediate", ["learner=rprop"])),
}


def child(case: str, trials: int) -> None:
    """Train one case with the ``torchrl_falcon`` on ``sys.path``; print a JSON line
    ``{"wall": s, "summary": {...}, "rows": metrics rows without the timings, "package": dir}``
    (:func:`_runs.train_timed`)."""
    import torch

    import torchrl_falcon
    from _runs import extended, fresh, train_timed

    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp())
    out = str(tmp / "run")
    try:
        if case == "fresh":
            trainer = fresh(*TURNS, trials, out)
        elif case in CASES:
            config, overrides = CASES[case][1]()
            trainer = fresh(config, overrides, trials, out)
        else:
            trainer = extended(case, trials, out)
            trainer.cfg.trainer.progress = False
        steps = []
        trainer.callbacks.append(lambda trainer, rows: steps.append(1))  # one call per collector step
        wall, summary, rows = train_timed(trainer)
        print(json.dumps({"wall": wall, "summary": summary, "rows": rows, "collector_steps": len(steps),
                          "package": os.path.dirname(torchrl_falcon.__file__)}))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def side(root: Path, case: str, trials: int) -> tuple[float, dict, list]:
    """Run :func:`child` in a subprocess with ``root``'s package first on the path:
    ``(wall s, summary, metrics rows)``, as :func:`_runs.train_timed` gives."""
    got = run_side(root, __file__, ["--child", case, "--trials", str(trials)])
    return got["wall"], got["summary"], got["rows"]


def together(base_root: Path, case: str, trials: int) -> tuple[float, float, float, int]:
    """Both sides of ``case`` at once, one process each (one per core): ``(base s, head s, largest
    metric difference, collector steps)``."""
    from concurrent.futures import ThreadPoolExecutor

    from _runs import largest_difference

    with ThreadPoolExecutor(2) as pool:
        runs = list(pool.map(lambda root: run_side(root, __file__, ["--child", case, "--trials", str(trials)]),
                             (base_root, ROOT)))
    return runs[0]["wall"], runs[1]["wall"], largest_difference([r["rows"] for r in runs]), runs[1]["collector_steps"]


def main() -> None:
    ap = trials_parser(__doc__, 10)
    ap.add_argument("--base", help="the git revision to compare against (e.g. HEAD~3)")
    ap.add_argument("--extend", nargs="*", default=[], help="finished run folders to extend by --trials")
    ap.add_argument("--cases", default="fresh", help=f"comma-separated cases from trial 0: fresh, {', '.join(CASES)}, "
                    "or none (default fresh)")
    ap.add_argument("--together", action="store_true", help="run each case's two sides at once, one process "
                    "each (one per core), once: for trainings too long to run four times")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        return child(args.child, args.trials)
    if not args.base:
        ap.error("--base REV is required")
    names = [] if args.cases == "none" else args.cases.split(",")
    unknown = [c for c in names if c != "fresh" and c not in CASES]
    if unknown:
        ap.error(f"--cases names {unknown}; valid cases: fresh, {', '.join(CASES)}, none")
    for run in args.extend:
        if not (Path(run) / "checkpoint").is_dir():
            ap.error(f"--extend {run!r} is not a run folder with a checkpoint")
    from _runs import alternate

    labels = {"fresh": "pursuit 16×16, 8 CAT predators, turns, stationary prey", **{k: v[0] for k, v in CASES.items()}}
    cases = [(c, labels[c]) for c in names] + [(os.path.abspath(r), f"extend `{Path(r).name}`") for r in args.extend]
    load = load_average()
    try:
        rev = short_revision(args.base)
    except ValueError as e:
        ap.error(str(e))
    how = ("both at once, one process each" if args.together
           else "best of 2 each, alternated base / head / head / base")
    lines = [f"Machine: {cpu_name()}, torch threads 1; {load}. Base `{rev}` against this checkout "
             f"({head_label()}); {args.trials} trials, 10 seeds; {how}.", "",
             "| case | base s | this checkout s | speed-up | metrics identical (largest difference) |"
             + (" collector steps |" if args.together else ""), "|---|---:|---:|---:|---|" + ("---:|" * args.together)]
    with revision_worktree(args.base) as base_root:
        for case, label in cases:
            if args.together:
                b, h, diff, steps = together(base_root, case, args.trials)
            else:
                b, _, h, _, diff = alternate(lambda root, tag: side(root, case, args.trials), base_root, ROOT)
            lines.append(f"| {label} | {b:.1f} | {h:.1f} | {b / h:.2f}x | {'yes' if diff == 0 else 'NO'} ({diff:.3g}) |"
                         + (f" {steps:,} |" if args.together else ""))
            print(lines[-1], flush=True)
    emit("`python benchmarks/bench_revision.py " + " ".join(sys.argv[1:]) + "`\n\n" + "\n".join(lines), args.out,
         "This checkout against an earlier revision")


if __name__ == "__main__":
    main()
