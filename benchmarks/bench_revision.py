"""This checkout against an earlier git revision, end to end: the same trainings, in one run.

Speed work must change nothing but the time. This benchmark checks out ``--base`` (a commit
of this repository) into a temporary git worktree and trains the same experiment with
each side in a subprocess (the side's package first on ``PYTHONPATH``), in the order
base / head / head / base so that a change of load on a shared machine hits both sides
alike (:func:`bench_turns.alternate`). It prints the faster of the two wall times of each
side, the speed-up, and the largest difference of any logged metric but the timings between
the four trainings (0: identical).

Cases (the trainers of :mod:`bench_turns`):

* ``fresh``: its pursuit turns command (8 CAT predators, stationary prey), ``--trials``
  trials from trial 0 on 10 seeds; few nodes.
* ``--extend RUN ...``: a copy of each finished run folder is extended by ``--trials``
  trials from its checkpoint (e.g. a pursuit turns run at 1,800 trials, about 1,700 nodes
  per agent, where the readout dominates).

Run: ``python benchmarks/bench_revision.py --base REV [--trials 10] [--extend RUN ...] [--out FILE]``.
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from _machine import cpu_name, emit, load_average, trials_parser  # noqa: E402  (benchmarks/ on sys.path)

ROOT = Path(__file__).resolve().parents[1]


def child(case: str, trials: int) -> None:
    """Train one case with the ``torchrl_falcon`` on ``sys.path``; print a JSON line
    ``{"wall": s, "summary": {...}, "rows": metrics rows without the timings, "package": dir}``
    (:func:`bench_turns.train_timed`)."""
    import torch

    import torchrl_falcon
    from bench_turns import CASES, extended, fresh, train_timed

    torch.set_num_threads(1)
    tmp = Path(tempfile.mkdtemp())
    out = str(tmp / "run")
    try:
        if case == "fresh":
            _, config, overrides, _, _ = next(c for c in CASES if c[1] == "pursuit_cat")
            trainer = fresh(config, overrides, trials, out)
        else:
            trainer = extended(case, trials, out)
            trainer.cfg.trainer.progress = False
        wall, summary, rows = train_timed(trainer)
        print(json.dumps({"wall": wall, "summary": summary, "rows": rows,
                          "package": os.path.dirname(torchrl_falcon.__file__)}))
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def side(root: Path, case: str, trials: int) -> tuple[float, dict, list]:
    """Run :func:`child` in a subprocess with ``root``'s package first on the path:
    ``(wall s, summary, metrics rows)``, as :func:`bench_turns.train_timed` gives."""
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, __file__, "--child", case, "--trials", str(trials)], env=env,
                         capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"the {root} side of {case!r} failed (exit {res.returncode}):\n{res.stderr[-3000:]}")
    got = json.loads(res.stdout.strip().splitlines()[-1])
    if Path(got["package"]).resolve() != (root / "torchrl_falcon").resolve():
        raise RuntimeError(f"the {root} side imported torchrl_falcon from {got['package']}")
    return got["wall"], got["summary"], got["rows"]


def main() -> None:
    ap = trials_parser(__doc__, 10)
    ap.add_argument("--base", help="the git revision to compare against (e.g. HEAD~3)")
    ap.add_argument("--extend", nargs="*", default=[], help="finished run folders to extend by --trials")
    ap.add_argument("--no-fresh", action="store_true", help="skip the fresh case")
    ap.add_argument("--child", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child is not None:
        return child(args.child, args.trials)
    if not args.base:
        ap.error("--base REV is required")
    for run in args.extend:
        if not (Path(run) / "checkpoint").is_dir():
            ap.error(f"--extend {run!r} is not a run folder with a checkpoint")
    from bench_turns import alternate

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
    load = load_average()
    lines = [f"Machine: {cpu_name()}, torch threads 1; {load}. Base `{rev.stdout.strip()}` against this checkout "
             f"(`{head}`{' with uncommitted changes' if dirty else ''}); {args.trials} trials, 10 seeds; "
             f"best of 2 each, alternated base / head / head / base.", "",
             "| case | base s | this checkout s | speed-up | metrics identical (largest difference) |",
             "|---|---:|---:|---:|---|"]
    try:
        for case, label in cases:
            b, _, h, _, diff = alternate(lambda root, tag: side(root, case, args.trials), base_root, ROOT)
            lines.append(f"| {label} | {b:.1f} | {h:.1f} | {b / h:.2f}x | {'yes' if diff == 0 else 'NO'} ({diff:.3g}) |")
            print(lines[-1], flush=True)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_root)], check=False)
        shutil.rmtree(tmp, ignore_errors=True)
    emit("`python benchmarks/bench_revision.py " + " ".join(sys.argv[1:]) + "`\n\n" + "\n".join(lines), args.out,
         "This checkout against an earlier revision")


if __name__ == "__main__":
    main()
