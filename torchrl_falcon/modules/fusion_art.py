"""Multi-channel fuzzy ART (fusion ART, Section III of Xiao & Tan) for G networks at once."""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

from .fusion_art_groups import ActionGroups
from .fusion_art_rows import compact, first_max, gather_rows, part_pass
from .fusion_art_since import applies, in_use, patched_winners, weights_state, winner_values

Inputs = Sequence["torch.Tensor | None"]


#: the template learning rules of :class:`FusionART` (``learning_rule``).
LEARNING_RULES = ("fuzzy_and", "replace")


#: a network's template values (``D · N``) up to which a subset's binary overlaps copy the
#: subset's templates out for one batched product instead of one product per network. On this
#: CPU, one thread, 8 or 24 of 80 networks: 1.9-4.8x faster at 3,300-9,900 values, 1.6x to
#: level at 19,800, 1.4x faster to 1.2x slower at 24,000, slower above
#: (``benchmarks/bench_overlap_layout.py``, first table).
_COPY_SUBSET_BELOW = 20_000
#: product size (``S · M · D · rows``) from which sparse 0/1 queries read their overlaps as sums
#: of template rows (:meth:`FusionART._bag_overlaps`); below it the call's fixed cost (finding the
#: ones, the offsets) outweighs the reads it saves. Above it on this CPU: 1.5x faster than the
#: product at 80 networks of 33 dims and 2,000 nodes, 1.7x at 80 dims and 600
#: (``benchmarks/bench_overlap_layout.py``, second table).
_BAG_ABOVE = 1 << 21
#: size of the summed readout (``S · A · rows``) from which each action's competition runs by
#: action group (:attr:`FusionART.grouped_readout`): below it the grouped readout's fixed cost
#: (a dozen small calls) outweighs the ``[S, A, rows]`` sum it saves. 80 networks, 9 actions:
#: 0.81x at 220 nodes, 1.1-1.5x at 500-2,000, 1.74x at 10,000 (``benchmarks/bench_readout_groups.py``);
#: the rule takes it from 417 nodes there.
_GROUPED_ABOVE = 300_000


def _first_max(t: torch.Tensor) -> torch.Tensor:
    """The index of the first largest value along the last dim, as ``t.argmax(-1)`` gives it
    (both are documented to return the first of tied maxima), by ``max``: 1.3-1.5x faster than
    ``argmax`` on CPU over ``[80, 9, 220-9,000]`` readout choices, and over learn's ``[80, N]``
    from 2,000 nodes; at ``[80, 220]`` the two are within noise (0.83x and 1.19x in two runs,
    about 10 µs; ``benchmarks/bench_first_max.py``).

    >>> _first_max(torch.tensor([[1.0, 3.0, 3.0], [float("-inf")] * 3])).tolist()
    [1, 0]
    """
    return t.max(-1).indices


def _overlap(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    """``|x ∧ w_j|`` for queries ``x`` ``[G, M, D]`` and templates ``w`` ``[G, N, D]`` -> ``[G, M, N]``.

    With ``D = 2`` (a value channel ``(Q, 1 - Q)``) as the sum of the two minima, one addition,
    which is what the sum over the last dim gives: a reduction over a dim of 2 is slow on CPU
    (2.4-4x at 80 networks of 500-10,000 nodes; ``benchmarks/bench_readout_groups.py``).

    >>> x, w = torch.tensor([[[0.3, 0.7]]]), torch.tensor([[[0.5, 0.5], [0.1, 0.9]]])
    >>> torch.equal(_overlap(x, w), torch.minimum(x[:, :, None, :], w[:, None]).sum(-1))
    True
    """
    if x.shape[-1] == 2:
        return torch.minimum(x[:, :, None, 0], w[:, None, :, 0]) + torch.minimum(x[:, :, None, 1], w[:, None, :, 1])
    return torch.minimum(x[:, :, None, :], w[:, None]).sum(-1)


def _put_column(t: torch.Tensor, nets: torch.Tensor | None, idx: torch.Tensor, vals: torch.Tensor) -> None:
    """Write ``vals`` ``[S, U]`` into dims-first ``t`` ``[G, U, capacity]`` at node ``idx`` ``[S]`` of
    networks ``nets`` ``[S]`` (None: every network)."""
    g = torch.arange(t.shape[0], device=t.device) if nets is None else nets
    t.index_put_((g[:, None], torch.arange(t.shape[1], device=t.device), idx[:, None]), vals)


def _binary(t: torch.Tensor) -> bool:
    """Whether every value of ``t`` is 0 or 1.

    >>> _binary(torch.tensor([0.0, 1.0])), _binary(torch.tensor([0.5]))
    (True, False)
    """
    return torch.equal(t, (t > 0.5).to(t.dtype))  # 4x faster than ((t == 0) | (t == 1)).all() on CPU


_COMPILED: dict[str, object] = {}

#: how many recent state queries :class:`FusionART` keeps overlaps for.
OVERLAP_CACHE_SIZE = 3


def _pick(t: torch.Tensor, nets: torch.Tensor | None, rows: int | None = None) -> torch.Tensor:
    """The rows of ``t`` ``[G, ...]`` of networks ``nets`` ``[S]`` (None: every network), and of
    those only the first ``rows`` nodes along dim 1 if given.

    ``index_select`` on the sliced view, not ``t[nets, :rows]``: the same copy, 4-6x faster
    on CPU for ``[80, 2048, 30]`` weights (advanced indexing goes through a general gather).
    """
    if rows is None:
        return t if nets is None else t.index_select(0, nets)
    return t[:, :rows] if nets is None else t[:, :rows].index_select(0, nets)


def _kept(t: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """``t`` where ``keep``, else ``-inf``: ``t.masked_fill(~keep, -inf)``, about twice as fast
    on CPU (``torch.where`` with a scalar, and no inverted mask)."""
    return torch.where(keep, t, float("-inf"))


def _onehot_parts(xp: torch.Tensor, slices: list[tuple[int, int]]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """For part dims ``xp`` ``[G, M, U]`` laid out as ``slices`` (P parts): where every value
    is 0 or 1 and no part holds more than one 1, ``(idx, empty)`` ``[G, M, P]``: the dim of
    each part's 1 (its first dim where it has none) and whether it has none; else None.

    >>> xp = torch.tensor([[[0.0, 1.0, 0.0, 0.0]]])
    >>> [t.tolist() for t in _onehot_parts(xp, [(0, 2), (2, 4)])]
    [[[[1, 2]]], [[[False, True]]]]
    >>> _onehot_parts(torch.tensor([[[0.5, 0.0, 1.0, 1.0]]]), [(0, 2), (2, 4)]) is None
    True
    """
    if not bool(((xp == 0) | (xp == 1)).all()):
        return None
    idx, counts = [], []
    for a, size, k in _runs(slices):  # k consecutive parts of one size: one sum and one argmax for all
        block = xp[..., a:a + k * size].unflatten(-1, (k, size))  # [G, M, k, size]
        counts.append(block.sum(-1))
        idx.append(block.argmax(-1) + a + size * torch.arange(k, device=xp.device))
    counts = torch.cat(counts, -1)
    if bool((counts > 1).any()):
        return None
    return torch.cat(idx, -1), counts == 0


def _runs(slices: list[tuple[int, int]]) -> list[tuple[int, int, int]]:
    """``(start, size, count)`` for each run of consecutive, adjacent ``(a, b)`` slices of one size.

    >>> _runs([(0, 2), (2, 4), (4, 12), (12, 14)])
    [(0, 2, 2), (4, 8, 1), (12, 2, 1)]
    """
    runs = []
    for a, b in slices:
        if runs and runs[-1][1] == b - a and runs[-1][0] + runs[-1][1] * runs[-1][2] == a:
            runs[-1][2] += 1
        else:
            runs.append([a, b - a, 1])
    return [tuple(r) for r in runs]


def _stable_topk(T: torch.Tensor, k: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The first ``k`` of ``T.sort(dim=-1, descending=True, stable=True)`` for ``T`` ``[G, N]``.

    ``torch.topk`` breaks ties in no fixed order; here the ``k``-th largest value ``v`` is
    found by ``topk``, every value above it is taken, and of the values equal to it the
    lowest-index ones fill the ``k`` places. Those ``k`` (ascending index) are then sorted
    stably, which is what the full stable sort puts first.
    """
    v = T.topk(k, dim=-1).values[:, -1:]
    above = T > v
    tie = T == v
    take = above | (tie & (tie.cumsum(-1) <= k - above.sum(-1, keepdim=True)))
    idx = take.nonzero()[:, 1].view(T.shape[0], k)
    Ts, o = T.gather(1, idx).sort(dim=-1, descending=True, stable=True)
    return Ts, idx.gather(1, o)


class _OverlapEntry:
    """``|x ∧ w_j|`` ``[G, R]`` of one state query ``x`` ``[G, D]`` against rows ``0..R-1`` of
    the weight tensor ``w`` as it was at in-place version ``version``; only the networks
    in ``filled`` ``[G]`` hold a query (a query of a subset of the networks fills only
    theirs)."""

    __slots__ = ("w", "version", "x", "ov", "filled")

    def __init__(self, w: torch.Tensor, x: torch.Tensor, ov: torch.Tensor, filled: torch.Tensor):
        self.w, self.version, self.x, self.ov, self.filled = w, w._version, x, ov, filled


def _overlap_compiled(x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
    # one fused kernel instead of materializing the [G, M, N, D] minimum: 2.5x at N=1000
    # on CPU (see benchmarks/bench_falcon.py). Compiled once per process, dynamic shapes,
    # so a growing N does not recompile.
    fn = _COMPILED.get("overlap")
    if fn is None:
        fn = _COMPILED["overlap"] = torch.compile(_overlap, dynamic=True)
    return fn(x, w)


def _per_channel(name: str, value, n: int, low: float, high: float, open_low: bool = False) -> tuple[float, ...]:
    values = tuple(float(v) for v in value) if isinstance(value, (list, tuple)) else (float(value),) * n
    if len(values) != n:
        raise ValueError(f"{name}={value!r} has {len(values)} values; expected one per channel ({n})")
    for v in values:
        bad = v != v or v > high or (v <= low if open_low else v < low)
        if bad:
            rng = f"({low}, {high}]" if open_low else f"[{low}, {high}]"
            raise ValueError(f"{name}={value!r} holds {v}; every value must lie in {rng}")
    return values


def _weights_key(w: torch.Tensor, version: int | None = None) -> tuple:
    """What a cache derived from weight tensor ``w`` is valid for: its storage, shape, device and
    in-place version (``version`` instead of the current one, if given)."""
    return w.data_ptr(), w._version if version is None else version, tuple(w.shape), w.device


def _check_keep(keep, num_parts: int) -> tuple[tuple[int, ...], ...]:
    """``readout_fallback_keep`` as a tuple of index tuples, each index one of the ``num_parts`` parts."""
    if not isinstance(keep, (tuple, list)) or any(
            not isinstance(k, (tuple, list)) or any(isinstance(i, bool) or not isinstance(i, int)
                                                    or not 0 <= i < num_parts for i in k) for k in keep):
        raise ValueError(f"readout_fallback_keep={keep!r} must be one sequence per action of indices into "
                         f"part_vigilance (0 to {num_parts - 1})")
    return tuple(tuple(int(i) for i in k) for k in keep)


def _check_parts(parts, dim: int, name: str = "part_vigilance") -> tuple[tuple[tuple[int, ...], float], ...]:
    """``part_vigilance`` (or ``readout_prefer``) as ``((dims, ρ_p), ...)``, checked against the state channel's ``dim``."""
    if not isinstance(parts, (list, tuple)):
        raise ValueError(f"{name}={parts!r} must be a sequence of (dims, rho) pairs")
    out = []
    for part in parts:
        ok = isinstance(part, (list, tuple)) and len(part) == 2 and isinstance(part[0], (list, tuple, range))
        dims = tuple(part[0]) if ok else ()
        ok = ok and len(dims) > 0 and len(set(dims)) == len(dims) and all(
            isinstance(d, int) and not isinstance(d, bool) and 0 <= d < dim for d in dims)
        rho = part[1] if ok else None
        if not ok or isinstance(rho, bool) or not isinstance(rho, (int, float)) or not 0.0 <= rho <= 1.0:
            raise ValueError(f"{name} holds {part!r}; each part must be (dims, rho) with distinct state dims "
                             f"in [0, {dim}) and rho in [0, 1]")
        out.append((dims, float(rho)))
    return tuple(out)


class FusionART(nn.Module):
    """``G`` independent fusion-ART networks with ``C`` input channels, as one module.

    Implements equations (1)-(5) of the paper, batched: code activation
    ``T_j = Σ_k γ_k |x_k ∧ w_jk| / (α_k + |w_jk|)`` (1), competition ``J = argmax_j T_j`` (2),
    readout ``x_k ∧ w_Jk`` (3), template matching ``m_Jk = |x_k ∧ w_Jk| / |x_k| ≥ ρ_k`` (4)
    with reset and search, and template learning
    ``w_Jk ← (1 - β_k) w_Jk + β_k (x_k ∧ w_Jk)`` (5), with ``β = 1`` for an uncommitted node.
    One uncommitted node (all ones) is kept per network, and it competes in (2) like any
    other node; when it wins a learn it becomes committed.

    ``weights[k]`` is a ``[G, capacity, D_k]`` buffer; rows at or beyond
    ``num_committed[g]`` hold the uncommitted template. The capacity doubles when needed
    (buffers are replaced, so ``state_dict`` / ``load_state_dict`` round-trip a grown
    network, and ``.to(device)`` moves it). Nothing loops over networks or nodes. Without
    match tracking every test is local to a node, so the search's outcome (the first
    resonant node in ``T`` order) is one masked ``argmax``; with match tracking the
    candidates are sorted by ``T`` once (stable: ties keep the lower index) and the raised
    vigilance is an exclusive cumulative maximum over that order. Node norms ``|w_jk|`` are
    cached until the weights change. With ``part_vigilance``, where every part of a query is
    one-hot (the pursuit state's sonar pairs, bearing and distance), a node's part match is
    one template value; the nodes that pass the parts every read tests are found from those
    values, and the readout's choice and competitions and the resonance search (without
    match tracking or the overwrite rule) run on them alone, with the same values and
    winners (:attr:`part_index`, :mod:`~torchrl_falcon.modules.fusion_art_rows`). Where every
    committed node's action template is one-hot or 0 (fast learning on one-hot actions), each
    action's competition in the readout runs among that action's nodes, the first largest of
    the rest and the uncommitted node, with the same winners as the ``[G, A, N]`` sum
    (:attr:`grouped_readout`, :mod:`~torchrl_falcon.modules.fusion_art_groups`).

    A channel whose input is ``None`` is presented as ``N`` (all ones), as the paper's
    predicting mode does for the reward field. An input with ``|x_k| = 0`` has match 1.

    **Switches** (all off is "paper mode", equations (1)-(5) verbatim):

    * ``match_tracking`` [False]: when a candidate fails any vigilance test, the state
      vigilance is raised to ``min(m_state + match_tracking_step, 1)`` (if higher) for the
      rest of the search, and falls back to ``ρ`` for the next input (the public
      reimplementation's rule; the paper's "baseline vigilance" hints at it).
    * ``overwrite_on_state_match`` [False]: a committed candidate whose state template
      matches perfectly (``m_state ≥ 1 - 1e-6``) but fails another test is overwritten with
      the input, instead of being reset (the lab code's rule).
    * ``overwrite_channels`` [None]: the channels that must match perfectly for the
      overwrite rule; None is the state channel alone. With one-hot actions, (state,
      action) overwrites only a node of the same state *and* action, so that another
      action in the same state gets a node of its own ("one node per exact (state,
      action)"); with the state alone, that node is overwritten with the new action.
    * ``uncommitted_value`` [None]: the value :meth:`q_values` reads when the uncommitted
      node wins; None reads its template verbatim (eq. 3), which gives 1.0.
    * ``learning_rule`` [``"fuzzy_and"``], per channel: ``"fuzzy_and"`` is eq. (5),
      ``w ← (1-β)w + β(x ∧ w)``; ``"replace"`` is ``w ← (1-β)w + βx``, the learning of
      the non-fuzzy ART variant of the lab's FALCON library. With ``β = 1`` fuzzy AND can
      only lower a template, so a value channel learned that way never raises a Q value;
      ``"replace"`` on the value channel stores the new Q.
    * ``readout_vigilance`` [False]: :meth:`q_values` reads each action's value from its
      node of highest choice, without a vigilance test (eq. 2, as the paper predicts). With
      True, a winner whose state template fails the state channel's vigilance for the
      query (``|x ∧ w| / |x| < ρ_state``: a node the input could not have been learned
      into) is replaced by the uncommitted node, so the action reads as never learned
      there (``uncommitted_value``). :meth:`action_winners` reports the replacement.
    * ``part_vigilance`` [()]: extra vigilance tests on parts of the state channel, as
      ``(dims, ρ_p)`` pairs: a node resonates only if ``|x_p ∧ w_p| / |x_p| ≥ ρ_p`` on the
      dims ``p`` of every part as well (eq. 4 restricted to ``p``; a failed part is a reset
      like any failed test, and under match tracking raises the state vigilance as they do).
      The match of a whole channel counts how much of the input overlaps the template, not
      which dims differ: with one vigilance for the state, a template may absorb inputs that
      differ entirely on a few dims that decide the value (a sonar reading). A part's own
      vigilance bounds how far a node may stretch on those dims. :meth:`q_values` then reads
      each action from its node of highest choice *among the nodes that pass every part
      test* (the uncommitted node always does), so an action is never answered by a node
      that could not have learned the input. None of this is in the paper.
    * ``readout_action_vigilance`` [False]: :meth:`q_values` reads each action ``a`` from its
      node of highest choice among the nodes whose action template passes the action
      channel's vigilance for ``e_a`` (``w_j^a[a] ≥ ρ_a``; the uncommitted node always does).
      In the paper's readout the action term is only part of the choice, so where no node
      of ``a`` resembles the state, a node coded for another action can answer ``Q(s, a)``.
    * ``readout_prefer`` [()]: parts of the state channel, as ``(dims, ρ_p)`` pairs like
      ``part_vigilance``, that :meth:`q_values` prefers but learning does not test: each
      action is read from its node of highest choice among the *committed* nodes that also
      pass these parts, where one exists, and as without them otherwise. Fuzzy AND lets a
      node absorb states that differ on a part that carries little of ``|x|`` (a one-hot
      bearing is 1 of 11 units of a minefield state); such a node then answers for every
      value of that part. Where its other dims hold the state, its choice is close to 1, and
      it outbids every node that holds the part but misses the state elsewhere. This reads
      such nodes only where no committed node that holds the part can answer. None of this
      is in the paper.
    * ``readout_part_fallback`` [False], with ``part_vigilance``: where the readout above
      reads an action from the uncommitted node (no committed node of it that passes the
      parts outbids it: a state never learned in, read as ``uncommitted_value``), read it from the
      action's node of highest choice without the part tests (still a node of the action
      under ``readout_action_vigilance``), as the readout without ``part_vigilance`` would.
      The parts still keep nodes apart in learning, and decide the readout wherever a node
      passes them; only the never-learned states borrow the nearest node's value, so that
      the actions there are not all tied at ``uncommitted_value``. None of this is in the
      paper.
    * ``readout_fallback_keep`` [()], with ``readout_part_fallback``: per action (one entry
      per dim of the action channel), the indices into ``part_vigilance`` of the parts that
      the fallback still tests for that action, e.g. the sonar ray a move takes. The
      fallback then reads ``Q(s, a)`` from the action's node of highest choice among the
      nodes that pass those parts (the uncommitted node always does), and borrows only
      across the other parts. ``()``: the fallback tests no part. None of this is in the
      paper.
    * ``value_readout`` [``"first"``]: the value :meth:`q_values` reads from the winner's
      complement-coded value template ``(w0, w1)``: ``"first"`` is ``w0`` (the lower end
      of the interval ``[w0, 1 - w1]`` the node has absorbed); ``"center"`` is its midpoint
      ``(w0 + 1 - w1) / 2``, as the Python library artlib reads it.

    Args:
        channel_dims: ``D_k`` of each channel, e.g. ``(28, 5, 2)`` for state, action, reward.
        alpha: choice parameters ``α_k > 0`` (a scalar is used for every channel).
        beta: learning rates ``β_k ∈ [0, 1]`` for committed nodes.
        gamma: contributions ``γ_k ∈ [0, 1]``, summing to 1.
        rho: (baseline) vigilances ``ρ_k ∈ [0, 1]``.
        num_networks: ``G``, the number of independent networks.
        initial_capacity: rows allocated at first (committed nodes + the uncommitted one).
        max_nodes: hard cap on committed nodes per network, or None for no cap.
        on_full: at the cap, ``"error"`` raises; ``"skip"`` removes the uncommitted node
            from the search, so the input either resonates with a committed node or is not
            learned (winner ``-1``).
        match_tracking, match_tracking_step, overwrite_on_state_match, overwrite_channels,
            uncommitted_value, learning_rule, value_readout, readout_vigilance, part_vigilance,
            readout_action_vigilance, readout_prefer, readout_part_fallback, readout_fallback_keep: the
            switches above (``learning_rule`` is one name or one per channel; ``part_vigilance``
            dims index the state channel's input).
        state_channel: the channel that match tracking and the overwrite rule look at.
        compile: fuse the fuzzy-AND overlap ``|x ∧ w_j|`` with ``torch.compile`` (a few
            seconds of compilation once per process, then about 2.5x faster at 1,000
            nodes on CPU); False (default) stays in eager PyTorch.
        dtype, device: of the weights (float32 by default).

    Examples:
        >>> net = FusionART((4, 3), alpha=0.001, beta=1.0, gamma=(0.5, 0.5), rho=(0.5, 0.5), num_networks=2)
        >>> x = [torch.tensor([[0.2, 0.6, 0.8, 0.4]] * 2), torch.tensor([[0.0, 1.0, 0.0]] * 2)]
        >>> net.learn(x).tolist(), net.num_committed.tolist()
        ([0, 0], [1, 1])
        >>> net.predict(x).tolist()
        [0, 0]
    """

    def __init__(
        self,
        channel_dims: Sequence[int],
        alpha: float | Sequence[float],
        beta: float | Sequence[float],
        gamma: Sequence[float],
        rho: float | Sequence[float],
        *,
        num_networks: int = 1,
        initial_capacity: int = 16,
        max_nodes: int | None = None,
        on_full: Literal["error", "skip"] = "error",
        match_tracking: bool = False,
        match_tracking_step: float = 0.001,
        overwrite_on_state_match: bool = False,
        overwrite_channels: Sequence[int] | None = None,
        uncommitted_value: float | None = None,
        learning_rule: str | Sequence[str] = "fuzzy_and",
        value_readout: Literal["first", "center"] = "first",
        readout_vigilance: bool = False,
        part_vigilance: Sequence[tuple[Sequence[int], float]] = (),
        readout_action_vigilance: bool = False,
        readout_prefer: Sequence[tuple[Sequence[int], float]] = (),
        readout_part_fallback: bool = False,
        readout_fallback_keep: Sequence[Sequence[int]] = (),
        state_channel: int = 0,
        compile: bool = False,
        dtype: torch.dtype = torch.float32,
        device: str | torch.device | None = None,
    ):
        super().__init__()
        if not isinstance(compile, bool):
            raise ValueError(f"compile={compile!r} must be a bool")
        self._overlap = _overlap_compiled if compile else _overlap
        dims = tuple(channel_dims)
        if not dims or any(isinstance(d, bool) or not isinstance(d, int) or d < 1 for d in dims):
            raise ValueError(f"channel_dims={channel_dims!r} must be a non-empty sequence of ints >= 1")
        C = len(dims)
        self.channel_dims = dims
        self.alpha = _per_channel("alpha", alpha, C, 0.0, float("inf"), open_low=True)
        self.beta = _per_channel("beta", beta, C, 0.0, 1.0)
        self.gamma = _per_channel("gamma", gamma, C, 0.0, 1.0)
        if abs(sum(self.gamma) - 1.0) > 1e-6:
            raise ValueError(f"gamma={gamma!r} sums to {sum(self.gamma)}; the contributions must sum to 1")
        self.rho = _per_channel("rho", rho, C, 0.0, 1.0)
        for name, v, lo in (("num_networks", num_networks, 1), ("initial_capacity", initial_capacity, 2)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise ValueError(f"{name}={v!r} must be an int >= {lo}")
        if max_nodes is not None and (isinstance(max_nodes, bool) or not isinstance(max_nodes, int) or max_nodes < 1):
            raise ValueError(f"max_nodes={max_nodes!r} must be None or an int >= 1")
        if on_full not in ("error", "skip"):
            raise ValueError(f"on_full={on_full!r} is not valid; expected 'error' or 'skip'")
        if not 0.0 <= float(match_tracking_step) <= 1.0:
            raise ValueError(f"match_tracking_step={match_tracking_step!r} must lie in [0, 1]")
        if uncommitted_value is not None and not 0.0 <= float(uncommitted_value) <= 1.0:
            raise ValueError(f"uncommitted_value={uncommitted_value!r} must be None or lie in [0, 1]")
        rules = (learning_rule,) * C if isinstance(learning_rule, str) else tuple(learning_rule)
        if len(rules) != C or any(r not in LEARNING_RULES for r in rules):
            raise ValueError(f"learning_rule={learning_rule!r} must be one of {LEARNING_RULES} or a sequence of "
                             f"{C} of them (one per channel)")
        self.learning_rule = rules
        if value_readout not in ("first", "center"):
            raise ValueError(f"value_readout={value_readout!r} is not valid; expected 'first' or 'center'")
        self.value_readout = value_readout
        if not isinstance(readout_vigilance, bool):
            raise ValueError(f"readout_vigilance={readout_vigilance!r} must be a bool")
        self.readout_vigilance = readout_vigilance
        if not isinstance(readout_action_vigilance, bool):
            raise ValueError(f"readout_action_vigilance={readout_action_vigilance!r} must be a bool")
        self.readout_action_vigilance = readout_action_vigilance
        if not -C <= state_channel < C:
            raise ValueError(f"state_channel={state_channel} must index one of the {C} channels")
        if not dtype.is_floating_point:
            raise ValueError(f"dtype={dtype} must be a floating dtype")
        self.part_vigilance = _check_parts(part_vigilance, dims[state_channel % C])
        self.readout_prefer = _check_parts(readout_prefer, dims[state_channel % C], "readout_prefer")
        if not isinstance(readout_part_fallback, bool):
            raise ValueError(f"readout_part_fallback={readout_part_fallback!r} must be a bool")
        if readout_part_fallback and not self.part_vigilance:
            raise ValueError("readout_part_fallback=True needs part_vigilance: it changes what the readout does "
                             "where no node passes the parts, and there are none")
        self.readout_part_fallback = readout_part_fallback
        self.readout_fallback_keep = _check_keep(readout_fallback_keep, len(self.part_vigilance))
        if self.readout_fallback_keep and not readout_part_fallback:
            raise ValueError("readout_fallback_keep needs readout_part_fallback=True: it names the parts the "
                             "fallback still tests")
        # every part's dims laid end to end (a dim shared by two parts appears in both), and each part's slice:
        # the part_vigilance parts, then the readout_prefer ones
        every = self.part_vigilance + self.readout_prefer
        ends = [0]
        for d, _ in every:
            ends.append(ends[-1] + len(d))
        self._part_layout = (torch.tensor([i for d, _ in every for i in d], dtype=torch.long,
                                          device=device), list(zip(ends[:-1], ends[1:])))
        self.num_networks, self.max_nodes, self.on_full = num_networks, max_nodes, on_full
        self.match_tracking, self.match_tracking_step = bool(match_tracking), float(match_tracking_step)
        self.overwrite_on_state_match = bool(overwrite_on_state_match)
        self.uncommitted_value = None if uncommitted_value is None else float(uncommitted_value)
        self.state_channel = state_channel % C
        if overwrite_channels is None:
            overwrite_channels = (self.state_channel,)
        oc = tuple(overwrite_channels) if isinstance(overwrite_channels, (tuple, list)) else None
        if (not oc or len(set(oc)) != len(oc)
                or any(isinstance(c, bool) or not isinstance(c, int) or not -C <= c < C for c in oc)):
            raise ValueError(f"overwrite_channels={overwrite_channels!r} must be None or a non-empty sequence of "
                             f"distinct channel indices in [{-C}, {C})")
        oc = tuple(sorted(c % C for c in oc))
        self.overwrite_channels = oc
        cap = initial_capacity if max_nodes is None else min(initial_capacity, max_nodes + 1)
        for k, d in enumerate(dims):
            self.register_buffer(f"weights_{k}", torch.ones(num_networks, cap, d, dtype=dtype, device=device))
        self.register_buffer("num_committed", torch.zeros(num_networks, dtype=torch.long, device=device))
        #: learns per network that the overwrite rule stopped (a diagnostic; not saved).
        self.register_buffer("overwrites", torch.zeros(num_networks, dtype=torch.long, device=device),
                             persistent=False)
        self._norm_cache: dict[int, tuple] = {}
        self._binary_cache: dict[int, tuple] = {}  # channel -> (key of its weights, whether all are 0 or 1)
        self._dims_first_cache: dict[int, tuple] = {}  # channel -> (key of its 0/1 weights, them [G, D, capacity])
        # state-channel overlaps |x ∧ w_j| of recent queries (see _state_overlap).
        self._overlap_cache: list[_OverlapEntry] = []
        self._part_w_cache = None  # (key of the state weights, their part dims)
        self._part_wt_cache = None  # the same, dims-first
        self._action_term_cache = None  # (action channel, settings, key of its weights, [G, A, capacity] terms)
        self._groups: ActionGroups | None = None  # the nodes of each action, for the grouped readout
        self._part_cache: list[tuple] = []  # (w, version, rows, nets, x [S, D], matches [[S, rows], ...])
        # the last readout: (settings and weight versions, nets, x, (J, rows), winner values or None)
        self._winners_cache = None
        # the last learn: (weights_state before, after, nets, rows written, found, new), for patch_readout
        self._learned: tuple | None = None
        self._scratch_buf: torch.Tensor | None = None  # see _scratch
        #: candidates ranked before a full sort under match tracking (see _tracked_search).
        self.search_prefix = 32
        #: recent state queries whose overlaps are kept (0 turns the cache off).
        self.overlap_cache_size = OVERLAP_CACHE_SIZE
        #: each action's competition in the readout among the nodes of that action, the others
        #: and the uncommitted node, where every committed node's action template is one-hot or 0
        #: (:mod:`~torchrl_falcon.modules.fusion_art_groups`: the same winners; False: always
        #: the ``[G, A, N]`` sum).
        self.grouped_readout = True
        #: a readout of the query read just before the last learn, over every network, brought
        #: up to date from that readout's winners and the rows the learn wrote
        #: (:mod:`~torchrl_falcon.modules.fusion_art_since`: the same winners). With it, a state
        #: query of the networks read afresh keeps its overlaps beside the other networks' rows
        #: of the kept query it partly matched (see :meth:`_state_overlap`), so that learn finds
        #: every row in one entry. Used from a size (``fusion_art_since.PATCHED_ABOVE``), since
        #: below it the patch costs more than it saves (``benchmarks/bench_large_team.py``).
        self.patch_readout = True
        #: sparse 0/1 queries' overlaps as sums of template rows where cheaper than the product
        #: (:meth:`_bag_overlaps`: the same values; False: always the product).
        self.bag_overlaps = True
        #: part matches by one gather where each part of the query is one-hot or empty
        #: (:meth:`_part_matches_gather`: the same values; False: always ``min``-then-``sum``).
        self.onehot_part_gather = True
        #: read and learn on the rows that pass the query's part tests only, where its parts are
        #: one-hot (:mod:`~torchrl_falcon.modules.fusion_art_rows`: the same values and winners;
        #: False: every row, always).
        self.part_index = True
        #: the part index is used while the most rows left for a query are at most this share
        #: of the rows (above it, gathering them costs more than it saves).
        self.part_index_fraction = 0.5
        #: overlaps ``|x ∧ w|`` as one matrix product where the query and the channel's templates
        #: are all 0 or 1 (:meth:`_multiplies`: the same values; False: always ``min``-then-``sum``).
        #: Such a channel's templates are also kept dims-first (:meth:`_weights_t`): twice their memory.
        self.binary_matmul = True

    # ------------------------------------------------------------------ storage
    @property
    def num_channels(self) -> int:
        return len(self.channel_dims)

    @property
    def weights(self) -> list[torch.Tensor]:
        """The per-channel ``[G, capacity, D_k]`` weight buffers."""
        return [getattr(self, f"weights_{k}") for k in range(self.num_channels)]

    @property
    def capacity(self) -> int:
        return self.weights_0.shape[1]

    def _norms(self, k: int) -> torch.Tensor:
        """``|w_jk|`` ``[G, capacity]``, cached until the weight tensor changes.

        The cache is keyed on the tensor's identity and in-place version counter, so any
        write to the weights (learning, ``load_state_dict``, direct insertion) invalidates it;
        :meth:`learn` refreshes the rows it wrote and re-keys the cache.
        """
        w = getattr(self, f"weights_{k}")
        key = _weights_key(w)
        hit = self._norm_cache.get(k)
        if hit is None or hit[0] != key:
            hit = (key, w.sum(-1))
            self._norm_cache[k] = hit
        return hit[1]

    def _binary_weights(self, k: int) -> bool:
        """Whether every template value of channel ``k`` is 0 or 1, cached like :meth:`_norms`;
        :meth:`learn` keeps the answer current from the rows it writes."""
        w = getattr(self, f"weights_{k}")
        key = _weights_key(w)
        hit = self._binary_cache.get(k)
        if hit is None or hit[0] != key:
            hit = (key, _binary(w))
            self._binary_cache[k] = hit
        return hit[1]

    def _weights_t(self, k: int, rows: int) -> torch.Tensor:
        """Channel ``k``'s first nodes dims-first, ``[G, D, width]`` with ``rows <= width <=
        capacity``, contiguous, cached like :meth:`_norms` (kept for 0/1 templates only, which the
        product reads); :meth:`learn` refreshes the column it writes, and drops the copy when it
        writes past its width. The width runs to the next multiple of 1,024 nodes past ``rows``
        and 1,024 more: the row sums of :meth:`_bag_overlaps` read every column, and the
        capacity, which doubles, can be twice the nodes."""
        w = getattr(self, f"weights_{k}")
        key = _weights_key(w)
        hit = self._dims_first_cache.get(k)
        if hit is None or hit[0] != key or hit[1].shape[-1] < rows:
            width = min(w.shape[1], (rows // 1024 + 2) * 1024)
            hit = (key, w[:, :width].transpose(1, 2).contiguous())
            self._dims_first_cache[k] = hit
        return hit[1]

    def _overlaps(self, k: int, x: torch.Tensor, rows: int, nets: torch.Tensor | None = None,
                  start: int = 0) -> torch.Tensor:
        """``|x ∧ w_j|`` ``[S, M, rows - start]`` of queries ``x`` ``[S, M, D]`` against nodes
        ``start..rows-1`` of channel ``k`` of the networks ``nets`` ``[S]`` (None: all).

        Where :meth:`_multiplies` holds, a matrix product against the cached dims-first
        templates (:meth:`_weights_t`): each row of ``[D, N]`` is one contiguous read, 1.4-1.9x
        faster on CPU than a product with the transposed ``[N, D]`` view at 2,000-9,000 nodes.
        A subset's templates are multiplied in place, one network at a time: copying them out
        first costs more than the product (5.4x at 24 of 80 networks, 9,000 nodes; see
        ``benchmarks/bench_overlap_layout.py``), except for small networks (``D · N`` up to
        ``_COPY_SUBSET_BELOW``), where a product's call costs more than the copy. Otherwise
        ``min``-then-``sum``.
        """
        if not self._multiplies(k, x):
            w = getattr(self, f"weights_{k}")[:, start:rows]
            return self._overlap(x, w if nets is None else w.index_select(0, nets))
        wt = self._weights_t(k, rows)
        bags = self._bag_overlaps(wt, x, rows, nets) if start == 0 else None
        if bags is not None:
            return bags
        wt = wt[:, :, start:rows]
        if nets is None:
            return torch.matmul(x, wt)
        if wt.shape[1] * wt.shape[2] <= _COPY_SUBSET_BELOW:  # small templates: copied out, one product
            return torch.matmul(x, wt.index_select(0, nets))
        if 4 * nets.numel() > 3 * wt.shape[0]:  # most networks: every network's product, then theirs
            every = x.new_zeros(wt.shape[0], *x.shape[1:]).index_copy_(0, nets, x)
            return torch.matmul(every, wt).index_select(0, nets)
        return torch.stack([torch.matmul(x[i], wt[g]) for i, g in enumerate(nets.tolist())]) if nets.numel() \
            else x.new_zeros(0, x.shape[1], rows - start)

    def _bag_overlaps(self, wt: torch.Tensor, x: torch.Tensor, rows: int,
                      nets: torch.Tensor | None) -> torch.Tensor | None:
        """The product of :meth:`_overlaps` as sums of template rows: for 0/1 queries ``x``
        ``[S, M, D]``, ``x · w_j`` is the sum of the dims-first rows ``wt[g, d]`` at the query's
        ones, one ``embedding_bag`` over ``wt`` ``[G, D, width]`` viewed ``[G · D, width]``. It
        reads only those rows (a pursuit state has 10 or 16 ones in 26-80 dims), though each
        whole, to the copy's width. Used where that is at most half the product's reads
        (``2 · ones · width <= S · M · D · rows``) and the product is large (``S · M · D · rows
        >= _BAG_ABOVE``); else None. The sums count ones, so they equal the product exactly."""
        S, M, D = x.shape
        dense = S * M * D * rows
        if not self.bag_overlaps or dense < _BAG_ABOVE:
            return None
        ones = x.reshape(S * M, D).nonzero()  # [nnz, 2]: bag, dim; sorted by bag
        if 2 * ones.shape[0] * wt.shape[-1] > dense:
            return None
        g = torch.arange(S, device=x.device) if nets is None else nets
        bag = ones[:, 0]
        offsets = torch.zeros(S * M, dtype=torch.long, device=x.device)
        offsets[1:] = torch.bincount(bag, minlength=S * M).cumsum(0)[:-1]
        sums = torch.nn.functional.embedding_bag(g[bag // M] * D + ones[:, 1], wt.view(-1, wt.shape[-1]), offsets,
                                                 mode="sum")
        return sums[:, :rows].view(S, M, rows)

    def _multiplies(self, k: int, x: torch.Tensor) -> bool:
        """Whether channel ``k``'s overlaps with queries ``x`` are one matrix product: both are all
        0 or 1, and :attr:`binary_matmul` is on.

        Then ``min(x, w) = x · w`` and each sum counts ones: every product and partial sum is a
        small integer, exact in any order, so the product gives exactly what the
        ``min``-then-``sum`` gives, without the ``[G, M, N, D]`` minimum (10x at 4,000 nodes of
        80 dims on CPU). This holds under fast learning (``β = 1``) on binary inputs, as in the
        pursuit states: fuzzy AND of 0/1 values stays 0/1.
        """
        return self.binary_matmul and _binary(x) and self._binary_weights(k)

    def _row_overlaps(self, k: int, x: torch.Tensor, w: torch.Tensor) -> torch.Tensor:
        """``|x_m ∧ w_mj|`` of queries ``x`` ``[G, M, D]`` against each query's own rows ``w``
        ``[G, M, K, D]`` of channel ``k`` -> ``[G, M, K]``; one matrix product where
        :meth:`_multiplies` holds (see :meth:`_overlaps`), else ``min``-then-``sum``."""
        if self._multiplies(k, x):
            return torch.matmul(x[..., None, :], w.transpose(-1, -2))[..., 0, :]
        return torch.minimum(x[:, :, None, :], w).sum(-1)

    def _part_weights(self) -> torch.Tensor:
        """The state templates' part dims (those of :attr:`part_vigilance`, then of
        :attr:`readout_prefer`, laid end to end) ``[G, capacity, U]``, contiguous, cached like
        :meth:`_norms`; :meth:`learn` refreshes the row it writes."""
        return self._part_dims("_part_w_cache", dims_first=False)

    def _part_weights_t(self) -> torch.Tensor:
        """:meth:`_part_weights` dims-first, ``[G, U, capacity]``, contiguous (one part dim of
        every node is one row), cached the same way; :meth:`learn` refreshes the column it writes."""
        return self._part_dims("_part_wt_cache", dims_first=True)

    def _part_dims(self, slot: str, dims_first: bool) -> torch.Tensor:
        """The part dims of the state templates, cached in attribute ``slot`` as (key, tensor)."""
        w = getattr(self, f"weights_{self.state_channel}")
        key = _weights_key(w)
        hit = getattr(self, slot)
        if hit is None or hit[0] != key:
            pw = w.index_select(-1, self._part_layout[0].to(w.device))
            hit = (key, pw.transpose(1, 2).contiguous() if dims_first else pw)
            setattr(self, slot, hit)
        return hit[1]

    def _refresh_part_dims(self, idx: torch.Tensor, upd: torch.Tensor, nets: torch.Tensor | None,
                           key_before: tuple, key_after: tuple) -> None:
        """After :meth:`learn` wrote ``upd`` ``[S, D]`` at node ``idx`` ``[S]`` of the state
        weights, refresh that node in each part-dims cache that was current before the write."""
        row = None
        for slot, dims_first in (("_part_w_cache", False), ("_part_wt_cache", True)):
            hit = getattr(self, slot)
            if hit is None or hit[0] != key_before:
                continue
            if row is None:
                row = upd.index_select(-1, self._part_layout[0].to(upd.device))  # [S, U]
            t = hit[1]
            if dims_first:
                _put_column(t, nets, idx, row)
            else:
                t.index_put_((torch.arange(t.shape[0], device=t.device) if nets is None else nets, idx), row)
            setattr(self, slot, (key_after, t))

    def _action_terms(self, action_channel: int) -> torch.Tensor:
        """Every node's choice term for each action's one-hot query, ``γ_a w_j^a[a] / (α_a + |w_j^a|)``
        (eq. 1 on the action channel), ``-inf`` where ``readout_action_vigilance`` keeps the node
        from answering (``w_j^a[a] < ρ_a``): ``[G, A, capacity]``, nodes last (each action's
        competition reads one contiguous row). Cached like :meth:`_norms`; :meth:`learn`
        refreshes the node it writes, so a readout reads the terms instead of rebuilding them."""
        w = getattr(self, f"weights_{action_channel}")
        settings = (self.alpha[action_channel], self.gamma[action_channel], self.rho[action_channel],
                    self.readout_action_vigilance)
        hit = self._action_term_cache
        if hit is None or hit[:3] != (action_channel, settings, _weights_key(w)):
            hit = (action_channel, settings, _weights_key(w),
                   self._terms_of_actions(w, self._norms(action_channel), action_channel).transpose(1, 2).contiguous())
            self._action_term_cache = hit
        return hit[3]

    def _terms_of_actions(self, wa: torch.Tensor, norms: torch.Tensor, k: int) -> torch.Tensor:
        """:meth:`_action_terms` of action templates ``wa`` ``[..., A]`` with norms ``norms`` ``[...]``."""
        term = self.gamma[k] / (self.alpha[k] + norms)[..., None] * wa
        if self.readout_action_vigilance:
            term = torch.where(wa < self.rho[k], float("-inf"), term)
        return term

    def _refresh_action_terms(self, k: int, idx: torch.Tensor, upd: torch.Tensor, norms: torch.Tensor,
                              nets: torch.Tensor | None, key_before: tuple, key_after: tuple) -> None:
        """After :meth:`learn` wrote ``upd`` ``[S, A]`` (norms ``norms`` ``[S]``) at node ``idx`` of
        channel ``k``, refresh that node in :meth:`_action_terms` if it was current."""
        hit = self._action_term_cache
        if hit is None or hit[0] != k or hit[2] != key_before:
            return
        _put_column(hit[3], nets, idx, self._terms_of_actions(upd, norms, k))
        self._action_term_cache = (*hit[:2], key_after, hit[3])
        groups = self._groups
        if groups is not None and groups.key == hit[:3]:
            groups.key = self._action_term_cache[:3] if groups.learned(idx, upd, hit[3], nets) else None

    def _action_groups(self, action_channel: int, terms: torch.Tensor) -> ActionGroups:
        """The nodes of each action (:class:`~.fusion_art_groups.ActionGroups`) for the current
        action terms ``terms``, built anew when those changed other than by :meth:`learn`."""
        key = self._action_term_cache[:3]
        if self._groups is None or self._groups.key != key:
            self._groups = ActionGroups(key, getattr(self, f"weights_{action_channel}"), terms)
        return self._groups

    def _resize(self, capacity: int) -> None:
        for k, w in enumerate(self.weights):
            new = torch.ones(w.shape[0], capacity, w.shape[2], dtype=w.dtype, device=w.device)
            keep = min(capacity, w.shape[1])
            new[:, :keep] = w[:, :keep]
            setattr(self, f"weights_{k}", new)

    def _ensure_capacity(self, rows: int) -> None:
        limit = float("inf") if self.max_nodes is None else self.max_nodes + 1
        new = int(min(max(2 * self.capacity, rows), limit))
        if rows > self.capacity and new > self.capacity:  # at the cap there is nothing to add
            self._resize(new)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        # a grown network has more rows than a fresh one: take the stored capacity first.
        stored = state_dict.get(prefix + "weights_0")
        if stored is not None and stored.ndim == 3 and stored.shape[1] != self.capacity:
            self._resize(stored.shape[1])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------------ checks
    def _check_networks(self, networks) -> torch.Tensor | None:
        """``networks`` as a long tensor of ascending, distinct network indices, or None."""
        if networks is None:
            return None
        if (not isinstance(networks, torch.Tensor) or networks.ndim != 1
                or networks.dtype not in (torch.int32, torch.int64)):
            raise ValueError(f"networks must be None or a 1-D integer tensor of network indices; got "
                             f"{getattr(networks, 'dtype', type(networks))} {tuple(getattr(networks, 'shape', ()))}")
        G = self.num_networks
        if networks.numel() and bool((networks[0] < 0) | (networks[-1] >= G) | (networks[1:] <= networks[:-1]).any()):
            raise ValueError(f"networks={networks.tolist()} must hold ascending, distinct indices in [0, {G}) "
                             f"(e.g. mask.nonzero()[:, 0])")
        return networks.to(self.num_committed.device, torch.long)

    def _check(self, inputs: Inputs, allow_none: bool, name: str = "inputs",
               networks: torch.Tensor | None = None) -> tuple[list, tuple[int, ...]]:
        if not isinstance(inputs, (list, tuple)) or len(inputs) != self.num_channels:
            got = len(inputs) if isinstance(inputs, (list, tuple)) else type(inputs).__name__
            raise ValueError(f"{name} must be a list of {self.num_channels} per-channel tensors; got {got}")
        lead = None
        for k, x in enumerate(inputs):
            if x is None:
                if not allow_none:
                    raise ValueError(f"{name}[{k}] is None; learning needs every channel")
                continue
            if not isinstance(x, torch.Tensor) or not x.is_floating_point():
                raise ValueError(f"{name}[{k}] must be a floating tensor; got {getattr(x, 'dtype', type(x))}")
            G, which = (self.num_networks, "G") if networks is None else (networks.numel(), "len(networks)")
            if x.ndim not in (2, 3) or x.shape[0] != G or x.shape[-1] != self.channel_dims[k]:
                raise ValueError(f"{name}[{k}] has shape {tuple(x.shape)}; expected [{which}={G}, "
                                 f"D={self.channel_dims[k]}] or [{which}, M, D]")
            if lead is None:
                lead = tuple(x.shape[:-1])
            elif tuple(x.shape[:-1]) != lead:
                raise ValueError(f"{name}[{k}] has leading shape {tuple(x.shape[:-1])}; other channels have {lead}")
            if not bool(((x >= 0) & (x <= 1)).all()):  # NaN fails both comparisons
                raise ValueError(f"{name}[{k}] holds values outside [0, 1] or NaN; inputs must lie in [0, 1]")
        if lead is None:
            raise ValueError(f"{name} has no channel with data")
        if not allow_none and len(lead) != 1:
            raise ValueError(f"learn takes one input per network, shape [G, D]; got leading shape {lead}")
        return [None if x is None else x.to(self.weights_0.dtype) for x in inputs], lead

    # ------------------------------------------------------------------ prediction
    def _rows(self, extra: int = 1, nets: torch.Tensor | None = None) -> int:
        n = _pick(self.num_committed, nets)
        return min((int(n.max()) if n.numel() else 0) + extra, self.capacity)

    def _terms(self, inputs: list, rows: int, need_match: bool, skip: int | None = None,
               nets: torch.Tensor | None = None):
        """Per-node choice ``T`` (eq. 1) and, optionally, per-channel matches (eq. 4), of the
        networks ``nets`` (None: all)."""
        T, matches = None, []
        queries = next(x.shape[1] for x in inputs if x is not None) if any(
            x is not None and x.ndim == 3 for x in inputs) else None
        for k, x in enumerate(inputs):
            if k == skip:
                continue
            if x is None and self.gamma[k] == 0:
                continue
            norm_w = _pick(self._norms(k), nets, rows)  # [G, N]
            if x is None:  # N ∧ w = w
                overlap = norm_w = norm_w[:, None] if queries is not None else norm_w
            else:
                xv = x if x.ndim == 3 else x[:, None]
                # [G, M, N]; the state channel's overlaps come from the cache, without a copy of its templates
                overlap = self._state_overlap(xv, rows, nets) if k == self.state_channel else \
                    self._overlaps(k, xv, rows, nets)
                if x.ndim == 2:
                    overlap = overlap[:, 0]
                else:
                    norm_w = norm_w[:, None]
            T = self._add_channel(T, matches if need_match else None, k, overlap, norm_w, x)
        if T is None:  # every γ_k is 0 on these channels: no node is preferred
            w = self.weights_0
            G = w.shape[0] if nets is None else nets.numel()
            shape = (G, rows) if queries is None else (G, queries, rows)
            T = torch.zeros(shape, dtype=w.dtype, device=w.device)
        return T, matches

    def _add_channel(self, T: torch.Tensor | None, matches: list | None, k: int, overlap: torch.Tensor,
                     norm_w: torch.Tensor, x: torch.Tensor | None) -> torch.Tensor | None:
        """``T`` plus channel ``k``'s choice term ``γ_k |x ∧ w| / (α_k + |w|)`` (eq. 1), from its
        ``overlap`` and node norms ``norm_w``; appends its match ``|x ∧ w| / |x|`` (eq. 4; 1 where
        ``|x| = 0``) to ``matches`` unless None (then ``x`` may be None)."""
        if self.gamma[k] > 0:
            # in place on the new product (the same values as ``γ * o / (α + |w|)`` and ``T + term``):
            # each fresh [G, N] tensor costs about as much as a pass over it
            term = (self.gamma[k] * overlap).div_(self.alpha[k] + norm_w)
            T = term if T is None else T.add_(term) if T.shape == term.shape else T + term
        if matches is not None:
            norm_x = x.sum(-1, keepdim=True)
            ratio = overlap / norm_x.clamp_min(1e-30)
            # the where only where some |x| is 0 (one [G, N] pass fewer in the common case)
            matches.append(ratio if bool((norm_x > 0).all()) else torch.where(norm_x > 0, ratio, 1.0))
        return T

    def _state_overlap(self, x: torch.Tensor, rows: int, nets: torch.Tensor | None = None) -> torch.Tensor:
        """``|x_m ∧ w_j|`` ``[G, M, rows]`` on the state channel, reusing recent queries.

        An agent presents the same state several times between two weight changes (to act
        on it, to read ``Q(s, a)`` for its TD target, and to learn it) and :meth:`learn`
        changes one row per network. So the overlaps of the last
        :attr:`overlap_cache_size` queries are kept, per network: a network whose query
        equals a kept one reads its row of overlaps; the others are computed. :meth:`learn`
        recomputes the row it wrote in every kept entry; any other write to the weights
        (their in-place version changes) drops the entries. The values are those of a fresh
        computation: each is the same ``min``-then-``sum`` over one template. With ``nets``
        ``[S]`` the query ``x`` ``[S, M, D]`` is that of those networks only.
        """
        w = getattr(self, f"weights_{self.state_channel}")
        G = self.num_networks
        entries = [e for e in self._overlap_cache if e.w is w and e.version == w._version]
        out = []
        for m in range(x.shape[1]):
            xm = x[:, m]
            best, best_eq, best_n = None, None, 0
            for e in entries:
                eq = _pick(e.filled, nets) & (_pick(e.x, nets) == xm).all(-1)
                n = int(eq.sum())
                if n > best_n:
                    best, best_eq, best_n = e, eq, n
            if best is None:
                ov = self._overlaps(self.state_channel, xm[:, None], rows, nets)[:, 0]
            else:
                if best.ov.shape[1] < rows:  # new nodes since: extend every network's row
                    extra = self._overlaps(self.state_channel, best.x[:, None], rows, start=best.ov.shape[1])[:, 0]
                    best.ov = torch.cat((best.ov, extra), 1)
                ov = _pick(best.ov, nets)[:, :rows]
                if best_n < xm.shape[0]:  # the missed networks only
                    miss = (~best_eq).nonzero()[:, 0]
                    ov = ov.clone()
                    at = miss if nets is None else nets[miss]
                    ov[miss] = self._overlaps(self.state_channel, xm[miss, None], rows, at)[:, 0]
            if best is None or best_n < xm.shape[0]:
                if nets is None:
                    entry = _OverlapEntry(w, xm.clone(), ov, torch.ones(G, dtype=torch.bool, device=w.device))
                elif best is not None and in_use(self):
                    # the best entry's other networks kept beside this subset's rows: the entry
                    # a readout of every network would have left. The patched readout reads
                    # only its reset networks afresh; learn, which reads every network on that
                    # query next, then finds all of its rows in one entry.
                    ex = best.x.clone().index_copy_(0, nets, xm)
                    eov = best.ov[:, :rows].clone().index_copy_(0, nets, ov)
                    filled = best.filled.clone().index_fill_(0, nets, True)
                    entry = _OverlapEntry(w, ex, eov, filled)
                else:
                    ex = xm.new_zeros(G, xm.shape[-1]).index_copy_(0, nets, xm)
                    eov = ov.new_zeros(G, ov.shape[1]).index_copy_(0, nets, ov)
                    filled = torch.zeros(G, dtype=torch.bool, device=w.device).index_fill_(0, nets, True)
                    entry = _OverlapEntry(w, ex, eov, filled)
                entries.insert(0, entry)
                del entries[self.overlap_cache_size:]
            out.append(ov)
        self._overlap_cache = entries
        return torch.stack(out, 1)

    def _patch_overlaps(self, idx: torch.Tensor, row: torch.Tensor, version_before: int,
                        nets: torch.Tensor | None = None) -> None:
        """After :meth:`learn` wrote ``row`` ``[G, D]`` at node ``idx`` ``[G]`` of the state
        weights (of networks ``nets`` only, if given), recompute that node's overlap in every
        kept entry still current."""
        w = getattr(self, f"weights_{self.state_channel}")
        keep = []
        for e in self._overlap_cache:
            if e.w is not w or e.version != version_before:
                continue
            R = e.ov.shape[1]
            col = self._overlap(_pick(e.x, nets)[:, None], row[:, None])[:, 0, 0]  # [G]
            inside = idx < R
            if nets is None:
                at = idx.clamp(max=R - 1)[:, None]
                e.ov = e.ov.scatter(1, at, torch.where(inside, col, e.ov.gather(1, at)[:, 0])[:, None])
            else:
                e.ov = e.ov.index_put((nets[inside], idx[inside]), col[inside])
            e.version = w._version
            keep.append(e)
        self._overlap_cache = keep

    def _part_matches(self, x: torch.Tensor, rows: int, nets: torch.Tensor | None = None) -> list[torch.Tensor]:
        """Per part of :attr:`part_vigilance`, then of :attr:`readout_prefer`,
        ``|x_p ∧ w_p| / |x_p|`` ``[G, (M,) rows]`` for state inputs ``x`` ``[G, (M,) D]`` (1
        where ``|x_p| = 0``).

        A step presents the same state up to three times before the weights change (to act, to
        read ``Q(s, a)`` for the TD target, to learn), so the matches of the last
        :attr:`overlap_cache_size` queries are kept while the state weights' in-place version,
        the rows and the networks read stay the same; any write drops them. A kept value is
        the one computed for that query."""
        w = getattr(self, f"weights_{self.state_channel}")
        xv = x if x.ndim == 3 else x[:, None]
        live = [e for e in self._part_cache if e[0] is w and e[1] == w._version and e[2] == rows
                and (e[3] is None) == (nets is None) and (nets is None or torch.equal(e[3], nets))]
        per_query, missing = [], []
        for m in range(xv.shape[1]):
            hit = next((e for e in live if torch.equal(e[4], xv[:, m])), None)
            per_query.append(None if hit is None else hit[5])
            if hit is None:
                missing.append(m)
        if missing:
            fresh = self._part_matches_fresh(xv[:, missing], rows, nets)  # per part [G, len(missing), rows]
            for i, m in enumerate(missing):
                per_query[m] = [f[:, i] for f in fresh]
                live.insert(0, (w, w._version, rows, None if nets is None else nets.clone(), xv[:, m].clone(),
                                per_query[m]))
        self._part_cache = live[:self.overlap_cache_size]
        if x.ndim == 2:
            return per_query[0]
        return [torch.stack([q[p] for q in per_query], 1) for p in range(len(self._part_layout[1]))]

    def _part_matches_fresh(self, xv: torch.Tensor, rows: int, nets: torch.Tensor | None) -> list[torch.Tensor]:
        """:meth:`_part_matches` computed for queries ``xv`` ``[G, M, D]``: the parts' dims of
        the templates are kept apart (:meth:`_part_weights`) and their ``min`` taken once; each
        part then sums its own slice, in its own dim order, so every value is that of a
        separate ``min``-then-``sum`` over the part."""
        union, slices = self._part_layout
        union = union.to(xv.device)
        wp = _pick(self._part_weights(), nets, rows)  # [G, rows, U]
        xp = xv.index_select(-1, union)  # [G, M, U]
        if self.onehot_part_gather:
            hit = _onehot_parts(xp, slices)
            if hit is not None:
                return self._part_matches_gather(wp, *hit)
        mins = torch.minimum(xp[:, :, None, :], wp[:, None])  # [G, M, rows, U]
        out = []
        for a, size, k in _runs(slices):  # k consecutive parts of one size (as name[*] gives): one sum for all
            block = mins[..., a:a + k * size].unflatten(-1, (k, size))  # [G, M, rows, k, size]
            # a bit and its complement: one add, the value of a sum over 2 and 3x faster on CPU
            ov = block[..., 0] + block[..., 1] if size == 2 else block.sum(-1)  # [G, M, rows, k]
            norm = xp[..., a:a + k * size].unflatten(-1, (k, size)).sum(-1)[:, :, None]  # [G, M, 1, k]
            out.extend(torch.where(norm > 0, ov / norm.clamp_min(1e-30), 1.0).unbind(-1))
        return out

    @staticmethod
    def _part_matches_gather(wp: torch.Tensor, idx: torch.Tensor, empty: torch.Tensor) -> list[torch.Tensor]:
        """:meth:`_part_matches_fresh` where every part of every query holds at most one
        nonzero dim and it is 1 (:func:`_onehot_parts`): then ``|x_p ∧ w_p| / |x_p|`` is the
        template's value at that dim (``min(1, w) = w``, and the part's other dims add
        exact zeros), so one gather of templates ``wp`` ``[G, rows, U]`` at ``idx``
        ``[G, M, P]`` gives every part's match, and 1 where the part is ``empty`` ``[G, M, P]``."""
        G, M, P = idx.shape
        vals = wp.gather(2, idx.reshape(G, 1, M * P).expand(-1, wp.shape[1], -1))  # [G, rows, M·P]
        vals = vals.view(G, wp.shape[1], M, P).permute(0, 2, 1, 3)  # [G, M, rows, P]
        return list(torch.where(empty[:, :, None, :], 1.0, vals).unbind(-1))

    @staticmethod
    def _pass(matches: list, parts) -> torch.Tensor:
        """Whether each node passes every part's test, from the parts' ``matches`` ``[G, (M,) rows]``
        and the ``(dims, ρ_p)`` ``parts``: ``[G, (M,) rows]`` bool."""
        ok = None
        for m, (_, rho) in zip(matches, parts):
            ok = (m >= rho) if ok is None else ok & (m >= rho)
        return ok

    def _keep_pass(self, matches: list, num_actions: int) -> torch.Tensor:
        """Whether each node passes, for each action, the parts :attr:`readout_fallback_keep`
        names for it, from the ``part_vigilance`` ``matches`` ``[G, (M,) rows]``: ``[G, (M,) A, rows]`` bool."""
        keep = self.readout_fallback_keep
        if len(keep) != num_actions:
            raise ValueError(f"readout_fallback_keep has {len(keep)} entries; the action channel has {num_actions} "
                             f"dims (one entry per action)")
        fails = {}  # part -> [G, (M,) rows] bool, for the parts some action keeps
        kept = []
        for idx in keep:  # one OR per kept part: no [G, (M,) rows, P, A] tensor
            f = None
            for p in idx:
                if p not in fails:
                    fails[p] = matches[p] < self.part_vigilance[p][1]
                f = fails[p] if f is None else f | fails[p]
            kept.append(torch.ones_like(matches[0], dtype=torch.bool) if f is None else ~f)
        return torch.stack(kept, -2)  # [G, (M,) A, rows]

    def _valid_rows(self, rows: int, ndim: int, include_uncommitted: bool = True,
                    nets: torch.Tensor | None = None) -> torch.Tensor:
        j = torch.arange(rows, device=self.num_committed.device)
        n = _pick(self.num_committed, nets)[:, None]
        valid = j <= n if include_uncommitted else j < n
        if include_uncommitted and self.max_nodes is not None and self.on_full == "skip":
            valid = valid & ~((j == n) & (n >= self.max_nodes))
        return valid if ndim == 2 else valid[:, None]

    def _mask_rows(self, T: torch.Tensor, rows: int, nets: torch.Tensor | None = None) -> torch.Tensor:
        """``T`` ``[S, (M,) rows]``, a freshly computed choice, with ``-inf`` where
        :meth:`_valid_rows` is False, written in place: only the columns from the smallest
        committed count on can hold such rows, so the rest is not read. The same values as
        ``_kept(T, self._valid_rows(rows, T.ndim, nets=nets))``, which the node cap's skip
        rule takes."""
        if self.max_nodes is not None and self.on_full == "skip":
            return _kept(T, self._valid_rows(rows, T.ndim, nets=nets))
        n = _pick(self.num_committed, nets)
        lo = int(n.min()) + 1 if n.numel() else rows
        if lo < rows:
            j = torch.arange(lo, rows, device=T.device)
            past = j > n.view(-1, *([1] * (T.ndim - 1)))  # [S, (1,) rows - lo]
            T[..., lo:].masked_fill_(past, float("-inf"))
        return T

    def activation(self, inputs: Inputs) -> torch.Tensor:
        """Choice values ``T`` (eq. 1) ``[G, (M,) N]`` of rows ``0..max_g n_g``; ``-inf`` beyond ``n_g``."""
        inputs, _ = self._check(inputs, allow_none=True)
        rows = self._rows()
        T, _ = self._terms(inputs, rows, need_match=False)
        return self._mask_rows(T, rows)

    def match(self, inputs: Inputs) -> list[torch.Tensor]:
        """Match values ``m_k`` (eq. 4), one ``[G, N]`` tensor per channel, for rows ``0..max_g n_g``."""
        inputs, _ = self._check(inputs, allow_none=False)
        return self._terms(inputs, self._rows(), need_match=True)[1]

    def predict(self, inputs: Inputs) -> torch.Tensor:
        """Winner ``J`` (eq. 2) per network (and query), ``[G]`` or ``[G, M]``; ``n_g`` is the uncommitted node."""
        return self.activation(inputs).argmax(-1)

    def readout(self, winners: torch.Tensor, channel: int, inputs: Inputs | None = None) -> torch.Tensor:
        """Readout ``x_k ∧ w_Jk`` (eq. 3) of ``channel`` for ``winners`` ``[G]`` / ``[G, M]``."""
        w = self.weights[channel]
        idx = winners if winners.ndim == 2 else winners[:, None]
        out = w.gather(1, idx[..., None].expand(-1, -1, w.shape[-1]))
        out = out if winners.ndim == 2 else out[:, 0]
        x = None if inputs is None else inputs[channel]
        return out if x is None else torch.minimum(out, x)

    def action_winners(self, inputs: Inputs, action_channel: int = 1, value_channel: int = 2,
                       networks: torch.Tensor | None = None, check: bool = True) -> torch.Tensor:
        """The node that :meth:`q_values` reads for each action: ``[G, (M,) A]`` long (the
        uncommitted node of network ``g`` is ``num_committed[g]``). Arguments as there.

        >>> net = FusionART((2, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5)
        >>> _ = net.learn([torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]]), torch.tensor([[0.3, 0.7]])])
        >>> net.action_winners([torch.tensor([[1.0, 0.0]]), None, None]).tolist()  # action 0 only has the new node
        [[1, 0]]
        """
        return self._action_winners(inputs, action_channel, value_channel, None, check, networks)[0]

    def _action_winners(self, inputs: Inputs, action_channel: int, value_channel: int, num_actions: int | None,
                        check: bool, networks: torch.Tensor | None) -> tuple[torch.Tensor, int, torch.Tensor | None]:
        """``(J, rows, nets)``: the winner of every action (see :meth:`q_values`), the node rows
        read and the checked ``networks``."""
        if inputs[action_channel] is not None or inputs[value_channel] is not None:
            raise ValueError(f"inputs[{action_channel}] (action) and inputs[{value_channel}] (value) must be None")
        if check:
            networks = self._check_networks(networks)
            inputs, _ = self._check(inputs, allow_none=True, networks=networks)
        nets = networks
        x = inputs[self.state_channel]
        key = self._winners_key(action_channel, value_channel, num_actions)
        hit = self._winners_cache
        if (hit is not None and x is not None and hit[0] == key and all(v is None for i, v in enumerate(inputs)
                                                                       if i != self.state_channel)
                and (hit[1] is None) == (nets is None) and (nets is None or torch.equal(hit[1], nets))
                and hit[2].shape == x.shape and torch.equal(hit[2], x)):
            return hit[3][0].clone(), hit[3][1], nets
        patchable = applies(self, x, nets, num_actions, action_channel)
        patched = None
        if hit is not None and patchable:
            patched = patched_winners(self, hit, key, inputs, action_channel, num_actions)
        J, rows = self._action_winners_fresh(inputs, action_channel, num_actions, nets) if patched is None else patched
        if x is not None and self.overlap_cache_size > 0:
            values = winner_values(self, inputs, J, action_channel) if patchable else None
            self._winners_cache = (key, None if nets is None else nets.clone(), x.clone(), (J.clone(), rows), values)
        return J, rows, nets

    def _winners_key(self, action_channel: int, value_channel: int, num_actions: int | None) -> tuple:
        """What a readout's winners depend on besides the query and the networks read: the
        weights (each tensor and its in-place version), the committed counts and every setting
        the readout reads. A readout with the same key, query and networks has the same winners."""
        return (action_channel, value_channel, num_actions, tuple((id(w), w._version) for w in self.weights),
                id(self.num_committed), self.num_committed._version, self.alpha, self.gamma, self.rho,
                self.part_vigilance, self.readout_prefer, self.readout_part_fallback, self.readout_fallback_keep,
                self.readout_action_vigilance, self.readout_vigilance, self.max_nodes, self.on_full)

    def _scratch(self, shape: tuple, like: torch.Tensor) -> torch.Tensor:
        """A reused buffer of ``shape`` for the readout's ``[G, (M,) A, N]`` choices: a fresh tensor
        that large is mapped and faulted in anew by the allocator each step (a sum into it took
        2.5x as long at 9,000 nodes on CPU). Its contents are overwritten by each readout."""
        n = math.prod(shape)
        buf = self._scratch_buf
        if buf is None or buf.numel() < n or buf.dtype != like.dtype or buf.device != like.device:
            buf = self._scratch_buf = torch.empty(max(n, 2 * (0 if buf is None else buf.numel())), dtype=like.dtype,
                                                  device=like.device)
        return buf[:n].view(shape)

    def _action_winners_fresh(self, inputs: list, action_channel: int, num_actions: int | None,
                              nets: torch.Tensor | None) -> tuple[torch.Tensor, int]:
        """``(J, rows)`` of :meth:`_action_winners`, computed."""
        rows = self._rows(nets=nets)
        J = self._action_winners_indexed(inputs, action_channel, num_actions, nets, rows)
        if J is not None:
            return J, rows
        base, _ = self._terms(inputs, rows, need_match=False, skip=action_channel, nets=nets)
        A = self.channel_dims[action_channel]
        if num_actions is not None and num_actions != A:
            raise ValueError(f"num_actions={num_actions} differs from the action channel's {A} dims")
        terms = self._action_terms(action_channel)
        # rows beyond n_g are masked on the [G, (M,) N] base: -inf + a finite term stays -inf.
        base = self._mask_rows(base, rows, nets)
        x = inputs[self.state_channel]
        J = self._grouped_winners(base, terms, action_channel, rows, nets)
        if J is None:
            J = self._summed_winners(base, terms, x, rows, nets)
        if self.readout_vigilance and x is not None:  # a winner the state could not resonate with: uncommitted
            xv = x if x.ndim == 3 else x[:, None]
            overlap = self._state_overlap(xv, rows, nets)  # [G, M, N], cached
            overlap = overlap if x.ndim == 3 else overlap[:, 0]
            norm_x = x.sum(-1, keepdim=True).clamp_min(1e-30)
            fails = overlap.gather(-1, J) / norm_x < self.rho[self.state_channel] - 1e-6
            n = _pick(self.num_committed, nets).view(-1, *([1] * (J.ndim - 1)))
            J = torch.where(fails, n.expand_as(J), J)
        return J, rows

    def _grouped_winners(self, base: torch.Tensor, terms: torch.Tensor, action_channel: int, rows: int,
                         nets: torch.Tensor | None) -> torch.Tensor | None:
        """The readout's winners ``[G, A]`` by action group (:attr:`grouped_readout`), or None
        where that does not apply: several queries, part tests, the action vigilance (its
        ``-inf`` terms), a small readout (below ``_GROUPED_ABOVE``), or a committed node whose
        action template is neither one-hot nor 0."""
        if (not self.grouped_readout or base.ndim != 2 or self.part_vigilance or self.readout_prefer
                or self.readout_action_vigilance or base.numel() * terms.shape[1] < _GROUPED_ABOVE):
            return None
        groups = self._action_groups(action_channel, terms)
        n = _pick(self.num_committed, nets)
        return groups.winners(base, n, terms, nets) if groups.usable(n, nets) else None

    def _summed_winners(self, base: torch.Tensor, terms: torch.Tensor, x: torch.Tensor | None, rows: int,
                        nets: torch.Tensor | None) -> torch.Tensor:
        """The readout's winners ``[G, (M,) A]`` from the full ``[G, (M,) A, N]`` sum of ``base``
        and the action terms, with the part tests."""
        # nodes last ([G, A, N]): each action's argmax over nodes reads contiguous memory (about
        # 2x faster than over dim -2 of [G, N, A]); the first largest node is the same either way
        term = terms[:, :, :rows] if nets is None else terms[:, :, :rows].index_select(0, nets)  # [G, A, N]
        # a node kept from answering is -inf on the smaller of the two terms; the sum is -inf all the same
        parts = self._part_matches(x, rows, nets) if (self.part_vigilance or self.readout_prefer) and x is not None \
            else None  # per part of part_vigilance, then of readout_prefer
        loose = base  # before the part tests, for readout_part_fallback
        if self.part_vigilance and parts is not None:  # only nodes that could have learned x answer
            base = _kept(base, self._pass(parts[:len(self.part_vigilance)], self.part_vigilance))
        # term: under readout_action_vigilance only nodes that could have learned the action answer for it
        term = term[:, None] if base.ndim == 3 else term  # broadcast over the queries M
        Ta = torch.add(base[..., None, :], term, out=self._scratch(base.shape[:-1] + term.shape[-2:], base))
        J = _first_max(Ta)  # [G, (M,) A]
        if self.readout_prefer and parts is not None:  # a committed node that passes the preferred parts, if any
            prefer = self._pass(parts[len(self.part_vigilance):], self.readout_prefer)
            prefer = prefer & self._valid_rows(rows, prefer.ndim, include_uncommitted=False, nets=nets)
            Tp = _kept(Ta, prefer[..., None, :])
            best = Tp.max(-1)
            J = torch.where(best.values > float("-inf"), best.indices, J)
        if self.readout_part_fallback and parts is not None:  # no node passes the parts: the ordinary winner
            n = _pick(self.num_committed, nets).view(-1, *([1] * (J.ndim - 1)))
            Tl = loose[..., None, :] + term  # [G, (M,) A, N]
            if self.readout_fallback_keep:  # only nodes that pass the action's kept parts answer for it
                Tl = _kept(Tl, self._keep_pass(parts[:len(self.part_vigilance)], Tl.shape[-2]))
            J_loose = _first_max(Tl)
            J = torch.where((J == n) & (J_loose != n), J_loose, J)
        return J

    # ------------------------------------------------------------------ the part index
    def _candidates(self, x: torch.Tensor, rows: int, nets: torch.Tensor | None, part_ids) -> tuple | None:
        """The rows a readout or search must look at for state queries ``x`` ``[S, M, D]``:
        ``(at, live, dims, empty)``, with ``at``, ``live`` ``[S, M, K]`` the valid rows that pass
        the parts ``part_ids`` of :attr:`part_vigilance` (:func:`~.fusion_art_rows.compact`), and
        ``dims``, ``empty`` ``[S, M, P]`` the state dim of each part's 1 and whether it has none.
        None where the index does not apply (off, compiled overlaps, a part of the query not
        one-hot) or leaves more than :attr:`part_index_fraction` of the rows: then every row is
        computed."""
        if not (self.part_index and self.part_vigilance and part_ids) or self._overlap is not _overlap:
            return None
        union, slices = self._part_layout
        union = union.to(x.device)
        hit = _onehot_parts(x.index_select(-1, union), slices)
        if hit is None:
            return None
        dims, empty = union[hit[0]], hit[1]
        ids = torch.tensor(part_ids, device=x.device)
        mask = part_pass(self._part_weights_t(), nets, rows, hit[0].index_select(-1, ids),
                         empty.index_select(-1, ids), [self.part_vigilance[p][1] for p in part_ids])
        mask = mask & self._valid_rows(rows, 3, nets=nets)
        most = int(mask.sum(-1).max()) if mask.numel() else 0
        if most == 0 or most > self.part_index_fraction * rows:
            return None
        return (*compact(mask), dims, empty)

    def _read_parts(self) -> list[int]:
        """The parts of :attr:`part_vigilance` that every read of the readout tests: all of them,
        or with ``readout_part_fallback`` those :attr:`readout_fallback_keep` keeps for every
        action (none without it)."""
        if not self.readout_part_fallback:
            return list(range(len(self.part_vigilance)))
        keep = self.readout_fallback_keep
        return sorted(set(keep[0]).intersection(*keep[1:])) if keep else []

    def _terms_at(self, inputs: list, at: torch.Tensor, need_match: bool, skip: int | None,
                  nets: torch.Tensor | None, state_rows: torch.Tensor):
        """:meth:`_terms` at rows ``at`` ``[S, M, K]`` only (``state_rows`` ``[S, M, K, D]`` the
        state templates there): ``T`` and the matches ``[S, M, K]``, each value the one
        :meth:`_terms` gives at that row (the same ``min``-then-``sum`` over one template)."""
        T, matches = None, []
        for k, (x, w) in enumerate(zip(inputs, self.weights)):
            if k == skip or (x is None and self.gamma[k] == 0):
                continue
            norm_w = gather_rows(self._norms(k), nets, at)
            if x is None:
                overlap = norm_w
            else:
                xv = x if x.ndim == 3 else x[:, None]
                wk = state_rows if k == self.state_channel else gather_rows(w, nets, at)
                overlap = self._row_overlaps(k, xv, wk)
            T = self._add_channel(T, matches if need_match else None, k, overlap, norm_w, xv)
        if T is None:
            T = torch.zeros(at.shape, dtype=self.weights_0.dtype, device=at.device)
        return T, matches

    @staticmethod
    def _part_matches_at(state_rows: torch.Tensor, dims: torch.Tensor, empty: torch.Tensor) -> list[torch.Tensor]:
        """Every part's match ``[S, M, K]`` at the gathered rows ``state_rows`` ``[S, M, K, D]``
        for one-hot parts (``dims``, ``empty`` ``[S, M, P]``): the template value at the part's
        1, as :meth:`_part_matches_gather` reads it."""
        S, M, K, _ = state_rows.shape
        vals = state_rows.gather(-1, dims[:, :, None, :].expand(S, M, K, -1))  # [S, M, K, P]
        return list(torch.where(empty[:, :, None, :], 1.0, vals).unbind(-1))

    def _action_winners_indexed(self, inputs: list, action_channel: int, num_actions: int | None,
                                nets: torch.Tensor | None, rows: int) -> torch.Tensor | None:
        """:meth:`_action_winners_fresh` on the rows that pass the parts every read of the
        readout tests (all of :attr:`part_vigilance`, or with ``readout_part_fallback`` the
        parts :attr:`readout_fallback_keep` keeps for every action), or None where the part
        index does not apply. The same winners: the rows left out fail every test that could
        let them answer."""
        x = inputs[self.state_channel]
        A = self.channel_dims[action_channel]
        if x is None or (num_actions is not None and num_actions != A):
            return None  # the full computation answers (or raises)
        if self.readout_part_fallback and len(self.readout_fallback_keep) != A:
            return None
        xv = x if x.ndim == 3 else x[:, None]
        cand = self._candidates(xv, rows, nets, self._read_parts())
        if cand is None:
            return None
        at, live, dims, empty = cand
        ws = gather_rows(getattr(self, f"weights_{self.state_channel}"), nets, at)  # [S, M, K, D]
        base, _ = self._terms_at(inputs, at, False, action_channel, nets, ws)
        base = _kept(base, live)
        wa = gather_rows(self.weights[action_channel], nets, at).transpose(-1, -2)  # [S, M, A, K]
        norms_a = gather_rows(self._norms(action_channel), nets, at)[:, :, None]  # [S, M, 1, K]
        scale = self.gamma[action_channel] / (self.alpha[action_channel] + norms_a)
        P = len(self.part_vigilance)
        parts = self._part_matches_at(ws, dims, empty)
        loose = base
        base = _kept(base, self._pass(parts[:P], self.part_vigilance))
        term = scale * wa
        if self.readout_action_vigilance:
            term = torch.where(wa < self.rho[action_channel], float("-inf"), term)
        Ta = base[..., None, :] + term  # [S, M, A, K]
        J = first_max(Ta, at)
        n = _pick(self.num_committed, nets).view(-1, 1, 1)
        if self.readout_prefer:
            prefer = self._pass(parts[P:], self.readout_prefer) & (at < n)
            Tp = _kept(Ta, prefer[..., None, :])
            J = torch.where(Tp.amax(-1) > float("-inf"), first_max(Tp, at), J)
        if self.readout_part_fallback:
            Tl = loose[..., None, :] + term
            if self.readout_fallback_keep:
                Tl = _kept(Tl, self._keep_pass(parts[:P], A))
            J_loose = first_max(Tl, at)
            J = torch.where((J == n) & (J_loose != n), J_loose, J)
        if self.readout_vigilance:
            wJ = gather_rows(getattr(self, f"weights_{self.state_channel}"), nets, J)  # [S, M, A, D]
            overlap = torch.minimum(xv[:, :, None, :], wJ).sum(-1)
            fails = overlap / xv.sum(-1, keepdim=True).clamp_min(1e-30) < self.rho[self.state_channel] - 1e-6
            J = torch.where(fails, n.expand_as(J), J)
        return J if x.ndim == 3 else J[:, 0]

    def _search_indexed(self, inputs: list, rows: int, nets: torch.Tensor | None, n: torch.Tensor):
        """The resonance search of :meth:`learn` without match tracking and the overwrite rule,
        on the rows that pass every part of :attr:`part_vigilance` (every other row fails a
        test): ``(found_any, J, overwrite)`` ``[S]`` as the full search gives them, or None
        where the part index does not apply."""
        if self.match_tracking or self.overwrite_on_state_match:
            return None
        x = inputs[self.state_channel][:, None]
        # the readout's parts select the rows (the others are tested on them): fewer values to read
        cand = self._candidates(x, rows, nets, self._read_parts() or list(range(len(self.part_vigilance))))
        if cand is None:
            return None
        at, live, dims, empty = cand
        ws = gather_rows(getattr(self, f"weights_{self.state_channel}"), nets, at)
        T, m = self._terms_at(inputs, at, True, None, nets, ws)
        m = m + self._part_matches_at(ws, dims, empty)[:len(self.part_vigilance)]
        at, T, m = at[:, 0], _kept(T, live)[:, 0], [mk[:, 0] for mk in m]
        accept, stop = self._resonance_tests(T, at, m, n)
        v, pos = _kept(T, stop).max(1)
        found = v > float("-inf")
        J = torch.where(found, at.gather(1, pos[:, None])[:, 0], 0)
        return found, J, ~accept.gather(1, pos[:, None])[:, 0]

    def lacks_action(self, winners: torch.Tensor, action_channel: int = 1,
                     networks: torch.Tensor | None = None) -> torch.Tensor:
        """For winners ``[G, (M,) A]`` of :meth:`action_winners` (``[S, ...]`` with ``networks``):
        whether each is a committed node whose action template fails the action vigilance for
        the action it answers (``w_j^a[a] < ρ_a``, a node coded for another action): the
        nodes ``readout_action_vigilance`` keeps from answering.

        >>> net = FusionART((2, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5)
        >>> _ = net.learn([torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 0.0]]), torch.tensor([[0.3, 0.7]])])
        >>> net.lacks_action(torch.tensor([[0, 0]])).tolist()  # node 0 holds action 0 only
        [[False, True]]
        """
        wa = _pick(self.weights[action_channel], networks)  # [G, capacity, A]
        idx = winners.reshape(winners.shape[0], -1, winners.shape[-1])  # [G, M, A]
        held = wa.gather(1, idx.flatten(1)[..., None].expand(-1, -1, wa.shape[-1]))  # [G, M*A, A]
        held = held.view(*idx.shape, wa.shape[-1]).diagonal(dim1=-2, dim2=-1)  # w_{J(a)}[a], [G, M, A]
        committed = idx < _pick(self.num_committed, networks).view(-1, 1, 1)
        return ((held < self.rho[action_channel]) & committed).view_as(winners)

    def node_values(self, value_channel: int = 2, networks: torch.Tensor | None = None) -> torch.Tensor:
        """``[G, capacity]`` (``[S, capacity]`` with ``networks``): the value every node reads out
        under ``value_readout``, the one :meth:`q_values` gives when that node answers. Rows at
        or past ``num_committed`` hold the uncommitted template, not ``uncommitted_value``.

        >>> net = FusionART((2, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, value_readout="center")
        >>> _ = net.learn([torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 0.0]]), torch.tensor([[0.3, 0.7]])])
        >>> round(net.node_values()[0, 0].item(), 4)  # (w0 + 1 - w1) / 2 of node 0
        0.3
        """
        if not 0 <= value_channel < len(self.weights):
            raise ValueError(f"value_channel={value_channel} is not valid; expected 0..{len(self.weights) - 1}")
        return self._readout(_pick(self.weights[value_channel], networks))

    def _readout(self, wv: torch.Tensor) -> torch.Tensor:
        """The value of each value template ``wv`` ``[..., 2]``: its first component, or the
        centre of the interval ``[w0, 1 - w1]`` under ``value_readout="center"``."""
        return wv[..., 0] if self.value_readout == "first" else (wv[..., 0] + 1.0 - wv[..., 1]) / 2

    def q_values(self, inputs: Inputs, action_channel: int = 1, value_channel: int = 2,
                 num_actions: int | None = None, check: bool = True, upper: bool = False,
                 networks: torch.Tensor | None = None, winners: bool = False) -> torch.Tensor | tuple:
        """One-shot value readout for every action of a one-hot action channel.

        With ``x_a = e_a``, ``|e_a ∧ w_j^a| = w_j^a[a]``, so the choice for action ``a`` is
        the other channels' terms plus ``γ_a w_j^a[a] / (α_a + |w_j^a|)``: a ``[G, N, A]``
        tensor, one ``argmax`` over nodes, no loop over actions. The value is the first
        component of the winner's ``value_channel`` template (``uncommitted_value`` when
        the uncommitted node wins, if set). Channels ``action_channel`` and ``value_channel``
        of ``inputs`` must be None (presented as ``N``).

        ``networks`` ``[S]`` (ascending, distinct indices) reads only those networks: ``inputs`` are then
        ``[S, (M,) D]`` and so is the result, each value equal to that of a read of all
        networks. Under ``move_order="turns"`` one agent in ``K`` acts, so this costs up to
        ``K`` times less.

        Returns:
            ``[G, A]`` (or ``[G, M, A]`` for inputs ``[G, M, D]``) values; with ``upper``
            also the upper end ``1 - w1`` of each winner's value interval, same shape; with
            ``winners`` also (last) the nodes read, as :meth:`action_winners` gives them.
        """
        J, rows, nets = self._action_winners(inputs, action_channel, value_channel, num_actions, check, networks)
        wv = _pick(self.weights[value_channel], nets, rows)
        value = self._readout(wv)  # [G, N]
        flat = J.flatten(1)
        q = value.gather(1, flat).view_as(J)
        if self.uncommitted_value is not None:
            n = _pick(self.num_committed, nets).view(-1, *([1] * (J.ndim - 1)))
            fresh = torch.as_tensor(self.uncommitted_value, dtype=q.dtype, device=q.device)
            q = torch.where(J >= n, fresh, q)
        out = (q,)
        if upper:
            hi = (1.0 - wv[..., 1]).gather(1, flat).view_as(J)
            if self.uncommitted_value is not None:
                hi = torch.where(J >= n, fresh, hi)
            out += (hi,)
        if winners:
            out += (J,)
        return out[0] if len(out) == 1 else out

    # ------------------------------------------------------------------ search
    def _tracked_search(self, T: torch.Tensor, m: list, n: torch.Tensor):
        """The resonance search under match tracking: ``(stopped, J, overwrite)``, each ``[G]``.

        The vigilance at a candidate depends on the candidates ranked before it, so the
        candidates are taken in stable descending ``T`` order (equal ``T``: the lower index
        first, like ``argmax`` in eq. 2) and scanned. Most searches stop within the first
        few candidates, so only the first :attr:`search_prefix` are ranked (an exact
        stable top-k); the networks that do not stop there are scanned again fully sorted.
        """
        rows = T.shape[1]
        k = min(self.search_prefix, rows)
        if k < rows:
            Ts, order = _stable_topk(T, k)
        else:
            Ts, order = T.sort(dim=-1, descending=True, stable=True)
        stopped, J, overwrite = self._tracked_scan(Ts, order, [mk.gather(1, order) for mk in m], n)
        if k < rows and not bool(stopped.all()):
            r = (~stopped).nonzero()[:, 0]
            Ts, order = T[r].sort(dim=-1, descending=True, stable=True)
            s_r, J_r, o_r = self._tracked_scan(Ts, order, [mk[r].gather(1, order) for mk in m], n[r])
            stopped, J, overwrite = stopped.index_put((r,), s_r), J.index_put((r,), J_r), overwrite.index_put((r,), o_r)
        return stopped, J, overwrite

    def _tracked_scan(self, Ts: torch.Tensor, order: torch.Tensor, ms: list, n: torch.Tensor):
        """Scan candidates ranked ``order`` (``T`` values ``Ts``, matches ``ms``) under match tracking."""
        accept, stop = self._resonance_tests(Ts, order, ms, n)
        first = stop.int().argmax(1)  # 0 where nothing stops
        at = first[:, None]
        return stop.gather(1, at)[:, 0], order.gather(1, at)[:, 0], ~accept.gather(1, at)[:, 0]

    def _resonance_tests(self, Ts: torch.Tensor, order: torch.Tensor, ms: list, n: torch.Tensor):
        """``(accept, stop)`` per candidate ``[G, R]``: the vigilance tests (eq. 4) of candidates
        ``order`` (choice ``Ts``, matches ``ms``); under match tracking the state vigilance at a
        position is raised by every candidate ranked before it, so ``order`` must be the
        stable descending ``T`` order then. ``stop`` adds the overwrite rule's stops."""
        s, C = self.state_channel, self.num_channels
        ok = Ts > float("-inf")
        for k, mk in enumerate(ms):  # the channels' matches, then those of the state's parts
            if k != s:
                ok = ok & (mk >= (self.rho[k] if k < C else self.part_vigilance[k - C][1]))
        if self.match_tracking:
            raised = (ms[s] + self.match_tracking_step).clamp(max=1.0)
            # vigilance at position i: baseline, raised by every earlier (rejected) candidate.
            prev = torch.cat((torch.full_like(raised[:, :1], self.rho[s]), raised[:, :-1]), 1).cummax(1).values
            accept = ok & (ms[s] >= torch.clamp(prev, min=self.rho[s]))
        else:
            accept = ok & (ms[s] >= self.rho[s])
        stop = accept
        if self.overwrite_on_state_match:
            perfect = (order < n[:, None]) & (Ts > float("-inf"))
            for k in self.overwrite_channels:
                perfect = perfect & (ms[k] >= 1.0 - 1e-6)
            stop = accept | perfect
        return accept, stop

    # ------------------------------------------------------------------ learning
    def _search_full(self, inputs: list, rows: int, nets: torch.Tensor | None, n: torch.Tensor):
        """The resonance search of :meth:`learn` over every row: ``(stopped, J, overwrite)`` ``[S]``."""
        T, m = self._terms(inputs, rows, need_match=True, nets=nets)
        if self.part_vigilance:  # extra matches, tested after the channels' (see _resonance_tests)
            m = m + self._part_matches(inputs[self.state_channel], rows, nets)[:len(self.part_vigilance)]
        T = self._mask_rows(T, rows, nets)
        if self.match_tracking:
            return self._tracked_search(T, m, n)
        # every test is local to a node: the first resonant candidate in T order is the
        # resonant node of highest T, so no sort is needed.
        accept, stop = self._resonance_tests(T, torch.arange(rows, device=T.device).expand(T.shape[0], rows), m, n)
        first = _first_max(_kept(T, stop))[:, None]
        return stop.gather(1, first)[:, 0], first[:, 0], ~accept.gather(1, first)[:, 0]  # overwrite: its stop only

    @torch.no_grad()
    def learn(self, inputs: Inputs, mask: torch.Tensor | None = None,
              networks: torch.Tensor | None = None, check: bool = True) -> torch.Tensor:
        """Present one input per network and learn it (resonance search + eq. 5).

        Args:
            inputs: ``C`` tensors ``[G, D_k]`` with values in ``[0, 1]``.
            mask: optional ``[G]`` bool; networks where it is False are left unchanged.
            networks: optional ``[S]`` ascending, distinct network indices: only those learn, from
                ``inputs`` ``[S, D_k]`` (and ``mask`` ``[S]``); every other network is left
                unchanged and costs nothing. Each learns exactly what it would learn in a
                call over all networks.
            check: test ``inputs`` and ``networks`` (shapes, ``[0, 1]`` range); a caller that
                built them itself, like :class:`~torchrl_falcon.modules.TDFalconPolicy`, skips it.

        Returns:
            ``[G]`` (``[S]`` with ``networks``) long: the node each network learned into
            (``-1`` where masked, or skipped at the cap with ``on_full="skip"``). A winner
            equal to the old ``num_committed[g]`` is a new node.
        """
        if check:
            nets = self._check_networks(networks)
            inputs, _ = self._check(inputs, allow_none=False, networks=nets)
        else:
            nets, inputs = networks, [x.to(self.weights_0.dtype) for x in inputs]
        G, dev = (self.num_networks if nets is None else nets.numel()), self.num_committed.device
        if mask is None:
            mask = torch.ones(G, dtype=torch.bool, device=dev)
        elif not isinstance(mask, torch.Tensor) or mask.dtype != torch.bool or mask.shape != (G,):
            which = "G" if nets is None else "len(networks)"
            raise ValueError(f"mask must be a bool tensor of shape [{which}={G}]; got "
                             f"{getattr(mask, 'dtype', type(mask))} {tuple(getattr(mask, 'shape', ()))}")
        mask = mask.to(dev)
        # one row beyond the largest committed count, so the uncommitted node always exists.
        self._ensure_capacity(int(self.num_committed.max()) + 2)
        if G == 0:
            return torch.zeros(0, dtype=torch.long, device=dev)
        rows = self._rows(extra=1, nets=nets)
        n = _pick(self.num_committed, nets)
        searched = self._search_indexed(inputs, rows, nets, n)
        stopped, J, overwrite = self._search_full(inputs, rows, nets, n) if searched is None else searched
        found = stopped & mask
        new = found & (J == n)
        if self.max_nodes is not None and self.on_full == "error" and bool((new & (n >= self.max_nodes)).any()):
            raise RuntimeError(f"a network reached max_nodes={self.max_nodes} committed nodes and needs another; "
                               f"raise max_nodes or use on_full='skip'")
        idx = J.clamp(max=self.capacity - 1)
        self._learned, state_before = None, weights_state(self)
        for k, (x, w) in enumerate(zip(inputs, self.weights)):
            version_before = w._version
            old = w.gather(1, idx[:, None, None].expand(-1, 1, w.shape[-1]))[:, 0] if nets is None else w[nets, idx]
            fuzzy = torch.minimum(x, old) if self.learning_rule[k] == "fuzzy_and" else x
            if self.beta[k] == 1.0:  # eq. (5) with β = 1: (1 - 1)·old + 1·fuzzy is fuzzy, exactly
                upd = fuzzy
            else:  # a new node learns with β = 1 (fast commit)
                beta = torch.where(new, torch.ones((), dtype=w.dtype, device=w.device),
                                   torch.tensor(self.beta[k], dtype=w.dtype, device=w.device))[:, None]
                upd = (1 - beta) * old + beta * fuzzy
            upd = torch.where(overwrite[:, None], x, upd)
            upd = torch.where(found[:, None], upd, old)
            norms, row_norms = self._norms(k), upd.sum(-1)  # [S]: the written rows' norms, once
            if nets is None:
                w.scatter_(1, idx[:, None, None].expand(-1, 1, w.shape[-1]), upd[:, None])
                norms.scatter_(1, idx[:, None], row_norms[:, None])
            else:
                w.index_put_((nets, idx), upd)
                norms.index_put_((nets, idx), row_norms)
            key_before, key_after = _weights_key(w, version_before), _weights_key(w)
            self._norm_cache[k] = (key_after, norms)
            self._refresh_action_terms(k, idx, upd, row_norms, nets, key_before, key_after)
            hit = self._binary_cache.get(k)
            if hit is not None and hit[0] == key_before:  # the rows written decide
                self._binary_cache[k] = (key_after, hit[1] and _binary(upd))
            hit = self._dims_first_cache.get(k)
            if (hit is not None and hit[0] == key_before and self._binary_cache.get(k) == (key_after, True)
                    and (idx.numel() == 0 or int(idx.max()) < hit[1].shape[-1])):
                _put_column(hit[1], nets, idx, upd)
                self._dims_first_cache[k] = (key_after, hit[1])
            elif hit is not None:  # out of date, too narrow, or no longer read (fractional templates): freed
                del self._dims_first_cache[k]
            if k == self.state_channel:
                self._patch_overlaps(idx, upd, version_before, nets)
                self._refresh_part_dims(idx, upd, nets, key_before, key_after)
        if nets is None:
            self.num_committed += new.long()
            self.overwrites += (overwrite & found).long()
        else:
            self.num_committed.index_add_(0, nets, new.long())
            self.overwrites.index_add_(0, nets, (overwrite & found).long())
        self._learned = (state_before, weights_state(self), None if nets is None else nets.clone(), idx, found, new)
        return torch.where(found, J, -1)
