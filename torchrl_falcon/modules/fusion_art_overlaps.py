"""The state channel's overlaps ``|x ∧ w_j|`` of recent queries, kept for
:class:`~torchrl_falcon.modules.FusionART` and patched as it learns.

An agent presents the same state several times between two weight changes (to act on it, to
read ``Q(s, ·)`` for a TD target, to learn it), and learning changes one row per network. So
the overlaps of the last two queries are kept per network: a network whose query equals a kept
one reads its row, the others are computed, and :meth:`StateOverlaps.patch` recomputes the row
a learn wrote. Every value is the one a fresh computation gives (the same ``min``-then-``sum``
over one template).
"""
from __future__ import annotations

import torch

from .fusion_art_readout import pick, total, weights_key


#: the most elements of the ``[S, M, n, D]`` minimum (or ``[S, n, D]`` copy of a subset's
#: templates) that :func:`overlap` forms at once: a larger one leaves the cache, and faulting it
#: in costs more than the arithmetic.
BLOCK = 1 << 19


def binary(t: torch.Tensor) -> bool:
    """Whether every value of ``t`` is 0 or 1."""
    return torch.equal(t, (t > 0.5).to(t.dtype))


def overlap(x: torch.Tensor, w: torch.Tensor, nets: torch.Tensor | None = None, exact01: bool = False) -> torch.Tensor:
    """``|x ∧ w_j|`` for queries ``x`` ``[S, M, D]`` and templates ``w`` ``[G, N, D]`` of networks
    ``nets`` ``[S]`` (None: all, ``S = G``) -> ``[S, M, N]``.

    ``min``-then-``sum`` in blocks of nodes of at most :data:`BLOCK` values (each node's sum is the
    same either way); with ``D = 2`` the sum of the two minima (the same value; a reduction over
    2 is slow). With ``exact01`` (every value of ``x`` and ``w`` is 0 or 1, as fast learning on
    binary inputs keeps them) a matrix product: then ``min(x, w) = x·w`` and every partial sum
    is a small integer, exact in any order, so the values are the same.

    >>> x, w = torch.tensor([[[0.25, 0.75]]]), torch.tensor([[[0.5, 0.5], [0.125, 0.875]]])
    >>> overlap(x, w).tolist()
    [[[0.75, 0.875]]]
    """
    S, M, D = x.shape
    if nets is None and (exact01 or D == 2 or w.shape[1] * S * M * D <= BLOCK):
        if exact01:
            return torch.matmul(x, w.transpose(1, 2))
        if D == 2:
            return torch.minimum(x[:, :, None, 0], w[:, None, :, 0]) + torch.minimum(x[:, :, None, 1], w[:, None, :, 1])
        return total(torch.minimum(x[:, :, None, :], w[:, None]))
    step = max(1, BLOCK // max(1, S * D * (1 if exact01 else M)))
    out = x.new_empty(S, M, w.shape[1])
    for a in range(0, w.shape[1], step):
        wb = w[:, a:a + step] if nets is None else w[:, a:a + step].index_select(0, nets)
        out[:, :, a:a + step] = torch.matmul(x, wb.transpose(1, 2)) if exact01 else \
            overlap(x, wb) if D == 2 else total(torch.minimum(x[:, :, None, :], wb[:, None]))
    return out


def binary_weights(net, k: int) -> bool:
    """Whether every template value of channel ``k`` of ``net`` is 0 or 1, kept per weight version
    (:meth:`FusionART.learn` updates it from the rows it writes)."""
    w = net.weights[k]
    hit = net._binary.get(k)
    if hit is None or hit[0] != weights_key(w):
        hit = net._binary[k] = (weights_key(w), binary(w))
    return hit[1]


class StateOverlaps:
    """Up to two kept queries, each ``[weights key, x [G, D], |x ∧ w| [G, R], filled [G]]`` (a
    query of a subset of the networks fills only theirs), and for 0/1 templates their dims-first
    copy ``[G, D, capacity]``: a large 0/1 read sums the copy's rows at the query's ones (a
    pursuit state has 10-16 ones in 26-80 dims), reading those rows only."""

    def __init__(self):
        self.entries: list[list] = []
        self.dims_first: tuple | None = None  # (weights key, [G, D, capacity])

    def _fresh(self, w: torch.Tensor, xq: torch.Tensor, rows: int, nets: torch.Tensor | None,
               exact01: bool) -> torch.Tensor:
        """``|x ∧ w_j|`` ``[S, rows]`` of queries ``xq`` ``[S, D]``, computed (the sums of 0/1 values
        count ones: the same in any order)."""
        S, D = xq.shape
        if not exact01 or S * D * rows <= BLOCK:
            return overlap(xq[:, None], w[:, :rows], nets, exact01)[:, 0]
        if self.dims_first is None or self.dims_first[0] != weights_key(w):
            self.dims_first = (weights_key(w), w.transpose(1, 2).contiguous())
        wt = self.dims_first[1]
        ones = xq.nonzero()  # [nnz, 2]: query, dim; sorted by query
        g = ones[:, 0] if nets is None else nets[ones[:, 0]]
        offsets = torch.zeros(S, dtype=torch.long, device=xq.device)
        offsets[1:] = torch.bincount(ones[:, 0], minlength=S).cumsum(0)[:-1]
        rows_of = torch.nn.functional.embedding_bag(g * D + ones[:, 1], wt.view(-1, wt.shape[-1]), offsets, mode="sum")
        return rows_of[:, :rows]

    def read(self, w: torch.Tensor, x: torch.Tensor, rows: int, nets: torch.Tensor | None,
             exact01: bool = False) -> torch.Tensor:
        """``|x_m ∧ w_j|`` ``[S, M, rows]`` for queries ``x`` ``[S, M, D]`` of networks ``nets``
        (``exact01``: every value of ``x`` and ``w`` is 0 or 1, see :func:`overlap`)."""
        key, G = weights_key(w), w.shape[0]
        entries = [e for e in self.entries if e[0] == key]
        out = []
        for m in range(x.shape[1]):
            xm, best, best_eq, best_n = x[:, m], None, None, 0
            for e in entries:
                eq = pick(e[3], nets) & (pick(e[1], nets) == xm).all(-1)
                n = int(eq.sum())
                if n > best_n:
                    best, best_eq, best_n = e, eq, n
            if best is None:
                ov = self._fresh(w, xm, rows, nets, exact01)
            else:
                if best[2].shape[1] < rows:  # nodes added since: extend every network's row
                    extra = overlap(best[1][:, None], w[:, best[2].shape[1]:rows], None, exact01)[:, 0]
                    best[2] = torch.cat((best[2], extra), 1)
                ov = pick(best[2], nets)[:, :rows]
                if best_n < xm.shape[0]:  # the missed networks only
                    miss = (~best_eq).nonzero()[:, 0]
                    ov = ov.clone()
                    ov[miss] = self._fresh(w, xm[miss], rows, miss if nets is None else nets[miss], exact01)
            if best is None or best_n < xm.shape[0]:
                if nets is None:
                    entry = [key, xm.clone(), ov, torch.ones(G, dtype=torch.bool, device=w.device)]
                else:
                    entry = [key, xm.new_zeros(G, xm.shape[-1]).index_copy_(0, nets, xm),
                             ov.new_zeros(G, ov.shape[1]).index_copy_(0, nets, ov),
                             torch.zeros(G, dtype=torch.bool, device=w.device).index_fill_(0, nets, True)]
                entries = [entry] + entries[:1]
            out.append(ov)
        self.entries = entries
        return torch.stack(out, 1)

    def patch(self, before: tuple, after: tuple, g: torch.Tensor, idx: torch.Tensor, row: torch.Tensor,
              nets: torch.Tensor | None) -> None:
        """After a learn wrote ``row`` ``[S, D]`` at node ``idx`` of networks ``g`` (weights key
        ``before`` -> ``after``), recompute that node's overlap in every entry that was current,
        and write it into the dims-first copy if that was current."""
        if self.dims_first is not None and self.dims_first[0] == before:
            self.dims_first[1][g, :, idx] = row
            self.dims_first = (after, self.dims_first[1])
        for e in self.entries:
            if e[0] == before:
                col = overlap(pick(e[1], nets)[:, None], row[:, None])[:, 0, 0]
                inside = idx < e[2].shape[1]
                e[2] = e[2].index_put((g[inside], idx[inside]), col[inside])
                e[0] = after
