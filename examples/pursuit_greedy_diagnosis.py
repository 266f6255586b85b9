"""Where greedy pursuit teams fail: how close they get, how much of the ring they hold, and who leaves it.

Loads the learner of a pursuit run folder (finished or checkpointed), plays ``--trials``
greedy trials per field (no exploration, no learning) and measures, besides the outcomes:

* **at the end of each trial that did not capture:** how many of the prey's 8 neighbour
  cells a predator holds (the ring), how many predators are next to the prey, and the
  predators' mean Chebyshev distance to it;
* **the most ring cells held** at any moment of the trial;
* **moves**, for each predator that moved (under ``move_order="turns"`` only the one whose
  turn it is), split by where it stood: a predator *away* from the prey (distance >= 2)
  moves *closer* or not; a predator *on the ring* (distance 1) *stays on it* (stays, or
  steps to another ring cell) or *leaves* it; either may *stay in place* (the stay action,
  or a move blocked by the edge or the prey). The prey position before the step is the
  reference, so a fleeing prey does not count against the predator;
* **Q against reward**: how often the learner's Q of staying in place is above that of
  every move closer, and what a move closer and a stay in place actually earned away from
  the prey (the mean reward, 0 for a move that ended the trial in a collision or a
  time-out, and the share of those moves that ended in a collision), for the learner and
  for the masked-random team, which tries both alike, and for a hand-written team that
  reads the same state (:class:`BearingRule`);
* **by distance**: the share of those moves where Q(stay) wins, by the predator's distance
  to the prey, with the mean and spread of what a move closer and a stay earned there,
  under turns what staying and the best move closer would earn right then, the others
  where they are (the immediate reward the mover learns from, with γ small its Q target),
  and the median Q(stay) read on the ring against away from it (the CAT
  state has no distance, so a predator next to the prey and one far from it with the same
  sonar and bearings read the same nodes);
* **the end game**: a predator 2 cells from the prey with every cell that would bring it
  closer held by a predator can reach a free ring cell only by walking around the ring.
  For each team, what such predators did (stay, move along at distance 2, move away), and
  whether the move shortened their shortest path to a free ring cell, around the
  predators (:func:`end_game_moves`);
* **which node answers**: TD-FALCON reads ``Q(s, a)`` from the node of highest choice value
  for ``(s, a)``, without a vigilance test. For the stay and for the best move closer, the
  share answered by a node whose state template fails the state vigilance for ``s``
  (``|x ∧ w| / |x| < ρ_state``: a node learned in other states, which learning would not
  let absorb ``s``), and by the uncommitted node.

Writes ``--out`` (default ``docs/results/pursuit/greedy_diagnosis_<run>.md``) and prints it.

Usage::

    python examples/pursuit_greedy_diagnosis.py runs/pursuit_turns/stationary_k8_replace_fast_rho095 --trials 20
    python examples/pursuit_greedy_diagnosis.py --tiny
"""
from __future__ import annotations

import argparse
import os
import tempfile
from collections import Counter
from pathlib import Path

import torch

from torchrl_falcon.envs.prey import STAY

ROOT = Path(__file__).resolve().parents[1]
#: distances to the prey of the "Q(stay) above, by distance" table; the last band is "and farther"
DISTANCE_BANDS = (2, 3, 4, 5, 6)


def ring_held(env) -> torch.Tensor:
    """``[B]``: neighbour cells of each field's prey that hold a predator (what a capture counts)."""
    around = env._board.around(env._prey)[:, :STAY]
    return (env._occ.gather(1, around) > 0).sum(-1)


def counterfactual_rewards(env, pos: torch.Tensor, prey: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """``[B, K, 9]``: the reward each predator would get right after each of its moves, the
    others and the prey staying where they are (what a mover earns under ``move_order="turns"``
    before the prey's reply): the env's shaped reward, 0 for a move into another predator's
    cell, and 1 for a move that completes the capture. Masked moves read -1."""
    board, (B, K) = env._board, pos.shape[:2]
    eye = torch.eye(K, dtype=torch.bool)[None, :, None, :, None]  # [1, K(mover), 1, K, 1]
    dest = pos[:, :, None] + board.moves  # [B, K, 9, 2]
    moved = torch.where(eye, dest[:, :, :, None], pos[:, None, None])  # [B, K, 9, K, 2]: the mover's move only
    flat = moved.reshape(B * K * 9, K, 2).clamp(0, env.size - 1)
    rep = prey.repeat_interleave(K * 9, 0)
    # the env's own reward and capture rule, on every one-move layout (the mover's entry)
    shaped = board.shaped_reward(flat, rep, env._hybrid).view(B, K, 9, K)
    reward = shaped.diagonal(dim1=1, dim2=3).permute(0, 2, 1)  # [B, K(mover), 9]
    occ = board.occupancy(pos)  # [B, cells]
    crash = occ.gather(1, board.flat(dest).flatten(1)).view(B, K, 9) > 0
    crash[..., STAY] = False
    won = board.captured(board.occupancy(flat), rep, env.capture_neighbours).view(B, K, 9)
    reward = torch.where(won, 1.0, reward)
    return torch.where(crash, 0.0, reward).masked_fill(~allowed, -1.0)


def end_game_moves(env, pos0: torch.Tensor, prey0: torch.Tensor, pos1: torch.Tensor,
                   movers: torch.Tensor) -> dict[str, torch.Tensor]:
    """``[B, K]`` masks for the end game: a mover 2 cells from the prey with every cell that
    would bring it closer held by a predator (``blocked``), and what it then did: stayed in
    place (``put``), moved along at distance 2 (``side``) or away (``back``), and whether that
    shortened (``gap_nearer``) or lengthened (``gap_farther``) its shortest path to a free
    neighbour cell of the prey, around the prey and the other predators' cells.
    ``pos0``/``prey0`` are the positions before the step, ``pos1`` the predators' after it."""
    from torchrl_falcon.envs._grid import chebyshev, path_length

    board, size = env._board, env.size
    d0, d1 = chebyshev(pos0, prey0[:, None]), chebyshev(pos1, prey0[:, None])
    dest = pos0[:, :, None] + board.moves  # [B, K, 9, 2]
    inside = ((dest >= 0) & (dest < size)).all(-1)
    taken = board.occupancy(pos0).gather(1, board.around(pos0).flatten(1)).view(dest.shape[:3]) > 0  # off-field: empty
    closer = inside & (chebyshev(dest, prey0[:, None, None]) < d0[..., None])  # on the field only
    blocked = movers & (d0 == 2) & ~(closer & ~taken).any(-1)
    put = (pos1 == pos0).all(-1)
    nearer, farther = torch.zeros_like(blocked), torch.zeros_like(blocked)
    for b, k in blocked.nonzero().tolist():
        prey = tuple(prey0[b].tolist())
        ring = {(prey[0] + dr, prey[1] + dc) for dr, dc in board.moves[:STAY].tolist()}

        def to_gap(pos):  # the mover's shortest path to a free ring cell, the others where they are
            others = {tuple(c) for j, c in enumerate(pos[b].tolist()) if j != k}
            return path_length(tuple(pos[b, k].tolist()), ring - others, others | {prey}, size)

        g0, g1 = to_gap(pos0), to_gap(pos1)
        if g0 is not None:
            nearer[b, k] = g1 is not None and g1 < g0
            farther[b, k] = g1 is None or g1 > g0
    return dict(blocked=blocked, put=blocked & put, side=blocked & ~put & (d1 == 2), back=blocked & (d1 > 2),
                gap_nearer=nearer, gap_farther=farther)


def moves_along(env, pos0: torch.Tensor, prey0: torch.Tensor, allowed: torch.Tensor) -> torch.Tensor:
    """``[B, K, A]``: the allowed moves of each predator at ``pos0`` onto a cell no predator
    holds at Chebyshev distance 2 from ``prey0``, the walk around the ring (never the stay)."""
    from torchrl_falcon.envs._grid import chebyshev

    board = env._board
    dest = pos0[:, :, None] + board.moves  # [B, K, A, 2]
    free = board.occupancy(pos0).gather(1, board.around(pos0).flatten(1)).view(dest.shape[:3]) == 0
    along = allowed & free & (chebyshev(dest, prey0[:, None, None]) == 2)
    along[..., STAY] = False
    return along


def read_learns(policy, J: torch.Tensor, fresh: torch.Tensor | None = None) -> torch.Tensor | None:
    """How many times each node read, ``J`` ``[G, A]`` (:meth:`FusionART.action_winners`), has
    learned under ``learner.td_learning_schedule=visits`` (0 for the uncommitted node), or
    None without that schedule. Read afresh at each call, so it follows a learning play.
    ``fresh``: the caller's ``J >= num_committed`` mask (shaped as ``J``), if it holds one."""
    if getattr(policy, "node_learns", None) is None:
        return None
    learns = policy._node_learns()
    fresh = J >= policy.net.num_committed[:, None] if fresh is None else fresh.view_as(J)
    return learns.gather(1, J.clamp(max=learns.shape[1] - 1)).masked_fill(fresh, 0)


def state_means(records: list) -> Counter:
    """What a policy of the observation alone should do, myopically: for each observed state,
    the mean counterfactual reward of each move over every time the state was met (so over
    the positions it does not show), then, for each of those moves, whether staying has the
    higher mean than every closer move, and whether the learner's Q ranking agrees.

    ``records``: ``(observation key, distance band, rewards [9], closer [9], Q(stay) above)``.
    """
    total: dict = {}
    for key, _, cf, _, _ in records:
        t = total.setdefault(key, [torch.zeros(9), torch.zeros(9)])
        t[0] += cf.clamp(min=0.0) * (cf >= 0)
        t[1] += (cf >= 0).float()
    out = Counter()
    for key, band, _, nearer, above in records:
        s, n = total[key]
        mean = s / n.clamp(min=1.0)
        stay_wins = bool(mean[STAY] > mean[nearer].max())
        out[f"sm_stay_d{band}"] += int(stay_wins)
        out[f"sm_agree_d{band}"] += int(stay_wins == above)
    out["sm_states"] = len(total)
    return out


class MaskedRandom:
    """A team that picks uniformly among each predator's allowed moves (the comparison row)."""

    def __init__(self, seed: int = 0):
        self.gen = torch.Generator().manual_seed(seed)

    def __call__(self, td):
        mask = td["agents", "action_mask"]
        noise = torch.rand(mask.shape, generator=self.gen).masked_fill(~mask, -1.0)
        td["agents", "action"] = noise.argmax(-1)
        return td


class BearingRule:
    """A hand-written team that reads only what the CAT state holds, plus the action mask:
    each predator steps along its prey bearing, else 45° to one side, then the other, then 90°
    (the first of those its mask allows and its sonar shows free), else stays. Not learned:
    a lower bound on what a policy of this state can capture."""

    TURNS = (0, -1, 1, -2, 2)

    def __call__(self, td):
        sonar, mask = td["agents", "sonar"][..., :STAY], td["agents", "action_mask"]
        bearing = td["agents", "prey_bearing"].argmax(-1)
        action, chosen = torch.full_like(bearing, STAY), torch.zeros_like(bearing, dtype=torch.bool)
        for turn in self.TURNS:
            j = ((bearing + turn) % 8)[..., None]
            ok = mask.gather(-1, j)[..., 0] & (sonar.gather(-1, j)[..., 0] == 0) & ~chosen
            action, chosen = torch.where(ok, j[..., 0], action), chosen | ok
        td["agents", "action"] = action
        return td


#: the scripted teams each diagnosis plays for comparison
TEAMS = {"masked random": MaskedRandom, "bearing rule": BearingRule}


def diagnose(run: str | Path, trials: int = 10, team: str | None = None) -> dict:
    from tensordict.nn import InteractionType, set_interaction_type
    from torchrl.envs.utils import step_mdp

    from torchrl_falcon.envs._grid import chebyshev
    from torchrl_falcon.envs.pursuit import COLLISION, OUTCOMES
    from torchrl_falcon.trainers.trial_loop import Trainer

    run = Path(run)
    trainer = Trainer.from_run(run)  # the env and the learner, loaded from the checkpoint
    cfg = trainer.cfg
    if cfg.env != "pursuit":
        raise ValueError(f"{run} is a {cfg.env!r} run; this script diagnoses pursuit runs")
    random_team = team is not None  # a scripted team: no Q values to read
    env, policy = trainer.env, (TEAMS[team]() if random_team else trainer.learner.policy)
    B, K = env.batch_size[0], env.num_predators
    outcomes: Counter = Counter()
    end_ring: dict[str, list] = {}
    end_adjacent: dict[str, list] = {}
    end_distance: dict[str, list] = {}
    best_ring: list[int] = []
    moves = Counter()
    q_log: dict[str, list] = {"stay": [], "near": [], "stay_ring": [], "stay_away": [], "crash_q": [],
                              "crash_stay": [], "eg_stay": [], "eg_along": [], "eg_n_stay": [], "eg_n_along": []}
    per_state: list = []  # (observation, distance band, counterfactual rewards, closer moves, Q(stay) above)
    with torch.no_grad(), set_interaction_type(InteractionType.DETERMINISTIC):
        for _ in range(trials):
            td = env.reset()
            ended = torch.zeros(B, dtype=torch.bool)
            most = ring_held(env)
            while not ended.all():
                pos0, prey0 = env._pos.clone(), env._prey.clone()
                d0 = chebyshev(pos0, prey0[:, None])
                band = d0.clamp(max=DISTANCE_BANDS[-1])  # the distance bands of the by-distance table
                movers = td["agents", "mask"].clone() & ~ended[:, None]
                away, ring = movers & (d0 >= 2), movers & (d0 == 1)
                obs = td["agents", "observation"].reshape(B * K, -1)
                td = policy(td)
                if not random_team:
                    q, allowed = td["agents", "action_value"], td["agents", "action_mask"]
                    net = policy.net
                    x = policy.encoder(obs)
                    J = net.action_winners([x, None, None])  # [G, A]
                    fresh = (J >= net.num_committed[:, None]).view(B, K, -1)
                    n_read = read_learns(policy, J, fresh)  # visits schedule: times each node learned
                    n_read = None if n_read is None else n_read.view(B, K, -1)
                    w = net.weights_0.gather(1, J[..., None].expand(-1, -1, x.shape[-1]))
                    match = (torch.minimum(x[:, None], w).sum(-1) / x.sum(-1, keepdim=True)).view(B, K, -1)
                    foreign = match < net.rho[net.state_channel] - 1e-6
                    other_action = net.lacks_action(J).view(B, K, -1)  # a node coded for another move
                    dest = pos0[:, :, None] + env._board.moves  # [B, K, A, 2]
                    nearer = allowed & (chebyshev(dest, prey0[:, None, None]) < d0[..., None])
                    judged = away & nearer.any(-1)
                    best_near, at = q.masked_fill(~nearer, -1.0).max(-1)
                    q_stay = q[..., STAY]
                    above = judged & (q_stay > best_near)
                    for name, a in (("near", at[..., None]), ("stay", torch.full_like(at[..., None], STAY))):
                        other = foreign.gather(-1, a)[..., 0]
                        moves[f"foreign_{name}"] += int((judged & other).sum())
                        moves[f"fresh_{name}"] += int((judged & fresh.gather(-1, a)[..., 0]).sum())
                        moves[f"foreign_{name}_above"] += int((above & other).sum())
                    lo, hi = q.masked_fill(~allowed, 2.0).min(-1).values, q.masked_fill(~allowed, -1.0).max(-1).values
                    if env.move_order == "turns":  # what each move would earn now, the others where they are
                        cf = counterfactual_rewards(env, pos0, prey0, allowed)
                        cf_near = cf.masked_fill(~nearer, -1.0).amax(-1)
                        right = judged & (cf[..., STAY] > cf_near)
                        for dist in DISTANCE_BANDS:
                            sel = judged & (band == dist)
                            moves[f"cf_stay_d{dist}"] += float(cf[..., STAY][sel].sum())
                            moves[f"cf_near_d{dist}"] += float(cf_near[sel].sum())
                            moves[f"cf_right_d{dist}"] += int((right & sel).sum())
                            moves[f"cf_agree_d{dist}"] += int((sel & (right == above)).sum())
                        for row in judged.nonzero().tolist():  # for the per-state means below
                            b, k = row
                            per_state.append((tuple(obs.view(B, K, -1)[b, k].tolist()), int(band[b, k]),
                                              cf[b, k], nearer[b, k], bool(above[b, k])))
                    moves["judged"] += int(judged.sum())
                    moves["stay_above"] += int(above.sum())
                    for dist in DISTANCE_BANDS:
                        moves[f"judged_d{dist}"] += int((judged & (band == dist)).sum())
                        moves[f"stay_above_d{dist}"] += int((above & (band == dist)).sum())
                    q_log["stay_ring"].append(q_stay[ring])
                    q_log["stay_away"].append(q_stay[judged])
                    q_log["stay"].append(q_stay[above])
                    q_log["near"].append(best_near[above])
                    moves["stay_equal"] += int((judged & (q_stay == best_near)).sum())
                    moves["tie"] += int((movers & (lo == hi)).sum())
                    moves["movers"] += int(movers.sum())
                td = env.step(td)
                end_game = end_game_moves(env, pos0, prey0, env._pos, movers)
                for name, sel in end_game.items():
                    moves[f"eg_{name}"] += int(sel.sum())
                if not random_team:  # the learned Q of staying and of the best move along, when blocked
                    along = moves_along(env, pos0, prey0, allowed)
                    sel = end_game["blocked"] & along.any(-1)
                    q_log["eg_stay"].append(q_stay[sel])
                    best_along, at_along = q.masked_fill(~along, -1.0).max(-1)
                    q_log["eg_along"].append(best_along[sel])
                    if n_read is not None:  # how often the nodes read for those two values had learned
                        q_log["eg_n_stay"].append(n_read[..., STAY][sel])
                        q_log["eg_n_along"].append(n_read.gather(-1, at_along[..., None])[..., 0][sel])
                d1 = chebyshev(env._pos, prey0[:, None])
                put = (env._pos == pos0).all(-1)
                reward = td["next", "agents", "reward"][..., 0]
                crashed = (td["next", "outcome"][:, 0] == COLLISION)[:, None]
                if not random_team:  # which node answered the Q of each move that ended in a collision
                    hit = movers & crashed
                    taken = td["agents", "action"][..., None]
                    moves["crash_moves"] += int(hit.sum())
                    moves["crash_foreign"] += int((hit & foreign.gather(-1, taken)[..., 0]).sum())
                    moves["crash_fresh"] += int((hit & fresh.gather(-1, taken)[..., 0]).sum())
                    moves["crash_other_action"] += int((hit & other_action.gather(-1, taken)[..., 0]).sum())
                    q_log["crash_q"].append(q.gather(-1, taken)[..., 0][hit])
                    q_log["crash_stay"].append(q[..., STAY][hit])
                for name, sel in (("closer", away & (d1 < d0)), ("put", away & put)):
                    moves[f"r_{name}"] += float(reward[sel].sum())
                    for dist in DISTANCE_BANDS:
                        r = reward[sel & (band == dist)]
                        moves[f"r_{name}_d{dist}"] += float(r.sum())
                        moves[f"r2_{name}_d{dist}"] += float((r * r).sum())
                        moves[f"n_{name}_d{dist}"] += r.numel()
                    moves[f"n_{name}"] += int(sel.sum())
                    moves[f"c_{name}"] += int((sel & crashed).sum())
                moves["away"] += int(away.sum())
                moves["ring"] += int(ring.sum())
                moves["left"] += int((ring & (d1 >= 2)).sum())
                moves["stayed_put"] += int((ring & put).sum())
                held, dist = ring_held(env), chebyshev(env._pos, env._prey[:, None]).float()
                most = torch.where(ended, most, torch.maximum(most, held))
                now = td["next", "done"][:, 0] & ~ended
                for b in now.nonzero()[:, 0].tolist():
                    name = OUTCOMES[int(td["next", "outcome"][b, 0])]
                    outcomes[name] += 1
                    end_ring.setdefault(name, []).append(int(held[b]))
                    end_adjacent.setdefault(name, []).append(int((dist[b] == 1).sum()))
                    end_distance.setdefault(name, []).append(float(dist[b].mean()))
                    best_ring.append(int(most[b]))
                ended |= now
                td = step_mdp(td)
    for key, value in state_means(per_state).items():
        moves[key] += value
    median = lambda xs: float(torch.cat(xs).median()) if xs and torch.cat(xs).numel() else float("nan")  # noqa: E731
    rho_state = None if random_team else policy.net.rho[policy.net.state_channel]
    return dict(run=run, cfg=cfg, trials=trials, B=B, K=K, outcomes=outcomes, end_ring=end_ring,
                rho_state=rho_state, end_adjacent=end_adjacent, end_distance=end_distance, best_ring=best_ring, moves=moves,
                q_stay=median(q_log["stay"]), q_near=median(q_log["near"]),
                q_stay_ring=median(q_log["stay_ring"]), q_stay_away=median(q_log["stay_away"]),
                q_crash=median(q_log["crash_q"]), q_crash_stay=median(q_log["crash_stay"]),
                eg_q=None if random_team else (torch.cat(q_log["eg_stay"]), torch.cat(q_log["eg_along"])),
                eg_n=(torch.cat(q_log["eg_n_stay"]), torch.cat(q_log["eg_n_along"])) if q_log["eg_n_stay"] else None)


def _mean_std(total: float, squares: float, n: int) -> str:
    """``mean ± std (n)`` from running sums, or ``–`` for no samples."""
    if not n:
        return "–"
    mean = total / n
    return f"{mean:.3f} ± {max(squares / n - mean * mean, 0.0) ** 0.5:.3f} ({n})"


def report(d: dict, teams: dict[str, dict], command: str) -> str:
    from torchrl_falcon.envs.pursuit import OUTCOMES

    cfg, total = d["cfg"], sum(d["outcomes"].values())
    e = cfg.env_options
    mean = lambda xs: sum(xs) / len(xs) if xs else float("nan")  # noqa: E731
    lines = [f"# Greedy diagnosis of `{d['run'].name}` ({total} trials: {d['trials']} per field × {d['B']} fields)",
             "", f"Run: `{d['run']}`; learner `{cfg.learner}`, state `{e.state}`, {d['K']} predators, "
             f"{e.size}×{e.size}, prey `{e.prey_policy}`, move order `{e.move_order}`, capture needs "
             f"{e.capture_neighbours or 8} neighbours held. Greedy play: no exploration, no learning. "
             f"Command: `{command}`.", "",
             "At the end of the trial, by outcome:", "",
             "| outcome | trials | share | ring cells held at the end | predators next to the prey | "
             "mean distance to the prey |", "|---|---:|---:|---:|---:|---:|"]
    for name in OUTCOMES[1:]:
        n = d["outcomes"][name]
        if n:
            lines.append(f"| {name} | {n} | {n / total:.1%} | {mean(d['end_ring'][name]):.2f} | "
                         f"{mean(d['end_adjacent'][name]):.2f} | {mean(d['end_distance'][name]):.2f} |")
        else:
            lines.append(f"| {name} | 0 | 0.0% | – | – | – |")
    hist = Counter(d["best_ring"])
    lines += ["", f"Most ring cells held at any moment of a trial (of 8; capture needs {e.capture_neighbours or 8}):", "",
              "| most ring cells held | " + " | ".join(str(i) for i in range(9)) + " |",
              "|---|" + "---:|" * 9,
              "| trials | " + " | ".join(str(hist[i]) for i in range(9)) + " |"]
    m = d["moves"]
    lines += ["", "Moves of the predators that moved:", "",
              "| where the predator stood | moves | share that went closer | share that left the ring | "
              "share that stayed in place |", "|---|---:|---:|---:|---:|",
              f"| away from the prey (distance ≥ 2) | {m['away']} | {m['n_closer'] / max(m['away'], 1):.1%} | – | "
              f"{m['n_put'] / max(m['away'], 1):.1%} |",
              f"| on the ring (distance 1) | {m['ring']} | – | {m['left'] / max(m['ring'], 1):.1%} | "
              f"{m['stayed_put'] / max(m['ring'], 1):.1%} |"]
    j = max(m["judged"], 1)
    lines += ["", "The learner's Q values at its moves:", "",
              "| measure | share |", "|---|---:|",
              f"| moves where every allowed action reads the same Q (a random tie) | {m['tie'] / max(m['movers'], 1):.1%} |",
              f"| away from the prey with a closer move allowed ({m['judged']} moves): Q(stay) above every closer "
              f"move | {m['stay_above'] / j:.1%} |",
              f"| the same moves: Q(stay) equal to the best closer move | {m['stay_equal'] / j:.1%} |",
              f"| where Q(stay) was above: median Q(stay) / median Q of the best closer move | "
              f"{d['q_stay']:.3f} / {d['q_near']:.3f} |",
              f"| median Q(stay) read by a predator on the ring (distance 1) / by one away from the prey | "
              f"{d['q_stay_ring']:.3f} / {d['q_stay_away']:.3f} |"]
    bands = [f"{b}" for b in DISTANCE_BANDS[:-1]] + [f"≥ {DISTANCE_BANDS[-1]}"]
    lines += ["", "The same comparison by the predator's distance to the prey (a state without the distance "
              "reads one Q(stay) for every distance with the same sonar and bearings, the ring included):", "",
              "| distance | " + " | ".join(bands) + " |", "|---|" + "---:|" * len(bands),
              "| moves judged | " + " | ".join(str(m[f"judged_d{b}"]) for b in DISTANCE_BANDS) + " |",
              "| Q(stay) above every closer move | " + " | ".join(
                  f"{m[f'stay_above_d{b}'] / max(m[f'judged_d{b}'], 1):.1%}" for b in DISTANCE_BANDS) + " |"]
    if cfg.env_options.move_order == "turns":
        lines += ["| what staying would earn now, mean (the others where they are) | " + " | ".join(
                      f"{m[f'cf_stay_d{b}'] / max(m[f'judged_d{b}'], 1):.3f}" for b in DISTANCE_BANDS) + " |",
                  "| what the best closer move would earn now, mean | " + " | ".join(
                      f"{m[f'cf_near_d{b}'] / max(m[f'judged_d{b}'], 1):.3f}" for b in DISTANCE_BANDS) + " |",
                  "| staying would earn more than every closer move | " + " | ".join(
                      f"{m[f'cf_right_d{b}'] / max(m[f'judged_d{b}'], 1):.1%}" for b in DISTANCE_BANDS) + " |",
                  "| the Q ranking of stay against the closer moves agrees with those rewards | " + " | ".join(
                      f"{m[f'cf_agree_d{b}'] / max(m[f'judged_d{b}'], 1):.1%}" for b in DISTANCE_BANDS) + " |",
                  f"| the mean over every time its state was met ({m['sm_states']} states): staying would earn more "
                  "than every closer move | " + " | ".join(
                      f"{m[f'sm_stay_d{b}'] / max(m[f'judged_d{b}'], 1):.1%}" for b in DISTANCE_BANDS) + " |",
                  "| the Q ranking agrees with those state means | " + " | ".join(
                      f"{m[f'sm_agree_d{b}'] / max(m[f'judged_d{b}'], 1):.1%}" for b in DISTANCE_BANDS) + " |"]
    r = teams["masked random"]
    for team, mv in (("learner", m), ("masked random", r["moves"])):
        for name, label in (("closer", "a move closer"), ("put", "staying in place")):
            lines.append(f"| {team}: reward earned by {label}, mean ± std (moves) | " + " | ".join(
                _mean_std(mv[f"r_{name}_d{b}"], mv[f"r2_{name}_d{b}"], mv[f"n_{name}_d{b}"])
                for b in DISTANCE_BANDS) + " |")
    a = max(m["stay_above"], 1)
    lines += ["", f"Which node answered those {m['judged']} reads (a node *fails* when its state template "
              f"fails the state vigilance ρ = {d['rho_state']} for the current state):", "",
              "| read | answered by a node that fails | by the uncommitted node | where Q(stay) was above: "
              "answered by a node that fails |", "|---|---:|---:|---:|",
              f"| Q of the best closer move | {m['foreign_near'] / j:.1%} | {m['fresh_near'] / j:.1%} | "
              f"{m['foreign_near_above'] / a:.1%} |",
              f"| Q(stay) | {m['foreign_stay'] / j:.1%} | {m['fresh_stay'] / j:.1%} | "
              f"{m['foreign_stay_above'] / a:.1%} |"]
    c = max(m["crash_moves"], 1)
    which = ("greedy moves that ended in a collision (under turns each entered a cell the mover's sonar showed "
             "taken)" if cfg.env_options.move_order == "turns" else
             "moves of the predators in a step that ended in a collision (not all of them caused it)")
    lines += ["", f"The {m['crash_moves']} {which}:", "", "| measure | value |", "|---|---:|",
              f"| its Q answered by a node that fails the state vigilance | {m['crash_foreign'] / c:.1%} |",
              f"| its Q answered by the uncommitted node | {m['crash_fresh'] / c:.1%} |",
              f"| its Q answered by a node that never learned that move (another action's node) | "
              f"{m['crash_other_action'] / c:.1%} |",
              f"| median Q of the move / median Q(stay) in the same state | {d['q_crash']:.3f} / "
              f"{d['q_crash_stay']:.3f} |"]
    rt = sum(r["outcomes"].values())
    lines += ["", f"The same env played by two scripted teams, {rt} trials each: *masked random* picks uniformly "
              "among each predator's allowed moves; the *bearing rule* steps along the prey bearing, else 45° "
              "to one side, the other, then 90°, to the first cell its mask allows and its sonar shows free, "
              "else stays (it reads only the sonar, the prey bearing and the action mask):", "",
              "| team | success | collision | escape | time-out | mean most ring cells held | away: went closer | "
              "ring: left it | away: mean reward of a move closer / of staying in place | away: collisions per "
              "move closer / per stay in place |", "|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name, x in (("greedy learner", d), *teams.items()):
        mv, n = x["moves"], sum(x["outcomes"].values())
        shares = " | ".join(f"{x['outcomes'][o] / max(n, 1):.1%}" for o in OUTCOMES[1:])
        lines.append(f"| {name} | {shares} | {mean(x['best_ring']):.2f} | {mv['n_closer'] / max(mv['away'], 1):.1%} | "
                     f"{mv['left'] / max(mv['ring'], 1):.1%} | {mv['r_closer'] / max(mv['n_closer'], 1):.3f} / "
                     f"{mv['r_put'] / max(mv['n_put'], 1):.3f} | {mv['c_closer'] / max(mv['n_closer'], 1):.1%} / "
                     f"{mv['c_put'] / max(mv['n_put'], 1):.1%} |")
    lines += ["", "The end game: moves of a predator 2 cells from the prey with every cell that would bring it "
              "closer held by a predator, so that only a walk around the ring reaches a free ring cell (the "
              "gap). Nearer and farther: the move shortened or lengthened the predator's shortest path to a gap, "
              "around the prey and the other predators:", "",
              "| team | such moves | stayed in place | moved along (distance 2) | moved away | path to the gap "
              "shortened | lengthened |", "|---|---:|---:|---:|---:|---:|---:|"]
    for name, x in (("greedy learner", d), *teams.items()):
        mv = x["moves"]
        n = max(mv["eg_blocked"], 1)
        lines.append(f"| {name} | {mv['eg_blocked']} | " + " | ".join(
            f"{mv[f'eg_{k}'] / n:.1%}" for k in ("put", "side", "back", "gap_nearer", "gap_farther")) + " |")
    lines += end_game_q_lines(*d["eg_q"], *(d.get("eg_n") or ())) if d.get("eg_q") is not None else []
    return "\n".join(lines) + "\n"


LEARN_BINS = ((0, 0), (1, 4), (5, 19), (20, 99), (100, None))  # rows of the table by learn count


def end_game_q_lines(stay: torch.Tensor, along: torch.Tensor, n_stay: torch.Tensor | None = None,
                     n_along: torch.Tensor | None = None) -> list[str]:
    """The learner's ``Q(stay)`` against its best ``Q`` of a move along (to a free cell 2
    from the prey) in the blocked moves of the end-game table: the margin a longer horizon
    would have to beat.

    With ``n_stay`` and ``n_along`` (how many times the node read for each value had learned,
    under ``td_learning_schedule="visits"``), a second table splits the difference by the
    smaller of the two counts: if the spread is sampling noise it narrows as the counts grow.

    >>> lines = end_game_q_lines(torch.tensor([0.5, 0.4]), torch.tensor([0.4, 0.4]),
    ...                          torch.tensor([3, 30]), torch.tensor([50, 40]))
    >>> [line.split(" | ")[1] for line in lines if line.startswith("| 1-4") or line.startswith("| 20-99")]
    ['1', '1']
    """
    if not stay.numel():
        return ["", "No blocked move of the learner had a free move along."]
    if (n_stay is None) != (n_along is None):
        raise ValueError("end_game_q_lines: pass both n_stay and n_along, or neither")
    if n_stay is not None and not (n_stay.shape == n_along.shape == stay.shape):
        raise ValueError(f"end_game_q_lines: n_stay {tuple(n_stay.shape)} and n_along {tuple(n_along.shape)} "
                         f"must have the shape of stay {tuple(stay.shape)}")
    diff = (stay - along).double()
    return _q_table(stay, along, diff) + ([] if n_stay is None else _learns_table(diff, n_stay, n_along))


def _learns_table(diff: torch.Tensor, n_stay: torch.Tensor, n_along: torch.Tensor) -> list[str]:
    fewer = torch.minimum(n_stay, n_along)
    lines = ["", "The same differences by how many times the nodes read for them had learned (the smaller of the "
             "two counts; 0: an uncommitted node answered). Under the visits schedule a node's α is "
             "max(floor, 1/(n + 1)), so the floor sets it from n = 1/floor − 1 on:", "",
             "| fewer learns | pairs | stay minus along: mean | std | stay ranked above |", "|---|---:|---:|---:|---:|"]
    for lo, hi in LEARN_BINS:
        sel = (fewer >= lo) & (fewer <= hi if hi is not None else True)
        x = diff[sel]
        name = f"{lo}" if lo == hi else (f"{lo}-{hi}" if hi is not None else f"≥ {lo}")
        std = f"{x.std().item():.4f}" if x.numel() > 1 else "–"
        mean = f"{x.mean().item():+.4f}" if x.numel() else "–"
        above = f"{(x > 0).double().mean().item():.1%}" if x.numel() else "–"
        lines.append(f"| {name} | {x.numel()} | {mean} | {std} | {above} |")
    lines += ["", f"Median learns of the node read: {n_stay.double().median().item():.0f} for Q(stay), "
                  f"{n_along.double().median().item():.0f} for the best Q along."]
    return lines


def _q_table(stay, along, diff) -> list[str]:
    near = diff.abs() < 0.01
    return ["", "The learner's values in those moves that had a free move along (Q(stay) against the best Q "
            "of a move along, both as read for the move):", "",
            "| moves | Q(stay) mean | best Q along mean | stay minus along: mean | median | std | "
            "stay ranked above | equal | within ±0.01 | of those, stay above |",
            "|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|",
            f"| {stay.numel()} | {stay.mean().item():.3f} | {along.mean().item():.3f} | {diff.mean().item():+.4f} | "
            f"{diff.median().item():+.4f} | {diff.std().item() if diff.numel() > 1 else float('nan'):.4f} | "
            f"{(diff > 0).double().mean().item():.1%} | {(diff == 0).double().mean().item():.1%} | "
            f"{near.double().mean().item():.1%} | {(diff[near] > 0).double().mean().item():.1%} |"]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run", nargs="?", help="a pursuit run folder with a checkpoint")
    parser.add_argument("--trials", type=int, default=10, help="greedy trials per field")
    parser.add_argument("--out", help="output file (default docs/results/pursuit/greedy_diagnosis_<run name>.md)")
    parser.add_argument("--tiny", action="store_true", help="train a tiny run in a temp dir, then diagnose it")
    a = parser.parse_args()
    if a.trials < 1:
        parser.error(f"--trials={a.trials} must be >= 1")
    if a.tiny:
        run = tiny_run(["config=pursuit_cat", "env.num_predators=3", "env.size=8", "env.move_order=turns"], "pursuit_diag_")
        a.run, a.out, a.trials = str(run), str(run.parent / "diag.md"), 2
    if a.run is None:
        parser.error("give a run folder, or --tiny")
    out = Path(a.out) if a.out else ROOT / "docs" / "results" / "pursuit" / f"greedy_diagnosis_{Path(a.run).name}.md"
    write_report(report(diagnose(a.run, a.trials), {team: diagnose(a.run, a.trials, team) for team in TEAMS},
                        f"python examples/pursuit_greedy_diagnosis.py {a.run} --trials {a.trials}"), out)


def tiny_run(overrides: list[str], prefix: str) -> Path:
    """For ``--tiny``: train a 4-trial, 2-seed run with ``overrides`` in a new temp folder; its run folder."""
    from torchrl_falcon.trainers.sweep import run_one

    run = Path(tempfile.mkdtemp(prefix=prefix)) / "run"
    run_one([*overrides, "trials=4", "seeds=2", "window=2", "progress=false", "logging.figures=false", f"out={run}"],
            verbose=False)
    return run


def write_report(text: str, out: Path) -> None:
    """Write the markdown report ``text`` to ``out`` (making its folder) and print it."""
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(text)


if __name__ == "__main__":
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    main()
