"""TD-FALCON behind the trainer's :class:`~torchrl_falcon.trainers.learner.Learner` interface."""
from __future__ import annotations

import dataclasses
import typing

import torch
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from ..modules import TDFalconPolicy
from ..modules.env_adapter import EnvAdapter
from ..modules.td_falcon_config import DELAYED_REWARD, ReadoutConfig, TDFalconConfig
from .options import option_type

_HINTS = typing.get_type_hints(TDFalconConfig)
_READOUT_HINTS = typing.get_type_hints(ReadoutConfig)
ReadoutLearnerConfig = dataclasses.make_dataclass(
    "ReadoutLearnerConfig",
    [(f.name, option_type(_READOUT_HINTS[f.name]) | None, None) for f in dataclasses.fields(ReadoutConfig)])
ReadoutLearnerConfig.__module__ = __name__
ReadoutLearnerConfig.__doc__ = """The ``readout`` section of :class:`TDFalconLearnerConfig`: every field of
    :class:`~torchrl_falcon.modules.td_falcon_config.ReadoutConfig` (declared there, with its meaning),
    each None here: a field left at None keeps the parameter set's value."""

TDFalconLearnerConfig = dataclasses.make_dataclass(
    "TDFalconLearnerConfig",
    [("params", str, "paper"), ("group", str, "agents"), ("complement_dims", str, "minefield"),
     ("initial_capacity", int, 64)]
    + [(f.name, option_type(_HINTS[f.name]) | None, None) for f in dataclasses.fields(TDFalconConfig)
       if f.name != "readout"]
    + [("readout", ReadoutLearnerConfig, dataclasses.field(default_factory=ReadoutLearnerConfig))])
TDFalconLearnerConfig.__module__ = __name__  # where pickle (spawned sweep workers) finds it
TDFalconLearnerConfig.__doc__ = """Options of :class:`~torchrl_falcon.modules.TDFalconPolicy`: ``params``, ``group``,
    ``complement_dims``, ``initial_capacity``, then every field of
    :class:`~torchrl_falcon.modules.TDFalconConfig` (declared there, with its meaning), each None here,
    and its ``readout`` options as a section of their own (:class:`ReadoutLearnerConfig`:
    ``learner.readout.part_vigilance=...`` on the command line, ``[learner.readout]`` in a
    config file).

    ``params`` names a parameter set (``"paper"``, ``"pursuit"``, ``"lab"``, ``"best"``, see
    :data:`~torchrl_falcon.modules.FALCON_CONFIGS`); every other field left at None takes that
    set's value, and a value given here overrides it. On an env with
    ``reward_scheme="delayed"`` the set's delayed-reward form
    (:data:`~torchrl_falcon.modules.td_falcon_config.DELAYED_REWARD`: the TD target with γ 0.9
    for the lab-based sets) fills the fields left at None first.
    ``complement_dims`` is ``"minefield"`` (complement-code the minefield sonars; on any env
    other than the project's, the default leaves the choice to the env's adapter, which codes its scaled dims),
    ``"none"`` (the pursuit state of Table II is complement-coded by the env already) or
    comma-separated observation indices. ``readout.part_vigilance`` is ``"part:rho,part:rho"``
    (e.g. ``"mine_sonar:0.9"``; a part may be ``name[i]``, one dim, or ``name[*]``, each dim
    apart), or ``"none"``; ``readout.prefer`` is written the same way. ``readout.fallback_keep``
    is comma-separated part names (``"mine_sonar[@],vehicle_sonar[@]"``) or ``"none"``.

    Examples:
        >>> TDFalconLearnerConfig(params="lab", td_discount=0.9).td_discount
        0.9
        >>> [f.name for f in dataclasses.fields(TDFalconLearnerConfig)][:6]
        ['params', 'group', 'complement_dims', 'initial_capacity', 'alpha', 'beta']
        >>> TDFalconLearnerConfig(readout=ReadoutLearnerConfig(tie_break="upper")).readout.tie_break
        'upper'
    """


#: the fields of TDFalconLearnerConfig that override TDFalconConfig (the readout apart).
OVERRIDES = tuple(f.name for f in dataclasses.fields(TDFalconConfig) if f.name != "readout")


def _part_vigilance(value: str, field: str = "readout.part_vigilance") -> tuple[tuple[str, float], ...]:
    """``"mine_sonar:0.9,vehicle_sonar:0.9"`` -> ``(("mine_sonar", 0.9), ("vehicle_sonar", 0.9))``."""
    if value in ("none", ""):
        return ()
    out = []
    for item in value.split(","):
        name, _, rho = item.strip().partition(":")
        try:
            out.append((name.strip(), float(rho)))
        except ValueError:
            out.append(None)
        if out[-1] is None or not out[-1][0]:
            raise ValueError(f"learner.{field}={value!r} must be 'none' or comma-separated 'part:rho' items "
                             f"(e.g. 'mine_sonar:0.9'); {item!r} is not one")
    return tuple(out)


def _complement_dims(value: str):
    if value in ("minefield",):
        return value
    if value in ("none", ""):
        return ()
    try:
        return tuple(int(v) for v in value.split(","))
    except ValueError:
        raise ValueError(f"learner.complement_dims={value!r} must be 'minefield', 'none' or comma-separated "
                         f"observation indices") from None


class TDFalconLearner:
    """Online TD-FALCON: one env step per batch, one resonance update per step.

    Examples:
        >>> from torchrl_falcon.envs import MinefieldEnv
        >>> env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
        >>> learner = TDFalconLearner(env, TDFalconLearnerConfig(params="lab"), seed=0)
        >>> learner.nodes().shape
        torch.Size([3, 2])
    """

    steps_per_batch = 1
    supports_lookahead = True

    def __init__(self, env: EnvBase, config: TDFalconLearnerConfig, seed: int):
        self.env, self.config, self.seed = env, config, seed
        EnvAdapter.check_group(env, config.group)
        overrides = {name: getattr(config, name) for name in OVERRIDES if getattr(config, name) is not None}
        if getattr(env, "reward_scheme", None) == "delayed":  # the set's delayed-reward form
            overrides = {**DELAYED_REWARD.get(config.params, {}), **overrides}
        given = ReadoutLearnerConfig(**config.readout) if isinstance(config.readout, dict) else config.readout
        readout = {f.name: getattr(given, f.name) for f in dataclasses.fields(ReadoutConfig)
                   if getattr(given, f.name) is not None}
        for field in ("part_vigilance", "prefer"):
            if field in readout:
                readout[field] = _part_vigilance(readout[field], f"readout.{field}")
        if "fallback_keep" in readout:
            value = readout["fallback_keep"]
            readout["fallback_keep"] = () if value in ("none", "") else tuple(v.strip() for v in value.split(","))
        if readout:
            overrides["readout"] = readout
        if config.complement_dims != "minefield" or EnvAdapter.native(env, config.group):
            overrides["complement_dims"] = _complement_dims(config.complement_dims)
        self._policy = TDFalconPolicy.for_env(
            env, config.params, group=config.group, seed=seed, initial_capacity=config.initial_capacity,
            device=env.device, **overrides)
        adapter = self._policy.adapter
        self._shape = env.full_observation_spec[config.group, "observation"].shape[:-1] if adapter is None else \
            torch.Size([adapter.num_fields, adapter.num_agents])

    @property
    def policy(self) -> TDFalconPolicy:
        return self._policy

    def update(self, batch: TensorDictBase) -> dict[str, float]:
        m = self._policy.update(batch)
        return {"td_error": float(m["td_error"]), "new_node_fraction": float(m["new_node_fraction"])}

    def end_trials(self, ended: torch.Tensor) -> None:
        # TDFalconPolicy.update already decays ε for every field whose trial ended in the batch.
        return None

    def nodes(self) -> torch.Tensor:
        return self._policy.net.num_committed.reshape(self._shape)

    def epsilon(self) -> torch.Tensor:
        return self._policy.epsilon.reshape(self._shape)

    def state_dict(self) -> dict:
        # the policy's state_dict holds its exploration generators too (bit-exact resume)
        return {"policy": self._policy.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self._policy.load_state_dict(state["policy"])
