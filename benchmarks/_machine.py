"""The CPU model name, for the machine line every benchmark table states."""
from __future__ import annotations

import platform


def cpu_name() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            return next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        return platform.processor() or platform.machine()


def emit(text: str, out: str | None, title: str) -> None:
    """Print a benchmark's table ``text`` and, if ``out`` is given, write it there as markdown under ``# title``."""
    print(text)
    write_markdown(text, out, title)


def write_markdown(text: str, out: str | None, title: str) -> None:
    """Write a benchmark's table ``text`` to ``out`` (if given) as markdown under ``# title``."""
    if out:
        with open(out, "w") as f:
            f.write(f"# {title}\n\n{text}\n")
