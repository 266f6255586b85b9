"""Why TD-FALCON predators fail even an easy pursuit game: how a node learns its Q value.

A small game where a capture is easy to reach: 2 CAT predators on an 8×8 field, a stationary
prey, a capture = both predators next to it (``capture_neighbours=2``), predators move after
the prey (``move_order="predators_first"``). Masked-random predators capture about 1 trial
in 5; a team that walks toward the prey captures every trial.

Each row trains one TD-FALCON team per field (``--fields`` independent runs, batched) for
``--train`` trials and then plays ``--eval`` greedy trials per field without learning. Rows
change one or two learner switches from the paper's pursuit set (Section VI-C). Two
schedules: the paper's ε-greedy with a faster decay (greedy after half the training), and
uniformly random behaviour (ε = 1 throughout), which gives every learner the same kind of
data. A reference row fits the sample mean of the reward of every (state, action) from
random play of all fields pooled, and plays greedily on it: it tells what this state and
reward allow when Q is estimated well.

Also counted in greedy play: the share of moves, by predators not next to the prey, that
went closer to it (moves that ended the trial are not counted).

It writes ``docs/results/pursuit/value_learning.md`` (or ``--out``) and prints the table.

Usage::

    python examples/pursuit_value_learning.py            # about 15 min on 2 cores
    python examples/pursuit_value_learning.py --tiny
"""
from __future__ import annotations

import argparse
import os
import time
from collections import defaultdict
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]

#: (row, parameter set, overrides, behaviour: "schedule" or "random").
ROWS = [
    ("pursuit (paper)", "pursuit", {}, "schedule"),
    ("+ value_learning=replace", "pursuit", dict(value_learning="replace"), "schedule"),
    ("+ value_learning=replace, α_Q=0.1", "pursuit", dict(value_learning="replace", td_learning_rate=0.1),
     "schedule"),
    ("+ value_readout=center", "pursuit", dict(value_readout="center"), "schedule"),
    ("+ initial_q=0.5", "pursuit", dict(initial_q=0.5), "schedule"),
    ("+ match tracking + overwrite", "pursuit", dict(match_tracking=True, overwrite_on_state_match=True),
     "schedule"),
    ("lab set (γ 0.01)", "lab", dict(td_discount=0.01), "schedule"),
    ("vigilant set (γ 0.01)", "vigilant", dict(td_discount=0.01), "schedule"),
    ("pursuit (paper)", "pursuit", {}, "random"),
    ("+ value_readout=center", "pursuit", dict(value_readout="center"), "random"),
    ("+ value_learning=replace", "pursuit", dict(value_learning="replace"), "random"),
    ("+ value_learning=replace, α_Q=0.1", "pursuit", dict(value_learning="replace", td_learning_rate=0.1), "random"),
    ("ρ=(1, 1, 0) + replace, α_Q=0.05 (a table of EMAs)", "pursuit",
     dict(rho=(1.0, 1.0, 0.0), value_learning="replace", td_learning_rate=0.05), "random"),
    ("ρ=(1, 1, 0.9) + overwrite (one node per exact state)", "pursuit",
     dict(rho=(1.0, 1.0, 0.9), overwrite_on_state_match=True), "random"),
    ("ρ=(1, 1, 0.9) + overwrite=state_action (one node per exact (state, action))", "pursuit",
     dict(rho=(1.0, 1.0, 0.9), overwrite_on_state_match=True, overwrite_match="state_action"), "random"),
    ("ρ=(1, 1, 0.9) + overwrite=state_action + replace", "pursuit",
     dict(rho=(1.0, 1.0, 0.9), overwrite_on_state_match=True, overwrite_match="state_action",
          value_learning="replace"), "random"),
]


def make_env(fields: int, seed: int):
    from torchrl_falcon.envs import PursuitEnv

    return PursuitEnv(num_predators=2, size=8, state="cat", prey_policy="stationary", move_order="predators_first",
                      capture_neighbours=2, batch_size=[fields], seed=seed)


def play(env, act, trials: int, learn=None) -> tuple[torch.Tensor, float]:
    """Per-field capture rate ``[B]`` over ``trials`` trials each, and the share of moves
    (predators not next to the prey) that went closer to it."""
    from torchrl_falcon.envs._grid import chebyshev
    from torchrl_falcon.envs.pursuit import SUCCESS

    B = env.batch_size[0]
    wins, ended = torch.zeros(B), torch.zeros(B, dtype=torch.long)
    closer = moves = 0
    td = env.reset()
    while bool((ended < trials).any()):
        d0, live = chebyshev(env._pos, env._prey[:, None]), td["agents", "mask"].clone()
        td = act(td)
        td, nxt = env.step_and_maybe_reset(td)
        d1 = chebyshev(env._pos, env._prey[:, None])
        ends = td["next", "done"][:, 0]  # those fields were reset already: their d1 is a new layout's
        far = live & (d0 > 1) & ((ended < trials) & ~ends)[:, None]
        closer, moves = closer + int((far & (d1 < d0)).sum()), moves + int(far.sum())
        if learn is not None:
            learn(td)
        done = td["next", "done"][:, 0] & (ended < trials)
        wins += (done & (td["next", "outcome"][:, 0] == SUCCESS)).float()
        ended += done.long()
        td = nxt
    return wins / trials, closer / max(moves, 1)


def falcon_row(params: str, overrides: dict, behaviour: str, args) -> tuple[torch.Tensor, float, float]:
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    from torchrl_falcon.modules import TDFalconPolicy

    torch.manual_seed(args.seed)
    env = make_env(args.fields, args.seed)
    sched = dict(epsilon=1.0, epsilon_decay=0.0, epsilon_min=0.0) if behaviour == "random" else \
        dict(epsilon_decay=0.6 / (args.train / 2))
    policy = TDFalconPolicy.for_env(env, params, seed=args.seed, complement_dims=(), **sched, **overrides)
    play(env, policy, args.train, learn=policy.update)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rate, closer = play(env, policy, args.eval)
    return rate, closer, float(policy.net.num_committed.float().mean())


def sample_mean_row(args) -> tuple[torch.Tensor, float, int]:
    """Greedy play on the sample mean of r per (state, action), from random play of all fields."""
    env = make_env(args.fields, args.seed)
    total, count = defaultdict(lambda: torch.zeros(9)), defaultdict(lambda: torch.zeros(9))

    def record(td):
        obs, a, live = td["agents", "observation"], td["agents", "action"], td["agents", "mask"]
        r = td["next", "agents", "reward"][..., 0]
        for b, k in live.nonzero().tolist():
            key = obs[b, k].numpy().tobytes()
            total[key][a[b, k]] += r[b, k]
            count[key][a[b, k]] += 1

    play(env, env.rand_action, args.train, learn=record)
    gen = torch.Generator().manual_seed(args.seed)

    def greedy(td):
        obs, mask = td["agents", "observation"], td["agents", "action_mask"]
        q = torch.zeros(mask.shape)
        for b in range(mask.shape[0]):
            for k in range(mask.shape[1]):
                key = obs[b, k].numpy().tobytes()
                if key in total:
                    q[b, k] = total[key] / count[key].clamp(min=1)
        q = q.masked_fill(~mask, -1.0) + 1e-6 * torch.rand(q.shape, generator=gen)
        td["agents", "action"] = q.argmax(-1)
        return td

    rate, closer = play(make_env(args.fields, args.seed + 1), greedy, args.eval)
    return rate, closer, len(total)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--fields", type=int, default=10, help="independent runs, batched")
    parser.add_argument("--train", type=int, default=200, help="training trials per field")
    parser.add_argument("--eval", type=int, default=40, help="greedy trials per field")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "pursuit" / "value_learning.md"))
    parser.add_argument("--tiny", action="store_true", help="2 fields, 4 training trials, 2 greedy trials")
    args = parser.parse_args()
    for name in ("fields", "train", "eval"):
        if getattr(args, name) < 1:
            parser.error(f"--{name}={getattr(args, name)} must be >= 1")
    if args.tiny:
        args.fields, args.train, args.eval = 2, 4, 2
        args.out = os.path.join(os.environ.get("TMPDIR", "/tmp"), "pursuit_value_learning_tiny.md")
    torch.set_num_threads(1)
    start = time.time()
    env = make_env(args.fields, args.seed)
    random_rate, random_closer = play(env, env.rand_action, args.eval)
    lines = ["# Pursuit value learning: 2 CAT predators, 8×8, stationary prey, capture = both adjacent", "",
             f"{args.fields} independent runs (fields, seed {args.seed}), {args.train} training trials each, then "
             f"{args.eval} greedy trials each without learning; success is mean ± std over the runs. "
             "\"schedule\": ε from 0.6 to 0 over the first half of training; \"random\": ε = 1 throughout. "
             "\"closer\": the share of greedy moves, by predators not next to the prey, that went closer to it. "
             f"Command: `python examples/pursuit_value_learning.py`. Machine: 2-core CPU, 1 torch thread.", "",
             "| row | behaviour | greedy success | closer | nodes/agent |", "|---|---|---|---:|---:|",
             f"| masked-random team | – | {random_rate.mean():.3f} ± {random_rate.std():.3f} | "
             f"{random_closer:.2f} | – |"]
    print("\n".join(lines), flush=True)
    for name, params, overrides, behaviour in ROWS:
        rate, closer, nodes = falcon_row(params, overrides, behaviour, args)
        lines.append(f"| {name} | {behaviour} | {rate.mean():.3f} ± {rate.std():.3f} | {closer:.2f} | {nodes:.0f} |")
        print(lines[-1], flush=True)
    rate, closer, states = sample_mean_row(args)
    lines.append(f"| sample mean of r per (state, action), random play of all runs pooled ({states} states) | random "
                 f"| {rate.mean():.3f} ± {rate.std():.3f} | {closer:.2f} | – |")
    lines += ["", f"Wall time: {time.time() - start:.0f} s."]
    print(lines[-3] + "\n\n" + lines[-1])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
