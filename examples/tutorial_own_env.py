"""Tutorial: TD-FALCON on your own TorchRL env, in about 60 lines.

``CorridorEnv`` is a plain TorchRL ``EnvBase``: an agent walks a corridor of ``length`` cells
(its observation is its position, a ``Bounded`` scalar; its actions are left and right) and
earns 1 only at the far end, within ``2 * length`` steps. The reward comes once, at the end,
so the learner must bootstrap (TD-FALCON's ``generic`` set has γ = 0.9).
:meth:`TDFalconPolicy.for_env` reads the specs through ``EnvAdapter``; a TorchRL
``Collector`` feeds ``policy.update``. The script prints a markdown table of the greedy
success before and after training, against a random policy.

Usage::

    python examples/tutorial_own_env.py            # 8 corridors of 10 cells, 4,000 steps each
    python examples/tutorial_own_env.py --tiny     # a few seconds
"""
from __future__ import annotations

import argparse

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_falcon.modules import TDFalconPolicy


class CorridorEnv(EnvBase):
    """``batch_size[0]`` corridors of ``length`` cells; action 0 steps left, 1 steps right."""

    def __init__(self, length: int = 10, batch_size=(8,), seed: int = 0):
        super().__init__(batch_size=torch.Size(batch_size))
        self.length = length
        B = self.batch_size
        self.observation_spec = Composite(observation=Bounded(0.0, float(length - 1), B + (1,)), shape=B)
        self.action_spec = Categorical(2, B)
        self.reward_spec = Unbounded(B + (1,))
        self.generator = torch.Generator().manual_seed(seed)

    def _reset(self, tensordict=None):
        reset = None if tensordict is None else tensordict.get("_reset", None)
        fresh = torch.zeros(self.batch_size + (1,))
        if reset is None or not hasattr(self, "_pos"):
            self._pos, self._t = fresh.clone(), fresh.clone()
        else:  # only the finished corridors start again
            self._pos = torch.where(reset, fresh, self._pos)
            self._t = torch.where(reset, fresh, self._t)
        done = torch.zeros(self.batch_size + (1,), dtype=torch.bool)
        return TensorDict(observation=self._pos.clone(), done=done, terminated=done.clone(), batch_size=self.batch_size)

    def _step(self, tensordict):
        move = tensordict["action"].unsqueeze(-1).float() * 2 - 1
        self._pos = (self._pos + move).clamp(0, self.length - 1)
        self._t = self._t + 1
        arrived = self._pos == self.length - 1
        done = arrived | (self._t >= 2 * self.length)
        return TensorDict(observation=self._pos.clone(), reward=arrived.float(), done=done, terminated=arrived,
                          batch_size=self.batch_size)

    def _set_seed(self, seed):
        self.generator.manual_seed(seed or 0)


def greedy_success(env: CorridorEnv, policy) -> float:
    """The share of corridors whose first episode under ``policy`` reaches the end."""
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(2 * env.length, policy, break_when_all_done=True, break_when_any_done=False)
    return float(rollout["next", "reward"].amax(1).mean())


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--length", type=int, default=10)
    p.add_argument("--corridors", type=int, default=8, help="the env's batch: one network each")
    p.add_argument("--steps", type=int, default=4000, help="env steps per corridor")
    p.add_argument("--tiny", action="store_true")
    args = p.parse_args(argv)
    if args.tiny:
        args.length, args.steps = 5, 300
    torch.manual_seed(0)
    env = CorridorEnv(args.length, batch_size=(args.corridors,))
    policy = TDFalconPolicy.for_env(env, seed=0)         # EnvAdapter + the "generic" set
    before = greedy_success(env, policy)
    collector = Collector(env, policy, frames_per_batch=args.corridors, total_frames=args.corridors * args.steps,
                          auto_register_policy_transforms=False)
    for batch in collector:                            # [corridors, 1]: one step of each
        policy.update(batch)
    collector.shutdown()
    after = greedy_success(env, policy)

    def random_policy(td):
        td["action"] = torch.randint(0, 2, env.batch_size, generator=env.generator)
        return td

    chance = float(env.rollout(2 * env.length, random_policy, break_when_any_done=False)["next", "reward"]
                   .amax(1).mean())
    print(f"CorridorEnv(length={args.length}), {args.corridors} corridors, {args.steps:,} steps each")
    print("| policy | reaches the end |\n|---|---:|")
    print(f"| TD-FALCON before training (greedy) | {before:.2f} |")
    print(f"| TD-FALCON after training (greedy) | {after:.2f} |")
    print(f"| random | {chance:.2f} |")
    print(f"nodes per corridor: {policy.net.num_committed.tolist()}")


if __name__ == "__main__":
    main()
