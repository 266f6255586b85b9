"""Two runs of the same seeds, compared seed by seed: the paired difference of a metric per window.

``metrics.csv`` holds each window's mean and spread over the seeds. When two runs share their
seeds (the same ``seed`` and ``seeds``, one switch apart) and a seed's result is set mostly by
its fields (the layouts drawn), both runs share that part, and the difference seed by seed
removes it. When the two runs' trajectories part early (a learner's choices feed back into what
it sees), the paired spread is as wide as the unpaired one, and the table shows that too.

``torchrl-falcon compare RUN_A RUN_B [--metric success] [--windows 400 500] [--out FILE]``.
"""
from __future__ import annotations

from pathlib import Path

import torch

from .metrics import RATES


def per_seed(run: str | Path, metric: str) -> tuple[torch.Tensor, int, dict]:
    """``([seeds, trials] records of metric, window, the seeds)`` of a run folder with a checkpoint."""
    from .trial_loop import Trainer

    cfg, recorder = Trainer.records_of(run)  # the records only: no env or networks built
    if metric not in recorder.records:
        raise ValueError(f"metric={metric!r} is not recorded in {run}; expected one of {sorted(recorder.records)}")
    t = cfg.trainer
    return recorder.records[metric], recorder.window, dict(seed=t.seed, seeds=t.seeds)


def paired(a: torch.Tensor, b: torch.Tensor, window: int, ends: list[int]) -> list[dict]:
    """Per window ending at each of ``ends``: the seeds' window means of ``a`` and ``b``
    ``[seeds, trials]`` and their paired difference ``b - a``.

    >>> a = torch.tensor([[0., 0., 1., 1.], [0., 1., 0., 0.]])
    >>> b = torch.tensor([[1., 0., 1., 1.], [0., 1., 1., 1.]])
    >>> row = paired(a, b, 2, [4])[0]
    >>> row["a"], row["b"], row["diff"], row["above"], row["level"], row["below"]
    (0.5, 1.0, 0.5, 1, 1, 0)
    """
    rows = []
    for end in ends:
        if end % window or end < window:
            raise ValueError(f"window end {end} is not a multiple of the runs' window {window}")
        if end > a.shape[1] or end > b.shape[1]:
            raise ValueError(f"window end {end} is past the trials recorded ({a.shape[1]} and {b.shape[1]})")
        wa, wb = (x[:, end - window:end].nanmean(-1) for x in (a, b))
        if wa.isnan().any() or wb.isnan().any():
            raise ValueError(f"window ending at {end} is not complete in both runs")
        d = wb - wa
        rows.append(dict(end=end, a=float(wa.mean()), a_std=float(wa.std(unbiased=False)), b=float(wb.mean()),
                         b_std=float(wb.std(unbiased=False)), diff=float(d.mean()), diff_std=float(d.std(unbiased=False)),
                         above=int((d > 0).sum()), level=int((d == 0).sum()), below=int((d < 0).sum())))
    return rows


def report(run_a: str, run_b: str, metric: str, rows: list[dict], seeds: dict, command: str) -> str:
    """The markdown table of :func:`paired`'s rows."""
    pct = metric in RATES
    f = (lambda x: f"{100 * x:.1f}%") if pct else (lambda x: f"{x:.4g}")
    fd = (lambda x, sd: f"{100 * x:+.1f} ± {100 * sd:.1f} pts") if pct else (lambda x, sd: f"{x:+.4g} ± {sd:.4g}")
    lines = [f"# `{metric}`, seed by seed: `{Path(run_b).name}` (B) against `{Path(run_a).name}` (A)", "",
             f"Command: `{command}`", "",
             f"Both runs: seeds {seeds['seed']}-{seeds['seed'] + seeds['seeds'] - 1}, the same in each. Per window: "
             "each seed's mean over the window, then over the seeds (± their spread); the paired difference B − A "
             "seed by seed (± its spread), and in how many seeds B is above, level with or below A.", "",
             "| window | A | B | B − A, paired | B above / level / below |", "|---:|---:|---:|---:|---|"]
    for r in rows:
        lines.append(f"| {r['end']:,} | {f(r['a'])} ± {f(r['a_std'])} | {f(r['b'])} ± {f(r['b_std'])} | "
                     f"{fd(r['diff'], r['diff_std'])} | {r['above']} / {r['level']} / {r['below']} |")
    return "\n".join(lines) + "\n"


def compare_runs(run_a: str | Path, run_b: str | Path, metric: str = "success",
                 windows: list[int] | None = None) -> str:
    """The paired comparison of two run folders as a markdown table (every window complete in
    both, or those ending at ``windows``). Raises ``ValueError`` naming what does not match."""
    (ra, window, seeds_a), (rb, window_b, seeds_b) = per_seed(run_a, metric), per_seed(run_b, metric)
    if seeds_a != seeds_b:
        raise ValueError(f"the runs have different seeds ({seeds_a} and {seeds_b}); a paired comparison needs the same")
    if window != window_b:
        raise ValueError(f"the runs have different windows ({window} and {window_b})")
    n = min(ra.shape[1], rb.shape[1])
    valid = (~ra[:, :n].isnan()).all(0) & (~rb[:, :n].isnan()).all(0)  # trials every seed of both recorded
    complete = int(valid.long().cumprod(0).sum())
    ends = list(windows) if windows else list(range(window, complete - complete % window + 1, window))
    if not ends:
        raise ValueError("no window is complete in both runs")
    command = f"torchrl-falcon compare {run_a} {run_b} --metric {metric}" + (
        f" --windows {' '.join(map(str, windows))}" if windows else "")
    return report(str(run_a), str(run_b), metric, paired(ra, rb, window, ends), seeds_a, command)
