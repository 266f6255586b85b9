"""Does the hybrid reward pay the last predator for walking around the ring to the free cell?

The greedy diagnoses of the bearing-kept runs (``docs/results/pursuit/README.md``) find a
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

It writes ``docs/results/pursuit/ring_reward.md`` (or ``--out``) and prints the table.

Usage::

    python examples/pursuit_ring_reward.py      # a second
    python examples/pursuit_ring_reward.py --tiny
"""
from __future__ import annotations

import argparse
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


def score(cat_position: str, games: list) -> dict:
    """For each end game: the gain of the best move toward the gap over staying, and its path length."""
    env = PursuitEnv(num_predators=8, size=SIZE, prey_policy="stationary", cat_position=cat_position)
    board = env._board
    prey = torch.tensor([PREY])
    gains, lengths, stays = [], [], []
    for held, p, gap in games:
        blocked = set(held) | {PREY}
        here = path_length(p, gap, blocked, SIZE)
        cells, toward = [], []
        for m in MOVES.tolist():
            q = (p[0] + m[0], p[1] + m[1])
            if q in blocked or not (0 <= q[0] < SIZE and 0 <= q[1] < SIZE):
                continue
            cells.append(q)
            toward.append(m != [0, 0] and path_length(q, gap, blocked, SIZE) < here)
        pos = torch.tensor([[*held, q] for q in cells])  # [moves, 8, 2]: one row per legal move
        reward = board.shaped_reward(pos, prey.expand(len(cells), 2), cooperative=True)[:, -1]
        stay = reward[cells.index(p)]
        best_toward = reward[torch.tensor(toward)].max()
        gains.append((best_toward - stay).item())
        lengths.append(here)
        stays.append(stay.item())
    return dict(gain=torch.tensor(gains), length=torch.tensor(lengths), stay=torch.tensor(stays))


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
    results = {c: score(c, games) for c in CAT_POSITIONS}
    lines = ["# The hybrid reward in the end game", "", "`python examples/pursuit_ring_reward.py`", "",
             *table(results, games)]
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
