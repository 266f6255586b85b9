"""The pursuit env's compiled CPU step and observation against its torch code, bit for bit."""
import itertools

import pytest
import torch

from torchrl_falcon.envs import PursuitEnv
from torchrl_falcon.envs.pursuit import COLLISION, SUCCESS

STATE = ("_pos", "_prey", "_occ", "_outcome", "_t", "_turn")


def _rollout(compiled: bool, steps: int, **kw):
    """Random masked play through ``step_and_maybe_reset``: the reset's output and every step's."""
    env = PursuitEnv(batch_size=[5], seed=3, **kw)
    assert env._compiled  # a CPU env runs the kernel
    env._compiled = compiled
    g = torch.Generator().manual_seed(4)
    td = env.reset()
    out, states = [td.clone()], []
    for _ in range(steps):
        mask = td["agents", "action_mask"]
        td.set(("agents", "action"), torch.where(mask, torch.rand(mask.shape, generator=g), -1.0).argmax(-1))
        nxt, td = env.step_and_maybe_reset(td)
        out.append(nxt.clone())
        out.append(td.clone())
        states.append([getattr(env, name).clone() for name in STATE])
    return out, states


VARIANTS = [dict(state="non_cooperative", bearing_rule="octant", distance_bins=4, swap_collision=True),
            dict(state="all_bearing", other_bearings=1, distance_bins=3, mask_occupied=True, reward="hybrid"),
            dict(state="all_bearing", vacated_prey_cell="free", prey_policy="random", timeout_reward="running"),
            dict(state="cat", cat_position="mean", prey_policy="stationary", prey_distance=True, capture_neighbours=1),
            dict(state="cat", cat_position="rounded", bearing_rule="octant", mask_occupied=True, distance_bins=2,
                 prey_pause=0.5, capture_neighbours=2, reward="individual")]


@pytest.mark.parametrize("order, predators, variant",
                         list(itertools.product(("simultaneous", "predators_first", "turns"), (2, 5),
                                                range(len(VARIANTS)))))
def test_compiled_step_equals_the_torch_code(order, predators, variant):
    kw = dict(VARIANTS[variant], move_order=order, num_predators=predators, size=6, max_steps=8)
    (a, sa), (b, sb) = _rollout(True, 80, **kw), _rollout(False, 80, **kw)
    for t, (x, y) in enumerate(zip(sa, sb)):
        for name, u, v in zip(STATE, x, y):
            assert torch.equal(u, v), (t, name)
    for x, y in zip(a, b):
        assert list(x.keys(True, True)) == list(y.keys(True, True))
        for key in x.keys(True, True):
            u, v = x.get(key), y.get(key)
            assert u.dtype == v.dtype and u.shape == v.shape and torch.equal(u, v), key
    outcomes = torch.stack([x["next", "outcome"] for x in b[1::2]])
    assert (outcomes != 0).any() and len(set(outcomes.flatten().tolist())) >= 2  # trials ended, more than one way
    if variant == 3:  # a stationary prey is caught
        assert (outcomes == SUCCESS).any()
    if predators == 5 and order != "turns":  # the crowded field: collisions occur
        assert (outcomes == COLLISION).any()
