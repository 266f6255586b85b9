"""The one interface the trainer knows, and the random baseline that fills it.

A learner owns a TorchRL policy (a TensorDict module the collector calls) and learns
from the batches the collector yields. The trial loop calls, in order:

1. ``Learner(env, config, seed)`` once, then hands :attr:`policy` to a ``Collector``;
2. :meth:`update` on every batch, which returns scalar metrics;
3. :meth:`end_trials` with the fields whose trial just ended (ε decay lives here);
4. :meth:`state_dict` / :meth:`load_state_dict` for checkpoints (including any random
   generator, so that a resumed run is bit-exact);
5. optionally :meth:`nodes` and :meth:`epsilon` for the logged metrics.

Nothing in the trainer names a particular learner: a new learner is a class here (or in
its own module) plus one entry of :data:`torchrl_falcon.trainers.registry.LEARNERS`.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase

from ..modules.env_adapter import EnvAdapter, ViewPolicy


class Learner:
    """Base class of the learners the trainer can drive.

    Args:
        env: the batched env (``batch_size=[B]``; one field per parallel run).
        config: the learner's config dataclass.
        seed: seed of the learner's own random generator(s).
    """

    #: collector steps per batch (1 = online learning, one env step per update).
    steps_per_batch: int = 1
    #: whether the acting policy applies an env's ``(group, "lookahead")`` aid values
    #: (``MinefieldEnv(lookahead=True)``); the trainer refuses the aid for a learner without it.
    supports_lookahead: bool = False

    def __init__(self, env: EnvBase, config, seed: int):
        self.env, self.config, self.seed = env, config, seed

    @property
    def policy(self) -> TensorDictModuleBase:
        raise NotImplementedError

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        """Learn from a collector batch ``[B, T]``; return scalar metrics."""
        raise NotImplementedError

    def end_trials(self, ended: torch.Tensor) -> None:
        """Per-trial hook: ``ended`` ``[B]`` marks the fields that just ended a trial."""

    def nodes(self) -> torch.Tensor | None:
        """Cognitive nodes per agent ``[B, K]``, or None for learners without nodes."""
        return None

    def epsilon(self) -> torch.Tensor | None:
        """Current exploration rate per agent ``[B, K]`` (or ``[B]``), or None."""
        return None

    def state_dict(self) -> dict:
        raise NotImplementedError

    def load_state_dict(self, state: dict) -> None:
        raise NotImplementedError


class _MaskedRandomPolicy(TensorDictModuleBase):
    """Uniform random allowed actions from its own generator (no learning)."""

    def __init__(self, num_actions: int, group: str, seed: int):
        super().__init__()
        self.num_actions, self.group = num_actions, group
        self.in_keys = [(group, "action_mask")]
        self.out_keys = [(group, "action")]
        self.generator = torch.Generator().manual_seed(seed)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        mask = tensordict.get((self.group, "action_mask"))
        keys = torch.rand(mask.shape, generator=self.generator).to(mask.device)
        tensordict.set((self.group, "action"), torch.where(mask, keys, -1.0).argmax(-1))
        return tensordict


@dataclass
class RandomConfig:
    """The random baseline has no parameters but the group it acts for."""

    group: str = "agents"


class RandomLearner(Learner):
    """Masked uniform random actions: the floor every learner must beat.

    Examples:
        >>> from torchrl_falcon.envs import MinefieldEnv
        >>> env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
        >>> learner = RandomLearner(env, RandomConfig(), seed=0)
        >>> td = learner.policy(env.reset())
        >>> td["agents", "action"].shape
        torch.Size([3, 2])
    """

    def __init__(self, env: EnvBase, config: RandomConfig, seed: int):
        super().__init__(env, config, seed)
        EnvAdapter.check_group(env, config.group)
        if EnvAdapter.native(env, config.group):
            self._random = _MaskedRandomPolicy(int(env.full_action_spec[config.group, "action"].n), config.group,
                                               seed)
            self._policy = self._random
        else:  # any other TorchRL env, through its TD-FALCON view
            adapter = EnvAdapter(env)
            self._random = _MaskedRandomPolicy(adapter.num_actions, "agents", seed)
            self._policy = ViewPolicy(adapter, self._random)

    @property
    def policy(self) -> TensorDictModuleBase:
        return self._policy

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        return {}

    def state_dict(self) -> dict:
        return {"generator": self._random.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self._random.generator.set_state(state["generator"])
