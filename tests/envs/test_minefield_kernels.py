"""The minefield's compiled CPU step and observation against its torch code, bit for bit."""
import itertools

import pytest
import torch

from torchrl_falcon.envs import MinefieldEnv
from torchrl_falcon.envs.minefield import COLLISION, SUCCESS, TIMEOUT

STATE = ("_pos", "_heading", "_outcome", "_steps", "_t", "_turn", "_mines", "_target")


def _rollout(compiled: bool, steps: int, **kw):
    """Random masked play through ``step_and_maybe_reset``: every step's ``next`` and the state."""
    env = MinefieldEnv(batch_size=[6], seed=3, **kw)
    assert env._compiled  # a CPU env runs the kernels
    env._compiled = compiled
    g = torch.Generator().manual_seed(4)
    td, out, states = env.reset(), [], []
    for _ in range(steps):
        mask = td["agents", "action_mask"]
        td.set(("agents", "action"), torch.where(mask, torch.rand(mask.shape, generator=g), -1.0).argmax(-1))
        nxt, td = env.step_and_maybe_reset(td)
        out.append(nxt.clone())
        states.append([getattr(env, name).clone() for name in STATE])
    return torch.stack(out), states


def _same(a: torch.Tensor, b: torch.Tensor) -> bool:
    if a.dtype != b.dtype or a.shape != b.shape:
        return False
    return torch.equal(a.nan_to_num(-7.0), b.nan_to_num(-7.0)) if a.is_floating_point() else torch.equal(a, b)


VARIANTS = [dict(vehicle_sonar="vehicles", target_range=False, lookahead=False, bearing_rule="round",
                 reward_scheme="immediate", size=5, num_mines=4),
            dict(vehicle_sonar="vehicles_or_boundary", target_range=True, target_range_cap=2, lookahead=True,
                 bearing_rule="octant", reward_scheme="delayed", size=8, num_mines=6, initial_heading="target"),
            dict(vehicle_sonar="vehicles", target_range=True, lookahead=True, bearing_rule="round",
                 reward_scheme="immediate", size=7, num_mines=3)]


@pytest.mark.parametrize("order, swap, agents, variant",
                         list(itertools.product(("simultaneous", "sequential", "turns"), (False, True), (1, 4),
                                                range(len(VARIANTS)))))
def test_compiled_step_equals_the_torch_code(order, swap, agents, variant):
    kw = dict(VARIANTS[variant], move_order=order, swap_collision=swap, num_agents=agents, max_steps=10)
    (a, sa), (b, sb) = _rollout(True, 120, **kw), _rollout(False, 120, **kw)
    assert list(a.keys(True, True)) == list(b.keys(True, True))
    for key in a.keys(True, True):
        assert _same(a.get(key), b.get(key)), key
    for t, (x, y) in enumerate(zip(sa, sb)):
        for name, u, v in zip(STATE, x, y):
            assert torch.equal(u, v), (t, name)
    outcome = b["next", "agents", "outcome"]
    assert (outcome == SUCCESS).any() and (outcome == TIMEOUT).any()
    if agents > 1 and variant == 0:  # the crowded field: the collision rules are exercised
        assert (outcome == COLLISION).any()


def test_compiled_step_names_a_bad_action():
    env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
    td = env.reset()
    before = env._pos.clone()
    td.set(("agents", "action"), torch.tensor([[0, 1], [2, 5], [4, 4]]))
    with pytest.raises(ValueError, match=r"holds values in \[0, 5\]; valid actions are 0..4"):
        env.step(td)
    assert torch.equal(env._pos, before)  # nothing moved
