"""Behaviour of MinefieldEnv, each rule on a hand-built layout where possible."""
from __future__ import annotations

import itertools

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import SerialEnv, check_env_specs

from torchrl_falcon.envs import PRESETS, MinefieldEnv, rollout_gif
from torchrl_falcon.envs._grid import (BEARING_RULES, DIRECTIONS, OffsetTables, aligned_direction, compass_bearing,
                                      free_runs)
from torchrl_falcon.envs.minefield import COLLISION, MINE, OUTCOMES, SUCCESS, TIMEOUT

N, NE, E, SE, S, SW, W, NW = range(8)
LEFT, HALF_LEFT, AHEAD, HALF_RIGHT, RIGHT = range(5)


def layout(env, mines, target, positions, headings):
    """Reset field(s) of ``env`` from plain lists (one field when given un-nested)."""
    t = lambda x: torch.tensor(x, dtype=torch.long)  # noqa: E731
    mines = t(mines).reshape(1, -1, 2) if len(mines) else torch.zeros(1, 0, 2, dtype=torch.long)
    return env.reset_from_layout(mines=mines, target=t([target]), positions=t([positions]),
                                 headings=t([headings]))


def step(env, td, actions):
    td = td.clone()
    td["agents", "action"] = torch.tensor([actions])
    out = env.step(td)
    return out["next"]


@pytest.mark.parametrize("preset", sorted(PRESETS))
@pytest.mark.parametrize("reward_scheme", ["immediate", "delayed"])
@pytest.mark.parametrize("K", [1, 4, 8])
@pytest.mark.parametrize("B", [1, 8])
def test_check_env_specs(B, K, reward_scheme, preset):
    env = MinefieldEnv(num_agents=K, preset=preset, reward_scheme=reward_scheme, batch_size=[B], seed=0)
    check_env_specs(env, seed=0)


@pytest.mark.parametrize("options", [dict(move_order="sequential"), dict(move_order="turns"), dict(swap_collision=True),
                                     dict(target_range=True), dict(target_range=True, target_range_cap=2),
                                     dict(initial_heading="target"),
                                     dict(bearing_rule="octant"), dict(vehicle_sonar="vehicles_or_boundary"),
                                     dict(lookahead=True), dict(lookahead=True, move_order="turns")])
def test_check_env_specs_options(options):
    env = MinefieldEnv(num_agents=4, batch_size=[8], seed=0, **options)
    check_env_specs(env, break_when_any_done="both")


def test_presets_and_observation_layout():
    env = MinefieldEnv(preset="64x64", num_agents=2)
    assert (env.size, env.num_mines) == (64, 40)
    td = env.reset()
    parts = td["agents"]
    cat = torch.cat([parts["mine_sonar"], parts["vehicle_sonar"], parts["target_bearing"]], -1)
    assert torch.equal(parts["observation"], cat) and cat.shape == (1, 2, 18)
    env = MinefieldEnv(target_range=True)
    assert env.reset()["agents", "observation"].shape == (1, 1, 19)


@pytest.mark.parametrize("cap, expected", [(None, [1 / 2, 1 / 3, 1 / 6]), (2, [1 / 2, 1 / 3, 1 / 3]),
                                           (3, [1 / 2, 1 / 3, 1 / 4])])
def test_target_range_cap_reads_every_distance_past_the_cap_as_the_cap(cap, expected):
    env = MinefieldEnv(num_agents=3, size=8, num_mines=0, target_range=True, target_range_cap=cap)
    # Chebyshev distances 1, 2 and 5 from the target at (0, 0)
    td = layout(env, [], target=[0, 0], positions=[[1, 1], [2, 0], [5, 3]], headings=[0, 0, 0])
    got = td["agents", "target_range"][0, :, 0]
    assert torch.allclose(got, torch.tensor(expected))
    assert torch.equal(td["agents", "observation"][0, :, -1], got)


def test_random_layout_distinct_and_counted():
    env = MinefieldEnv(num_agents=8, size=16, num_mines=10, batch_size=[64], seed=3, min_start_distance=4)
    env.reset()
    assert (env._mines.flatten(1).sum(-1) == 10).all()
    S = env.size
    flat = lambda c: c[..., 0] * S + c[..., 1]  # noqa: E731
    objects = torch.cat([flat(env._pos), flat(env._target)[:, None]], 1)
    assert (objects.sort(-1).values.diff(dim=-1) > 0).all()
    assert not env._mines.flatten(1).gather(1, objects).any()
    assert (env._shortest >= 4).all()
    assert torch.equal(env._shortest, (env._pos - env._target[:, None]).abs().amax(-1))


def test_free_runs_match_brute_force():
    g = torch.Generator().manual_seed(0)
    blocked = torch.rand(6, 9, 9, generator=g) < 0.2
    runs = free_runs(blocked)
    for size in (2, 3, 5, 17):  # edge cases of the doubling schedule: an empty field runs to the edge
        empty = free_runs(torch.zeros(1, size, size, dtype=torch.bool))
        assert empty.max() == size - 1 and empty[0, 2, 0] == size - 1  # eastward from column 0
    for n, d, r, c in itertools.product(range(6), range(8), range(9), range(9)):
        dr, dc = DIRECTIONS[d].tolist()
        k, rr, cc = 0, r + dr, c + dc
        while 0 <= rr < 9 and 0 <= cc < 9 and not blocked[n, rr, cc]:
            k, rr, cc = k + 1, rr + dr, cc + dc
        assert runs[n, d, r * 9 + c] == k


@pytest.mark.parametrize("size", [2, 5, 16])
def test_offset_tables_equal_the_geometry_functions(size):
    """Every offset's table entries are what the functions they stand in for give."""
    t = OffsetTables(size)
    span = torch.arange(-(size - 1), size)
    offsets = torch.stack(torch.meshgrid(span, span, indexing="ij"), -1).reshape(-1, 2)
    code = t.zero + t.code(offsets) - t.code(torch.zeros_like(offsets))
    assert sorted(code.tolist()) == list(range((2 * size - 1) ** 2))  # one entry per offset
    for rule in BEARING_RULES:
        assert torch.equal(t.bearing[rule][code], compass_bearing(offsets, rule))
    aligned, direction = aligned_direction(offsets)
    assert torch.equal(t.ray[code], torch.where(aligned, direction, 8))
    assert torch.equal(t.reach[code], offsets.abs().amax(-1).float())


def test_observation_equals_the_geometry_on_random_states():
    """The observation, read from tables, equals one computed from the geometry directly."""
    env = MinefieldEnv(num_agents=4, batch_size=[6], seed=3, target_range=True, target_range_cap=3,
                       vehicle_sonar="vehicles_or_boundary")
    td = env.rollout(40, break_when_any_done=False)["next", "agents"]  # mid-trial states, some vehicles ended
    a = env._observation(slice(None))[0]
    assert (env._outcome != 0).any() and (env._outcome == 0).any()
    pos, heading, target = env._pos, env._heading, env._target
    rays = (heading[..., None] + torch.tensor([-2, -1, 0, 1, 2])) % 8
    bearing = (compass_bearing(target[:, None] - pos, "round") - heading) % 8
    assert torch.equal(a["target_bearing"], torch.nn.functional.one_hot(bearing, 8).float())
    r = (target[:, None] - pos).abs().amax(-1).clamp(max=3)
    assert torch.equal(a["target_range"], 1.0 / (1.0 + r.float()[..., None]))
    dest = pos[:, :, None] + DIRECTIONS[rays]
    inside = ((dest >= 0) & (dest < env.size)).all(-1)
    assert torch.equal(a["action_mask"], inside | ~inside.any(-1, keepdim=True))
    for b, i, k in itertools.product(range(6), range(4), range(5)):  # the vehicle sonar, one ray at a time
        d = DIRECTIONS[rays[b, i, k]]
        cell, steps = pos[b, i] + d, 1
        while (0 <= cell).all() and (cell < env.size).all() and not (
                ((pos[b] == cell).all(-1) & (env._outcome[b] == 0)).any()):
            cell, steps = cell + d, steps + 1
        assert a["vehicle_sonar"][b, i, k].item() == pytest.approx(1.0 / steps)
    assert td["vehicle_sonar"].shape == (6, 40, 4, 5)


def test_mine_sonar_on_known_layout():
    env = MinefieldEnv(size=6, num_mines=1)
    # vehicle at (5, 2) facing north, a mine at (3, 2): one free cell ahead.
    td = layout(env, [[3, 2]], target=[0, 5], positions=[[5, 2]], headings=[N])
    sonar = td["agents", "mine_sonar"][0, 0]
    # left ray W: (5,1),(5,0) free -> 1/3; NW: (4,1),(3,0) -> 1/3; ahead N: (4,2) -> 1/2;
    # NE: (4,3),(3,4),(2,5) -> 1/4; right ray E: (5,3),(5,4),(5,5) -> 1/4.
    torch.testing.assert_close(sonar, torch.tensor([1 / 3, 1 / 3, 1 / 2, 1 / 4, 1 / 4]))
    # facing south at the bottom edge: the cell ahead is off the field, d = 0.
    td = layout(env, [[3, 2]], target=[0, 5], positions=[[5, 2]], headings=[S])
    assert td["agents", "mine_sonar"][0, 0, AHEAD] == 1.0
    # vehicle sonars see no vehicle with a single vehicle.
    assert (td["agents", "vehicle_sonar"] == 0).all()


def test_vehicle_sonar_sees_only_active_vehicles():
    env = MinefieldEnv(num_agents=3, size=8, num_mines=0)
    # vehicle 0 at (7, 0) facing north; vehicle 1 three cells ahead; vehicle 2 off every ray.
    td = layout(env, [], target=[0, 7], positions=[[7, 0], [4, 0], [5, 3]], headings=[N, S, N])
    vs = td["agents", "vehicle_sonar"]
    torch.testing.assert_close(vs[0, 0], torch.tensor([0.0, 0.0, 1 / 3, 0.0, 0.0]))
    # vehicle 1 (facing south) sees vehicle 0 ahead at distance 3.
    assert vs[0, 1, AHEAD] == pytest.approx(1 / 3)
    # the mine sonar ignores vehicles: ahead of vehicle 0 is free up to the edge (7 cells).
    assert td["agents", "mine_sonar"][0, 0, AHEAD] == pytest.approx(1 / 8)
    boundary = MinefieldEnv(num_agents=3, size=8, num_mines=0, vehicle_sonar="vehicles_or_boundary")
    td = layout(boundary, [], target=[0, 7], positions=[[7, 0], [4, 0], [5, 3]], headings=[N, S, N])
    # left of vehicle 0 is the edge (d = 0); its NE and E rays are empty up to the edge (d = 7).
    torch.testing.assert_close(td["agents", "vehicle_sonar"][0, 0],
                               torch.tensor([1.0, 1.0, 1 / 3, 1 / 8, 1 / 8]))


def test_relative_bearing_and_rules():
    env = MinefieldEnv(size=8, num_mines=0)
    cases = [((4, 4), (1, 4), N, 0), ((4, 4), (4, 7), N, 2), ((4, 4), (7, 4), N, 4),
             ((4, 4), (4, 0), N, 6), ((4, 4), (1, 4), E, 6), ((4, 4), (6, 6), E, 1)]
    for pos, target, heading, expected in cases:
        td = layout(env, [], target=list(target), positions=[list(pos)], headings=[heading])
        bearing = td["agents", "target_bearing"][0, 0]
        assert bearing.sum() == 1 and bearing.argmax() == expected, (pos, target, heading)
    offset = torch.tensor([[-3, 1], [-1, 3], [2, -5], [0, 0]])
    assert compass_bearing(offset, "round").tolist() == [N, E, W, N]
    assert compass_bearing(offset, "octant").tolist() == [NE, NE, SW, N]
    with pytest.raises(ValueError, match="bearing_rule"):
        compass_bearing(offset, "nearest")


def test_initial_heading_faces_target():
    env = MinefieldEnv(num_agents=4, batch_size=[16], initial_heading="target", seed=1)
    td = env.reset()
    assert (td["agents", "target_bearing"][..., 0] == 1).all()


def test_success_reward_and_flags():
    env = MinefieldEnv(num_agents=2, size=6, num_mines=0)
    td = layout(env, [], target=[2, 2], positions=[[3, 2], [5, 5]], headings=[N, W])
    nxt = step(env, td, [AHEAD, AHEAD])
    a = nxt["agents"]
    assert a["outcome"][0, :, 0].tolist() == [SUCCESS, 0]
    assert a["reward"][0, 0, 0] == 1.0 and a["terminated"][0, 0] and not a["truncated"][0, 0]
    assert a["success"][0, 0] and not a["mask"][0, 0] and a["mask"][0, 1]
    # the other vehicle got the immediate utility U = 1/(1 + 3) at (5, 4).
    assert a["reward"][0, 1, 0] == pytest.approx(1 / 4)
    assert not nxt["done"].any()
    assert a["steps"][0, :, 0].tolist() == [1, 1] and a["shortest_path"][0, :, 0].tolist() == [1, 3]


def test_mine_is_failure_with_zero_reward():
    env = MinefieldEnv(size=6, num_mines=1)
    td = layout(env, [[2, 2]], target=[0, 0], positions=[[3, 2]], headings=[N])
    nxt = step(env, td, [AHEAD])
    assert nxt["agents", "outcome"].item() == MINE and nxt["agents", "reward"].item() == 0.0
    assert nxt["agents", "terminated"].all() and nxt["done"].all() and nxt["terminated"].all()
    assert not nxt["truncated"].any()


def test_collision_fails_both_but_not_on_target():
    env = MinefieldEnv(num_agents=3, size=7, num_mines=0)
    # vehicles 0 and 1 meet at (3, 3); vehicle 2 goes elsewhere.
    td = layout(env, [], target=[0, 6], positions=[[3, 2], [3, 4], [6, 0]], headings=[E, W, N])
    nxt = step(env, td, [AHEAD, AHEAD, AHEAD])
    assert nxt["agents", "outcome"][0, :, 0].tolist() == [COLLISION, COLLISION, 0]
    assert nxt["agents", "reward"][0, :2, 0].tolist() == [0.0, 0.0]
    # two vehicles arriving on the target together both succeed.
    td = layout(env, [], target=[3, 3], positions=[[3, 2], [3, 4], [6, 0]], headings=[E, W, N])
    nxt = step(env, td, [AHEAD, AHEAD, AHEAD])
    assert nxt["agents", "outcome"][0, :, 0].tolist() == [SUCCESS, SUCCESS, 0]
    # a vehicle whose move is blocked by the edge still collides with one entering its cell.
    td = layout(env, [], target=[0, 0], positions=[[6, 3], [5, 3], [0, 6]], headings=[S, S, W])
    nxt = step(env, td, [AHEAD, AHEAD, AHEAD])
    assert nxt["agents", "outcome"][0, :, 0].tolist() == [COLLISION, COLLISION, 0]


def test_ended_vehicles_are_removed():
    env = MinefieldEnv(num_agents=3, size=7, num_mines=0)
    td = layout(env, [], target=[0, 6], positions=[[3, 2], [3, 4], [5, 3]], headings=[E, W, N])
    td = step(env, td, [AHEAD, AHEAD, AHEAD])  # 0 and 1 collide on (3, 3); 2 moves to (4, 3)
    assert not td["agents", "mask"][0, :2].any()
    assert td["agents", "vehicle_sonar"][0, 2].sum() == 0  # the wreck is invisible
    td = step(env, td, [AHEAD, AHEAD, AHEAD])  # 2 drives through (3, 3)
    assert td["agents", "outcome"][0, :, 0].tolist() == [COLLISION, COLLISION, 0]
    assert td["agents", "done"][0, :2].all() and td["agents", "reward"][0, :2].eq(0).all()
    assert td["agents", "steps"][0, :, 0].tolist() == [1, 1, 2]


def test_lookahead_aid_marks_mine_and_target_moves():
    assert ("agents", "lookahead") not in MinefieldEnv().reset().keys(True)  # off by default
    env = MinefieldEnv(num_agents=2, size=7, num_mines=1, lookahead=True)
    # vehicle 0 at (3, 3) facing north: a mine ahead at (2, 3), the target to its right at (3, 4);
    # vehicle 1 in the corner (0, 0) facing north: ahead, half left and left leave the field.
    td = layout(env, [[2, 3]], target=[3, 4], positions=[[3, 3], [0, 0]], headings=[N, N])
    look = td["agents", "lookahead"][0]
    nan = float("nan")
    expected = torch.tensor([[nan, nan, 0.0, nan, 1.0], [nan, nan, nan, nan, nan]])
    assert torch.equal(look.isnan(), expected.isnan()) and torch.equal(look.nan_to_num(-1), expected.nan_to_num(-1))
    assert td["agents", "observation"].shape == (1, 2, 18)  # the aid is not part of the state
    with pytest.raises(ValueError, match="lookahead=1 must be a bool"):
        MinefieldEnv(lookahead=1)


def test_sequential_and_swap_collisions():
    pos, heads = [[2, 1], [2, 2], [6, 6]], [E, E, N]
    for order, expected in (("simultaneous", [0, 0, 0]), ("sequential", [COLLISION, COLLISION, 0])):
        env = MinefieldEnv(num_agents=3, size=7, num_mines=0, move_order=order)
        td = layout(env, [], target=[0, 0], positions=pos, headings=heads)
        assert step(env, td, [AHEAD, AHEAD, AHEAD])["agents", "outcome"][0, :, 0].tolist() == expected
    pos, heads = [[2, 1], [2, 2], [6, 6]], [E, W, N]  # 0 and 1 swap cells
    for swap, expected in ((False, [0, 0, 0]), (True, [COLLISION, COLLISION, 0])):
        env = MinefieldEnv(num_agents=3, size=7, num_mines=0, swap_collision=swap)
        td = layout(env, [], target=[0, 0], positions=pos, headings=heads)
        assert step(env, td, [AHEAD, AHEAD, AHEAD])["agents", "outcome"][0, :, 0].tolist() == expected


def test_turns_one_vehicle_moves_per_step_and_senses_the_others_moves():
    E_ = E
    env = MinefieldEnv(num_agents=3, size=7, num_mines=0, move_order="turns", max_steps=2)
    # 0 at (2, 1) facing east, 1 at (2, 3) facing west: one free cell between them.
    td = layout(env, [], target=[0, 6], positions=[[2, 1], [2, 3], [6, 6]], headings=[E_, W, N])
    assert td["agents", "mask"][0].tolist() == [True, False, False]
    td = step(env, td, [AHEAD, AHEAD, AHEAD])  # only vehicle 0 moves, to (2, 2)
    a = td["agents"]
    assert env._pos[0].tolist() == [[2, 2], [2, 3], [6, 6]] and a["steps"][0, :, 0].tolist() == [1, 0, 0]
    assert a["mask"][0].tolist() == [False, True, False]
    assert a["reward"][0, :, 0].tolist() == [pytest.approx(1 / 5), 0.0, 0.0]  # U = 1 / (1 + 4) for the mover
    # vehicle 1 now senses vehicle 0 right ahead (the cell it would enter) ...
    assert a["vehicle_sonar"][0, 1, 2].item() == 1.0
    td = step(env, td, [AHEAD, AHEAD, AHEAD])  # ... and steps into it: both fail
    assert td["agents", "outcome"][0, :, 0].tolist() == [COLLISION, COLLISION, 0]
    assert td["agents", "mask"][0].tolist() == [False, False, True] and not td["done"].item()
    td = step(env, td, [AHEAD, AHEAD, AHEAD])  # vehicle 2, then a new round: vehicle 2 again
    assert td["agents", "mask"][0].tolist() == [False, False, True]
    td = step(env, td, [AHEAD, AHEAD, AHEAD])  # its own second move: a time-out
    assert td["agents", "outcome"][0, 2, 0].item() == TIMEOUT and td["done"].item()
    assert td["step_count"].item() == 4


def test_timeout_and_reward_schemes():
    for scheme in ("immediate", "delayed"):
        env = MinefieldEnv(size=8, num_mines=0, max_steps=2, reward_scheme=scheme)
        td = layout(env, [], target=[0, 0], positions=[[7, 7]], headings=[E])
        td = step(env, td, [RIGHT])  # turn south at the bottom edge: blocked, stays at (7, 7)
        a = td["agents"]
        assert a["reward"].item() == pytest.approx(1 / 8 if scheme == "immediate" else 0.0)
        td = step(env, td, [LEFT])  # heading east again: blocked; t = max_steps
        a = td["agents"]
        assert a["outcome"].item() == TIMEOUT and a["truncated"].all() and not a["terminated"].any()
        assert a["reward"].item() == pytest.approx(1 / 8)  # U at the time-out, both schemes
        assert td["done"].all() and td["truncated"].all() and not td["terminated"].any()
        assert td["step_count"].item() == 2


def test_action_mask_and_blocked_move():
    env = MinefieldEnv(size=5, num_mines=0)
    td = layout(env, [], target=[4, 4], positions=[[0, 0]], headings=[N])
    assert td["agents", "action_mask"][0, 0].tolist() == [False, False, False, False, True]
    # facing north-west into the corner: no move stays inside, so every action is allowed
    td = layout(env, [], target=[4, 4], positions=[[0, 0]], headings=[NW])
    assert td["agents", "action_mask"].all()
    td = step(env, td, [AHEAD])  # off the field: the vehicle stays in its cell
    assert env._pos[0, 0].tolist() == [0, 0] and td["agents", "outcome"].item() == 0
    td = step(env, td, [RIGHT])  # NW + 90 = NE: still blocked, heading changes
    assert env._heading[0, 0].item() == NE
    assert td["agents", "action_mask"][0, 0].tolist() == [False, False, False, True, True]


def test_rand_action_respects_mask():
    env = MinefieldEnv(num_agents=8, batch_size=[32], seed=0)
    td = env.reset()
    for _ in range(20):
        td = env.rand_action(td)
        chosen = td["agents", "action_mask"].gather(-1, td["agents", "action"][..., None])
        assert chosen.all()
        td = env.step_and_maybe_reset(td)[1]


def test_field_done_only_when_all_vehicles_done():
    env = MinefieldEnv(num_agents=2, size=6, num_mines=1)
    td = layout(env, [[1, 1]], target=[3, 3], positions=[[2, 1], [5, 5]], headings=[N, W])
    td = step(env, td, [AHEAD, AHEAD])
    assert td["agents", "done"][0, :, 0].tolist() == [True, False] and not td["done"].any()


def test_partial_reset_keeps_other_fields():
    env = MinefieldEnv(num_agents=2, batch_size=[4], seed=0)
    td = env.reset()
    for _ in range(3):
        td = env.step(env.rand_action(td))["next"]
    before = (env._pos.clone(), env._steps.clone(), env._mines.clone())
    which = torch.tensor([[True], [False], [True], [False]])
    out = env.reset(td.clone().set("_reset", which))
    assert torch.equal(env._pos[[1, 3]], before[0][[1, 3]]) and torch.equal(env._mines[[1, 3]], before[2][[1, 3]])
    assert (env._steps[[0, 2]] == 0).all() and torch.equal(env._steps[[1, 3]], before[1][[1, 3]])
    assert not out["agents", "done"][[0, 2]].any() and (out["step_count"][[0, 2]] == 0).all()
    # nested agent reset flags work too
    agent_reset = torch.zeros(4, 2, 1, dtype=torch.bool)
    agent_reset[3, 1] = True
    env.reset(TensorDict({"agents": TensorDict({"_reset": agent_reset}, batch_size=[4, 2])}, batch_size=[4]))
    assert env._steps[3].eq(0).all() and torch.equal(env._steps[1], before[1][1])


def test_seed_determinism():
    def run(seed):
        env = MinefieldEnv(num_agents=4, batch_size=[8], seed=seed)
        return env.rollout(60, break_when_any_done=False)
    a, b, c = run(7), run(7), run(8)
    assert (a == b).all()
    assert not torch.equal(a["agents", "observation"], c["agents", "observation"])


def test_reset_from_layout_validation():
    env = MinefieldEnv(num_agents=2, size=6, num_mines=1)
    ok = dict(mines=torch.tensor([[[1, 1]]]), target=torch.tensor([[3, 3]]),
              positions=torch.tensor([[[0, 0], [5, 5]]]), headings=torch.tensor([[N, S]]))
    env.reset_from_layout(**ok)
    bad = [dict(positions=torch.tensor([[[0, 0], [3, 3]]])), dict(positions=torch.tensor([[[1, 1], [5, 5]]])),
           dict(positions=torch.tensor([[[0, 0], [6, 5]]])), dict(headings=torch.tensor([[N, 8]])),
           dict(target=torch.tensor([[3.0, 3.0]])), dict(positions=torch.tensor([[[0, 0]]])),
           dict(env_ids=[3])]
    for override in bad:
        with pytest.raises(ValueError):
            env.reset_from_layout(**{**ok, **override})
    grid = torch.zeros(1, 6, 6, dtype=torch.bool)
    grid[0, 2, 2] = grid[0, 4, 1] = True  # a grid may carry any number of mines
    env.reset_from_layout(**{**ok, "mines": grid})
    assert env._mines.sum() == 2


@pytest.mark.parametrize("action, match", [
    (torch.zeros(1, 3, dtype=torch.long), "shape"),
    (torch.zeros(1, 2), "dtype"),
    (torch.full((1, 2), 5), r"valid actions are 0\.\.4"),
    (torch.full((1, 2), -1), r"valid actions are 0\.\.4"),
])
def test_bad_action_raises(action, match):
    env = MinefieldEnv(num_agents=2)
    env.reset()
    td = TensorDict({"agents": TensorDict({"action": action}, batch_size=[1])}, batch_size=[1])
    with pytest.raises(ValueError, match=match):
        env.step(td)


@pytest.mark.parametrize("kwargs, name", [
    (dict(size=4, num_mines=12, num_agents=4), "num_mines"),
    (dict(size=1), "size"), (dict(size=1025), "size=1025 must be in \\[2, 1024\\]"),
    (dict(num_agents=0), "num_agents"),
    (dict(reward_scheme="sparse"), "reward_scheme"),
    (dict(preset="8x8"), "preset"),
    (dict(max_steps=0), "max_steps"),
    (dict(num_mines=-1), "num_mines"),
    (dict(move_order="random"), "move_order"),
    (dict(initial_heading="north"), "initial_heading"),
    (dict(batch_size=[2, 3]), "batch_size"),
    (dict(min_start_distance=16), "min_start_distance"),
    (dict(num_agents=2.0), "num_agents"),
    (dict(target_range="yes"), "target_range"),
    (dict(target_range=True, target_range_cap=1), "target_range_cap"),
    (dict(target_range=True, target_range_cap=2.0), "target_range_cap"),
    (dict(target_range_cap=2), "target_range_cap=2 needs target_range=True"),
])
def test_bad_options_raise(kwargs, name):
    with pytest.raises(ValueError, match=name):
        MinefieldEnv(**kwargs)


def test_unknown_option_raises():
    with pytest.raises(TypeError):
        MinefieldEnv(num_vehicles=4)


def test_render_and_gif(tmp_path):
    env = MinefieldEnv(num_agents=2, size=6, num_mines=1)
    layout(env, [[1, 1]], target=[3, 3], positions=[[0, 5], [5, 0]], headings=[S, N])
    frame = env.render(cell=10)
    assert frame.shape == (60, 60, 3) and frame.dtype.name == "uint8"
    assert tuple(frame[35, 35]) == (40, 180, 60)  # target cell centre is green
    assert tuple(frame[15, 15]) == (30, 30, 30)  # mine
    path = rollout_gif(MinefieldEnv(num_agents=2, seed=0), str(tmp_path / "t.gif"))
    from PIL import Image
    with Image.open(path) as im:
        assert im.n_frames >= 2
    with pytest.raises(ValueError, match="env_index"):
        env.render(env_index=1)


def test_outcome_names():
    assert OUTCOMES[SUCCESS] == "success" and OUTCOMES[MINE] == "mine"
    assert OUTCOMES[COLLISION] == "collision" and OUTCOMES[TIMEOUT] == "timeout"


def test_serial_env_and_collector():
    from torchrl.collectors import Collector

    env = SerialEnv(2, lambda: MinefieldEnv(num_agents=2, batch_size=[4], seed=0))
    check_env_specs(env)
    collector = Collector(MinefieldEnv(num_agents=2, batch_size=[4], seed=0), None,
                          frames_per_batch=4 * 10, total_frames=80)
    batches = list(collector)
    collector.shutdown()
    assert len(batches) == 2 and batches[0].shape == (4, 10)
    assert batches[0]["next", "agents", "reward"].shape == (4, 10, 2, 1)


@pytest.mark.parametrize("move_order", ["simultaneous", "turns"])
def test_state_dict_resumes_mid_trial_bit_exactly(move_order):
    def make():
        return MinefieldEnv(num_agents=3, batch_size=[6], seed=11, move_order=move_order)
    ref = make()
    td = ref.reset()
    for _ in range(7):
        _, td = ref.step_and_maybe_reset(ref.rand_action(td))
    saved = ref.state_dict()
    tail_ref = ref.rollout(40, auto_reset=False, tensordict=td, break_when_any_done=False)
    other = make()
    other.rollout(3)  # different state, to be overwritten
    other.load_state_dict(saved)
    td2 = other.reset()  # the first full reset after loading resumes instead of starting anew
    assert (td2.exclude("agents") == td.select(*td2.exclude("agents").keys()).exclude("agents")).all()
    assert torch.equal(td2["agents", "observation"], td["agents", "observation"])
    tail = other.rollout(40, auto_reset=False, tensordict=td2, break_when_any_done=False)
    assert (tail == tail_ref).all()
    with pytest.raises(ValueError, match="_pos"):
        MinefieldEnv(num_agents=2, batch_size=[6]).load_state_dict(saved)


@pytest.mark.parametrize("target_range", [False, True])
def test_part_dims_name_the_observation_in_order(target_range):
    """``part_dims`` lists the parts the observation concatenates, in order (what
    ``part_vigilance`` resolves names with)."""
    env = MinefieldEnv(num_agents=2, size=8, num_mines=4, target_range=target_range, batch_size=[3], seed=0)
    td = env.rollout(4, break_when_any_done=False)
    assert sum(env.part_dims.values()) == env.observation_dim
    parts = torch.cat([td["next", "agents", name] for name in env.part_dims], -1)
    assert torch.equal(parts, td["next", "agents", "observation"])


def test_a_vehicle_next_to_the_target_at_135_degrees_can_circle_it_forever():
    """The state has no range, and a vehicle turns at most 90° per move. Next to the target,
    on one of its four sides, with the target 135° to its right, no move reaches the
    target, and the +90° move leads to the same position relative to the target: four
    such moves circle it back to the start, the target read at 135° all the way. A policy
    whose best move for "target at 135°" is +90° (the move closer when the target is far)
    circles until the time-out (the greedy diagnosis counts these)."""
    env = MinefieldEnv(num_agents=1, size=8, num_mines=1, max_steps=30)
    layout = dict(mines=torch.tensor([[[0, 0]]]), target=torch.tensor([[4, 4]]), positions=torch.tensor([[[4, 3]]]),
                  headings=torch.tensor([[7]]))  # west of the target, facing north-west
    td = env.reset_from_layout(**layout)
    assert td["agents", "target_bearing"][0, 0].argmax().item() == 3  # 135°, clockwise from the heading
    for action in range(5):  # no move reaches the target
        env.reset_from_layout(**layout)
        out = env.step(td.clone().set(("agents", "action"), torch.tensor([[action]])))
        assert out["next", "agents", "outcome"][0, 0, 0].item() != OUTCOMES.index("success")
    td = env.reset_from_layout(**layout)
    for _ in range(4):
        td = env.step(td.set(("agents", "action"), torch.tensor([[4]])))["next"]
        assert (env._pos[0, 0] - env._target[0]).abs().max().item() == 1
        assert td["agents", "target_bearing"][0, 0].argmax().item() == 3
    assert env._pos[0, 0].tolist() == [4, 3] and env._heading[0, 0].item() == 7  # back where it started
