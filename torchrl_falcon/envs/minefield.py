"""Multi-agent minefield navigation (Section V of Xiao & Tan), batched over fields."""
from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ._base import BatchedGridEnv
from ._grid import (
    BEARING_RULES,
    DIRECTIONS,
    MAX_SIZE,
    OffsetTables,
    chebyshev,
    compass_bearing,
    free_runs,
    neighbour_tables,
    write_gif,
)
from .minefield_dynamics import MinefieldDynamics
from .minefield_kernels import ACTIVE, COLLISION, MINE, SUCCESS, TIMEOUT  # noqa: F401  (the outcome codes)

#: values of ``("agents", "outcome")``.
OUTCOMES = ("active", "success", "mine", "collision", "timeout")

#: the paper's four fields (Section V-E): name -> (size, num_mines).
PRESETS = {"16x16": (16, 10), "32x32": (32, 20), "48x48": (48, 30), "64x64": (64, 40)}

#: the five actions, as heading changes in 45° units (turn -90°, -45°, 0°, +45°, +90°).
TURNS = (-2, -1, 0, 1, 2)
NUM_ACTIONS = len(TURNS)

_OPTIONS = {
    "reward_scheme": ("immediate", "delayed"),
    "initial_heading": ("random", "target"),
    "move_order": ("simultaneous", "sequential", "turns"),
    "bearing_rule": BEARING_RULES,
    "vehicle_sonar": ("vehicles", "vehicles_or_boundary"),
}


class MinefieldEnv(MinefieldDynamics, BatchedGridEnv):
    """Minefield navigation for teams of vehicles, ``B`` fields stepped at once.

    Each trial places ``num_mines`` mines, one target and ``num_agents`` vehicles on
    distinct random cells of a ``size × size`` field. Every step each active vehicle
    turns by −90°, −45°, 0°, +45° or +90° (actions 0-4) and moves one cell. A vehicle
    ends its trial on reaching the target (success, reward 1), on entering a mine
    (reward 0), on sharing a cell with another active vehicle anywhere but on the
    target (both fail, reward 0), or when ``max_steps`` steps have passed (time-out,
    reward ``U``). An ended vehicle is removed from the field: it stays done, takes
    no more actions and no other vehicle's sonar sees it. A field is done when all
    its vehicles are.

    **Observation** ``("agents", "observation")`` ``[B, K, D]``, all in ``[0, 1]``,
    is the concatenation of these parts, each also exposed under its own key:

    * ``mine_sonar`` (5): sonars at −90°, −45°, 0°, +45°, +90° from the heading read
      ``1 / (1 + d)``, ``d`` the number of free cells before the nearest mine or the
      field's edge (1.0 when the next cell is a mine or off the field);
    * ``vehicle_sonar`` (5): the same five rays seeing only other active vehicles
      (mines are transparent to them); 0 when no vehicle is on the ray, or, with
      ``vehicle_sonar="vehicles_or_boundary"``, the edge reading as the lab code does;
    * ``target_bearing`` (8): one-hot of the target's compass bearing relative to the
      heading, index 0 straight ahead, then clockwise in 45° steps (2 = right,
      6 = left);
    * ``target_range`` (1, only with ``target_range=True``): ``1 / (1 + r)``, or
      ``1 / (1 + min(r, target_range_cap))`` with a cap: ``target_range_cap=2`` tells
      only whether the vehicle is next to the target (0.5) or not (1/3).

    So ``D = 18`` (19 with the range). Distances are Chebyshev (8-way moves).

    **Reward.** ``U = 1 / (1 + r)`` with ``r`` the remaining Chebyshev distance to the
    target after the move. ``"immediate"``: every step that does not end the vehicle
    gives ``U``. ``"delayed"``: those steps give 0. In both, success gives 1, a mine or
    a collision 0, a time-out ``U``, and an ended vehicle 0 afterwards.

    **Done keys.** A success, mine or collision *terminates* a vehicle; a time-out
    *truncates* it. Root ``done`` is set when every vehicle of the field is done;
    root ``truncated`` when that happened with at least one time-out.

    **Other keys** (under ``"agents"`` unless noted): ``action_mask`` ``[B, K, 5]``
    (the actions whose move stays on the field; all five when none does, and every
    action then turns the vehicle in place), ``mask`` ``[B, K]`` (vehicle active),
    ``success`` ``[B, K, 1]``, ``outcome`` ``[B, K, 1]`` (index into
    :data:`OUTCOMES`), ``shortest_path`` ``[B, K, 1]`` (Chebyshev distance from the
    start to the target, the denominator of the paper's normalized steps),
    ``steps`` ``[B, K, 1]`` (sense-act cycles the vehicle has taken), and root
    ``step_count`` ``[B, 1]``.

    **Choices the paper leaves open**, each a keyword (defaults in brackets):

    * ``initial_heading`` [``"random"``]: one of the 8 compass headings at random, or
      ``"target"``: facing the target's bearing (as the lab code starts vehicles).
    * ``move_order`` [``"simultaneous"``]: all vehicles move at once and collide when
      they share a cell afterwards; ``"sequential"``: vehicles move one after another
      in index order (a Python loop over the K vehicles, each a batched op), each
      colliding with whoever stands on its new cell at that moment (every vehicle chose
      its action from the field as it was before anyone moved); ``"turns"``: the
      vehicles take turns, one move per env step, and each senses the field as the
      vehicles before it left it (the paper's "every individual AV repeats the cycles of
      sense, act, and learn"). The vehicle whose turn it is is the lowest-index active
      one that has not moved in this round; ``mask`` is True for it alone, so a learner
      learns its transition only and the others' actions are ignored. It collides with
      a vehicle on the cell it enters (always a cell on its own vehicle-sonar rays), it
      times out after its own ``max_steps``-th move, and a trial takes up to
      ``K · max_steps`` env steps (``step_count`` counts env steps).
    * ``swap_collision`` [False]: also fail two vehicles that swap cells in one step.
    * ``bearing_rule`` [``"round"``]: the angle rounded to the nearest 45°, or the lab
      code's ``"octant"`` rule (see :func:`~torchrl_falcon.envs._grid.compass_bearing`).
    * ``vehicle_sonar`` [``"vehicles"``], ``target_range`` [False], ``target_range_cap`` [None] as
      above.
    * ``min_start_distance`` [1]: the smallest Chebyshev distance from a vehicle's
      start to the target; layouts are redrawn until it holds.
    * ``lookahead`` [False]: a **domain-knowledge aid** the paper does not describe, the
      one-step lookahead of the public reimplementation of this paper and of the authors'
      lab code (``docs/FALCON_NOTES.md``). With it the env also emits
      ``("agents", "lookahead")`` ``[B, K, 5]``: for each action the Q value that the aid
      injects when acting, 0.0 for a move onto a mine, 1.0 for a move onto the target,
      NaN where it says nothing (a free cell, or a move off the field). A policy that
      supports it (``TDFalconPolicy``, the BP/RPROP learners' acting policy) acts on
      these values in place of its own; learning never reads them. Never use it for a
      headline result.

    A move that would leave the field is blocked: the vehicle turns but stays in its
    cell. ``action_mask`` marks those moves so that a masked policy never makes them.

    On the CPU the step and the observation run as compiled loops
    (:mod:`~torchrl_falcon.envs.minefield_kernels`); on other devices as batched torch code
    (:class:`~torchrl_falcon.envs.minefield_dynamics.MinefieldDynamics`). Both give the same bits.

    Args:
        num_agents: vehicles per field ``K >= 1``.
        size: side of the square field, 2 to 1,024. Ignored when ``preset`` is given.
        num_mines: mines per field. Ignored when ``preset`` is given.
        max_steps: sense-act cycles per trial before a time-out.
        reward_scheme: ``"immediate"`` or ``"delayed"``.
        preset: one of :data:`PRESETS` (``"16x16"`` … ``"64x64"``) to set the
            paper's size and mine count, or None.
        batch_size: ``[B]``, the number of independent fields.
        device: torch device of every tensor.
        seed: seed of the env's own ``torch.Generator`` (None: drawn at random).

    Examples:
        >>> from torchrl.envs import check_env_specs
        >>> env = MinefieldEnv(num_agents=4, batch_size=[8], seed=0)
        >>> check_env_specs(env)  # logs "check_env_specs succeeded!"
        >>> td = env.rollout(30, break_when_any_done=False)
        >>> td["next", "agents", "reward"].shape
        torch.Size([8, 30, 4, 1])
    """

    def __init__(
        self,
        *,
        num_agents: int = 1,
        size: int = 16,
        num_mines: int = 10,
        max_steps: int = 30,
        reward_scheme: Literal["immediate", "delayed"] = "immediate",
        preset: str | None = None,
        initial_heading: Literal["random", "target"] = "random",
        move_order: Literal["simultaneous", "sequential", "turns"] = "simultaneous",
        swap_collision: bool = False,
        bearing_rule: Literal["round", "octant"] = "round",
        vehicle_sonar: Literal["vehicles", "vehicles_or_boundary"] = "vehicles",
        target_range: bool = False,
        target_range_cap: int | None = None,
        min_start_distance: int = 1,
        lookahead: bool = False,
        batch_size: int | tuple[int] | list[int] | torch.Size = (1,),
        device: str | torch.device | None = "cpu",
        seed: int | None = None,
    ):
        if preset is not None:
            if preset not in PRESETS:
                raise ValueError(f"preset={preset!r} is not valid; expected one of {tuple(PRESETS)}")
            size, num_mines = PRESETS[preset]
        for name, value in (("num_agents", num_agents), ("size", size), ("num_mines", num_mines),
                            ("max_steps", max_steps), ("min_start_distance", min_start_distance)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name}={value!r} must be an int")
        if num_agents < 1:
            raise ValueError(f"num_agents={num_agents} must be >= 1")
        if not 2 <= size <= MAX_SIZE:
            raise ValueError(f"size={size} must be in [2, {MAX_SIZE}]")
        if num_mines < 0:
            raise ValueError(f"num_mines={num_mines} must be >= 0")
        if max_steps < 1:
            raise ValueError(f"max_steps={max_steps} must be >= 1")
        if num_mines + 1 + num_agents > size * size:
            raise ValueError(
                f"num_mines + 1 target + num_agents = {num_mines + 1 + num_agents} cells do not fit "
                f"on a {size}x{size} field ({size * size} cells); lower num_mines or num_agents"
            )
        if not 1 <= min_start_distance <= size - 1:
            raise ValueError(f"min_start_distance={min_start_distance} must lie in [1, size-1={size - 1}]")
        for name, value in (("reward_scheme", reward_scheme), ("initial_heading", initial_heading),
                            ("move_order", move_order), ("bearing_rule", bearing_rule),
                            ("vehicle_sonar", vehicle_sonar)):
            if value not in _OPTIONS[name]:
                raise ValueError(f"{name}={value!r} is not valid; expected one of {_OPTIONS[name]}")
        for name, value in (("swap_collision", swap_collision), ("target_range", target_range),
                            ("lookahead", lookahead)):
            if not isinstance(value, bool):
                raise ValueError(f"{name}={value!r} must be a bool")
        if target_range_cap is not None:
            if isinstance(target_range_cap, bool) or not isinstance(target_range_cap, int) or target_range_cap < 2:
                raise ValueError(f"target_range_cap={target_range_cap!r} must be None or an int >= 2")
            if not target_range:
                raise ValueError(f"target_range_cap={target_range_cap} needs target_range=True")
        batch_size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"batch_size={list(batch_size)} must be [B] with B >= 1")
        super().__init__(device=device, batch_size=batch_size)
        self.num_agents, self.size, self.num_mines, self.max_steps = num_agents, size, num_mines, max_steps
        self.reward_scheme, self.initial_heading, self.move_order = reward_scheme, initial_heading, move_order
        self.swap_collision, self.bearing_rule, self.vehicle_sonar = swap_collision, bearing_rule, vehicle_sonar
        self.target_range, self.min_start_distance = target_range, min_start_distance
        self.target_range_cap = target_range_cap
        self.lookahead = lookahead
        self.agent_names = [f"vehicle_{i}" for i in range(num_agents)]
        self.group_map = {"agents": self.agent_names}
        self.observation_dim = 18 + int(target_range)
        #: the parts of the observation, in the order it concatenates them: name -> dims.
        self.part_dims = dict(mine_sonar=5, vehicle_sonar=5, target_bearing=8)
        if target_range:
            self.part_dims["target_range"] = 1
        self._rng = torch.Generator(device=self.device)
        self._action_rng = torch.Generator(device=self.device)
        self._dirs = DIRECTIONS.to(self.device)
        self._turns = torch.tensor(TURNS, device=self.device)
        self._eye = torch.eye(num_agents, dtype=torch.bool, device=self.device)
        self._offsets = OffsetTables(size, self.device)
        self._rays = (torch.arange(8, device=self.device)[:, None] + self._turns) % 8  # [heading, action]
        #: 1 / (1 + d) for every free-run length d a sonar can read
        self._inverse = 1.0 / (1.0 + torch.arange(size + 1, device=self.device).float())
        # one-hot bearing relative to the heading, at [absolute bearing * 8 + heading]
        relative = (torch.arange(8)[:, None] - torch.arange(8)) % 8
        self._bearing_onehot = torch.nn.functional.one_hot(relative.flatten(), 8).float().to(self.device)
        reach = self._offsets.reach.long()
        if target_range_cap is not None:
            reach = reach.clamp(max=target_range_cap)
        self._range_code = 1.0 / (1.0 + reach.float())  # the target range part, per offset code
        self._inside = (neighbour_tables(size, self.device)[0] != size * size).T.contiguous()  # [cell, direction]
        #: whether the step and the observation run as compiled kernels (on the CPU)
        self._compiled = self.device.type == "cpu"
        self._terminal = torch.tensor([o not in (ACTIVE, TIMEOUT) for o in range(len(OUTCOMES))], device=self.device)
        self._make_specs()
        self._init_state()
        self.set_seed(int(torch.empty((), dtype=torch.int64).random_().item()) if seed is None else seed)

    # ------------------------------------------------------------------ specs and state
    def _make_specs(self) -> None:
        K, S, dev = self.num_agents, self.size, self.device

        def unit(*shape):
            return Bounded(0.0, 1.0, shape=shape, dtype=torch.float32, device=dev)

        def flag(*shape):
            return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

        def count(high, *shape):
            return Bounded(0, high, shape=shape, dtype=torch.int64, device=dev)

        parts = dict(observation=unit(K, self.observation_dim), mine_sonar=unit(K, 5),
                     vehicle_sonar=unit(K, 5), target_bearing=unit(K, 8))
        if self.target_range:
            parts["target_range"] = unit(K, 1)
        if self.lookahead:  # NaN where the aid says nothing
            parts["lookahead"] = Unbounded(shape=(K, NUM_ACTIONS), dtype=torch.float32, device=dev)
        agents = Composite(
            **parts, action_mask=flag(K, NUM_ACTIONS), mask=flag(K), success=flag(K, 1),
            outcome=Categorical(len(OUTCOMES), shape=(K, 1), dtype=torch.int64, device=dev),
            shortest_path=count(S - 1, K, 1), steps=count(self.max_steps, K, 1), shape=(K,),
        )
        self.full_observation_spec_unbatched = Composite(agents=agents, step_count=count(
            self.max_steps * (K if self.move_order == "turns" else 1), 1))
        self.full_action_spec_unbatched = Composite(
            agents=Composite(action=Categorical(NUM_ACTIONS, shape=(K,), dtype=torch.int64, device=dev),
                             shape=(K,)))
        self.full_reward_spec_unbatched = Composite(
            agents=Composite(reward=unit(K, 1), shape=(K,)))
        self.full_done_spec_unbatched = Composite(
            done=flag(1), terminated=flag(1), truncated=flag(1),
            agents=Composite(done=flag(K, 1), terminated=flag(K, 1), truncated=flag(K, 1), shape=(K,)))

    def _init_state(self) -> None:
        B, K, S, dev = self.batch_size[0], self.num_agents, self.size, self.device
        self._mines = torch.zeros(B, S, S, dtype=torch.bool, device=dev)
        self._tables = neighbour_tables(S, dev)
        self._runs = free_runs(self._mines, self._tables)  # [B, 8, S*S]
        self._target = torch.zeros(B, 2, dtype=torch.long, device=dev)
        self._pos = torch.zeros(B, K, 2, dtype=torch.long, device=dev)
        self._heading = torch.zeros(B, K, dtype=torch.long, device=dev)
        self._outcome = torch.zeros(B, K, dtype=torch.long, device=dev)
        self._steps = torch.zeros(B, K, dtype=torch.long, device=dev)
        self._shortest = torch.zeros(B, K, dtype=torch.long, device=dev)
        self._t = torch.zeros(B, dtype=torch.long, device=dev)
        self._init_turns(self.move_order == "turns", K)
        self._init_runtime(K, NUM_ACTIONS)

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._rng.manual_seed(int(seed))
        # actions drawn by rand_action come from a second stream, so that seeding the env
        # fixes random rollouts too, without coupling them to the layout stream.
        self._action_rng.manual_seed(int(seed) ^ 0x5DEECE66D)

    # ------------------------------------------------------------------ checkpoints and reset
    _STATE = ("_mines", "_runs", "_target", "_pos", "_heading", "_outcome", "_steps", "_shortest", "_t")
    _RNGS = ("_rng", "_action_rng")

    def _random_layout(self, n: int) -> dict:
        S, M, K, dev = self.size, self.num_mines, self.num_agents, self.device
        cells = torch.empty(n, M + 1 + K, 2, dtype=torch.long, device=dev)
        todo = torch.arange(n, device=dev)
        for _ in range(1000):
            keys = torch.rand(todo.numel(), S * S, generator=self._rng, device=dev)
            idx = keys.topk(M + 1 + K, dim=-1).indices
            cells[todo] = torch.stack((idx // S, idx % S), -1)
            far = chebyshev(cells[todo, M + 1 : M + 1 + K], cells[todo, M : M + 1]) >= self.min_start_distance
            todo = todo[~far.all(-1)]
            if todo.numel() == 0:
                break
        else:
            raise RuntimeError(
                f"could not place vehicles at min_start_distance={self.min_start_distance} from the "
                f"target in 1000 draws; lower min_start_distance or num_agents")
        mines = torch.zeros(n, S * S, dtype=torch.bool, device=dev)
        mines.scatter_(1, cells[:, :M, 0] * S + cells[:, :M, 1], True)
        positions, target = cells[:, M + 1 : M + 1 + K], cells[:, M]
        if self.initial_heading == "random":
            headings = torch.randint(0, 8, (n, K), generator=self._rng, device=dev)
        else:
            headings = compass_bearing(target[:, None] - positions, self.bearing_rule)
        return dict(mines=mines.view(n, S, S), target=target, positions=positions, headings=headings)

    def _place(self, ids, *, mines, target, positions, headings) -> None:
        self._mines[ids] = mines
        self._runs[ids] = free_runs(mines, self._tables)
        self._target[ids] = target
        self._pos[ids] = positions
        self._heading[ids] = headings
        self._outcome[ids] = ACTIVE
        self._steps[ids] = 0
        self._t[ids] = 0
        self._turn[ids] = 0
        self._shortest[ids] = chebyshev(positions, target[:, None])

    def target_distance(self) -> torch.Tensor:
        """``[B, K]``: each vehicle's Chebyshev distance to its field's target now (where an
        ended vehicle stopped, until its field is reset).

        Examples:
            >>> env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
            >>> _ = env.reset()
            >>> d = env.target_distance()
            >>> d.shape, bool((d >= 1).all())
            (torch.Size([3, 2]), True)
        """
        return chebyshev(self._pos, self._target[:, None])

    def reset_from_layout(
        self,
        *,
        mines: torch.Tensor,
        target: torch.Tensor,
        positions: torch.Tensor,
        headings: torch.Tensor | None = None,
        env_ids: torch.Tensor | list[int] | None = None,
    ) -> TensorDictBase:
        """Start a trial from a given layout in fields ``env_ids`` (all fields by default).

        Args:
            mines: bool grid ``[n, size, size]``, or mine cells ``[n, M, 2]`` (any count M).
            target: target cell ``[n, 2]``.
            positions: vehicle cells ``[n, K, 2]``.
            headings: compass headings ``[n, K]`` in ``0..7`` (0 = north, clockwise);
                by default they follow ``initial_heading``.
            env_ids: the ``n`` fields to reset; the others keep running.

        Returns the reset tensordict of the whole batch, as :meth:`reset` does.

        Examples:
            >>> env = MinefieldEnv(size=5, num_mines=1)
            >>> td = env.reset_from_layout(mines=torch.tensor([[[2, 2]]]),
            ...     target=torch.tensor([[0, 2]]), positions=torch.tensor([[[4, 2]]]),
            ...     headings=torch.tensor([[0]]))
            >>> td["agents", "mine_sonar"][0, 0, 2].item()  # mine just ahead, d = 1
            0.5
        """
        B, K, S, dev = self.batch_size[0], self.num_agents, self.size, self.device
        ids = torch.arange(B, device=dev) if env_ids is None else torch.as_tensor(env_ids, device=dev).long()
        if ids.ndim != 1 or ids.numel() == 0 or ids.min() < 0 or ids.max() >= B or ids.unique().numel() != ids.numel():
            raise ValueError(f"env_ids={env_ids!r} must be distinct field indices in [0, {B})")
        n = ids.numel()
        mines, target, positions = (torch.as_tensor(x, device=dev) for x in (mines, target, positions))
        if mines.dtype == torch.bool:
            if mines.shape != (n, S, S):
                raise ValueError(f"mines grid has shape {tuple(mines.shape)}; expected ({n}, {S}, {S})")
            grid = mines
        else:
            if mines.ndim != 3 or mines.shape[0] != n or mines.shape[2] != 2:
                raise ValueError(f"mines has shape {tuple(mines.shape)}; expected a bool grid ({n}, {S}, {S}) "
                                 f"or cells ({n}, M, 2)")
            self._check_cells("mines", mines)
            grid = torch.zeros(n, S * S, dtype=torch.bool, device=dev)
            grid.scatter_(1, (mines[..., 0] * S + mines[..., 1]).long(), True)
            grid = grid.view(n, S, S)
        if target.shape != (n, 2):
            raise ValueError(f"target has shape {tuple(target.shape)}; expected ({n}, 2)")
        if positions.shape != (n, K, 2):
            raise ValueError(f"positions has shape {tuple(positions.shape)}; expected ({n}, {K}, 2)")
        target, positions = self._check_cells("target", target), self._check_cells("positions", positions)
        flat = lambda c: c[..., 0] * S + c[..., 1]  # noqa: E731
        on_mine = grid.flatten(1).gather(1, torch.cat((flat(positions), flat(target)[:, None]), 1))
        if on_mine.any():
            raise ValueError("a vehicle or the target lies on a mine; every object needs its own cell")
        occupied = torch.cat((flat(positions), flat(target)[:, None]), 1).sort(-1).values
        if (occupied[:, 1:] == occupied[:, :-1]).any():
            raise ValueError("two vehicles, or a vehicle and the target, share a cell")
        if headings is None:
            headings = (torch.randint(0, 8, (n, K), generator=self._rng, device=dev)
                        if self.initial_heading == "random"
                        else compass_bearing(target[:, None] - positions, self.bearing_rule))
        headings = torch.as_tensor(headings, device=dev)
        if headings.shape != (n, K) or headings.is_floating_point() or headings.min() < 0 or headings.max() > 7:
            raise ValueError(f"headings must be integers in [0, 7] of shape ({n}, {K}); got "
                             f"{tuple(headings.shape)} {headings.dtype}")
        return self._reset_fields(ids, dict(mines=grid, target=target, positions=positions, headings=headings.long()))

    def _check_cells(self, name: str, cells: torch.Tensor) -> torch.Tensor:
        if cells.is_floating_point() or cells.dtype == torch.bool:
            raise ValueError(f"{name} must hold integer cells; got dtype {cells.dtype}")
        if cells.numel() and (cells.min() < 0 or cells.max() >= self.size):
            raise ValueError(f"{name} has cells outside [0, {self.size - 1}]")
        return cells.long()

    # ------------------------------------------------------------------ helpers
    def render(self, mode: str = "rgb_array", env_index: int = 0, cell: int = 16) -> np.ndarray:
        """RGB ``uint8`` frame ``[size*cell, size*cell, 3]`` of field ``env_index``.

        Mines are black squares, the target is green, each active vehicle has its own
        colour with a white spoke pointing along its heading, and ended vehicles are grey.
        """
        if mode != "rgb_array":
            raise ValueError(f"mode={mode!r} is not supported; only 'rgb_array'")
        if not 0 <= env_index < self.batch_size[0]:
            raise ValueError(f"env_index={env_index} must lie in [0, {self.batch_size[0]})")
        if cell < 4:
            raise ValueError(f"cell={cell} must be >= 4 pixels")
        S = self.size
        img = np.full((S * cell, S * cell, 3), 255, dtype=np.uint8)
        img[::cell, :] = 220
        img[:, ::cell] = 220

        def paint(r, c, color, inset=1):
            img[r * cell + inset:(r + 1) * cell - inset, c * cell + inset:(c + 1) * cell - inset] = color

        for r, c in self._mines[env_index].nonzero().tolist():
            paint(r, c, (30, 30, 30), inset=cell // 4)
        tr, tc = self._target[env_index].tolist()
        paint(tr, tc, (40, 180, 60))
        palette = [(214, 39, 40), (31, 119, 180), (255, 127, 14), (148, 103, 189),
                   (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207)]
        pos, heading = self._pos[env_index].tolist(), self._heading[env_index].tolist()
        outcome = self._outcome[env_index].tolist()
        for k, ((r, c), h, o) in enumerate(zip(pos, heading, outcome)):
            color = palette[k % len(palette)] if o == ACTIVE else (160, 160, 160)
            paint(r, c, color, inset=max(2, cell // 8))
            # heading: a white spoke from the centre towards the edge of the cell
            dr, dc = DIRECTIONS[h].tolist()
            cy, cx = r * cell + cell // 2, c * cell + cell // 2
            for t in range(cell // 2 - max(2, cell // 8)):
                y, x = cy + dr * t, cx + dc * t
                img[y - 1:y + 1, x - 1:x + 1] = 255
        return img


def rollout_gif(env: EnvBase, path: str, policy=None, env_index: int = 0, max_steps: int | None = None,
                fps: float = 4.0, cell: int = 16) -> str:
    """Play one trial of field ``env_index`` and write it to a GIF at ``path``.

    ``policy`` is any TensorDict module (or callable ``td -> td``) writing
    ``("agents", "action")``; None plays masked random actions. Works for every env of
    this package that has ``render(env_index=..., cell=...)``.

    Examples:
        >>> import tempfile, os
        >>> env = MinefieldEnv(num_agents=2, seed=0)
        >>> path = rollout_gif(env, os.path.join(tempfile.mkdtemp(), "trial.gif"))
    """
    from torchrl.envs.utils import step_mdp

    max_steps = env.max_steps if max_steps is None else max_steps
    td = env.reset()
    frames = [env.render(env_index=env_index, cell=cell)]
    for _ in range(max_steps):
        td = policy(td) if policy is not None else env.rand_action(td)
        td = env.step(td)
        frames.append(env.render(env_index=env_index, cell=cell))
        if td["next", "done"][env_index].all():
            break
        td = step_mdp(td)
    return write_gif(frames, path, fps=fps)
