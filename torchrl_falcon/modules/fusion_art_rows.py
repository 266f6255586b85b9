"""Candidate rows for :class:`~torchrl_falcon.modules.FusionART`: the nodes a query's part
tests leave, gathered so that choice and matches are computed on those rows only.

With ``part_vigilance`` a node can resonate with (and, in the readout, answer for) a query
only if it passes every part's test. Where a part of the query is one-hot, that test reads
one template value: ``|x_p ∧ w_p| / |x_p| = w[d]`` for the part's 1 at dim ``d``. So the
nodes that pass are found from ``P`` values per node instead of the ``D`` of a full overlap,
and everything else (eq. 1, eq. 4, the per-action competition) runs on them alone. Each value
computed there is the one the full computation gives at that row, and the first largest
row of a competition is the same (the rows keep their ascending order).
"""
from __future__ import annotations

import torch


def gather_rows(t: torch.Tensor, nets: torch.Tensor | None, at: torch.Tensor) -> torch.Tensor:
    """Rows ``at`` ``[S, ...]`` (node indices) of ``t`` ``[G, capacity, ...]`` for networks
    ``nets`` ``[S]`` (None: every network, ``S = G``): ``[S, ..., *t.shape[2:]]``.

    >>> t = torch.arange(12.0).view(2, 3, 2)
    >>> gather_rows(t, torch.tensor([1]), torch.tensor([[[2, 0]]])).tolist()
    [[[[10.0, 11.0], [6.0, 7.0]]]]
    """
    G, cap = t.shape[:2]
    g = torch.arange(G, device=t.device) if nets is None else nets
    flat = (g.view(-1, *([1] * (at.ndim - 1))) * cap + at).reshape(-1)
    return t.reshape(G * cap, *t.shape[2:]).index_select(0, flat).view(*at.shape, *t.shape[2:])


def part_pass(wt: torch.Tensor, nets: torch.Tensor | None, rows: int, at: torch.Tensor,
              empty: torch.Tensor, rhos: list[float]) -> torch.Tensor:
    """Whether rows ``0..rows-1`` pass parts with one-hot queries, from the templates' part
    dims laid out dims-first, ``wt`` ``[G, U, capacity]`` (networks ``nets``): part ``p`` of
    query ``m`` has its 1 at part dim ``at[s, m, p]`` (or is ``empty``, match 1), so its
    match is that template value and it passes where the value is at least ``rhos[p]``.
    ``at``, ``empty`` ``[S, M, P]`` -> ``[S, M, rows]`` bool. Each part reads one
    contiguous row of ``wt`` per query.

    >>> wt = torch.tensor([[[1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]])  # 2 dims, 3 nodes
    >>> part_pass(wt, None, 3, torch.tensor([[[1]]]), torch.tensor([[[False]]]), [1.0]).tolist()
    [[[False, True, True]]]
    """
    G, U, cap = wt.shape
    g = torch.arange(G, device=wt.device) if nets is None else nets
    S, M, P = at.shape
    flat = (g.view(-1, 1, 1) * U + at).reshape(-1)
    vals = wt.view(G * U, cap)[:, :rows].index_select(0, flat).view(S, M, P, rows)
    ok = None
    for p, rho in enumerate(rhos):
        t = (vals[:, :, p] >= rho) | empty[:, :, p, None]
        ok = t if ok is None else ok & t
    return ok


def compact(mask: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``True`` positions of ``mask`` ``[S, M, R]`` per ``(s, m)``, ascending, padded
    with row 0: ``(at, live)`` ``[S, M, K]`` with ``K`` the largest count (``live`` marks
    the positions that are not padding).

    >>> at, live = compact(torch.tensor([[[False, True, True], [True, False, False]]]))
    >>> at.tolist(), live.tolist()
    ([[[1, 2], [0, 0]]], [[[True, True], [True, False]]])
    """
    S, M, R = mask.shape
    counts = mask.sum(-1).view(-1)
    K = int(counts.max()) if counts.numel() else 0
    r, j = mask.view(S * M, R).nonzero(as_tuple=True)
    rank = torch.arange(r.numel(), device=mask.device) - (counts.cumsum(0) - counts)[r]
    at = torch.zeros(S * M, K, dtype=torch.long, device=mask.device).index_put_((r, rank), j)
    live = torch.arange(K, device=mask.device) < counts[:, None]
    return at.view(S, M, K), live.view(S, M, K)


def first_max(T: torch.Tensor, at: torch.Tensor) -> torch.Tensor:
    """The row of the first largest value of ``T`` ``[S, M, (A,) K]`` over candidate rows
    ``at`` ``[S, M, K]``: what ``argmax`` over every row gives, 0 where every value is
    ``-inf`` (as ``argmax`` of an all ``-inf`` row of every node).

    >>> first_max(torch.tensor([[[1.0, 3.0, 3.0]]]), torch.tensor([[[4, 6, 9]]])).tolist()
    [[6]]
    """
    v, pos = T.max(-1)
    idx = at.gather(-1, pos) if T.ndim == 4 else at.gather(-1, pos[..., None])[..., 0]
    return torch.where(v > float("-inf"), idx, 0)
