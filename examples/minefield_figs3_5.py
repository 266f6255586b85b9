"""Reproduce Figs. 3-5 of Xiao & Tan: TD-FALCON teams of 1, 2, 4 and 8 vehicles on the 16x16
minefield with 10 mines, immediate and delayed reward, 3000 trials, averaged over 10 seeds.

Top to bottom: the experiment grid, one trainer run per cell (parallel over ``--jobs``
processes; an interrupted or finished run is resumed or reused, never redone), then a CSV,
a markdown table and the figures under ``docs/results/minefield/``:

* ``figs3_5_summary.csv`` / ``figs3_5.md``: the last 100-trial window of every run
  (mean ± std over seeds), beside the paper's figures where it gives them;
* ``fig3_success.png``, ``fig4_normalized_steps.png``, ``fig5_nodes.png``: the curves,
  panel (a) immediate and (b) delayed reward, as in the paper.

Parameter sets (``--params``): ``paper`` is Section V-C as printed; ``lab`` is the authors'
own code (see ``torchrl_falcon.modules.td_falcon_config``), which under immediate reward
learns ``Q = r`` and under delayed reward uses the TD target with ``γ = 0.9``; ``vigilant``
is the lab set with the TD target under both schemes and a reward vigilance of 0.9 (the
switch that ends the collapse, docs/results/minefield.md). ``lab_turns`` and
``vigilant_turns`` are those sets with the vehicles taking turns (``env.move_order=turns``:
each vehicle senses the field after the vehicles before it moved, the paper's "every
individual AV repeats the cycles of sense, act, and learn"), a named deviation from the
env's default simultaneous moves; ``lab_turns_facing`` adds the lab code's start facing the
target (``env.initial_heading=target``), the two env switches that gained most in the
ablations. ``rays_mean`` adds to ``lab_turns_facing`` a vigilance of its own for each sonar
ray and the bearing, readouts from the move's own nodes (or its ordinary winner where none
passes those parts), initial Q 0 and sample-mean Q values (``sweep.MINEFIELD_VARIANTS``);
``rays_keep`` is ``rays_mean`` whose fallback still tests the sonar ray each move takes, and
``rays_range`` adds the target range to its state, with a part of its own;
``rays_near`` caps that range at 2, so it tells only whether a vehicle is next to the target.
These eight are run only when asked for (``--params``).

Usage::

    python examples/minefield_figs3_5.py                       # the full grid, both parameter sets
    python examples/minefield_figs3_5.py --params lab --jobs 2  # one set, two processes
    python examples/minefield_figs3_5.py --tiny                 # smoke run (seconds), writes to a temp dir
    python examples/minefield_figs3_5.py --params rays_mean --rewards delayed --agents 1,4 --jobs 2 \
        --results docs/results/minefield/rays_mean              # the rays + sample-mean set, in its own folder
"""
from __future__ import annotations

import argparse
import csv
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_falcon.trainers.sweep import add_backend_arguments, minefield_params, run_many

ROOT = Path(__file__).resolve().parents[1]

#: the parameter sets --params takes (learner sets, and sweep.MINEFIELD_VARIANTS names).
PARAMS = ("lab", "paper", "vigilant", "lab_turns", "vigilant_turns", "lab_turns_facing", "rays_mean", "rays_keep", "rays_range", "rays_near", "best")
#: what the paper reports after 3000 trials (Section V-D, Figs. 3-5), where it gives a number.
PAPER = {("immediate", 4): "98% success, 1.95 normalized steps", ("delayed", 4): "2.34 normalized steps",
         ("immediate", 8): "95% success (Fig. 9)", ("immediate", 1): "> 90% success (Fig. 8)"}


@dataclass
class Args:
    trials: int = 3000          # trials per seed (the paper: 3000)
    seeds: int = 10             # parallel seeds per run (the paper averages 10 runs)
    seed: int = 0               # base seed of every run
    agents: tuple[int, ...] = (1, 2, 4, 8)
    rewards: tuple[str, ...] = ("immediate", "delayed")
    params: tuple[str, ...] = ("lab", "paper")
    jobs: int = 1               # runs in parallel (one torch thread each)
    backend: str = "local"       # or "ray": each run a Ray task
    ray_address: str | None = None
    runs: str = str(ROOT / "runs" / "minefield_figs3_5")
    results: str = str(ROOT / "docs" / "results" / "minefield")
    window: int = 100
    extra: list[str] = field(default_factory=list)  # more key=value overrides for every run
    report_only: bool = False   # tabulate what is on disk (finished or partial runs), run nothing


def overrides(args: Args, params: str, reward: str, agents: int) -> list[str]:
    learner = minefield_params(params, reward)  # a learner set, or a MINEFIELD_VARIANTS name
    return ["config=minefield_" + reward, f"agents={agents}", f"trials={args.trials}", f"seeds={args.seeds}",
            f"seed={args.seed}", f"window={args.window}", "threads=1", "progress=false",
            f"out={Path(args.runs) / f'{params}_{reward}_{agents}av'}", *learner, *args.extra]


def main(args: Args) -> None:
    grid = [(p, r, k) for p in args.params for r in args.rewards for k in args.agents]
    if args.report_only:
        grid, summaries = on_disk(args, grid)
    else:
        # one trainer run per cell; finished runs are reused and interrupted ones resumed
        summaries = run_many([overrides(args, *cell) for cell in grid], jobs=args.jobs, backend=args.backend, ray_address=args.ray_address)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    write_tables(args, grid, summaries, results)
    write_figures(args, grid, results)


def on_disk(args: Args, grid):
    """The cells with results on disk: a finished run's summary, or a partial run's last window."""
    from torchrl_falcon.trainers.sweep import cells_on_disk

    return cells_on_disk(grid, [Path(args.runs) / f"{cell[0]}_{cell[1]}_{cell[2]}av" for cell in grid])


def write_tables(args: Args, grid, summaries, results: Path) -> None:
    cols = ["params", "reward", "agents", "success", "success_std", "normalized_steps", "normalized_steps_std",
            "mine", "collision", "timeout", "nodes", "nodes_std", "wall_time_s", "agent_steps_per_s"]
    with open(results / "figs3_5_summary.csv", "w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(cols)
        for (p, r, k), s in zip(grid, summaries):
            writer.writerow([p, r, k] + [s.get(c) for c in cols[3:]])
    lines = [f"# Figs. 3-5: TD-FALCON teams on the 16×16 minefield ({args.trials} trials, {args.seeds} seeds)", "",
             f"Last {args.window}-trial window, mean ± std over seeds. Command: "
             "`python examples/minefield_figs3_5.py`.", "",
             "| params | reward | AVs | success | normalized steps | mine | collision | time-out | nodes/agent "
             "| wall s | agent-steps/s | paper | note |",
             "|---|---|---:|---|---|---:|---:|---:|---|---:|---:|---|---|"]
    for (p, r, k), s in zip(grid, summaries):
        lines.append(f"| {p} | {r} | {k} | {s['success']:.3f} ± {s['success_std']:.3f} | "
                     f"{s['normalized_steps']:.2f} ± {s['normalized_steps_std']:.2f} | {s['mine']:.3f} | "
                     f"{s['collision']:.3f} | {s['timeout']:.3f} | {s['nodes']:.0f} ± {s['nodes_std']:.0f} | "
                     f"{s['wall_time_s']:.0f} | {s['agent_steps_per_s']:,.0f} | {PAPER.get((r, k), '')} | "
                     + (f"stopped at trial {s['partial']} |" if "partial" in s else "|"))
    (results / "figs3_5.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_figures(args: Args, grid, results: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_falcon.trainers.plots import draw_curve

    for fig_name, metric in (("fig3_success", "success"), ("fig4_normalized_steps", "normalized_steps"),
                             ("fig5_nodes", "nodes")):
        fig, axes = plt.subplots(len(args.params), len(args.rewards), figsize=(5 * len(args.rewards),
                                 3.4 * len(args.params)), squeeze=False)
        for i, p in enumerate(args.params):
            for j, r in enumerate(args.rewards):
                ax = axes[i][j]
                cells = [k for (pp, rr, k) in grid if (pp, rr) == (p, r)]
                for k in cells:
                    draw_curve(ax, Path(args.runs) / f"{p}_{r}_{k}av", metric, f"{k} AV")
                ax.set_title(f"({'ab'[j]}) {r} reward, {p} parameters", fontsize=10)
                if cells:
                    ax.legend(fontsize=8)
                else:
                    ax.text(0.5, 0.5, "not run", ha="center", va="center", transform=ax.transAxes, color="grey")
                    ax.set_xticks([])
                    ax.set_yticks([])
        fig.tight_layout()
        fig.savefig(results / f"{fig_name}.png", dpi=110)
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
    parser.add_argument("--params", default=",".join(d.params))
    parser.add_argument("--jobs", type=int, default=d.jobs)
    parser.add_argument("--runs", default=d.runs)
    parser.add_argument("--results", default=d.results)
    parser.add_argument("--tiny", action="store_true", help="a smoke run in a temporary folder")
    parser.add_argument("--report-only", action="store_true",
                        help="run nothing: tabulate the finished and partial runs found on disk")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="extra trainer overrides for every run")
    a = parser.parse_args()
    bad = sorted(set(a.params.split(",")) - set(PARAMS))
    if bad:
        parser.error(f"--params={a.params!r}: unknown set(s) {bad}; valid are {list(PARAMS)}")
    args = Args(trials=a.trials, seeds=a.seeds, seed=a.seed, agents=tuple(int(x) for x in a.agents.split(",")),
                rewards=tuple(a.rewards.split(",")), params=tuple(a.params.split(",")), jobs=a.jobs, backend=a.backend, ray_address=a.ray_address,
                runs=a.runs, results=a.results, extra=a.overrides, report_only=a.report_only)
    if a.tiny:
        tmp = Path(tempfile.mkdtemp(prefix="figs3_5_"))
        args = Args(trials=4, seeds=2, window=2, agents=(1, 2), params=("lab",), runs=str(tmp / "runs"),
                    results=str(tmp / "results"), extra=["logging.figures=false", *a.overrides])
    return args


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
