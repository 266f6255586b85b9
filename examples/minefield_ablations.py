"""Ablations on the 16x16 minefield: the effect of each open choice on 4-vehicle success.

Which choices carry the result? Each row changes **one** switch from a base
and keeps everything else, 4 vehicles, immediate reward, 3000 trials, 10 seeds batched:

* from the **paper** base (Section V-C as printed, the env's defaults): the lab's reward
  rule ``Q = r``, match tracking with the overwrite rule, and the start facing the target;
* from the **lab** base (the authors' code's learner parameters, the env's defaults): each
  env choice the lab code makes differently (start facing the target, sequential moves, the
  octant bearing, vehicle sonars that also see the boundary), target range in the state, the
  paper's exploration schedule, and all the lab code's env choices at once;
* from the **rays_keep** base (the best set so far, ``sweep.MINEFIELD_VARIANTS``), one
  switch *taken away* at a time: the kept rays, the fallback, the part tests, the vehicle or
  bearing part, the sample-mean values, the initial Q 0, taking turns and facing the target.
  Its switches depend on each other (the kept rays need the fallback, the fallback needs the
  parts), so leaving one out of the best set is what shows which of them carry it.

The base rows are the 3000-trial runs of ``examples/minefield_figs3_5.py`` (run here
if missing). Every run is resumable.

Writes ``docs/results/minefield/ablations.md`` (the table), ``ablations.csv`` and
``ablations_success.png`` (success curves of every row, grouped by base).

Usage::

    python examples/minefield_ablations.py --jobs 2     # every row (about 5 min per row per core)
    python examples/minefield_ablations.py --only lab   # the rows from one base
    python examples/minefield_ablations.py --only rays_keep --jobs 2   # the best set, one switch out
    python examples/minefield_ablations.py --report-only
    python examples/minefield_ablations.py --tiny       # smoke run in a temporary folder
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

#: the lab code's env choices (shared/docs/FALCON_NOTES.md), switched on together in one row.
LAB_ENV = ["env.initial_heading=target", "env.move_order=sequential", "env.bearing_rule=octant",
           "env.vehicle_sonar=vehicles_or_boundary"]

#: the lab set's value rules (``td_falcon_config.FALCON_CONFIGS["lab"]``): ``Q = r`` learned by eq. (5).
LAB_VALUES = ["learner.td_learning_schedule=fixed", "learner.value_learning=fuzzy_and", "learner.td_learning_rate=0.5",
              "learner.reward_as_target=true", "learner.td_discount=0.5"]
#: the switches that leave no part test on (rays_keep without its parts).
NO_PARTS = ["learner.readout.part_vigilance=none", "learner.readout.action_vigilance=false",
            "learner.readout.part_fallback=false", "learner.readout.fallback_keep=none"]
#: the bases a row can start from: learner sets, or a sweep.MINEFIELD_VARIANTS name.
BASES = ("paper", "lab", "rays_keep")

#: (row name, base, the one change, what it is).
ROWS = [
    ("paper", "paper", [], "Section V-C as printed (base)"),
    ("paper+reward_as_target", "paper", ["learner.reward_as_target=true"], "learn Q = r (the lab's immediate rule)"),
    ("paper+match_tracking", "paper", ["learner.match_tracking=true", "learner.overwrite_on_state_match=true"],
     "match tracking + overwrite on a perfect state match"),
    ("paper+heading=target", "paper", ["env.initial_heading=target"], "start facing the target"),
    ("lab", "lab", [], "the lab code's learner parameters (base)"),
    ("lab+heading=target", "lab", ["env.initial_heading=target"], "start facing the target"),
    ("lab+sequential", "lab", ["env.move_order=sequential"], "vehicles move one after another"),
    ("lab+octant", "lab", ["env.bearing_rule=octant"], "the lab's octant bearing rule"),
    ("lab+sonar_boundary", "lab", ["env.vehicle_sonar=vehicles_or_boundary"], "vehicle sonars also see the edge"),
    ("lab+target_range", "lab", ["env.target_range=true"], "target range in the state"),
    ("lab+paper_exploration", "lab", ["learner.epsilon=0.6", "learner.epsilon_decay=0.002", "learner.epsilon_min=0"],
     "the paper's ε schedule (0.6, -0.002 per trial)"),
    ("lab+lab_env", "lab", LAB_ENV, "all four lab-code env choices at once"),
    ("paper+rho_reward=0.9", "paper", ["learner.rho=0.5,0.2,0.9"], "reward vigilance 0.9 instead of 0.5"),
    ("lab+td_rho_reward=0.9", "lab", ["learner.reward_as_target=false", "learner.rho=0.2,0.2,0.9"],
     "the TD target (γ 0.5) with reward vigilance 0.9 (two switches: `learner.params=vigilant`, its Figs. 3-5 run)"),
    ("paper+rho_reward=0.9+replace", "paper", ["learner.rho=0.5,0.2,0.9", "learner.value_learning=replace"],
     "reward vigilance 0.9 and a node stores Q_new (two switches; they fix the pursuit learner, see "
     "docs/results/pursuit.md)"),
    ("lab+td_rho_reward=0.9+replace", "lab", ["learner.reward_as_target=false", "learner.rho=0.2,0.2,0.9",
                                              "learner.value_learning=replace"],
     "the vigilant set with a node storing Q_new (three switches)"),
    ("lab+turns", "lab", ["env.move_order=turns"],
     "vehicles take turns, each sensing the field after the vehicles before it moved"),
    ("lab+overwrite=state_action", "lab", ["learner.overwrite_match=state_action"],
     "the overwrite rule fires only on a node of the same state and action (one node per exact (state, action))"),
    ("lab+rho_reward=0.9", "lab", ["learner.rho=0.2,0.2,0.9"],
     "reward vigilance 0.9 under the lab's Q = r: a 0 (mine, collision) no longer matches a node holding the "
     "step utility, so match tracking makes a narrower node"),
    ("lab+replace", "lab", ["learner.value_learning=replace"],
     "a node stores the new Q instead of the fuzzy AND of eq. (5), so a node's Q can rise again"),
    ("lab+rho_reward=0.9+target_range", "lab", ["learner.rho=0.2,0.2,0.9", "env.target_range=true"],
     "reward vigilance 0.9 under Q = r, with the target range in the state (two switches): the step utility "
     "U = 1/(1 + r) the nodes are split by is then a function of the state the choice function sees"),
    ("lab+tie_break=upper", "lab", ["learner.readout.tie_break=upper"],
     "equal highest Q (the all-zero ties of mechanism 2) goes to the action whose node's value interval reaches "
     "highest, i.e. that also absorbed better values, before the coin"),
    ("lab+rho_state=0.5", "lab", ["learner.rho=0.5,0.2,0.5"],
     "the paper's printed vigilances (state 0.5, action 0.2, reward 0.5) on the lab base, whose state vigilance is "
     "0.2: narrower state boxes, so a learned 0 spreads over fewer states"),
    ("rays_keep", "rays_keep", [],
     "the best set: lab + turns + facing the target, a vigilance of its own per sonar ray and for the bearing, "
     "readouts from the move's nodes with a fallback that keeps the move's ray, sample-mean Q (base)"),
    ("rays_keep-keep", "rays_keep", ["learner.readout.fallback_keep=none"],
     "the fallback may read a node that fails the ray the move takes (this is `rays_mean`)"),
    ("rays_keep-fallback", "rays_keep", ["learner.readout.part_fallback=false", "learner.readout.fallback_keep=none"],
     "no fallback: a move with no node passing the parts reads the uncommitted node (two switches: keep needs it)"),
    ("rays_keep-parts", "rays_keep", NO_PARTS,
     "no part tests, only the whole-state vigilance (the parts, the move's own nodes, the fallback and keep go "
     "together)"),
    ("rays_keep-vehicle_part", "rays_keep", ["learner.readout.part_vigilance=mine_sonar[*]:0.6,target_bearing:1.0",
                                             "learner.readout.fallback_keep=mine_sonar[@]"],
     "no vigilance of its own for the vehicle sonar rays (nor kept in the fallback)"),
    ("rays_keep-bearing_part", "rays_keep", ["learner.readout.part_vigilance=mine_sonar[*]:0.6,vehicle_sonar[*]:0.6"],
     "no vigilance of its own for the target bearing"),
    ("rays_keep-sample_mean", "rays_keep", LAB_VALUES,
     "the lab's `Q = r` learned by eq. (5) (a node's Q can only fall) instead of each node's sample mean"),
    ("rays_keep-initial_q", "rays_keep", ["learner.initial_q=0.5"], "the lab's initial Q 0.5 instead of 0"),
    ("rays_keep-turns", "rays_keep", ["env.move_order=simultaneous"], "the vehicles move at once (the env default)"),
    ("rays_keep-facing", "rays_keep", ["env.initial_heading=random"],
     "a random initial heading (the env default) instead of facing the target"),
]

#: the order the rows are run in (most telling first); the table keeps the order of ROWS.
RUN_ORDER = ["lab+heading=target", "lab+sequential", "lab+octant", "lab+lab_env", "lab+paper_exploration",
             "paper+rho_reward=0.9", "paper+reward_as_target", "lab+target_range", "lab+sonar_boundary",
             "paper+match_tracking", "paper+heading=target", "paper+rho_reward=0.9+replace",
             "lab+td_rho_reward=0.9+replace", "lab+overwrite=state_action", "lab+turns", "lab+rho_reward=0.9",
             "lab+replace", "lab+rho_reward=0.9+target_range",
             "lab+tie_break=upper", "lab+rho_state=0.5", "rays_keep-keep", "rays_keep-fallback", "rays_keep-parts",
             "rays_keep-sample_mean", "rays_keep-turns", "rays_keep-facing", "rays_keep-vehicle_part",
             "rays_keep-bearing_part", "rays_keep-initial_q"]

#: rows whose run lives elsewhere (a longer run of the same config, started by its own
#: command): never started here, read where it got to.
FOLDERS = {"lab+td_rho_reward=0.9": ("minefield_figs3_5", "vigilant_immediate_4av", 3000)}


@dataclass
class Args:
    trials: int = 1500          # compared at this trial
    base_trials: int = 3000     # the base rows are the Figs. 3-5 runs (3000 trials)
    seeds: int = 10
    seed: int = 0
    agents: int = 4
    jobs: int = 1
    backend: str = "local"       # or "ray": each run a Ray task
    ray_address: str | None = None
    only: tuple[str, ...] = BASES
    runs: str = str(ROOT / "runs")
    results: str = str(ROOT / "docs" / "results" / "minefield")
    window: int = 100
    extra: list[str] = field(default_factory=list)
    report_only: bool = False
    rows: tuple[str, ...] = ()  # run only these rows (empty: every row not yet run); the table shows all


def run_dir(args: Args, name: str, base: str) -> Path:
    if name == base:  # the base rows are the Figs. 3-5 runs
        return Path(args.runs) / "minefield_figs3_5" / f"{base}_immediate_{args.agents}av"
    if name in FOLDERS and args.agents == 4:
        return Path(args.runs) / FOLDERS[name][0] / FOLDERS[name][1]
    return Path(args.runs) / "minefield_ablations" / name


def overrides(args: Args, name: str, base: str, change: list[str]) -> list[str]:
    # the base rows are the Figs. 3-5 runs: the same items as examples/minefield_figs3_5.py
    longer = name == base or (name in FOLDERS and args.agents == 4)
    trials = max(args.trials, args.base_trials) if longer else args.trials
    return ["config=minefield_immediate", f"agents={args.agents}", f"trials={trials}", f"seeds={args.seeds}",
            f"seed={args.seed}", f"window={args.window}", "threads=1", "progress=false",
            f"out={run_dir(args, name, base)}", *minefield_params(base, "immediate"), *change, *args.extra]


def reached(args: Args, row) -> bool:
    """True when the row's folder holds a run of the same config that got to ``args.trials``
    (or holds a longer run of it, which is never restarted here: it is read where it got to)."""
    from torchrl_falcon.trainers.config import read_config
    from torchrl_falcon.trainers.plots import read_metrics
    from torchrl_falcon.trainers.sweep import config_of

    folder = run_dir(args, row[0], row[1])
    if not (folder / "config.json").exists():
        return False
    on_disk, wanted = read_config(folder / "config.json"), config_of(overrides(args, *row[:3]))
    if on_disk.trainer.trials < wanted.trainer.trials:
        return False
    longer = on_disk.trainer.trials > wanted.trainer.trials
    on_disk.trainer.trials = wanted.trainer.trials
    on_disk.trainer.out = wanted.trainer.out = str(folder.resolve())  # the same folder, however spelled
    if on_disk != wanted:
        return False
    return longer or ((folder / "metrics.csv").exists() and read_metrics(folder)["trial"][-1] >= args.trials)


def main(args: Args) -> None:
    rows = [r for r in ROWS if r[1] in args.only]
    if not args.report_only:
        todo = [r for r in rows if not reached(args, r) and not (r[0] in FOLDERS and args.agents == 4)
                and (not args.rows or r[0] in args.rows)]
        todo.sort(key=lambda r: RUN_ORDER.index(r[0]) if r[0] in RUN_ORDER else -1)
        run_many([overrides(args, *r[:3]) for r in todo], jobs=args.jobs, backend=args.backend, ray_address=args.ray_address)
    rows, summaries = at_trial(args, rows)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    write_table(args, rows, summaries, results)
    write_figure(args, rows, results)


def at_trial(args: Args, rows):
    """Each row's window ending at ``args.trials`` (or its last window, marked partial)."""
    from torchrl_falcon.trainers.plots import read_metrics

    kept, summaries = [], []
    for row in rows:
        run = run_dir(args, row[0], row[1])
        if not (run / "metrics.csv").exists():
            continue
        d = read_metrics(run)
        i = next((i for i, t in enumerate(d["trial"]) if t >= args.trials), len(d["trial"]) - 1)
        s = {k: v[i] for k, v in d.items()}
        if d["trial"][i] < args.trials:
            s["partial"] = int(d["trial"][i])
        if d["trial"][-1] > args.trials:
            s["later"] = (int(d["trial"][-1]), d["success"][-1])
        kept.append(row)
        summaries.append(s)
    return kept, summaries


def write_table(args: Args, rows, summaries, results: Path) -> None:
    cols = ["success", "success_std", "normalized_steps", "normalized_steps_std", "mine", "collision", "timeout",
            "nodes", "nodes_std"]
    with open(results / "ablations.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["row", "base", "change", *cols])
        for (name, base, change, _), s in zip(rows, summaries):
            w.writerow([name, base, " ".join(change), *[s.get(c) for c in cols]])
    base_success = {n: s["success"] for (n, b, _, _), s in zip(rows, summaries) if n == b}
    lines = [f"# Minefield ablations: {args.agents} vehicles, immediate reward, {args.seeds} seeds, at trial "
             f"{args.trials}", "",
             f"One switch at a time from a base row; the {args.window}-trial window ending at trial {args.trials}, "
             "mean ± std over seeds. Δ is the change in success from the row's base. "
             + ("From the `rays_keep` base each row takes one switch away. " if "rays_keep" in args.only else "")
             + f"Command: `{command(args)}`.",
             "", "| row | change | success | Δ | normalized steps | mine | collision | time-out | nodes/agent | note |",
             "|---|---|---|---:|---|---:|---:|---:|---|---|"]
    for (name, base, change, what), s in zip(rows, summaries):
        # a row stopped early is not compared with its base at the table's trial
        delta = s["success"] - base_success[base] if base in base_success and name != base \
            and "partial" not in s else None
        lines.append(f"| {name} | {what}{' (`' + ' '.join(change) + '`)' if change else ''} | "
                     f"{s['success']:.3f} ± {s['success_std']:.3f} | {'' if delta is None else f'{delta:+.3f}'} | "
                     f"{s['normalized_steps']:.2f} ± {s['normalized_steps_std']:.2f} | {s['mine']:.3f} | "
                     f"{s['collision']:.3f} | {s['timeout']:.3f} | {s['nodes']:.0f} ± {s['nodes_std']:.0f} | "
                     + (f"stopped at trial {s['partial']} |" if "partial" in s else
                        f"{s['later'][1]:.3f} at trial {s['later'][0]} |" if "later" in s else "|"))
    (results / "ablations.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def command(args: Args) -> str:
    """The command line that writes this table (the options that differ from the defaults)."""
    d, parts = Args(), ["python examples/minefield_ablations.py"]
    if args.only != d.only:
        parts.append(f"--only {','.join(args.only)}")
    for name in ("trials", "seeds", "seed", "agents"):
        if getattr(args, name) != getattr(d, name):
            parts.append(f"--{name} {getattr(args, name)}")
    if Path(args.results).resolve() != Path(d.results).resolve():
        results = Path(args.results).resolve()
        parts.append(f"--results {results.relative_to(ROOT) if results.is_relative_to(ROOT) else results}")
    return " ".join(parts + args.extra)


def write_figure(args: Args, rows, results: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from torchrl_falcon.trainers.plots import draw_curve

    bases = [b for b in args.only if any(r[1] == b for r in rows)]
    fig, axes = plt.subplots(1, len(bases), figsize=(6 * len(bases), 4), squeeze=False)
    for ax, base in zip(axes[0], bases):
        for name, b, _, _ in rows:
            if b == base:
                draw_curve(ax, run_dir(args, name, b), "success", name)
        ax.set_title(f"one switch from the {base} base ({args.agents} AV, immediate)", fontsize=10)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(results / "ablations_success.png", dpi=110)
    plt.close(fig)


def parse() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    d = Args()
    add_backend_arguments(parser)
    for name in ("trials", "seeds", "seed", "agents", "jobs"):
        parser.add_argument(f"--{name}", type=int, default=getattr(d, name))
    parser.add_argument("--only", default=",".join(d.only), help=f"bases to run, comma-separated: {', '.join(BASES)}")
    parser.add_argument("--runs", default=d.runs)
    parser.add_argument("--results", default=d.results)
    parser.add_argument("--tiny", action="store_true", help="a smoke run in a temporary folder")
    parser.add_argument("--report-only", action="store_true", help="tabulate what is on disk, run nothing")
    parser.add_argument("--rows", default="", help="comma-separated row names to run (default: every row not yet "
                        "run); the table shows every row on disk")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="extra trainer overrides for every run")
    a = parser.parse_args()
    only = tuple(a.only.split(","))
    bad = sorted(set(only) - set(BASES))
    if bad:
        parser.error(f"--only={a.only!r}: unknown base(s) {bad}; valid are {list(BASES)}")
    rows = tuple(r for r in a.rows.split(",") if r)
    bad = sorted(set(rows) - {r[0] for r in ROWS})
    if bad:
        parser.error(f"--rows={a.rows!r}: unknown row(s) {bad}; valid are {[r[0] for r in ROWS]}")
    args = Args(trials=a.trials, seeds=a.seeds, seed=a.seed, agents=a.agents, jobs=a.jobs, backend=a.backend, ray_address=a.ray_address, only=only, runs=a.runs,
                results=a.results, extra=a.overrides, report_only=a.report_only, rows=rows)
    if a.tiny:
        tmp = Path(tempfile.mkdtemp(prefix="ablations_"))
        args = Args(trials=3, base_trials=3, seeds=2, window=1, agents=2, only=("lab",), runs=str(tmp / "runs"),
                    results=str(tmp / "results"), extra=["logging.figures=false", *a.overrides])
    return args


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
