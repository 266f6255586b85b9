"""Random-policy throughput of PettingZoo's SISL pursuit, printed as one JSON line.

Runs in a separate interpreter that has ``pettingzoo[sisl]`` (it cannot share the
project's venv: see ``benchmarks/bench_envs.py``). Default game: 16×16, 8 pursuers,
30 evaders, ``max_cycles=500``, the parallel API, uniform random actions.

Usage::

    /tmp/pzvenv/bin/python benchmarks/_pettingzoo_pursuit.py --seconds 5
"""
from __future__ import annotations

import argparse
import json
import time


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="wall time of each timed repeat")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    import numpy as np
    import pettingzoo

    try:
        from pettingzoo.sisl import pursuit_v4 as pursuit
        name = "pursuit_v4"
        env = pursuit.parallel_env()
    except Exception:  # newer PettingZoo deprecates v4 in favour of v5 (same game, adds state())
        from pettingzoo.sisl import pursuit_v5 as pursuit
        name = "pursuit_v5"
        env = pursuit.parallel_env()
    rng = np.random.default_rng(0)
    env.reset(seed=0)
    n_actions = env.action_space(env.possible_agents[0]).n

    def run(seconds: float) -> tuple[int, int, float]:
        agent_steps = env_steps = 0
        env.reset(seed=int(rng.integers(1 << 31)))
        start = time.perf_counter()
        while time.perf_counter() - start < seconds:
            actions = {a: int(rng.integers(n_actions)) for a in env.agents}
            _, _, term, trunc, _ = env.step(actions)
            agent_steps += len(actions)
            env_steps += 1
            if not env.agents or all(term[a] or trunc[a] for a in term):
                env.reset(seed=int(rng.integers(1 << 31)))
        return agent_steps, env_steps, time.perf_counter() - start

    run(0.5)  # warm-up
    best = max((run(args.seconds) for _ in range(args.repeats)), key=lambda r: r[0] / r[2])
    print(json.dumps({"env": name, "pettingzoo": pettingzoo.__version__,
                      "agents": len(env.possible_agents), "agent_steps_per_s": best[0] / best[2],
                      "env_steps_per_s": best[1] / best[2], "us_per_step": best[2] / best[1] * 1e6}))


if __name__ == "__main__":
    main()
