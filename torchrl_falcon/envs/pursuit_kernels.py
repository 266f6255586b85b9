"""The pursuit step and observation on the CPU, as Numba loops over fields and predators.

The torch code of :class:`~torchrl_falcon.envs.PursuitEnv` spends a few dozen small tensor
operations on each step (the predators' moves, collisions, captures, escapes, time-outs and
rewards) and on each observation (Table II's state, the action and turn masks, the done
flags). On the CPU :func:`step` and :func:`observe` do the same in a few loops, reading the
same tables (the padded grid's occupancy, the bearing of every offset); the prey policy, any
callable, still runs as torch code on every field, where the torch code calls it. The torch
code stays for other devices; ``tests/envs/test_pursuit_kernels.py`` compares the two bit for
bit.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit

from ._grid import compass_bearing

#: the outcome codes of a pursuit field
ACTIVE, SUCCESS, COLLISION, ESCAPE, TIMEOUT = range(5)

#: the parts of an observation, in :func:`~._pursuit_board.part_dims`' names; ``observe``
#: takes each one's first dim (-1: absent) in this order
PARTS = ("prey_distance", "sonar", "prey_bearing", "other_bearings", "cat_bearing", "distance_bins")


@njit(cache=True, nogil=True, inline="always")
def _cheb(r0, c0, r1, c1):
    return max(abs(r0 - r1), abs(c0 - c1))


@njit(cache=True, nogil=True)
def observe(pos, prey, outcome, occ, t, turn, S, moves, wall, bearing, cat_bearing, starts, n_bins, others, n_other,
            nearest, rounded, follow_prey, mask_occupied, turns, D):
    """Every field's observation ``[B, K, D]`` (parts from ``starts``, in :data:`PARTS` order),
    action mask ``[B, K, 9]``, turn mask ``[B, K]``, outcome code ``[B]`` and done flags, from
    the predators ``pos`` ``[B, K, 2]``, the prey ``[B, 2]``, ``outcome`` ``[B]``, the padded
    grid's predator counts ``occ`` ``[B, W²]``, the step counts ``t`` and whose ``turn`` it is.
    ``bearing`` is the compass bearing of every in-field offset (``2S - 1`` per side),
    ``cat_bearing`` that of every offset ``K·prey - Σ pos`` for the exact CAT (``rounded``: the
    rounded CAT reads ``bearing``)."""
    B, K = pos.shape[0], pos.shape[1]
    W = S + 2
    span, cspan = 2 * S - 1, K * (S - 1)  # the in-field offsets, and the exact CAT's
    obs = np.zeros((B, K, D), np.float32)
    amask = np.empty((B, K, 9), np.bool_)
    mask = np.empty((B, K), np.bool_)
    b_idx = np.empty(K, np.int64)
    near = np.empty(8, np.bool_)
    keys = np.empty(max(K - 1, 1), np.int64)
    one = np.float32(1.0)
    p_dist, p_sonar, p_prey, p_other, p_cat, p_bins = starts[0], starts[1], starts[2], starts[3], starts[4], starts[5]
    for b in range(B):
        pr, pc = prey[b, 0], prey[b, 1]
        prey_flat = (pr + 1) * W + pc + 1
        for k in range(K):
            b_idx[k] = bearing[(pr - pos[b, k, 0] + S - 1) * span + pc - pos[b, k, 1] + S - 1]
        cb = 0
        if p_cat >= 0:
            tr, tc = 0, 0
            for k in range(K):
                tr += pos[b, k, 0]
                tc += pos[b, k, 1]
            if rounded:  # the mean cell, rounded half up
                cr, cc = (2 * tr + K) // (2 * K), (2 * tc + K) // (2 * K)
                orr, occ_ = pr - cr, pc - cc
                cb = bearing[(orr + S - 1) * span + occ_ + S - 1]
            else:  # K · (prey - mean): an integer offset with the same bearing
                orr, occ_ = K * pr - tr, K * pc - tc
                cb = cat_bearing[(orr + cspan) * (2 * cspan + 1) + occ_ + cspan]
            if orr == 0 and occ_ == 0:
                cb = 8
        for k in range(K):
            r, c = pos[b, k, 0], pos[b, k, 1]
            here = (r + 1) * W + c + 1
            for m in range(8):
                near[m] = occ[b, here + moves[m, 0] * W + moves[m, 1]] > 0
            if p_sonar >= 0:
                for m in range(8):
                    obs[b, k, p_sonar + m] = one if near[m] else np.float32(0.0)
                    obs[b, k, p_sonar + 8 + m] = np.float32(0.0) if near[m] else one
            if p_prey >= 0:
                obs[b, k, p_prey + b_idx[k]] = one
            d = _cheb(r, c, pr, pc)
            if p_dist >= 0:
                s0 = one / (one + np.float32(d))
                obs[b, k, p_dist], obs[b, k, p_dist + 1] = s0, one - s0
            if p_bins >= 0:
                obs[b, k, p_bins + min(max(d, 1), n_bins) - 1] = one
            if p_other >= 0:
                for j in range(K - 1):
                    o = others[k, j]
                    keys[j] = _cheb(r, c, pos[b, o, 0], pos[b, o, 1]) * K + o if nearest else o
                if nearest:
                    keys[:K - 1] = np.sort(keys[:K - 1])
                for j in range(n_other):
                    o = keys[j] % K if nearest else keys[j]
                    obs[b, k, p_other + 8 * j + b_idx[o]] = one
            if p_cat >= 0:
                obs[b, k, p_cat + cb] = one
            for m in range(9):
                dest = here + moves[m, 0] * W + moves[m, 1]
                ok = not wall[dest]
                if not follow_prey:
                    ok = ok and dest != prey_flat
                if mask_occupied and m < 8:
                    ok = ok and not near[m]
                amask[b, k, m] = ok
            mask[b, k] = outcome[b] == ACTIVE and (not turns or k == turn[b])
    code = outcome.copy()
    terminated = (code == SUCCESS) | (code == COLLISION) | (code == ESCAPE)
    truncated = code == TIMEOUT
    return obs, amask, mask, code, terminated, truncated, t.copy()


@njit(cache=True, nogil=True)
def move(pos, action, movers, prey_old, prey_new, follow_prey, moves, S, occ):
    """The predators ``movers`` ``[B, K]`` take ``action`` in place (a move off the field or onto
    the prey's cell, old or, unless ``follow_prey``, new, is blocked), then ``occ`` ``[B, W²]``
    counts the predators on each padded-grid cell again."""
    B, K = pos.shape[0], pos.shape[1]
    W = S + 2
    for b in range(B):
        for k in range(K):
            if movers[b, k]:
                r, c = pos[b, k, 0] + moves[action[b, k], 0], pos[b, k, 1] + moves[action[b, k], 1]
                free = (r != prey_new[b, 0] or c != prey_new[b, 1]) and \
                    (follow_prey or r != prey_old[b, 0] or c != prey_old[b, 1])
                if 0 <= r < S and 0 <= c < S and free:
                    pos[b, k, 0], pos[b, k, 1] = r, c
        occ[b, :] = 0
        for k in range(K):
            occ[b, (pos[b, k, 0] + 1) * W + pos[b, k, 1] + 1] += 1


@njit(cache=True, nogil=True, inline="always")
def _held(occ, b, pr, pc, moves, W):  # how many of the prey's 8 neighbour cells hold a predator
    n = 0
    for m in range(8):
        if occ[b, (pr + 1 + moves[m, 0]) * W + pc + 1 + moves[m, 1]] > 0:
            n += 1
    return n


@njit(cache=True, nogil=True)
def collided(pos, before, occ, swap, S):
    """``[B]``: two predators share a cell (or, with ``swap``, two swapped cells)."""
    B, K = pos.shape[0], pos.shape[1]
    W = S + 2
    crash = np.zeros(B, np.bool_)
    for b in range(B):
        for k in range(K):
            if occ[b, (pos[b, k, 0] + 1) * W + pos[b, k, 1] + 1] > 1:
                crash[b] = True
        if swap and not crash[b]:
            for i in range(K):
                for j in range(K):
                    if i != j and pos[b, i, 0] == before[b, j, 0] and pos[b, i, 1] == before[b, j, 1] and \
                            before[b, i, 0] == pos[b, j, 0] and before[b, i, 1] == pos[b, j, 1]:
                        crash[b] = True
    return crash


@njit(cache=True, nogil=True)
def prey_due(alive, turn, crash, prey, occ, need, moves, S, K):
    """``move_order="turns"``: ``[B]``, the fields whose round ends with a prey move (alive, the
    last predator moved, no collision and no capture)."""
    out = np.zeros(alive.shape[0], np.bool_)
    for b in range(alive.shape[0]):
        out[b] = alive[b] and turn[b] == K - 1 and not crash[b] and \
            _held(occ, b, prey[b, 0], prey[b, 1], moves, S + 2) < need
    return out


@njit(cache=True, nogil=True)
def settle(alive, movers, crash, prey_moved, turns, pos, prey, occ, outcome, t, turn, need, max_steps, hybrid,
           rounded, timeout_running, moves, S):
    """The end of a step, in place: the step counts (under ``turns`` once a round, and the turn
    passed on), the outcomes (a collision, an escape of a prey that ``prey_moved``, a capture,
    a time-out) and the rewards ``[B, K]`` of the ``movers``: 1 for a capture, else the running
    reward ``1/(1+d^i)`` (divided by ``1+d^c`` where ``hybrid``) while the trial runs, else 0."""
    B, K = pos.shape[0], pos.shape[1]
    reward = np.zeros((B, K), np.float32)
    one = np.float32(1.0)
    for b in range(B):
        if not alive[b]:
            continue
        pr, pc = prey[b, 0], prey[b, 1]
        if not turns or turn[b] == K - 1:
            t[b] += 1
        if turns:
            turn[b] = (turn[b] + 1) % K
        escaped = prey_moved[b] and (pr == 0 or pr == S - 1 or pc == 0 or pc == S - 1)
        caught = _held(occ, b, pr, pc, moves, S + 2) >= need
        outcome[b] = COLLISION if crash[b] else ESCAPE if escaped else SUCCESS if caught else \
            TIMEOUT if t[b] >= max_steps else ACTIVE
        paid = outcome[b] == ACTIVE or (timeout_running and outcome[b] == TIMEOUT)
        dc = np.float32(0.0)
        if hybrid:
            tr, tc = 0, 0
            for k in range(K):
                tr += pos[b, k, 0]
                tc += pos[b, k, 1]
            if rounded:
                dc = np.float32(max(abs(pr - (2 * tr + K) // (2 * K)), abs(pc - (2 * tc + K) // (2 * K))))
            else:
                dc = np.float32(max(abs(K * pr - tr), abs(K * pc - tc))) / np.float32(K)
        for k in range(K):
            if not movers[b, k]:
                continue
            if outcome[b] == SUCCESS:
                reward[b, k] = one
            elif paid:
                shaped = one / (one + np.float32(_cheb(pos[b, k, 0], pos[b, k, 1], pr, pc)))
                reward[b, k] = shaped / (one + dc) if hybrid else shaped
    return reward


# ---------------------------------------------------------------------- from the env's tensors
def tables(env) -> tuple:
    """``observe``'s tables for ``env`` (a :class:`~torchrl_falcon.envs.PursuitEnv`), built once."""
    if env._kernel_tables is None:
        board, K, S = env._board, env.num_predators, env.size
        span = K * (S - 1)  # the exact CAT's offsets K·prey - Σ pos
        grid = torch.arange(-span, span + 1)
        offsets = torch.stack(torch.meshgrid(grid, grid, indexing="ij"), -1)
        cat = compass_bearing(offsets, env.bearing_rule).flatten() if env.cat_position != "rounded" \
            else torch.zeros(0, dtype=torch.long)
        start, starts = 0, {}
        for name, dim in env.part_dims.items():
            starts[name], start = start, start + dim
        env._kernel_tables = (
            board.moves.cpu().numpy(), board.wall.cpu().numpy(), board.bearing_table.cpu().numpy(), cat.numpy(),
            np.asarray([starts.get(p, -1) for p in PARTS], np.int64), env.distance_bins or 0,
            env._others.cpu().numpy(), env.part_dims.get("other_bearings", 0) // 8)
    return env._kernel_tables


def observation(env) -> tuple[dict, dict]:
    """``env._observation(slice(None))`` through :func:`observe`: the agents' and the root's entries."""
    moves, wall, bearing, cat, starts, n_bins, others, n_other = tables(env)
    K = env.num_predators
    obs, amask, mask, code, terminated, truncated, t = (torch.from_numpy(a) for a in observe(
        *(x.numpy() for x in (env._pos, env._prey, env._outcome, env._occ, env._t, env._turn)), env.size,
        moves, wall, bearing, cat, starts, n_bins, others, n_other, env._nearest_others,
        env.cat_position == "rounded", env._follow_prey, env.mask_occupied, env.move_order == "turns",
        env.observation_dim))
    parts, start = {}, 0
    for name, dim in env.part_dims.items():  # views of the observation, as the torch code's
        parts[name], start = obs[..., start:start + dim], start + dim
    code, terminated, truncated = code[:, None], terminated[:, None], truncated[:, None]
    team = lambda x: x[:, None].expand(-1, K, 1).clone()  # noqa: E731
    agents = dict(observation=obs, **parts, action_mask=amask, mask=mask, success=team(code == SUCCESS),
                  outcome=team(code), done=team(terminated | truncated), terminated=team(terminated),
                  truncated=team(truncated))
    root = dict(outcome=code, step_count=t[:, None], done=terminated | truncated, terminated=terminated,
                truncated=truncated)
    return agents, root


def step(env, action: torch.Tensor):
    """``env._step`` through the kernels above; the prey policy (any callable) runs as in the
    torch code, on every field, where a field's prey moves."""
    moves, S, K = tables(env)[0], env.size, env.num_predators
    a, pos, prey, occ = action.numpy(), env._pos.numpy(), env._prey.numpy(), env._occ.numpy()
    outcome, t, turn = env._outcome.numpy(), env._t.numpy(), env._turn.numpy()
    alive = outcome == ACTIVE
    turns = env.move_order == "turns"
    need = env.capture_neighbours
    if turns:
        movers = alive[:, None] & (np.arange(K) == turn[:, None])
        move(pos, a, movers, prey, prey, env._follow_prey, moves, S, occ)
        crash = collided(pos, pos, occ, False, S)
        moved = prey_due(alive, turn, crash, prey, occ, need, moves, S, K)
        if moved.any():
            new = env._prey_step(env._prey, env._pos, env._occ).numpy()
            prey[moved] = new[moved]
    else:
        before, movers = pos.copy(), np.repeat(alive[:, None], K, 1)
        if env.move_order == "simultaneous":  # the prey chooses from the positions before the moves
            new = env._prey_step(env._prey, env._pos, env._occ).numpy()
            move(pos, a, movers, prey, new, env._follow_prey, moves, S, occ)
        else:
            move(pos, a, movers, prey, prey, env._follow_prey, moves, S, occ)
            new = env._prey_step(env._prey, env._pos, env._occ).numpy()
        prey[alive] = new[alive]
        crash = collided(pos, before, occ, env.swap_collision, S)
        moved = np.ones_like(alive)
    reward = settle(alive, movers, crash, moved, turns, pos, prey, occ, outcome, t, turn, need, env.max_steps,
                    env._hybrid, env.cat_position == "rounded", env.timeout_reward == "running", moves, S)
    return env._observe(reward=torch.from_numpy(reward))
