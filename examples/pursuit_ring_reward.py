"""Does the hybrid reward pay the last predator for walking around the ring to the free cell?

The greedy diagnoses of the bearing-kept runs (``docs/results/pursuit.md``) find a
predator two cells from the prey ranking "stay" first in most of its moves while the ring
is almost closed. This script asks what the paper's hybrid reward
``r = 1/((1 + d^i)(1 + d^c))`` (Section VI-B) gives in that position, using the env's own
reward (:meth:`~torchrl_falcon.envs._pursuit_board.Board.shaped_reward`), with no learner.

Every position of the end game is enumerated: the prey in the middle of a 16×16 field, 7
of its 8 neighbour cells held, the 8th predator on one of the 16 cells at distance 2, and
the free ring cell (the gap) at least 2 moves away from it (otherwise its closing move is a
capture, reward 1). That is 96 positions. For each, every legal move of the 8th predator
(not into a held cell or the prey's) is scored by the reward after it, and the best move
that shortens its path to the gap (a shortest path around the held cells) is compared
with staying. Both CAT positions of ``PursuitEnv`` are scored: ``cat_position="rounded"``
(the default: the mean predator cell rounded to a cell) and ``"mean"`` (the exact mean).

Two more tables ask why a blocked predator of a learned team stays in place there:

* **What its observation tells.** The 8th predator's Table II state (the env's own
  :meth:`~torchrl_falcon.envs._pursuit_board.Board.state`, with ``distance_bins=4`` as in the
  runs) is computed in each position. Positions that share an observation must get the
  same move from any policy that reads only the observation (as TD-FALCON's does), so the
  best such policy shortens the path to the gap, per observation, in as many positions as
  its best single move does.
* **What a longer horizon pays.** With the other 7 held in place, the end game is a small
  deterministic decision problem over the 8th predator's cell: the env's running reward
  after each move, 1 and the end at the capture, 0 and the end at a collision (a move into
  a held cell), a blocked move (off the field, onto the prey) stays in place. Value
  iteration to the fixed point of the bounded Q rule of TD-FALCON,
  ``Q(s, a) = min(1, r + γ max Q(s', ·))`` (eq. 7 stops where ``Q = 1``), gives with full
  knowledge of the gap how much more the best move toward the gap is worth than staying,
  for several γ. The same values averaged over the positions that share an observation
  (the most a learner that reads the observation can see) give the move it would then rank
  first. The time-out (30 rounds) is left out: it only lowers far values.

It writes ``docs/results/pursuit/ring_reward.md`` (or ``--out``) and prints the tables.

Usage::

    python examples/pursuit_ring_reward.py      # seconds
    python examples/pursuit_ring_reward.py --tiny
"""
from __future__ import annotations

import argparse
import functools
import os
from pathlib import Path

import torch

from torchrl_falcon.envs import PursuitEnv
from torchrl_falcon.envs._grid import path_length as grid_path_length
from torchrl_falcon.envs.prey import MOVES, STAY

ROOT = Path(__file__).resolve().parents[1]
SIZE = 16
PREY = (SIZE // 2, SIZE // 2)
CAT_POSITIONS = ("rounded", "mean")
#: the states of the observation table: ``(label, state, cat_position)``.
STATES = (("non-cooperative", "non_cooperative", "rounded"), ("CAT, rounded centre", "cat", "rounded"),
          ("CAT, exact centre", "cat", "mean"), ("all-bearing", "all_bearing", "rounded"))
#: the horizons of the value table, and for each reward the state whose observation averages it.
GAMMAS = (0.01, 0.1, 0.3, 0.5, 0.6, 0.7)
REWARDS = (("individual (non-cooperative)", "individual", "rounded", "non_cooperative"),
           ("hybrid, exact centre (CAT)", "hybrid", "mean", "cat"))


def path_length(start: tuple, goal: tuple, blocked: set, size: int) -> int:
    """Moves from ``start`` to ``goal`` on the field, around the ``blocked`` cells."""
    n = grid_path_length(start, {goal}, blocked, size)
    if n is None:
        raise ValueError(f"no path from {start} to {goal}")
    return n


def end_games() -> list[tuple[list, tuple, tuple]]:
    """``(ring cells held, the 8th predator's cell, the gap)`` of every end-game position."""
    px, py = PREY
    ring = [(px + dx, py + dy) for dx, dy in MOVES[:STAY].tolist()]
    outer = [(px + dx, py + dy) for dx in range(-2, 3) for dy in range(-2, 3) if max(abs(dx), abs(dy)) == 2]
    games = []
    for gap in ring:
        held = [c for c in ring if c != gap]
        for p in outer:
            if path_length(p, gap, set(held) | {PREY}, SIZE) >= 2:
                games.append((held, p, gap))
    return games


def score(cat_position: str, games: list, short: torch.Tensor) -> dict:
    """For each end game: the gain of the best move toward the gap (``short``, from
    :func:`shortening`) over staying, and its path length."""
    env = PursuitEnv(num_predators=8, size=SIZE, prey_policy="stationary", cat_position=cat_position)
    board = env._board
    prey = torch.tensor([PREY])
    gains, lengths, stays = [], [], []
    for i, (held, p, gap) in enumerate(games):
        blocked = set(held) | {PREY}
        here = path_length(p, gap, blocked, SIZE)
        cells, toward = [], []
        for a, m in enumerate(MOVES.tolist()):
            q = (p[0] + m[0], p[1] + m[1])
            if q in blocked or not (0 <= q[0] < SIZE and 0 <= q[1] < SIZE):
                continue
            cells.append(q)
            toward.append(bool(short[i, a]))
        pos = torch.tensor([[*held, q] for q in cells])  # [moves, 8, 2]: one row per legal move
        reward = board.shaped_reward(pos, prey.expand(len(cells), 2), cooperative=True)[:, -1]
        stay = reward[cells.index(p)]
        best_toward = reward[torch.tensor(toward)].max()
        gains.append((best_toward - stay).item())
        lengths.append(here)
        stays.append(stay.item())
    return dict(gain=torch.tensor(gains), length=torch.tensor(lengths), stay=torch.tensor(stays))


def shortening(games: list) -> torch.Tensor:
    """``[len(games), 9]`` bool: the move is legal, not "stay", and shortens the 8th predator's
    path to the gap (around the held cells and the prey)."""
    out = torch.zeros(len(games), len(MOVES), dtype=torch.bool)
    for i, (held, p, gap) in enumerate(games):
        blocked = set(held) | {PREY}
        here = path_length(p, gap, blocked, SIZE)
        for a, m in enumerate(MOVES.tolist()):
            q = (p[0] + m[0], p[1] + m[1])
            if m != [0, 0] and q not in blocked and 0 <= q[0] < SIZE and 0 <= q[1] < SIZE:
                out[i, a] = path_length(q, gap, blocked, SIZE) < here
    return out


def observations(games: list, state: str, cat_position: str) -> torch.Tensor:
    """The 8th predator's Table II observation ``[len(games), D]`` in each end game
    (``distance_bins=4``, as in the bearing-and-distance-kept runs)."""
    env = PursuitEnv(num_predators=8, size=SIZE, prey_policy="stationary", state=state,
                     cat_position=cat_position, distance_bins=4)
    board = env._board
    pos = torch.tensor([[*held, p] for held, p, _ in games])
    prey = torch.tensor([PREY]).expand(len(games), 2)
    obs, _ = board.state(state, pos, prey, board.occupancy(pos), env._others, env._nearest_others, env.part_dims)
    return obs[:, -1]


def groups(obs: torch.Tensor) -> torch.Tensor:
    """``[n]`` index of each row's distinct observation."""
    return torch.unique(obs, dim=0, return_inverse=True)[1]


CELLS = [(x, y) for x in range(SIZE) for y in range(SIZE)]


@functools.lru_cache(maxsize=None)
def transitions(held: tuple, gap: tuple) -> tuple[torch.Tensor, torch.Tensor]:
    """For the 8th predator on each field cell (index ``x * SIZE + y``) and each move: the cell
    it ends on ``[SIZE², 9]``, and the reward that ends the trial there (1 capture, 0
    collision) or -1 (the trial goes on) ``[SIZE², 9]``."""
    nxt = torch.zeros(len(CELLS), len(MOVES), dtype=torch.long)
    ends = torch.full((len(CELLS), len(MOVES)), -1.0, dtype=torch.float64)
    for i, c in enumerate(CELLS):
        for a, m in enumerate(MOVES.tolist()):
            q = (c[0] + m[0], c[1] + m[1])
            if not (0 <= q[0] < SIZE and 0 <= q[1] < SIZE) or q == PREY:
                q = c  # blocked: it stays
            nxt[i, a] = q[0] * SIZE + q[1]
            if q == gap:
                ends[i, a] = 1.0
            elif q in held and q != c:
                ends[i, a] = 0.0
    return nxt, ends


def end_game_values(games: list, gamma: float, reward: str, cat_position: str) -> torch.Tensor:
    """``Q(s, a)`` ``[len(games), 9]`` (float64) of the 8th predator's cell in each end game, with the
    other 7 held in place: the fixed point of ``Q = min(1, r + γ max Q(s', ·))`` (the module
    docstring gives the rules)."""
    if reward not in ("individual", "hybrid"):
        raise ValueError(f"reward={reward!r} is not valid; expected 'individual' or 'hybrid'")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma={gamma!r} must lie in [0, 1)")
    board = PursuitEnv(num_predators=8, size=SIZE, prey_policy="stationary", cat_position=cat_position)._board
    per_gap = {}
    for held, _, gap in games:
        if gap in per_gap:
            continue
        nxt, ends = transitions(tuple(held), gap)
        pos = torch.tensor([[*held, c] for c in CELLS])
        prey = torch.tensor([PREY]).expand(len(CELLS), 2)
        r = board.shaped_reward(pos, prey, cooperative=reward == "hybrid")[:, -1].double()[nxt]
        V = torch.zeros(len(CELLS), dtype=torch.float64)
        for _ in range(10_000):
            Q = torch.where(ends >= 0, ends, (r + gamma * V[nxt]).clamp(max=1.0))
            V_new = Q.max(1).values
            if torch.equal(V_new, V):
                break
            V = V_new
        else:
            raise RuntimeError(f"value iteration at gamma={gamma} did not reach its fixed point in 10,000 sweeps")
        per_gap[gap] = Q
    return torch.stack([per_gap[gap][p[0] * SIZE + p[1]] for _, p, gap in games])


def observation_table(games: list, short: torch.Tensor) -> list[str]:
    lines = ["What the 8th predator's observation tells about the gap. A policy that reads only the "
             "observation gives one move to all positions that share it:",
             "",
             "| state | distinct observations | best such policy shortens the path in | with the gap known |",
             "|---|---:|---:|---:|"]
    for label, state, cat_position in STATES:
        g = groups(observations(games, state, cat_position))
        best = sum(int(short[g == k].sum(0).max()) for k in range(int(g.max()) + 1))
        lines.append(f"| {label} | {int(g.max()) + 1} | {best} of {len(games)} ({100 * best / len(games):.0f}%) | "
                     f"{int(short.any(1).sum())} of {len(games)} |")
    return lines


def horizon_table(games: list, short: torch.Tensor) -> list[str]:
    lengths = torch.tensor([path_length(p, gap, set(held) | {PREY}, SIZE) for held, p, gap in games])
    Ls = sorted(set(lengths.tolist()))
    lines = ["What a longer horizon pays. The best move toward the gap minus staying, in Q at the fixed "
             "point of the bounded rule with the gap known (mean over the positions at each path length), "
             "and what a learner that reads the observation ranks first, with the values averaged "
             "over the positions that share it:",
             "",
             f"| reward | γ | {' | '.join(f'path {n}' for n in Ls)} | Q(stay) | through the observation: best move "
             "minus staying | ranked first: a move that shortens the path | stay |",
             f"|---|---:|{'---:|' * len(Ls)}---:|---:|---:|---:|"]
    for label, reward, cat_position, state in REWARDS:
        g = groups(observations(games, state, cat_position))
        for gamma in GAMMAS:
            Q = end_game_values(games, gamma, reward, cat_position)
            gain = Q.masked_fill(~short, float("-inf")).max(1).values - Q[:, STAY]
            seen = torch.zeros_like(Q).index_add_(0, g, Q)[g] / torch.bincount(g)[g][:, None].float()
            top = seen.argmax(1)  # the first of ties, as the lowest-index move
            ties_stay = (seen[:, STAY] >= seen.max(1).values - 1e-12)
            cells = " | ".join(f"{gain[lengths == n].mean().item():+.1e}" for n in Ls)
            first_short = int(short.gather(1, top[:, None])[:, 0].logical_and(~ties_stay).sum())
            seen_gain = (seen.max(1).values - seen[:, STAY]).mean().item()
            lines.append(f"| {label} | {gamma} | {cells} | {Q[:, STAY].mean().item():.3f} | {seen_gain:+.1e} | "
                         f"{first_short} of {len(games)} | {int(ties_stay.sum())} |")
    return lines


def table(results: dict, games: list) -> list[str]:
    lines = [f"{len(games)} end-game positions (7 ring cells held, the 8th predator 2 cells from the prey, "
             "the gap 2 or more moves away). The best move that shortens its path to the gap, against staying:",
             "",
             "| CAT position | path to the gap | positions | earns more | earns the same | earns less | mean gain | staying's mean reward |",
             "|---|---|---:|---:|---:|---:|---:|---:|"]
    for cat_position, r in results.items():
        gain, length = r["gain"], r["length"]
        for name, sel in [*((str(n), length == n) for n in sorted(set(length.tolist()))), ("all", length > 0)]:
            g = gain[sel]
            lines.append(f"| {cat_position} | {name} | {int(sel.sum())} | {int((g > 1e-9).sum())} | "
                         f"{int((g.abs() <= 1e-9).sum())} | {int((g < -1e-9).sum())} | {g.mean().item():+.4f} | "
                         f"{r['stay'][sel].mean().item():.4f} |")
    return lines


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--out", default=str(ROOT / "docs" / "results" / "pursuit" / "ring_reward.md"))
    parser.add_argument("--tiny", action="store_true", help="the same enumeration, written under TMPDIR")
    args = parser.parse_args()
    if args.tiny:
        args.out = os.path.join(os.environ.get("TMPDIR", "/tmp"), "pursuit_ring_reward_tiny.md")
    games = end_games()
    short = shortening(games)  # [96, 9]: the moves toward the gap, shared by the three tables
    results = {c: score(c, games, short) for c in CAT_POSITIONS}
    lines = ["# The hybrid reward in the end game", "", "`python examples/pursuit_ring_reward.py`", "",
             *table(results, games), "", *observation_table(games, short), "", *horizon_table(games, short)]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
