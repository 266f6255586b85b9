"""Why trained TD-FALCON vehicles still hit mines: greedy play of a finished run, counted.

Loads the networks of a run folder (its checkpoint), plays ``--trials`` greedy trials per
field without learning (ties between equal Q values broken at random, as in training), and
counts, per vehicle-step:

* the steps where every allowed action reads the same Q (a *tie*: the greedy choice is
  then a coin toss), those where every allowed Q is exactly 0, and those where every
  allowed Q is below 0.01 (values too small to carry what was learned);
* every mine hit: was the mine visible (the sonar on the chosen ray read 1, the next cell)?
  was a safe allowed move available? was the choice a tie?
* every time-out: how far from the target did the vehicle end (Chebyshev distance), and,
  next to it, was the target behind the vehicle's final heading? and had it been circling
  the target (its last 8 moves all ended next to the target, with the target behind)? and,
  farther than 2 cells, was it looping (its last 12 moves visited at most 4 cells), was
  another vehicle still active, did it see one, did it pass up a safe move closer, or had
  it none (mines or the edge in the way)?
* every collision of a vehicle that moved (under ``env.move_order=turns``, the vehicle it hit
  is counted apart): did the vehicle's sonar show another vehicle at all (any of the 5
  vehicle rays), on the ray it chose, or none (then its state could not tell it where the
  other vehicle was)? was the choice a tie?

It writes ``<run>/greedy_diagnosis.md`` (or ``--out``) and prints the table.

Usage::

    python examples/minefield_greedy_diagnosis.py runs/minefield_figs3_5/lab_immediate_1av
    python examples/minefield_greedy_diagnosis.py --tiny     # trains a tiny run first, in a temp dir
"""
from __future__ import annotations

import argparse
import os
import tempfile
from collections import Counter
from pathlib import Path

import torch

from torchrl_falcon.envs.minefield import OUTCOMES
from torchrl_falcon.modules.lookahead import apply_lookahead


def diagnose(run: str | Path, trials: int = 300, seed: int = 1) -> Counter:
    from torchrl_falcon.trainers.trial_loop import Trainer

    run = Path(run)
    trainer = Trainer.from_run(run)  # the env and the learner, loaded from the checkpoint
    cfg = trainer.cfg
    if cfg.env != "minefield":
        raise ValueError(f"{run} is a {cfg.env!r} run; this diagnosis reads minefield runs")
    env, policy = trainer.env, trainer.learner.policy
    if not hasattr(policy, "q_values") or not hasattr(policy, "net"):
        raise ValueError(f"{run}: learner {cfg.learner!r} is not TD-FALCON; this diagnosis reads TD-FALCON runs "
                         f"(which node answered each move)")
    # the bearing one-hot's dims in the state templates: a node that absorbed several bearings holds none
    bearing_dims = torch.tensor(policy.encoder.encoded_dims(range(10, 18)))
    gen = torch.Generator().manual_seed(seed)
    mine, success, collision = OUTCOMES.index("mine"), OUTCOMES.index("success"), OUTCOMES.index("collision")
    timeout = OUTCOMES.index("timeout")
    c: Counter = Counter()
    td = env.reset()
    ended = torch.zeros(env.batch_size[0], dtype=torch.long)
    # [B, K]: each vehicle's moves in a row that ended next to the target, the target behind
    circling = torch.zeros(env.batch_size[0], env.num_agents, dtype=torch.long)
    # [B, K, 12]: each vehicle's last 12 cells (as one index), and [B, K, 8, 3] what its last 8 steps saw:
    # another vehicle on its sonar, a safe move closer passed up, no safe move closer at all
    size = env.size
    cells = torch.full((env.batch_size[0], env.num_agents, 12), -1, dtype=torch.long)
    recent = torch.zeros(env.batch_size[0], env.num_agents, 8, 3, dtype=torch.bool)
    with torch.no_grad():
        while bool((ended < trials).any()):
            obs, mask, active = td["agents", "observation"], td["agents", "action_mask"], td["agents", "mask"]
            running = (td["agents", "outcome"][..., 0] == OUTCOMES.index("active")) & (ended < trials)[:, None]
            q, hi, J = policy.q_values(obs.reshape(-1, obs.shape[-1]), upper=True, winners=True)
            q, hi = q.reshape(mask.shape), hi.reshape(mask.shape)  # each winner's value interval [q, hi]
            look = td.get(("agents", "lookahead"), None)  # env.lookahead=true: act as the policy does
            q = apply_lookahead(q, look)
            # which node answered each action: the uncommitted one, or a node of another action
            fresh = (J >= policy.net.num_committed[:, None]).reshape(mask.shape)
            other = policy.net.lacks_action(J).reshape(mask.shape)
            borrowed = None  # learner.readout_part_fallback: the moves read from a node that fails the parts
            if policy.net.readout_part_fallback:
                policy.net.readout_part_fallback = False
                try:
                    strict = policy.q_values(obs.reshape(-1, obs.shape[-1]), winners=True)[-1]
                finally:
                    policy.net.readout_part_fallback = True
                borrowed = ((strict >= policy.net.num_committed[:, None]) & (J != strict)).reshape(mask.shape)
            qm = q.masked_fill(~mask, -1.0)
            top = qm.amax(-1, keepdim=True)
            best = (qm == top) & mask
            pick = torch.where(best, torch.rand(best.shape, generator=gen), -1.0).argmax(-1)
            td["agents", "action"] = pick
            # where each action leads: closer to the target, and onto no mine the sonar shows
            dest = env._pos[:, :, None] + env._dirs[(env._heading[..., None] + env._turns) % 8]  # [B, K, 5, 2]
            d_now = (env._pos - env._target[:, None]).abs().amax(-1)
            d_next = (dest - env._target[:, None, None]).abs().amax(-1)
            safe_closer = mask & (d_next < d_now[..., None]) & (obs[..., :5] < 1.0)
            went = d_next.gather(-1, pick[..., None])[..., 0] < d_now
            td = env.step(td)
            outcome = td["next", "agents", "outcome"][..., 0]
            tie = best.sum(-1) == mask.sum(-1)
            zero = (q.masked_fill(~mask, 0.0) == 0).all(-1)
            counted = active & (ended < trials)[:, None]
            c["vehicle-steps"] += int(counted.sum())
            c["steps where all allowed Q are equal"] += int((tie & counted).sum())
            c["steps where all allowed Q are 0"] += int((zero & counted).sum())
            small = (q.masked_fill(~mask, 0.0) < 0.01).all(-1)  # a near-tie: tiny values the coin no longer decides
            c["steps where all allowed Q are below 0.01"] += int((small & counted).sum())
            hit = (outcome == mine) & counted
            sonar = obs[..., :5].gather(-1, pick[..., None])[..., 0]
            safe = (mask & (obs[..., :5] < 1.0)).any(-1)
            c["mine hits"] += int(hit.sum())
            c["mine hits: the mine was on the sonar (reading 1)"] += int((hit & (sonar == 1.0)).sum())
            c["mine hits: a safe allowed move existed"] += int((hit & safe).sum())
            c["mine hits: in a tie"] += int((hit & tie).sum())
            c["mine hits: with every allowed Q 0"] += int((hit & zero).sum())
            c["mine hits: with every allowed Q below 0.01"] += int((hit & small).sum())
            if look is not None:
                c["mine hits: the lookahead aid had marked the move (injected Q 0)"] += \
                    int((hit & (look.gather(-1, pick[..., None])[..., 0] == 0)).sum())
            c["mine hits: the move's Q read from the uncommitted node"] += \
                int((hit & fresh.gather(-1, pick[..., None])[..., 0]).sum())
            c["mine hits: the move's Q read from a node of another action"] += \
                int((hit & other.gather(-1, pick[..., None])[..., 0]).sum())
            if borrowed is not None:
                c["steps where some allowed move's Q is read through the part fallback"] += \
                    int(((borrowed & mask).any(-1) & counted).sum())
                c["mine hits: the move's Q read through the part fallback (no node of it passed the parts)"] += \
                    int((hit & borrowed.gather(-1, pick[..., None])[..., 0]).sum())
            crash = (outcome == collision) & counted
            seen = obs[..., 5:10]
            c["collisions"] += int(crash.sum())
            c["collisions: a vehicle on some vehicle sonar ray"] += int((crash & (seen > 0).any(-1)).sum())
            c["collisions: a vehicle on the chosen ray"] += int((crash & (seen.gather(-1, pick[..., None])[..., 0] > 0)).sum())
            c["collisions: no vehicle on any ray"] += int((crash & ~(seen > 0).any(-1)).sum())
            c["collisions: in a tie"] += int((crash & tie).sum())
            if borrowed is not None:
                c["collisions: the move's Q read through the part fallback"] += \
                    int((crash & borrowed.gather(-1, pick[..., None])[..., 0]).sum())
            # under env.move_order=turns only the mover is counted above; the vehicle it hit is this
            c["vehicles hit while another moved (move_order=turns)"] += \
                int(((outcome == collision) & running & ~active).sum())
            late = (outcome == timeout) & counted
            dist = (env._pos - env._target[:, None]).abs().amax(-1)  # [B, K], after the move
            c["time-outs"] += int(late.sum())
            c["time-outs: ended next to the target (distance 1)"] += int((late & (dist == 1)).sum())
            bearing = td["next", "agents", "observation"][..., 10:18].argmax(-1)  # 0 ahead, 4 behind
            behind = (bearing >= 3) & (bearing <= 5)
            c["time-outs: ended next to the target, the target behind (bearing 135-225°)"] += \
                int((late & (dist == 1) & behind).sum())
            circling = torch.where(active, (circling + 1) * ((dist == 1) & behind), circling)
            c["time-outs: circling the target (its last 8 moves ended next to it, the target behind)"] += \
                int((late & (circling >= 8)).sum())
            c["time-outs: ended at distance 2"] += int((late & (dist == 2)).sum())
            c["time-outs: ended farther"] += int((late & (dist > 2)).sum())
            cell = env._pos[..., 0] * size + env._pos[..., 1]
            cells = torch.where(active[..., None], torch.cat([cells[..., 1:], cell[..., None]], -1), cells)
            seen_now = torch.stack([(seen > 0).any(-1), safe_closer.any(-1) & ~went, ~safe_closer.any(-1)], -1)
            recent = torch.where(active[..., None, None], torch.cat([recent[:, :, 1:], seen_now[:, :, None]], 2),
                                 recent)
            far_late = late & (dist > 2)
            visited = 1 + (cells.sort(-1).values.diff(dim=-1) != 0).sum(-1)
            c["time-outs: ended farther, looping (its last 12 moves visited at most 4 cells)"] += \
                int((far_late & (visited <= 4)).sum())
            others = running.sum(-1, keepdim=True) - running.long() > 0
            c["time-outs: ended farther, another vehicle still active"] += int((far_late & others).sum())
            c["time-outs: ended farther, another vehicle on its sonar in one of its last 8 steps"] += \
                int((far_late & recent[..., 0].any(-1)).sum())
            c["time-outs: ended farther, it passed up a safe move closer in 4 or more of its last 8 steps"] += \
                int((far_late & (recent[..., 1].sum(-1) >= 4)).sum())
            c["time-outs: ended farther, it had no safe move closer in 4 or more of its last 8 steps"] += \
                int((far_late & (recent[..., 2].sum(-1) >= 4)).sum())
            c["moves that went closer to the target"] += int((went & counted).sum())
            offered = safe_closer.any(-1) & counted
            c["steps with a move closer and no mine on its sonar ray"] += int(offered.sum())
            c["steps with a move closer and no mine on its sonar ray: the greedy move went closer"] += \
                int((offered & went).sum())
            for near, far in ((1, 2), (3, 5), (6, 10 ** 6)):  # (not lo/hi: hi is the value intervals' top)
                band = offered & (d_now >= near) & (d_now <= far)
                name = f"{near}-{far}" if far < 10 ** 6 else f"{near}+"
                c[f"steps with a move closer and no mine on its sonar ray, at distance {name}"] += int(band.sum())
                c[f"steps with a move closer and no mine on its sonar ray, at distance {name}: went closer"] += \
                    int((band & went).sum())
            q_closer, ci = q.masked_fill(~safe_closer, -1.0).max(-1, keepdim=True)  # the best such move
            beaten = offered & (top[..., 0] > q_closer[..., 0])
            c["steps with a move closer and no mine on its sonar ray: another move's Q above every such move"] += \
                int(beaten.sum())
            # what outranked it: a move never learned in this state (the uncommitted node's initial Q)
            # or a learned value
            top_fresh = fresh.gather(-1, pick[..., None])[..., 0]
            c["steps with a move closer and no mine on its sonar ray: outranked by the uncommitted node"] += \
                int((beaten & top_fresh).sum())
            c["steps with a move closer and no mine on its sonar ray: outranked by a learned node"] += \
                int((beaten & ~top_fresh).sum())
            # the best such move's own value: below the reward it would get (U of the cell it reaches),
            # read from a node whose value interval spans more than a quarter of [0, 1]
            u = torch.where(d_next == 0, 1.0, 1.0 / (1.0 + d_next.float())).gather(-1, ci)[..., 0]
            c["steps with a move closer and no mine on its sonar ray: outranked, the best such move's Q below "
              "its reward"] += int((beaten & (q_closer[..., 0] < u - 1e-6)).sum())
            c["steps with a move closer and no mine on its sonar ray: outranked, the best such move's node's "
              "value interval wider than 0.25"] += int((beaten & ((hi - q).gather(-1, ci)[..., 0] > 0.25)).sum())
            c["steps with a move closer and no mine on its sonar ray: outranked, the best such move read from the "
              "uncommitted node (never learned there)"] += int((beaten & fresh.gather(-1, ci)[..., 0]).sum())
            if borrowed is not None:
                c["steps with a move closer and no mine on its sonar ray: outranked, the best such move read through "
                  "the part fallback"] += int((beaten & borrowed.gather(-1, ci)[..., 0]).sum())
            node = J.reshape(mask.shape).gather(-1, ci)[..., 0].reshape(-1)  # the node read for that move
            w = policy.net.weights[0][torch.arange(node.numel()), node.clamp(max=policy.net.capacity - 1)]
            blind = (w[:, bearing_dims].sum(-1) == 0).reshape(d_now.shape) & ~fresh.gather(-1, ci)[..., 0]
            c["steps with a move closer and no mine on its sonar ray: outranked, the best such move's node holds "
              "no bearing (it absorbed several)"] += int((beaten & blind).sum())
            c["steps with a move closer and no mine on its sonar ray: not outranked, the best such move's node "
              "holds no bearing"] += int((offered & ~beaten & blind).sum())
            c["successes"] += int(((outcome == success) & counted).sum())
            td = td["next"]
            done = td["done"][..., 0]
            ended += done.long()
            if bool(done.any()):
                circling = circling.masked_fill(done[:, None], 0)
                cells = cells.masked_fill(done[:, None, None], -1)
                recent = recent.masked_fill(done[:, None, None, None], False)
                td = env.reset(td.clone().set("_reset", td["done"]))
    c["trials"] = int(trials * env.batch_size[0])
    return c


def table(run: str | Path, c: Counter) -> str:
    lines = [f"# Greedy play of `{run}` ({c['trials']} trials, no learning)", "",
             "| count | value | share |", "|---|---:|---:|"]
    for key, value in c.items():
        if key == "trials":
            continue
        closer = "steps with a move closer and no mine on its sonar ray"
        base = c["mine hits"] if key.startswith("mine hits:") else \
            c[f"{closer}: another move's Q above every such move"] if key.startswith(f"{closer}: outranked") else \
            c[closer] - c[f"{closer}: another move's Q above every such move"] \
            if key.startswith(f"{closer}: not outranked") else \
            c[key.split(":")[0]] if key.startswith("steps with a move closer") and ":" in key else \
            c["collisions"] if key.startswith("collisions:") else \
            c["time-outs: ended farther"] if key.startswith("time-outs: ended farther,") else \
            c["time-outs"] if key.startswith("time-outs:") else c["vehicle-steps"]
        share = f"{value / base:.1%}" if key not in ("vehicle-steps", "mine hits", "collisions", "time-outs",
                                                      "successes") \
            and base else ""
        lines.append(f"| {key} | {value} | {share} |")
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", help="a finished minefield run folder")
    parser.add_argument("--trials", type=int, default=300, help="greedy trials per field")
    parser.add_argument("--out", help="where to write the markdown table (default: <run>/greedy_diagnosis.md)")
    parser.add_argument("--tiny", action="store_true", help="train a tiny run in a temp dir first, then diagnose it")
    a = parser.parse_args()
    if a.tiny:
        from torchrl_falcon.trainers.sweep import run_one

        a.run = str(Path(tempfile.mkdtemp(prefix="diagnosis_")) / "run")
        run_one(["config=minefield_immediate", "learner.params=lab", "agents=2", "trials=3", "seeds=2", "window=1", "progress=false",
                 "logging.figures=false", f"out={a.run}"], verbose=False)
        a.trials = 2
    if not a.run:
        parser.error("give a run folder (or --tiny)")
    if a.trials < 1:
        parser.error(f"--trials={a.trials} must be >= 1")
    text = table(a.run, diagnose(a.run, a.trials))
    Path(a.out or Path(a.run) / "greedy_diagnosis.md").write_text(text)
    print(text)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
