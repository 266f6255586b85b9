"""Geometry and Table II state vectors of the pursuit game, batched over fields.

The field is held as a flat grid padded by one wall cell on each side, so that predator
occupancy, walls and the 8 neighbours of any cell are single gathers instead of pairwise
tests over predators. Bearings come from a table of every in-field offset instead of an
``atan2`` per step. :class:`~torchrl_falcon.envs.pursuit.PursuitEnv` documents the rules.
"""
from __future__ import annotations

import torch

from ._grid import chebyshev, compass_bearing
from .prey import MOVES, STAY

def part_dims(state: str, n_others: int, prey_distance: bool = False,
              distance_bins: int | None = None) -> dict[str, int]:
    """The parts of a state strategy's observation, in order, and their sizes.

    ``prey_distance`` puts the non-cooperative state's ``D`` in front of the others' parts;
    ``distance_bins=n`` appends the one-hot ``distance_bins`` part of ``n`` values.

    >>> part_dims("cat", 7, prey_distance=True)
    {'prey_distance': 2, 'sonar': 16, 'prey_bearing': 8, 'cat_bearing': 9}
    >>> part_dims("cat", 7, distance_bins=2)
    {'sonar': 16, 'prey_bearing': 8, 'cat_bearing': 9, 'distance_bins': 2}
    """
    parts = {"non_cooperative": dict(prey_distance=2, sonar=16, prey_bearing=8),
             "all_bearing": dict(sonar=16, prey_bearing=8, other_bearings=8 * n_others),
             "cat": dict(sonar=16, prey_bearing=8, cat_bearing=9)}[state]
    parts = {"prey_distance": 2, **parts} if prey_distance else parts
    return {**parts, "distance_bins": distance_bins} if distance_bins else parts


class Board:
    """A ``size × size`` field: flat padded indices, occupancy, bearings, the CAT."""

    def __init__(self, size: int, bearing_rule: str, cat_position: str, device=None):
        self.size, self.width, self.device = size, size + 2, device
        self.bearing_rule, self.cat_position = bearing_rule, cat_position
        W = self.width
        self.moves = MOVES.to(device)
        self.flat_moves = self.moves[:, 0] * W + self.moves[:, 1]  # [9]
        wall = torch.ones(W, W, dtype=torch.bool, device=device)
        wall[1:-1, 1:-1] = False
        self.wall = wall.flatten()
        span = torch.arange(-(size - 1), size, device=device)
        offsets = torch.stack(torch.meshgrid(span, span, indexing="ij"), -1)
        self.bearing_table = compass_bearing(offsets, bearing_rule).flatten()
        self.eye = torch.eye(9, device=device)
        a, lo, hi = torch.arange(size - 1), torch.zeros(size - 1, dtype=torch.long), torch.full((size - 1,), size - 1)
        #: edge cells ``[4(size-1), 2]``, clockwise from the top-left corner.
        self.perimeter = torch.cat((torch.stack((lo, a), -1), torch.stack((a, hi), -1),
                                    torch.stack((hi, size - 1 - a), -1),
                                    torch.stack((size - 1 - a, lo), -1))).to(device)

    def flat(self, cells: torch.Tensor) -> torch.Tensor:
        """Cells ``[..., 2]`` -> indices ``[...]`` into the flattened padded grid."""
        return (cells[..., 0] + 1) * self.width + cells[..., 1] + 1

    def occupancy(self, pos: torch.Tensor) -> torch.Tensor:
        """Number of predators ``[n, K, 2]`` on each padded-grid cell, ``[n, (size+2)^2]``."""
        occ = torch.zeros(pos.shape[0], self.width ** 2, dtype=torch.int32, device=self.device)
        return occ.scatter_add_(1, self.flat(pos), torch.ones(pos.shape[:2], dtype=torch.int32, device=self.device))

    def around(self, cells: torch.Tensor) -> torch.Tensor:
        """Flat indices ``[..., 9]`` of the cells the 9 moves lead to (off-field ones are walls)."""
        return self.flat(cells)[..., None] + self.flat_moves

    def bearing(self, offset: torch.Tensor) -> torch.Tensor:
        """Compass bearing (``bearing_rule``) of in-field offsets ``[..., 2]``."""
        span = 2 * self.size - 1
        return self.bearing_table[(offset[..., 0] + self.size - 1) * span + offset[..., 1] + self.size - 1]

    def cat(self, pos: torch.Tensor, prey: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """CAT-to-prey bearing ``[n]`` (8 = on the prey) and distance ``d^c`` ``[n]`` (float)."""
        K, total = pos.shape[1], pos.sum(1)  # [n, 2]
        if self.cat_position == "rounded":  # the mean cell, rounded half up
            cat = torch.div(2 * total + K, 2 * K, rounding_mode="floor")
            offset, dist = prey - cat, chebyshev(prey, cat).float()
            bearing = self.bearing(offset)
        else:  # exact mean: K * (prey - mean) is an integer offset with the same bearing
            offset = K * prey - total
            dist = offset.abs().amax(-1).float() / K
            bearing = compass_bearing(offset, self.bearing_rule)
        return torch.where((offset == 0).all(-1), 8, bearing), dist

    def shaped_reward(self, pos: torch.Tensor, prey: torch.Tensor, cooperative: bool) -> torch.Tensor:
        """The running reward ``[n, K]`` of every predator: ``1/(1+d^i)``, divided by
        ``1 + d^c`` (the CAT's distance) for the cooperative states (the hybrid reward)."""
        shaped = 1.0 / (1.0 + chebyshev(pos, prey[:, None]).float())
        return shaped / (1.0 + self.cat(pos, prey)[1][:, None]) if cooperative else shaped

    def held(self, occ: torch.Tensor, prey: torch.Tensor) -> torch.Tensor:
        """``[n]``: how many of the prey's 8 neighbour cells hold a predator (``occ`` from
        :meth:`occupancy`)."""
        return (occ.gather(1, self.around(prey)[:, :STAY]) > 0).sum(-1)

    def captured(self, occ: torch.Tensor, prey: torch.Tensor, need: int) -> torch.Tensor:
        """``[n]``: at least ``need`` of the prey's 8 neighbour cells hold a predator."""
        return self.held(occ, prey) >= need

    def state(self, state: str, pos: torch.Tensor, prey: torch.Tensor, occ: torch.Tensor,
              others: torch.Tensor, nearest: bool, dims: dict[str, int]) -> tuple[torch.Tensor, dict]:
        """Table II state ``[n, K, D]`` and its parts (views of it) for the predators ``pos``.

        ``others`` ``[K, K-1]`` lists the other predators of each; with ``nearest`` only
        the ``dims["other_bearings"] / 8`` nearest of them enter ``B^o``.
        """
        n, K = pos.shape[:2]
        b_idx = self.bearing(prey[:, None] - pos)  # [n, K]
        obs = torch.empty(n, K, sum(dims.values()), device=self.device)
        parts, start = {}, 0
        for name, dim in dims.items():  # parts are slices of one buffer, not concatenated
            parts[name], start = obs[..., start:start + dim], start + dim
        near = occ.gather(1, self.around(pos)[..., :STAY].flatten(1)).view(n, K, STAY) > 0
        parts["sonar"][..., :STAY], parts["sonar"][..., STAY:] = near, ~near
        parts["prey_bearing"].copy_(self.eye[b_idx, :8])
        if "prey_distance" in parts:
            s0 = 1.0 / (1.0 + chebyshev(pos, prey[:, None]).float())
            parts["prey_distance"][..., 0], parts["prey_distance"][..., 1] = s0, 1.0 - s0
        if "distance_bins" in parts:  # one-hot of min(d, n): bins d = 1, ..., n-1 and d >= n
            n_bins = dims["distance_bins"]
            d = chebyshev(pos, prey[:, None]).clamp(1, n_bins) - 1
            parts["distance_bins"].copy_(torch.nn.functional.one_hot(d, n_bins))
        if state == "all_bearing":
            others = others.expand(n, K, K - 1)
            if nearest:
                dist = chebyshev(pos[:, :, None], pos[:, None]).gather(2, others)
                order = (dist * K + others).argsort(-1)[..., : dims["other_bearings"] // 8]
                others = others.gather(2, order)
            theirs = b_idx[:, None].expand(n, K, K).gather(2, others)
            parts["other_bearings"].copy_(self.eye[theirs, :8].flatten(-2))
        elif state == "cat":
            parts["cat_bearing"].copy_(self.eye[self.cat(pos, prey)[0]][:, None])
        return obs, parts
