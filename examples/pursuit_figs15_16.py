"""Reproduce Figs. 15-16 of Xiao & Tan: RPROP against TD-FALCON predators, both with the CAT
state strategy, 8 predators on the 16x16 pursuit field, 10,000 trials, 10 seeds.

Top to bottom: the RPROP run and the TD-FALCON CAT run (the same folder and overrides as
``examples/pursuit_figs12_14.py``, so a finished Figs. 12-14 run is reused, not repeated;
parallel over ``--jobs``, resumed when interrupted), then under ``docs/results/pursuit/``:

* ``figs15_16_summary.csv`` / ``figs15_16.md``: the last 100-trial window of each learner
  (mean ± std over seeds) beside the paper's figures;
* ``figs15_16_curves.csv``: every logged window of each learner (the runs' ``metrics.csv``
  rows, a ``learner`` column first), so the curves outlive the run folders;
* ``fig15_success.png``, ``fig16_steps.png``: success rate and steps to capture against
  trials, both learners overlaid, the spread over seeds shaded, drawn from
  ``figs15_16_curves.csv``.

"The same setting" (Section VI-D) for RPROP: the same env, state and hybrid reward, and the
paper's pursuit exploration and discount (ε = 0.6 decaying by 0.0004 per trial, γ = 0.01:
``learner.epsilon_decay=0.0004 learner.discount=0.01``). Its network is the project's RPROP
baseline (state + action in, one Q out, 21 hidden units, full-batch RPROP over a
1000-transition memory; ``torchrl_falcon/trainers/q_learner.py``); the paper gives no
pursuit-specific network. Env: ``env.move_order=predators_first``, for the reason given in
``examples/pursuit_figs12_14.py``.

``--variant catchable`` runs both learners on the catchable stand-in instead
(``config=pursuit_cat_catchable`` and ``config=pursuit_rprop_catchable``: the predators take
turns and the escape prey pauses at 40% of its moves), into ``pursuit_figs12_14_catchable/cat``
(shared with that script's variant) and ``pursuit_figs15_16_catchable/rprop_cat``, its files
named ``figs15_16_catchable*`` and ``fig15_catchable_success.png`` / ``fig16_catchable_steps.png``.

Usage::

    python examples/pursuit_figs15_16.py --jobs 2
    python examples/pursuit_figs15_16.py --variant catchable --jobs 2
    python examples/pursuit_figs15_16.py --report-only     # tabulate what is on disk
    python examples/pursuit_figs15_16.py --tiny            # smoke run in a temporary folder
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_falcon.trainers.sweep import add_backend_arguments, run_many, summary_on_disk

ROOT = Path(__file__).resolve().parents[1]
LEARNERS = ("td_falcon", "rprop")

#: what the paper reports (Section VI-D, Figs. 15-16, after 10,000 trials).
PAPER = {"td_falcon": "> 95% at 19.50 steps", "rprop": "< 50% at 32.57 steps"}
#: the paper's pursuit exploration and discount, applied to RPROP ("the same setting").
RPROP = ["learner=rprop", "learner.epsilon=0.6", "learner.epsilon_decay=0.0004", "learner.discount=0.01"]
#: as in examples/pursuit_figs12_14.py.
ENV = ["env.move_order=predators_first"]


@dataclass
class Args:
    trials: int = 10_000
    seeds: int = 10
    seed: int = 0
    jobs: int = 1
    backend: str = "local"       # or "ray": each run a Ray task
    ray_address: str | None = None
    runs: str = str(ROOT / "runs")
    results: str = str(ROOT / "docs" / "results" / "pursuit")
    window: int = 100
    extra: list[str] = field(default_factory=list)
    report_only: bool = False
    variant: str = "paper"       # or "catchable": the stand-in configs

    @property
    def tag(self) -> str:
        """``""`` for the paper's rules, ``"_catchable"`` for the stand-in."""
        return "" if self.variant == "paper" else f"_{self.variant}"


def run_dir(args: Args, learner: str) -> Path:
    """The TD-FALCON run is the CAT run of examples/pursuit_figs12_14.py (same tag for overrides)."""
    tag = "" if not args.extra else "_" + hashlib.sha1(" ".join(args.extra).encode()).hexdigest()[:8]
    return Path(args.runs) / (f"pursuit_figs12_14{args.tag}/cat{tag}" if learner == "td_falcon" else
                              f"pursuit_figs15_16{args.tag}/rprop_cat{tag}")


def overrides(args: Args, learner: str) -> list[str]:
    if args.variant == "catchable":  # the named configs carry the env and RPROP's setting
        setting = [f"config=pursuit_{'rprop' if learner == 'rprop' else 'cat'}_catchable"]
    else:
        setting = ["config=pursuit_cat", *ENV, *(RPROP if learner == "rprop" else [])]
    return [*setting, f"trials={args.trials}",
            f"seeds={args.seeds}", f"seed={args.seed}", f"window={args.window}", "threads=1", "progress=false",
            f"out={run_dir(args, learner)}", *args.extra]


def main(args: Args) -> None:
    learners = list(LEARNERS)
    if args.report_only:
        learners = [x for x in learners if (run_dir(args, x) / "metrics.csv").exists()]
        summaries = [summary_on_disk(run_dir(args, x)) for x in learners]
    else:
        summaries = run_many([overrides(args, x) for x in learners], jobs=args.jobs, backend=args.backend, ray_address=args.ray_address)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    write_table(args, learners, summaries, results)
    from torchrl_falcon.trainers.plots import write_curves

    curves = write_curves(results / f"figs15_16{args.tag}_curves.csv", {x: run_dir(args, x) for x in learners}, key="learner")
    write_figures(args, curves, results)


def fmt(mean, std, digits: int) -> str:
    return "–" if mean is None or mean != mean else f"{mean:.{digits}f} ± {std:.{digits}f}"


def write_table(args: Args, learners, summaries, results: Path) -> None:
    cols = ["success", "success_std", "steps", "steps_std", "collision", "escape", "timeout", "wall_time_s",
            "agent_steps_per_s"]
    with open(results / f"figs15_16{args.tag}_summary.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["learner", *cols, "trials_reached"])
        for x, s in zip(learners, summaries):
            w.writerow([x, *[s.get(c) for c in cols], s.get("partial", s.get("trials"))])
    lines = [f"# Figs. 15-16: RPROP against TD-FALCON, CAT state, 8 predators, 16×16 ({args.trials} trials, "
             f"{args.seeds} seeds)", "",
             f"Last {args.window}-trial window, mean ± std over seeds; steps are those of captures (– when there "
             "were none). Command: `python examples/pursuit_figs15_16.py`"
             + (f" --variant {args.variant}" if args.tag else "")
             + (f" {' '.join(args.extra)}" if args.extra else "") + ".", "",
             "| learner | success | steps to capture | collision | escape | time-out | wall s | agent-steps/s "
             "| paper | note |",
             "|---|---|---|---:|---:|---:|---:|---:|---|---|"]
    for x, s in zip(learners, summaries):
        lines.append(f"| {x} | {fmt(s['success'], s['success_std'], 3)} | {fmt(s['steps'], s['steps_std'], 2)} | "
                     f"{s['collision']:.3f} | {s['escape']:.3f} | {s['timeout']:.3f} | {s['wall_time_s']:.0f} | "
                     f"{s['agent_steps_per_s']:,.0f} | {PAPER[x]} | "
                     + (f"stopped at trial {s['partial']} |" if "partial" in s else "|"))
    (results / f"figs15_16{args.tag}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_figures(args: Args, curves: dict[str, dict[str, list[float]]], results: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_falcon.trainers.plots import draw_curve

    for num, metric in ((15, "success"), (16, "steps")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for x, d in curves.items():
            draw_curve(ax, d, metric, {"td_falcon": "TD-FALCON", "rprop": "RPROP"}[x])
        ax.set_title(f"CAT, 8 predators, 16×16, {args.seeds} seeds" + (f", {args.variant}" if args.tag else ""),
                     fontsize=10)
        if ax.lines:
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(results / f"fig{num}{args.tag}_{metric}.png", dpi=110)
        plt.close(fig)


def parse() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    d = Args()
    add_backend_arguments(parser)
    for name in ("trials", "seeds", "seed", "jobs"):
        parser.add_argument(f"--{name}", type=int, default=getattr(d, name))
    parser.add_argument("--variant", choices=("paper", "catchable"), default=d.variant,
                        help="paper: the rules as printed; catchable: the stand-in configs")
    parser.add_argument("--runs", default=d.runs, help="folder holding pursuit_figs12_14/ and pursuit_figs15_16/")
    parser.add_argument("--results", default=d.results)
    parser.add_argument("--tiny", action="store_true", help="a smoke run in a temporary folder")
    parser.add_argument("--report-only", action="store_true", help="tabulate what is on disk, run nothing")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="extra trainer overrides for both runs")
    a = parser.parse_args()
    for name in ("trials", "seeds", "jobs"):
        if getattr(a, name) < 1:
            parser.error(f"--{name}={getattr(a, name)} must be >= 1")
    args = Args(trials=a.trials, seeds=a.seeds, seed=a.seed, jobs=a.jobs, backend=a.backend, ray_address=a.ray_address, runs=a.runs, results=a.results,
                extra=a.overrides, report_only=a.report_only, variant=a.variant)
    if a.tiny:
        tmp = Path(tempfile.mkdtemp(prefix="pursuit_"))
        args = Args(trials=3, seeds=2, window=1, runs=str(tmp / "runs"), results=str(tmp / "results"),
                    extra=["logging.figures=false", "env.num_predators=3", *a.overrides], variant=a.variant)
    return args


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
