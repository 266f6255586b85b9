"""Reproduce Fig. 10 of Xiao & Tan: TD-FALCON teams of 4 vehicles on the 16x16, 32x32, 48x48
and 64x64 minefields (10, 20, 30, 40 mines), immediate and delayed reward, 3000 trials,
averaged over 10 seeds.

Top to bottom: the grid, one trainer run per cell (parallel over ``--jobs``; finished runs
are reused and interrupted ones resumed), then ``docs/results/minefield/fig10_summary.csv``,
``fig10.md`` and ``fig10_success.png`` (panel (a) immediate, (b) delayed).

The paper keeps 30 steps per trial on the 16x16 field and does not say what it uses on the
larger ones, where a target can lie 63 cells away. This script scales the step budget with
the side, ``max_steps = 30 * size / 16`` (30, 60, 90, 120); ``--fixed-steps`` keeps 30.

Usage::

    python examples/minefield_fig10.py --params lab --jobs 2
    python examples/minefield_fig10.py --params lab --report-only   # tabulate what is on disk
    python examples/minefield_fig10.py --tiny        # smoke run (seconds), writes to a temp dir
"""
from __future__ import annotations

import argparse
import csv
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_falcon.envs import PRESETS
from torchrl_falcon.trainers.sweep import add_backend_arguments, minefield_params, run_many

ROOT = Path(__file__).resolve().parents[1]

#: the paper's success rates after 3000 trials with immediate reward (Section V-E).
PAPER = {"16x16": "98%", "64x64": "95%"}


@dataclass
class Args:
    trials: int = 3000
    seeds: int = 10
    seed: int = 0
    agents: int = 4
    fields: tuple[str, ...] = tuple(PRESETS)
    rewards: tuple[str, ...] = ("immediate", "delayed")
    params: tuple[str, ...] = ("lab", "paper")
    fixed_steps: bool = False
    jobs: int = 1
    backend: str = "local"       # or "ray": each run a Ray task
    ray_address: str | None = None
    window: int = 100
    runs: str = str(ROOT / "runs" / "minefield_fig10")
    results: str = str(ROOT / "docs" / "results" / "minefield")
    extra: list[str] = field(default_factory=list)
    report_only: bool = False   # tabulate what is on disk (finished, shorter or partial runs), run nothing


def overrides(args: Args, params: str, reward: str, preset: str) -> list[str]:
    size, _ = PRESETS[preset]
    steps = 30 if args.fixed_steps else 30 * size // 16
    learner = minefield_params(params, reward)  # a learner set, or a MINEFIELD_VARIANTS name
    return ["config=minefield_" + reward, f"env.preset={preset}", f"env.max_steps={steps}",
            f"agents={args.agents}", f"trials={args.trials}", f"seeds={args.seeds}", f"seed={args.seed}",
            f"window={args.window}", "threads=1", "progress=false",
            f"out={Path(args.runs) / f'{params}_{reward}_{preset}'}", *learner, *args.extra]


def main(args: Args) -> None:
    grid = [(p, r, f) for p in args.params for r in args.rewards for f in args.fields]
    if args.report_only:
        grid, summaries = on_disk(args, grid)
    else:  # finished runs are reused, interrupted ones resumed, shorter ones extended
        summaries = run_many([overrides(args, *cell) for cell in grid], jobs=args.jobs, backend=args.backend, ray_address=args.ray_address)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    cols = ["params", "reward", "field", "success", "success_std", "normalized_steps", "normalized_steps_std",
            "mine", "collision", "timeout", "nodes", "wall_time_s"]
    with open(results / "fig10_summary.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(cols)
        for (p, r, fld), s in zip(grid, summaries):
            writer.writerow([p, r, fld] + [s.get(c) for c in cols[3:]])
    lines = [f"# Fig. 10: {args.agents} TD-FALCON vehicles on the four fields ({args.trials} trials, "
             f"{args.seeds} seeds)", "", f"Last {args.window}-trial window, mean ± std over seeds; "
             f"max_steps {'30' if args.fixed_steps else '30 × size / 16'}. \"90% of final\" is the first "
             "window whose success reaches 90% of the last window's (the paper: peak performance at 500 "
             f"trials on 16x16, 1000 on 64x64). Command: `{command(args)}`.", "",
             "| params | reward | field | success | normalized steps | mine | collision | time-out | nodes/agent "
             "| 90% of final at | wall s | paper | note |", "|---|---|---|---|---|---:|---:|---:|---:|---:|---:|---|---|"]
    for (p, r, fld), s in zip(grid, summaries):
        lines.append(f"| {p} | {r} | {fld} | {s['success']:.3f} ± {s['success_std']:.3f} | "
                     f"{s['normalized_steps']:.2f} ± {s['normalized_steps_std']:.2f} | {s['mine']:.3f} | "
                     f"{s['collision']:.3f} | {s['timeout']:.3f} | {s['nodes']:.0f} | "
                     f"{near_final(Path(args.runs) / f'{p}_{r}_{fld}')} | {s['wall_time_s']:.0f} | "
                     f"{PAPER.get(fld, '') if r == 'immediate' else ''} | {note(args, s)} |")
    (results / "fig10.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))
    figure(args, results)


def on_disk(args: Args, grid):
    """The cells with results on disk: a finished run's summary, or a partial run's last window."""
    from torchrl_falcon.trainers.sweep import cells_on_disk

    return cells_on_disk(grid, [Path(args.runs) / f"{p}_{r}_{f}" for p, r, f in grid])


def note(args: Args, s: dict) -> str:
    if "partial" in s:
        return f"stopped at trial {s['partial']}"
    return f"{s['trials']} trials" if s.get("trials", args.trials) != args.trials else ""


def command(args: Args) -> str:
    """The command line that reproduces this table (its non-default options)."""
    d, parts = Args(), ["python examples/minefield_fig10.py"]
    for name in ("params", "rewards", "fields"):
        if getattr(args, name) != getattr(d, name):
            parts.append(f"--{name} {','.join(getattr(args, name))}")
    for name in ("trials", "seeds", "seed", "agents"):
        if getattr(args, name) != getattr(d, name):
            parts.append(f"--{name} {getattr(args, name)}")
    parts += ["--fixed-steps"] if args.fixed_steps else []
    if Path(args.results).resolve() != Path(d.results).resolve():
        parts.append(f"--results {os.path.relpath(args.results, ROOT)}")
    return " ".join(parts + (["--report-only"] if args.report_only else []) + list(args.extra))


def near_final(run: Path, share: float = 0.9) -> str:
    """The first window whose success reaches ``share`` of the last window's."""
    from torchrl_falcon.trainers.plots import read_metrics

    m = read_metrics(run)
    goal = share * m["success"][-1]
    return next(f"{t:.0f}" for t, v in zip(m["trial"], m["success"]) if v >= goal)


def figure(args: Args, results: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_falcon.trainers.plots import draw_curve

    fig, axes = plt.subplots(len(args.params), len(args.rewards), figsize=(5 * len(args.rewards),
                             3.4 * len(args.params)), squeeze=False)
    for i, p in enumerate(args.params):
        for j, r in enumerate(args.rewards):
            ax = axes[i][j]
            drawn = 0
            for k, fld in enumerate(args.fields):  # one colour per field in every panel
                run = Path(args.runs) / f"{p}_{r}_{fld}"
                if (run / "metrics.csv").exists():
                    draw_curve(ax, run, "success", fld, color=f"C{k}")
                    drawn += 1
            ax.set_ylim(0, 1)  # one scale for both panels: a collapsed run reads as one
            ax.set_title(f"({'ab'[j]}) {r} reward, {p} parameters", fontsize=10)
            if drawn:
                ax.legend(fontsize=8)
            else:
                ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes, color="grey")
    fig.tight_layout()
    fig.savefig(results / "fig10_success.png", dpi=110)
    plt.close(fig)


def parse() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    d = Args()
    add_backend_arguments(parser)
    parser.add_argument("--trials", type=int, default=d.trials)
    parser.add_argument("--seeds", type=int, default=d.seeds)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--agents", type=int, default=d.agents)
    parser.add_argument("--fields", default=",".join(d.fields))
    parser.add_argument("--rewards", default=",".join(d.rewards))
    parser.add_argument("--params", default=",".join(d.params))
    parser.add_argument("--fixed-steps", action="store_true", help="30 steps per trial on every field")
    parser.add_argument("--jobs", type=int, default=d.jobs)
    parser.add_argument("--runs", default=d.runs)
    parser.add_argument("--results", default=d.results)
    parser.add_argument("--tiny", action="store_true", help="a smoke run in a temporary folder")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing: tabulate the finished, shorter and partial runs found on disk")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="extra trainer overrides for every run")
    a = parser.parse_args()
    args = Args(trials=a.trials, seeds=a.seeds, seed=a.seed, agents=a.agents, fields=tuple(a.fields.split(",")),
                rewards=tuple(a.rewards.split(",")), params=tuple(a.params.split(",")), fixed_steps=a.fixed_steps,
                jobs=a.jobs, backend=a.backend, ray_address=a.ray_address, runs=a.runs, results=a.results, extra=a.overrides, report_only=a.report_only)
    if a.tiny:
        tmp = Path(tempfile.mkdtemp(prefix="fig10_"))
        args = Args(trials=2, seeds=2, window=1, agents=2, fields=("16x16", "32x32"), params=("lab",),
                    runs=str(tmp / "runs"), results=str(tmp / "results"), extra=["logging.figures=false"])
    return args


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
