"""The readout's per-action competition by action group, for
:class:`~torchrl_falcon.modules.FusionART`.

For each action ``a`` the readout picks the first node of highest
``T_aj = base_j + t_aj``, where ``base_j`` is the other channels' choice and ``t_aj`` the
action term ``γ_a w_j^a[a] / (α_a + |w_j^a|)``. Built as one ``[G, A, N]`` sum, that is
``A`` times the node count, and its max was the largest single cost of a step at 10,000 nodes.
Under fast learning on one-hot actions a committed node's action template is one-hot (the
node *of* action ``b``) or all 0. Then ``t_aj`` is 0 unless ``j`` is of ``a``, and the
competition for ``a`` has three candidates, each the first largest of its kind:

* ``own``: the nodes of ``a``, at ``base_j + t_aj``: one max over a padded list of the
  nodes of each action (``[G, A, L]``, about ``N`` values in all, not ``A · N``);
* ``other``: the first largest ``base`` overall. Where that node is of another action, it
  is the best of the nodes not of ``a`` (``t_aj = 0``). Where it is of ``a``, ``own`` holds it
  at ``base_j + t_aj >= base_j`` (each term is ``>= 0``), so ``own`` is at least as large, at
  a node no later, and every node of another action is at most that large, at a later node:
  ``own`` wins;
* the uncommitted node ``n``, whose template is all 1, at ``base_n + t_an``.

The first largest of the three (ties to the lower node) is the node the full sum's first
largest gives: each value compared is the same sum of the same two numbers. Where some
committed node's action template is neither (fractional, or several 1s), the full sum is
used. :class:`ActionGroups` keeps the lists; :meth:`ActionGroups.learned` keeps them current
as :meth:`~torchrl_falcon.modules.FusionART.learn` writes nodes.
"""
from __future__ import annotations

import torch

from .fusion_art_rows import compact

#: group codes besides the actions ``0..A-1``: an all-zero action template (no term for any
#: action) and any other template (fractional, or several 1s: the full sum is needed).
ZERO, MIXED = -1, -2


def action_groups(wa: torch.Tensor) -> torch.Tensor:
    """The group of each action template ``wa`` ``[..., A]``: the action ``a`` where it is the
    one-hot ``e_a``, :data:`ZERO` where it is all 0, :data:`MIXED` otherwise.

    >>> action_groups(torch.tensor([[0.0, 1.0], [0.0, 0.0], [1.0, 1.0], [0.5, 0.0]])).tolist()
    [1, -1, -2, -2]
    """
    ones, zeros = (wa == 1).sum(-1), (wa == 0).sum(-1)
    A = wa.shape[-1]
    one_hot = (ones == 1) & (zeros == A - 1)
    return torch.where(one_hot, wa.argmax(-1), torch.where(zeros == A, ZERO, MIXED))


def own_terms(terms: torch.Tensor, group: torch.Tensor) -> torch.Tensor:
    """Each node's term for its own action: ``terms`` ``[G, A, ...]`` read at ``group``
    ``[G, ...]`` along the action axis; 0 where ``group`` is not an action (:data:`ZERO`,
    :data:`MIXED`).

    >>> own_terms(torch.tensor([[[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]]]), torch.tensor([[1, 0, -2]])).tolist()
    [[0.4000000059604645, 0.20000000298023224, 0.0]]
    """
    t = terms.gather(1, group.clamp(min=0).unsqueeze(1)).squeeze(1)
    return torch.where(group >= 0, t, 0.0)


class ActionGroups:
    """The nodes of each action, per network, for the grouped readout (module docstring).

    ``group`` ``[G, capacity]``: each node's group (:func:`action_groups`); ``lists``
    ``[G, A, L]``: one plus the nodes of each action, ascending, padded with 0 (the readout
    reads them from a row whose column 0 is ``-inf``); ``counts`` ``[G, A]``; ``own``
    ``[G, capacity]``: each node's term for its own action (0 for the other groups), taken
    from the readout's action terms; ``first_mixed`` ``[G]``: the first :data:`MIXED` node.
    ``key`` is what the lists were built for (the action terms' cache key).

    >>> wa = torch.tensor([[[0.0, 1.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]])  # 3 nodes + uncommitted
    >>> terms = (0.5 / (0.1 + wa.sum(-1))[..., None] * wa).transpose(1, 2)  # [G, A, N]
    >>> g = ActionGroups(None, wa, terms)
    >>> (g.lists - 1).tolist(), g.counts.tolist(), g.first_mixed.tolist()
    ([[[1, -1], [0, 2]]], [[1, 2]], [3])
    >>> base = torch.tensor([[0.2, 0.1, 0.3, 0.0]])
    >>> g.winners(base, torch.tensor([3]), terms, None).tolist()
    [[1, 2]]
    >>> (base[:, None, :] + terms).max(-1).indices.tolist()  # the full sum's winners
    [[1, 2]]
    """

    def __init__(self, key, wa: torch.Tensor, terms: torch.Tensor):
        self.key = key
        self.group = action_groups(wa)  # [G, capacity]
        G, cap, A = wa.shape
        mine = self.group[:, None, :] == torch.arange(A, device=wa.device)[:, None]  # [G, A, capacity]
        at, live = compact(mine)
        self.lists = torch.where(live, at + 1, 0)
        if self.lists.shape[-1] == 0:  # no node has an action yet: one padding column
            self.lists = torch.zeros(G, A, 1, dtype=torch.long, device=wa.device)
        self.counts = live.sum(-1)
        self.own = own_terms(terms, self.group)
        self.first_mixed = self._first_mixed(self.group)
        self._buf: torch.Tensor | None = None

    @staticmethod
    def _first_mixed(group: torch.Tensor) -> torch.Tensor:
        """The first :data:`MIXED` node of each row of ``group`` (its length where none is)."""
        mixed = group == MIXED
        return torch.where(mixed.any(-1), mixed.byte().argmax(-1), group.shape[-1])

    def usable(self, n: torch.Tensor, nets: torch.Tensor | None) -> bool:
        """Whether the grouped readout applies to networks ``nets`` with ``n`` ``[S]`` committed
        nodes: no committed node is :data:`MIXED`, and each uncommitted node ``n`` is (its
        template all 1)."""
        first = self.first_mixed if nets is None else self.first_mixed.index_select(0, nets)
        return torch.equal(first, n)

    def _row(self, S: int, rows: int, like: torch.Tensor) -> torch.Tensor:
        """A reused ``[S, rows + 1]`` buffer whose column 0 is ``-inf`` (what padding reads)."""
        buf = self._buf
        if buf is None or buf.numel() < S * (rows + 1) or buf.dtype != like.dtype:
            buf = self._buf = torch.empty(2 * S * (rows + 1), dtype=like.dtype, device=like.device)
        row = buf[:S * (rows + 1)].view(S, rows + 1)
        row[:, 0] = float("-inf")
        return row

    def winners(self, base: torch.Tensor, n: torch.Tensor, terms: torch.Tensor,
                nets: torch.Tensor | None) -> torch.Tensor:
        """``[S, A]``: the first node of highest ``base + t_a`` for each action, from the other
        channels' choice ``base`` ``[S, rows]`` (``-inf`` past node ``n``) and the action terms
        ``terms`` ``[G, A, capacity]`` (all ``>= 0``), for networks ``nets`` (None: all) with
        ``n`` ``[S]`` committed nodes. Call only where :meth:`usable`."""
        S, rows = base.shape
        pick = (lambda t: t) if nets is None else (lambda t: t.index_select(0, nets))
        lists = pick(self.lists)
        A, L = lists.shape[1:]
        # own: the nodes of a at base_j + t_aj (padding: -inf)
        v = self._row(S, rows, base)
        torch.add(base, pick(self.own[:, :rows]), out=v[:, 1:])
        own_v, pos = v.gather(1, lists.view(S, A * L)).view(S, A, L).max(-1)
        own_j = lists.gather(2, pos[..., None])[..., 0] - 1
        # other: the first largest base overall, top_j. For a node of a's own it stands for the
        # node at base, below its own value, which own compares at the same index.
        top_v, top_j = base.max(-1)
        # the uncommitted node at its own value (the other candidates read it at base_n, below)
        g = torch.arange(S, device=n.device) if nets is None else nets
        t_u = terms[g[:, None], torch.arange(A, device=n.device), n[:, None]]  # [S, A]
        un_v = base.gather(1, n[:, None]) + t_u
        vals = torch.stack((own_v, top_v[:, None].expand(S, A), un_v), -1)  # [S, A, 3]
        idx = torch.stack((own_j, top_j[:, None].expand(S, A), n[:, None].expand(-1, A)), -1)
        best = vals.amax(-1, keepdim=True)
        # every value -inf: node 0, as the full sum's first largest (own's padding reads -1)
        return torch.where(vals == best, idx, rows).amin(-1).clamp(min=0)

    def learned(self, idx: torch.Tensor, upd: torch.Tensor, terms: torch.Tensor,
                nets: torch.Tensor | None) -> bool:
        """Bring the lists up to date after node ``idx`` ``[S]`` of networks ``nets`` (distinct)
        was written with action template ``upd`` ``[S, A]`` and the action terms became
        ``terms``. A node that joins an action past that action's last node is appended (a new
        node, the common case). Returns False where the lists cannot be patched (a node left an
        action, or joined one before its last node): then they must be rebuilt."""
        G, cap = self.group.shape
        g = torch.arange(G, device=idx.device) if nets is None else nets
        new, old = action_groups(upd), self.group[g, idx]
        t = terms[g, :, idx]  # [S, A]: the written nodes' terms
        self.own[g, idx] = own_terms(t, new)
        moved = new != old
        if not bool(moved.any()):
            return True
        g, idx, new, old = g[moved], idx[moved], new[moved], old[moved]
        if bool((old >= 0).any()):  # a node left an action
            return False
        self.group[g, idx] = new
        first = self.first_mixed[g]
        became = new == MIXED
        after = (idx + 1).clamp(max=cap - 1)
        # a node that is no longer MIXED and was the first: usually the next one is (fresh rows are all 1)
        nxt = torch.where((idx + 1 < cap) & (self.group[g, after] == MIXED), idx + 1, -1)
        first = torch.where(became, torch.minimum(first, idx), torch.where(first == idx, nxt, first))
        self.first_mixed[g] = first
        if bool((first < 0).any()):
            self.first_mixed = self._first_mixed(self.group)
        joins = new >= 0
        if not bool(joins.any()):
            return True
        g, idx, a = g[joins], idx[joins], new[joins]
        c = self.counts[g, a]
        last = self.lists[g, a, (c - 1).clamp(min=0)] - 1
        if bool(((c > 0) & (last >= idx)).any()):
            return False
        if int(c.max()) >= self.lists.shape[-1]:  # room for one more in every list
            self.lists = torch.cat((self.lists, torch.zeros_like(self.lists)), -1)
        self.lists[g, a, c] = idx + 1
        self.counts[g, a] += 1
        return True
