"""How the CAT team's success scales with the field size and the number of predators.

Beyond the paper (issue 7): TD-FALCON CAT teams with the paper's pursuit parameters, one
trainer run per (predators ``K``, field size) cell, 10 seeds batched in each, then under
``docs/results/pursuit/``:

* ``scaling_<prey>.csv`` / ``scaling_<prey>.md``: the last 100-trial window of every cell
  (mean ± std over seeds), and the same for masked-random predators (``learner=random``);
* ``scaling_<prey>.png``: success against ``K`` (16×16) and against the size (``K`` = 8).

**Capture rule for fewer than 8 predators.** The paper's capture ("completely surrounded":
all 8 neighbour cells held) needs 8 predators. A team of ``K < 8`` captures when ``K`` of the
prey's 8 neighbours hold a predator (``env.capture_neighbours=K``): every predator is next to
the prey. The prey can then still move; it is a changed rule, named in every row.

The env is that of ``examples/pursuit_figs12_14.py`` (``env.move_order=predators_first``);
``--prey`` picks the prey policy (default ``escape``, the paper's; ``random`` and
``stationary`` are named deviations). Extra ``key=value`` arguments go to every run.

Usage::

    python examples/pursuit_scaling.py --trials 1000 --jobs 2
    python examples/pursuit_scaling.py --prey stationary --trials 1000
    python examples/pursuit_scaling.py --report-only
    python examples/pursuit_scaling.py --tiny
"""
from __future__ import annotations

import argparse
import csv
import hashlib
import os
import tempfile
from dataclasses import dataclass, field
from pathlib import Path

from torchrl_falcon.trainers.sweep import run_many, summary_on_disk

ROOT = Path(__file__).resolve().parents[1]
PREYS = ("escape", "random", "stationary")
LEARNERS = ("td_falcon", "random")


@dataclass
class Args:
    trials: int = 1000
    seeds: int = 10
    seed: int = 0
    jobs: int = 1
    prey: str = "escape"
    predators: tuple[int, ...] = (2, 4, 8)   # on the 16x16 field
    sizes: tuple[int, ...] = (8, 16, 24)     # with 8 predators
    runs: str = str(ROOT / "runs" / "pursuit_scaling")
    results: str = str(ROOT / "docs" / "results" / "pursuit")
    window: int = 100
    extra: list[str] = field(default_factory=list)
    report_only: bool = False

    def cells(self) -> list[tuple[int, int]]:
        """(K, size) cells: the K sweep on 16x16, then the size sweep with 8 predators."""
        out = [(k, 16) for k in self.predators] + [(8, s) for s in self.sizes]
        return list(dict.fromkeys(out))


def run_dir(args: Args, learner: str, k: int, size: int) -> Path:
    tag = "" if not args.extra else "_" + hashlib.sha1(" ".join(args.extra).encode()).hexdigest()[:8]
    return Path(args.runs) / args.prey / f"{learner}_k{k}_s{size}{tag}"


def overrides(args: Args, learner: str, k: int, size: int) -> list[str]:
    return ["config=pursuit_cat", f"learner={learner}", *(["learner.params=pursuit", "learner.complement_dims=none"]
                                                          if learner == "td_falcon" else []),
            "env.move_order=predators_first", f"env.prey_policy={args.prey}", f"env.num_predators={k}",
            f"env.size={size}", f"env.capture_neighbours={min(k, 8)}", f"trials={args.trials}",
            f"seeds={args.seeds}", f"seed={args.seed}", f"window={args.window}", "threads=1", "progress=false",
            "logging.figures=false", f"out={run_dir(args, learner, k, size)}", *args.extra]


def main(args: Args) -> None:
    jobs = [(x, k, s) for (k, s) in args.cells() for x in LEARNERS]
    if args.report_only:
        jobs = [j for j in jobs if (run_dir(args, *j) / "metrics.csv").exists()]
        summaries = [summary_on_disk(run_dir(args, *j)) for j in jobs]
    else:
        summaries = run_many([overrides(args, *j) for j in jobs], jobs=args.jobs)
    results = Path(args.results)
    results.mkdir(parents=True, exist_ok=True)
    rows = {j: s for j, s in zip(jobs, summaries)}
    write_table(args, rows, results)
    write_figure(args, rows, results)


def write_table(args: Args, rows: dict, results: Path) -> None:
    cols = ["success", "success_std", "steps", "collision", "escape", "timeout", "nodes", "wall_time_s"]
    with open(results / f"scaling_{args.prey}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["learner", "predators", "size", "capture_neighbours", *cols, "trials_reached"])
        for (x, k, s), summ in rows.items():
            w.writerow([x, k, s, min(k, 8), *[summ.get(c) for c in cols], summ.get("partial", summ.get("trials"))])
    lines = [f"# CAT team scaling: prey `{args.prey}`, {args.trials} trials, {args.seeds} seeds", "",
             f"Last {args.window}-trial window, mean ± std over seeds. A capture needs `capture_neighbours` "
             "predators next to the prey (8 = the paper's rule). Command: "
             f"`python examples/pursuit_scaling.py --prey {args.prey} --trials {args.trials}`"
             + (f" {' '.join(args.extra)}" if args.extra else "") + ".", "",
             "| predators | size | capture needs | TD-FALCON success | random success | TD-FALCON steps "
             "| collision | escape | time-out | nodes/agent | wall s |",
             "|---:|---:|---:|---|---|---:|---:|---:|---:|---:|---:|"]
    for (k, s) in args.cells():
        t, r = rows.get(("td_falcon", k, s)), rows.get(("random", k, s))
        if t is None:
            continue
        steps = "–" if t["steps"] != t["steps"] else f"{t['steps']:.1f}"
        rand = "–" if r is None else f"{r['success']:.3f} ± {r['success_std']:.3f}"
        part = f" (stopped at {t['partial']})" if "partial" in t else ""
        lines.append(f"| {k} | {s} | {min(k, 8)} | {t['success']:.3f} ± {t['success_std']:.3f}{part} | {rand} | "
                     f"{steps} | {t['collision']:.3f} | {t['escape']:.3f} | {t['timeout']:.3f} | {t['nodes']:.0f} | "
                     f"{t['wall_time_s']:.0f} |")
    (results / f"scaling_{args.prey}.md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


def write_figure(args: Args, rows: dict, results: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.6), sharey=True)
    for ax, (label, sweep) in zip(axes, (("predators (16×16)", [(k, 16) for k in args.predators]),
                                         ("field size (8 predators)", [(8, s) for s in args.sizes]))):
        for x, style in (("td_falcon", "o-"), ("random", "s--")):
            pts = [(c, rows[(x, *c)]) for c in sweep if (x, *c) in rows]
            if not pts:
                continue
            xs = [c[0] if label.startswith("predators") else c[1] for c, _ in pts]
            ax.errorbar(xs, [p["success"] for _, p in pts], yerr=[p["success_std"] for _, p in pts], fmt=style,
                        capsize=3, label={"td_falcon": "TD-FALCON CAT", "random": "random team"}[x])
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel(f"success, last {args.window} trials")
    axes[0].legend(fontsize=8)
    fig.suptitle(f"prey {args.prey!r}, {args.trials} trials, {args.seeds} seeds", fontsize=10)
    fig.tight_layout()
    fig.savefig(results / f"scaling_{args.prey}.png", dpi=110)
    plt.close(fig)


def ints(text: str, name: str, low: int) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise SystemExit(f"--{name}={text!r} must be comma-separated ints") from None
    if not values or min(values) < low:
        raise SystemExit(f"--{name}={text!r}: every value must be >= {low}")
    return values


def parse() -> Args:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    d = Args()
    for name in ("trials", "seeds", "seed", "jobs"):
        parser.add_argument(f"--{name}", type=int, default=getattr(d, name))
    parser.add_argument("--prey", choices=PREYS, default=d.prey)
    parser.add_argument("--predators", default=",".join(map(str, d.predators)), help="K sweep on 16x16")
    parser.add_argument("--sizes", default=",".join(map(str, d.sizes)), help="size sweep with 8 predators")
    parser.add_argument("--runs", default=d.runs)
    parser.add_argument("--results", default=d.results)
    parser.add_argument("--tiny", action="store_true", help="a smoke run in a temporary folder")
    parser.add_argument("--report-only", action="store_true", help="tabulate what is on disk, run nothing")
    parser.add_argument("overrides", nargs="*", metavar="key=value", help="extra trainer overrides for every run")
    a = parser.parse_args()
    for name in ("trials", "seeds", "jobs"):
        if getattr(a, name) < 1:
            parser.error(f"--{name}={getattr(a, name)} must be >= 1")
    args = Args(trials=a.trials, seeds=a.seeds, seed=a.seed, jobs=a.jobs, prey=a.prey,
                predators=ints(a.predators, "predators", 1), sizes=ints(a.sizes, "sizes", 4), runs=a.runs,
                results=a.results, extra=a.overrides, report_only=a.report_only)
    if a.tiny:
        tmp = Path(tempfile.mkdtemp(prefix="pursuit_scaling_"))
        args = Args(trials=3, seeds=2, window=1, predators=(2,), sizes=(8,), runs=str(tmp / "runs"),
                    results=str(tmp / "results"), extra=list(a.overrides))
    return args


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main(parse())
