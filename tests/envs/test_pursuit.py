"""Behaviour of PursuitEnv, each rule on a hand-built layout where possible."""
from __future__ import annotations

import doctest
import itertools

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv, check_env_specs

import torchrl_falcon.envs.prey as prey_module
import torchrl_falcon.envs.pursuit as pursuit_module
from torchrl_falcon.envs import PREY_POLICIES, EscapePrey, PursuitEnv, rollout_gif
from torchrl_falcon.envs.prey import MOVES, STAY
from torchrl_falcon.envs.pursuit import ACTIVE, COLLISION, ESCAPE, OUTCOMES, STATES, SUCCESS, TIMEOUT

N, NE, E, SE, S, SW, W, NW = range(8)
# a ring of 8 predators two cells around (3, 3), and the move that takes each next to it
RING = [[1, 1], [1, 3], [1, 5], [3, 5], [5, 5], [5, 3], [5, 1], [3, 1]]
CLOSE_IN = [SE, S, SW, W, NW, N, NE, E]


def layout(env, predators, prey):
    """Reset the one field of ``env`` from plain lists."""
    return env.reset_from_layout(predators=torch.tensor([predators]), prey=torch.tensor([prey]))


def step(env, td, actions):
    td = td.clone()
    td["agents", "action"] = torch.tensor([actions])
    return env.step(td)["next"]


def onehot(i, n=8):
    return torch.nn.functional.one_hot(torch.tensor(i), n).float()


@pytest.mark.parametrize("state", STATES)
@pytest.mark.parametrize("K", [2, 8])
@pytest.mark.parametrize("B", [1, 8])
def test_check_env_specs(B, K, state):
    env = PursuitEnv(num_predators=K, state=state, batch_size=[B], seed=0)
    check_env_specs(env, seed=0, break_when_any_done="both")


@pytest.mark.parametrize("options", [
    dict(prey_policy="random"), dict(prey_policy="stationary"), dict(move_order="predators_first"),
    dict(swap_collision=True), dict(bearing_rule="octant"), dict(cat_position="mean", state="cat"),
    dict(other_bearings=3, state="all_bearing"), dict(predator_start="random", prey_start="random"),
    dict(vacated_prey_cell="free"), dict(move_order="turns"), dict(move_order="turns", state="all_bearing"),
])
def test_check_env_specs_options(options):
    check_env_specs(PursuitEnv(batch_size=[8], seed=0, **options), break_when_any_done="both")


def test_observation_layout():
    dims = {"non_cooperative": 26, "all_bearing": 16 + 8 + 56, "cat": 33}
    for state, parts in (("non_cooperative", ["prey_distance", "sonar", "prey_bearing"]),
                         ("all_bearing", ["sonar", "prey_bearing", "other_bearings"]),
                         ("cat", ["sonar", "prey_bearing", "cat_bearing"])):
        td = PursuitEnv(state=state, batch_size=[2], seed=0).reset()["agents"]
        assert torch.equal(td["observation"], torch.cat([td[p] for p in parts], -1))
        assert td["observation"].shape == (2, 8, dims[state])
    env = PursuitEnv(state="all_bearing", other_bearings=3)
    assert env.reset()["agents", "observation"].shape == (1, 8, 48)  # Table II's 24 + 24


def test_start_layout():
    env = PursuitEnv(batch_size=[256], seed=1)
    env.reset()
    assert ((env._prey >= 7) & (env._prey <= 8)).all()  # the 4 central cells of a 16x16 field
    assert len({tuple(c) for c in env._prey.tolist()}) == 4
    on_edge = ((env._pos == 0) | (env._pos == 15)).any(-1)
    assert on_edge.all()
    # spread: consecutive predators 7 or 8 perimeter cells apart (60 cells / 8)
    where = (env._pos[:, :, None] == env._board.perimeter[None, None]).all(-1).float().argmax(-1)
    assert set(((where.roll(-1, 1) - where) % 60).flatten().tolist()) == {7, 8}
    assert env._board.perimeter.unique(dim=0).shape[0] == 60
    odd = PursuitEnv(size=9, num_predators=4, batch_size=[16], seed=0)
    odd.reset()
    assert (odd._prey == 4).all()
    rnd = PursuitEnv(predator_start="random", prey_start="random", batch_size=[128], seed=0)
    rnd.reset()
    assert ((rnd._pos == 0) | (rnd._pos == 15)).any(-1).all()
    flat = rnd._pos[..., 0] * 16 + rnd._pos[..., 1]
    assert (flat.sort(-1).values.diff(dim=-1) > 0).all()
    assert ((rnd._prey >= 1) & (rnd._prey <= 14)).all() and len({tuple(c) for c in rnd._prey.tolist()}) > 20


def test_capture_when_surrounded():
    env = PursuitEnv(num_predators=8, size=7, state="cat", prey_policy="stationary")
    td = layout(env, RING, [3, 3])
    out = step(env, td, CLOSE_IN)
    assert out["outcome"].item() == SUCCESS and out["terminated"].item() and not out["truncated"].item()
    assert (out["agents", "reward"] == 1.0).all() and out["agents", "success"].all()
    assert (out["agents", "outcome"] == SUCCESS).all() and not out["agents", "mask"].any()
    assert out["agents", "cat_bearing"][0, 0].argmax().item() == 8  # the CAT is on the prey
    # an escaping prey that reacts to the predators has nowhere to go: still a capture
    env = PursuitEnv(num_predators=8, size=7, move_order="predators_first")
    out = step(env, layout(env, RING, [3, 3]), CLOSE_IN)
    assert out["outcome"].item() == SUCCESS and env._prey[0].tolist() == [3, 3]


def test_no_capture_with_one_free_neighbour():
    env = PursuitEnv(num_predators=8, size=7, prey_policy="stationary")
    out = step(env, layout(env, RING, [3, 3]), [STAY] + CLOSE_IN[1:])
    assert out["outcome"].item() == ACTIVE and not out["done"].any() and out["agents", "mask"].all()
    d = torch.tensor([2.0] + [1.0] * 7)
    assert torch.allclose(out["agents", "reward"][0, :, 0], 1 / (1 + d))
    # the escaping prey slips out through the gap at (2, 2)
    env = PursuitEnv(num_predators=8, size=7, move_order="predators_first")
    out = step(env, layout(env, RING, [3, 3]), [STAY] + CLOSE_IN[1:])
    assert env._prey[0].tolist() == [2, 2] and out["outcome"].item() == ACTIVE


def test_capture_neighbours_option():
    """``capture_neighbours=n``: n predators next to the prey are a capture; n - 1 are not."""
    two = [[2, 3], [4, 3], [0, 0]]  # N and S of the prey at (3, 3), one far away
    for n, expected in ((2, SUCCESS), (3, ACTIVE)):
        env = PursuitEnv(num_predators=3, size=7, prey_policy="stationary", capture_neighbours=n)
        out = step(env, layout(env, two, [3, 3]), [STAY, STAY, STAY])
        assert out["outcome"].item() == expected
        assert (out["agents", "reward"] == 1.0).all() == (expected == SUCCESS)
    # the default is the paper's: 7 of 8 neighbours held is no capture
    env = PursuitEnv(num_predators=8, size=7, prey_policy="stationary")
    assert env.capture_neighbours == 8
    env = PursuitEnv(num_predators=8, size=7, prey_policy="stationary", capture_neighbours=7)
    out = step(env, layout(env, RING, [3, 3]), [STAY] + CLOSE_IN[1:])
    assert out["outcome"].item() == SUCCESS


@pytest.mark.parametrize("state", ["all_bearing", "cat"])
def test_prey_distance_option(state):
    """``prey_distance=True`` puts ``D = (1/(1+d), 1 - 1/(1+d))`` in front of the state and changes nothing else."""
    plain = PursuitEnv(num_predators=3, size=7, state=state, prey_policy="stationary")
    with_d = PursuitEnv(num_predators=3, size=7, state=state, prey_policy="stationary", prey_distance=True)
    assert with_d.observation_dim == plain.observation_dim + 2
    predators = [[0, 0], [1, 3], [6, 6]]  # Chebyshev distances 3, 2 and 3 to the prey at (3, 3)
    a, b = layout(plain, predators, [3, 3]), layout(with_d, predators, [3, 3])
    d = torch.tensor([3.0, 2.0, 3.0])
    expect = torch.stack((1 / (1 + d), 1 - 1 / (1 + d)), -1)
    assert torch.allclose(b["agents", "prey_distance"][0], expect)
    assert torch.equal(b["agents", "observation"][..., :2], b["agents", "prey_distance"])
    assert torch.equal(b["agents", "observation"][..., 2:], a["agents", "observation"])
    a, b = step(plain, a, [SE, STAY, NW]), step(with_d, b, [SE, STAY, NW])
    assert torch.equal(a["agents", "reward"], b["agents", "reward"])
    d = torch.tensor([2.0, 2.0, 2.0])
    assert torch.allclose(b["agents", "prey_distance"][0, :, 0], 1 / (1 + d))
    check_env_specs(with_d)
    with pytest.raises(ValueError, match="prey_distance"):
        PursuitEnv(state="non_cooperative", prey_distance=True)
    with pytest.raises(ValueError, match="prey_distance"):
        PursuitEnv(state="cat", prey_distance=1)


@pytest.mark.parametrize("state", STATES)
def test_distance_bins_option(state):
    """``distance_bins=n`` appends the one-hot of ``min(d, n)`` and changes nothing else."""
    plain = PursuitEnv(num_predators=3, size=7, state=state, prey_policy="stationary")
    with_bins = PursuitEnv(num_predators=3, size=7, state=state, prey_policy="stationary", distance_bins=3)
    assert with_bins.observation_dim == plain.observation_dim + 3
    predators = [[0, 0], [2, 3], [3, 4]]  # Chebyshev distances 3, 1 and 1 to the prey at (3, 3)
    a, b = layout(plain, predators, [3, 3]), layout(with_bins, predators, [3, 3])
    expect = torch.tensor([[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    assert torch.equal(b["agents", "distance_bins"][0], expect)
    assert torch.equal(b["agents", "observation"][..., -3:], b["agents", "distance_bins"])
    assert torch.equal(b["agents", "observation"][..., :-3], a["agents", "observation"])
    a, b = step(plain, a, [SE, STAY, STAY]), step(with_bins, b, [SE, STAY, STAY])  # predator 0 to (1, 1): d = 2
    assert torch.equal(a["agents", "reward"], b["agents", "reward"])
    assert torch.equal(b["agents", "distance_bins"][0, 0], torch.tensor([0.0, 1.0, 0.0]))
    check_env_specs(with_bins)
    for bad in (1, 7, True, 2.0):
        with pytest.raises(ValueError, match="distance_bins"):
            PursuitEnv(state=state, size=7, num_predators=3, distance_bins=bad)


def test_mask_occupied_masks_exactly_the_sonar_predators():
    """``mask_occupied=True`` masks the moves onto the cells the sonar shows taken (never STAY),
    leaves everything else as it was, and under turns masked-random play never collides."""
    predators = [[2, 2], [2, 3], [3, 2], [5, 5]]
    plain = PursuitEnv(num_predators=4, size=7, state="cat", prey_policy="stationary")
    masked = PursuitEnv(num_predators=4, size=7, state="cat", prey_policy="stationary", mask_occupied=True)
    a, b = layout(plain, predators, [4, 4]), layout(masked, predators, [4, 4])
    sonar = b["agents", "sonar"][0, :, :STAY].bool()  # [K, 8]: a predator on the neighbour cell
    assert sonar.any(-1).tolist() == [True, True, True, False]
    assert torch.equal(b["agents", "observation"], a["agents", "observation"])
    expect = a["agents", "action_mask"][0].clone()
    expect[:, :STAY] &= ~sonar
    assert torch.equal(b["agents", "action_mask"][0], expect)
    assert b["agents", "action_mask"][0, :, STAY].all()
    check_env_specs(masked)
    with pytest.raises(ValueError, match="mask_occupied"):
        PursuitEnv(mask_occupied=1)

    env = PursuitEnv(num_predators=8, size=8, state="cat", prey_policy="random", move_order="turns",
                     mask_occupied=True, batch_size=[16], seed=0)
    gen = torch.Generator().manual_seed(0)

    def masked_random(td):
        mask = td["agents", "action_mask"]
        act = torch.multinomial(mask.flatten(0, 1).float(), 1, generator=gen).view(mask.shape[:2])
        return td.set(("agents", "action"), act)

    outcomes = env.rollout(400, policy=masked_random, break_when_any_done=False)["next", "outcome"]
    assert (outcomes != ACTIVE).sum() >= 16  # many trials ended, and none of them in a collision
    assert not (outcomes == COLLISION).any()


@pytest.mark.parametrize("state", STATES)
def test_collision_fails_the_team(state):
    env = PursuitEnv(num_predators=3, size=7, state=state, prey_policy="stationary")
    td = layout(env, [[0, 0], [0, 2], [5, 5]], [3, 3])
    out = step(env, td, [E, W, STAY])  # both step onto (0, 1)
    assert out["outcome"].item() == COLLISION and out["terminated"].item()
    assert (out["agents", "reward"] == 0).all() and out["agents", "done"].all()
    # stepping onto a predator that stays put collides too
    out = step(env, layout(env, [[0, 0], [0, 1], [5, 5]], [3, 3]), [E, STAY, STAY])
    assert out["outcome"].item() == COLLISION


def test_turns_one_predator_per_step_then_the_prey():
    class East:  # a prey that always steps east
        def __call__(self, prey, predators, legal, generator):
            return torch.full(prey.shape[:1], E)
    env = PursuitEnv(num_predators=3, size=9, prey_policy=East(), move_order="turns", max_steps=2)
    td = layout(env, [[0, 0], [0, 2], [8, 8]], [4, 3])
    assert td["agents", "mask"][0].tolist() == [True, False, False]
    out = step(env, td, [E, E, E])  # predator 0 moves to (0, 1); nobody else moves
    assert env._pos[0].tolist() == [[0, 1], [0, 2], [8, 8]] and env._prey[0].tolist() == [4, 3]
    assert out["agents", "mask"][0].tolist() == [False, True, False] and out["outcome"].item() == ACTIVE
    r = out["agents", "reward"][0, :, 0]
    assert r[0] > 0 and (r[1:] == 0).all()  # the mover's hybrid reward only
    assert out["agents", "sonar"][0, 1, W].item() == 1.0  # predator 1 senses 0 to its west
    out = step(env, out, [W, STAY, W])  # predator 1 stays; mask keeps the others' actions out
    assert env._pos[0, 0].tolist() == [0, 1] and out["step_count"].item() == 0
    out = step(env, out, [W, W, W])  # predator 2, the last of the round; then the prey moves east
    assert env._pos[0, 2].tolist() == [8, 7] and env._prey[0].tolist() == [4, 4]
    assert out["step_count"].item() == 1 and out["agents", "mask"][0].tolist() == [True, False, False]
    out = step(env, out, [E, E, E])  # predator 0 steps into predator 1: the team fails
    assert out["outcome"].item() == COLLISION and out["done"].item()
    assert (out["agents", "reward"] == 0).all()


def test_swap_collision_option():
    pair = ([[0, 0], [0, 1], [5, 5]], [3, 3])
    for swap, expected in ((False, ACTIVE), (True, COLLISION)):
        env = PursuitEnv(num_predators=3, size=7, prey_policy="stationary", swap_collision=swap)
        out = step(env, layout(env, *pair), [E, W, STAY])
        assert out["outcome"].item() == expected


def test_escape_to_the_edge_fails():
    env = PursuitEnv(num_predators=2, size=7)
    out = step(env, layout(env, [[5, 1], [5, 5]], [1, 3]), [STAY, STAY])
    assert env._prey[0, 0].item() == 0  # N, NE and NW tie at a total distance of 10, all on the edge
    assert out["outcome"].item() == ESCAPE and out["terminated"].item()
    assert (out["agents", "reward"] == 0).all() and (out["agents", "outcome"] == ESCAPE).all()


def test_timeout_truncates_with_zero_reward():
    env = PursuitEnv(num_predators=2, size=7, max_steps=3, prey_policy="stationary")
    td = layout(env, [[0, 0], [6, 6]], [3, 3])
    for t in range(1, 4):
        td = step(env, td, [STAY, STAY])
        assert td["step_count"].item() == t
    assert td["outcome"].item() == TIMEOUT and td["truncated"].item() and not td["terminated"].item()
    assert (td["agents", "reward"] == 0).all() and td["agents", "truncated"].all()


@pytest.mark.parametrize("move_order", ["simultaneous", "turns"])
def test_timeout_reward_running_pays_the_time_out_step(move_order):
    """``timeout_reward="running"`` pays the time-out step's movers the running reward
    (1/(1+d)); the default pays them 0. Under turns only the last predator moves then."""
    rewards = {}
    for timeout_reward in ("zero", "running"):
        env = PursuitEnv(num_predators=2, size=7, max_steps=2, prey_policy="stationary", move_order=move_order,
                         timeout_reward=timeout_reward)
        td = layout(env, [[0, 0], [6, 6]], [3, 3])
        steps = 2 * (2 if move_order == "turns" else 1)
        for _ in range(steps):
            td = step(env, td, [STAY, STAY])
        assert td["outcome"].item() == TIMEOUT and td["truncated"].item()
        rewards[timeout_reward] = td["agents", "reward"][0, :, 0].tolist()
    assert rewards["zero"] == [0.0, 0.0]
    assert rewards["running"] == ([0.25, 0.25] if move_order == "simultaneous" else [0.0, 0.25])  # d = 3
    with pytest.raises(ValueError, match="timeout_reward='none'"):
        PursuitEnv(timeout_reward="none")


def test_escape_move_maximizes_total_distance():
    env = PursuitEnv(num_predators=3, size=8)
    step(env, layout(env, [[2, 2], [2, 3], [3, 2]], [3, 3]), [STAY] * 3)
    assert env._prey[0].tolist() == [4, 4]  # SE: total 6, the unique maximum
    # brute force over random layouts: the chosen cell is legal and has the best total
    env = PursuitEnv(num_predators=4, size=10, predator_start="random", prey_start="random",
                     batch_size=[64], seed=3)
    td = env.reset()
    before_prey, before_pos = env._prey.clone(), env._pos.clone()
    env.step(td.set(("agents", "action"), torch.full((64, 4), STAY)))
    for b in range(64):
        preds = [tuple(p) for p in before_pos[b].tolist()]
        totals = {}
        for dr, dc in MOVES.tolist():
            cell = (before_prey[b, 0].item() + dr, before_prey[b, 1].item() + dc)
            if 0 <= cell[0] < 10 and 0 <= cell[1] < 10 and cell not in preds:
                totals[cell] = sum(max(abs(cell[0] - r), abs(cell[1] - c)) for r, c in preds)
        assert totals[tuple(env._prey[b].tolist())] == max(totals.values())


def test_escape_tie_breaks():
    prey, preds = torch.tensor([[5, 5]] * 200), torch.tensor([[[5, 3]]] * 200)
    legal = torch.ones(200, 9, dtype=torch.bool)
    assert (EscapePrey("first")(prey, preds, legal, torch.Generator()) == NE).all()  # NE, E, SE tie at 3
    g = torch.Generator().manual_seed(0)
    picks = EscapePrey("random")(prey, preds, legal, g)
    assert set(picks.tolist()) == {NE, E, SE}
    legal[:, E] = False
    assert E not in EscapePrey("random")(prey, preds, legal, g).tolist()


def test_prey_never_enters_a_predator_or_leaves_the_field():
    for name in PREY_POLICIES:
        env = PursuitEnv(num_predators=8, size=6, prey_policy=name, batch_size=[32], seed=0)
        td = env.reset()
        for _ in range(10):
            td = env.step_and_maybe_reset(env.rand_action(td))[1]
            assert ((env._prey >= 0) & (env._prey < 6)).all()
            assert not (env._pos == env._prey[:, None]).all(-1).any()
            assert torch.equal(td["agents", "mask"][:, 0], td["outcome"][:, 0] == ACTIVE)


def test_cat_bearing_and_distance():
    env = PursuitEnv(num_predators=2, size=6, state="cat", prey_policy="stationary")
    td = layout(env, [[1, 1], [1, 3]], [3, 2])  # CAT (1, 2), prey due south, d^c = 2
    assert torch.equal(td["agents", "cat_bearing"][0], onehot(S, 9).expand(2, 9))
    out = step(env, td, [STAY, STAY])
    assert torch.allclose(out["agents", "reward"][0, :, 0], torch.full((2,), 1 / (3 * 3)))
    td = layout(env, [[2, 1], [2, 3]], [2, 2])
    assert td["agents", "cat_bearing"][0, 1].argmax().item() == 8
    # mean (1, 1.5): rounded half up to (1, 2) -> S; exact -> offset (1, 0.5) -> SE
    td = layout(env, [[1, 1], [1, 2]], [2, 2])
    assert td["agents", "cat_bearing"][0, 0].argmax().item() == S
    exact = PursuitEnv(num_predators=2, size=6, state="cat", cat_position="mean", prey_policy="stationary")
    td = layout(exact, [[1, 1], [1, 2]], [2, 2])
    assert td["agents", "cat_bearing"][0, 0].argmax().item() == SE
    assert exact._board.cat(exact._pos, exact._prey)[1].item() == 1.0
    td = layout(exact, [[1, 1], [1, 4]], [3, 2])  # mean (1, 2.5): d^c = 2 either way, never "on"
    assert exact._board.cat(exact._pos, exact._prey)[1].item() == 2.0 and td["agents", "cat_bearing"][0, 0].argmax().item() != 8


def test_sonar_complement_coding():
    env = PursuitEnv(num_predators=3, size=6)
    td = layout(env, [[2, 2], [1, 2], [3, 3]], [2, 3])  # the prey east of predator 0 is not seen
    sonar = td["agents", "sonar"][0]
    expected = torch.zeros(3, 8)
    expected[0, N] = expected[0, SE] = expected[1, S] = expected[2, NW] = 1
    assert torch.equal(sonar[:, :8], expected) and torch.equal(sonar[:, 8:], 1 - expected)


def test_prey_and_other_bearings():
    env = PursuitEnv(num_predators=3, size=7, state="all_bearing")
    td = layout(env, [[1, 1], [1, 5], [5, 3]], [3, 3])
    b = {0: onehot(SE), 1: onehot(SW), 2: onehot(N)}
    assert torch.equal(td["agents", "prey_bearing"][0], torch.stack([b[0], b[1], b[2]]))
    others = td["agents", "other_bearings"][0]
    for i, js in ((0, (1, 2)), (1, (0, 2)), (2, (0, 1))):
        assert torch.equal(others[i], torch.cat([b[j] for j in js]))
    near = PursuitEnv(num_predators=3, size=7, state="all_bearing", other_bearings=1)
    td = layout(near, [[1, 1], [1, 5], [4, 1]], [3, 3])
    # 0 -> 2 is 3 away, 0 -> 1 is 4; 1 -> 0 and 1 -> 2 are both 4 (tie: lower index 0); 2 -> 0 is 3
    bear = td["agents", "prey_bearing"][0]
    assert torch.equal(td["agents", "other_bearings"][0], bear[[2, 0, 0]])


def test_noncooperative_distance_and_rewards():
    layout_args = ([[1, 1], [5, 4]], [3, 3])  # d = 2 and 2; CAT (3, 3) when rounded: on the prey
    rewards = {}
    for state in STATES:
        env = PursuitEnv(num_predators=2, size=7, state=state, prey_policy="stationary")
        td = layout(env, *layout_args)
        if state == "non_cooperative":
            assert torch.allclose(td["agents", "prey_distance"][0], torch.tensor([[1 / 3, 2 / 3]] * 2))
        rewards[state] = step(env, td, [SE, STAY])["agents", "reward"][0, :, 0]  # now d = 1, 2
        assert env._board.cat(env._pos, env._prey)[1].item() == 1.0  # CAT: the mean (3.5, 3) rounds half up to (4, 3)
    assert torch.allclose(rewards["non_cooperative"], torch.tensor([1 / 2, 1 / 3]))
    for state in ("all_bearing", "cat"):
        assert torch.allclose(rewards[state], torch.tensor([1 / (2 * 2), 1 / (3 * 2)]))


@pytest.mark.parametrize("reward, expected", [("individual", [1 / 2, 1 / 3]), ("hybrid", [1 / 4, 1 / 6])])
def test_reward_switch_gives_any_state_either_formula(reward, expected):
    """``reward=`` overrides Table II's pairing of state and reward, for every state (the layout
    of the test above: after the step d = 1, 2 and the rounded CAT is 1 from the prey)."""
    for state in STATES:
        env = PursuitEnv(num_predators=2, size=7, state=state, prey_policy="stationary", reward=reward)
        td = step(env, layout(env, [[1, 1], [5, 4]], [3, 3]), [SE, STAY])
        assert torch.allclose(td["agents", "reward"][0, :, 0], torch.tensor(expected)), state
    with pytest.raises(ValueError, match="reward='team'"):
        PursuitEnv(num_predators=2, size=7, reward="team")


def test_no_reward_after_the_trial_ended():
    env = PursuitEnv(num_predators=2, size=7, prey_policy="stationary")
    td = step(env, layout(env, [[0, 0], [0, 2]], [3, 3]), [E, W])
    assert td["outcome"].item() == COLLISION
    pos = env._pos.clone()
    td = step(env, td, [S, S])
    assert (td["agents", "reward"] == 0).all() and td["outcome"].item() == COLLISION
    assert torch.equal(env._pos, pos) and td["step_count"].item() == 1


def test_action_mask_and_blocked_moves():
    env = PursuitEnv(num_predators=2, size=6, prey_policy="stationary")
    td = layout(env, [[0, 0], [2, 3]], [2, 2])
    mask = td["agents", "action_mask"][0]
    assert mask[0].tolist() == [False, False, True, True, True, False, False, False, True]
    assert mask[1].tolist() == [True] * 6 + [False, True, True]  # W is the prey's cell
    step(env, td, [N, W])  # off the field / into the prey: both stay
    assert env._pos[0].tolist() == [[0, 0], [2, 3]]


def test_simultaneous_moves_block_the_prey_s_new_cell():
    def east(prey, predators, legal, generator):
        return torch.full(prey.shape[:1], E)

    env = PursuitEnv(num_predators=2, size=8, prey_policy=east)
    out = step(env, layout(env, [[0, 0], [3, 5]], [3, 3]), [STAY, W])
    assert env._prey[0].tolist() == [3, 4] and env._pos[0, 1].tolist() == [3, 5]
    assert out["outcome"].item() == ACTIVE
    # when predators move first, the prey sees (3, 4) taken, and a prey policy that moves there is rejected
    env = PursuitEnv(num_predators=2, size=8, prey_policy=east, move_order="predators_first")
    with pytest.raises(ValueError, match="prey_policy"):
        step(env, layout(env, [[0, 0], [3, 5]], [3, 3]), [STAY, W])


def test_vacated_prey_cell_option():
    def east(prey, predators, legal, generator):
        return torch.full(prey.shape[:1], E)

    # the prey steps E from (3, 3); the predator west of it follows into the cell it left
    for vacated, expected in (("blocked", [3, 2]), ("free", [3, 3])):
        env = PursuitEnv(num_predators=2, size=8, prey_policy=east, vacated_prey_cell=vacated)
        td = layout(env, [[0, 0], [3, 2]], [3, 3])
        assert td["agents", "action_mask"][0, 1, E].item() == (vacated == "free")  # E: the prey's cell
        step(env, td, [STAY, E])
        assert env._prey[0].tolist() == [3, 4] and env._pos[0, 1].tolist() == expected
    # a prey that stays still blocks the cell; with predators first the prey's cell is always blocked
    for options in (dict(prey_policy="stationary"), dict(prey_policy=east, move_order="predators_first")):
        env = PursuitEnv(num_predators=2, size=8, vacated_prey_cell="free", **options)
        td = layout(env, [[0, 0], [3, 2]], [3, 3])
        assert td["agents", "action_mask"][0, 1, E].item() == (options["prey_policy"] == "stationary")
        step(env, td, [STAY, E])
        assert env._pos[0, 1].tolist() == [3, 2]


def test_following_the_prey_into_its_vacated_cell_captures():
    """A layout of the census (``benchmarks/pursuit_oracle.py``): the escape prey's only good
    move is S onto (4, 3), and the predators rotate one cell to fill its 8 neighbours, one of
    them entering the cell the prey left. That is a capture only with ``vacated_prey_cell="free"``.
    """
    predators = [[2, 2], [2, 3], [2, 4], [3, 2], [3, 4], [4, 1], [4, 2], [4, 4]]
    moves = [S, S, S, S, S, SE, SE, S]
    for vacated, expected in (("blocked", ACTIVE), ("free", SUCCESS)):
        env = PursuitEnv(num_predators=8, size=8, vacated_prey_cell=vacated)
        out = step(env, layout(env, predators, [3, 3]), moves)
        assert env._prey[0].tolist() == [4, 3]
        assert out["outcome"].item() == expected
        assert (env._pos[0, 1].tolist() == [3, 3]) == (vacated == "free")


def test_rand_action_respects_mask():
    env = PursuitEnv(num_predators=8, size=5, batch_size=[16], seed=0)
    td = env.reset()
    for _ in range(20):
        td = env.rand_action(td)
        chosen = td["agents", "action_mask"].gather(-1, td["agents", "action"][..., None])
        assert chosen.all()
        td = env.step_and_maybe_reset(td)[1]


def test_partial_reset_keeps_other_fields():
    env = PursuitEnv(num_predators=4, size=10, prey_policy="stationary", batch_size=[4], seed=0)
    td = env.reset()
    td = env.step(td.set(("agents", "action"), torch.full((4, 4), STAY)))["next"]
    before = (env._pos.clone(), env._prey.clone())
    out = env.reset(td.clone().set("_reset", torch.tensor([[True], [False], [True], [False]])))
    assert torch.equal(env._pos[[1, 3]], before[0][[1, 3]]) and (env._t[[1, 3]] == 1).all()
    assert (out["step_count"][[0, 2]] == 0).all() and not out["done"].any()
    agent_reset = torch.zeros(4, 4, 1, dtype=torch.bool)
    agent_reset[3, 2] = True
    env.reset(TensorDict({"agents": TensorDict({"_reset": agent_reset}, batch_size=[4, 4])}, batch_size=[4]))
    assert env._t.tolist() == [0, 1, 0, 0]
    # a layout for some fields only
    env.reset_from_layout(predators=torch.tensor([[[0, 0], [0, 9], [9, 0], [9, 9]]]),
                          prey=torch.tensor([[4, 4]]), env_ids=[1])
    assert env._prey[1].tolist() == [4, 4] and env._t.tolist() == [0, 0, 0, 0]


def test_seed_determinism():
    def run(seed):
        env = PursuitEnv(state="cat", batch_size=[8], seed=seed)
        return env.rollout(60, break_when_any_done=False)
    a, b, c = run(7), run(7), run(8)
    assert (a == b).all()
    assert not torch.equal(a["agents", "observation"], c["agents", "observation"])
    assert (a["next", "done"].sum() > 0)  # trials ended and were auto-reset inside the rollout


def test_reset_from_layout_validation():
    env = PursuitEnv(num_predators=2, size=6)
    ok = dict(predators=torch.tensor([[[0, 0], [5, 5]]]), prey=torch.tensor([[2, 2]]))
    env.reset_from_layout(**ok)
    bad = [(dict(prey=torch.tensor([[0, 2]])), "edge"), (dict(prey=torch.tensor([[5, 5]])), "edge"),
           (dict(predators=torch.tensor([[[2, 2], [5, 5]]])), "share"),
           (dict(predators=torch.tensor([[[1, 1], [1, 1]]])), "share"),
           (dict(predators=torch.tensor([[[0, 0], [6, 5]]])), "outside"),
           (dict(predators=torch.tensor([[[0, 0]]])), "shape"), (dict(prey=torch.tensor([[2.0, 2.0]])), "dtype"),
           (dict(env_ids=[3]), "env_ids")]
    for override, match in bad:
        with pytest.raises(ValueError, match=match):
            env.reset_from_layout(**{**ok, **override})


@pytest.mark.parametrize("action, match", [
    (torch.zeros(1, 3, dtype=torch.long), "shape"),
    (torch.zeros(1, 2), "dtype"),
    (torch.full((1, 2), 9), r"valid actions are 0\.\.8"),
    (torch.full((1, 2), -1), r"valid actions are 0\.\.8"),
])
def test_bad_action_raises(action, match):
    env = PursuitEnv(num_predators=2)
    env.reset()
    td = TensorDict({"agents": TensorDict({"action": action}, batch_size=[1])}, batch_size=[1])
    with pytest.raises(ValueError, match=match):
        env.step(td)


@pytest.mark.parametrize("kwargs, name", [
    (dict(state="centralized"), "state"),
    (dict(size=4, num_predators=13), "num_predators"),  # 12 edge cells
    (dict(size=3, num_predators=2), "size"), (dict(size=539061), "size=539061 must be in \\[4, 1024\\]"),
    (dict(num_predators=0), "num_predators"),
    (dict(num_predators=1, state="all_bearing"), "all_bearing"),
    (dict(max_steps=0), "max_steps"),
    (dict(num_predators=8.0), "num_predators"),
    (dict(prey_policy="smart"), "prey_policy"),
    (dict(prey_policy=3), "prey_policy"),
    (dict(move_order="random"), "move_order"),
    (dict(prey_start="corner"), "prey_start"),
    (dict(predator_start="corners"), "predator_start"),
    (dict(bearing_rule="exact"), "bearing_rule"),
    (dict(cat_position="median"), "cat_position"),
    (dict(other_bearings=8), "other_bearings"),
    (dict(other_bearings=0), "other_bearings"),
    (dict(swap_collision="yes"), "swap_collision"),
    (dict(vacated_prey_cell="open"), "vacated_prey_cell"),
    (dict(capture_neighbours=0), "capture_neighbours"),
    (dict(num_predators=3, capture_neighbours=4), "capture_neighbours"),
    (dict(capture_neighbours=9), "capture_neighbours"),
    (dict(capture_neighbours=2.0), "capture_neighbours"),
    (dict(prey_pause=1.0), "prey_pause"),
    (dict(prey_pause=-0.1), "prey_pause"),
    (dict(prey_pause=True), "prey_pause"),
    (dict(prey_pause="half"), "prey_pause"),
    (dict(batch_size=[2, 3]), "batch_size"),
])
def test_bad_options_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        PursuitEnv(**kwargs)


def test_unknown_option_raises():
    with pytest.raises(TypeError):
        PursuitEnv(num_agents=4)
    with pytest.raises(ValueError, match="tie_break"):
        EscapePrey("last")


def test_render_and_gif(tmp_path):
    env = PursuitEnv(num_predators=2, size=6, state="cat")
    layout(env, [[0, 0], [4, 4]], [2, 2])
    frame = env.render(cell=10)
    assert frame.shape == (60, 60, 3) and frame.dtype.name == "uint8"
    assert tuple(frame[25, 25]) == (0, 0, 0)  # CAT (2, 2) dot over the prey
    assert tuple(frame[22, 22]) == (214, 39, 40)  # the prey
    assert tuple(frame[5, 5]) == (31, 119, 180)  # predator 0
    path = rollout_gif(PursuitEnv(batch_size=[2], seed=0), str(tmp_path / "t.gif"), env_index=1)
    assert pursuit_module.rollout_gif is rollout_gif
    from PIL import Image
    with Image.open(path) as im:
        assert im.n_frames >= 2
    with pytest.raises(ValueError, match="env_index"):
        env.render(env_index=1)


def test_outcome_names_and_keys():
    assert [OUTCOMES[i] for i in (SUCCESS, COLLISION, ESCAPE, TIMEOUT)] == ["success", "collision", "escape",
                                                                          "timeout"]
    env = PursuitEnv(batch_size=[16], seed=0)
    td = env.rollout(40, break_when_any_done=False)["next"]
    assert torch.equal(td["agents", "outcome"], td["outcome"][..., None, :].expand_as(td["agents", "outcome"]))
    assert torch.equal(td["done"], td["outcome"] != ACTIVE)
    assert set(td["outcome"][td["done"]].tolist()) <= {SUCCESS, COLLISION, ESCAPE, TIMEOUT}


def test_serial_env_and_collector():
    from torchrl.collectors import Collector

    check_env_specs(SerialEnv(2, lambda: PursuitEnv(num_predators=2, batch_size=[4], seed=0)))
    collector = Collector(PursuitEnv(state="all_bearing", batch_size=[4], seed=0), None,
                          frames_per_batch=4 * 10, total_frames=80)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0]["next", "agents", "reward"].shape == (4, 10, 8, 1)


@pytest.mark.parametrize("move_order", ["simultaneous", "turns"])
def test_state_dict_resumes_mid_trial_bit_exactly(move_order):
    def make():
        return PursuitEnv(state="cat", batch_size=[6], seed=11, move_order=move_order)
    ref = make()
    td = ref.reset()
    for _ in range(7):
        _, td = ref.step_and_maybe_reset(ref.rand_action(td))
    saved = ref.state_dict()
    tail_ref = ref.rollout(40, auto_reset=False, tensordict=td, break_when_any_done=False)
    other = make()
    other.rollout(3)  # a different state, to be overwritten
    other.load_state_dict(saved)
    td2 = other.reset()  # the first full reset after loading resumes the saved trials
    assert torch.equal(td2["agents", "observation"], td["agents", "observation"])
    assert torch.equal(td2["step_count"], td["step_count"])
    tail = other.rollout(40, auto_reset=False, tensordict=td2, break_when_any_done=False)
    assert (tail == tail_ref).all()
    with pytest.raises(ValueError, match="_pos"):
        PursuitEnv(num_predators=2, batch_size=[6]).load_state_dict(saved)


@pytest.mark.parametrize("module", [pursuit_module, prey_module])
def test_docstring_examples(module):
    result = doctest.testmod(module, extraglobs={"torch": torch})
    assert result.attempted > 0 and result.failed == 0


def test_every_state_and_prey_policy_runs_batched():
    for state, prey in itertools.product(STATES, PREY_POLICIES):
        env = PursuitEnv(state=state, prey_policy=prey, batch_size=[32], seed=0)
        td = env.rollout(30, break_when_any_done=False)
        assert td["next", "agents", "reward"].shape == (32, 30, 8, 1)
        r = td["next", "agents", "reward"]
        assert ((r >= 0) & (r <= 1)).all()


@pytest.mark.parametrize("state", ["non_cooperative", "all_bearing", "cat"])
def test_part_dims_name_the_observation_in_order(state):
    env = PursuitEnv(num_predators=3, size=8, state=state, batch_size=[2], seed=0)
    td = env.rollout(4, break_when_any_done=False)
    assert sum(env.part_dims.values()) == env.observation_dim
    parts = torch.cat([td["next", "agents", name] for name in env.part_dims], -1)
    assert torch.equal(parts, td["next", "agents", "observation"])


def test_a_pausing_prey_stays_put_at_its_share_of_moves():
    """``prey_pause`` keeps the escape prey in place at about that share of the moves it would
    make, with its own seeded draws; 0 is the paper's prey, draw for draw."""
    def stays(pause, steps=20):
        env = PursuitEnv(batch_size=[256], seed=4, prey_pause=pause, move_order="predators_first")
        td, moved, still = env.reset(), 0, 0
        for _ in range(steps):
            before = env._prey.clone()
            td = env.step(env.rand_action(td))
            alive = ~td["next", "done"][:, 0]
            same = (env._prey == before).all(-1)
            still, moved = still + int((same & alive).sum()), moved + int(alive.sum())
            td = env.maybe_reset(td["next"])
        return still / max(moved, 1)

    free, half = stays(0.0), stays(0.5)
    assert free < 0.2 and 0.4 < half < 0.7  # the escape prey almost always moves; paused, about half less
    a = PursuitEnv(batch_size=[8], seed=1).rollout(30, break_when_any_done=False)
    b = PursuitEnv(batch_size=[8], seed=1, prey_pause=0.0).rollout(30, break_when_any_done=False)
    assert (a["next", "agents", "observation"] == b["next", "agents", "observation"]).all()
