"""Grid geometry shared by the grid-world tasks (8-way compass, bearings, rays, GIFs).

Conventions used by every env of this package:

* A cell is ``(row, col)``; rows grow southwards, columns eastwards.
* Compass directions are integers ``0..7`` clockwise from north:
  ``N, NE, E, SE, S, SW, W, NW`` (:data:`COMPASS`). A unit move in direction
  ``d`` adds ``DIRECTIONS[d]`` to the cell.
* Distances are Chebyshev (``max(|dr|, |dc|)``): the number of 8-way moves between
  two cells on an empty field.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F

COMPASS = ("N", "NE", "E", "SE", "S", "SW", "W", "NW")

#: unit ``(drow, dcol)`` of each compass direction, clockwise from north.
DIRECTIONS = torch.tensor(
    [[-1, 0], [-1, 1], [0, 1], [1, 1], [1, 0], [1, -1], [0, -1], [-1, -1]], dtype=torch.long
)

# compass index of the sign pattern (sign(dr) + 1) * 3 + (sign(dc) + 1); (0, 0) maps to north.
_SIGN_TO_DIR = torch.tensor([7, 0, 1, 6, 0, 2, 5, 4, 3], dtype=torch.long)

BearingRule = Literal["round", "octant"]
BEARING_RULES = ("round", "octant")


def chebyshev(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Chebyshev distance between cells ``a`` and ``b`` (``[..., 2]`` each) -> ``[...]``."""
    return (a - b).abs().amax(-1)


def compass_bearing(offset: torch.Tensor, rule: BearingRule = "round") -> torch.Tensor:
    """Compass direction (``0..7``) of integer offsets ``[..., 2]`` (``(drow, dcol)``).

    * ``"round"``: the true angle, clockwise from north, rounded to the nearest
      multiple of 45°. Integer offsets never fall exactly between two octants.
    * ``"octant"``: the sign rule of the authors' lab code: N, E, S or W only when the
      offset is axis-aligned, otherwise the diagonal of its quadrant.

    A zero offset gives 0 (north). On an axis or an exact diagonal both rules agree.
    """
    if rule == "round":
        angle = torch.atan2(offset[..., 1].double(), (-offset[..., 0]).double())
        return torch.round(angle / (math.pi / 4)).long() % 8
    if rule == "octant":
        sign = offset.sign() + 1
        return _SIGN_TO_DIR.to(offset.device)[sign[..., 0] * 3 + sign[..., 1]]
    raise ValueError(f"bearing_rule={rule!r} is not valid; expected one of {BEARING_RULES}")


def aligned_direction(offset: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """For offsets ``[..., 2]``: whether each lies on one of the 8 rays, and that ray.

    Returns ``(aligned, direction)``; ``aligned`` is False for the zero offset.
    """
    dr, dc = offset[..., 0], offset[..., 1]
    nonzero = (dr != 0) | (dc != 0)
    aligned = nonzero & ((dr == 0) | (dc == 0) | (dr.abs() == dc.abs()))
    return aligned, compass_bearing(offset, "octant")


def shift(x: torch.Tensor, dr: int, dc: int) -> torch.Tensor:
    """``out[..., r, c] = x[..., r + dr, c + dc]``, zero where that cell is off the grid."""
    H, W = x.shape[-2:]
    p = max(abs(dr), abs(dc))
    if p >= max(H, W):
        return torch.zeros_like(x)
    padded = F.pad(x, (p, p, p, p))
    return padded[..., p + dr : p + dr + H, p + dc : p + dc + W]


def free_runs(blocked: torch.Tensor) -> torch.Tensor:
    """Free-run lengths of every cell in every compass direction.

    ``blocked`` is ``[n, S, S]`` (True for an obstacle). The result ``[n, 8, S, S]``
    (uint8, or int16 for fields wider than 255) holds, for each cell and direction,
    the number of consecutive free cells from the neighbour onwards before an
    obstacle or the edge. It is computed by pointer doubling: ``log2(S)`` shifted
    adds per direction, no loop over cells or fields.
    """
    S = blocked.shape[-1]
    dtype = torch.uint8 if S <= 255 else torch.int16
    free = (~blocked).to(dtype)
    out = []
    for dr, dc in DIRECTIONS.tolist():
        run = shift(free, dr, dc)
        step = 1
        while step < S - 1:
            far = shift(run, dr * step, dc * step)
            run = run + torch.where(run == step, far, torch.zeros_like(far))
            step *= 2
        out.append(run)
    return torch.stack(out, 1)


def edge_runs(cells: torch.Tensor, directions: torch.Tensor, size: int) -> torch.Tensor:
    """Free cells between ``cells`` ``[..., 2]`` and the edge along ``directions`` ``[...]``."""
    delta = DIRECTIONS.to(cells.device)[directions]
    big = torch.full_like(cells, size)
    per_axis = torch.where(delta > 0, size - 1 - cells, torch.where(delta < 0, cells, big))
    return per_axis.amin(-1)


def write_gif(frames: Sequence[np.ndarray], path: str, fps: float = 4.0) -> str:
    """Write RGB ``uint8`` frames ``[H, W, 3]`` to an animated GIF and return the path."""
    from PIL import Image

    if not frames:
        raise ValueError("frames is empty; a GIF needs at least one frame")
    if fps <= 0:
        raise ValueError(f"fps={fps!r} must be > 0")
    images = [Image.fromarray(np.asarray(f, dtype=np.uint8)) for f in frames]
    images[0].save(
        path, save_all=True, append_images=images[1:], duration=int(1000 / fps), loop=0
    )
    return str(path)
