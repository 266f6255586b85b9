"""Reproduce Figs. 12-14 of Xiao & Tan: 8 TD-FALCON predators against an escaping prey on the
16x16 field, with the three state strategies of Table II, 10,000 trials, 10 seeds.

Top to bottom: one trainer run per strategy (``non_cooperative``, ``all_bearing``, ``cat``;
parallel over ``--jobs`` processes, resumed or reused when on disk), then under
``docs/results/pursuit/``:

* ``figs12_14_summary.csv`` / ``figs12_14.md``: the last 100-trial window of each strategy
  (mean ± std over seeds) and the first trial whose window reached 95% success, beside the
  paper's figures;
* ``figs12_14_curves.csv``: every logged window of each strategy (the runs' ``metrics.csv``
  rows, a ``state`` column first), so the curves outlive the run folders;
* ``fig12_success.png``, ``fig13_steps.png``, ``fig14_nodes.png``: success rate, steps to
  capture and cognitive nodes per agent against trials, the three strategies overlaid with
  the spread over seeds shaded, drawn from ``figs12_14_curves.csv``.

Env: predators move after the prey (``env.move_order=predators_first``). With the env's
default simultaneous moves a predator may not follow the prey into the cell it leaves, and
then no team can ever capture the escaping prey (a census of every capturable placement,
``docs/results/pursuit.md``); the paper does not state the order.

Parameters: the paper's pursuit set (Section VI-C: α = 0.001, β = 1, ρ̄ = 0.9 on every
channel, ε = 0.6 decaying by 0.0004 per trial, α_Q = 0.5, γ_Q = 0.01), ``learner.params=pursuit``.
Extra ``key=value`` arguments are applied to every run (e.g. ``env.move_order=predators_first``);
a run with overrides gets its own folder, so the paper-parameter runs are never overwritten.

Variants: ``--variant catchable`` runs each state's catchable stand-in,
``config=pursuit_<state>_catchable``: the predators take turns and sense after the one before
moved, the escape prey pauses at 40% of its moves (``docs/deviations.md``), the state vigilance
is 0.95, the sonar and the prey's bearing and distance bin are parts of their own that a move's
readout keeps, a node stores its new Q and learns it as a sample mean, and the cooperative
states' hybrid reward uses the exact team centre; the paper's ε schedule, α, β and γ are kept.
``--variant turns`` runs the same configs with a stationary prey (:data:`TURNS`). A variant
runs into ``runs/pursuit_figs12_14_<variant>/`` and writes ``figs12_14_<variant>.md`` (beside
the paper-parameter rows of ``figs12_14_summary.csv`` when those are on disk),
``figs12_14_<variant>_summary.csv``, ``figs12_14_<variant>_curves.csv`` and
``fig12_<variant>_success.png`` / ``fig13_<variant>_steps.png`` / ``fig14_<variant>_nodes.png``.

Usage::

    python examples/pursuit_figs12_14.py --jobs 2          # the three strategies
    python examples/pursuit_figs12_14.py --variant turns --trials 1800   # the named deviations
    python examples/pursuit_figs12_14.py --variant catchable --jobs 2     # the catchable stand-in
    python examples/pursuit_figs12_14.py --states cat      # one strategy
    python examples/pursuit_figs12_14.py --report-only     # tabulate what is on disk
    python examples/pursuit_figs12_14.py --tiny            # smoke run in a temporary folder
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
STATES = ("non_cooperative", "all_bearing", "cat")

#: what the paper reports (Section VI-D, Figs. 12-14).
PAPER = {"non_cooperative": "< 85% success", "all_bearing": "95% after about 6,500 trials",
         "cat": "95% after about 6,500 trials; > 95% at 19.50 steps after 10,000; fewest nodes"}


@dataclass
class Args:
    trials: int = 10_000        # the paper: 10,000
    seeds: int = 10             # the paper averages 10 runs
    seed: int = 0
    states: tuple[str, ...] = STATES
    jobs: int = 1
    backend: str = "local"       # or "ray": each run a Ray task
    ray_address: str | None = None
    runs: str = str(ROOT / "runs" / "pursuit_figs12_14")
    results: str = str(ROOT / "docs" / "results" / "pursuit")
    window: int = 100
    extra: list[str] = field(default_factory=list)
    report_only: bool = False
    variant: str = "paper"      # or "turns": the named deviations (TURNS)


def run_dir(args: Args, state: str) -> Path:
    extra = "" if not args.extra else "_" + hashlib.sha1(" ".join(args.extra).encode()).hexdigest()[:8]
    return Path(args.runs) / f"{state}{extra}"


#: applied to every run of the paper variant (see the module docstring).
ENV = ["env.move_order=predators_first"]

#: ``--variant turns``: each state's catchable config (``config=pursuit_<state>_catchable``: turns
#: and the learner switches) with a stationary prey in place of the pausing escape prey.
TURNS = ["env.prey_policy=stationary", "env.prey_pause=0.0"]
#: ``--variant catchable``: each state's catchable config as it is (the escape prey pausing at
#: 40% of its moves).
VARIANTS = ("paper", "turns", "catchable")


def tag(variant: str) -> str:
    """``""`` for the paper variant, else ``"_<variant>"``: what the variant's run folder and
    files add to the paper variant's names (a ValueError for an unknown variant)."""
    if variant not in VARIANTS:
        raise ValueError(f"variant={variant!r} is not one of {list(VARIANTS)}")
    return "" if variant == "paper" else f"_{variant}"


def deviations(variant: str, state: str) -> list[str]:
    """The env and learner overrides of ``variant`` for ``state``."""
    if not tag(variant):
        return list(ENV)
    return [] if variant == "catchable" else list(TURNS)  # on the catchable config


def overrides(args: Args, state: str) -> list[str]:
    config = f"pursuit_{state}" if args.variant == "paper" else f"pursuit_{state}_catchable"
    return [f"config={config}", *deviations(args.variant, state), f"trials={args.trials}",
            f"seeds={args.seeds}", f"seed={args.seed}", f"window={args.window}", "threads=1", "progress=false",
            f"out={run_dir(args, state)}", *args.extra]


def stem(args: Args) -> str:
    """``figs12_14`` or ``figs12_14_<variant>``: the prefix of the files written."""
    return f"figs12_14{tag(args.variant)}"


def main(args: Args) -> None:
    states = list(args.states)
    if args.report_only:
        states = [s for s in states if (run_dir(args, s) / "metrics.csv").exists()]
        summaries = [summary_on_disk(run_dir(args, s)) for s in states]
    else:
        summaries = run_many([overrides(args, s) for s in states], jobs=args.jobs, backend=args.backend, ray_address=args.ray_address)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    write_table(args, states, summaries, results)
    from torchrl_falcon.trainers.plots import write_curves

    curves = write_curves(results / f"{stem(args)}_curves.csv", {s: run_dir(args, s) for s in states}, key="state")
    write_figures(args, curves, results)


def first_trial_at(run: Path, level: float = 0.95) -> int | None:
    """The end trial of the first window whose mean success reached ``level``."""
    from torchrl_falcon.trainers.plots import read_metrics

    d = read_metrics(run)
    return next((int(t) for t, s in zip(d["trial"], d["success"]) if s >= level), None)


def steps_cell(summ: dict) -> str:
    """Mean ± std steps to capture, or – when no window trial was a capture (NaN)."""
    steps = summ.get("steps")
    return "–" if steps is None or steps != steps else f"{steps:.2f} ± {summ['steps_std']:.2f}"


SUMMARY_COLS = ["success", "success_std", "steps", "steps_std", "collision", "escape", "timeout", "nodes", "nodes_std",
                "wall_time_s", "agent_steps_per_s"]


def table_row(setting: str, s: str, summ: dict, r) -> str:
    """One markdown row of the table (``summ`` a run summary or a summary-CSV row)."""
    f = {k: float(summ[k]) if summ.get(k) not in (None, "") else float("nan") for k in SUMMARY_COLS}
    partial = summ.get("partial")
    return (f"| {setting} | {s} | {f['success']:.3f} ± {f['success_std']:.3f} | {steps_cell(f)} | "
            f"{f['collision']:.3f} | {f['escape']:.3f} | {f['timeout']:.3f} | "
            f"{f['nodes']:.0f} ± {f['nodes_std']:.0f} | "
            f"{'never' if r in (None, '') else r} | {f['wall_time_s']:.0f} | {f['agent_steps_per_s']:,.0f} | "
            f"{PAPER[s]} | " + (f"stopped at trial {partial} |" if partial not in (None, "") else "|"))


def write_table(args: Args, states, summaries, results: Path) -> None:
    reach = [first_trial_at(run_dir(args, s)) for s in states]
    with open(results / f"{stem(args)}_summary.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["state", *SUMMARY_COLS, "first_trial_95", "partial"])
        for s, summ, r in zip(states, summaries, reach, strict=True):
            w.writerow([s, *[summ.get(c) for c in SUMMARY_COLS], r, summ.get("partial")])
    command = " ".join(["python examples/pursuit_figs12_14.py",
                        *([] if args.variant == "paper" else [f"--variant {args.variant}"]), *args.extra])
    lines = [f"# Figs. 12-14: 8 TD-FALCON predators, 16×16 pursuit ({args.trials} trials, {args.seeds} seeds)", "",
             f"Last {args.window}-trial window, mean ± std over seeds; steps are those of captures (– when there were "
             f"none). Command: `{command}`.", ""]
    rows = [table_row(args.variant, s, summ, r) for s, summ, r in zip(states, summaries, reach, strict=True)]
    if args.variant == "catchable":
        lines += ["The `catchable` rows run each state's stand-in, `config=pursuit_<state>_catchable` (the predators "
                  "take turns; the escape prey pauses at 40% of its moves; docs/deviations.md).", ""]
    elif args.variant != "paper":
        lines += [f"The `{args.variant}` rows run each state's `config=pursuit_<state>_catchable` with "
                  f"`{' '.join(TURNS)}` (a stationary prey; docs/deviations.md).", ""]
        paper = results / "figs12_14_summary.csv"
        if paper.exists():
            with open(paper, newline="") as f:
                rows = [table_row("paper", r["state"], r, r.get("first_trial_95")) for r in csv.DictReader(f)] + rows
            lines += ["The `paper` rows are the paper-parameter runs of `figs12_14_summary.csv` (escape prey, "
                      "`env.move_order=predators_first`, 10,000 trials).", ""]
    lines += ["| setting | state | success | steps to capture | collision | escape | time-out | nodes/agent "
              "| 95% reached at | wall s | agent-steps/s | paper | note |",
              "|---|---|---|---|---:|---:|---:|---|---:|---:|---:|---|---|", *rows]
    (results / f"{stem(args)}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_figures(args: Args, curves: dict[str, dict[str, list[float]]], results: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_falcon.trainers.plots import draw_curve

    for num, metric in ((12, "success"), (13, "steps"), (14, "nodes")):
        fig, ax = plt.subplots(figsize=(6, 4))
        for s, d in curves.items():
            draw_curve(ax, d, metric, s)
        variant = "" if args.variant == "paper" else f", variant {args.variant}"
        ax.set_title(f"8 predators, 16×16, {args.seeds} seeds{variant}", fontsize=10)
        if ax.lines:
            ax.legend(fontsize=8)
        fig.tight_layout()
        fig.savefig(results / f"fig{num}{tag(args.variant)}_{metric}.png", dpi=110)
        plt.close(fig)


def parse() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    d = Args()
    add_backend_arguments(parser)
    for name in ("trials", "seeds", "seed", "jobs"):
        parser.add_argument(f"--{name}", type=int, default=getattr(d, name))
    parser.add_argument("--states", default=",".join(d.states), help=f"comma-separated subset of {STATES}")
    parser.add_argument("--variant", choices=VARIANTS, default=d.variant,
                        help="paper: the paper's rules and parameters; turns: the named deviations (TURNS); "
                             "catchable: the stand-in configs pursuit_<state>_catchable")
    parser.add_argument("--runs", default=None, help="folder of the run folders (default runs/pursuit_figs12_14, "
                        "or runs/pursuit_figs12_14_<variant>)")
    parser.add_argument("--results", default=d.results)
    parser.add_argument("--tiny", action="store_true", help="a smoke run in a temporary folder")
    parser.add_argument("--report-only", action="store_true", help="tabulate what is on disk, run nothing")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="extra trainer overrides for every run")
    a = parser.parse_args()
    states = tuple(a.states.split(","))
    bad = sorted(set(states) - set(STATES))
    if bad:
        parser.error(f"--states={a.states!r}: unknown state(s) {bad}; valid are {list(STATES)}")
    runs = a.runs or f"{d.runs}{tag(a.variant)}"
    args = Args(trials=a.trials, seeds=a.seeds, seed=a.seed, states=states, jobs=a.jobs, backend=a.backend, ray_address=a.ray_address, runs=runs,
                results=a.results, extra=a.overrides, report_only=a.report_only, variant=a.variant)
    if a.tiny:
        tmp = Path(tempfile.mkdtemp(prefix="pursuit_"))
        args = Args(trials=3, seeds=2, window=1, runs=str(tmp / "runs"), results=str(tmp / "results"),
                    extra=["logging.figures=false", "env.num_predators=3", *a.overrides],
                    variant=a.variant)
    return args


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
