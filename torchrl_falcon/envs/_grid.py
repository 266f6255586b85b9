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
from collections import deque
from collections.abc import Collection, Sequence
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

#: the largest field side the envs accept: their grids hold ``size²`` cells per field, and
#: ``size`` beyond this asks for more memory than a field of cells needs.
MAX_SIZE = 1024


def path_length(start: tuple[int, int], goals: Collection[tuple[int, int]], blocked: Collection[tuple[int, int]],
                size: int) -> int | None:
    """8-way moves from ``start`` to the nearest of ``goals`` on a ``size``×``size`` field,
    around the ``blocked`` cells (breadth first); None when no goal can be reached.

    Example:
        >>> path_length((0, 0), {(0, 2)}, {(0, 1), (1, 1)}, 3)  # around the wall: (1, 0), (2, 1), (1, 2), (0, 2)
        4
        >>> path_length((0, 0), {(2, 2)}, {(0, 1), (1, 0), (1, 1)}, 3) is None
        True
    """
    seen, queue = {start: 0}, deque([start])
    while queue:
        cell = queue.popleft()
        if cell in goals:
            return seen[cell]
        for dr, dc in DIRECTIONS.tolist():
            nxt = (cell[0] + dr, cell[1] + dc)
            if nxt not in seen and nxt not in blocked and 0 <= nxt[0] < size and 0 <= nxt[1] < size:
                seen[nxt] = seen[cell] + 1
                queue.append(nxt)
    return None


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


class OffsetTables:
    """Per-offset lookups for a ``size``×``size`` field, so that an observation reads a table
    where it would otherwise run a chain of small ops.

    A cell ``(r, c)`` is coded :meth:`code` ``= r·(2·size - 1) + c``; the difference of two
    codes, plus :attr:`zero`, indexes every offset ``(dr, dc)`` with ``|dr|, |dc| < size`` once.
    Each table holds exactly what the function it replaces gives for that offset.

    Attributes:
        bearing: ``{rule: [L]}`` long, :func:`compass_bearing` of each offset.
        ray: ``[L]`` long, the ray an offset lies on (:func:`aligned_direction`), 8 where none.
        reach: ``[L]`` float, the Chebyshev length of each offset.

    Examples:
        >>> t = OffsetTables(4)
        >>> a, b = torch.tensor([[0, 0]]), torch.tensor([[2, 2]])
        >>> off = t.zero + t.code(b) - t.code(a)
        >>> t.bearing["round"][off].item(), t.ray[off].item(), t.reach[off].item()
        (3, 3, 2.0)
    """

    def __init__(self, size: int, device=None):
        span = torch.arange(-(size - 1), size)
        offset = torch.stack(torch.meshgrid(span, span, indexing="ij"), -1).reshape(-1, 2)
        self.width = 2 * size - 1
        self.zero = (size - 1) * self.width + (size - 1)
        self.bearing = {rule: compass_bearing(offset, rule).to(device) for rule in BEARING_RULES}
        aligned, direction = aligned_direction(offset)
        self.ray = torch.where(aligned, direction, 8).to(device)
        self.reach = offset.abs().amax(-1).float().to(device)

    def code(self, cells: torch.Tensor) -> torch.Tensor:
        """The code of cells ``[..., 2]`` -> ``[...]``."""
        return cells[..., 0] * self.width + cells[..., 1]


def shift(x: torch.Tensor, dr: int, dc: int) -> torch.Tensor:
    """``out[..., r, c] = x[..., r + dr, c + dc]``, zero where that cell is off the grid."""
    H, W = x.shape[-2:]
    p = max(abs(dr), abs(dc))
    if p >= max(H, W):
        return torch.zeros_like(x)
    padded = F.pad(x, (p, p, p, p))
    return padded[..., p + dr : p + dr + H, p + dc : p + dc + W]


def _doubling_steps(size: int) -> list[int]:
    steps = [1]
    while steps[-1] * 2 < size - 1:
        steps.append(steps[-1] * 2)
    return steps


def neighbour_tables(size: int, device=None) -> list[torch.Tensor]:
    """Flat index of the cell ``s`` steps away in each direction, ``s = 1, 2, 4, ...``.

    Entry ``j`` is ``[8, size*size]`` for ``s = 2^j``; off-grid neighbours point at the
    sentinel index ``size*size``. They depend only on the size: an env builds them once.
    """
    r, c = torch.meshgrid(torch.arange(size), torch.arange(size), indexing="ij")
    tables = []
    for step in _doubling_steps(size):
        rr = r.flatten()[None] + step * DIRECTIONS[:, :1]
        cc = c.flatten()[None] + step * DIRECTIONS[:, 1:]
        inside = (rr >= 0) & (rr < size) & (cc >= 0) & (cc < size)
        tables.append(torch.where(inside, rr * size + cc, size * size).to(device))
    return tables


def free_runs(blocked: torch.Tensor, tables: list[torch.Tensor] | None = None) -> torch.Tensor:
    """Free-run lengths of every cell in every compass direction.

    ``blocked`` is ``[n, S, S]`` (True for an obstacle). The result ``[n, 8, S*S]``
    (uint8, or int16 for fields wider than 255) holds, for each cell and direction,
    the number of consecutive free cells from the neighbour onwards before an
    obstacle or the edge. It is computed by pointer doubling over
    :func:`neighbour_tables`: about ``log2(S)`` gathers for all 8 directions at once,
    with no loop over cells, directions or fields.
    """
    n, S = blocked.shape[0], blocked.shape[-1]
    tables = neighbour_tables(S, blocked.device) if tables is None else tables
    dtype = torch.uint8 if S <= 255 else torch.int16
    pad = torch.zeros(n, 8, 1, dtype=dtype, device=blocked.device)
    free = torch.cat(((~blocked).reshape(n, 1, S * S).to(dtype).expand(n, 8, -1), pad), -1)
    run = free.gather(2, tables[0].expand(n, 8, -1))  # min(run, 1)
    for step, table in zip(_doubling_steps(S), tables):
        if step >= S - 1:
            break
        far = torch.cat((run, pad), -1).gather(2, table.expand(n, 8, -1))
        run = run + torch.where(run == step, far, torch.zeros_like(far))  # min(run, 2 * step)
    return run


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
