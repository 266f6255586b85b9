"""TD-FALCON CAT predators learn to capture: a small pursuit game, several fields as independent runs."""
from __future__ import annotations

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_falcon.envs import PursuitEnv
from torchrl_falcon.modules import TDFalconPolicy

from .test_td_falcon_learns import run_trials


def capture_rate(env, policy, trials: int, learn: bool, random: bool = False) -> float:
    """The share of captures over ``trials`` trials per field (the minefield test's loop)."""
    return run_trials(env, policy, trials, learn, random).mean().item()


def test_cat_team_learns_to_beat_a_random_team():
    """2 CAT predators on an 8x8 field, a capture = both next to the (stationary) prey.

    The paper's pursuit parameters except a faster ε decay (greedy after 100 of the 200
    training trials). Masked-random predators capture about 1 trial in 5 here (seed 0:
    0.21); the trained team, playing greedily, clearly more often (seed 0: 0.375; with
    320 trials each side the standard error of a rate is about 0.03). Most of its failures
    are time-outs (docs/results/pursuit.md, "What the variant needed").
    """
    torch.manual_seed(0)
    env = PursuitEnv(num_predators=2, size=8, state="cat", prey_policy="stationary", move_order="predators_first",
                     capture_neighbours=2, batch_size=[8], seed=0)
    policy = TDFalconPolicy.for_env(env, "pursuit", seed=0, epsilon_decay=0.006, complement_dims=())
    random = capture_rate(env, policy, 40, learn=False, random=True)
    capture_rate(env, policy, 200, learn=True)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = capture_rate(env, policy, 40, learn=False)
    assert random < 0.35, random
    assert greedy >= random + 0.1, (random, greedy)
