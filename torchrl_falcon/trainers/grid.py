"""A grid of experiments (``torchrl-falcon sweep``), run on this machine or as Ray tasks.

A grid is the product of ``--grid KEY=V1,V2`` value lists over a base of ``key=value``
overrides; each cell is one full experiment (its seeds batched, as ``torchrl-falcon train``
runs it) in its own folder ``OUT/KEY=V,KEY=V``. A cell whose folder holds a finished summary
is reused, an unfinished one resumes from its checkpoint (:func:`~torchrl_falcon.trainers.sweep.run_one`),
so an interrupted sweep loses only what its cells had not checkpointed. ``OUT/summary.csv``
gets one row per cell: the grid keys, then the summary's metrics.

Backends:

- ``local``: the cells one after another, or over ``jobs`` spawned processes;
- ``ray``: each cell a Ray task asking for as many CPUs as the cell's ``trainer.threads``
  (0, torch's default, counts as 1), on a local Ray (``ray.init()``, its workers at normal
  priority, ``RAY_worker_niceness=0``, rather than Ray's 15, under which any other busy
  process starves them) or on the cluster at ``ray_address`` (or ``RAY_ADDRESS``). What travels to a worker is the cell's overrides, not
  the code: every node needs this package installed (``pip install 'torchrl-falcon[ray]'``) and
  ``OUT`` on a filesystem it shares with the driver.

Runs are bit-exact, so both backends give the same metrics for the same grid.
"""
from __future__ import annotations

import csv
import itertools
from collections.abc import Mapping, Sequence
from pathlib import Path

from .sweep import config_of, run_many

#: summary fields that are timings, which differ between two runs of the same cell
TIMINGS = ("wall_time_s", "agent_steps_per_s")


def parse_grid(items: Sequence[str]) -> dict[str, list[str]]:
    """``["agents=1,4", "seed=0"]`` -> ``{"agents": ["1", "4"], "seed": ["0"]}``.

    >>> parse_grid(["agents=1,4", "reward=immediate,delayed"])
    {'agents': ['1', '4'], 'reward': ['immediate', 'delayed']}
    """
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, values = item.partition("=")
        key = key.strip()
        vals = [v.strip() for v in values.split(",")]
        if not sep or not key or not all(vals):
            raise ValueError(f"--grid {item!r} must be KEY=V1,V2,... with non-empty values")
        if key in grid:
            raise ValueError(f"--grid names {key!r} twice")
        if key in ("out", "trainer.out", "resume", "trainer.resume"):
            raise ValueError(f"--grid {key!r}: the sweep chooses each cell's folder")
        grid[key] = vals
    return grid


def cells(grid: Mapping[str, Sequence[str]]) -> list[dict[str, str]]:
    """The grid's cells, the last key varying fastest.

    >>> cells({"agents": ["1", "4"], "seed": ["0", "1"]})[:2]
    [{'agents': '1', 'seed': '0'}, {'agents': '1', 'seed': '1'}]
    """
    keys = list(grid)
    return [dict(zip(keys, values)) for values in itertools.product(*(grid[k] for k in keys))]


def cell_folder(cell: Mapping[str, str]) -> str:
    """A cell's folder name: ``agents=4,reward=delayed`` (a ``/`` in a value becomes ``_``)."""
    return ",".join(f"{k}={v}".replace("/", "_") for k, v in cell.items()) or "cell"


def run_grid(base: Sequence[str], grid: Mapping[str, Sequence[str]], out: str | Path, backend: str = "local",
             jobs: int = 1, ray_address: str | None = None) -> list[dict]:
    """Run every cell of ``grid`` over the ``base`` overrides into ``out``; write and return the
    summaries (one dict per cell, the grid keys first).

    Examples:
        >>> import tempfile
        >>> out = tempfile.mkdtemp()
        >>> rows = run_grid(["learner=random", "trials=2", "window=1", "seeds=2", "progress=false",
        ...                  "logging.figures=false"], {"agents": ["1", "2"]}, out)
        >>> [(r["agents"], r["trials"]) for r in rows]
        [('1', 2), ('2', 2)]
        >>> (Path(out) / "summary.csv").read_text().splitlines()[0].split(",")[:3]
        ['agents', 'env', 'learner']
    """
    if backend not in ("local", "ray"):
        raise ValueError(f"backend={backend!r} is not valid; expected 'local' or 'ray'")
    for item in base:
        if item.partition("=")[0].strip() in ("out", "trainer.out", "resume", "trainer.resume"):
            raise ValueError(f"{item!r}: the sweep's folder is out=, and it chooses each cell's folder in it")
    out = Path(out)
    grid_cells = cells(grid)
    runs = [[*base, *(f"{k}={v}" for k, v in cell.items()), f"out={out / cell_folder(cell)}"]
            for cell in grid_cells]
    for items in runs:  # every cell's config is checked before any cell starts
        config_of(items)
    summaries = run_many(runs, jobs=jobs, verbose=False, backend=backend, ray_address=ray_address)
    rows = [{**cell, **summary} for cell, summary in zip(grid_cells, summaries)]
    columns = list(dict.fromkeys(k for row in rows for k in row))
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=columns, restval="")
        writer.writeheader()
        writer.writerows(rows)
    return rows
