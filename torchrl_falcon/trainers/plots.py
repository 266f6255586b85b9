"""Paper-style learning curves from run folders (``metrics.csv``), several runs overlaid."""
from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path

#: metric column -> axis label, in the paper's words.
LABELS = {"success": "Success rate", "normalized_steps": "Normalized steps", "return": "Episode return",
          "nodes": "Cognitive nodes per agent", "epsilon": "ε", "mine": "Mine hits",
          "collision": "Collisions", "timeout": "Time-outs"}


def read_metrics(run: str | Path) -> dict[str, list[float]]:
    """Columns of ``run/metrics.csv`` as float lists."""
    path = Path(run) / "metrics.csv"
    if not path.exists():
        raise ValueError(f"{run!s} has no metrics.csv; is it a torchrl-falcon run folder?")
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path} has no completed window yet")
    return {k: [float(r[k]) for r in rows] for k in rows[0]}


def write_curves(path: str | Path, runs: dict[str, str | Path], key: str = "run") -> dict[str, dict[str, list[float]]]:
    r"""Write every logged window of each run folder of ``runs`` (label -> folder) to the CSV
    ``path``, the label in a first column ``key``; return the columns per label (as
    :func:`read_metrics` gives them), so a figure can be drawn from them. The columns are
    those of every run, in the order first seen; a run without one (RPROP logs no nodes) has
    empty cells there.

    Example::

        >>> import tempfile, pathlib
        >>> d = pathlib.Path(tempfile.mkdtemp())
        >>> _ = (d / "a").mkdir(), (d / "a" / "metrics.csv").write_text("trial,success\n100,0.5\n200,0.75\n")
        >>> write_curves(d / "curves.csv", {"cat": d / "a"}, key="state")["cat"]["success"]
        [0.5, 0.75]
        >>> read_curves(d / "curves.csv", key="state") == {"cat": {"trial": [100.0, 200.0], "success": [0.5, 0.75]}}
        True
    """
    curves = {label: read_metrics(run) for label, run in runs.items()}
    cols = list(dict.fromkeys(c for d in curves.values() for c in d))
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow([key, *cols])
        for label, d in curves.items():
            for i in range(len(d["trial"])):
                w.writerow([label, *["" if c not in d else d[c][i] for c in cols]])
    return curves


def read_curves(path: str | Path, key: str = "run") -> dict[str, dict[str, list[float]]]:
    """The columns per label of a CSV that :func:`write_curves` wrote (a label's empty cells:
    a column it did not log, left out)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if rows and key not in rows[0]:
        raise ValueError(f"{path!s} has no {key!r} column (columns {list(rows[0])})")
    curves: dict[str, dict[str, list[float]]] = {}
    for r in rows:
        d = curves.setdefault(r.pop(key), {})
        for k, v in r.items():
            if v != "":
                d.setdefault(k, []).append(float(v))
    return curves


def draw_curve(ax, run: str | Path | dict, metric: str, label: str, color: str | None = None) -> None:
    """Draw one run's ``metric`` against trials on ``ax``: the mean, and ±1 std over seeds shaded.

    ``run`` is a run folder or what :func:`read_metrics` returned for it; ``color`` a
    matplotlib colour (default: the axes' next one).
    """
    d = read_metrics(run) if not isinstance(run, dict) else run
    if metric not in d or all(math.isnan(v) for v in d[metric]):
        return
    x, y = d["trial"], d[metric]
    std = d.get(metric + "_std", [0.0] * len(y))
    line, = ax.plot(x, y, label=label, lw=1.5, color=color)
    ax.fill_between(x, [a - b for a, b in zip(y, std)], [a + b for a, b in zip(y, std)],
                    color=line.get_color(), alpha=0.2, lw=0)
    ax.set_xlabel("Trials")
    ax.set_ylabel(LABELS.get(metric, metric))
    ax.grid(alpha=0.3)


def plot_runs(runs: Sequence[str | Path], path: str | Path, labels: Sequence[str] | None = None,
              metrics: Sequence[str] | None = None, title: str | None = None) -> Path:
    """Plot ``metrics`` against trials for each run (mean line, ±1 std over seeds shaded).

    ``metrics`` None: ``success``, ``normalized_steps`` and ``nodes`` for runs with a success
    rate, else ``return``, ``steps`` and ``nodes`` (a Gym, PettingZoo or VMAS task).

    Examples:
        >>> import tempfile, os
        >>> from torchrl_falcon.trainers import Trainer, apply_overrides, ExperimentConfig
        >>> out = tempfile.mkdtemp()
        >>> _ = Trainer(apply_overrides(ExperimentConfig(), ["learner=random", "trials=2", "seeds=2",
        ...     "window=1", "progress=false", "logging.figures=false", f"out={out}"])).train()
        >>> os.path.basename(plot_runs([out], os.path.join(out, "c.png")))
        'c.png'
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    if not runs:
        raise ValueError("runs is empty; give at least one run folder")
    labels = list(labels) if labels is not None else [Path(r).name for r in runs]
    if len(labels) != len(runs):
        raise ValueError(f"{len(labels)} labels for {len(runs)} runs")
    data = [read_metrics(r) for r in runs]
    if metrics is None:
        metrics = ("success", "normalized_steps", "nodes") if any("success" in d for d in data) else \
            ("return", "steps", "nodes")
    fig, axes = plt.subplots(1, len(metrics), figsize=(4.2 * len(metrics), 3.4), squeeze=False)
    for ax, metric in zip(axes[0], metrics):
        for label, d in zip(labels, data):
            draw_curve(ax, d, metric, label)
    axes[0][0].legend(fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
