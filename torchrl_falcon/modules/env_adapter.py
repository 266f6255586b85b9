"""Any TorchRL env's keys and specs read as the inputs a TD-FALCON network learns from.

A fusion-ART network takes one state vector in [0, 1], picks one of ``A`` actions and learns
a value in [0, 1]. :class:`EnvAdapter` reads those from an env's specs, at the root (one
agent) or under the one group that holds the action (``PettingZooEnv``, ``VmasEnv``: an agent
dim), and writes the chosen action back in the env's own form (``Categorical`` index or
``OneHot``). The learners then work on the adapter's view, ``[F, K, ...]`` for ``F`` fields
(the env's batch, flattened; 1 for an unbatched env) and ``K`` agents, with the keys of the
project's own envs:

- ``("agents", "observation")`` ``[F, K, D]``, the leaves of the observation level
  concatenated in the spec's order (only ``"observation"`` where the level has one):

  - ``Bounded`` with finite bounds: scaled to [0, 1] from the spec; complement-coded;
  - ``Unbounded``, or a dim whose bound is infinite or beyond ``1e30`` (Gym writes an open
    interval with float32's largest value): scaled by the running minimum and maximum each
    network has seen so far (a dim seen at one value only reads 0.5); complement-coded. For
    a fixed scale instead, give the spec bounds, e.g. with TorchRL's ``ClipTransform``;
  - ``Categorical``: a one-hot of ``n`` per element; ``MultiCategorical`` one per element;
  - ``OneHot``, ``MultiOneHot``, ``Binary`` and bool leaves: their 0/1 values as they are.

  An observation must be a vector per agent (a discrete board of any shape is flattened); a
  continuous leaf with more feature dims (pixels) raises, naming TorchRL's
  ``FlattenObservation``.
- ``("agents", "action_mask")``: the level's ``"action_mask"``, or a ``"mask"`` shaped like
  one (``TicTacToeEnv``'s legal moves); ``("agents", "mask")``: a ``"mask"`` with one entry
  per agent (the agents active this step, as ``PettingZooEnv`` writes it).
- ``("next", "agents", "reward")`` in [0, 1]: the level's ``"reward"`` (or the root's, shared
  by the agents; or ``reward_key``). A reward ``r`` in the range ``[lo, hi]`` becomes
  ``(r - lo) / (hi - lo) · (1 - γ)``, so that a discounted return of such rewards lies in
  [0, 1], where ``γ`` is the learner's discount. The range is ``reward_range`` where given,
  else the reward spec's finite bounds, else the running range each network has seen, which
  always holds 0 (a step without reward is the reference). A reward outside a fixed range
  raises.
- ``("next", "agents", "done" | "terminated")`` and the root ``("next", "done")`` per
  field: the level's flags, else the root's.

Examples:
    >>> from torchrl.envs import TicTacToeEnv
    >>> adapter = EnvAdapter(TicTacToeEnv(), reward_key=("player0", "reward"))
    >>> adapter.num_fields, adapter.num_agents, adapter.num_actions, adapter.observation_dim
    (1, 1, 9, 11)
    >>> adapter.part_dims
    {'board': 9, 'turn': 2}
    >>> view = adapter.acting_view(TicTacToeEnv().reset())
    >>> view["agents", "observation"].shape, view["agents", "action_mask"].shape
    (torch.Size([1, 1, 11]), torch.Size([1, 1, 9]))
"""
from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torch import nn
from torchrl.data import Binary, Bounded, Categorical, Composite, MultiCategorical, OneHot, Unbounded

#: a spec bound at or beyond this magnitude is an open interval (Gym's float32 maximum)
OPEN_BOUND = 1e30


def _key(key) -> tuple[str, ...]:
    return (key,) if isinstance(key, str) else tuple(key)


def _bounds(spec, feature_shape) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-dim ``(low, high)`` of a ``Bounded`` spec over its flattened feature dims."""
    n = int(torch.Size(feature_shape).numel())
    low = spec.space.low.reshape(-1, n)[0] if spec.space.low.numel() >= n else spec.space.low.expand(n)
    high = spec.space.high.reshape(-1, n)[0] if spec.space.high.numel() >= n else spec.space.high.expand(n)
    return low.double().cpu(), high.double().cpu()


class _Leaf:
    """How one observation leaf becomes dims of the state vector."""

    def __init__(self, key, spec, lead: int):
        self.key, self.lead = key, lead
        self.feature_shape = spec.shape[lead:]
        n = int(self.feature_shape.numel())
        self.values = n
        name = "/".join(key[1:] if len(key) > 1 else key)
        if isinstance(spec, Binary) or isinstance(spec, OneHot) or spec.dtype == torch.bool:
            self.kind, self.dim = "binary", n
        elif isinstance(spec, MultiCategorical):
            self.kind = "classes"
            self.classes = [int(v) for v in spec.nvec.reshape(-1, n)[0]] if spec.nvec.numel() >= n else \
                [int(spec.nvec.reshape(-1)[0])] * n
            self.dim = sum(self.classes)
        elif isinstance(spec, Categorical):
            self.kind, self.classes = "classes", [int(spec.n)] * n
            self.dim = sum(self.classes)
        elif isinstance(spec, (Bounded, Unbounded)):
            if len(self.feature_shape) > 1 and spec.dtype.is_floating_point:
                raise ValueError(f"observation {key!r} has feature shape {tuple(self.feature_shape)} per agent "
                                 f"({type(spec).__name__}); TD-FALCON reads vectors: flatten it with "
                                 f"torchrl.envs.transforms.FlattenObservation (or select vector keys)")
            self.kind, self.dim = "scaled", n
            if isinstance(spec, Bounded):
                self.low, self.high = _bounds(spec, self.feature_shape)
            else:
                self.low, self.high = torch.full((n,), -torch.inf, dtype=torch.double), \
                    torch.full((n,), torch.inf, dtype=torch.double)
            self.running = ~(torch.isfinite(self.low) & torch.isfinite(self.high)
                             & (self.low.abs() < OPEN_BOUND) & (self.high.abs() < OPEN_BOUND))
        else:
            raise ValueError(f"observation {key!r} has a {type(spec).__name__} spec; supported: Bounded, "
                             f"Unbounded, Categorical, MultiCategorical, OneHot, MultiOneHot, Binary")
        self.name = name


class EnvAdapter(nn.Module):
    """The TD-FALCON view of a TorchRL env (see the module docstring).

    Args:
        env: any TorchRL env with one discrete action key (batched or not, ``SerialEnv`` /
            ``ParallelEnv`` included).
        reward_key: the reward to learn, where the env has several and none at the action's
            level or the root (e.g. ``("player0", "reward")``).
        reward_range: ``(lo, hi)``: the fixed range of the rewards; None: the spec's finite
            bounds, else running bounds.
        discount: ``γ`` of the learner's TD target, for the reward's scale (0 for a learner
            without bootstrap).
    """

    def __init__(self, env, reward_key=None, reward_range: Sequence[float] | None = None,
                 discount: float = 0.0):
        super().__init__()
        self.env_batch = torch.Size(env.batch_size)
        E = len(self.env_batch)
        keys = [_key(k) for k in env.action_keys]
        if len(keys) != 1:
            raise ValueError(f"the env has action keys {keys}; TD-FALCON drives envs with one action key")
        self.action_key = keys[0]
        self.level = self.action_key[:-1]
        spec = env.full_action_spec[self.action_key]
        if type(spec) is OneHot:
            self.one_hot, self.num_actions = True, int(spec.space.n)
            self.agent_shape = spec.shape[E:-1]
        elif type(spec) is Categorical:
            self.one_hot, self.num_actions = False, int(spec.n)
            self.agent_shape = spec.shape[E:]
        else:
            raise ValueError(f"the action spec at {self.action_key!r} is {type(spec).__name__}; TD-FALCON picks one "
                             f"of n discrete actions: supported are Categorical and OneHot")
        self.action_dtype = spec.dtype
        self.num_fields = int(self.env_batch.numel())
        self.num_agents = int(self.agent_shape.numel())
        lead = E + len(self.agent_shape)
        level = env.full_observation_spec[self.level] if self.level else env.full_observation_spec
        self.action_mask_key = self.mask_key = None
        leaves = []
        for name, leaf in level.items():
            if isinstance(leaf, Composite):
                continue
            key = (*self.level, name)
            if leaf.shape[:lead] != self.env_batch + self.agent_shape:
                continue  # not one per agent (a root entry of a group env)
            if name in ("action_mask", "mask") and leaf.shape[lead:] == torch.Size([self.num_actions]):
                self.action_mask_key = self.action_mask_key or key
            elif name == "mask" and leaf.shape == self.env_batch + self.agent_shape:
                self.mask_key = key
            else:
                leaves.append((name, key, leaf))
        named = [item for item in leaves if item[0] == "observation"]
        leaves = named or leaves
        if not leaves:
            raise ValueError(f"the env has no observation per agent at {self.level or 'the root'!r}; its observation "
                             f"keys are {list(env.full_observation_spec.keys(True, True))}")
        self.leaves = [_Leaf(key, leaf, lead) for _, key, leaf in leaves]
        self.observation_keys = [leaf.key for leaf in self.leaves]
        self.observation_dim = sum(leaf.dim for leaf in self.leaves)
        self.part_dims = {leaf.name: leaf.dim for leaf in self.leaves}
        complement, at = [], 0
        for leaf in self.leaves:
            if leaf.kind == "scaled":
                complement += range(at, at + leaf.dim)
            at += leaf.dim
        self.complement_dims = tuple(complement)
        G = self.num_fields * self.num_agents
        for i, leaf in enumerate(self.leaves):
            if leaf.kind == "scaled":  # [G, n] per network: fixed dims keep the spec's bounds, running ones
                low = torch.where(leaf.running, torch.inf, leaf.low)  # start empty
                high = torch.where(leaf.running, -torch.inf, leaf.high)
                self.register_buffer(f"low_{i}", low.to(torch.float32).expand(G, -1).clone())
                self.register_buffer(f"high_{i}", high.to(torch.float32).expand(G, -1).clone())
        self._setup_reward(env, reward_key, reward_range, lead)
        self.discount = float(discount)
        done_keys = {_key(k) for k in env.done_keys}
        self.done_key = (*self.level, "done") if (*self.level, "done") in done_keys else ("done",)
        self.terminated_key = (*self.level, "terminated") if (*self.level, "terminated") in done_keys else \
            ("terminated",) if ("terminated",) in done_keys else self.done_key
        if self.done_key not in done_keys:
            raise ValueError(f"the env has done keys {sorted(done_keys)}; expected 'done' at the root or at "
                             f"{self.level!r}")
        self.root_done = ("done",) in done_keys

    def _setup_reward(self, env, reward_key, reward_range, lead):
        keys = [_key(k) for k in env.reward_keys]
        if reward_key is not None:
            key = _key(reward_key)
            if key not in keys:
                raise ValueError(f"reward_key={reward_key!r} is not a reward of the env; its rewards are {keys}")
        elif (*self.level, "reward") in keys:
            key = (*self.level, "reward")
        elif ("reward",) in keys:
            key = ("reward",)
        elif len(keys) == 1:
            key = keys[0]
        else:
            raise ValueError(f"the env has rewards {keys} and none at {self.level or 'the root'!r}; pass "
                             f"reward_key= to choose the one to learn")
        self.reward_key = key
        spec = env.full_reward_spec[key]
        self.reward_shared = spec.shape[:lead] != self.env_batch + self.agent_shape
        G = self.num_fields * self.num_agents
        if reward_range is not None:
            lo, hi = (float(v) for v in reward_range)
            if not lo < hi:
                raise ValueError(f"reward_range={tuple(reward_range)!r} must be (lo, hi) with lo < hi")
            self.reward_fixed = True
        elif isinstance(spec, Bounded) and spec.space.low.abs().max() < OPEN_BOUND \
                and spec.space.high.abs().max() < OPEN_BOUND and float(spec.space.high.max()) > float(spec.space.low.min()):
            lo, hi, self.reward_fixed = float(spec.space.low.min()), float(spec.space.high.max()), True
        else:
            lo = hi = 0.0
            self.reward_fixed = False
        self.register_buffer("reward_low", torch.full((G,), lo))
        self.register_buffer("reward_high", torch.full((G,), hi))

    # ------------------------------------------------------------------ reading
    def _split(self, td: TensorDictBase) -> torch.Size:
        """The dims of ``td`` after the env's batch: ``[]`` (one step) or ``[T]``."""
        shape = td.batch_size
        E = len(self.env_batch)
        if shape[:E] != self.env_batch or len(shape) > E + 1:
            raise ValueError(f"a tensordict of batch_size {list(shape)} does not come from this env (batch_size "
                             f"{list(self.env_batch)}): expected {list(self.env_batch)} or {list(self.env_batch)} "
                             f"+ [T]")
        return shape[E:]

    def _flat(self, value: torch.Tensor, time: torch.Size, trailing: int, key) -> torch.Tensor:
        """``value`` ``[*E, *T, *agents, *trailing]`` -> ``[T?, G, *trailing]`` (time first)."""
        E, n_agent = len(self.env_batch), len(self.agent_shape)
        lead = E + len(time) + n_agent
        if value.shape[:lead] != self.env_batch + time + self.agent_shape:
            raise ValueError(f"{key!r} has shape {tuple(value.shape)}; expected {list(self.env_batch + time)} + "
                             f"agents {list(self.agent_shape)} + features")
        v = value.reshape(self.num_fields, time.numel(), self.num_agents, *value.shape[lead:])
        v = v.transpose(0, 1).reshape(time.numel(), self.num_fields * self.num_agents, *value.shape[lead:])
        return v if time else v[0]

    def _flat_shared(self, value, time, key) -> torch.Tensor:
        """A per-field entry ``[*E, *T, 1]`` repeated for each agent -> ``[T?, G, 1]``."""
        v = value.reshape(self.num_fields, time.numel(), -1)[..., :1].transpose(0, 1)
        v = v.repeat_interleave(self.num_agents, 1)
        return v if time else v[0]

    def observation(self, td: TensorDictBase, time: torch.Size, grow: bool = True) -> torch.Tensor:
        """The state vectors ``[T?, G, D]`` in [0, 1] of ``td``'s observation leaves; ``grow`` widens
        the running bounds by these values first."""
        parts = []
        for i, leaf in enumerate(self.leaves):
            raw = td.get(leaf.key, None)
            if raw is None:
                raise KeyError(f"the observation {leaf.key!r} is absent from the tensordict")
            x = self._flat(raw, time, len(leaf.feature_shape), leaf.key).reshape(*time, -1, leaf.values)
            if leaf.kind == "binary":
                parts.append(x.float())
            elif leaf.kind == "classes":
                x = x.long()
                if bool(((x < 0) | (x >= torch.tensor(leaf.classes, device=x.device))).any()):
                    raise ValueError(f"{leaf.key!r} holds classes outside its spec's [0, n)")
                parts.append(torch.cat([F.one_hot(x[..., j], c) for j, c in enumerate(leaf.classes)], -1).float())
            else:
                x = x.float()
                if not bool(torch.isfinite(x).all()):
                    raise ValueError(f"{leaf.key!r} holds NaN or infinite values")
                low, high = getattr(self, f"low_{i}"), getattr(self, f"high_{i}")
                if grow and bool(leaf.running.any()):
                    run = leaf.running.to(x.device)
                    flat = x.reshape(-1, *x.shape[-2:])
                    low.copy_(torch.where(run, torch.minimum(low, flat.amin(0)), low))
                    high.copy_(torch.where(run, torch.maximum(high, flat.amax(0)), high))
                elif bool(((x < low) | (x > high)).any()):
                    raise ValueError(f"{leaf.key!r} holds values outside its spec's bounds "
                                     f"[{leaf.low.min().item()}, {leaf.high.max().item()}]")
                span = high - low
                parts.append(torch.where(span > 0, (x - low) / span.clamp(min=1e-30), 0.5).clamp(0.0, 1.0))
        return torch.cat(parts, -1)

    def acting_view(self, td: TensorDictBase, masks: bool = False) -> TensorDict:
        """``td`` (one step of the env, ``[*E]``) as ``[F]`` with ``("agents", ...)`` entries;
        ``masks``: with every agent active and every action allowed where the env says nothing."""
        time = self._split(td)
        if time:
            raise ValueError(f"acting reads one step of the env (batch_size {list(self.env_batch)}); got "
                             f"{list(td.batch_size)}")
        agents = {"observation": self.observation(td, time).reshape(self.num_fields, self.num_agents, -1)}
        if self.action_mask_key is not None:
            agents["action_mask"] = self._flat(td.get(self.action_mask_key), time, 1, self.action_mask_key) \
                .bool().reshape(self.num_fields, self.num_agents, -1)
        if self.mask_key is not None:
            agents["mask"] = self._flat(td.get(self.mask_key), time, 0, self.mask_key).bool() \
                .reshape(self.num_fields, self.num_agents)
        if masks:
            self._fill_masks(agents, (self.num_fields, self.num_agents))
        return TensorDict(agents=TensorDict(agents, batch_size=[self.num_fields, self.num_agents]),
                          batch_size=[self.num_fields])

    def write_action(self, td: TensorDictBase, action: torch.Tensor, values: torch.Tensor | None = None) -> None:
        """Write ``action`` ``[F, K]`` into ``td`` in the env's form (and ``values`` ``[F, K, A]``
        beside it as ``"action_value"``)."""
        shape = self.env_batch + self.agent_shape
        a = action.reshape(shape)
        if self.one_hot:
            a = F.one_hot(a, self.num_actions)
        td.set(self.action_key, a.to(self.action_dtype))
        if values is not None:
            td.set((*self.level, "action_value"), values.reshape(*shape, self.num_actions))

    def action_index(self, td: TensorDictBase, time: torch.Size) -> torch.Tensor:
        """The env-form actions of ``td`` as indices ``[T?, G]``."""
        a = td.get(self.action_key)
        if self.one_hot:
            return self._flat(a, time, 1, self.action_key).long().argmax(-1)
        return self._flat(a, time, 0, self.action_key).long()

    def reward(self, td: TensorDictBase, time: torch.Size) -> torch.Tensor:
        """The rewards ``[T?, G]`` of ``td``'s ``"next"`` entries in [0, 1] (see the module docstring)."""
        key = ("next", *self.reward_key)
        raw = td.get(key)
        r = (self._flat_shared(raw, time, key) if self.reward_shared else self._flat(raw, time, 1, key))[..., 0]
        r = r.to(self.reward_low.dtype)
        if not bool(torch.isfinite(r).all()):
            raise ValueError(f"{key!r} holds NaN or infinite rewards")
        if not self.reward_fixed:
            flat = r.reshape(-1, r.shape[-1])
            self.reward_low.copy_(torch.minimum(self.reward_low, flat.amin(0)))
            self.reward_high.copy_(torch.maximum(self.reward_high, flat.amax(0)))
        elif bool(((r < self.reward_low) | (r > self.reward_high)).any()):
            raise ValueError(f"{key!r} holds rewards outside the range [{self.reward_low.min().item()}, "
                             f"{self.reward_high.max().item()}] (reward_range or the reward spec)")
        span = self.reward_high - self.reward_low
        scaled = torch.where(span > 0, (r - self.reward_low) / span.clamp(min=1e-30), 0.0)
        return scaled.clamp(0.0, 1.0) * (1.0 - self.discount)

    def _flag(self, td, key, time) -> torch.Tensor:
        value = td.get(("next", *key))
        flat = self._flat(value, time, 1, key) if len(key) > 1 else self._flat_shared(value, time, key)
        return flat.bool()

    def _fill_masks(self, entries: dict, shape, mask: bool = True) -> None:
        device = entries["observation"].device
        if "action_mask" not in entries:
            entries["action_mask"] = torch.ones(*shape, self.num_actions, dtype=torch.bool, device=device)
        if mask and "mask" not in entries:
            entries["mask"] = torch.ones(*shape, dtype=torch.bool, device=device)

    def transitions(self, batch: TensorDictBase, masks: bool = False) -> TensorDict:
        """A collector batch ``[*E]`` or ``[*E, T]`` as ``[F]`` / ``[F, T]`` transitions with the
        ``("agents", ...)`` entries TD-FALCON learns from (time in order, episodes ending
        anywhere in it); ``masks`` as in :meth:`acting_view`."""
        time = self._split(batch)
        T = time.numel()
        FK = (self.num_fields, self.num_agents)

        def back(v: torch.Tensor) -> torch.Tensor:  # [T?, G, *f] -> [F, T?, K, *f]
            v = v.reshape(T, *FK, *v.shape[(2 if time else 1):]).transpose(0, 1)
            return v if time else v[:, 0]

        now = {"observation": back(self.observation(batch, time)), "action": back(self.action_index(batch, time))}
        nxt = batch.get("next")
        later = {"observation": back(self.observation(nxt, time)), "reward": back(self.reward(batch, time))[..., None],
                 "done": back(self._flag(batch, self.done_key, time)),
                 "terminated": back(self._flag(batch, self.terminated_key, time))}
        if self.action_mask_key is not None:
            now["action_mask"] = back(self._flat(batch.get(self.action_mask_key), time, 1, self.action_mask_key)).bool()
            later["action_mask"] = back(self._flat(nxt.get(self.action_mask_key), time, 1,
                                                   self.action_mask_key)).bool()
        if self.mask_key is not None:
            now["mask"] = back(self._flat(batch.get(self.mask_key), time, 0, self.mask_key)).bool()
        lead = [self.num_fields, *time]
        if masks:
            self._fill_masks(now, (*lead, self.num_agents))
            self._fill_masks(later, (*lead, self.num_agents), mask=False)
        if self.root_done:
            root_done = nxt.get("done").reshape(self.num_fields, T, -1)[..., :1].bool()
        else:
            root_done = later["done"].reshape(self.num_fields, T, self.num_agents).any(-1, keepdim=True)
        root_done = root_done if time else root_done[:, 0]
        agents_lead = [*lead, self.num_agents]
        return TensorDict(
            agents=TensorDict(now, batch_size=agents_lead),
            next=TensorDict(agents=TensorDict(later, batch_size=agents_lead), done=root_done, batch_size=lead),
            batch_size=lead)

    @staticmethod
    def check_group(env, group: str, name: str = "learner.group") -> None:
        """Raise, naming ``name``, when ``env`` speaks the learners' layout (:meth:`native`) under
        some group but not under ``group`` (any other env is read through the adapter, which
        finds the group from the action key, and ``group`` is left unused)."""
        groups = [k for k, v in env.full_observation_spec.items() if isinstance(v, Composite)
                  and EnvAdapter.native(env, k)]
        if groups and group not in groups:
            raise ValueError(f"{name}={group!r} is not a group of the env; its groups are {groups}")

    @staticmethod
    def native(env, group: str = "agents") -> bool:
        """Whether ``env`` already speaks the learners' layout (the project's own envs): ``(group,
        "observation")`` bounded in [0, 1], a ``Categorical`` ``(group, "action")``, ``(group,
        "reward")`` bounded in [0, 1] and ``(group, "done")``."""
        try:
            obs = env.full_observation_spec[group, "observation"]
            act = env.full_action_spec[group, "action"]
            rew = env.full_reward_spec[group, "reward"]
            env.full_done_spec[group, "done"]
        except KeyError:
            return False
        return (type(act) is Categorical and all(
            isinstance(s, Bounded) and float(s.space.low.min()) >= 0 and float(s.space.high.max()) <= 1
            for s in (obs, rew)))



class ViewPolicy(TensorDictModuleBase):
    """A policy of the project's layout (``("agents", ...)`` ``[F, K]``) acting on any env through
    an :class:`EnvAdapter`: it reads the env's step, lets ``module`` act on the view (every
    agent active and every action allowed where the env has no masks) and writes the action back in the env's keys and form.

    Examples:
        >>> from torchrl.envs import TicTacToeEnv
        >>> from torchrl_falcon.trainers.learner import _MaskedRandomPolicy
        >>> adapter = EnvAdapter(TicTacToeEnv(), reward_key=("player0", "reward"))
        >>> policy = ViewPolicy(adapter, _MaskedRandomPolicy(9, "agents", seed=0))
        >>> policy(TicTacToeEnv().reset())["action"].shape
        torch.Size([])
    """

    def __init__(self, adapter: EnvAdapter, module: nn.Module):
        super().__init__()
        self.adapter, self.module = adapter, module
        self.in_keys = [*adapter.observation_keys, *[k for k in (adapter.action_mask_key, adapter.mask_key) if k]]
        self.out_keys = [adapter.action_key]

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        view = self.module(self.adapter.acting_view(tensordict, masks=True))
        self.adapter.write_action(tensordict, view["agents", "action"])
        return tensordict
