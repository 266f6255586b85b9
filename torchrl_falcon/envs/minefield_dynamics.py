"""The minefield's dynamics: a step (move, outcomes, rewards) and the observation.

Two implementations of one rule set. On the CPU the env runs the compiled loops of
:mod:`.minefield_kernels`; on any other device, the batched torch code here, which is also
the reference the kernels are tested against bit for bit.
"""
from __future__ import annotations

import torch
from tensordict import TensorDictBase

from . import minefield_kernels as kernels
from ._grid import chebyshev, edge_runs
from .minefield_kernels import ACTIVE, COLLISION, MINE, SUCCESS, TIMEOUT


class MinefieldDynamics:
    """The step and observation of :class:`~torchrl_falcon.envs.MinefieldEnv` (a mixin over its state)."""
    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._compiled:
            return self._step_compiled(tensordict.get(("agents", "action"), None))
        action = self._check_action(tensordict.get(("agents", "action"), None))
        alive = self._outcome == ACTIVE
        pos_before = self._pos.clone() if self.swap_collision else self._pos
        self._t += (alive.any(-1)).long()
        if self.move_order == "turns":
            return self._step_turn(action, alive, pos_before)
        if self.move_order == "simultaneous":
            self._move(action, alive)
            ended = self._resolve(alive, pos_before)
        else:
            ended = torch.zeros_like(alive)
            for k in range(self.num_agents):
                mover = torch.zeros_like(alive)
                mover[:, k] = alive[:, k]
                self._move(action, mover)
                ended |= self._resolve(mover, pos_before, others=alive & ~ended)
        self._steps += alive.long()
        timeout = alive & ~ended & (self._t >= self.max_steps)[:, None]
        return self._observe(reward=self._reward(alive, timeout))

    def _step_compiled(self, action: torch.Tensor | None) -> TensorDictBase:
        """The step on the CPU: :func:`.minefield_kernels.step` (what the torch code below does),
        then :func:`.minefield_kernels.observe`."""
        action = self._check_action(action, values=False).contiguous()
        turns, dirs, inverse = self._tables_np()[:3]
        reward = kernels.step(kernels.MOVE_ORDERS.index(self.move_order), self.swap_collision,
                              self.reward_scheme == "immediate", self.max_steps, action.numpy(),
                              *(x.numpy() for x in (self._pos, self._heading, self._outcome, self._steps, self._t,
                                                    self._turn, self._target, self._mines)), turns, dirs, inverse)
        if reward.size == 0 and action.numel():  # an action out of range: the torch check names it
            self._check_action(action)
        return self._observe(reward=torch.from_numpy(reward))

    def _tables_np(self) -> tuple:
        """The kernels' constant tables (numpy views of the env's)."""
        if getattr(self, "_kernel_tables", None) is None:
            tab = self._offsets
            self._kernel_tables = tuple(x.numpy() for x in (
                self._turns, self._dirs, self._inverse, self._rays, tab.bearing[self.bearing_rule], tab.ray,
                tab.reach, self._range_code))
        return self._kernel_tables

    def _step_turn(self, action, alive, pos_before) -> TensorDictBase:
        """``move_order="turns"``: the vehicle whose turn it is moves; the turn passes on."""
        index = self._agent_index
        mover = self._turn_mask(alive, slice(None))
        self._move(action, mover)
        ended = self._resolve(mover, pos_before, others=alive)
        self._steps += mover.long()
        timeout = mover & ~ended & (self._steps >= self.max_steps)
        reward = self._reward(mover | ended, timeout)
        still = self._outcome == ACTIVE
        later = still & (index > self._turn[:, None])
        # the next active vehicle after this one, or the first of a new round.
        self._turn = torch.where(later.any(-1), later.int().argmax(-1), still.int().argmax(-1))
        return self._observe(reward=reward)

    def _reward(self, moved: torch.Tensor, timeout: torch.Tensor) -> torch.Tensor:
        """Rewards ``[B, K]`` of the vehicles that ``moved`` (or were hit) this step."""
        self._outcome[timeout] = TIMEOUT
        outcome = self._outcome
        utility = 1.0 / (1.0 + chebyshev(self._pos, self._target[:, None]).float())
        running = moved & (outcome == ACTIVE)
        step_u = utility if self.reward_scheme == "immediate" else torch.zeros_like(utility)
        reward = torch.where(moved & (outcome == SUCCESS), 1.0,
                             torch.where(timeout, utility, torch.where(running, step_u, 0.0)))
        return reward

    def _move(self, action: torch.Tensor, mover: torch.Tensor) -> None:
        heading = (self._heading + self._turns[action]) % 8
        dest = self._pos + self._dirs[heading]
        inside = ((dest >= 0) & (dest < self.size)).all(-1)
        self._heading = torch.where(mover, heading, self._heading)
        self._pos = torch.where((mover & inside)[..., None], dest, self._pos)

    def _resolve(self, mover, pos_before, others=None) -> torch.Tensor:
        """Outcomes of the vehicles in ``mover`` that just moved; returns who ended."""
        S = self.size
        if others is None:
            others = mover
        at_target = mover & (self._pos == self._target[:, None]).all(-1)
        cell = self._pos[..., 0] * S + self._pos[..., 1]
        on_mine = mover & self._mines.flatten(1).gather(1, cell) & ~at_target
        # pairs (i, j) of distinct vehicles, i moving, j still on the field, on one cell.
        eye = self._eye
        meet = (cell[:, :, None] == cell[:, None, :]) & ~eye
        if self.swap_collision:
            before = pos_before[..., 0] * S + pos_before[..., 1]
            swap = (cell[:, :, None] == before[:, None, :]) & (before[:, :, None] == cell[:, None, :]) & ~eye
            meet = meet | (swap & mover[:, None, :])
        meet = meet & mover[:, :, None] & others[:, None, :] & ~at_target[:, :, None] & ~on_mine[:, :, None]
        crash = meet.any(-1) | (meet.any(-2) & others & ~at_target)
        for code, hit in ((SUCCESS, at_target), (MINE, on_mine), (COLLISION, crash & ~on_mine & ~at_target)):
            self._outcome = torch.where(hit, code, self._outcome)
        return at_target | on_mine | crash

    # ------------------------------------------------------------------ observation
    _observe_subset = False  # observing every field costs less than merging the reset ones in

    def _observation(self, ids) -> tuple[dict, dict]:
        if self._compiled and ids == slice(None):
            return self._observation_compiled()
        # Table lookups (built once in __init__) stand in for the per-step chains of small ops:
        # at the batch sizes runs use, a step costs its op count, not its arithmetic.
        S, tab = self.size, self._offsets
        pos, heading, outcome = self._pos[ids], self._heading[ids], self._outcome[ids]
        n, K = pos.shape[:2]
        active = outcome == ACTIVE
        rays = self._rays[heading]  # [n, K, 5] absolute ray directions
        cell = pos[..., 0] * S + pos[..., 1]
        runs = self._runs[ids].flatten(1).gather(1, (rays * (S * S) + cell[..., None]).flatten(1)).view(n, K, 5)
        code = tab.code(pos)
        to_target = tab.zero + tab.code(self._target[ids])[:, None] - code  # [n, K] offset codes
        parts = dict(mine_sonar=self._inverse[runs.long()],
                     vehicle_sonar=self._vehicle_sonar(pos, code, rays, active),
                     target_bearing=self._bearing_onehot[tab.bearing[self.bearing_rule][to_target] * 8 + heading])
        if self.target_range:
            parts["target_range"] = self._range_code[to_target][..., None]
        inside = self._inside[cell[..., None], rays]  # [n, K, 5]: the moves that stay on the field
        action_mask = inside | ~inside.any(-1, keepdim=True)
        oc = outcome[..., None]
        terminated, truncated = self._terminal[oc], oc == TIMEOUT
        done = terminated | truncated
        extra = {}
        if self.lookahead:
            extra["lookahead"] = self._lookahead(ids, pos[:, :, None] + self._dirs[rays], inside)
        agents = dict(
            observation=torch.cat(list(parts.values()), -1), **parts, action_mask=action_mask, **extra,
            # clones: these would otherwise be views of state buffers that change in place.
            mask=self._turn_mask(active, ids) if self.move_order == "turns" else active,
            success=oc == SUCCESS, outcome=oc.clone(),
            shortest_path=self._shortest[ids][..., None].clone(), steps=self._steps[ids][..., None].clone(),
            done=done, terminated=terminated, truncated=truncated,
        )
        all_done = done.all(-2)
        root_trunc = all_done & truncated.any(-2)
        root = dict(step_count=self._t[ids][:, None].clone(), done=all_done,
                    terminated=all_done & ~root_trunc, truncated=root_trunc)
        return agents, root

    def _observation_compiled(self) -> tuple[dict, dict]:
        _, dirs, inverse, rays, bearing, ray_of, reach, range_code = self._tables_np()
        out = [torch.from_numpy(a) for a in kernels.observe(
            self.move_order == "turns", self.vehicle_sonar == "vehicles_or_boundary", int(self.target_range),
            self.lookahead, *(x.numpy() for x in (
                self._pos, self._heading, self._outcome, self._steps, self._shortest, self._t, self._turn,
                self._target, self._runs, self._mines)), rays, inverse, bearing, ray_of, reach, range_code,
            self._offsets.width, self._offsets.zero, dirs)]
        (obs, mine_sonar, vehicle_sonar, target_bearing, target_range, lookahead, action_mask, mask, success,
         outcome, shortest, steps, done, terminated, truncated, step_count, root_done, root_term, root_trunc) = out
        parts = dict(mine_sonar=mine_sonar, vehicle_sonar=vehicle_sonar, target_bearing=target_bearing)
        if self.target_range:
            parts["target_range"] = target_range
        extra = dict(lookahead=lookahead) if self.lookahead else {}
        agents = dict(observation=obs, **parts, action_mask=action_mask, **extra, mask=mask, success=success,
                      outcome=outcome, shortest_path=shortest, steps=steps, done=done, terminated=terminated,
                      truncated=truncated)
        return agents, dict(step_count=step_count, done=root_done, terminated=root_term, truncated=root_trunc)

    def _lookahead(self, ids, dest: torch.Tensor, inside: torch.Tensor) -> torch.Tensor:
        """The aid's injected Q per action ``[n, K, 5]`` for the moves to ``dest`` (``inside``: on the
        field): 0 onto a mine, 1 onto the target, else NaN."""
        S = self.size
        d = dest.clamp(0, S - 1)
        cell = (d[..., 0] * S + d[..., 1]).flatten(1)
        mine = self._mines[ids].flatten(1).gather(1, cell).view(inside.shape) & inside
        target = (dest == self._target[ids][:, None, None]).all(-1)
        out = torch.full(inside.shape, float("nan"), device=dest.device)
        return out.masked_fill(mine, 0.0).masked_fill(target, 1.0)

    def _vehicle_sonar(self, pos: torch.Tensor, code: torch.Tensor, rays: torch.Tensor,
                       active: torch.Tensor) -> torch.Tensor:
        """``[n, K, 5]`` sonar of each vehicle ``i`` along its rays: the nearest active vehicle ``j``
        on the ray, from the offset codes ``code`` ``[n, K]`` of their cells."""
        tab = self._offsets
        offset = tab.zero + code[:, None, :] - code[:, :, None]  # [n, i, j]: j seen from i
        on_ray = (tab.ray[offset][:, :, None, :] == rays[..., None]) & active[:, None, None, :]  # [n, i, 5, j]
        nearest = torch.where(on_ray, tab.reach[offset][:, :, None, :], float("inf")).amin(-1)  # [n, K, 5]
        if self.vehicle_sonar == "vehicles_or_boundary":
            K = self.num_agents
            edge = edge_runs(pos[:, :, None].expand(-1, K, 5, 2), rays, self.size).float()
            return 1.0 / (1.0 + torch.minimum(nearest - 1.0, edge))
        return 1.0 / nearest  # 1 / (1 + d) with d = nearest - 1 free cells; 0 when none is seen
