"""State encoding for fusion ART: complement coding of the analog parts of an observation."""
from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

#: observation dims of :class:`~torchrl_falcon.envs.minefield.MinefieldEnv` that are analog
#: readings (5 mine sonars, 5 vehicle sonars); the 8 bearing dims are a one-hot.
MINEFIELD_ANALOG_DIMS = tuple(range(10))


def minefield_complement_dims(observation_dim: int = 18) -> tuple[int, ...]:
    """Dims to complement-code for a minefield observation of ``observation_dim`` (18 or 19).

    The sonars are complement-coded; so is the optional target range (dim 18). The
    bearing one-hot is left as it is.

    >>> minefield_complement_dims(19)[-1]
    18
    """
    if observation_dim not in (18, 19):
        raise ValueError(f"observation_dim={observation_dim} is not a minefield observation; expected 18 or 19")
    return MINEFIELD_ANALOG_DIMS + ((18,) if observation_dim == 19 else ())


class ComplementCoder(nn.Module):
    """Complement coding ``x -> (x_c, 1 - x_c, x_rest)`` of chosen observation dims.

    Complement coding gives every analog reading a constant norm and lets fuzzy-ART
    templates encode intervals (Section III; the paper's ``R = (r, 1 - r)``). It is
    applied to analog dims only: a complement-coded one-hot of ``n`` classes matches a
    *different* class at ``(n - 2) / n``, which would make its vigilance test nearly
    vacuous, whereas a plain one-hot matches a different class at 0.

    Output layout: the chosen dims, their complements, then the other dims in order.

    Args:
        observation_dim: ``D`` of the raw observation.
        complement_dims: indices of the dims to complement-code (may be empty).

    Examples:
        >>> enc = ComplementCoder(3, complement_dims=(0,))
        >>> enc(torch.tensor([[0.25, 1.0, 0.0]])).tolist()
        [[0.25, 0.75, 1.0, 0.0]]
        >>> enc.output_dim
        4
    """

    def __init__(self, observation_dim: int, complement_dims: Sequence[int] = ()):
        super().__init__()
        dims = [int(d) for d in complement_dims]
        if isinstance(observation_dim, bool) or not isinstance(observation_dim, int) or observation_dim < 1:
            raise ValueError(f"observation_dim={observation_dim!r} must be an int >= 1")
        if any(not 0 <= d < observation_dim for d in dims) or len(set(dims)) != len(dims):
            raise ValueError(f"complement_dims={tuple(complement_dims)!r} must be distinct dims in "
                             f"[0, {observation_dim})")
        rest = [d for d in range(observation_dim) if d not in dims]
        self.observation_dim = observation_dim
        self.output_dim = observation_dim + len(dims)
        self.register_buffer("complement_idx", torch.tensor(dims, dtype=torch.long), persistent=False)
        self.register_buffer("rest_idx", torch.tensor(rest, dtype=torch.long), persistent=False)
        # the code in one gather: the complemented dims, again (to be complemented), then the rest
        self.register_buffer("code_idx", torch.tensor(dims + dims + rest, dtype=torch.long), persistent=False)
        flip = torch.zeros(self.output_dim, dtype=torch.bool)
        flip[len(dims):2 * len(dims)] = True
        self.register_buffer("flip", flip, persistent=False)

    def encoded_dims(self, dims: Sequence[int]) -> tuple[int, ...]:
        """Where observation ``dims`` land in the code: each dim, and its complement if it has one.

        >>> ComplementCoder(3, complement_dims=(0,)).encoded_dims([0, 2])
        (0, 1, 3)
        """
        comp, rest = self.complement_idx.tolist(), self.rest_idx.tolist()
        out = []
        for d in dims:
            if not 0 <= d < self.observation_dim:
                raise ValueError(f"observation dim {d} is outside [0, {self.observation_dim})")
            out += [comp.index(d), len(comp) + comp.index(d)] if d in comp else [2 * len(comp) + rest.index(d)]
        return tuple(out)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if x.shape[-1] != self.observation_dim:
            raise ValueError(f"observation has {x.shape[-1]} dims; ComplementCoder expects {self.observation_dim}")
        v = x.index_select(-1, self.code_idx)
        return torch.where(self.flip, 1.0 - v, v)  # the same values as cat((c, 1 - c, rest))
