"""The pursuit observation on the CPU, as one Numba loop over fields and predators.

:meth:`PursuitEnv._observation` builds Table II's state (sonar, prey bearing, the other
predators' or the CAT's bearing, the optional prey distance and distance bins), the action
mask, the turn mask and the done flags from a few dozen small tensor operations per step; on
the CPU :func:`observe` forms the same values in one pass, reading the same tables (the
padded grid's occupancy, the bearing of every offset), and the torch code stays for other
devices (``tests/envs/test_pursuit_kernels.py`` compares the two bit for bit).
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
