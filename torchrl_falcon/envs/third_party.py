"""Gym, PettingZoo and VMAS tasks as the trainer's envs (``env=gym:CartPole-v1``,
``env=pettingzoo:mpe2.simple_spread_v4``, ``env=vmas:balance``).

Each constructor builds the TorchRL env of ``batch_size[0]`` parallel runs (a ``SerialEnv`` of
Gym or PettingZoo envs; VMAS is batched itself), seeded with ``seed``, and appends TorchRL's
``StepCounter`` and ``RewardSum``, whose ``step_count`` and ``episode_reward`` the trainer's
return-based summary reads (:func:`~torchrl_falcon.trainers.metrics.return_trial_summary`). The
learners read any such env through :class:`~torchrl_falcon.modules.env_adapter.EnvAdapter`.
Each needs its optional extra (``pip install 'torchrl-falcon[gym]'``, ``[pettingzoo]``,
``[vmas]``); without it the constructor names the extra to install.
"""
from __future__ import annotations

import functools
import importlib

from torchrl.envs import Compose, RewardSum, SerialEnv, StepCounter, TransformedEnv


def _need(module: str, extra: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ValueError(f"this env needs the {module!r} package: pip install 'torchrl-falcon[{extra}]'") from None


def _finish(env, max_steps: int):
    reward_keys = list(env.reward_keys)
    return TransformedEnv(env, Compose(StepCounter(max_steps or None), RewardSum(in_keys=reward_keys)))


def _batch(batch_size) -> int:
    n = int(batch_size[0]) if len(batch_size) else 1
    if n < 1:
        raise ValueError(f"batch_size={list(batch_size)} must hold one int >= 1 (the parallel runs)")
    return n


def _make_gym(task: str, device: str):
    from torchrl.envs import GymEnv

    return GymEnv(task, device=device)


def gym_env(*, task: str = "CartPole-v1", max_steps: int = 0, batch_size=(1,), seed: int = 0,
            device: str = "cpu"):
    """``batch_size[0]`` copies of Gymnasium's ``task`` in a ``SerialEnv``.

    Args:
        task: a Gymnasium id (``"CartPole-v1"``, ``"Acrobot-v1"``, ``"MountainCar-v0"``, ...).
        max_steps: a time limit of TorchRL's ``StepCounter`` on top of the task's own (0: none).

    Examples:
        >>> env = gym_env(task="CartPole-v1", batch_size=[2], seed=0)
        >>> env.rollout(3)["next", "episode_reward"].shape
        torch.Size([2, 3, 1])
    """
    gym = _need("gymnasium", "gym")
    if task not in gym.envs.registry:
        raise ValueError(f"task={task!r} is not a registered Gymnasium id")
    env = SerialEnv(_batch(batch_size), functools.partial(_make_gym, task, device))
    env.set_seed(seed)
    return _finish(env, max_steps)


def _make_pettingzoo(module: str, max_cycles: int, device: str):
    from torchrl.envs import PettingZooWrapper

    factory = importlib.import_module(module).parallel_env
    # discrete actions and the episode length where the env takes them (PettingZoo's factories
    # take **kwargs, so the env's answer decides)
    options = {"continuous_actions": False, "max_cycles": max_cycles}
    for keep in (("continuous_actions", "max_cycles"), ("max_cycles",), ("continuous_actions",), ()):
        try:
            env = factory(**{k: options[k] for k in keep})
            break
        except TypeError:
            if not keep:
                raise
    return PettingZooWrapper(env, device=device)


def pettingzoo_env(*, task: str = "mpe2.simple_spread_v4", max_cycles: int = 25, batch_size=(1,), seed: int = 0,
                   device: str = "cpu"):
    """``batch_size[0]`` copies of a PettingZoo parallel env in a ``SerialEnv``.

    Args:
        task: the module whose ``parallel_env()`` builds the env (``"mpe2.simple_spread_v4"``;
            discrete actions are asked for where the env offers a choice).
        max_cycles: the env's episode length, where it takes one (MPE does).
    """
    _need("pettingzoo", "pettingzoo")
    try:
        importlib.import_module(task).parallel_env
    except (ImportError, AttributeError):
        raise ValueError(f"task={task!r} is not an importable module with a parallel_env() (e.g. "
                         f"'mpe2.simple_spread_v4', which needs pip install 'torchrl-falcon[pettingzoo]')") from None
    env = SerialEnv(_batch(batch_size), functools.partial(_make_pettingzoo, task, max_cycles, device))
    env.set_seed(seed)
    return _finish(env, 0)


def vmas_env(*, task: str = "balance", max_steps: int = 100, batch_size=(1,), seed: int = 0, device: str = "cpu"):
    """A VMAS scenario with discrete actions, its ``batch_size[0]`` parallel runs batched by VMAS.

    Args:
        task: a VMAS scenario name (``"balance"``, ``"navigation"``, ...).
        max_steps: the episode length.
    """
    _need("vmas", "vmas")
    from torchrl.envs import VmasEnv

    env = VmasEnv(task, num_envs=_batch(batch_size), continuous_actions=False, max_steps=max_steps,
                  device=device, seed=seed)
    return _finish(env, 0)
