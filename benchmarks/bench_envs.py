"""Random-policy throughput of the package's envs: agent-steps per second.

Three ways of stepping the same env, in the same run:

* ``raw``: the env's own ``_step`` plus ``_reset`` of the finished fields, i.e. the
  cost of the simulation itself, without TorchRL's bookkeeping;
* ``loop``: ``rand_action`` + ``env.step_and_maybe_reset``, what a collector does;
* ``rollout``: ``env.rollout(T, break_when_any_done=False)``, which also stacks the
  trajectory.

Usage::

    python benchmarks/bench_envs.py                 # full table, writes docs/results/bench_envs.md
    python benchmarks/bench_envs.py --quick         # B in {1, 64}, K in {1, 4}: a smoke run
"""
from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_falcon.envs import MinefieldEnv

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            cpu = next(line.split(":", 1)[1].strip() for line in f if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    return (f"{cpu}, {os.cpu_count()} logical cores, torch {torch.__version__} "
            f"({torch.get_num_threads()} threads), Python {platform.python_version()}")


def _steps_for(B: int) -> int:
    return max(20, min(400, 40_000 // B))


def time_raw(env, T: int) -> float:
    td = env.reset()
    B = env.batch_size[0]
    start = time.perf_counter()
    for _ in range(T):
        td = env._step(env.rand_action(td))
        done = td["done"]
        if done.any():
            td = env._reset(TensorDict({"_reset": done}, batch_size=env.batch_size))
    del B
    return time.perf_counter() - start


def time_loop(env, T: int) -> float:
    td = env.reset()
    start = time.perf_counter()
    for _ in range(T):
        _, td = env.step_and_maybe_reset(env.rand_action(td))
    return time.perf_counter() - start


def time_rollout(env, T: int) -> float:
    start = time.perf_counter()
    env.rollout(T, break_when_any_done=False)
    return time.perf_counter() - start


def bench_minefield(batch_sizes, agent_counts, repeats: int = 3):
    rows = []
    for K in agent_counts:
        for B in batch_sizes:
            env = MinefieldEnv(num_agents=K, batch_size=[B], seed=0)
            T = _steps_for(B)
            time_loop(env, 5)  # warm-up
            row = {"B": B, "K": K, "T": T}
            for name, fn in (("raw", time_raw), ("loop", time_loop), ("rollout", time_rollout)):
                best = min(fn(env, T) for _ in range(repeats))
                row[name] = B * K * T / best
                row[name + "_us"] = best / T * 1e6
            rows.append(row)
            print(f"  minefield B={B:>5} K={K}: raw {row['raw'] / 1e6:.3f} M/s, loop {row['loop'] / 1e6:.3f} M/s, "
                  f"rollout {row['rollout'] / 1e6:.3f} M/s", flush=True)
    return rows


def table(rows) -> str:
    lines = ["| B | K | raw agent-steps/s | µs/step | loop agent-steps/s | µs/step | rollout agent-steps/s | µs/step |",
             "|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['B']} | {r['K']} | {r['raw']:,.0f} | {r['raw_us']:,.0f} | {r['loop']:,.0f} | "
                     f"{r['loop_us']:,.0f} | {r['rollout']:,.0f} | {r['rollout_us']:,.0f} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only, nothing written")
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "bench_envs.md"))
    args = parser.parse_args()
    batch_sizes = (1, 64) if args.quick else (1, 64, 1024, 4096)
    agent_counts = (1, 4) if args.quick else (1, 4, 8)
    print("machine:", machine())
    rows = bench_minefield(batch_sizes, agent_counts, repeats=1 if args.quick else 3)
    text = ("## Minefield (16×16, 10 mines, masked random policy)\n\n"
            f"Machine: {machine()}.\n"
            "Best of 3 timings; one agent-step is one vehicle's sense-act cycle (ended vehicles "
            "count until their field resets). Command: `python benchmarks/bench_envs.py`.\n\n"
            + table(rows) + "\n")
    print(text)
    if not args.quick:
        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        previous = out.read_text() if out.exists() else ""
        # keep other envs' sections (e.g. Pursuit) that follow the Minefield one
        rest = previous.split("\n## ", 1)[1] if "\n## " in previous else ""
        rest = rest if rest and not rest.startswith("Minefield") else ""
        out.write_text("# Environment throughput\n\n" + text + ("\n## " + rest if rest else ""))
        print("wrote", out)


if __name__ == "__main__":
    main()
