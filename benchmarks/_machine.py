"""What the benchmarks share: the machine line every table states, timing helpers, and the
running of an earlier git revision beside this checkout."""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

#: the repository root
ROOT = Path(__file__).resolve().parents[1]


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def load_average() -> str:
    """The load average now, as the machine line of a benchmark states it (what else was running)."""
    one, five, fifteen = os.getloadavg()
    return f"load average before the runs {one:.1f}, {five:.1f}, {fifteen:.1f}"


def best_ms(fn, repeats: int) -> float:
    """The fastest of ``repeats`` timed calls of ``fn`` (after one untimed call), in ms."""
    fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append(time.perf_counter() - start)
    return 1e3 * min(times)


def trials_parser(doc: str, trials: int) -> argparse.ArgumentParser:
    """The argument parser of a benchmark that trains: ``--trials`` (default ``trials``, at
    least 1) and ``--out`` (also write the table as markdown there); its description is the
    first line of ``doc``."""
    def at_least_one(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = 0
        if value < 1:
            raise argparse.ArgumentTypeError(f"--trials={text!r} must be an integer >= 1")
        return value

    parser = argparse.ArgumentParser(description=doc.split("\n")[0])
    parser.add_argument("--trials", type=at_least_one, default=trials, help=f"trials per training (default {trials})")
    parser.add_argument("--out", default=None, help="also write the table as markdown here")
    return parser


def emit(text: str, out: str | None, title: str) -> None:
    """Print a benchmark's table ``text`` and, if ``out`` is given, write it there as markdown under ``# title``."""
    print(text)
    write_markdown(text, out, title)


def write_markdown(text: str, out: str | None, title: str) -> None:
    """Write a benchmark's table ``text`` to ``out`` (if given) as markdown under ``# title``."""
    if out:
        with open(out, "w") as f:
            f.write(f"# {title}\n\n{text}\n")


def time_calls(spent: dict, part, obj, name: str) -> None:
    """Wrap ``obj.name`` (as an instance attribute, so only this object is timed) to add its wall
    time to ``spent[part]``; ``part`` is a key, or a callable giving the key at each call (the
    phase the caller is in)."""
    orig = getattr(obj, name)

    def timed(*args, **kwargs):
        start = time.perf_counter()
        try:
            return orig(*args, **kwargs)
        finally:
            key = part() if callable(part) else part
            spent[key] = spent.get(key, 0.0) + time.perf_counter() - start

    setattr(obj, name, timed)


def short_revision(rev: str) -> str:
    """The short hash of git revision ``rev`` of this repository; ``ValueError`` if git does not know it."""
    short = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", rev], capture_output=True, text=True,
                           check=False)
    if short.returncode != 0:
        raise ValueError(f"--base {rev!r} is not a revision of {ROOT}: {short.stderr.strip()}")
    return short.stdout.strip()


@contextlib.contextmanager
def revision_worktree(rev: str):
    """Check out git revision ``rev`` of this repository into a temporary worktree; yields its
    path and removes it afterwards."""
    tmp = Path(tempfile.mkdtemp())
    path = tmp / "base"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(path), rev], check=True)
    try:
        yield path
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(path)], check=False)
        shutil.rmtree(tmp, ignore_errors=True)


def head_label() -> str:
    """This checkout's short revision, with a note when it has uncommitted changes."""
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                          check=True).stdout.strip()
    dirty = subprocess.run(["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
                           capture_output=True, text=True, check=True).stdout.strip()
    return f"`{head}`{' with uncommitted changes' if dirty else ''}"


def run_side(root: Path, script: str, args: list[str]) -> dict:
    """Run benchmark ``script`` with ``args`` in a subprocess with ``root``'s ``torchrl_falcon`` first
    on the path; its last stdout line is JSON holding ``"package"`` (the package it imported,
    checked to be ``root``'s), returned parsed."""
    env = dict(os.environ, PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, script, *args], env=env, capture_output=True, text=True, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"the {root} side of {args} failed (exit {res.returncode}):\n{res.stderr[-3000:]}")
    got = json.loads(res.stdout.strip().splitlines()[-1])
    if Path(got["package"]).resolve() != (root / "torchrl_falcon").resolve():
        raise RuntimeError(f"the {root} side imported torchrl_falcon from {got['package']}")
    return got


def base_and_head(ap: argparse.ArgumentParser, rev: str, run, pick) -> tuple[dict, dict, str]:
    """``run(root)`` for git revision ``rev`` (in a temporary worktree) and for this checkout, in the
    order base / head / head / base so that a change of load hits both sides alike:
    ``(base, head, short rev)``, each side's two results merged by ``pick(a, b)``. A revision
    git does not know ends the benchmark with ``ap.error``."""
    try:
        short = short_revision(rev)
    except ValueError as e:
        ap.error(str(e))
    with revision_worktree(rev) as base_root:
        b1, h1, h2, b2 = (run(r) for r in (base_root, ROOT, ROOT, base_root))
    return pick(b1, b2), pick(h1, h2), short
