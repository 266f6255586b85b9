"""TD-FALCON, RPROP, BP and random play on third-party TorchRL envs, at equal env steps.

Gymnasium's ``CartPole-v1`` (one agent, 4 unbounded state dims, 2 actions) and PettingZoo's
MPE ``simple_spread_v4`` (3 agents, 18 unbounded dims each, 5 actions, 25-step episodes,
negative distance rewards). Every learner reads the env through
:class:`~torchrl_falcon.modules.env_adapter.EnvAdapter` with its defaults (TD-FALCON's
``generic`` set, the BP and RPROP Q-learners of the minefield figures), and all explore with
the same decayed ε-greedy schedule (:data:`EXPLORATION`). Each learner gets the same env steps
per seed; the seeds are the env's batch (``SerialEnv``), one network per seed and agent.

Keeps every episode in ``runs/third_party/episodes.csv`` (a finished task and learner is not
run again), and writes ``docs/results/third_party.md`` (the mean return of the last 20% of the
steps, mean ± std over seeds, and where TD-FALCON stands), ``docs/results/third_party/returns.csv``
(the mean return per seed and twentieth of the steps) and ``returns.png`` (return against env
steps, ±1 std over seeds shaded).

Usage::

    python examples/third_party.py                      # both tasks, 5 seeds
    python examples/third_party.py --tasks gym:CartPole-v1 --steps 20000
    python examples/third_party.py --report-only        # tabulate what runs/third_party holds
    python examples/third_party.py --tiny               # smoke run (seconds), in a temp dir
"""
from __future__ import annotations

import argparse
import csv
import math
import tempfile
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector
from tqdm.auto import tqdm

from torchrl_falcon.trainers.config import apply_overrides, experiment_config

ROOT = Path(__file__).resolve().parents[1]
LEARNERS = ("td_falcon", "rprop", "bp", "random")
LABELS = {"td_falcon": "TD-FALCON", "rprop": "RPROP", "bp": "BP", "random": "random"}
#: env steps per seed for each task (CartPole's episodes grow as a learner improves; MPE's last 25)
TASKS = {"gym:CartPole-v1": 10_000, "pettingzoo:mpe2.simple_spread_v4": 5_000}
#: the exploration of every learner: ε 0.5, minus 0.002 per episode, floor 0.005
EXPLORATION = ["learner.epsilon=0.5", "learner.epsilon_decay=0.002", "learner.epsilon_min=0.005"]


def run(task: str, learner: str, seeds: int, steps: int, seed: int = 0) -> list[tuple[int, int, float]]:
    """Train ``learner`` on ``task`` for ``steps`` env steps per seed; every episode's ``(seed,
    env step at its end, return)``."""
    from torchrl_falcon.trainers.registry import ENVS, LEARNERS as REGISTRY

    overrides = [f"env={task}", f"learner={learner}", f"seeds={seeds}"]
    if learner != "random":
        overrides += EXPLORATION
    cfg = experiment_config(overrides)
    if learner != "td_falcon":  # the env's default config names td_falcon; keep its env options
        cfg = apply_overrides(cfg, [f"learner={learner}"])
    torch.manual_seed(seed)
    env = ENVS[cfg.env].make(cfg.env_options, batch_size=seeds, seed=seed, device="cpu")
    agent = REGISTRY[learner].cls(env, cfg.learner_options, seed + 1)
    collector = Collector(env, agent.policy, frames_per_batch=seeds, total_frames=seeds * steps,
                          auto_register_policy_transforms=False)
    episodes = []
    for t, batch in enumerate(collector):
        agent.update(batch)
        done = batch["next", "done"].reshape(seeds, -1)[:, -1]
        if bool(done.any()):
            agent.end_trials(done)
            ret = torch.stack([batch["next"].get(k).reshape(seeds, -1).float().mean(-1)
                               for k in batch["next"].keys(True, True)
                               if (k if isinstance(k, str) else k[-1]) == "episode_reward"]).mean(0)
            episodes += [(int(s), t + 1, float(ret[s])) for s in done.nonzero()[:, 0]]
    collector.shutdown()
    return episodes


def curve(episodes, seeds: int, steps: int, bins: int = 20):
    """Mean return of the episodes ending in each of ``bins`` equal spans of env steps, per seed;
    then the mean and std over seeds (NaN-free bins only)."""
    edges = [steps * (i + 1) / bins for i in range(bins)]
    per_seed = torch.full((seeds, bins), math.nan)
    for s in range(seeds):
        for i in range(bins):
            lo = 0 if i == 0 else edges[i - 1]
            vals = [r for (sd, t, r) in episodes if sd == s and lo < t <= edges[i]]
            if vals:
                per_seed[s, i] = sum(vals) / len(vals)
    return edges, per_seed


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--tasks", default=",".join(TASKS), help="comma-separated env=TASK names")
    p.add_argument("--learners", default=",".join(LEARNERS))
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--steps", type=int, default=None, help="env steps per seed (default: per task, TASKS)")
    p.add_argument("--runs", default=str(ROOT / "runs" / "third_party"), help="where every episode is kept")
    p.add_argument("--out", default=str(ROOT / "docs" / "results"), help="the page, CSV and figure go here")
    p.add_argument("--threads", type=int, default=1, help="torch threads (default 1: one run per core)")
    p.add_argument("--report-only", action="store_true", help="tabulate the episodes already in --runs")
    p.add_argument("--tiny", action="store_true", help="a smoke run of a few steps into a temp dir")
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    if args.seeds < 1:
        raise SystemExit(f"--seeds={args.seeds} must be >= 1")
    tasks, learners = args.tasks.split(","), args.learners.split(",")
    for name in learners:
        if name not in LEARNERS:
            raise SystemExit(f"--learners: {name!r} is not one of {LEARNERS}")
    if args.tiny:
        args.runs = args.out = tempfile.mkdtemp()
        args.steps, args.seeds = 60, 2
    runs, out = Path(args.runs), Path(args.out)
    runs.mkdir(parents=True, exist_ok=True)
    episodes_csv = runs / "episodes.csv"
    done: dict = {}
    if episodes_csv.exists():
        with open(episodes_csv, newline="") as f:
            for row in csv.DictReader(f):
                key = (row["task"], row["learner"], int(row["steps"]), int(row["seeds"]))
                done.setdefault(key, ([], float(row["wall_s"])))[0].append(
                    (int(row["seed"]), int(row["env_step"]), float(row["return"])))
    for task in tasks:
        steps = args.steps or TASKS.get(task, 10_000)
        for learner in tqdm(learners, desc=task, unit="learner"):
            key = (task, learner, steps, args.seeds)
            if key in done or args.report_only:
                continue
            start = time.perf_counter()
            done[key] = (run(task, learner, args.seeds, steps), time.perf_counter() - start)
            new = not episodes_csv.exists()
            with open(episodes_csv, "a", newline="") as f:  # each finished cell is kept at once
                w = csv.writer(f)
                if new:
                    w.writerow(["task", "learner", "steps", "seeds", "wall_s", "seed", "env_step", "return"])
                w.writerows([(*key, f"{done[key][1]:.1f}", sd, t, r) for sd, t, r in done[key][0]])
    report(done, tasks, learners, args.seeds, args.steps, out)


def report(done: dict, tasks, learners, seeds: int, steps_arg, out: Path) -> None:
    """The page ``third_party.md``, ``third_party/returns.csv`` (return per seed and span of env
    steps) and ``third_party/returns.png`` under ``out``."""
    (out / "third_party").mkdir(parents=True, exist_ok=True)
    table, curves, binned, final = [], {}, [], {}
    for task in tasks:
        steps = steps_arg or TASKS.get(task, 10_000)
        for learner in learners:
            if (task, learner, steps, seeds) not in done:
                continue
            episodes, wall = done[task, learner, steps, seeds]
            edges, per_seed = curve(episodes, seeds, steps)
            curves[task, learner] = (edges, per_seed)
            binned += [(task, learner, s, int(e), f"{float(per_seed[s, i]):.3f}")
                       for s in range(seeds) for i, e in enumerate(edges)]
            late = [[r for (s, t, r) in episodes if s == k and t > 0.8 * steps] for k in range(seeds)]
            by_seed = torch.tensor([sum(v) / len(v) for v in late if v])  # seeds with an episode there
            early = [[r for (s, t, r) in episodes if s == k and t <= 0.2 * steps] for k in range(seeds)]
            first = torch.tensor([sum(v) / len(v) for v in early if v])
            final[task, learner] = (float(by_seed.mean()), float(by_seed.std(unbiased=False)), float(first.mean()))
            table.append((task, learner, steps, float(by_seed.mean()), float(by_seed.std(unbiased=False)),
                          len(episodes), len(by_seed), wall))
    with open(out / "third_party" / "returns.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["task", "learner", "seed", "env_step_bin_end", "mean_return"])
        w.writerows(binned)
    lines = ["# Third-party TorchRL envs", "",
             f"`python examples/third_party.py` ({seeds} seeds batched per run, one torch thread). Every "
             "learner reads the env through `EnvAdapter` with its defaults (TD-FALCON's `generic` set), all "
             "explore with ε 0.5, minus 0.002 per episode, floor 0.005, and each gets the same env steps per "
             "seed. The return is the mean over the episodes that ended in the last 20% of the steps, then "
             "mean ± std over seeds.", "",
             "| task | learner | env steps per seed | return (seeds) | episodes | wall s |",
             "|---|---|---:|---|---:|---:|"]
    for task, learner, steps, mean, std, n, k, wall in table:
        lines.append(f"| `{task}` | {LABELS[learner]} | {steps:,} | {mean:.1f} ± {std:.1f} ({k}) | {n:,} | "
                     f"{wall:.0f} |")
    lines += ["", "![returns](third_party/returns.png)", ""]
    for task in tasks:
        if (task, "td_falcon") not in final:
            continue
        ours, spread, start = final[task, "td_falcon"]
        others = []
        for k in learners:
            if k == "td_falcon" or (task, k) not in final:
                continue
            theirs, their_spread, _ = final[task, k]
            if abs(ours - theirs) <= max(spread, their_spread):
                others.append(f"level with {LABELS[k]}'s {theirs:.1f} (within the spread over seeds)")
            else:
                others.append(f"{'above' if ours > theirs else 'below'} {LABELS[k]}'s {theirs:.1f}")
        lines.append(f"- `{task}`: TD-FALCON went from {start:.1f} in the first 20% of the steps to {ours:.1f} "
                     f"in the last, " + ", ".join(others) + ".")
    (out / "third_party.md").write_text("\n".join(lines) + "\n")
    _plot(curves, tasks, learners, out / "third_party" / "returns.png")
    print("\n".join(lines))
    print("wrote", out / "third_party.md")


def _plot(curves, tasks, learners, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(tasks), figsize=(5 * len(tasks), 3.6), squeeze=False)
    for ax, task in zip(axes[0], tasks):
        for learner in learners:
            if (task, learner) not in curves:
                continue
            edges, per_seed = curves[task, learner]
            mean = per_seed.nanmean(0)
            std = torch.tensor([float(c[~c.isnan()].std(unbiased=False)) if (~c.isnan()).sum() > 1 else 0.0
                                for c in per_seed.T])
            line, = ax.plot(edges, mean, label=LABELS[learner], lw=1.5)
            ax.fill_between(edges, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
        ax.set_title(task.split(":", 1)[1])
        ax.set_xlabel("Env steps per seed")
        ax.set_ylabel("Episode return")
        ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    main()
