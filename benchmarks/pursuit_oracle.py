"""Is capture feasible in ``PursuitEnv`` at all? A census of capturable states and scripted teams.

Two measurements, both independent of any learner:

1. **Census** (``--census``): every placement of the 8 predators in the 5×5 block around a
   prey cell ``P`` (C(24, 8) = 735,471 placements; a predator outside it cannot reach a
   neighbour of ``P`` in one move, and all 8 are needed). A placement is *pre-capture* for a
   prey that arrives at ``P`` from ``Q`` (``Q = P``: the prey stays) when (a) the predators can
   fill all 8 neighbour cells of ``P`` in one move (a perfect matching, Hall's condition) and
   (b) the escape prey at ``Q`` picks ``P`` among its legal moves (in its argmax set; the
   probability is ``1/#ties``). Under ``move_order="simultaneous"`` with the prey's vacated
   cell blocked (the env's default) a capture needs ``Q = P``: the cell the prey left is a
   neighbour of ``P`` that no predator may enter in that step. Under ``predators_first``, or
   with the vacated cell free, ``Q`` may be any neighbour. ``--metric`` swaps the prey's
   distance (the paper does not name one).

2. **Scripted teams** with full knowledge of the positions (read from the env) acting in the
   real env, ``--fields`` fields at once, one trial each:

   * ``random``: masked-random predators (what an untrained learner does; no collision
     avoidance);
   * ``local``: every predator steps toward the prey, avoiding only the cells its sonar
     shows taken (a policy the CAT state can express; no coordination);
   * ``greedy``: every predator steps to the free cell nearest the prey (Chebyshev, then
     Euclidean), never into a cell another predator holds or has claimed: predators moving
     one after another, each seeing where the earlier ones went;
   * ``slots``: the 8 neighbour cells of the prey's *predicted* cell (the escape prey is
     simulated; under ``predators_first`` the current cell) are assigned to the predators by
     a minimum-cost assignment (Chebyshev + 0.1·Euclidean², SciPy's Hungarian solver), and
     each steps toward its slot with the same collision avoidance;
   * ``planner``: random shooting: ``--samples`` joint moves per field (each predator's move
     drawn from a softmax over its distance to its slot; sample 0 is the ``slots`` move),
     each simulated ``--horizon`` steps through the env's rules including the prey's reply,
     valued by capture (+1000), collision (−2000) or escape (−1000), "capturable next step"
     (+100: the census test on the simulated state), then :data:`WEIGHTS` × (slot cost, the
     prey's gain from moving, its distance to the edge); the best first move is played.

   Collision avoidance is exact for the teams' own moves (no two predators claim one cell,
   nobody enters a cell a not-yet-moved predator holds, so no swaps either); a predator that
   aims at a cell the prey may move to keeps its own cell claimed, so that being blocked
   there (it stays) is harmless.

   Under ``move_order=turns`` (one predator moves per env step, in index order, and the
   prey after the round) ``greedy`` and ``slots`` plan one joint move per round, the
   predators choosing in index order, which the env then plays move by move exactly; the
   prey is aimed at where it stands. ``random`` and ``local`` act at every turn on the field
   as the movers before left it. The planner does not model turns. (Replanning ``slots`` at
   every turn, the mover choosing first, captured 0.7% of 1,000 fields against the escape
   prey, against 9.3% planned per round.)

Usage::

    python benchmarks/pursuit_oracle.py --census
    python benchmarks/pursuit_oracle.py --teams greedy,slots --fields 1000
    python benchmarks/pursuit_oracle.py --teams planner --fields 256 env.move_order=predators_first
    python benchmarks/pursuit_oracle.py --grid          # the table in docs/results/pursuit.md

Extra ``key=value`` arguments are ``PursuitEnv`` options (``prey_policy=random``,
``vacated_prey_cell=free``, ``prey_pause=0.1``: the prey stays put at a tenth of its moves),
plus ``prey_metric=manhattan``, which swaps the escape prey's distance.
"""
from __future__ import annotations

import argparse
import itertools
import time

import numpy as np
import torch

from torchrl_falcon.envs import PursuitEnv
from torchrl_falcon.envs.prey import MOVES, STAY, StationaryPrey
from torchrl_falcon.envs.pursuit import OUTCOMES

NBRS = MOVES[:8]


# ---------------------------------------------------------------- prey variants (diagnostics only)
def distance(a: torch.Tensor, b: torch.Tensor, metric: str) -> torch.Tensor:
    d = (a - b).abs()
    if metric == "chebyshev":
        return d.amax(-1).float()
    if metric == "manhattan":
        return d.sum(-1).float()
    if metric == "euclidean":
        return d.float().pow(2).sum(-1).sqrt()
    raise ValueError(f"metric={metric!r} is not valid; expected chebyshev, manhattan or euclidean")


class VariantPrey:
    """The escape prey with another distance. Ties break uniformly at random, as in
    :class:`~torchrl_falcon.envs.prey.EscapePrey`."""

    def __init__(self, metric: str = "chebyshev"):
        self.metric = metric

    def scores(self, prey, predators):
        cells = prey[:, None] + MOVES.to(prey.device)
        return distance(cells[:, :, None], predators[:, None], self.metric).sum(-1)

    def __call__(self, prey, predators, legal, generator):
        score = self.scores(prey, predators)
        score = score + 1e-3 * torch.rand(score.shape, generator=generator, device=score.device)
        return torch.where(legal, score, -1.0).argmax(-1)

    def __repr__(self):
        return f"VariantPrey(metric={self.metric!r})"


# ---------------------------------------------------------------- census
def fillable(X: np.ndarray) -> np.ndarray:
    """Placements ``X`` ``[N, 8, 2]`` around ``P = (0, 0)`` that can fill its 8 neighbours in one move."""
    adj = np.abs(X[:, :, None, :] - NBRS.numpy()[None, None]).max(-1) <= 1  # [N, pred, target]
    tmask = (adj * (1 << np.arange(8))[None, :, None]).sum(1)  # per target: which predators reach it
    popcount = np.array([bin(i).count("1") for i in range(256)])
    ok = np.ones(len(X), bool)
    for T in range(1, 256):  # Hall's condition over every set of targets
        reach = np.zeros(len(X), np.int64)
        for t in range(8):
            if T >> t & 1:
                reach |= tmask[:, t]
        ok &= popcount[reach] >= popcount[T]
    return ok


def census(metric: str = "chebyshev") -> list[dict]:
    """Pre-capture placements per prey approach ``Q - P`` (see the module docstring)."""
    cells = np.array([(r, c) for r in range(-2, 3) for c in range(-2, 3) if (r, c) != (0, 0)])
    X = cells[np.array(list(itertools.combinations(range(24), 8)), dtype=np.int16)]  # [N, 8, 2]
    ok = fillable(X)
    moves, Xt = MOVES.numpy(), torch.from_numpy(X.astype(np.int64))
    rows = []
    for qi in (STAY, 0, 1):  # stay; arrive from the south (orthogonal); from the south-west (diagonal)
        Q = -moves[qi]  # the prey stood at Q and moved by moves[qi] onto P = (0, 0)
        free_q = ~(X == Q).all(-1).any(-1) if qi != STAY else np.ones(len(X), bool)
        dest = Q + moves  # [9, 2]
        score = distance(torch.from_numpy(dest)[None, :, None], Xt[:, None], metric).sum(-1).numpy()
        legal = ~(X[:, :, None, :] == dest[None, None]).all(-1).any(1)
        legal[:, STAY] = True
        s = np.where(legal, score, -1.0)
        best = s.max(1)
        chosen = legal[:, qi] & np.isclose(s[:, qi], best)
        ties = np.isclose(s, best[:, None]).sum(1)
        valid = ok & free_q & chosen
        rows.append(dict(approach=("stays on P" if qi == STAY else ("steps N onto P" if qi == 0 else "steps NE onto P")),
                         fillable=int((ok & free_q).sum()), precapture=int(valid.sum()),
                         strict=int((valid & (ties == 1)).sum()),
                         expected=float((1.0 / ties[valid]).sum()) if valid.any() else 0.0,
                         all_neighbours_held=int((valid & (np.abs(X).max(-1) == 1).all(-1)).sum())))
    return rows


# ---------------------------------------------------------------- scripted teams
def prey_choice(env: PursuitEnv, pos: torch.Tensor, prey: torch.Tensor):
    """The prey's argmax set ``[B, 9]`` (bool) seen from predators ``pos``, and whether it is known."""
    board = env._board
    around = board.around(prey)
    occ = board.occupancy(pos)
    legal = ~board.wall[around] & (occ.gather(1, around) == 0)
    legal[:, STAY] = True
    policy = env.prey_policy
    if isinstance(policy, StationaryPrey):
        return torch.nn.functional.one_hot(torch.full(prey.shape[:1], STAY), 9).bool(), True
    if hasattr(policy, "scores"):
        score = torch.where(legal, policy.scores(prey, pos).float(), -1.0)
        best = torch.isclose(score, score.amax(-1, keepdim=True)) & legal
        if getattr(policy, "move_prob", 1.0) < 1.0:  # a lazy prey may also stay
            best[:, STAY] = True
            return best, False
        return best, True
    return legal, False  # random prey: anything legal may happen


def _move_scores(dest: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    d = (dest - target).abs()
    return d.amax(-1).float() * 100 + d.float().pow(2).sum(-1)


def assign_slots(pos: torch.Tensor, slots: torch.Tensor) -> torch.Tensor:
    """Minimum-cost assignment of predators ``[B, K, 2]`` to slots ``[B, 8, 2]`` -> ``[B, K, 2]``."""
    from scipy.optimize import linear_sum_assignment

    d = (pos[:, :, None] - slots[:, None]).abs()
    cost = (d.amax(-1).float() + 0.1 * d.float().pow(2).sum(-1)).numpy()
    out = torch.empty_like(pos)
    for b in range(pos.shape[0]):
        r, c = linear_sum_assignment(cost[b])
        out[b, r] = slots[b, c]
    return out


def safe_moves(env: PursuitEnv, pos, target, forbidden, risky, order=None) -> torch.Tensor:
    """Each predator's best move toward ``target`` ``[B, K, 2]``, sequentially collision-free.

    ``forbidden`` ``[B, S*S]``: cells a move surely cannot enter (the env would block it);
    ``risky``: cells the prey may move to, where the move is blocked if it does. Predators
    nearest their target choose first; none aims at a cell already claimed or at the cell
    of a predator that has not chosen yet, and one that aims at a risky cell also keeps its
    own cell claimed, so that being blocked there is harmless. ``order`` ``[B, K]`` (default:
    nearest first) is the order in which they choose.
    """
    B, K, S = pos.shape[0], pos.shape[1], env.size
    dest = pos[:, :, None] + env._board.moves  # [B, K, 9, 2]
    inside = ((dest >= 0) & (dest < S)).all(-1)
    flat = (dest[..., 0].clamp(0, S - 1) * S + dest[..., 1].clamp(0, S - 1))
    score = _move_scores(dest, target[:, :, None])
    score = torch.where(inside & ~forbidden.gather(1, flat.flatten(1)).view(B, K, 9), score, float("inf"))
    if order is None:
        order = (pos - target).abs().amax(-1).argsort(dim=-1, stable=True)
    claimed = torch.zeros(B, S * S, dtype=torch.bool)
    pending = torch.zeros(B, S * S, dtype=torch.int32)
    pending.scatter_add_(1, pos[..., 0] * S + pos[..., 1], torch.ones(B, K, dtype=torch.int32))
    action = torch.full((B, K), STAY, dtype=torch.long)
    rows = torch.arange(B)
    for k in range(K):
        i = order[:, k]
        own = pos[rows, i, 0] * S + pos[rows, i, 1]
        pending[rows, own] -= 1
        f = flat[rows, i]  # [B, 9]
        sc = score[rows, i].clone()
        sc[claimed.gather(1, f) | (pending.gather(1, f) > 0)] = float("inf")
        sc[:, STAY] = torch.where(torch.isinf(sc[:, STAY]), 1e9, sc[:, STAY])  # staying is always safe
        a = sc.argmin(-1)
        action[rows, i] = a
        to = f[rows, a]
        claimed[rows, to] = True
        claimed[rows, own] |= risky[rows, to]
    return action


def team_action(name: str, env: PursuitEnv, rng: torch.Generator, samples: int = 256) -> torch.Tensor:
    pos, prey, S = env._pos.clone(), env._prey.clone(), env.size
    B, rows = pos.shape[0], torch.arange(pos.shape[0])
    here = prey[:, 0] * S + prey[:, 1]
    forbidden = torch.zeros(B, S * S, dtype=torch.bool)
    risky = torch.zeros(B, S * S, dtype=torch.bool)
    forbidden[rows, here] = True
    target_prey = prey
    if env.move_order == "simultaneous":
        best, known = prey_choice(env, pos, prey)
        cand = prey[:, None] + env._board.moves  # [B, 9, 2]
        candflat = cand[..., 0].clamp(0, S - 1) * S + cand[..., 1].clamp(0, S - 1)
        risky.scatter_(1, candflat, best)
        if getattr(env, "vacated_prey_cell", "blocked") == "free":
            # the prey's cell is open to a predator whenever the prey leaves it
            forbidden[rows, here] = best[:, STAY] & (best.sum(-1) == 1)
            risky[rows, here] = best[:, STAY] & ~forbidden[rows, here]
        else:
            risky[rows, here] = False
        # aim at the prey's likeliest cell: its unique choice, else where it stands
        unique = known & (best.sum(-1) == 1)
        target_prey = torch.where(unique[:, None], cand[rows, best.float().argmax(-1)], prey)
    if name == "random":  # masked-random predators: the untrained baseline, no collision avoidance
        mask = env._observation(torch.arange(B))[0]["action_mask"]
        return torch.where(mask, torch.rand(mask.shape, generator=rng), -1.0).argmax(-1)
    if name == "local":  # what the CAT state allows: chase, avoiding only the predators the sonar sees
        dest = pos[:, :, None] + env._board.moves
        inside = ((dest >= 0) & (dest < S)).all(-1)
        flat = dest[..., 0].clamp(0, S - 1) * S + dest[..., 1].clamp(0, S - 1)
        held = torch.zeros(B, S * S, dtype=torch.bool)
        held[rows[:, None], pos[..., 0] * S + pos[..., 1]] = True
        bad = ~inside | held.gather(1, flat.flatten(1)).view(B, -1, 9) | forbidden.gather(1, flat.flatten(1)).view(B, -1, 9)
        score = torch.where(bad, float("inf"), _move_scores(dest, prey[:, None, None]))
        score[..., STAY] = torch.where(torch.isinf(score[..., STAY]), 1e9, score[..., STAY])
        noise = 1e-3 * torch.rand(score.shape, generator=rng)
        return (score + noise).argmin(-1)
    # under turns the joint move is planned in the env's move order (index order), so that no
    # predator aims at the cell of one that moves after it
    order = torch.arange(pos.shape[1]).expand(B, -1) if env.move_order == "turns" else None
    if name == "greedy":
        return safe_moves(env, pos, target_prey[:, None].expand_as(pos), forbidden, risky, order)
    slots = assign_slots(pos, target_prey[:, None] + NBRS)
    action = safe_moves(env, pos, slots, forbidden, risky, order)
    if name == "slots":
        return action
    if name == "planner":
        if env.move_order == "turns":
            raise ValueError("team='planner' does not model move_order='turns' (its simulated rules move the "
                             "predators jointly); use random, local, greedy or slots")
        return plan(env, pos, prey, slots, action, rng, samples, HORIZON[0])
    raise ValueError(f"team={name!r} is not valid; expected random, local, greedy, slots or planner")


# ---------------------------------------------------------------- planner: the env's rules on copies
def plan(env, pos, prey, slots, base, rng, samples, horizon=1):
    """Random shooting over joint moves (``horizon`` steps), scored through the env's own rules.

    Each predator keeps its assigned slot offset from the prey; a sampled move is drawn from
    a softmax over the Chebyshev distance to that slot. Sequence 0 plays the ``slots`` move
    first. A sequence is valued by its first failure or capture, else by its last state.
    """
    B, K = pos.shape[:2]
    M, S = samples, env.size
    offset = (slots - prey[:, None])[:, None].expand(B, M, K, 2).reshape(B * M, K, 2)
    cur = pos[:, None].expand(B, M, K, 2).reshape(B * M, K, 2)
    cprey = prey[:, None].expand(B, M, 2).reshape(B * M, 2)
    first = None
    done = torch.zeros(B * M, dtype=torch.long)
    total = torch.zeros(B * M)
    for h in range(horizon):
        dest = cur[:, :, None] + env._board.moves  # [N, K, 9, 2]
        inside = ((dest >= 0) & (dest < S)).all(-1)
        logits = -(dest - (cprey[:, None] + offset)[:, :, None]).abs().amax(-1).float() * 1.5
        probs = torch.softmax(torch.where(inside, logits, -1e9), -1)
        acts = torch.multinomial(probs.view(-1, 9), 1, generator=rng).view(B * M, K)
        if h == 0:
            acts.view(B, M, K)[:, 0] = base
            first = acts.view(B, M, K).clone()
        npos, nprey, code = rules(env, cur, cprey, acts, rng)
        live = done == 0
        value = plan_value(env, npos, nprey, code)
        total = torch.where(live, value * (0.9 ** h), total)
        done = torch.where(live & (code != 0), code, done)
        cur = torch.where((done == 0)[:, None, None], npos, cur)
        cprey = torch.where((done == 0)[:, None], nprey, cprey)
    best = total.view(B, M).argmax(-1)
    return first[torch.arange(B), best]


#: planner look-ahead in steps (``--horizon``)
HORIZON = [1]

#: planner weights: slot cost, the prey's gain from moving, its distance to the edge.
WEIGHTS = dict(cost=1.0, gain=2.0, edge=0.5)


def plan_value(env, pos, prey, code):
    """Value of simulated states: capture >> capturable next step >> a shaped term; failures worst."""
    S = env.size
    d = (pos[:, :, None] - (prey[:, None] + NBRS)[:, None]).abs().amax(-1).float()  # [N, K, 8]
    cost = d.min(1).values.sum(-1) + d.min(2).values.sum(-1)
    edge = torch.minimum(prey, S - 1 - prey).amin(-1).float()
    board = env._board
    around = board.around(prey)
    legal = ~board.wall[around] & (board.occupancy(pos).gather(1, around) == 0)
    legal[:, STAY] = True
    cells = prey[:, None, None] + MOVES[None, :, None]  # [N, 9, 1, 2] against pos [N, 1, K, 2]
    score = (cells - pos[:, None]).abs().amax(-1).sum(-1).float()  # the escape prey's scores [N, 9]
    score = torch.where(legal, score, -1.0)
    gain = score.amax(-1) - score[:, STAY]
    if env.move_order == "predators_first":
        nxt = capturable(pos, prey)
    else:  # the prey moves first next step: only its unique choice can be predicted
        best = torch.isclose(score, score.amax(-1, keepdim=True))
        unique = best.sum(-1) == 1
        target = prey + MOVES[best.float().argmax(-1)]
        moved = (target != prey).any(-1)
        nxt = unique & capturable(pos, target)
        if getattr(env, "vacated_prey_cell", "blocked") != "free":
            nxt &= ~moved
    w = WEIGHTS
    value = -w["cost"] * cost - w["gain"] * gain + w["edge"] * edge
    return value + 100.0 * nxt + 1000.0 * (code == 1) - 2000.0 * (code == 2) - 1000.0 * (code == 3)


def capturable(pos: torch.Tensor, prey: torch.Tensor) -> torch.Tensor:
    """Whether the predators can fill all 8 neighbours of the prey in one move (Hall's condition)."""
    rel = pos - prey[:, None]  # [N, K, 2]
    adj = (rel[:, :, None] - NBRS[None, None]).abs().amax(-1) <= 1  # [N, K, 8]
    tmask = (adj.long() * (1 << torch.arange(adj.shape[1]))[None, :, None]).sum(1)  # [N, 8]
    ok = torch.ones(pos.shape[0], dtype=torch.bool)
    pc = torch.tensor([bin(i).count("1") for i in range(1 << adj.shape[1])])
    for T in range(1, 256):
        reach = torch.zeros(pos.shape[0], dtype=torch.long)
        for t in range(8):
            if T >> t & 1:
                reach |= tmask[:, t]
        ok &= pc[reach] >= bin(T).count("1")
    return ok


def rules(env: PursuitEnv, pos, prey, action, rng):
    """The env's step rules on ``N`` copies (no env state touched): new positions, prey, outcome."""
    board, S, K = env._board, env.size, pos.shape[1]
    occ = board.occupancy(pos)
    gen = torch.Generator().manual_seed(int(torch.randint(0, 2**31, (1,), generator=rng)))
    vacated_free = getattr(env, "vacated_prey_cell", "blocked") == "free"

    def predator_step(prey_old, prey_new):
        dest = pos + board.moves[action]
        inside = ((dest >= 0) & (dest < S)).all(-1)
        free = (dest != prey_new[:, None]).any(-1)
        if not vacated_free:
            free &= (dest != prey_old[:, None]).any(-1)
        return torch.where((inside & free)[..., None], dest, pos)

    def prey_step(p, preds, o):
        around = board.around(p)
        legal = ~board.wall[around] & (o.gather(1, around) == 0)
        legal[:, STAY] = True
        act = env.prey_policy(p, preds, legal, gen).long()
        return p + board.moves[act]

    if env.move_order == "simultaneous":
        nprey = prey_step(prey, pos, occ)
        npos = predator_step(prey, nprey)
    else:
        npos = predator_step(prey, prey)
        nprey = prey_step(prey, npos, board.occupancy(npos))
    nocc = board.occupancy(npos)
    flat = board.flat(npos)
    crash = (nocc.gather(1, flat) > 1).any(-1)
    if env.swap_collision:
        eye = torch.eye(K, dtype=torch.bool)
        before = board.flat(pos)
        crash |= ((flat[:, :, None] == before[:, None, :]) & (before[:, :, None] == flat[:, None, :]) & ~eye).flatten(1).any(-1)
    escaped = ((nprey == 0) | (nprey == S - 1)).any(-1)
    captured = (nocc.gather(1, board.around(nprey)[:, :STAY]) > 0).all(-1)
    code = torch.where(crash, 2, torch.where(escaped, 3, torch.where(captured, 1, 0)))
    return npos, nprey, code


# ---------------------------------------------------------------- runs
def make_env(fields: int, seed: int, options: dict) -> PursuitEnv:
    options = dict(options)
    metric = options.pop("prey_metric", "chebyshev")
    if metric != "chebyshev":
        options["prey_policy"] = VariantPrey(metric)
    return PursuitEnv(num_predators=8, size=16, state="cat", batch_size=[fields], seed=seed, **options)


def run_team(team: str, fields: int = 1000, seed: int = 0, samples: int = 256, **options) -> dict:
    options = dict(options)
    start = options.pop("start", "env")
    env = make_env(fields, seed, options)
    rng = torch.Generator().manual_seed(seed + 1)
    td = env.reset()
    if start == "fig11":  # Fig. 11 read literally: the 4 corners and the 4 (near-)midpoints, unrotated
        per = env._board.perimeter
        predators = per[torch.arange(8) * per.shape[0] // 8][None].expand(fields, 8, 2)
        td = env.reset_from_layout(predators=predators, prey=env._prey.clone())
    elif start != "env":
        raise ValueError(f"start={start!r} is not valid; expected env or fig11")
    t0 = time.perf_counter()
    steps = torch.zeros(fields, dtype=torch.long)
    turns = env.num_predators if env.move_order == "turns" else 1  # env steps per round
    for i in range(env.max_steps * turns):
        if i % turns == 0 or team in ("random", "local"):  # per-predator teams sense at every turn
            action = team_action(team, env, rng, samples)
        td["agents", "action"] = action
        td = env.step(td)["next"]
        steps = env._t.clone()
        if (env._outcome != 0).all():
            break
    outcome = env._outcome
    row = {name: (outcome == i).float().mean().item() for i, name in enumerate(OUTCOMES) if name != "active"}
    won = outcome == 1
    row["steps_to_capture"] = steps[won].float().mean().item() if won.any() else float("nan")
    esc = outcome == 3
    row["steps_to_escape"] = steps[esc].float().mean().item() if esc.any() else float("nan")
    row["seconds"] = time.perf_counter() - t0
    return row


def parse_options(items: list[str]) -> dict:
    out = {}
    for item in items:
        key, _, value = item.partition("=")
        key = key.removeprefix("env.")
        if value in ("True", "true", "False", "false"):
            out[key] = value.lower() == "true"
        else:
            try:
                out[key] = int(value)
            except ValueError:
                try:
                    out[key] = float(value)
                except ValueError:
                    out[key] = value
    return out


def table(rows: list[tuple[str, str, dict]]) -> str:
    lines = ["| team | env options | success | collision | escape | timeout | steps to capture | steps to escape |",
             "|---|---|---|---|---|---|---|---|"]
    for team, opts, r in rows:
        lines.append(f"| {team} | {opts or 'default'} | {r['success']:.1%} | {r['collision']:.1%} | "
                     f"{r['escape']:.1%} | {r['timeout']:.1%} | {r['steps_to_capture']:.2f} | {r['steps_to_escape']:.2f} |")
    return "\n".join(lines)


#: the table of ``docs/results/pursuit.md``: (teams, env options) per row group.
GRID = [
    ("random,local,greedy,slots", ""), ("greedy,slots", "swap_collision=true"), ("greedy,slots", "prey_start=random"),
    ("greedy,slots", "predator_start=random"), ("greedy,slots", "start=fig11"),
    ("random,greedy,slots", "prey_policy=random"), ("greedy,slots", "prey_policy=stationary"),
    ("greedy,slots", "vacated_prey_cell=free"), ("planner", "vacated_prey_cell=free"),
    ("random,local,greedy,slots", "move_order=predators_first"), ("planner", "move_order=predators_first"),
    ("slots", "move_order=predators_first swap_collision=true"),
    ("slots", "move_order=predators_first prey_start=random"),
    ("slots", "move_order=predators_first predator_start=random"),
    ("slots,planner", "move_order=predators_first start=fig11"),
    ("random,local,slots", "move_order=predators_first prey_policy=random"),
    ("random,local,slots", "move_order=predators_first prey_policy=stationary"),
    ("random,local,greedy,slots", "move_order=turns"),
    ("random,local,greedy,slots", "move_order=turns prey_policy=stationary"),
    ("slots", "prey_metric=manhattan"), ("slots", "move_order=predators_first prey_metric=manhattan"),
    ("slots", "prey_metric=euclidean"), ("slots", "move_order=predators_first prey_metric=euclidean"),
    ("slots", "prey_pause=0.1"), ("slots", "move_order=predators_first prey_pause=0.1"),
    ("slots", "prey_pause=0.2"), ("slots", "move_order=predators_first prey_pause=0.2"),
    ("slots", "prey_pause=0.5"), ("slots", "move_order=predators_first prey_pause=0.5"),
]

#: the catchable stand-in's pause share (``--pauses``): each share under each move order, the
#: full-knowledge ``slots`` team against masked-random predators.
PAUSES = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7)


def pause_table(fields: int, seed: int, options: dict) -> str:
    """The stand-in's criterion 1 at each pause share of :data:`PAUSES`, under turns and with
    the predators moving after the prey: ``slots`` must capture at least 95% and masked-random
    predators less than 5%; the smallest share that meets both is marked per move order."""
    lines = ["| move order | prey pause | slots success | random success | slots steps to capture | meets criterion 1 |",
             "|---|---:|---:|---:|---:|---|"]
    for order in ("turns", "predators_first"):
        chosen = None
        for pause in PAUSES:
            opts = {**options, "move_order": order, "prey_pause": pause}
            slots, rand = run_team("slots", fields, seed, **opts), run_team("random", fields, seed, **opts)
            ok = slots["success"] >= 0.95 and rand["success"] < 0.05
            mark = "yes" + (" (smallest)" if ok and chosen is None else "") if ok else "no"
            chosen = pause if ok and chosen is None else chosen
            lines.append(f"| {order} | {pause:.1f} | {slots['success']:.1%} | {rand['success']:.1%} | "
                         f"{slots['steps_to_capture']:.2f} | {mark} |")
            print(f"# {order} pause {pause}: slots {slots['success']:.1%}, random {rand['success']:.1%}", flush=True)
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--census", action="store_true", help="enumerate the pre-capture placements")
    p.add_argument("--metric", default="chebyshev", help="prey distance in the census")
    p.add_argument("--teams", default="greedy,slots", help="comma-separated: greedy, slots, planner")
    p.add_argument("--grid", action="store_true", help="every row of the results table")
    p.add_argument("--pauses", action="store_true",
                   help="the stand-in's pause share: slots and random at each share of PAUSES, per move order")
    p.add_argument("--fields", type=int, default=1000)
    p.add_argument("--planner-fields", type=int, default=256, help="--grid: fields of the planner rows")
    p.add_argument("--samples", type=int, default=256, help="planner: joint moves tried per field and step")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--horizon", type=int, default=1, help="planner look-ahead in steps")
    p.add_argument("--weights", default="", help="planner weights, e.g. cost=1,gain=2,edge=0.5")
    p.add_argument("options", nargs="*", help="PursuitEnv options key=value")
    args = p.parse_args()
    torch.set_num_threads(1)
    if args.census:
        rows = census(args.metric)
        print(f"census, prey distance {args.metric}")
        print("| prey move | placements that fill N(P) | pre-capture | prey's choice unique | expected captures | all 8 already held |")
        print("|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['approach']} | {r['fillable']:,} | {r['precapture']:,} | {r['strict']:,} | "
                  f"{r['expected']:.1f} | {r['all_neighbours_held']} |")
        return
    if args.grid:
        rows = []
        for teams, opts in GRID:
            for team in teams.split(","):
                fields = min(args.fields, args.planner_fields) if team == "planner" else args.fields
                r = run_team(team, fields, args.seed, args.samples, **parse_options(opts.split()))
                rows.append((team + (f" ({fields} fields)" if fields != args.fields else ""), opts, r))
                print(f"# {team} {opts}: {r['success']:.1%} in {r['seconds']:.1f} s", flush=True)
        print(table(rows))
        return
    if args.pauses:
        print(pause_table(args.fields, args.seed, parse_options(args.options)))
        return
    options = parse_options(args.options)
    HORIZON[0] = args.horizon
    for item in filter(None, args.weights.split(",")):
        key, _, value = item.partition("=")
        WEIGHTS[key] = float(value)
    rows = []
    for team in args.teams.split(","):
        r = run_team(team, args.fields, args.seed, args.samples, **options)
        rows.append((team, " ".join(args.options), r))
        print(f"# {team}: {r['seconds']:.1f} s", flush=True)
    print(table(rows))


if __name__ == "__main__":
    main()
