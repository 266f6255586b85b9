"""The long runs of Figs. 6 and 7 of Xiao & Tan: BP and RPROP teams of 4 vehicles on the 16x16
minefield with 10 mines, immediate and delayed reward, for as many trials as this machine allows.

The paper runs BP for 100,000 trials (Fig. 6: the 4-AV team reaches about 67% under
immediate reward) and RPROP for 40,000 (Fig. 7: 74.2%). Those are the defaults here. A run
checkpoints every 500 trials; stop it at any time (Ctrl-C or kill) and start the same
command again to continue it bit-exactly, or use ``--report-only`` to tabulate and plot
what is on disk, partial runs included (their table row says the trial they reached).
Nothing is extrapolated. The learners and the overrides are those of
``minefield_figs8_9.py`` (TD-FALCON's lab exploration schedule and discount).

Outputs under ``docs/results/minefield/``: ``figs6_7.md``, ``figs6_7_summary.csv`` and
``figs6_7_long_runs.png`` (success rate per 1000-trial window, ±1 std over seeds).

Usage::

    python examples/minefield_figs6_7.py --learners rprop --rewards immediate   # one run
    python examples/minefield_figs6_7.py --report-only                          # what is on disk
    python examples/minefield_figs6_7.py --tiny                                 # smoke run
"""
from __future__ import annotations

import argparse
import csv
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_falcon.trainers.sweep import add_backend_arguments, run_many

ROOT = Path(__file__).resolve().parents[1]

#: the paper's 4-AV numbers (Section V-D/E), immediate reward.
PAPER = {("bp", "immediate"): "about 67% after 100,000 trials", ("rprop", "immediate"): "74.2% after 40,000 trials"}
LABELS = {"bp": "BP", "rprop": "RPROP"}
EXPLORATION = ["learner.epsilon=0.5", "learner.epsilon_decay=0.0005", "learner.epsilon_min=0.005"]
BASELINE = {"immediate": [*EXPLORATION, "learner.discount=0.0"],
            "delayed": [*EXPLORATION, "learner.discount=0.9"]}


@dataclass
class Args:
    trials: dict = field(default_factory=lambda: {"bp": 100_000, "rprop": 40_000})  # the paper's run lengths
    seeds: int = 10
    seed: int = 0
    agents: int = 4
    rewards: tuple[str, ...] = ("immediate", "delayed")
    learners: tuple[str, ...] = ("bp", "rprop")
    jobs: int = 1
    backend: str = "local"       # or "ray": each run a Ray task
    ray_address: str | None = None
    window: int = 1000          # the paper averages RPROP over 1000 trials, BP over 5000
    runs: str = str(ROOT / "runs" / "minefield_figs6_7")
    results: str = str(ROOT / "docs" / "results" / "minefield")
    extra: list[str] = field(default_factory=list)
    report_only: bool = False


def run_dir(args: Args, learner: str, reward: str) -> Path:
    return Path(args.runs) / f"{learner}_{reward}_{args.agents}av"


def overrides(args: Args, learner: str, reward: str) -> list[str]:
    return ["config=minefield_" + reward, f"learner={learner}", f"agents={args.agents}",
            f"trials={args.trials[learner]}", f"seeds={args.seeds}", f"seed={args.seed}", f"window={args.window}",
            "checkpoint_every=500", "threads=1", "progress=false", f"out={run_dir(args, learner, reward)}",
            *BASELINE[reward], *args.extra]


def main(args: Args) -> None:
    grid = [(lr, r) for r in args.rewards for lr in args.learners]
    if not args.report_only:
        run_many([overrides(args, *cell) for cell in grid], jobs=args.jobs, backend=args.backend, ray_address=args.ray_address)
    grid, summaries = on_disk(args, grid)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    write_tables(args, grid, summaries, results)
    write_figure(args, grid, results)


def on_disk(args: Args, grid):
    """The cells with results on disk: a finished run's summary, or a partial run's last window."""
    from torchrl_falcon.trainers.sweep import cells_on_disk

    return cells_on_disk(grid, [run_dir(args, *cell) for cell in grid])


def write_tables(args: Args, grid, summaries, results: Path) -> None:
    cols = ["learner", "reward", "trials", "success", "success_std", "normalized_steps", "mine", "collision",
            "timeout", "wall_time_s"]
    with open(results / "figs6_7_summary.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(cols)
        for (lr, r), s in zip(grid, summaries):
            writer.writerow([lr, r, s.get("partial", s.get("trials"))] + [s.get(c) for c in cols[3:]])
    lines = [f"# Figs. 6-7: BP and RPROP teams of {args.agents} vehicles, long runs ({args.seeds} seeds)", "",
             f"Last {args.window}-trial window reached, mean ± std over seeds. Command: "
             "`python examples/minefield_figs6_7.py`.", "",
             "| learner | reward | trials reached | success | normalized steps | mine | collision | time-out "
             "| wall s | paper |", "|---|---|---:|---|---:|---:|---:|---:|---:|---|"]
    for (lr, r), s in zip(grid, summaries):
        reached = s.get("partial", s.get("trials"))
        lines.append(f"| {LABELS[lr]} | {r} | {reached:,} | {s['success']:.3f} ± {s['success_std']:.3f} | "
                     f"{s['normalized_steps']:.2f} | {s['mine']:.3f} | {s['collision']:.3f} | {s['timeout']:.3f} | "
                     f"{s['wall_time_s']:.0f} | {PAPER.get((lr, r), '')} |")
    (results / "figs6_7.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_figure(args: Args, grid, results: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_falcon.trainers.plots import draw_curve

    fig, axes = plt.subplots(1, len(args.rewards), figsize=(5 * len(args.rewards), 3.4), squeeze=False)
    for j, r in enumerate(args.rewards):
        ax = axes[0][j]
        for lr in [lr for (lr, rr) in grid if rr == r]:
            draw_curve(ax, run_dir(args, lr, r), "success", LABELS[lr])
        ax.set_title(f"({'ab'[j]}) {r} reward, {args.agents} AV", fontsize=10)
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(results / "figs6_7_long_runs.png", dpi=110)
    plt.close(fig)


def parse() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    d = Args()
    add_backend_arguments(parser)
    parser.add_argument("--bp-trials", type=int, default=d.trials["bp"])
    parser.add_argument("--rprop-trials", type=int, default=d.trials["rprop"])
    parser.add_argument("--seeds", type=int, default=d.seeds)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--rewards", default=",".join(d.rewards))
    parser.add_argument("--learners", default=",".join(d.learners))
    parser.add_argument("--jobs", type=int, default=d.jobs)
    parser.add_argument("--window", type=int, default=d.window)
    parser.add_argument("--runs", default=d.runs)
    parser.add_argument("--results", default=d.results)
    parser.add_argument("--tiny", action="store_true", help="a smoke run in a temporary folder")
    parser.add_argument("--report-only", action="store_true", help="run nothing: tabulate what is on disk")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="extra trainer overrides for every run")
    a = parser.parse_args()
    args = Args(trials={"bp": a.bp_trials, "rprop": a.rprop_trials}, seeds=a.seeds, seed=a.seed,
                rewards=tuple(a.rewards.split(",")), learners=tuple(a.learners.split(",")), jobs=a.jobs, backend=a.backend, ray_address=a.ray_address,
                window=a.window, runs=a.runs, results=a.results, extra=a.overrides, report_only=a.report_only)
    if a.tiny:
        tmp = Path(tempfile.mkdtemp(prefix="figs6_7_"))
        args = Args(trials={"bp": 4, "rprop": 4}, seeds=2, window=2, runs=str(tmp / "runs"),
                    results=str(tmp / "results"), extra=["logging.figures=false", *a.overrides])
    return args


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
