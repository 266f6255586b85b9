"""The paper's gradient baselines: Q-learning with an MLP trained by BP (SGD) or RPROP (Section V-D/E).

Built from TorchRL's DQN pieces: a :func:`~torchrl_falcon.modules.q_network.q_value_network`
(``MultiAgentMLP`` + ``QValueModule``) acts, and ``ReplayBuffer`` holds the optional
experience replay. Exploration is TD-FALCON's decayed ε-greedy module
(:class:`~torchrl_falcon.modules.exploration.TrialEpsilonGreedy`).

**Target.** ``y = r`` when the agent's step ends its trial (``("agents", "done")``: the
paper gives a final reward at a time-out too, so a time-out is not bootstrapped unless
``bootstrap_truncated``), else ``y = r + γ·max_a' Q(s', a')`` over the allowed actions
at ``s'`` (from the target network if there is one). The loss of one network is
``½ (Q(s, a) - y)²`` averaged over its transitions of the update (the classical BP error,
so that SGD's learning rate is the BP learning rate); agents no longer active at ``s``
(``("agents", "mask")`` False) contribute nothing. The networks' losses are summed, so
each network's gradient is its own.

The loss (:meth:`QLearner._squared_errors`) is TorchRL's ``DQNLoss`` with the ``TD0``
estimator, ``l2`` distance, ``reduction="none"``, ``loss_mask_key = ("agents", "mask")``
and ``terminated`` pointed at ``("agents", "done")`` for the time-out rule, written as its
ops on the stacked networks: the same values, bit for bit (a test holds them equal), without
the per-call module swaps that made it most of an update. The target network is refreshed as
TorchRL's ``HardUpdate`` refreshes it.

**Batches** (``steps_per_update``, ``replay_size``, ``replay_batch``). Without a memory
(``replay_size=0``) each transition is learned once: ``steps_per_update=1`` updates after
every env step on that step's transition of each network (online BP, the paper's); ``N > 1``
accumulates the gradient over N env steps and ``0`` over the transitions of one trial of the
network's field, then takes one optimizer step (the weights stay fixed within the batch, so
accumulating as the transitions arrive gives the batch gradient). With a memory of the last
``replay_size`` env steps (a TorchRL ``ReplayBuffer``), each update, due by the same
``steps_per_update`` rule, is on ``replay_batch`` env steps sampled from it, or on the whole
memory when ``replay_batch=0``. The memory counts env steps, not an agent's own moves: under
``move_order="turns"`` (one agent of ``K`` active per step) 1,000 env steps hold about
``1000 / K`` transitions of each network, and an update every 30 env steps comes after about
``30 / K`` of its own moves. The loss then runs on each agent's own rows only
(:meth:`QLearner._active_rows`), which gives the same gradient at about ``1 / K`` of the cost.

RPROP is a batch method: it adapts each weight's step size from the signs of successive
full-batch gradients, and small or changing batches flip those signs at random, so the step
sizes collapse to their minimum. Measured here (1 vehicle, immediate reward, 16 seeds): with
one trial's transitions as the batch it stayed at the random policy's ~4% success for 1,000
trials; with the whole memory as the batch (the way Riedmiller's Neural Fitted Q iteration
trains RPROP) it reached ~70% by trial 600. So the RPROP baseline (:class:`RPROPConfig`)
takes one full-batch Rprop step on its last 1,000 env steps every 30 env steps. BP is the
paper's online learner.

**G networks, one optimizer.** The ``G`` networks' parameters are stacked ``[G, ...]``
tensors and one ``torch.optim.SGD`` / ``torch.optim.Rprop`` steps them all. Both are
element-wise (each weight's update depends only on its own gradient and state), so this
equals ``G`` separate optimizers, provided a network with nothing to learn is not stepped:
:func:`step_rows` steps the optimizer and restores the parameters and state rows of the
networks that were not due (a zero-gradient step is not a no-op: momentum still moves the
weights, and Rprop forgets its previous gradient sign). ``tests/trainers/test_baselines.py``
checks the equivalence against separate modules and optimizers.
"""
from __future__ import annotations

import copy
from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import EnvBase

from ..modules.env_adapter import EnvAdapter, ViewPolicy
from ..modules.exploration import TrialEpsilonGreedy
from ..modules.lookahead import LookaheadOverride
from ..modules.q_network import ARCHITECTURES, OUTPUTS, QNetwork, q_value_network
from .learner import Learner

OPTIMIZERS = ("sgd", "rprop")


@dataclass
class BPConfig:
    """Options of a Q-learning MLP baseline; the defaults are the paper's BP learner.

    Attributes:
        architecture: ``"state_action"`` (the paper's: state + one-hot action in, one
            Q out) or ``"state"`` (state in, one Q per action out).
        hidden: sigmoid hidden units (the paper's best: 36 for BP, 21 for RPROP).
        output: ``"sigmoid"`` or ``"linear"`` output unit(s).
        share_params: one network per field shared by its team, instead of one per agent.
        optimizer: ``"sgd"`` (BP) or ``"rprop"``.
        lr: SGD's learning rate; Rprop's initial step size (the paper: 0.25 for both).
        momentum: SGD momentum (the paper: 0.5).
        rprop_etas, rprop_step_sizes: Rprop's (decrease, increase) factors and
            (min, max) step sizes (torch's defaults).
        steps_per_update: env steps per optimizer step: 1 online, N > 1 a fixed number,
            0 one trial of the field.
        discount: γ of the Q-learning target; None: by the env's ``reward_scheme``, 0 under
            ``"immediate"`` (learn ``Q = r``, as the lab's TD-FALCON does: with a reward at
            every step a larger γ pays for wandering near the target instead of reaching it)
            and 0.9 otherwise (the lab's delayed-reward discount).
        bootstrap_truncated: bootstrap at a time-out (False: a time-out ends the trial).
        target_network: bootstrap from a target copy refreshed every
            ``target_update_interval`` optimizer steps (False: from the network itself).
        replay_size: a memory of the last this many env steps (0: none; learn each
            transition once, when it happens). With a memory, each update is on
            ``replay_batch`` env steps sampled from it, or on all of it when 0 (a full batch,
            as Neural Fitted Q iteration trains RPROP).
        epsilon, epsilon_decay, epsilon_min: decayed ε-greedy, as TD-FALCON's (the
            paper's V-C schedule by default: 0.6, minus 0.002 per trial, floor 0).
        group: the env's agent group.
    """

    architecture: str = "state_action"
    hidden: int = 36
    output: str = "sigmoid"
    share_params: bool = False
    optimizer: str = "sgd"
    lr: float = 0.25
    momentum: float = 0.5
    rprop_etas: tuple[float, float] = (0.5, 1.2)
    rprop_step_sizes: tuple[float, float] = (1e-6, 50.0)
    steps_per_update: int = 1
    discount: float | None = None
    bootstrap_truncated: bool = False
    target_network: bool = False
    target_update_interval: int = 100
    replay_size: int = 0
    replay_batch: int = 32
    epsilon: float = 0.6
    epsilon_decay: float = 0.002
    epsilon_min: float = 0.0
    group: str = "agents"

    def __post_init__(self):
        def choice(name, valid):
            if getattr(self, name) not in valid:
                raise ValueError(f"{name}={getattr(self, name)!r} is not valid; expected one of {valid}")

        choice("architecture", ARCHITECTURES)
        choice("output", OUTPUTS)
        choice("optimizer", OPTIMIZERS)
        for name, low in (("hidden", 1), ("target_update_interval", 1), ("replay_batch", 0),
                          ("steps_per_update", 0), ("replay_size", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name}={v!r} must be an int >= {low}")
        for name, low, high in (("lr", 0.0, None), ("momentum", 0.0, 1.0), ("discount", 0.0, 1.0),
                                ("epsilon", 0.0, 1.0), ("epsilon_decay", 0.0, 1.0), ("epsilon_min", 0.0, 1.0)):
            v = getattr(self, name)
            if name == "discount" and v is None:
                continue
            ok = not isinstance(v, bool) and isinstance(v, (int, float)) and v >= low and (high is None or v <= high)
            if not ok or (name == "lr" and v <= 0):
                where = "> 0" if name == "lr" else f"in [{low}, {high}]"
                raise ValueError(f"{name}={v!r} must be a number {where}")
        if self.epsilon_min > self.epsilon:
            raise ValueError(f"epsilon_min={self.epsilon_min} must not exceed epsilon={self.epsilon}")
        for name in ("rprop_etas", "rprop_step_sizes"):
            v = tuple(getattr(self, name))
            if len(v) != 2 or not 0 < v[0] <= v[1]:
                raise ValueError(f"{name}={v!r} must be two numbers 0 < low <= high")
        if not self.rprop_etas[0] < 1 < self.rprop_etas[1]:
            raise ValueError(f"rprop_etas={self.rprop_etas!r} must be (decrease < 1, increase > 1)")
        for name in ("share_params", "bootstrap_truncated", "target_network"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"{name}={getattr(self, name)!r} must be a bool")


@dataclass
class RPROPConfig(BPConfig):
    """The paper's RPROP learner: 21 hidden units, ``torch.optim.Rprop`` with initial step 0.25,
    trained in full batches on a memory of its recent experience (see the module docstring).

    Every 30 env steps (the minefield's time limit, so about once per trial) each network
    takes one Rprop step on the full batch of its transitions in the last 1,000 env steps.
    """

    hidden: int = 21
    optimizer: str = "rprop"
    steps_per_update: int = 30
    replay_size: int = 1000
    replay_batch: int = 0


def step_rows(optimizer: torch.optim.Optimizer, rows: torch.Tensor) -> None:
    """``optimizer.step()`` for the networks ``rows`` ``[G]`` (bool) only.

    Every parameter (and every optimizer state tensor of the same shape) is stacked
    ``[G, ...]``; the rows of the other networks are put back after the step, so that for
    an element-wise optimizer this is exactly stepping ``G`` separate optimizers of which
    only the ``rows`` ones are due. The state must exist already (see :class:`QLearner`).

    >>> w = torch.nn.Parameter(torch.ones(3, 2))
    >>> opt = torch.optim.SGD([w], lr=0.5, momentum=0.5)
    >>> w.grad = torch.ones(3, 2); opt.step()  # creates the momentum state
    >>> step_rows(opt, torch.tensor([True, False, True]))
    >>> w[:, 0].tolist()
    [-0.25, 0.5, -0.25]
    """
    if bool(rows.all()):
        optimizer.step()
        return
    keep = ~rows
    saved = []
    for group in optimizer.param_groups:
        for p in group["params"]:
            tensors = [p.data] + [v for v in optimizer.state[p].values()
                                  if torch.is_tensor(v) and v.shape == p.shape]
            saved += [(t, t[keep].clone()) for t in tensors]
    optimizer.step()
    for t, old in saved:
        t[keep] = old


class QLearner(Learner):
    """Q-learning agents with MLP value networks (one per agent per field), BP or RPROP.

    The policy is the value network then ``TrialEpsilonGreedy``: the Q-network and
    ``QValueModule`` pick the greedy allowed action (on the env's lookahead values where it
    emits them, :class:`~torchrl_falcon.modules.lookahead.LookaheadOverride`), then ε-greedy
    explores as TD-FALCON does. :meth:`update` learns from a collector batch ``[B]`` or ``[B, T]``
    step by step (see the module docstring for targets, batching and the optimizers) and
    decays ε for the fields whose trial ended.

    Args:
        env: the batched env (``batch_size=[B]``, ``K`` agents in ``config.group``), or any
            TorchRL env with a discrete action, read through an
            :class:`~torchrl_falcon.modules.env_adapter.EnvAdapter` (its rewards scaled by
            ``1 - γ`` into [0, 1]; agents active and actions allowed where it has no masks).
        config: :class:`BPConfig` or :class:`RPROPConfig`.
        seed: seeds the weight initialisation, exploration and replay sampling.

    Examples:
        >>> from torchrl_falcon.envs import MinefieldEnv
        >>> env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
        >>> learner = QLearner(env, RPROPConfig(), seed=0)
        >>> step, _ = env.step_and_maybe_reset(learner.policy(env.reset()))
        >>> sorted(learner.update(step))
        ['loss', 'td_error']
        >>> learner.epsilon().shape, tuple(learner.qnet.mlp.params["0", "weight"].shape)
        (torch.Size([3, 2]), (6, 21, 23))
    """

    steps_per_batch = 1
    supports_lookahead = True

    def __init__(self, env: EnvBase, config: BPConfig, seed: int):
        super().__init__(env, config, seed)
        EnvAdapter.check_group(env, config.group)
        device = env.device if env.device is not None else torch.device("cpu")  # an env may name none
        self.discount = config.discount if config.discount is not None else \
            (0.0 if getattr(env, "reward_scheme", None) == "immediate" else 0.9)
        # any other TorchRL env is read through an EnvAdapter, in the project's layout
        self.adapter = None if EnvAdapter.native(env, config.group) else EnvAdapter(env, discount=self.discount)
        self.group = g = config.group if self.adapter is None else "agents"
        if self.adapter is None:
            B, K, D = env.full_observation_spec[g, "observation"].shape
            A = int(env.full_action_spec[g, "action"].n)
        else:
            a = self.adapter
            B, K, D, A = a.num_fields, a.num_agents, a.observation_dim, a.num_actions
        self.num_fields, self.num_agents = B, K
        with torch.random.fork_rng(devices=[]):  # the weights depend on the learner's seed only
            torch.manual_seed(seed)
            self.qnet = QNetwork(D, A, B, K, architecture=config.architecture, hidden=config.hidden,
                                 output=config.output, share_params=config.share_params, device=device)
        self.value_network = q_value_network(self.qnet, g)
        self.explorer = TrialEpsilonGreedy(A, B * K, epsilon=config.epsilon, epsilon_decay=config.epsilon_decay,
                                           epsilon_min=config.epsilon_min, group=g, seed=seed, device=device)
        # the acting policy: the value network with the env's lookahead aid (a no-op without
        # its key) before the greedy choice; DQNLoss reads the value network alone.
        self._policy = TensorDictSequential(self.value_network[0], LookaheadOverride(g), self.value_network[1],
                                            self.explorer)
        if self.adapter is not None:
            self._policy = ViewPolicy(self.adapter, self._policy)
        self._gamma = torch.tensor(self.discount, device=device)  # as TorchRL's TD0 holds it
        # the target network: a frozen copy, refreshed as TorchRL's HardUpdate refreshes it
        self.target_qnet = copy.deepcopy(self.qnet).requires_grad_(False) if config.target_network else None
        self.target_counter = 0

        self.params = list(self.qnet.parameters())
        if config.optimizer == "sgd":
            self.optimizer = torch.optim.SGD(self.params, lr=config.lr, momentum=config.momentum)
        else:
            self.optimizer = torch.optim.Rprop(self.params, lr=config.lr, etas=tuple(config.rprop_etas),
                                               step_sizes=tuple(config.rprop_step_sizes))
        # one step on zero gradients creates every state tensor at its initial value (no
        # weight moves), so that step_rows can restore rows from the first update on.
        for p in self.params:
            p.grad = torch.zeros_like(p)
        self.optimizer.step()
        self.network_of = self.qnet.network_index().to(device)          # [B, K] -> network
        self.field_of_network = torch.arange(self.qnet.num_networks, device=device) // (
            1 if config.share_params else K)
        self.pending = torch.zeros(self.qnet.num_networks, dtype=torch.long, device=device)
        self.env_steps = 0
        self.replay = None
        if config.replay_size:
            self._replay_generator = torch.Generator().manual_seed(seed)
            self.replay = ReplayBuffer(storage=LazyTensorStorage(config.replay_size, device=device),
                                       batch_size=config.replay_batch or None, generator=self._replay_generator)
        self._now_keys = ("observation", "action", "mask", "action_mask")  # the group's entries a step keeps
        self._next_keys = ("observation", "reward", "done", "terminated", "action_mask")
        self._keys = [(g, k) for k in self._now_keys] + [("next", g, k) for k in self._next_keys] + [("next", "done")]

    @property
    def policy(self) -> TensorDictSequential:
        return self._policy

    def epsilon(self) -> torch.Tensor:
        return self.explorer.epsilon.reshape(self.num_fields, self.num_agents)

    # ------------------------------------------------------------------ learning
    def update(self, batch: TensorDictBase) -> dict[str, float]:
        if self.adapter is not None:
            batch = self.adapter.transitions(batch, masks=True)
        steps = [batch] if batch.ndim == 1 else batch.unbind(-1)
        sq, n = 0.0, 0
        for step in steps:
            s, c = self._learn_step(step.select(*self._keys))
            sq, n = sq + s, n + c
        return {"loss": 0.5 * sq / max(n, 1), "td_error": (sq / max(n, 1)) ** 0.5}

    def _learn_step(self, step: TensorDictBase) -> tuple[float, int]:
        cfg = self.config
        ended = step.get(("next", "done")).reshape(-1).bool()           # [B] fields ending a trial
        self.env_steps += 1
        sq, n = 0.0, 0
        if self.replay is None:                                         # online: this step's transitions
            sq, n = self._accumulate(step.unsqueeze(0))
        else:
            self.replay.extend(step.unsqueeze(0))
        if cfg.steps_per_update == 0:
            due = ended[self.field_of_network]
        else:
            due = torch.full_like(self.pending, self.env_steps % cfg.steps_per_update == 0, dtype=torch.bool)
        if self.replay is not None and bool(due.any()):
            # a replay batch is drawn when an update is due: a sample, or the whole memory
            batch = self.replay.sample() if cfg.replay_batch else self.replay[:]
            sq, n = self._accumulate(batch)
        due = due & (self.pending > 0)
        if bool(due.any()):
            self._step(due)
        if self.replay is not None:  # replay gradients are not carried over to a later update
            for p in self.params:
                p.grad.zero_()
            self.pending.zero_()
        self.explorer.decay(ended.repeat_interleave(self.num_agents))
        return sq, n

    def _accumulate(self, data: TensorDictBase) -> tuple[float, int]:
        """Add the gradient of ``data``'s loss (``[M, B]`` steps) to every network's; count it as pending."""
        G = self.qnet.num_networks
        data = self._active_rows(data)
        err = self._squared_errors(data)                                # [M, B, K] squared TD errors, 0 if inactive
        active = data.get((self.group, "mask")).bool()
        index = self.network_of.expand_as(err).reshape(-1)
        total = torch.zeros(G, device=err.device).index_add(0, index, err.reshape(-1))
        count = torch.zeros(G, device=err.device).index_add(0, index, active.reshape(-1).to(err.dtype))
        (0.5 * (total / count.clamp(min=1))).sum().backward()           # mean per network, summed over networks
        self.pending += (count > 0).long()
        return float(total.detach().sum()), int(count.sum())

    def _squared_errors(self, data: TensorDictBase) -> torch.Tensor:
        """``(Q(s, a) - y)²`` ``[M, B, K]`` of ``data`` ``[M, B]``, 0 where the agent is inactive.

        TorchRL's ``DQNLoss`` (``l2``, ``TD0``, ``reduction="none"``, the loss mask) computes the
        same values in the same ops: ``Q`` with the disallowed actions at the dtype's lowest
        value (``QValueModule``'s masking), ``y = r + γ·(1 - terminated)·max_a' Q(s', a')`` from
        the target network if there is one; ``y = r`` when ``γ = 0``, where the bootstrap adds
        an exact zero. ``tests/trainers/test_baselines.py`` holds the two equal.
        """
        g = self.group
        q = self.qnet(data.get((g, "observation")))                     # [M, B, K, A]
        low = torch.finfo(q.dtype).min
        q = torch.where(data.get((g, "action_mask")), q, low)
        pred = q.gather(-1, data.get((g, "action")).unsqueeze(-1)).squeeze(-1)
        target = data.get(("next", g, "reward"))                       # [M, B, K, 1]
        if self.discount:
            with torch.no_grad():
                bootstrap = self.qnet if self.target_qnet is None else self.target_qnet
                nxt = bootstrap(data.get(("next", g, "observation")))
                nxt = torch.where(data.get(("next", g, "action_mask")), nxt, low).max(-1, keepdim=True).values
                stop = data.get(("next", g, "terminated" if self.config.bootstrap_truncated else "done"))
                target = target + self._gamma * (~stop).int() * nxt
        err = torch.nn.functional.mse_loss(pred, target.squeeze(-1).detach(), reduction="none")
        return torch.where(data.get((g, "mask")), err, torch.zeros_like(err))

    #: pack the active rows when at most this share of the memory's rows would be kept
    pack_fraction = 0.75

    def _active_rows(self, data: TensorDictBase) -> TensorDictBase:
        """``data`` ``[M, B]`` with each agent's active transitions moved to the front, in
        their order, and cut to the largest count ``M'`` (the agent's rows past its own count
        are inactive padding), when that keeps at most :attr:`pack_fraction` of the rows.

        Under ``move_order="turns"`` one agent in ``K`` is active per env step, so a memory of
        ``M`` env steps holds about ``M / K`` transitions of each agent, and the loss would run
        the networks over ``M`` rows of which ``K - 1`` in ``K`` are masked out. Each network's
        loss (the mean over its active transitions) is unchanged: only the rows learned
        nothing from are dropped. The result holds the keys the loss reads (the group's
        entries, now and next), as a plain ``TensorDict``.
        """
        g = self.group
        active = data.get((g, "mask")).bool()                           # [M, B, K]
        M = active.shape[0]
        keep = int(active.sum(0).max()) if active.numel() else 0
        if M < 2 or keep > self.pack_fraction * M:
            return data
        keep = max(keep, 1)
        order = torch.argsort((~active).to(torch.int8), dim=0, stable=True)[:keep]  # [M', B, K]

        def pick(v: torch.Tensor) -> torch.Tensor:
            idx = order.view(*order.shape, *([1] * (v.ndim - order.ndim))).expand(keep, *v.shape[1:])
            return v.gather(0, idx)

        now = data.get(g).select(*self._now_keys)
        nxt = data.get(("next", g)).select(*self._next_keys)
        return TensorDict({g: now.apply(pick, batch_size=[keep, *now.batch_size[1:]]),
                           "next": {g: nxt.apply(pick, batch_size=[keep, *nxt.batch_size[1:]])}},
                          batch_size=[keep, data.batch_size[1]])

    @torch.no_grad()
    def _step(self, due: torch.Tensor) -> None:
        # the due networks' gradients become the mean over their accumulated env steps;
        # the others' rows are left as they are (step_rows restores what it touches there).
        scale = 1.0 / self.pending[due].to(self.params[0].dtype)
        for p in self.params:
            p.grad[due] *= scale.view((-1,) + (1,) * (p.ndim - 1))
        step_rows(self.optimizer, due)
        for p in self.params:
            p.grad[due] = 0.0
        self.pending[due] = 0
        if self.target_qnet is not None:  # HardUpdate's count: refresh on the step after `interval` steps
            if self.target_counter == self.config.target_update_interval:
                self.target_qnet.load_state_dict(self.qnet.state_dict())
                self.target_counter = 0
            else:
                self.target_counter += 1

    # ------------------------------------------------------------------ checkpoints
    def state_dict(self) -> dict:
        state = {"qnet": self.qnet.state_dict(), "explorer": self.explorer.state_dict(),
                 "optimizer": self.optimizer.state_dict(), "grads": [p.grad.clone() for p in self.params],
                 "pending": self.pending.clone(), "env_steps": self.env_steps}
        if self.target_qnet is not None:
            state["target"], state["target_counter"] = self.target_qnet.state_dict(), self.target_counter
        if self.replay is not None:
            state["replay"] = self.replay.state_dict()
            state["replay_generator"] = self._replay_generator.get_state()
        return state

    def load_state_dict(self, state: dict) -> None:
        self.qnet.load_state_dict(state["qnet"])
        self.explorer.load_state_dict(state["explorer"])
        self.optimizer.load_state_dict(state["optimizer"])
        for p, grad in zip(self.params, state["grads"]):
            p.grad.copy_(grad)
        self.pending.copy_(state["pending"])
        self.env_steps = int(state["env_steps"])
        if self.target_qnet is not None:
            self.target_qnet.load_state_dict(state["target"])
            self.target_counter = int(state["target_counter"])
        if self.replay is not None:
            self.replay.load_state_dict(state["replay"])
            self._replay_generator.set_state(state["replay_generator"])
