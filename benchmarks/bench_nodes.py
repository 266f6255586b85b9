"""End-to-end TD-FALCON throughput against network size: agent-steps/s at 100 to 15,000 nodes per agent.

A trainer of the minefield task (4 vehicles, immediate reward, ``--params``: a parameter set
or :data:`~torchrl_falcon.trainers.sweep.MINEFIELD_VARIANTS` name, the best set by default; or
``--config`` a pursuit config, as named)
is built for 1 and for 10 seeds; its networks are then filled to ``N`` committed nodes each
with templates drawn from the task (states of a random rollout, complement-coded as the
policy codes them; random actions; random values), and ``--steps`` collector steps, each with
its update, are timed, and apart from the whole the policy's ``forward`` (act), the env's
``step_and_maybe_reset`` (env) and the learner's update (learn); the rest is the collector's
bookkeeping. Growing a real network to 15,000 nodes takes hours, and the time of a
step depends on the node count, not on what the nodes hold, so the table shows how the cost
grows with the networks. With ``--base REV`` the same is timed for an earlier revision (in a
temporary git worktree), alternated base / head / head / base, the faster of each side tabled.

Run: ``python benchmarks/bench_nodes.py [--config NAME] [--params SET] [--base REV] [--nodes 100,1000,5000,15000] [--steps 100] [--out FILE]``.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time

from _machine import (ROOT, base_and_head, cpu_name, emit, head_label, load_average, run_side,  # noqa: E402
                      time_calls)

#: the parts of a step timed apart: the policy's forward, the env's step_and_maybe_reset, the update
PARTS = ("act", "env", "learn")


def fill(policy, env, nodes: int, seed: int) -> None:
    """Give every network of ``policy`` ``nodes`` committed nodes drawn from ``env``'s states."""
    import torch

    net, G = policy.net, policy.num_networks
    gen = torch.Generator().manual_seed(seed)
    steps = max(1, -(-nodes // env.batch_size[0]))
    obs = env.rollout(steps, break_when_any_done=False)["next", "agents", "observation"]
    obs = obs.reshape(-1, obs.shape[-1])
    pick = torch.randint(0, obs.shape[0], (G, nodes), generator=gen)
    state = policy.encoder(obs[pick])  # [G, N, D]
    action = torch.nn.functional.one_hot(torch.randint(0, policy.num_actions, (G, nodes), generator=gen),
                                         policy.num_actions).float()
    q = torch.rand(G, nodes, generator=gen)
    net._ensure_capacity(nodes + 2)
    with torch.no_grad():
        for k, t in enumerate((state, action, torch.stack((q, 1 - q), -1))):
            getattr(net, f"weights_{k}")[:, :nodes] = t.to(net.weights_0.dtype)
        net.num_committed.fill_(nodes)


def overrides(config: str, params: str) -> list[str]:
    """The overrides of a minefield ``config`` (4 vehicles, parameter set ``params``); a pursuit config runs as named."""
    from torchrl_falcon.trainers.sweep import minefield_params

    return minefield_params(params, "immediate") + ["agents=4"] if config.startswith("minefield") else []


def child(config: str, params: str, nodes: list[int], steps: int) -> None:
    """Time every (seeds, nodes) with the ``torchrl_falcon`` on ``sys.path``; print one JSON line."""
    import torch

    import torchrl_falcon
    from torchrl_falcon.trainers.config import apply_overrides, load_config
    from torchrl_falcon.trainers.trial_loop import Trainer

    torch.set_num_threads(1)
    rows = {}
    for seeds in (1, 10):
        for n in nodes:
            out = tempfile.mkdtemp()
            cfg = apply_overrides(load_config(config), overrides(config, params) + [
                f"seeds={seeds}", "trials=1000000", "progress=false", f"out={out}"])
            trainer = Trainer(cfg)
            trainer._build()
            fill(trainer.learner.policy, trainer.env, n, seed=n)
            spent = {}
            time_calls(spent, "act", trainer.learner.policy, "forward")
            time_calls(spent, "env", trainer.env, "step_and_maybe_reset")
            it = iter(trainer.collector)

            handoff = getattr(trainer, "_handoff", None)  # the collector writes each step there

            def step():
                batch = next(it)
                batch = handoff.pop() if handoff is not None else batch
                start = time.perf_counter()
                trainer.learner.update(batch)
                spent["learn"] = spent.get("learn", 0.0) + time.perf_counter() - start
                return int(batch["agents", "mask"].sum())

            for _ in range(10):
                step()
            spent.clear()
            start, agent_steps = time.perf_counter(), 0
            for _ in range(steps):
                agent_steps += step()
            wall = time.perf_counter() - start
            trainer.collector.shutdown()
            rows[f"{seeds}x{n}"] = {"ms": wall / steps * 1e3, "rate": agent_steps / wall,
                                    **{k: v / steps * 1e3 for k, v in spent.items()}}
    print(json.dumps({"rows": rows, "package": os.path.dirname(torchrl_falcon.__file__)}))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--config", default="minefield_immediate",
                    help="the named config (default minefield_immediate; a pursuit config runs as named)")
    ap.add_argument("--params", default="rays_near", help="the minefield parameter set (default rays_near)")
    ap.add_argument("--nodes", default="100,1000,5000,15000", help="comma-separated nodes per agent")
    ap.add_argument("--steps", type=int, default=100, help="timed collector steps per size (default 100)")
    ap.add_argument("--base", default=None, help="an earlier git revision to time beside this checkout")
    ap.add_argument("--out", default=None, help="also write the table as markdown here")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    try:
        nodes = [int(v) for v in args.nodes.split(",")]
    except ValueError:
        nodes = []
    if not nodes or min(nodes) < 1:
        ap.error(f"--nodes={args.nodes!r} must be comma-separated integers >= 1")
    if args.steps < 1:
        ap.error(f"--steps={args.steps} must be >= 1")
    if args.child:
        return child(args.config, args.params, nodes, args.steps)
    load = load_average()
    run = lambda root: run_side(root, __file__, ["--child", "--config", args.config, "--params", args.params, "--nodes", args.nodes,  # noqa
                                                 "--steps", str(args.steps)])["rows"]
    base = None
    if args.base:
        faster = lambda a, b: {k: min(a[k], b[k], key=lambda r: r["ms"]) for k in a}  # noqa: E731
        base, head, rev = base_and_head(ap, args.base, run, faster)
        against = f"base `{rev}` against this checkout ({head_label()}), alternated base / head / head / base"
    else:
        head = run(ROOT)
        against = f"this checkout ({head_label()})"
    task = (f"Minefield 16×16, 4 vehicles, immediate reward, `{args.params}`" if args.config.startswith("minefield")
            else f"`config={args.config}`")
    lines = [f"Machine: {cpu_name()}, torch threads 1; {load}. {against}. {task}; networks filled to N nodes each; "
             f"{args.steps} collector steps with their updates.", "",
             "| seeds | nodes per agent | " + ("base ms per step | base agent-steps/s | " if base else "")
             + "ms per step | agent-steps/s |" + (" speed-up |" if base else "")
             + " act ms | env ms | learn ms |" + (" base act / env / learn ms |" if base else ""),
             "|---:|---:|" + "---:|" * (9 if base else 5)]
    for key, row in head.items():
        seeds, n = key.split("x")
        cells = [seeds, f"{int(n):,}"]
        if base:
            cells += [f"{base[key]['ms']:.2f}", f"{base[key]['rate']:,.0f}"]
        cells += [f"{row['ms']:.2f}", f"{row['rate']:,.0f}"]
        if base:
            cells.append(f"{base[key]['ms'] / row['ms']:.2f}x")
        cells += [f"{row[k]:.2f}" for k in PARTS]
        if base:
            cells.append(" / ".join(f"{base[key][k]:.2f}" for k in PARTS))
        lines.append("| " + " | ".join(cells) + " |")
    emit(f"`python benchmarks/bench_nodes.py {' '.join(sys.argv[1:])}`\n\n" + "\n".join(lines), args.out,
         "TD-FALCON throughput against network size")


if __name__ == "__main__":
    main()
