"""Memory over a long run: the process's resident memory (RSS) and the nodes per agent, window by
window, of a TD-FALCON training with a node cap (``learner.max_nodes``, ``learner.on_full``).

With ``on_full="skip"`` a network at its cap learns no input that would need a new node, so its
weights stop growing; the run's memory should then level off. The benchmark prints a table
(every tenth of the run), states the machine, checks that no agent went past the cap and
writes a plot of RSS and nodes against trials.

Run: ``python benchmarks/bench_memory.py [--config minefield_lab] [--trials 100000] [--max-nodes 300]
[--on-full skip] [--window 1000] [--out PNG]``.
"""
from __future__ import annotations

import argparse
import os
import resource
import tempfile
import time

from _machine import ROOT, cpu_name, load_average


def rss_mb() -> float:
    """The resident memory now (``VmRSS``), else the peak so far, in MiB."""
    try:
        with open("/proc/self/status") as f:
            return next(int(line.split()[1]) for line in f if line.startswith("VmRSS")) / 1024
    except (OSError, StopIteration):
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="minefield_lab")
    ap.add_argument("--agents", type=int, default=1)
    ap.add_argument("--seeds", type=int, default=1)
    ap.add_argument("--trials", type=int, default=100_000)
    ap.add_argument("--window", type=int, default=1000)
    ap.add_argument("--max-nodes", type=int, default=300)
    ap.add_argument("--on-full", choices=("skip", "error"), default="skip")
    ap.add_argument("--out", default=str(ROOT / "docs" / "results" / "bench_memory.png"))
    args = ap.parse_args()
    import torch

    from torchrl_falcon.trainers import Trainer
    from torchrl_falcon.trainers.config import experiment_config

    torch.set_num_threads(1)
    print(f"machine: {cpu_name()}, {os.cpu_count()} cores, torch {torch.__version__}, one thread; {load_average()}")
    cfg = experiment_config([f"config={args.config}", f"agents={args.agents}", f"seeds={args.seeds}",
                             f"trials={args.trials}", f"window={args.window}", f"learner.max_nodes={args.max_nodes}",
                             f"learner.on_full={args.on_full}", "progress=false", "logging.figures=false",
                             "threads=1", f"out={tempfile.mkdtemp()}"])
    points = [(0, rss_mb(), 0.0)]
    start = time.perf_counter()

    def sample(trainer, rows):
        for row in rows:
            nodes = trainer.learner.nodes()
            if int(nodes.max()) > args.max_nodes:
                raise AssertionError(f"an agent holds {int(nodes.max())} nodes, past max_nodes={args.max_nodes}")
            points.append((int(row["trial"]), rss_mb(), float(nodes.float().mean())))

    Trainer(cfg, callbacks=[sample]).train()
    wall = time.perf_counter() - start
    step = max(1, len(points) // 10)
    lines = [f"`{args.config}`, {args.agents} agent(s), {args.seeds} seed(s), max_nodes={args.max_nodes}, "
             f"on_full={args.on_full}; {wall:.0f} s", "", "| trial | RSS MiB | nodes per agent |", "|---:|---:|---:|"]
    for trial, rss, nodes in points[::step] + ([points[-1]] if (len(points) - 1) % step else []):
        lines.append(f"| {trial:,} | {rss:.0f} | {nodes:.0f} |")
    late = [rss for trial, rss, _ in points if trial >= args.trials // 2]
    lines += ["", f"RSS over the second half of the run: {min(late):.0f}-{max(late):.0f} MiB"]
    print("\n".join(lines))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.4))
    ax.plot([p[0] for p in points], [p[1] for p in points], label="RSS (MiB)")
    ax.set_xlabel("Trials")
    ax.set_ylabel("RSS (MiB)")
    ax2 = ax.twinx()
    ax2.plot([p[0] for p in points], [p[2] for p in points], color="tab:orange", label="nodes per agent")
    ax2.set_ylabel("Nodes per agent")
    ax.set_title(f"{args.config}, max_nodes={args.max_nodes}, on_full={args.on_full}")
    fig.tight_layout()
    fig.savefig(args.out, dpi=110)
    print("wrote", args.out)


if __name__ == "__main__":
    main()
