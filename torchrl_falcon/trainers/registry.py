"""Registries of envs and learners: adding one is one entry here.

Each entry pairs a config dataclass with what builds from it. The trial loop only ever
looks names up here.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Callable

from ..envs import MinefieldEnv, PursuitEnv
from ..envs.third_party import gym_env, pettingzoo_env, vmas_env
from .learner import RandomConfig, RandomLearner
from .metrics import minefield_trial_summary, pursuit_trial_summary, return_trial_summary
from .options import signature_config
from .q_learner import BPConfig, QLearner, RPROPConfig
from .td_falcon_learner import TDFalconLearner, TDFalconLearnerConfig


#: the env options of the trainer, derived from the env constructors (one declaration each)
MinefieldConfig = signature_config(MinefieldEnv, "MinefieldConfig", __name__)
PursuitConfig = signature_config(PursuitEnv, "PursuitConfig", __name__)
GymConfig = signature_config(gym_env, "GymConfig", __name__)
PettingZooConfig = signature_config(pettingzoo_env, "PettingZooConfig", __name__)
VmasConfig = signature_config(vmas_env, "VmasConfig", __name__)


@dataclass(frozen=True)
class EnvEntry:
    config: type
    cls: type
    #: ``final_td -> {metric: [n]}`` for the fields that ended a trial.
    summarize: Callable = minefield_trial_summary
    #: name of the per-agent group in the env's TensorDicts.
    group: str = "agents"
    #: whether checkpoints hold the env's state, so that a resumed run continues its
    #: interrupted trials bit-exactly (the project's envs); otherwise a resumed run starts
    #: new episodes, with the learner and the records restored.
    restores_env: bool = True

    def make(self, options, *, batch_size: int, seed: int, device: str):
        return self.cls(**dataclasses.asdict(options), batch_size=[batch_size], seed=seed, device=device)


@dataclass(frozen=True)
class LearnerEntry:
    config: type
    cls: Callable[..., Any]


ENVS: dict[str, EnvEntry] = {
    "minefield": EnvEntry(MinefieldConfig, MinefieldEnv),
    "pursuit": EnvEntry(PursuitConfig, PursuitEnv, summarize=pursuit_trial_summary),
    # any Gym / PettingZoo / VMAS task (env=gym:CartPole-v1): the episode's return per window
    "gym": EnvEntry(GymConfig, gym_env, summarize=return_trial_summary, restores_env=False),
    "pettingzoo": EnvEntry(PettingZooConfig, pettingzoo_env, summarize=return_trial_summary, restores_env=False),
    "vmas": EnvEntry(VmasConfig, vmas_env, summarize=return_trial_summary, restores_env=False),
}

LEARNERS: dict[str, LearnerEntry] = {
    "random": LearnerEntry(RandomConfig, RandomLearner),
    "td_falcon": LearnerEntry(TDFalconLearnerConfig, TDFalconLearner),
    "bp": LearnerEntry(BPConfig, QLearner),
    "rprop": LearnerEntry(RPROPConfig, QLearner),
}
