"""Multi-predator / prey pursuit (Section VI of Xiao & Tan), batched over fields."""
from __future__ import annotations

from typing import Literal

import numpy as np
import torch
from tensordict import TensorDictBase
from torchrl.data import Bounded, Categorical, Composite

from ._base import BatchedGridEnv
from ._grid import BEARING_RULES, MAX_SIZE
from ._pursuit_board import Board, part_dims
from .minefield import rollout_gif  # noqa: F401  (the GIF helper is generic; re-exported here)
from . import pursuit_kernels as kernels
from .prey import NUM_ACTIONS, PREY_POLICIES, STAY, PreyPolicy
from .pursuit_kernels import ACTIVE, COLLISION, ESCAPE, SUCCESS, TIMEOUT

#: values of the team ``outcome`` (root and ``("agents", "outcome")``).
OUTCOMES = ("active", "success", "collision", "escape", "timeout")

#: the state strategies of Table II.
STATES = ("non_cooperative", "all_bearing", "cat")

_OPTIONS = {
    "state": STATES,
    "move_order": ("simultaneous", "predators_first", "turns"),
    "prey_start": ("center", "random"),
    "predator_start": ("spread", "random"),
    "bearing_rule": BEARING_RULES,
    "cat_position": ("rounded", "mean"),
    "vacated_prey_cell": ("blocked", "free"),
    "reward": (None, "individual", "hybrid"),
    "timeout_reward": ("zero", "running"),
}


class PursuitEnv(BatchedGridEnv):
    """Predators/prey pursuit: ``K`` predators try to surround an escaping prey, ``B`` fields at once.

    On a ``size × size`` field, every step each predator and the prey take one of 9
    actions: a one-cell move in compass direction ``0..7`` (N, NE, E, …, NW, clockwise)
    or 8 = stay. Nobody leaves the field. The trial ends for the whole team with

    * **success** when the prey is surrounded: all 8 of its neighbour cells hold a
      predator, so it cannot move. A prey on an edge cell has already escaped (below),
      so the walls never help; with ``K < 8`` success is impossible. ``capture_neighbours=n``
      (default 8, the paper) relaxes this to "at least ``n`` of the 8 neighbour cells hold
      a predator", which defines a capture for smaller teams (``n <= K``; with ``n < 8`` the
      prey is caught while it could still move: a changed rule, not the paper's);
    * **collision** when two predators share a cell after a move (and, with
      ``swap_collision=True``, when two swap cells);
    * **escape** when the prey stands on any edge cell of the field;
    * **timeout** after ``max_steps`` steps. Collision takes precedence over escape,
      escape over success (they cannot coincide), and all three over the time-out.

    **Moves.** A predator's move is blocked (it stays) when it would leave the field or
    enter the prey's cell; ``("agents", "action_mask")`` marks the moves that are surely
    blocked in the current state. With ``mask_occupied=True`` (a domain-knowledge aid, off
    by default) it also masks every move into a cell another predator holds, which the
    sonar shows; under ``move_order="turns"`` that leaves no collision possible. The prey
    may enter an in-field cell no predator holds.
    ``move_order`` [``"simultaneous"``]: the prey chooses from the same positions the
    predators saw and is moved first; a predator entering the prey's new cell is blocked,
    and so is one entering the cell the prey just left unless ``vacated_prey_cell="free"``
    (the paper does not say; ``"free"`` treats the prey's vacated cell like a predator's,
    which another predator may enter in the same step, and then the move onto the prey's
    current cell stays unmasked: it succeeds when the prey leaves). With the default
    ``"blocked"`` no capture can follow a prey move (the cell it left is a neighbour that
    nobody may enter), and the escape prey never stays next to a capturable ring
    (``benchmarks/pursuit_oracle.py --census``), so against it capture is impossible.
    ``"predators_first"``: predators move, then the prey reacts to where they went.
    ``"turns"``: the predators take turns, one move per env step in index order, each
    sensing the field as the predators before it left it, and the prey moves after the
    last predator of each round; ``mask`` is True for the predator whose turn it is alone,
    so a learner learns its transition only. A predator that enters another's cell
    collides (always a neighbour cell its sonar shows), a capture counts as soon as a move
    completes the ring, and ``step_count`` counts rounds (``max_steps`` rounds per trial,
    ``K`` env steps each).
    The prey policy is pluggable (``prey_policy``): ``"escape"``
    (:class:`~torchrl_falcon.envs.prey.EscapePrey`: the legal move maximizing the total
    Chebyshev distance to the predators, ties uniformly at random from a seeded
    generator), ``"random"``, ``"stationary"``, or any callable of the
    :class:`~torchrl_falcon.envs.prey.PreyPolicy` form.

    **Start.** The prey starts on one of the 1 (odd ``size``) or 4 (even ``size``)
    central cells, uniformly (``prey_start="random"``: any non-edge cell). With
    ``predator_start="spread"`` the predators stand on the perimeter walked clockwise
    from the top-left corner (``P = 4(size−1)`` cells), at cells ``(o + ⌊kP/K⌋) mod P``
    for a random offset ``o``: evenly spread like Fig. 11, rotated per trial;
    ``"random"``: ``K`` distinct perimeter cells. Needs ``K <= P``.

    **Distances** are Chebyshev (8-way moves; adjacent = 1): ``d^i`` from predator ``i``
    to the prey, ``d^c`` from the centre of the agent team (CAT) to the prey. The CAT is
    the mean predator cell, rounded half up to a cell (``cat_position="rounded"``,
    default) or kept exact (``"mean"``: ``d^c`` real, "on the prey" only when the mean
    equals the prey cell).

    **Observation** (Table II), ``("agents", "observation")`` ``[B, K, D]`` in ``[0, 1]``,
    the concatenation of the parts below, each also under its own key:

    * ``prey_distance`` (2, ``"non_cooperative"``, or any state with ``prey_distance=True``):
      ``D = (1/(1+d), 1 − 1/(1+d))``;
    * ``sonar`` (16): ``S^i``, ``a_j = 1`` when a predator stands on the neighbour cell in
      direction ``j`` (``d_j = 1``), then the 8 complements ``1 − a_j``. The sonar sees
      predators only, not the prey nor the walls;
    * ``prey_bearing`` (8): ``B^i``, one-hot of the compass bearing from the predator to
      the prey (``bearing_rule`` as in :func:`~torchrl_falcon.envs._grid.compass_bearing`);
    * ``other_bearings`` (``"all_bearing"``): ``B^o``, the other predators' ``B^j``
      concatenated, 8 per predator, for the others ``j ≠ i`` in index order, so
      ``8(K−1)`` = 56 for 8 predators. Table II prints ``B^o = (b_8 … b_31)``, 24 values,
      i.e. 3 others, and the text speaks of "an 8×8 state space"; neither matches 8
      predators. ``other_bearings=n`` keeps only the ``n`` predators nearest to ``i``
      (Chebyshev, ties by index, nearest first): ``n=3`` gives Table II's 24;
    * ``cat_bearing`` (9, ``"cat"``): ``B^c``, one-hot of the bearing from the CAT to the
      prey, index 8 when the CAT is on the prey.

    * ``distance_bins`` (``n``, any state with ``distance_bins=n``): one-hot of
      ``min(d^i, n)``, i.e. one bin per distance ``1 … n−1`` and one for ``d^i >= n``.
      Unlike ``D``, two bins differ by a whole unit of ``|x|``, so a state vigilance above
      ``1 − 1/|x|`` keeps the distances apart (``n = 2``: next to the prey or not).

    So ``D`` = 26 (non-cooperative), ``24 + 8(K−1)`` (all-bearing) or 33 (CAT), 2 more with
    ``prey_distance=True`` and ``n`` more with ``distance_bins=n``. Both switches are
    deviations: Table II gives the cooperative states no distance, while their hybrid reward
    depends on it (the pursuit README measures what that does to the Q values).

    **Reward** per predator, after the move: ``1/(1+d^i)`` (non-cooperative) or the
    hybrid ``1/((1+d^i)(1+d^c))`` (all-bearing, CAT) while the trial runs; 1 to all on
    success; 0 to all on every failure, the time-out included (``timeout_reward="zero"``;
    ``"running"`` pays the running reward at the time-out step instead); 0 after the trial
    ended. Under ``move_order="turns"`` a step pays its mover only, so the time-out's 0 lands
    on the last predator's move alone.
    (The paper says the hybrid formula is 1 at a capture; with adjacent = 1 it is 1/2
    there, so the success reward is set to 1 by rule.) ``reward="individual"`` or
    ``"hybrid"`` gives any state the other formula (a deviation from Table II, to tell the
    team payoff apart from the state).

    **Keys.** Under ``"agents"`` ``[B, K, …]``: ``observation`` and its parts,
    ``action_mask`` (9), ``mask`` (trial running), ``success``, ``outcome`` (index into
    :data:`OUTCOMES`), ``reward``, ``done``/``terminated``/``truncated`` (the team's, per
    predator); at the root ``[B, 1]``: ``outcome``, ``step_count`` and the done keys.
    Success, collision and escape *terminate*; the time-out *truncates*. ``state_dict()``
    holds the game and the generators; after ``load_state_dict`` the next full reset
    resumes the saved trials, as in ``MinefieldEnv``.

    On the CPU the step (the prey policy aside) and the observation run as compiled loops
    (:mod:`~torchrl_falcon.envs.pursuit_kernels`); on other devices as batched torch code.
    Both give the same bits.

    Args:
        num_predators: predators per field ``K >= 1`` (``>= 2`` for ``"all_bearing"``).
        size: side of the square field, 4 to 1,024.
        max_steps: steps per trial before the time-out (paper: 30).
        state: ``"non_cooperative"``, ``"all_bearing"`` or ``"cat"`` (Table II).
        prey_policy: a name in :data:`~torchrl_falcon.envs.prey.PREY_POLICIES` or a callable
            (default ``"escape"``).
        prey_pause: the probability, drawn per prey move from the prey generator, that the
            prey stays put whatever its policy chose: a float in ``[0, 1)`` (default 0, the
            paper's prey). The catchable stand-in's escape prey pauses a share of its moves.
        move_order: ``"simultaneous"`` (default), ``"predators_first"`` or ``"turns"``.
        prey_start: ``"center"`` (default) or ``"random"``.
        predator_start: ``"spread"`` (default) or ``"random"``.
        bearing_rule: ``"round"`` (default: nearest 45°) or the lab code's ``"octant"``.
        cat_position: ``"rounded"`` (default) or ``"mean"``.
        other_bearings: None (default: all ``K−1`` others) or the number of nearest others.
        swap_collision: also fail predators that swap cells (default False).
        vacated_prey_cell: with simultaneous moves, whether a predator may enter the cell
            the prey leaves in the same step: ``"blocked"`` (default) or ``"free"``.
        capture_neighbours: how many of the prey's 8 neighbour cells must hold a predator
            for a capture: an int in ``[1, min(8, num_predators)]``, or None (default: 8,
            the paper's "completely surrounded").
        prey_distance: add the non-cooperative state's ``D`` to the ``"all_bearing"`` or
            ``"cat"`` state (default False, Table II).
        distance_bins: None (default, Table II) or an int ``n`` in ``[2, size−1]``: append
            the one-hot distance part (a deviation, like ``prey_distance``).
        reward: None (default: Table II, ``"individual"`` for the non-cooperative state and
            ``"hybrid"`` for the others), ``"individual"`` (``1/(1+d^i)``) or ``"hybrid"``
            (``1/((1+d^i)(1+d^c))``).
        timeout_reward: ``"zero"`` (default: a time-out is a failure, paid 0 like the
            paper's collision and escape; the paper does not say) or ``"running"`` (the
            time-out step pays the running reward, as if the trial went on).
        mask_occupied: also mask the moves into a cell another predator holds (default
            False: the paper's predators may collide; True is a domain-knowledge aid for
            diagnosis, never a headline setting).
        batch_size: ``[B]``, the number of independent fields.
        device: torch device of every tensor.
        seed: seeds the layout, prey and ``rand_action`` generators (None: at random).

    Examples:
        >>> from torchrl.envs import check_env_specs
        >>> env = PursuitEnv(num_predators=8, state="cat", batch_size=[4], seed=0)
        >>> check_env_specs(env)  # logs "check_env_specs succeeded!"
        >>> td = env.rollout(30, break_when_any_done=False)
        >>> td["next", "agents", "observation"].shape
        torch.Size([4, 30, 8, 33])
    """

    def __init__(
        self,
        *,
        num_predators: int = 8,
        size: int = 16,
        max_steps: int = 30,
        state: Literal["non_cooperative", "all_bearing", "cat"] = "non_cooperative",
        prey_policy: Literal["escape", "random", "stationary"] | PreyPolicy = "escape",
        prey_pause: float = 0.0,
        move_order: Literal["simultaneous", "predators_first", "turns"] = "simultaneous",
        prey_start: Literal["center", "random"] = "center",
        predator_start: Literal["spread", "random"] = "spread",
        bearing_rule: Literal["round", "octant"] = "round",
        cat_position: Literal["rounded", "mean"] = "rounded",
        other_bearings: int | None = None,
        swap_collision: bool = False,
        vacated_prey_cell: Literal["blocked", "free"] = "blocked",
        capture_neighbours: int | None = None,
        prey_distance: bool = False,
        distance_bins: int | None = None,
        reward: Literal["individual", "hybrid"] | None = None,
        timeout_reward: Literal["zero", "running"] = "zero",
        mask_occupied: bool = False,
        batch_size: int | tuple[int] | list[int] | torch.Size = (1,),
        device: str | torch.device | None = "cpu",
        seed: int | None = None,
    ):
        for name, value in (("num_predators", num_predators), ("size", size), ("max_steps", max_steps)):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name}={value!r} must be an int")
        if num_predators < 1:
            raise ValueError(f"num_predators={num_predators} must be >= 1")
        if not 4 <= size <= MAX_SIZE:
            raise ValueError(f"size={size} must be in [4, {MAX_SIZE}]")
        if num_predators > 4 * (size - 1):
            raise ValueError(f"num_predators={num_predators} predators do not fit on the {4 * (size - 1)} "
                             f"edge cells of a {size}x{size} field; raise size or lower num_predators")
        if max_steps < 1:
            raise ValueError(f"max_steps={max_steps} must be >= 1")
        for name, value in (("state", state), ("move_order", move_order), ("prey_start", prey_start),
                            ("predator_start", predator_start), ("bearing_rule", bearing_rule),
                            ("cat_position", cat_position), ("vacated_prey_cell", vacated_prey_cell),
                            ("reward", reward), ("timeout_reward", timeout_reward)):
            if value not in _OPTIONS[name]:
                raise ValueError(f"{name}={value!r} is not valid; expected one of {_OPTIONS[name]}")
        if state == "all_bearing" and num_predators < 2:
            raise ValueError(f"state='all_bearing' needs num_predators >= 2; got {num_predators}")
        if other_bearings is not None and (isinstance(other_bearings, bool) or not isinstance(other_bearings, int)
                                           or not 1 <= other_bearings <= num_predators - 1):
            raise ValueError(f"other_bearings={other_bearings!r} must be None or an int in "
                             f"[1, num_predators-1={num_predators - 1}]")
        if capture_neighbours is not None and (
                isinstance(capture_neighbours, bool) or not isinstance(capture_neighbours, int)
                or not 1 <= capture_neighbours <= min(8, num_predators)):
            raise ValueError(f"capture_neighbours={capture_neighbours!r} must be None (all 8) or an int in "
                             f"[1, min(8, num_predators)={min(8, num_predators)}]")
        if not isinstance(swap_collision, bool):
            raise ValueError(f"swap_collision={swap_collision!r} must be a bool")
        if not isinstance(prey_distance, bool):
            raise ValueError(f"prey_distance={prey_distance!r} must be a bool")
        if prey_distance and state == "non_cooperative":
            raise ValueError("prey_distance=True adds D to the 'all_bearing' or 'cat' state; the "
                             "'non_cooperative' state already holds it")
        if distance_bins is not None and (isinstance(distance_bins, bool) or not isinstance(distance_bins, int)
                                          or not 2 <= distance_bins <= size - 1):
            raise ValueError(f"distance_bins={distance_bins!r} must be None or an int in [2, size-1={size - 1}] "
                             "(the farthest Chebyshev distance on the field)")
        if not isinstance(mask_occupied, bool):
            raise ValueError(f"mask_occupied={mask_occupied!r} must be a bool")
        if isinstance(prey_pause, bool) or not isinstance(prey_pause, (int, float)) or not 0 <= prey_pause < 1:
            raise ValueError(f"prey_pause={prey_pause!r} must be a float in [0, 1): the probability that the prey "
                             f"stays put at a move")
        if isinstance(prey_policy, str):
            if prey_policy not in PREY_POLICIES:
                raise ValueError(f"prey_policy={prey_policy!r} is not valid; expected one of "
                                 f"{tuple(PREY_POLICIES)} or a callable")
            prey_policy = PREY_POLICIES[prey_policy]()
        elif not callable(prey_policy):
            raise ValueError(f"prey_policy={prey_policy!r} must be one of {tuple(PREY_POLICIES)} or a callable")
        batch_size = torch.Size([batch_size] if isinstance(batch_size, int) else batch_size)
        if len(batch_size) != 1 or batch_size[0] < 1:
            raise ValueError(f"batch_size={list(batch_size)} must be [B] with B >= 1")
        super().__init__(device=device, batch_size=batch_size)
        self.num_predators, self.size, self.max_steps, self.state = num_predators, size, max_steps, state
        self.prey_policy, self.move_order, self.swap_collision = prey_policy, move_order, swap_collision
        self.prey_pause = float(prey_pause)
        self.prey_start, self.predator_start, self.bearing_rule = prey_start, predator_start, bearing_rule
        self.cat_position, self.vacated_prey_cell = cat_position, vacated_prey_cell
        self.capture_neighbours = 8 if capture_neighbours is None else capture_neighbours
        # the prey's cell blocks a predator for sure unless it may be left in the same step
        self._follow_prey = move_order == "simultaneous" and vacated_prey_cell == "free"
        self.other_bearings = num_predators - 1 if other_bearings is None else other_bearings
        self._nearest_others = other_bearings is not None
        self.agent_names = [f"predator_{i}" for i in range(num_predators)]
        self.group_map = {"agents": self.agent_names}
        self.prey_distance, self.distance_bins = prey_distance, distance_bins
        self.mask_occupied = mask_occupied
        self.reward, self.timeout_reward = reward, timeout_reward
        #: whether the running reward is the hybrid one (Table II unless ``reward`` says otherwise)
        self._hybrid = state != "non_cooperative" if reward is None else reward == "hybrid"
        self.part_dims = part_dims(state, self.other_bearings, prey_distance, distance_bins)
        #: parts that hold n inputs, then their n complements (a learner's "sonar[j]" is then
        #: the bit of direction j with its complement; TDFalconPolicy.for_env reads this)
        self.complemented_parts = ("sonar",)
        self.observation_dim = sum(self.part_dims.values())
        self._rng, self._prey_rng, self._action_rng = (torch.Generator(device=self.device) for _ in range(3))
        K, dev = num_predators, self.device
        self._board = board = Board(size, bearing_rule, cat_position, dev)
        idx = torch.arange(K, device=dev)
        # others[i] = the K-1 predators other than i, in index order
        self._others = (idx[None, :-1] + (idx[None, :-1] >= idx[:, None]).long()) if K > 1 else idx[:, None][:, :0]
        self._make_specs()
        B = self.batch_size[0]
        self._pos = torch.zeros(B, K, 2, dtype=torch.long, device=dev)
        self._occ = torch.zeros(B, board.width ** 2, dtype=torch.int32, device=dev)  # predators per cell
        self._prey = torch.zeros(B, 2, dtype=torch.long, device=dev)
        self._outcome = torch.zeros(B, dtype=torch.long, device=dev)
        self._t = torch.zeros(B, dtype=torch.long, device=dev)
        self._init_turns(move_order == "turns", K)
        self._init_runtime(num_predators, NUM_ACTIONS)
        #: whether the step and the observation run as compiled CPU loops (pursuit_kernels); a
        #: partial reset then observes every field, which costs less than merging the reset ones in
        self._compiled = self.device.type == "cpu"
        self._kernel_tables: tuple | None = None
        self.set_seed(int(torch.empty((), dtype=torch.int64).random_().item()) if seed is None else seed)

    def _make_specs(self) -> None:
        K, dev = self.num_predators, self.device

        def unit(*shape):
            return Bounded(0.0, 1.0, shape=shape, dtype=torch.float32, device=dev)

        def flag(*shape):
            return Categorical(2, shape=shape, dtype=torch.bool, device=dev)

        def outcome(*shape):
            return Categorical(len(OUTCOMES), shape=shape, dtype=torch.int64, device=dev)

        parts = {name: unit(K, dim) for name, dim in self.part_dims.items()}
        agents = Composite(observation=unit(K, self.observation_dim), **parts, action_mask=flag(K, NUM_ACTIONS),
                           mask=flag(K), success=flag(K, 1), outcome=outcome(K, 1), shape=(K,))
        self.full_observation_spec_unbatched = Composite(
            agents=agents, outcome=outcome(1),
            step_count=Bounded(0, self.max_steps, shape=(1,), dtype=torch.int64, device=dev))
        self.full_action_spec_unbatched = Composite(
            agents=Composite(action=Categorical(NUM_ACTIONS, shape=(K,), dtype=torch.int64, device=dev),
                             shape=(K,)))
        self.full_reward_spec_unbatched = Composite(agents=Composite(reward=unit(K, 1), shape=(K,)))
        self.full_done_spec_unbatched = Composite(
            done=flag(1), terminated=flag(1), truncated=flag(1),
            agents=Composite(done=flag(K, 1), terminated=flag(K, 1), truncated=flag(K, 1), shape=(K,)))

    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        # three streams: layouts, prey decisions, and rand_action, so that seeding fixes
        # all three without one consumer shifting the others.
        self._rng.manual_seed(int(seed))
        self._prey_rng.manual_seed(int(seed) ^ 0x2545F491)
        self._action_rng.manual_seed(int(seed) ^ 0x5DEECE66D)

    # ------------------------------------------------------------------ checkpoints and reset
    _STATE = ("_pos", "_prey", "_outcome", "_t", "_occ")
    _RNGS = ("_rng", "_prey_rng", "_action_rng")
    _ACTION_HINT = " (8 = stay)"

    def _place(self, ids: torch.Tensor, *, predators: torch.Tensor, prey: torch.Tensor) -> None:
        self._pos[ids], self._prey[ids] = predators, prey
        self._outcome[ids], self._t[ids], self._turn[ids] = ACTIVE, 0, 0
        self._occ[ids] = self._board.occupancy(self._pos[ids])

    def _random_layout(self, n: int) -> dict:
        S, K, dev = self.size, self.num_predators, self.device
        if self.prey_start == "center":
            lo, hi = (S - 1) // 2, S // 2
            prey = lo + torch.randint(0, hi - lo + 1, (n, 2), generator=self._rng, device=dev)
        else:
            prey = torch.randint(1, S - 1, (n, 2), generator=self._rng, device=dev)
        P = self._board.perimeter.shape[0]
        if self.predator_start == "spread":
            offset = torch.randint(0, P, (n, 1), generator=self._rng, device=dev)
            idx = (offset + torch.arange(K, device=dev) * P // K) % P
        else:
            idx = torch.rand(n, P, generator=self._rng, device=dev).topk(K, dim=-1).indices
        return dict(predators=self._board.perimeter[idx], prey=prey)

    def reset_from_layout(self, *, predators: torch.Tensor, prey: torch.Tensor,
                          env_ids: torch.Tensor | list[int] | None = None) -> TensorDictBase:
        """Start a trial from given cells in fields ``env_ids`` (all fields by default).

        Args:
            predators: predator cells ``[n, K, 2]``, distinct, anywhere on the field.
            prey: prey cell ``[n, 2]``, off the edge and off every predator.
            env_ids: the ``n`` fields to reset; the others keep running.

        Returns the reset tensordict of the whole batch, as :meth:`reset` does.

        Examples:
            >>> env = PursuitEnv(num_predators=2, size=6, state="cat")
            >>> td = env.reset_from_layout(predators=torch.tensor([[[2, 1], [2, 3]]]),
            ...                            prey=torch.tensor([[2, 2]]))
            >>> td["agents", "cat_bearing"][0, 0].argmax().item()  # CAT on the prey
            8
        """
        B, K, S, dev = self.batch_size[0], self.num_predators, self.size, self.device
        ids = torch.arange(B, device=dev) if env_ids is None else torch.as_tensor(env_ids, device=dev).long()
        if ids.ndim != 1 or ids.numel() == 0 or ids.min() < 0 or ids.max() >= B or ids.unique().numel() != ids.numel():
            raise ValueError(f"env_ids={env_ids!r} must be distinct field indices in [0, {B})")
        n = ids.numel()
        predators, prey = torch.as_tensor(predators, device=dev), torch.as_tensor(prey, device=dev)
        if predators.shape != (n, K, 2):
            raise ValueError(f"predators has shape {tuple(predators.shape)}; expected ({n}, {K}, 2)")
        if prey.shape != (n, 2):
            raise ValueError(f"prey has shape {tuple(prey.shape)}; expected ({n}, 2)")
        for name, cells in (("predators", predators), ("prey", prey)):
            if cells.is_floating_point() or cells.dtype == torch.bool:
                raise ValueError(f"{name} must hold integer cells; got dtype {cells.dtype}")
            if cells.min() < 0 or cells.max() >= S:
                raise ValueError(f"{name} has cells outside [0, {S - 1}]")
        predators, prey = predators.long(), prey.long()
        if ((prey == 0) | (prey == S - 1)).any():
            raise ValueError("prey starts on an edge cell, where the trial is already lost; "
                             f"use cells in [1, {S - 2}]")
        cells = torch.cat((predators, prey[:, None]), 1)
        flat = (cells[..., 0] * S + cells[..., 1]).sort(-1).values
        if (flat[:, 1:] == flat[:, :-1]).any():
            raise ValueError("two predators, or a predator and the prey, share a cell")
        return self._reset_fields(ids, dict(predators=predators, prey=prey))

    # ------------------------------------------------------------------ step
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self._check_action(tensordict.get(("agents", "action"), None))
        if self._compiled:
            return kernels.step(self, action.contiguous())
        alive = self._outcome == ACTIVE
        pos, prey, keep = self._pos, self._prey, alive[:, None, None]
        if self.move_order == "turns":
            return self._step_turn(action, alive)
        if self.move_order == "simultaneous":
            new_prey = self._prey_step(prey, pos, self._occ)
            self._pos = torch.where(keep, self._predator_step(action, pos, prey, new_prey), pos)
        else:
            self._pos = torch.where(keep, self._predator_step(action, pos, prey, prey), pos)
            new_prey = self._prey_step(prey, self._pos, self._board.occupancy(self._pos))
        self._prey = torch.where(alive[:, None], new_prey, prey)
        board, self._occ = self._board, self._board.occupancy(self._pos)
        self._t += alive.long()
        S, flat, occ = self.size, board.flat(self._pos), self._occ
        crash = (occ.gather(1, flat) > 1).any(-1)
        if self.swap_collision:
            eye = torch.eye(self.num_predators, dtype=torch.bool, device=self.device)
            before = board.flat(pos)
            swap = (flat[:, :, None] == before[:, None, :]) & (before[:, :, None] == flat[:, None, :]) & ~eye
            crash |= swap.flatten(1).any(-1)
        escaped = ((self._prey == 0) | (self._prey == S - 1)).any(-1)
        return self._settle(alive, alive[:, None].expand_as(flat), crash, escaped)

    def _step_turn(self, action: torch.Tensor, alive: torch.Tensor) -> TensorDictBase:
        """``move_order="turns"``: the predator whose turn it is moves; after the last one, the prey."""
        board, K, S = self._board, self.num_predators, self.size
        mover = self._turn_mask(alive[:, None], slice(None))
        moved = self._predator_step(action, self._pos, self._prey, self._prey)
        self._pos = torch.where(mover[..., None], moved, self._pos)
        self._occ = occ = board.occupancy(self._pos)
        crash = (occ.gather(1, board.flat(self._pos)) > 1).any(-1)
        captured = self._captured()
        end_of_round = alive & (self._turn == K - 1)
        prey_moves = end_of_round & ~crash & ~captured
        if bool(prey_moves.any()):
            self._prey = torch.where(prey_moves[:, None], self._prey_step(self._prey, self._pos, occ), self._prey)
        self._t += end_of_round.long()
        self._turn = torch.where(alive, (self._turn + 1) % K, self._turn)
        escaped = prey_moves & ((self._prey == 0) | (self._prey == S - 1)).any(-1)
        return self._settle(alive, mover, crash, escaped)

    def _settle(self, alive, mover, crash, escaped) -> TensorDictBase:
        """Outcomes after the moves of a step, and the rewards of the predators in ``mover``."""
        board, captured = self._board, self._captured()
        outcome = torch.where(crash, COLLISION, torch.where(
            escaped, ESCAPE, torch.where(captured, SUCCESS, torch.where(self._t >= self.max_steps, TIMEOUT, ACTIVE))))
        self._outcome = torch.where(alive, outcome, self._outcome)
        shaped = board.shaped_reward(self._pos, self._prey, self._hybrid)
        paid = self._outcome == ACTIVE
        if self.timeout_reward == "running":
            paid |= self._outcome == TIMEOUT
        running = (alive & paid)[:, None] & mover
        won = (alive & (self._outcome == SUCCESS))[:, None] & mover
        reward = torch.where(won, 1.0, torch.where(running, shaped, 0.0))
        return self._observe(reward=reward)

    def _predator_step(self, action, pos, prey_old, prey_new) -> torch.Tensor:
        dest = pos + self._board.moves[action]
        inside = ((dest >= 0) & (dest < self.size)).all(-1)
        free = (dest != prey_new[:, None]).any(-1)
        if not self._follow_prey:
            free &= (dest != prey_old[:, None]).any(-1)
        return torch.where((inside & free)[..., None], dest, pos)

    def _prey_step(self, prey, predators, occ) -> torch.Tensor:
        dest = prey[:, None] + self._board.moves  # [B, 9, 2]
        around = self._board.around(prey)
        legal = ~self._board.wall[around] & (occ.gather(1, around) == 0)
        legal[:, STAY] = True
        act = torch.as_tensor(self.prey_policy(prey, predators, legal, self._prey_rng), device=self.device)
        if act.shape != prey.shape[:1] or act.is_floating_point() or act.dtype == torch.bool:
            raise ValueError(f"prey_policy={self.prey_policy!r} returned {act.dtype} actions of shape "
                             f"{tuple(act.shape)}; expected integers of shape ({prey.shape[0]},)")
        act = act.long()
        if ((act < 0) | (act >= NUM_ACTIONS)).any() or not legal.gather(1, act[:, None]).all():
            raise ValueError(f"prey_policy={self.prey_policy!r} chose an illegal move (off the field, onto a "
                             f"predator, or outside 0..{NUM_ACTIONS - 1})")
        if self.prey_pause > 0:
            still = torch.rand(act.shape, generator=self._prey_rng, device=self._prey_rng.device) < self.prey_pause
            act = torch.where(still, STAY, act)
        return dest.gather(1, act[:, None, None].expand(-1, 1, 2)).squeeze(1)

    # ------------------------------------------------------------------ observation
    @property
    def _observe_subset(self) -> bool:
        return not self._compiled

    def _observation(self, ids) -> tuple[dict, dict]:
        if self._compiled and ids == slice(None):
            return kernels.observation(self)
        pos, prey, outcome, occ = self._pos[ids], self._prey[ids], self._outcome[ids], self._occ[ids]
        n, K = pos.shape[:2]
        obs, parts = self._board.state(self.state, pos, prey, occ, self._others, self._nearest_others, self.part_dims)
        dest = self._board.around(pos)  # [n, K, 9]
        action_mask = ~self._board.wall[dest]
        if not self._follow_prey:
            action_mask &= dest != self._board.flat(prey)[:, None, None]
        if self.mask_occupied:  # the sonar's taken neighbour cells (staying keeps the own cell)
            action_mask[..., :STAY] &= parts["sonar"][..., :STAY] < 0.5
        code = outcome[:, None]
        terminated = (code == SUCCESS) | (code == COLLISION) | (code == ESCAPE)
        truncated = code == TIMEOUT
        team = lambda x: x[:, None].expand(n, K, 1).clone()  # noqa: E731
        agents = dict(
            observation=obs, **parts, action_mask=action_mask,
            mask=self._mask(outcome, ids), success=team(code == SUCCESS),
            outcome=team(code), done=team(terminated | truncated), terminated=team(terminated),
            truncated=team(truncated),
        )
        root = dict(outcome=code.clone(), step_count=self._t[ids][:, None].clone(), done=terminated | truncated,
                    terminated=terminated, truncated=truncated)
        return agents, root

    def ring_held(self) -> torch.Tensor:
        """``[B]``: how many of the prey's 8 neighbour cells hold a predator now (a capture
        needs ``capture_neighbours`` of them).

        Examples:
            >>> env = PursuitEnv(batch_size=[2], seed=0)
            >>> _ = env.reset()
            >>> held = env.ring_held()
            >>> held.shape, bool(((held >= 0) & (held <= 8)).all())
            (torch.Size([2]), True)
        """
        return self._board.held(self._occ, self._prey)

    def _captured(self) -> torch.Tensor:
        """``[B]``: at least ``capture_neighbours`` of the prey's 8 neighbour cells hold a predator."""
        return self._board.captured(self._occ, self._prey, self.capture_neighbours)

    def _mask(self, outcome: torch.Tensor, ids) -> torch.Tensor:
        active = (outcome == ACTIVE)[:, None].expand(-1, self.num_predators)
        return self._turn_mask(active, ids) if self.move_order == "turns" else active.clone()

    # ------------------------------------------------------------------ helpers
    def render(self, mode: str = "rgb_array", env_index: int = 0, cell: int = 16) -> np.ndarray:
        """RGB ``uint8`` frame ``[size*cell, size*cell, 3]`` of field ``env_index``.

        Edge cells (where the prey escapes) are shaded, the prey is red, each predator
        has its own colour (grey once the trial ended) and a black dot marks the CAT cell.
        """
        if mode != "rgb_array":
            raise ValueError(f"mode={mode!r} is not supported; only 'rgb_array'")
        if not 0 <= env_index < self.batch_size[0]:
            raise ValueError(f"env_index={env_index} must lie in [0, {self.batch_size[0]})")
        if cell < 4:
            raise ValueError(f"cell={cell} must be >= 4 pixels")
        S = self.size
        img = np.full((S * cell, S * cell, 3), 255, dtype=np.uint8)
        img[:cell], img[-cell:], img[:, :cell], img[:, -cell:] = 235, 235, 235, 235
        img[::cell, :] = 210
        img[:, ::cell] = 210

        def paint(r, c, color, inset):
            img[r * cell + inset:(r + 1) * cell - inset, c * cell + inset:(c + 1) * cell - inset] = color

        active = self._outcome[env_index].item() == ACTIVE
        palette = [(31, 119, 180), (255, 127, 14), (44, 160, 44), (148, 103, 189),
                   (140, 86, 75), (227, 119, 194), (188, 189, 34), (23, 190, 207)]
        for k, (r, c) in enumerate(self._pos[env_index].tolist()):
            paint(r, c, palette[k % len(palette)] if active else (160, 160, 160), max(1, cell // 8))
        pr, pc = self._prey[env_index].tolist()
        paint(pr, pc, (214, 39, 40), max(1, cell // 6))
        K, total = self.num_predators, self._pos[env_index].sum(0)
        cr, cc = torch.div(2 * total + K, 2 * K, rounding_mode="floor").tolist()
        paint(cr, cc, (0, 0, 0), max(1, cell * 3 // 8))
        return img
