"""Decayed ε-greedy exploration, one ε per network, decayed once per trial (Section V-C).

The paper gives TD-FALCON and its BP / RPROP baselines "the same action selection module
based on the decayed ε-greedy policy". These functions are that module: TD-FALCON
(:class:`~torchrl_falcon.modules.TDFalconPolicy`) calls them directly, and the gradient
baselines use them through :class:`TrialEpsilonGreedy`, a TensorDict module placed after
TorchRL's ``QValueModule``.

The random draws come from a caller-owned ``torch.Generator`` in a fixed order (ties, then
the random action, then the coin), so a run is reproducible and a checkpoint that holds
the generator resumes bit-exactly. On the CPU, :func:`epsilon_greedy` makes the choice in one
compiled loop from one draw of the same numbers.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, exploration_type


def allowed_actions(mask: torch.Tensor | None, like: torch.Tensor) -> torch.Tensor:
    """The action mask ``[G, A]`` to act under: all actions where ``mask`` is None or allows none.

    An env that allows no action lets every action through (the minefield turns the
    vehicle in place), so a policy may then pick any.

    >>> allowed_actions(torch.tensor([[True, False], [False, False]]), torch.zeros(2, 2)).tolist()
    [[True, False], [True, True]]
    """
    if mask is None:
        return torch.ones_like(like, dtype=torch.bool)
    mask = mask.bool()
    return mask | ~mask.any(-1, keepdim=True)


def greedy_random_ties(q: torch.Tensor, mask: torch.Tensor, generator: torch.Generator,
                       secondary: torch.Tensor | None = None) -> torch.Tensor:
    """An allowed action of highest ``q`` ``[G, A]``, ties broken uniformly at random: ``[G]``.

    With ``secondary`` ``[G, A]``, ties of ``q`` go first to the highest ``secondary``, and
    only ties of both are broken at random (the same random draws either way).

    >>> g = torch.Generator().manual_seed(0)
    >>> greedy_random_ties(torch.tensor([[0.1, 0.9, 0.5]]), torch.tensor([[True, False, True]]), g).tolist()
    [2]
    >>> q, ok = torch.zeros(1, 3), torch.ones(1, 3, dtype=torch.bool)
    >>> greedy_random_ties(q, ok, g, secondary=torch.tensor([[0.2, 0.7, 0.1]])).tolist()
    [1]
    """
    qm = q.masked_fill(~mask, float("-inf"))
    best = (qm == qm.amax(-1, keepdim=True)) & mask
    if secondary is not None:
        sm = secondary.masked_fill(~best, float("-inf"))
        best = best & (sm == sm.amax(-1, keepdim=True))
    return torch.where(best, torch.rand(q.shape, generator=generator, device=q.device), -1.0).argmax(-1)


def explore(action: torch.Tensor, mask: torch.Tensor, epsilon: torch.Tensor,
            generator: torch.Generator) -> torch.Tensor:
    """With probability ``epsilon`` ``[G]``, replace ``action`` ``[G]`` by a uniform allowed action.

    The greedy action is therefore kept with probability ``1 - ε + ε/|A|`` (the random
    draw may hit it), as in the lab code. ``mask`` is ``[G, A]``.

    >>> g = torch.Generator().manual_seed(0)
    >>> mask = torch.tensor([[True, True, False]]).expand(1000, 3)
    >>> a = explore(torch.zeros(1000, dtype=torch.long), mask, torch.ones(1000), g)
    >>> sorted(a.unique().tolist())  # never the masked action 2
    [0, 1]
    """
    if mask.device.type == "cpu" and generator.device.type == "cpu" and mask.ndim == 2 and action.ndim == 1:
        G, A = mask.shape  # one compiled loop over one draw of the same numbers
        draws = torch.rand(G * A + G, generator=generator)
        return torch.from_numpy(_epsilon_greedy(
            np.empty((G, A), np.float32), mask.bool().contiguous().numpy(), np.empty((0, 0), np.float32),
            draws.numpy(), epsilon.contiguous().numpy(), True, action.long().contiguous().numpy()))
    rand_a = torch.where(mask, torch.rand(mask.shape, generator=generator, device=mask.device), -1.0).argmax(-1)
    coin = torch.rand(mask.shape[0], generator=generator, device=mask.device) < epsilon
    return torch.where(coin, rand_a, action)


def epsilon_greedy(q: torch.Tensor, mask: torch.Tensor | None, epsilon: torch.Tensor, generator: torch.Generator,
                   explore_: bool = True, secondary: torch.Tensor | None = None) -> torch.Tensor:
    """:func:`greedy_random_ties` under :func:`allowed_actions`, then (with ``explore_``)
    :func:`explore`: the ε-greedy action ``[G]`` of ``q`` ``[G, A]``.

    For float32 values on the CPU it runs as one compiled loop over one draw of the numbers
    the two would draw in turn (``G·A``, then ``G·A + G``), so it gives the same actions and
    leaves ``generator`` in the same state; elsewhere it calls them.

    >>> g = torch.Generator().manual_seed(0)
    >>> epsilon_greedy(torch.tensor([[0.1, 0.9, 0.5]]), torch.tensor([[True, False, True]]), torch.zeros(1), g).tolist()
    [2]
    """
    if q.device.type != "cpu" or q.dtype != torch.float32 or q.ndim != 2 or generator.device.type != "cpu":
        allowed = allowed_actions(mask, q)
        action = greedy_random_ties(q, allowed, generator, secondary=secondary)
        return explore(action, allowed, epsilon.to(q.dtype), generator) if explore_ else action
    G, A = q.shape
    draws = torch.rand(G * A + (G * A + G if explore_ else 0), generator=generator)
    ok = np.ones((0, 0), np.bool_) if mask is None else mask.bool().contiguous().numpy()
    second = np.empty((0, 0), np.float32) if secondary is None else secondary.float().contiguous().numpy()
    return torch.from_numpy(_epsilon_greedy(q.contiguous().numpy(), ok, second, draws.numpy(),
                                            epsilon.to(q.dtype).contiguous().numpy(), explore_, _NO_ACTIONS))


_NO_ACTIONS = np.empty(0, np.int64)


@njit(cache=True, nogil=True)
def _epsilon_greedy(q, mask, secondary, draws, epsilon, explore_, given):
    """:func:`epsilon_greedy` (``given`` empty), or :func:`explore` of the actions ``given``
    (``mask`` then holds the allowed actions, and the draws are explore's alone)."""
    G, A = q.shape
    out = np.empty(G, np.int64)
    allowed, best = np.empty(A, np.bool_), np.empty(A, np.bool_)
    inf = np.float32(np.inf)
    explore_only = given.shape[0] > 0
    off = 0 if explore_only else G * A  # where explore's draws start
    for g in range(G):
        any_allowed = False
        for a in range(A):
            allowed[a] = mask.shape[0] == 0 or mask[g, a]
            any_allowed = any_allowed or allowed[a]
        if explore_only:  # explore takes its mask as given
            j = given[g]
        else:
            if not any_allowed:  # allowed_actions: a row that allows nothing allows all
                allowed[:] = True
            j = _greedy(q, secondary, draws, g, allowed, best, inf)
        if explore_:
            r, v = 0, np.float32(-1.0)
            for a in range(A):
                key = draws[off + g * A + a] if allowed[a] else np.float32(-1.0)
                if key > v:
                    r, v = a, key
            if draws[off + G * A + g] < epsilon[g]:
                j = r
        out[g] = j
    return out


@njit(cache=True, nogil=True)
def _greedy(q, secondary, draws, g, allowed, best, inf):
    """Row ``g`` of :func:`greedy_random_ties` over the ``allowed`` actions."""
    A = q.shape[1]
    top = -inf  # amax over the allowed values (NaN if one is NaN)
    for a in range(A):
        if allowed[a] and (q[g, a] > top or np.isnan(q[g, a])) and not np.isnan(top):
            top = q[g, a]
    for a in range(A):
        best[a] = allowed[a] and q[g, a] == top
    if secondary.shape[0]:
        top2 = -inf
        for a in range(A):
            if best[a] and (secondary[g, a] > top2 or np.isnan(secondary[g, a])) and not np.isnan(top2):
                top2 = secondary[g, a]
        for a in range(A):
            best[a] = best[a] and secondary[g, a] == top2
    j, v = 0, np.float32(-1.0)  # argmax: the first of the largest keys
    for a in range(A):
        key = draws[g * A + a] if best[a] else np.float32(-1.0)
        if key > v:
            j, v = a, key
    return j


def decay_epsilon_(epsilon: torch.Tensor, trials: torch.Tensor, ended: torch.Tensor, decay: float,
                   minimum: float) -> None:
    """In place: ``ε -= decay`` (floored at ``minimum``) and ``trials += 1`` where ``ended`` ``[G]``.

    >>> eps, n = torch.tensor([0.6, 0.6]), torch.zeros(2, dtype=torch.long)
    >>> decay_epsilon_(eps, n, torch.tensor([True, False]), 0.002, 0.0)
    >>> [round(e, 4) for e in eps.tolist()], n.tolist()
    ([0.598, 0.6], [1, 0])
    """
    epsilon.copy_(torch.where(ended, (epsilon - decay).clamp(min=minimum), epsilon))
    trials += ended.long()


def is_exploring() -> bool:
    """False under ``set_exploration_type(DETERMINISTIC | MODE | MEAN)``: act greedily then."""
    return exploration_type() not in (ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN)


class TrialEpsilonGreedy(TensorDictModuleBase):
    """Per-network decayed ε-greedy exploration over a greedy action (TD-FALCON's schedule).

    Reads the greedy ``(group, "action")`` ``[B, K]`` (written by TorchRL's
    ``QValueModule``) and ``(group, "action_mask")`` ``[B, K, A]``, and with probability
    ε replaces each agent's action by a uniformly random allowed one. There is one ε per
    agent and per field (``G = B·K`` networks); :meth:`decay` lowers the ε of the networks
    whose trial ended by ``epsilon_decay``, down to ``epsilon_min``. Masked actions are never
    chosen. Under ``set_exploration_type(DETERMINISTIC | MODE | MEAN)`` it passes the
    greedy action through.

    TorchRL's ``EGreedyModule`` is not used because it holds one ε annealed per frame by
    ``step()``, while fields end their trials at different steps and each decays its own ε.

    Args:
        num_actions: ``A``.
        num_networks: ``G``, the number of ε values (agents × fields).
        epsilon, epsilon_decay, epsilon_min: the schedule (defaults: the paper's V-C set).
        group: TensorDict group key.
        seed: seed of its own ``torch.Generator`` (kept in ``state_dict``).

    Examples:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> explorer = TrialEpsilonGreedy(3, num_networks=4, epsilon=1.0, seed=0)
        >>> td = TensorDict({("agents", "action"): torch.zeros(2, 2, dtype=torch.long),
        ...                  ("agents", "action_mask"): torch.tensor([True, True, False]).expand(2, 2, 3)}, [2])
        >>> explorer(td)["agents", "action"].max().item() < 2
        True
        >>> explorer.decay(torch.tensor([True, False, False, False]))
        >>> [round(e, 4) for e in explorer.epsilon.tolist()[:2]]
        [0.998, 1.0]
    """

    def __init__(self, num_actions: int, num_networks: int, *, epsilon: float = 0.6, epsilon_decay: float = 0.002,
                 epsilon_min: float = 0.0, group: str = "agents", seed: int = 0,
                 device: str | torch.device | None = None):
        super().__init__()
        for name, v in (("epsilon", epsilon), ("epsilon_decay", epsilon_decay), ("epsilon_min", epsilon_min)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not 0.0 <= v <= 1.0:
                raise ValueError(f"{name}={v!r} must be a number in [0, 1]")
        if epsilon_min > epsilon:
            raise ValueError(f"epsilon_min={epsilon_min} must not exceed epsilon={epsilon}")
        self.num_actions, self.num_networks, self.group = num_actions, num_networks, group
        self.epsilon_decay, self.epsilon_min = float(epsilon_decay), float(epsilon_min)
        self.register_buffer("epsilon", torch.full((num_networks,), float(epsilon), device=device))
        self.register_buffer("trials", torch.zeros(num_networks, dtype=torch.long, device=device))
        self.seed = int(seed)
        self.generator = torch.Generator(device=device or "cpu").manual_seed(self.seed)
        self.in_keys = [(group, "action"), (group, "action_mask")]
        self.out_keys = [(group, "action")]

    def get_extra_state(self) -> dict:
        return {"seed": self.seed, "generator": self.generator.get_state()}

    def set_extra_state(self, state: dict) -> None:
        self.seed = int(state["seed"])
        self.generator.set_state(state["generator"])

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if not is_exploring():
            return tensordict
        key = (self.group, "action")
        action = tensordict.get(key)
        lead = action.shape
        if lead.numel() != self.num_networks:
            raise ValueError(f"{key!r} has shape {tuple(lead)} ({lead.numel()} agents) but the explorer has "
                             f"num_networks={self.num_networks}")
        mask = tensordict.get((self.group, "action_mask"), None)
        flat = action.reshape(-1)
        mask = allowed_actions(None if mask is None else mask.reshape(-1, self.num_actions),
                               torch.empty(flat.numel(), self.num_actions, device=flat.device))
        tensordict.set(key, explore(flat, mask, self.epsilon, self.generator).reshape(lead))
        return tensordict

    @torch.no_grad()
    def decay(self, ended: torch.Tensor) -> None:
        """End a trial for the networks in ``ended`` ``[G]`` bool."""
        decay_epsilon_(self.epsilon, self.trials, ended.reshape(-1).to(self.epsilon.device), self.epsilon_decay,
                       self.epsilon_min)
