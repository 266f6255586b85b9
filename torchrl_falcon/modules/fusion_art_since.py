"""The readout's winners of a query read just before a :meth:`FusionART.learn`, brought up to
date instead of recomputed (:attr:`FusionART.patch_readout`).

A TD-FALCON step reads ``Q(s', ·)`` for its target, then learns one node per network, and the
next acting step reads ``Q(s', ·)`` again (the same query wherever the trial goes on). The
learn wrote one row ``c_g`` of each network ``g`` (where it learned at all) and, where that
was a new node, moved the uncommitted node from ``n_g`` to ``n_g + 1``. Every other row, and
so its choice value for every action, is as it was. For each action ``a`` the old winner
``J_a`` was the first largest of all the old rows. So, where ``J_a`` is not a rewritten
committed node, the new winner is the first largest of three rows: ``J_a``, ``c_g`` and the
uncommitted node:

* every unchanged row is at most ``J_a``'s value (and, at that value, after ``J_a``), so
  ``J_a`` stands for all of them;
* where ``J_a`` was the uncommitted node ``n_g`` and a new node was committed there, the
  uncommitted template (all 1) moved to ``n_g + 1`` with the same value for every action; it
  was strictly above every other old row, and ``n_g + 1`` is after them all, so ``{c_g,
  n_g + 1}`` holds the winner;
* where ``J_a`` is the committed node ``c_g`` rewritten and its value for ``a`` did not fall
  (under fast learning its template lost bits, often bits the query lacks, and its norm
  fell), it is still above every unchanged row, or level with them and before them (it was
  the first largest), so again ``{c_g, n_g}`` holds the winner. The readout keeps each
  winner's value for this test.

A network whose query changed (its trial was reset) or whose winner for some action is a
rewritten node whose value fell is read afresh, as the full readout reads it. The
candidates' values are those :meth:`FusionART._terms` gives at their rows
(:meth:`FusionART._terms_at`, the same sums), plus the cached action terms: the same
winners, bit for bit (``tests/modules/test_fusion_art_since.py``).
"""
from __future__ import annotations

import torch

from .fusion_art_rows import gather_rows

#: read every network afresh where more than this fraction must be (the subset readout's
#: fixed cost then outweighs the rows saved).
STALE_FRACTION = 0.5
#: the size (networks × rows read) from which the readout is patched: below it the patch's
#: fixed cost (the candidates' values, the reset networks' subset readout) outweighs the
#: readout it saves. The Figs. 12-14 all-bearing team, 80 networks, end to end
#: (``benchmarks/bench_large_team.py``, repeats): 0.93x at 2,138 nodes per agent, 0.94-1.02x
#: at 4,339, 1.00-1.06x at 6,477, 1.04x at 8,600, 1.11-1.19x at 10,738; the rule takes it
#: from 6,000.
PATCHED_ABOVE = 480_000


def in_use(net) -> bool:
    """Whether ``net`` patches its readouts now: :attr:`FusionART.patch_readout` on, and at
    least :data:`PATCHED_ABOVE` networks × rows."""
    return net.patch_readout and net.num_networks * net._rows() >= PATCHED_ABOVE


def weights_state(net) -> tuple:
    """What a learn changes in :meth:`FusionART._winners_key`: each weight tensor's identity and
    in-place version, and the committed counts'."""
    return (tuple((id(w), w._version) for w in net.weights), id(net.num_committed), net.num_committed._version)


def applies(net, x: torch.Tensor | None, nets: torch.Tensor | None, num_actions: int | None,
            action_channel: int) -> bool:
    """Whether a readout of ``x`` over networks ``nets`` can be patched after a learn (and so
    keeps its winners' values): one query per network over every network, and none of the
    tests that make a row's answer depend on more than its own value (part tests,
    preferences, vigilance at readout, the node cap's skip rule)."""
    return (x is not None and x.ndim == 2 and nets is None and in_use(net)
            and not (net.part_vigilance or net.readout_prefer or net.readout_vigilance
                     or net.readout_action_vigilance)
            and not (net.max_nodes is not None and net.on_full == "skip")
            and (num_actions is None or num_actions == net.channel_dims[action_channel]))


def candidate_values(net, inputs: list, cand: torch.Tensor, action_channel: int) -> torch.Tensor:
    """``[G, A, K]``: each action's choice value at rows ``cand`` ``[G, K]`` (every row at most
    ``n_g``), the values the full readout compares: the other channels' terms at those rows
    (:meth:`FusionART._terms_at`) plus the cached action terms."""
    at = cand[:, None, :]  # [G, 1, K]
    ws = gather_rows(net.weights[net.state_channel], None, at)
    base, _ = net._terms_at(inputs, at, False, action_channel, None, ws)  # [G, 1, K]
    terms = net._action_terms(action_channel)  # [G, A, capacity]
    G, K = cand.shape
    return base[:, 0][:, None, :] + terms.gather(2, cand[:, None, :].expand(G, terms.shape[1], K))


def winner_values(net, inputs: list, J: torch.Tensor, action_channel: int) -> torch.Tensor:
    """``[G, A]``: the value of each action's winner ``J`` ``[G, A]`` for that action."""
    return candidate_values(net, inputs, J, action_channel).diagonal(dim1=1, dim2=2)


def patched_winners(net, hit: tuple, key: tuple, inputs: list, action_channel: int,
                    num_actions: int | None) -> tuple[torch.Tensor, int] | None:
    """``(J, rows)`` of :meth:`FusionART._action_winners_fresh` over every network from the
    cached readout ``hit`` (``(key, nets, x, (J, rows), winner values)``, read before the
    last learn), or None where it cannot be brought up to date (no learn or another change
    since, a different query shape, or most networks to read afresh). ``key`` is the
    readout's key now (see :meth:`FusionART._winners_key`)."""
    if net._learned is None or net._learned[2] is not None or hit[4] is None:
        return None
    before, after, _, idx, found, new = net._learned
    old_key, old_nets, old_x, (J_old, _), v_old = hit
    if old_nets is not None or old_key[:3] != key[:3] or old_key[6:] != key[6:] \
            or old_key[3:6] != before or key[3:6] != after:
        return None
    x = inputs[net.state_channel]
    if old_x.shape != x.shape or J_old.ndim != 2:
        return None
    G, A = J_old.shape
    n = net.num_committed
    c = torch.where(found, idx, J_old[:, 0])  # not learned: a repeat of a candidate
    cand = torch.cat((J_old, c[:, None], n[:, None]), 1)  # [G, A + 2]: ascending not needed
    vals = candidate_values(net, inputs, cand, action_channel)  # [G, A, A + 2]
    fell = (found & ~new)[:, None] & (J_old == idx[:, None]) & (vals[:, :, A] < v_old)  # [G, A]
    stale = (old_x != x).any(-1) | fell.any(-1)
    n_stale = int(stale.sum())
    if n_stale > STALE_FRACTION * G:
        return None
    best = vals.amax(-1, keepdim=True)
    rows = net._rows()
    J = torch.where(vals == best, cand[:, None, :], rows).amin(-1)
    if n_stale:
        r = stale.nonzero()[:, 0]
        sub = [None if v is None else v.index_select(0, r) for v in inputs]
        J_r, _ = net._action_winners_fresh(sub, action_channel, num_actions, r)
        J = J.index_copy(0, r, J_r)
    return J, rows
