"""TD-FALCON (Section IV of Xiao & Tan): a non-gradient TensorDict policy and its update hook."""
from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Literal

import numpy as np
import torch
import torch.nn.functional as F
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase

from .encoding import ComplementCoder, minefield_complement_dims
from .env_adapter import EnvAdapter
from .exploration import decay_epsilon_, epsilon_greedy, is_exploring
from .fusion_art import FusionART
from .lookahead import apply_lookahead
from . import td_falcon_kernels as step_kernels
from .td_falcon_config import TDFalconConfig, make_config


def bounded_q_target(q: torch.Tensor, reward: torch.Tensor, q_next: torch.Tensor, no_bootstrap: torch.Tensor,
                     learning_rate: float | torch.Tensor, discount: float,
                     bounded: bool = True) -> tuple[torch.Tensor, torch.Tensor]:
    """Bounded Q-learning, eqs. (7)-(9): returns ``(Q_new, TD_err)``.

    ``TD_err = r + γ·Q_next·(1 - no_bootstrap) - Q``, ``ΔQ = α·TD_err·(1 - Q)``,
    ``Q_new = clip(Q + ΔQ, 0, 1)``; ``Q_next`` is ``max_a' Q(s', a')`` (or ``Q(s', a')``).
    ``bounded=False`` drops the ``(1 - Q)`` factor (``td_update="plain"``).

    >>> bounded_q_target(torch.tensor([0.5]), torch.tensor([0.3]), torch.tensor([0.5]),
    ...                  torch.tensor([False]), 0.5, 0.95)[0]
    tensor([0.5688])
    >>> [bounded_q_target(torch.tensor([1.0]), torch.tensor([0.0]), torch.tensor([0.0]),  # Q = 1 is a fixed point
    ...                   torch.tensor([True]), 0.5, 0.0, b)[0].item() for b in (True, False)]
    [1.0, 0.5]
    """
    td_err = reward + discount * q_next * (~no_bootstrap).to(q.dtype) - q
    step = learning_rate * td_err * (1.0 - q) if bounded else learning_rate * td_err
    return (q + step).clamp(0.0, 1.0), td_err


def _expand_parts(part_vigilance, observation_parts: Mapping[str, int] | None,
                  observation_dim: int, field: str = "readout.part_vigilance",
                  complemented_parts: Sequence[str] = ()) -> list[tuple[str, Sequence[int], float]]:
    """Each part ``part_vigilance`` (the config field ``field``) names, as ``(label, dims, ρ)``:
    ``"name"``, ``"name[i]"``, and ``"name[0]"``, ``"name[1]"``, ... for ``"name[*]"``.

    A part in ``complemented_parts`` holds ``n`` inputs, then their ``n`` complements (the
    pursuit sonar): its ``"name[i]"`` is input ``i`` with its complement, dims ``i`` and
    ``i + n``, and ``"name[*]"`` is ``n`` such parts."""
    if observation_parts is None:
        for what, value in ((field, part_vigilance), ("complemented_parts", complemented_parts)):
            if value:
                raise ValueError(f"{what}={value!r} names observation parts, but the observation's parts "
                                 f"are unknown; pass observation_parts (TDFalconPolicy.for_env reads env.part_dims)")
        return []
    starts, at = {}, 0
    for name, dim in observation_parts.items():
        starts[name], at = range(at, at + int(dim)), at + int(dim)
    if at != observation_dim:
        raise ValueError(f"observation_parts={dict(observation_parts)} sum to {at} dims; the observation has "
                         f"{observation_dim}")
    unknown = [name for name in complemented_parts if name not in starts]
    if unknown:
        raise ValueError(f"complemented_parts={tuple(complemented_parts)} names {unknown}, not parts of the "
                         f"observation {list(starts)}")
    if not part_vigilance:
        return []
    out = []
    for spec, rho in part_vigilance:
        name, _, index = spec.partition("[")
        dims = starts.get(name)
        if dims is None:
            raise ValueError(f"{field} names the part {name!r}; the observation's parts are {list(starts)}")
        paired = name in complemented_parts
        n = len(dims) // 2 if paired else len(dims)
        one = [(dims[i], dims[i + n]) if paired else (dims[i],) for i in range(n)]  # the dims of name[i]
        if not index:
            out.append((spec, dims, rho))
        elif index == "*]":  # one part per dim (or per input and its complement)
            out += [(f"{name}[{i}]", one[i], rho) for i in range(n)]
        elif index[:-1].isdigit() and index.endswith("]") and int(index[:-1]) < n:
            out.append((spec, one[int(index[:-1])], rho))
        else:
            what = f"one of its {n} inputs, with its complement" if paired else f"one of its {n} dims"
            raise ValueError(f"{field} names {spec!r}; write a part as 'name', 'name[i]' ({what}) or 'name[*]' "
                             f"(each of them apart)")
    return out


def _fallback_keep(keep, labels: list[str], num_actions: int) -> tuple[tuple[int, ...], ...]:
    """``readout.fallback_keep`` names as, per action, indices into the expanded ``readout.part_vigilance``
    (whose part ``labels`` :func:`_expand_parts` gives)."""
    out, found = [], {spec: False for spec in keep}
    for a in range(num_actions if keep else 0):
        idx = []
        for spec in keep:
            optional = spec.endswith("[@?]")  # kept for the actions that have the part, e.g. not a stay move
            label = spec.replace("[@?]", f"[{a}]").replace("[@]", f"[{a}]")
            if label in labels:
                idx.append(labels.index(label))
                found[spec] = True
            elif not optional:
                raise ValueError(f"readout.fallback_keep names {spec!r}, which for action {a} is the part "
                                 f"{label!r}; readout.part_vigilance tests the parts {labels}")
        out.append(tuple(idx))
    missing = [spec for spec, hit in found.items() if not hit]
    if missing:
        raise ValueError(f"readout.fallback_keep names {missing}, which no action has a part of; readout.part_vigilance "
                         f"tests the parts {labels}")
    return tuple(out)


class TDFalconPolicy(TensorDictModuleBase):
    """TD-FALCON agents, one fusion-ART network per agent and per parallel run.

    ``G = B · K`` networks (``B`` fields, ``K`` agents each; network ``b·K + k``) share one
    :class:`FusionART` with channels state (complement-coded observation), action (plain
    one-hot, ``A`` dims) and reward ``(Q, 1 - Q)`` (eq. 10).

    **Acting** (:meth:`forward`, which never learns) reads ``(group, "observation")``
    ``[B, K, D]`` and, if present, ``(group, "action_mask")`` ``[B, K, A]``. It predicts
    ``Q(s, a)`` for every action in one shot (Table I step 2), writes it to
    ``(group, "action_value")`` and picks ``(group, "action")`` ε-greedily: with
    probability ε a uniformly random allowed action, otherwise an allowed action of
    highest Q with ties broken at random (so the greedy action is taken with probability
    ``1 - ε + ε/|A|``, as in the lab code). Masked actions are never chosen. Where the
    input holds ``(group, "lookahead")`` ``[B, K, A]`` (an env's domain-knowledge aid,
    ``MinefieldEnv(lookahead=True)``), its non-NaN entries replace the predicted Q before
    the choice. Under
    ``set_exploration_type(DETERMINISTIC | MODE | MEAN)`` it acts greedily.
    TorchRL's ``EGreedyModule`` is not used: it holds a single ε annealed per frame by
    ``step()``, while here each of the ``G`` networks decays its own ε at the end of each
    of its trials (fields end trials at different steps), and ``QValueModule``'s argmax
    breaks ties by index, which biases an untrained network (all Q equal) to action 0.

    **Learning** (:meth:`update`, usable as a collector's ``post_collect_hook``) consumes
    a transition TensorDict ``[B]`` or ``[B, T]``: root observation / action / mask and
    ``("next", ...)`` reward / observation / action mask / terminated / truncated / done.
    For each step and each agent active at its root it computes the bounded target
    ``Q_new = clip(Q + α·TD_err·(1 - Q), 0, 1)`` with ``TD_err = r + γ·max_a' Q(s', a') -
    Q(s, a)`` (eqs. 6-9; no bootstrap at a terminal step, nor at a time-out unless
    ``bootstrap_truncated``), and lets FusionART learn ``(S, A, (Q_new, 1 - Q_new))``.
    With ``td_rule="sarsa"`` the target uses ``Q(s', a')`` of the next action in the batch
    when the batch holds it, and otherwise of an action drawn from the ε-greedy policy at
    ``s'``. With ``reward_as_target`` (the "lab" set) ``Q_new = r``: the lab code's rule
    under immediate rewards, where it skips the TD formula. Every network whose field ends
    a trial (root ``("next", "done")``) decays ε.

    **Inactive agents.** Where ``(group, "mask")`` marks some agents inactive (a vehicle that
    has ended its trial; under ``move_order="turns"`` every agent but the mover), acting and
    learning read and write only the active agents' networks. The inactive agents'
    ``action_value`` is NaN and their action a random allowed one, which the envs ignore.
    Under ``td_rule="sarsa"``, whose target reads every agent's next action, every network is
    read.

    **On the CPU** (float32 weights) acting and learning each run as one compiled call
    (:mod:`~.td_falcon_kernels`) with the same values, actions and learning as the torch
    code, bit for bit.

    **State encoding.** ``complement_dims="minefield"`` complement-codes the sonar dims
    (and target range) of a minefield observation and leaves the bearing one-hot as it
    is (see :class:`ComplementCoder`); pass indices for other tasks, or ``()`` for none.
    ``observation_parts`` (the env's ``part_dims``; :meth:`for_env` reads it) names the
    parts the observation concatenates, for the config's ``readout.part_vigilance``.

    Args:
        observation_dim: ``D`` of ``(group, "observation")``.
        num_actions: ``A``.
        num_networks: ``G = B · K``.
        config: a name in :data:`FALCON_CONFIGS` (``"paper"``, ``"pursuit"``, ``"lab"``) or a
            :class:`TDFalconConfig`; ``**overrides`` replace any of its fields.
        group: the TensorDict group key (``"agents"``).
        complement_dims: ``"minefield"`` or the observation dims to complement-code.
        observation_parts: ``{name: dims}`` of the observation's parts in their order (None:
            unnamed; then ``readout.part_vigilance`` must be empty). A part is named
            whole (``"sonar"``), one of its dims (``"sonar[2]"``) or each of them apart
            (``"sonar[*]"``, one test per dim).
        complemented_parts: the parts of ``observation_parts`` that hold ``n`` inputs and then
            their ``n`` complements (the env's ``complemented_parts``, which :meth:`for_env`
            reads): their ``"name[i]"`` is input ``i`` with its complement.
        initial_capacity: node rows allocated per network at first (grows by doubling).
        seed: seed of the policy's own random generator (None: drawn at random).
        dtype, device: of the weights.

    Examples:
        >>> from torchrl.collectors import Collector
        >>> from torchrl_falcon.envs import MinefieldEnv
        >>> env = MinefieldEnv(num_agents=2, batch_size=[4], seed=0)
        >>> policy = TDFalconPolicy.for_env(env, "lab", seed=0)
        >>> collector = Collector(env, policy, frames_per_batch=4, total_frames=40,
        ...                       post_collect_hook=policy.update)  # online: one step per batch
        >>> for batch in collector:
        ...     pass
        >>> collector.shutdown()
        >>> metrics = policy.update(env.rollout(5, policy, break_when_any_done=False))
        >>> metrics["nodes"].shape, sorted(metrics.keys())[:2]
        (torch.Size([4, 2]), ['epsilon', 'learned'])
    """

    def __init__(
        self,
        observation_dim: int,
        num_actions: int,
        num_networks: int,
        config: str | TDFalconConfig = "paper",
        *,
        group: str = "agents",
        complement_dims: Literal["minefield"] | Sequence[int] = "minefield",
        observation_parts: Mapping[str, int] | None = None,
        complemented_parts: Sequence[str] = (),
        initial_capacity: int = 64,
        seed: int | None = None,
        dtype: torch.dtype = torch.float32,
        device: str | torch.device | None = None,
        adapter: EnvAdapter | None = None,
        **overrides,
    ):
        super().__init__()
        cfg = make_config(config, **overrides)
        for name, v in (("num_actions", num_actions), ("num_networks", num_networks)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}={v!r} must be an int >= 1")
        if complement_dims == "minefield":
            complement_dims = minefield_complement_dims(observation_dim)
        self.config, self.group, self.num_actions, self.num_networks = cfg, group, num_actions, num_networks
        self.encoder = ComplementCoder(observation_dim, complement_dims)
        expanded, preferred = (_expand_parts(spec, observation_parts, observation_dim, field, complemented_parts)
                               for field, spec in (("readout.part_vigilance", cfg.readout.part_vigilance),
                                                   ("readout.prefer", cfg.readout.prefer)))
        parts, prefer = (tuple((self.encoder.encoded_dims(dims), rho) for _, dims, rho in e)
                         for e in (expanded, preferred))
        self.net = FusionART(
            (self.encoder.output_dim, num_actions, 2), cfg.alpha, cfg.beta, cfg.gamma, cfg.rho,
            num_networks=num_networks, initial_capacity=initial_capacity, max_nodes=cfg.max_nodes,
            on_full=cfg.on_full, match_tracking=cfg.match_tracking, match_tracking_step=cfg.match_tracking_step,
            overwrite_on_state_match=cfg.overwrite_on_state_match,
            overwrite_channels=(0,) if cfg.overwrite_match == "state" else (0, 1),
            uncommitted_value=cfg.initial_q,
            learning_rule=("fuzzy_and", "fuzzy_and", cfg.value_learning), value_readout=cfg.readout.value,
            readout_vigilance=cfg.readout.vigilance, part_vigilance=parts,
            readout_action_vigilance=cfg.readout.action_vigilance, readout_prefer=prefer,
            readout_part_fallback=cfg.readout.part_fallback,
            readout_fallback_keep=_fallback_keep(cfg.readout.fallback_keep, [label for label, _, _ in expanded],
                                                 num_actions),
            dtype=dtype, device=device)
        self.register_buffer("epsilon", torch.full((num_networks,), float(cfg.epsilon), device=device))
        self.register_buffer("trials", torch.zeros(num_networks, dtype=torch.long, device=device))
        if cfg.td_learning_schedule == "visits":  # learns per node ``[G, capacity]``, for α = 1 / (n + 1)
            self.register_buffer("node_learns", torch.zeros(num_networks, self.net.capacity, dtype=torch.long,
                                                            device=device))
        self.seed = int(torch.empty((), dtype=torch.int64).random_().item()) if seed is None else int(seed)
        self._generators: dict[str, torch.Generator] = {}
        self.adapter = adapter
        # the compiled step's kept settings, acted-on observations and winners (td_falcon_kernels)
        self._kernel_readout = self._kernel_seen = self._kernel_stamp = None
        if adapter is None:
            self.in_keys = [(group, "observation"), (group, "action_mask")]
            self.out_keys = [(group, "action_value"), (group, "action")]
        else:
            self.in_keys = [*adapter.observation_keys, *[k for k in (adapter.action_mask_key, adapter.mask_key) if k]]
            self.out_keys = [(*adapter.level, "action_value"), adapter.action_key]

    @classmethod
    def for_env(cls, env, config: str | TDFalconConfig | None = None, group: str = "agents", *,
                reward_key=None, reward_range: Sequence[float] | None = None, **kwargs) -> TDFalconPolicy:
        """A policy sized for ``env`` (``G`` = fields × agents), reading its specs.

        On the project's envs (:meth:`EnvAdapter.native`) the policy reads their ``group``
        entries as they are, and ``config`` defaults to ``"paper"``. On any other TorchRL env
        with a discrete action an :class:`EnvAdapter` reads the observation, action, reward
        and done entries from the specs (``reward_key`` and ``reward_range`` go to it),
        ``config`` defaults to ``"generic"``, and the observation's leaves are its named
        parts (for ``readout.part_vigilance``).

        Examples:
            >>> from torchrl.envs import TicTacToeEnv
            >>> env = TicTacToeEnv()
            >>> policy = TDFalconPolicy.for_env(env, reward_key=("player0", "reward"), seed=0)
            >>> td = policy(env.reset())
            >>> td["action"].shape, policy.config.td_update
            (torch.Size([]), 'plain')
        """
        if reward_key is None and reward_range is None and EnvAdapter.native(env, group):
            return cls._for_native_env(env, "paper" if config is None else config, group, **kwargs)
        cfg = make_config("generic" if config is None else config,
                          **{k: kwargs.pop(k) for k in list(kwargs) if k in TDFalconConfig.__dataclass_fields__})
        adapter = EnvAdapter(env, reward_key, reward_range, discount=0.0 if cfg.reward_as_target else cfg.td_discount)
        kwargs.setdefault("observation_parts", adapter.part_dims)
        kwargs.setdefault("complement_dims", adapter.complement_dims)
        kwargs.setdefault("device", env.device)
        return cls(adapter.observation_dim, adapter.num_actions, adapter.num_fields * adapter.num_agents, cfg,
                   adapter=adapter.to(kwargs["device"]), **kwargs)

    @classmethod
    def _for_native_env(cls, env, config, group, **kwargs) -> TDFalconPolicy:
        obs_spec = env.full_observation_spec[group, "observation"]
        act_spec = env.full_action_spec[group, "action"]
        num_networks = obs_spec.shape[:-1].numel()
        kwargs.setdefault("observation_parts", getattr(env, "part_dims", None))
        kwargs.setdefault("complemented_parts", tuple(getattr(env, "complemented_parts", ())))
        return cls(obs_spec.shape[-1], int(act_spec.n), num_networks, config, group=group, **kwargs)

    # ------------------------------------------------------------------ checkpoints
    def get_extra_state(self) -> dict:
        """The seed and every exploration generator's state, so that ``state_dict`` resumes bit-exactly."""
        return {"seed": self.seed, "generators": {k: g.get_state() for k, g in self._generators.items()}}

    def set_extra_state(self, state: dict) -> None:
        self.seed = int(state["seed"])
        self._generators = {}
        for key, gen_state in state["generators"].items():
            self._generator(torch.device(key)).set_state(gen_state)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        stored = state_dict.get(prefix + "node_learns")  # a grown network: take the stored capacity
        if stored is not None and hasattr(self, "node_learns") and stored.shape != self.node_learns.shape:
            self.node_learns = torch.zeros_like(stored, device=self.node_learns.device)
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------------ helpers
    def _node_learns(self) -> torch.Tensor:
        """``node_learns`` ``[G, capacity]``, grown with the network (new rows have learned 0 times)."""
        extra = self.net.capacity - self.node_learns.shape[1]
        if extra > 0:
            self.node_learns = torch.nn.functional.pad(self.node_learns, (0, extra))
        return self.node_learns

    def _generator(self, device: torch.device) -> torch.Generator:
        key = str(device)
        if key not in self._generators:
            self._generators[key] = torch.Generator(device=device).manual_seed(self.seed)
        return self._generators[key]

    def _get(self, td: TensorDictBase, key, default=KeyError):
        value = td.get(key, None)
        if value is None:
            if default is KeyError:
                raise KeyError(f"{type(self).__name__} needs the key {key!r}, absent from the input tensordict")
            return default
        return value

    def _flat(self, value: torch.Tensor, name, trailing: int) -> torch.Tensor:
        lead = value.shape[: value.ndim - trailing]
        if lead.numel() != self.num_networks:
            raise ValueError(f"{name!r} has shape {tuple(value.shape)}: its leading dims hold {lead.numel()} agents, "
                             f"but the policy has num_networks={self.num_networks}")
        return value.reshape(self.num_networks, *value.shape[value.ndim - trailing:])

    def q_values(self, observation: torch.Tensor, upper: bool = False, networks: torch.Tensor | None = None,
                 winners: bool = False, checked: bool = False):
        """``Q(s, ·)`` ``[G, (M,) A]`` for raw observations ``[G, (M,) D]``; with ``upper`` also
        the upper ends of the winners' value intervals, with ``winners`` also the nodes read
        (:meth:`FusionART.q_values`). With ``networks`` ``[S]``, of those networks only, from
        observations ``[S, (M,) D]``. ``checked``: the observation already passed
        :meth:`_state` (the policy's own calls), so the core does not test it again."""
        x = observation if checked else self._state(observation)
        return self.net.q_values([x, None, None], action_channel=1, value_channel=2, check=not checked,
                                 upper=upper, networks=networks, winners=winners)

    def _state(self, observation: torch.Tensor, key="observation") -> torch.Tensor:
        """The state code of ``observation`` in the core's dtype, tested once (:meth:`_check_state`)."""
        self._check_state(observation, key)
        return self.encoder(observation).to(self.net.weights_0.dtype)

    @staticmethod
    def _check_state(observation: torch.Tensor, key="observation") -> None:
        """A value of ``observation`` outside [0, 1] (or NaN) raises, naming ``key``."""
        if not observation.is_floating_point():
            raise ValueError(f"{key!r} must be a floating tensor; got {observation.dtype}")
        if observation.numel():
            low, high = torch.aminmax(observation)  # NaN if any value is NaN, which fails both tests
            if not (low.item() >= 0 and high.item() <= 1):
                raise ValueError(f"{key!r} holds values outside [0, 1] or NaN; TD-FALCON's inputs must lie in "
                                 f"[0, 1]")

    def _read_networks(self, active: torch.Tensor | None) -> torch.Tensor | None:
        """The indices of the networks in ``active`` ``[G]`` bool, the ones acting and learning
        read; None (all) without a mask, where every agent is active, or under SARSA."""
        if active is None or self.config.td_rule != "q_learning":
            return None
        nets = active.nonzero()[:, 0]
        return None if nets.numel() == self.num_networks else nets

    def _compiled(self) -> bool:
        """Whether acting and learning run as compiled CPU calls (:mod:`~.td_falcon_kernels`)."""
        return step_kernels.applies(self)

    def select(self, q: torch.Tensor, mask: torch.Tensor | None, explore: bool = True,
               upper: torch.Tensor | None = None) -> torch.Tensor:
        """ε-greedy choice ``[G]`` from ``q`` ``[G, A]``; masked actions are never chosen.

        ``upper`` ``[G, A]`` (``readout.tie_break="upper"``) breaks ties of ``q`` before the coin does.
        """
        # no allowed action: allow all, as the env does
        return epsilon_greedy(q, mask, self.epsilon, self._generator(q.device), explore, secondary=upper)

    # ------------------------------------------------------------------ acting
    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self.adapter is not None:  # any TorchRL env: act on its TD-FALCON view, answer in its keys
            view = self._act(self.adapter.acting_view(tensordict))
            self.adapter.write_action(tensordict, view[self.group, "action"], view[self.group, "action_value"])
            return tensordict
        return self._act(tensordict)

    def _act(self, tensordict: TensorDictBase) -> TensorDictBase:
        g = self.group
        obs = self._get(tensordict, (g, "observation"))
        lead = obs.shape[:-1]
        flat = self._flat(obs, (g, "observation"), 1)
        active = tensordict.get((g, "mask"), None)
        nets = self._read_networks(None if active is None else self._flat(active, (g, "mask"), 0).bool())
        want_upper = self.config.readout.tie_break == "upper"
        out = None
        if self._compiled() and flat.dtype == torch.float32:
            read = np.arange(self.num_networks) if nets is None else nets.numpy()
            out = step_kernels.act_values(self, flat, read)
        if out is None:  # the torch code (which names a bad observation)
            x = self._state(flat if nets is None else flat[nets], (g, "observation"))
            out = self.q_values(x, upper=want_upper, networks=nets, checked=True)
            out = out if want_upper else (out, None)
            if nets is not None:  # the inactive agents' values are not read: NaN, and 0 to choose from
                full = flat.new_full((self.num_networks, self.num_actions), float("nan"))
                out = (full.index_copy(0, nets, out[0]),
                       None if out[1] is None else torch.zeros_like(full).index_copy(0, nets, out[1]))
        q, upper = out[0], out[1] if want_upper else None
        mask = tensordict.get((g, "action_mask"), None)
        mask = None if mask is None else self._flat(mask, (g, "action_mask"), 1).bool()
        look = tensordict.get((g, "lookahead"), None)  # the env's aid (MinefieldEnv(lookahead=True))
        if look is not None:
            q = apply_lookahead(q, self._flat(look, (g, "lookahead"), 1))
        action = self.select(q if nets is None else q.nan_to_num(0.0), mask, is_exploring(), upper=upper)
        tensordict.set((g, "action_value"), q.reshape(*lead, self.num_actions))
        tensordict.set((g, "action"), action.reshape(lead))
        return tensordict

    # ------------------------------------------------------------------ learning
    @torch.no_grad()
    def decay_epsilon(self, ended: torch.Tensor) -> None:
        """End a trial for the networks in ``ended`` ``[G]`` bool: ε -= decay, floored; count it."""
        decay_epsilon_(self.epsilon, self.trials, ended, self.config.epsilon_decay, self.config.epsilon_min)

    @torch.no_grad()
    def update(self, batch: TensorDictBase) -> TensorDictBase:
        """The resonance update: learn every transition of ``batch`` (``[B]`` or ``[B, T]``) in time order.

        Returns:
            TensorDict of metrics: ``nodes`` ``[B, K]`` committed nodes per agent,
            ``td_error`` mean ``|TD_err|`` of eq. (7) (under ``reward_as_target`` with Q-learning,
            ``|r - Q(s, a)|``: the error of the target learned, which needs no ``Q(s', ·)``; with
            ``td_discount=0`` under Q-learning ``Q(s', ·)`` is not read either) and
            ``new_node_fraction`` over the learned
            transitions, ``learned`` their count, ``epsilon`` mean ε.
        """
        if self.adapter is not None:
            batch = self.adapter.transitions(batch)
        g = self.group
        agents = self._get(batch, g)
        K = agents.batch_size[-1]
        env_batch = batch.batch_size
        if batch.ndim == 1 and env_batch.numel() * K == self.num_networks:
            steps = [batch]
        elif batch.ndim == 2 and env_batch[0] * K == self.num_networks:
            env_batch = env_batch[:-1]
            steps = batch.unbind(-1)
        else:
            raise ValueError(f"batch has batch_size {list(batch.batch_size)} with {K} agents; expected [B] or [B, T] "
                             f"with B * agents = num_networks={self.num_networks}")
        abs_td, learned, new_nodes = 0.0, 0, 0
        if batch.get(("next", g), None) is None:
            raise KeyError(f"{type(self).__name__}.update needs ('next', {g!r}, ...) transition entries")
        for t, step in enumerate(steps):
            following = steps[t + 1] if t + 1 < len(steps) else None
            stats = self._learn_step(step, following)
            abs_td, learned, new_nodes = abs_td + stats[0], learned + stats[1], new_nodes + stats[2]
        n = max(learned, 1)
        return TensorDict(
            nodes=self.net.num_committed.reshape(*env_batch, K).clone(),
            td_error=torch.tensor(abs_td / n), new_node_fraction=torch.tensor(new_nodes / n),
            learned=torch.tensor(learned), epsilon=self.epsilon.mean().cpu(), batch_size=[])

    def _learn_step(self, step: TensorDictBase, following: TensorDictBase | None) -> tuple[float, int, int]:
        g, cfg, G = self.group, self.config, self.num_networks
        obs = self._flat(self._get(step, (g, "observation")), (g, "observation"), 1)
        nobs = self._flat(self._get(step, ("next", g, "observation")), ("next", g, "observation"), 1)
        action = self._flat(self._get(step, (g, "action")), (g, "action"), 0).long()
        reward = self._flat(self._get(step, ("next", g, "reward")), ("next", g, "reward"), 1)[:, 0]
        active = step.get((g, "mask"), None)
        active = torch.ones(G, dtype=torch.bool, device=obs.device) if active is None else \
            self._flat(active, (g, "mask"), 0).bool()
        done = self._flat(self._get(step, ("next", g, "done")), ("next", g, "done"), 1)[:, 0].bool()
        term = step.get(("next", g, "terminated"), None)
        term = done if term is None else self._flat(term, ("next", g, "terminated"), 1)[:, 0].bool()
        no_boot = term if cfg.bootstrap_truncated else done
        nmask = step.get(("next", g, "action_mask"), None)
        nmask = None if nmask is None else self._flat(nmask, ("next", g, "action_mask"), 1).bool()
        nets = self._read_networks(active)
        # Q-learning reads Q(s', ·) only for γ·max Q(s', ·): under reward_as_target (Q_new = r) and
        # with γ = 0 it plays no part (s' is then tested, not coded), and Q(s, ·) is the acting step's
        # query, whose winners FusionART kept. SARSA always reads it, as drawing its next action moves
        # the generator.
        read_next = not (cfg.td_rule == "q_learning"
                         and (cfg.reward_as_target or cfg.td_discount == 0))
        stats = None
        if self._compiled() and cfg.td_rule == "q_learning" and reward.dtype == torch.float32:
            stats = step_kernels.learn_step(self, obs, nobs, action, reward, no_boot, nmask,
                                            np.arange(G) if nets is None else nets.numpy(), read_next)
        if stats is None:
            stats = self._learn_torch(obs, nobs, action, reward, active, no_boot, nmask, nets, step, following,
                                      read_next)
        root_done = step.get(("next", "done"), None)
        if root_done is not None and bool(root_done.any()):  # most steps end no trial
            self.decay_epsilon(self._expand_fields(root_done))
        return stats[0], int(active.sum()), stats[1]

    def _learn_torch(self, obs, nobs, action, reward, active, no_boot, nmask, nets, step, following, read_next):
        """:meth:`_learn_step`'s learning in torch operations: ``(|TD_err|`` summed, new nodes``)``."""
        g, cfg, G = self.group, self.config, self.num_networks
        if action.numel() and (action.min() < 0 or action.max() >= self.num_actions):
            raise ValueError(f"{(g, 'action')!r} holds values outside [0, {self.num_actions - 1}]")
        if nets is not None:  # learn only the active networks (the others are masked anyway)
            obs, nobs, action, reward, no_boot = obs[nets], nobs[nets], action[nets], reward[nets], no_boot[nets]
            nmask = None if nmask is None else nmask[nets]
        visits = cfg.td_learning_schedule == "visits"
        obs = self._state(obs, (g, "observation"))
        if read_next:
            nobs = self._state(nobs, ("next", g, "observation"))
        else:
            self._check_state(nobs, ("next", g, "observation"))
        q_new, td_err, q_sa = self._td_target(obs, nobs, action, reward, no_boot, nmask, nets, step, following,
                                              read_next)
        before = self.net.num_committed.clone()
        if not bool(((q_new >= 0) & (q_new <= 1)).all()):  # NaN fails both comparisons
            raise ValueError(f"{('next', g, 'reward')!r} gives Q targets outside [0, 1] or NaN: rewards must be "
                             f"finite (TD-FALCON's values lie in [0, 1])")
        inputs = [obs, F.one_hot(action, self.num_actions).to(q_new.dtype), torch.stack((q_new, 1.0 - q_new), -1)]
        if nets is None:
            won = self.net.learn(inputs, mask=active, check=False)
        else:
            won = self.net.learn(inputs, networks=nets, check=False)
        if visits:
            rows = torch.arange(G, device=won.device) if nets is None else nets
            ok = won >= 0
            self._node_learns().index_put_((rows[ok], won[ok]), torch.ones_like(won[ok]), accumulate=True)
        abs_td = td_err.abs()[active] if nets is None else td_err.abs()
        return float(abs_td.sum()), int((self.net.num_committed - before).sum())

    def _td_target(self, obs, nobs, action, reward, no_boot, nmask, nets, step, following, read_next=True):
        """``(Q_new, TD_err, Q(s, a))``, eqs. (7)-(9) (``Q_new = r`` under ``reward_as_target``), of one
        step of the networks ``nets`` (None: all).
        ``read_next=False`` (Q-learning only) takes ``max Q(s', ·)`` as 0 without reading it."""
        g, cfg = self.group, self.config
        visits = cfg.td_learning_schedule == "visits"
        # [G, 2, A] (and the nodes that answered, for the visits schedule); without read_next:
        # [G, A] (as [G, 1, A]), Q(s', ·) unread and taken as 0. s and s' are read one at a
        # time: s is the acting step's query, whose winners FusionART kept (the weights have not
        # changed since), so only s' is computed.
        outs = [self.q_values(o, networks=nets, winners=visits, checked=True)
                for o in ((obs, nobs) if read_next else (obs,))]
        q = torch.stack([o[0] if visits else o for o in outs], 1)
        answered = torch.stack([o[1] for o in outs], 1) if visits else None
        q_sa = q[:, 0].gather(1, action[:, None])[:, 0]
        if not read_next:
            q_next = torch.zeros_like(q_sa)
        elif cfg.td_rule == "q_learning":
            q_next = q[:, 1] if nmask is None else q[:, 1].masked_fill(~(nmask | ~nmask.any(-1, True)), -1.0)
            q_next = q_next.amax(-1)
        else:
            a_next = self.select(q[:, 1], nmask)
            root_done = step.get(("next", "done"), None)
            if following is not None and root_done is not None:
                same_trial = ~self._expand_fields(root_done)
                a_next = torch.where(same_trial, self._flat(following.get((g, "action")), (g, "action"), 0), a_next)
            q_next = q[:, 1].gather(1, a_next[:, None].long())[:, 0]
        if cfg.reward_as_target:  # the target is the reward, and TD_err is measured against it
            q_new = reward.clamp(0.0, 1.0)
            return q_new, q_new - q_sa, q_sa
        rate = cfg.td_learning_rate
        if visits:  # α = max(floor, 1 / (n + 1)) of the node that answered Q(s, a)
            learns = self._node_learns()
            rows = torch.arange(learns.shape[0], device=learns.device) if nets is None else nets
            n = learns[rows, answered[:, 0].gather(1, action[:, None])[:, 0].clamp(max=learns.shape[1] - 1)]
            rate = (1.0 / (n + 1).to(q.dtype)).clamp(min=cfg.td_learning_rate)
        return (*bounded_q_target(q_sa, reward, q_next, no_boot, rate, cfg.td_discount, cfg.td_update == "bounded"),
                q_sa)

    def _expand_fields(self, root: torch.Tensor) -> torch.Tensor:
        """A per-field flag ``[B, 1]`` as a per-network ``[G]`` flag (network ``b·K + k``)."""
        per_field = root.reshape(-1).bool()
        return per_field.repeat_interleave(self.num_networks // per_field.numel())
