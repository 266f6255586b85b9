"""Random-policy throughput of the package's envs: agent-steps per second.

Three ways of stepping the same env, in the same run:

* ``raw``: the env's own ``_step`` plus ``_reset`` of the finished fields, i.e. the
  cost of the simulation itself, without TorchRL's bookkeeping;
* ``loop``: ``rand_action`` + ``env.step_and_maybe_reset``, what a collector does;
* ``rollout``: ``env.rollout(T, break_when_any_done=False)``, which also stacks the
  trajectory.

Pursuit (``--envs pursuit``) times ``PursuitEnv`` with 8 masked-random predators and the
escaping prey, for each state strategy, and PettingZoo's SISL ``pursuit_v4`` in the same
run. PettingZoo cannot live in the project's venv (its ``[sisl]`` extra pulls gymnasium,
pygame and Box2D), so it runs in a separate interpreter given by ``--pz-python`` (or
``$PZ_PYTHON``) through ``benchmarks/_pettingzoo_pursuit.py``. One way to make one::

    python -m venv /tmp/pzvenv4 && /tmp/pzvenv4/bin/pip install pettingzoo==1.24.3 \
        gymnasium pygame-ce pymunk scipy Box2D   # 1.24.3 still has pursuit_v4

Usage::

    python benchmarks/bench_envs.py                 # full table, writes docs/results/bench_envs.md
    python benchmarks/bench_envs.py --quick         # B in {1, 64}, K in {1, 4}: a smoke run
    python benchmarks/bench_envs.py --envs pursuit --threads 1 --pz-python /tmp/pzvenv4/bin/python
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import re
import subprocess
import time
from pathlib import Path

import torch
from tensordict import TensorDict

from _machine import cpu_name  # noqa: E402  (benchmarks/ is on sys.path when run as a script)

from torchrl_falcon.envs import MinefieldEnv, PursuitEnv

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = cpu_name()
    return (f"{cpu}, {os.cpu_count()} logical cores, torch {torch.__version__} "
            f"({torch.get_num_threads()} threads), Python {platform.python_version()}")


def _steps_for(B: int) -> int:
    return max(20, min(400, 40_000 // B))


def time_raw(env, T: int) -> float:
    td = env.reset()
    start = time.perf_counter()
    for _ in range(T):
        td = env._step(env.rand_action(td))
        done = td["done"]
        if done.any():
            td = env._reset(TensorDict({"_reset": done}, batch_size=env.batch_size))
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


def bench_pursuit(batch_sizes, states, repeats: int = 3):
    rows = []
    for state in states:
        for B in batch_sizes:
            env = PursuitEnv(num_predators=8, state=state, prey_policy="escape", batch_size=[B], seed=0)
            T = _steps_for(B)
            time_loop(env, 5)  # warm-up
            row = {"B": B, "K": 8, "T": T, "state": state}
            for name, fn in (("raw", time_raw), ("loop", time_loop), ("rollout", time_rollout)):
                best = min(fn(env, T) for _ in range(repeats))
                row[name] = B * 8 * T / best
                row[name + "_us"] = best / T * 1e6
            rows.append(row)
            print(f"  pursuit {state:>15} B={B:>5}: raw {row['raw'] / 1e6:.3f} M/s, loop {row['loop'] / 1e6:.3f} M/s, "
                  f"rollout {row['rollout'] / 1e6:.3f} M/s", flush=True)
    return rows


def bench_pettingzoo(python: str | None, seconds: float, repeats: int) -> dict | str:
    """PettingZoo pursuit timings from ``python``, or a string saying why there are none."""
    if not python:
        return "no interpreter with pettingzoo[sisl] given (--pz-python or $PZ_PYTHON)"
    script = Path(__file__).with_name("_pettingzoo_pursuit.py")
    try:
        done = subprocess.run([python, str(script), "--seconds", str(seconds), "--repeats", str(repeats)],
                              capture_output=True, text=True, timeout=600)
    except (OSError, subprocess.TimeoutExpired) as err:
        return f"{python} could not run: {err}"
    lines = [line for line in done.stdout.splitlines() if line.startswith("{")]
    if done.returncode or not lines:
        return f"{python} failed: {(done.stderr or done.stdout).strip().splitlines()[-1:]}"
    return json.loads(lines[-1])


def pursuit_table(rows, pz: dict | str) -> str:
    lines = ["| state | B | K | raw agent-steps/s | µs/step | loop agent-steps/s | µs/step | rollout agent-steps/s "
             "| µs/step | loop / PettingZoo |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        ratio = f"{r['loop'] / pz['agent_steps_per_s']:,.1f}×" if isinstance(pz, dict) else "–"
        lines.append(f"| {r['state']} | {r['B']} | {r['K']} | {r['raw']:,.0f} | {r['raw_us']:,.0f} | "
                     f"{r['loop']:,.0f} | {r['loop_us']:,.0f} | {r['rollout']:,.0f} | {r['rollout_us']:,.0f} | "
                     f"{ratio} |")
    if isinstance(pz, dict):
        lines.append(f"| PettingZoo `{pz['env']}` ({pz['pettingzoo']}), parallel API | 1 | {pz['agents']} | – | – | "
                     f"{pz['agent_steps_per_s']:,.0f} | {pz['us_per_step']:,.0f} | – | – | 1× |")
    return "\n".join(lines)


PURSUIT_NOTES = """\
One agent-step is one predator's sense-act cycle; a field that ended is reset at once (`loop`, `raw`)
or by the rollout's auto-reset. PettingZoo's game is not ours: 30 random evaders (ours: one escaping
prey), 5 actions (ours: 9), an evader is removed when surrounded on its 4 sides with the walls
helping (ours: all 8 neighbours, an edge is a loss), rewards +5 catch / +0.01 tag / −0.1 per step
(ours: Table II), 500 cycles (ours: 30), a 7×7×3 local view (ours: 26-80 features), and no
batching (one field per process; ours: `batch_size=[B]`). The ratio compares `loop` rows with
its single field stepped through its parallel API with uniform random actions.

`pursuit_v4` needs PettingZoo <= 1.24.3: 1.27.0 raises `DeprecatedEnv` for it (v5 adds `state()`).
`pip install "pettingzoo[sisl]==1.24.3"` builds box2d-py from source and fails without swig, so the
interpreter here got the binary `Box2D` wheel instead (the recipe at the top of `benchmarks/bench_envs.py`)."""


def write_section(path: Path, title: str, text: str, first: bool = False) -> None:
    """Replace the ``## title…`` section of the markdown file at ``path``, or add it (at the end,
    or before the other sections with ``first``)."""
    previous = path.read_text() if path.exists() else "# Environment throughput\n"
    head, *sections = re.split(r"(?m)^## ", previous)
    body = text[3:] if text.startswith("## ") else text
    match = [i for i, sec in enumerate(sections) if sec.startswith(title)]
    if match:
        sections[match[0]] = body
    else:
        sections.insert(0 if first else len(sections), body)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(head.rstrip("\n") + "\n\n" + "\n".join("## " + sec.rstrip("\n") + "\n" for sec in sections))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="small sizes only, nothing written")
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "bench_envs.md"))
    parser.add_argument("--envs", default="minefield,pursuit", help="comma-separated: minefield, pursuit")
    parser.add_argument("--threads", type=int, default=0, help="torch threads (0: torch's default)")
    parser.add_argument("--pz-python", default=os.environ.get("PZ_PYTHON"),
                        help="interpreter with pettingzoo[sisl] for the PettingZoo pursuit row")
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    envs = set(args.envs.split(","))
    if not envs <= {"minefield", "pursuit"}:
        parser.error(f"--envs={args.envs!r}: expected names from minefield, pursuit")
    batch_sizes = (1, 64) if args.quick else (1, 64, 1024, 4096)
    print("machine:", machine())
    if "minefield" in envs:
        bench_minefield_section(args, batch_sizes)
    if "pursuit" in envs:
        bench_pursuit_section(args, batch_sizes)


def bench_pursuit_section(args, batch_sizes) -> None:
    from torchrl_falcon.envs import PURSUIT_STATES

    states = ("cat",) if args.quick else PURSUIT_STATES
    rows = bench_pursuit(batch_sizes, states, repeats=1 if args.quick else 3)
    pz = bench_pettingzoo(args.pz_python, seconds=1.0 if args.quick else 5.0, repeats=1 if args.quick else 3)
    print("  pettingzoo:", pz, flush=True)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    text = ("## Pursuit (16×16, 8 predators, escaping prey, masked random predators)\n\n"
            f"Machine: {machine()}; load average during the run {load} (a shared machine).\n"
            f"Best of {1 if args.quick else 3} timings. Command: `python benchmarks/bench_envs.py "
            f"--envs pursuit{f' --threads {args.threads}' if args.threads else ''} --pz-python <venv python>`.\n\n"
            + pursuit_table(rows, pz) + "\n\n"
            + (f"PettingZoo: not measured, because {pz}.\n\n" if isinstance(pz, str) else "")
            + PURSUIT_NOTES + "\n")
    print(text)
    if not args.quick:
        write_section(Path(args.out), "Pursuit", text)
        print("wrote", args.out)


def bench_minefield_section(args, batch_sizes) -> None:
    agent_counts = (1, 4) if args.quick else (1, 4, 8)
    rows = bench_minefield(batch_sizes, agent_counts, repeats=1 if args.quick else 3)
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    command = " ".join(["python", "benchmarks/bench_envs.py", *sys.argv[1:]])
    text = ("## Minefield (16×16, 10 mines, masked random policy)\n\n"
            f"Machine: {machine()}; load average before the run {load}.\n"
            "Best of 3 timings; one agent-step is one vehicle's sense-act cycle (ended vehicles "
            f"count until their field resets). Command: `{command}`.\n\n"
            "`raw` is the simulation alone (`_step` + `_reset` of finished fields); `loop` adds "
            "TorchRL's `step_and_maybe_reset` bookkeeping; `rollout` also stacks the trajectory.\n\n"
            + table(rows) + "\n")
    print(text)
    if not args.quick:
        # replaces only the Minefield section, keeping the others (e.g. Pursuit)
        write_section(Path(args.out), "Minefield", text, first=True)
        print("wrote", args.out)


if __name__ == "__main__":
    main()
