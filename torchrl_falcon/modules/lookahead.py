"""The one-step lookahead aid: act on the Q values an env injects in place of the learner's own.

The public reimplementation of the paper and the authors' lab code (``docs/FALCON_NOTES.md``)
inject, when acting, Q = 0 for a move onto a mine and Q = 1 for a move onto the target. That is
domain knowledge the paper does not describe. Here the env supplies the injected values
(``MinefieldEnv(lookahead=True)`` emits ``(group, "lookahead")`` ``[..., A]``, NaN where it says
nothing) and the acting policy applies them; learning never reads them. No env emits the key by
default, and without it nothing changes.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase


def apply_lookahead(q: torch.Tensor, lookahead: torch.Tensor | None) -> torch.Tensor:
    """``q`` with every non-NaN entry of ``lookahead`` (same shape) put in its place.

    >>> q = torch.tensor([[0.2, 0.7, 0.4]])
    >>> apply_lookahead(q, torch.tensor([[float("nan"), 0.0, 1.0]]))
    tensor([[0.2000, 0.0000, 1.0000]])
    """
    if lookahead is None:
        return q
    if lookahead.shape != q.shape:
        raise ValueError(f"lookahead has shape {tuple(lookahead.shape)}; expected the action values' "
                         f"shape {tuple(q.shape)}")
    return torch.where(lookahead.isnan(), q, lookahead.to(q.dtype))


class LookaheadOverride(TensorDictModuleBase):
    """Overwrites ``(group, "action_value")`` with ``(group, "lookahead")`` where that is not NaN.

    A no-op when the input has no lookahead key. It sits between a Q-network and
    ``QValueModule`` in an *acting* policy only: a loss that reads the value network never
    sees the injected values.

    Examples:
        >>> from tensordict import TensorDict
        >>> td = TensorDict({("agents", "action_value"): torch.tensor([[[0.2, 0.7]]]),
        ...                  ("agents", "lookahead"): torch.tensor([[[1.0, float("nan")]]])}, [1])
        >>> LookaheadOverride()(td)["agents", "action_value"]
        tensor([[[1.0000, 0.7000]]])
    """

    def __init__(self, group: str = "agents"):
        super().__init__()
        self.group = group
        self.in_keys = [(group, "action_value")]
        self.out_keys = [(group, "action_value")]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        key = (self.group, "action_value")
        look = tensordict.get((self.group, "lookahead"), None)
        if look is not None:
            tensordict.set(key, apply_lookahead(tensordict.get(key), look))
        return tensordict
