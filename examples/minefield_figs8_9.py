"""Reproduce Figs. 8 and 9 of Xiao & Tan: TD-FALCON against the BP and RPROP Q-learners, 1 and 8
vehicles on the 16x16 minefield with 10 mines, immediate and delayed reward, 3000 trials, 10 seeds.

Top to bottom: the experiment grid, one trainer run per cell (parallel over ``--jobs``
processes; an interrupted or finished run is resumed or reused, never redone), then a CSV,
a markdown table and the figures under ``docs/results/minefield/``:

* ``figs8_9_summary.csv`` / ``figs8_9.md``: the last 100-trial window of every run (mean ±
  std over seeds) beside the paper's numbers;
* ``fig8_single_agent.png`` (1 AV) and ``fig9_eight_agents.png`` (8 AVs): success rate and
  normalized steps, (a)/(c) immediate and (b)/(d) delayed reward, the three learners
  overlaid with ±1 std over seeds shaded, as in the paper.

TD-FALCON runs with the "lab" parameter set, exactly as ``minefield_figs3_5.py`` runs it and
into the same folders (``runs/minefield_figs3_5/lab_<reward>_<k>av``), so the runs that
example finished are reused rather than redone (``--falcon-runs`` points elsewhere).

The baselines are ``learner=bp`` (36 sigmoid hidden units, SGD lr 0.25 momentum 0.5, online)
and ``learner=rprop`` (21 hidden units, Rprop with initial step 0.25, one step per trial); see
``torchrl_falcon/trainers/q_learner.py``. Both explore with TD-FALCON's decayed ε-greedy
schedule of the same runs (the lab set: ε = 0.5, minus 0.0005 per trial, floor 0.005), and
both use the TD-FALCON lab runs' discount: under immediate reward the lab code learns
``Q = r`` (γ = 0), under delayed reward γ = 0.9. :data:`BASELINE` holds these overrides.

Usage::

    python examples/minefield_figs8_9.py                     # the whole grid (12 runs, 4 of them reused)
    python examples/minefield_figs8_9.py --jobs 2             # two processes
    python examples/minefield_figs8_9.py --report-only        # tabulate what is on disk
    python examples/minefield_figs8_9.py --tiny               # smoke run (seconds), in a temp dir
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

#: the paper's success rates after 3000 trials (Section V-E), immediate reward.
PAPER = {("bp", "immediate", 1): "17.6%", ("rprop", "immediate", 1): "71.4%",
         ("td_falcon", "immediate", 1): "> 90%", ("bp", "immediate", 8): "5.7%",
         ("rprop", "immediate", 8): "43.0%", ("td_falcon", "immediate", 8): "95.0%"}
LABELS = {"td_falcon": "TD-FALCON", "bp": "BP", "rprop": "RPROP"}

#: overrides of the baselines per reward scheme: TD-FALCON's (lab) exploration and discount.
EXPLORATION = ["learner.epsilon=0.5", "learner.epsilon_decay=0.0005", "learner.epsilon_min=0.005"]
BASELINE = {"immediate": [*EXPLORATION, "learner.discount=0.0"],
            "delayed": [*EXPLORATION, "learner.discount=0.9"]}


@dataclass
class Args:
    trials: int = 3000          # trials per seed (the paper: 3000)
    seeds: int = 10             # parallel seeds per run (the paper averages 10 runs)
    seed: int = 0               # base seed of every run
    agents: tuple[int, ...] = (1, 8)
    rewards: tuple[str, ...] = ("immediate", "delayed")
    learners: tuple[str, ...] = ("td_falcon", "bp", "rprop")
    jobs: int = 1               # runs in parallel (one torch thread each)
    backend: str = "local"       # or "ray": each run a Ray task
    ray_address: str | None = None
    runs: str = str(ROOT / "runs" / "minefield_figs8_9")
    falcon_runs: str = str(ROOT / "runs" / "minefield_figs3_5")  # shared with minefield_figs3_5.py
    results: str = str(ROOT / "docs" / "results" / "minefield")
    window: int = 100
    extra: list[str] = field(default_factory=list)  # more key=value overrides for every run
    report_only: bool = False   # tabulate what is on disk (finished or partial runs), run nothing


def run_dir(args: Args, learner: str, reward: str, agents: int) -> Path:
    """The run folder of a cell. TD-FALCON's is minefield_figs3_5.py's when that folder holds
    the same experiment (or nothing yet), so its runs are shared; never a different run's."""
    own = Path(args.runs) / f"{learner}_{reward}_{agents}av"
    if learner != "td_falcon":
        return own
    shared = Path(args.falcon_runs) / f"lab_{reward}_{agents}av"
    if not (shared / "config.json").exists():
        return shared
    from torchrl_falcon.trainers.config import read_config
    from torchrl_falcon.trainers.sweep import config_of

    same = read_config(shared / "config.json") == config_of(_overrides(args, learner, reward, agents, shared))
    return shared if same else own


def _overrides(args: Args, learner: str, reward: str, agents: int, out: Path) -> list[str]:
    common = [f"agents={agents}", f"trials={args.trials}", f"seeds={args.seeds}", f"seed={args.seed}",
              f"window={args.window}", "threads=1", "progress=false", f"out={out}"]
    if learner == "td_falcon":
        # the same overrides as minefield_figs3_5.py with --params lab
        lab = ["learner.params=lab"]
        if reward == "delayed":
            lab += ["learner.reward_as_target=false", "learner.td_discount=0.9"]
        return ["config=minefield_" + reward, *common, *lab, *args.extra]
    return ["config=minefield_" + reward, f"learner={learner}", *common, *BASELINE[reward], *args.extra]


def overrides(args: Args, learner: str, reward: str, agents: int) -> list[str]:
    """What ``torchrl-falcon train`` gets for one cell of the grid."""
    return _overrides(args, learner, reward, agents, run_dir(args, learner, reward, agents))


def main(args: Args) -> None:
    grid = [(lr, r, k) for k in args.agents for r in args.rewards for lr in args.learners]
    if args.report_only:
        grid, summaries = on_disk(args, grid)
    else:
        summaries = run_many([overrides(args, *cell) for cell in grid], jobs=args.jobs, backend=args.backend, ray_address=args.ray_address)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    write_tables(args, grid, summaries, results)
    write_figures(args, grid, results)


def on_disk(args: Args, grid):
    """The cells with results on disk: a finished run's summary, or a partial run's last window."""
    from torchrl_falcon.trainers.sweep import cells_on_disk

    return cells_on_disk(grid, [run_dir(args, *cell) for cell in grid])


def write_tables(args: Args, grid, summaries, results: Path) -> None:
    cols = ["learner", "reward", "agents", "success", "success_std", "normalized_steps", "normalized_steps_std",
            "mine", "collision", "timeout", "wall_time_s", "agent_steps_per_s"]
    with open(results / "figs8_9_summary.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(cols)
        for (lr, r, k), s in zip(grid, summaries):
            writer.writerow([lr, r, k] + [s.get(c) for c in cols[3:]])
    lines = [f"# Figs. 8-9: TD-FALCON, BP and RPROP on the 16×16 minefield ({args.trials} trials, "
             f"{args.seeds} seeds)", "",
             f"Last {args.window}-trial window, mean ± std over seeds. Command: "
             "`python examples/minefield_figs8_9.py`.", "",
             "| learner | reward | AVs | success | normalized steps | mine | collision | time-out | wall s "
             "| agent-steps/s | paper (success) | note |",
             "|---|---|---:|---|---|---:|---:|---:|---:|---:|---|---|"]
    for (lr, r, k), s in zip(grid, summaries):
        lines.append(f"| {LABELS[lr]} | {r} | {k} | {s['success']:.3f} ± {s['success_std']:.3f} | "
                     f"{s['normalized_steps']:.2f} ± {s['normalized_steps_std']:.2f} | {s['mine']:.3f} | "
                     f"{s['collision']:.3f} | {s['timeout']:.3f} | {s['wall_time_s']:.0f} | "
                     f"{s['agent_steps_per_s']:,.0f} | {PAPER.get((lr, r, k), '')} | "
                     + (f"stopped at trial {s['partial']} |" if "partial" in s else "|"))
    (results / "figs8_9.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_figures(args: Args, grid, results: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_falcon.trainers.plots import draw_curve

    names = {1: "fig8_single_agent", 8: "fig9_eight_agents"}
    for k in args.agents:
        fig, axes = plt.subplots(2, len(args.rewards), figsize=(5 * len(args.rewards), 6.8), squeeze=False)
        for i, metric in enumerate(("success", "normalized_steps")):
            for j, r in enumerate(args.rewards):
                ax = axes[i][j]
                for lr in [lr for (lr, rr, kk) in grid if (rr, kk) == (r, k)]:
                    draw_curve(ax, run_dir(args, lr, r, k), metric, LABELS[lr])
                ax.set_title(f"({'abcd'[2 * i + j]}) {r} reward, {k} AV", fontsize=10)
                if ax.get_legend_handles_labels()[0]:
                    ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(results / f"{names.get(k, f'figs8_9_{k}av')}.png", dpi=110)
        plt.close(fig)


def parse() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    d = Args()
    add_backend_arguments(parser)
    parser.add_argument("--trials", type=int, default=d.trials)
    parser.add_argument("--seeds", type=int, default=d.seeds)
    parser.add_argument("--seed", type=int, default=d.seed)
    parser.add_argument("--agents", default=",".join(map(str, d.agents)))
    parser.add_argument("--rewards", default=",".join(d.rewards))
    parser.add_argument("--learners", default=",".join(d.learners))
    parser.add_argument("--jobs", type=int, default=d.jobs)
    parser.add_argument("--runs", default=d.runs)
    parser.add_argument("--falcon-runs", default=d.falcon_runs)
    parser.add_argument("--results", default=d.results)
    parser.add_argument("--tiny", action="store_true", help="a smoke run in a temporary folder")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing: tabulate the finished and partial runs found on disk")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="extra trainer overrides for every run")
    a = parser.parse_args()
    args = Args(trials=a.trials, seeds=a.seeds, seed=a.seed, agents=tuple(int(x) for x in a.agents.split(",")),
                rewards=tuple(a.rewards.split(",")), learners=tuple(a.learners.split(",")), jobs=a.jobs, backend=a.backend, ray_address=a.ray_address,
                runs=a.runs, falcon_runs=a.falcon_runs, results=a.results, extra=a.overrides,
                report_only=a.report_only)
    if a.tiny:
        tmp = Path(tempfile.mkdtemp(prefix="figs8_9_"))
        args = Args(trials=4, seeds=2, window=2, agents=(1, 8), runs=str(tmp / "runs"),
                    falcon_runs=str(tmp / "falcon_runs"), results=str(tmp / "results"),
                    extra=["logging.figures=false", *a.overrides])
    return args


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
