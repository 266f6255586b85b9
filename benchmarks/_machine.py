"""The CPU model name, for the machine line every benchmark table states."""
from __future__ import annotations

import argparse
import os
import platform
import time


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
