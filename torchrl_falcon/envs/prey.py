"""Prey policies for :class:`~torchrl_falcon.envs.pursuit.PursuitEnv`.

A prey policy is any callable ``policy(prey, predators, legal, generator) -> action``:

* ``prey`` ``[B, 2]`` and ``predators`` ``[B, K, 2]``: integer cells ``(row, col)``;
* ``legal`` ``[B, 9]`` bool: the moves the prey may make (staying, action 8, is always
  legal);
* ``generator``: the env's prey ``torch.Generator``, for any randomness, so that a seeded
  env replays the same prey;
* returns ``[B]`` integer actions in ``0..8``: compass moves ``0..7`` clockwise from north
  (:data:`~torchrl_falcon.envs._grid.DIRECTIONS`), then 8 = stay.

Policies see the whole batch at once and must not loop over fields.
"""
from __future__ import annotations

from typing import Literal, Protocol

import torch

from ._grid import DIRECTIONS, chebyshev

#: the nine moves of predators and prey: compass moves 0..7, then 8 = stay.
MOVES = torch.cat((DIRECTIONS, torch.zeros(1, 2, dtype=torch.long)))
STAY = 8
NUM_ACTIONS = 9


class PreyPolicy(Protocol):
    def __call__(self, prey: torch.Tensor, predators: torch.Tensor, legal: torch.Tensor,
                 generator: torch.Generator) -> torch.Tensor: ...


class EscapePrey:
    """The maximizing-distance escape strategy of the paper (its ref. [47]).

    Among its legal moves the prey takes the one whose cell has the largest *total*
    Chebyshev distance to all predators. Sums of Chebyshev distances tie often; ties
    break by ``tie_break``:

    * ``"random"`` (default): uniformly among the best moves, drawn from the env's
      seeded prey generator;
    * ``"first"``: the lowest action index (N, NE, E, SE, S, SW, W, NW, stay).

    Examples:
        >>> prey, predators = torch.tensor([[5, 5]]), torch.tensor([[[5, 3]]])
        >>> legal = torch.ones(1, 9, dtype=torch.bool)
        >>> EscapePrey("first")(prey, predators, legal, torch.Generator()).tolist()  # NE: 3 away
        [1]
    """

    def __init__(self, tie_break: Literal["random", "first"] = "random"):
        if tie_break not in ("random", "first"):
            raise ValueError(f"tie_break={tie_break!r} is not valid; expected one of ('random', 'first')")
        self.tie_break = tie_break

    def scores(self, prey: torch.Tensor, predators: torch.Tensor) -> torch.Tensor:
        """Total Chebyshev distance ``[B, 9]`` from each move's cell to the predators."""
        cells = prey[:, None] + MOVES.to(prey.device)  # [B, 9, 2]
        return chebyshev(cells[:, :, None], predators[:, None]).sum(-1)

    def __call__(self, prey, predators, legal, generator):
        score = self.scores(prey, predators).float()
        if self.tie_break == "random":
            # scores are integers, so noise below 1 only reorders equal scores
            score = score + 0.5 * torch.rand(score.shape, generator=generator, device=score.device)
        return torch.where(legal, score, -1.0).argmax(-1)  # argmax takes the first maximum

    def __repr__(self) -> str:
        return f"EscapePrey(tie_break={self.tie_break!r})"


class RandomPrey:
    """Uniformly random among the legal moves (staying included)."""

    def __call__(self, prey, predators, legal, generator):
        keys = torch.rand(legal.shape, generator=generator, device=legal.device)
        return torch.where(legal, keys, -1.0).argmax(-1)

    def __repr__(self) -> str:
        return "RandomPrey()"


class StationaryPrey:
    """Never moves (a curriculum start, and a fixed target for tests)."""

    def __call__(self, prey, predators, legal, generator):
        return torch.full(prey.shape[:1], STAY, dtype=torch.long, device=prey.device)

    def __repr__(self) -> str:
        return "StationaryPrey()"


#: name -> prey policy class, for ``PursuitEnv(prey_policy=name)``.
PREY_POLICIES = {"escape": EscapePrey, "random": RandomPrey, "stationary": StationaryPrey}
