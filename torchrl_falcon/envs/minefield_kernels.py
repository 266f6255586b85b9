"""The compiled CPU step and observation of :class:`~torchrl_falcon.envs.MinefieldEnv`.

At the batch sizes runs use (tens of fields, a handful of vehicles) a step of eager tensor
operations costs its number of operations, not its arithmetic. These two Numba loops do what
the env's torch code does (``_move``, ``_resolve``, ``_reward``, ``_observation``), field by
field and vehicle by vehicle, with the same float32 operations and tables, so that an env on
the CPU gives the bits its torch code gives on any device
(``tests/envs/test_minefield_kernels.py``).

The state arrays are the env's own tensors, seen through ``Tensor.numpy()``: :func:`step`
updates them in place. :func:`observe` writes every output into new arrays, since the
collector keeps the previous step's tensors.
"""
from __future__ import annotations

import numpy as np
from numba import njit

ACTIVE, SUCCESS, MINE, COLLISION, TIMEOUT = range(5)
#: ``move_order`` codes
SIMULTANEOUS, SEQUENTIAL, TURNS = range(3)
MOVE_ORDERS = ("simultaneous", "sequential", "turns")


@njit(cache=True, nogil=True)
def _move(b, movers, action, pos, heading, turns, dirs, S):
    for k in range(movers.shape[0]):
        if movers[k]:
            h = (heading[b, k] + turns[action[b, k]] + 8) % 8
            r, c = pos[b, k, 0] + dirs[h, 0], pos[b, k, 1] + dirs[h, 1]
            heading[b, k] = h
            if 0 <= r < S and 0 <= c < S:
                pos[b, k, 0], pos[b, k, 1] = r, c


@njit(cache=True, nogil=True)
def _resolve(b, movers, others, swap, before, pos, outcome, target, mines, S, ended, at, mine, crash, cell):
    """One field's ``MinefieldEnv._resolve``: the outcomes of ``movers``; ``ended`` |= who ended."""
    K = movers.shape[0]
    for k in range(K):
        r, c = pos[b, k, 0], pos[b, k, 1]
        at[k] = movers[k] and r == target[b, 0] and c == target[b, 1]
        mine[k] = movers[k] and mines[b, r, c] and not at[k]
        crash[k] = False
        cell[k] = r * S + c
    for i in range(K):
        if not movers[i] or at[i] or mine[i]:
            continue
        for j in range(K):
            if j == i or not others[j]:
                continue
            meet = cell[i] == cell[j]
            if swap and not meet and movers[j]:
                bi, bj = before[i, 0] * S + before[i, 1], before[j, 0] * S + before[j, 1]
                meet = cell[i] == bj and bi == cell[j]
            if meet:
                crash[i] = True
                if not at[j]:
                    crash[j] = True
    for k in range(K):
        if at[k]:
            outcome[b, k] = SUCCESS
        elif mine[k]:
            outcome[b, k] = MINE
        elif crash[k]:
            outcome[b, k] = COLLISION
        ended[k] = ended[k] or at[k] or mine[k] or crash[k]


@njit(cache=True, nogil=True)
def step(order, swap, immediate, max_steps, action, pos, heading, outcome, steps, t, turn, target, mines, turns,
         dirs, inverse):
    """Advance every field one env step in place; returns the rewards ``[B, K]`` float32, or an
    empty array when an action lies outside ``[0, 5)`` (nothing is changed then)."""
    B, K = action.shape
    S = mines.shape[1]
    for b in range(B):
        for k in range(K):
            if action[b, k] < 0 or action[b, k] >= turns.shape[0]:
                return np.empty((0, 0), np.float32)
    reward = np.zeros((B, K), np.float32)
    alive, movers, others = np.empty(K, np.bool_), np.empty(K, np.bool_), np.empty(K, np.bool_)
    ended, moved, timeout = np.empty(K, np.bool_), np.empty(K, np.bool_), np.empty(K, np.bool_)
    at, mine, crash = np.empty(K, np.bool_), np.empty(K, np.bool_), np.empty(K, np.bool_)
    cell, before = np.empty(K, np.int64), np.empty((K, 2), np.int64)
    for b in range(B):
        any_alive = False
        for k in range(K):
            alive[k] = outcome[b, k] == ACTIVE
            any_alive = any_alive or alive[k]
            ended[k] = False
            before[k, 0], before[k, 1] = pos[b, k, 0], pos[b, k, 1]
        if any_alive:
            t[b] += 1
        if order == TURNS:
            for k in range(K):
                movers[k] = alive[k] and k == turn[b]
            _move(b, movers, action, pos, heading, turns, dirs, S)
            _resolve(b, movers, alive, swap, before, pos, outcome, target, mines, S, ended, at, mine, crash, cell)
            for k in range(K):
                if movers[k]:
                    steps[b, k] += 1
                timeout[k] = movers[k] and not ended[k] and steps[b, k] >= max_steps
                moved[k] = movers[k] or ended[k]
        else:
            if order == SIMULTANEOUS:
                _move(b, alive, action, pos, heading, turns, dirs, S)
                _resolve(b, alive, alive, swap, before, pos, outcome, target, mines, S, ended, at, mine, crash, cell)
            else:
                for m in range(K):
                    for k in range(K):
                        movers[k] = alive[k] and k == m
                        others[k] = alive[k] and not ended[k]
                    _move(b, movers, action, pos, heading, turns, dirs, S)
                    _resolve(b, movers, others, swap, before, pos, outcome, target, mines, S, ended, at, mine, crash,
                             cell)
            for k in range(K):
                if alive[k]:
                    steps[b, k] += 1
                timeout[k] = alive[k] and not ended[k] and t[b] >= max_steps
                moved[k] = alive[k]
        for k in range(K):  # MinefieldEnv._reward
            if timeout[k]:
                outcome[b, k] = TIMEOUT
            u = inverse[max(abs(pos[b, k, 0] - target[b, 0]), abs(pos[b, k, 1] - target[b, 1]))]
            o = outcome[b, k]
            if moved[k] and o == SUCCESS:
                reward[b, k] = 1.0
            elif timeout[k]:
                reward[b, k] = u
            elif moved[k] and o == ACTIVE and immediate:
                reward[b, k] = u
        if order == TURNS:  # the next active vehicle after this one, or the first of a new round
            first, later = -1, -1
            for k in range(K):
                if outcome[b, k] == ACTIVE:
                    if first < 0:
                        first = k
                    if later < 0 and k > turn[b]:
                        later = k
            turn[b] = later if later >= 0 else max(first, 0)
    return reward


@njit(cache=True, nogil=True)
def observe(turns_mode, boundary, has_range, look, pos, heading, outcome, steps, shortest, t, turn, target, runs,
            mines, rays, inverse, bearing, ray_of, reach, range_code, width, zero, dirs):
    """Every field's ``MinefieldEnv._observation``: the agents' arrays, then the root's."""
    B, K = heading.shape
    S = mines.shape[1]
    D = 18 + has_range
    obs = np.empty((B, K, D), np.float32)
    mine_sonar, vehicle_sonar = np.empty((B, K, 5), np.float32), np.empty((B, K, 5), np.float32)
    target_bearing = np.zeros((B, K, 8), np.float32)
    target_range = np.empty((B, K, 1 if has_range else 0), np.float32)
    lookahead = np.full((B, K, 5 if look else 0), np.nan, np.float32)
    action_mask, mask = np.empty((B, K, 5), np.bool_), np.empty((B, K), np.bool_)
    success, out_outcome = np.empty((B, K, 1), np.bool_), np.empty((B, K, 1), np.int64)
    out_shortest, out_steps = np.empty((B, K, 1), np.int64), np.empty((B, K, 1), np.int64)
    done, terminated, truncated = np.empty((B, K, 1), np.bool_), np.empty((B, K, 1), np.bool_), \
        np.empty((B, K, 1), np.bool_)
    step_count = np.empty((B, 1), np.int64)
    root_done, root_term, root_trunc = np.empty((B, 1), np.bool_), np.empty((B, 1), np.bool_), \
        np.empty((B, 1), np.bool_)
    code = np.empty(K, np.int64)
    inf = np.float32(np.inf)
    one = np.float32(1.0)
    for b in range(B):
        all_done, any_trunc = True, False
        for k in range(K):
            code[k] = pos[b, k, 0] * width + pos[b, k, 1]
        for k in range(K):
            r, c, h, o = pos[b, k, 0], pos[b, k, 1], heading[b, k], outcome[b, k]
            cell = r * S + c
            to_target = zero + target[b, 0] * width + target[b, 1] - code[k]
            target_bearing[b, k, (bearing[to_target] - h + 8) % 8] = 1.0
            if has_range:
                target_range[b, k, 0] = range_code[to_target]
            any_inside = False
            for i in range(5):
                ray = rays[h, i]
                mine_sonar[b, k, i] = inverse[runs[b, ray, cell]]
                nearest = inf
                for j in range(K):
                    if outcome[b, j] == ACTIVE:
                        off = zero + code[j] - code[k]
                        if ray_of[off] == ray and reach[off] < nearest:
                            nearest = reach[off]
                dr, dc = dirs[ray, 0], dirs[ray, 1]
                if boundary:  # edge_runs: the free cells between the vehicle and the edge along the ray
                    edge = S
                    if dr > 0:
                        edge = min(edge, S - 1 - r)
                    elif dr < 0:
                        edge = min(edge, r)
                    if dc > 0:
                        edge = min(edge, S - 1 - c)
                    elif dc < 0:
                        edge = min(edge, c)
                    vehicle_sonar[b, k, i] = one / (one + min(nearest - one, np.float32(edge)))
                else:
                    vehicle_sonar[b, k, i] = one / nearest
                nr, nc = r + dr, c + dc
                inside = 0 <= nr < S and 0 <= nc < S
                action_mask[b, k, i] = inside
                any_inside = any_inside or inside
                if look:
                    if nr == target[b, 0] and nc == target[b, 1]:
                        lookahead[b, k, i] = 1.0
                    elif inside and mines[b, nr, nc]:
                        lookahead[b, k, i] = 0.0
            if not any_inside:
                for i in range(5):
                    action_mask[b, k, i] = True
            obs[b, k, 0:5] = mine_sonar[b, k]
            obs[b, k, 5:10] = vehicle_sonar[b, k]
            obs[b, k, 10:18] = target_bearing[b, k]
            if has_range:
                obs[b, k, 18] = target_range[b, k, 0]
            active = o == ACTIVE
            mask[b, k] = active and (k == turn[b] or not turns_mode)
            success[b, k, 0] = o == SUCCESS
            out_outcome[b, k, 0] = o
            out_shortest[b, k, 0] = shortest[b, k]
            out_steps[b, k, 0] = steps[b, k]
            term, trunc = o != ACTIVE and o != TIMEOUT, o == TIMEOUT
            terminated[b, k, 0], truncated[b, k, 0], done[b, k, 0] = term, trunc, term or trunc
            all_done = all_done and (term or trunc)
            any_trunc = any_trunc or trunc
        step_count[b, 0] = t[b]
        root_done[b, 0] = all_done
        root_trunc[b, 0] = all_done and any_trunc
        root_term[b, 0] = all_done and not any_trunc
    return (obs, mine_sonar, vehicle_sonar, target_bearing, target_range, lookahead, action_mask, mask, success,
            out_outcome, out_shortest, out_steps, done, terminated, truncated, step_count, root_done, root_term,
            root_trunc)
