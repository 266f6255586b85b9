"""Each action's list of the committed nodes that pass the readout's action vigilance.

Under ``readout.action_vigilance`` a node answers action ``a`` only where its action template
holds ``w^a[a] ≥ ρ_a``, and a node learned from a one-hot action passes for that action alone.
So the readout need not score every node for every action: ``lists[g, a, :count[g, a]]`` holds
the committed nodes of network ``g`` that pass for ``a``, in increasing order (the order of a
full scan, so that a tie goes to the lower index, as ``argmax`` gives it), and the uncommitted
node, whose template is all ones, is scored apart. Over all actions the readout then scores
about one node per node instead of one per node and action.

:func:`build` forms the lists from the dims-first action templates when the kernels take a
network's arrays; the learn kernel keeps them with :func:`update` as it writes each row.
"""
from __future__ import annotations

import numpy as np
from numba import njit

NEG = -np.inf


@njit(cache=True, nogil=True)
def build(ta, n, thr, lists, count):
    """Fill ``lists`` ``[G, A, capacity]`` and ``count`` ``[G, A]`` from the dims-first action
    templates ``ta`` ``[G, A, capacity]`` of the ``n[g]`` committed nodes, at vigilance ``thr``."""
    for g in range(ta.shape[0]):
        for a in range(ta.shape[1]):
            col, lst, c = ta[g, a], lists[g, a], 0
            for j in range(n[g]):
                if col[j] >= thr:
                    lst[c] = j
                    c += 1
            count[g, a] = c


@njit(cache=True, nogil=True)
def update(ta, g, j, n, thr, lists, count):
    """Node ``j`` of network ``g`` was written (``n`` already counts it if it is new): add it to
    the lists of the actions it now passes, drop it from the others, keeping their order."""
    for a in range(ta.shape[1]):
        lst, c = lists[g, a], count[g, a]
        lo, hi = 0, c
        while lo < hi:  # where j is, or goes
            mid = (lo + hi) >> 1
            if lst[mid] < j:
                lo = mid + 1
            else:
                hi = mid
        present = lo < c and lst[lo] == j
        member = j < n[g] and ta[g, a, j] >= thr
        if member and not present:
            for i in range(c, lo, -1):
                lst[i] = lst[i - 1]
            lst[lo] = j
            count[g, a] = c + 1
        elif present and not member:
            for i in range(lo, c - 1):
                lst[i] = lst[i + 1]
            count[g, a] = c - 1


@njit(cache=True, nogil=True)
def best(base, recip, ga, col, lst, cnt, ng, rows, rho_a, keep, fails):
    """What :func:`~.fusion_art_kernels._best_action_node` returns under the action vigilance,
    scoring only the action's list ``lst[:cnt]`` and the uncommitted node ``ng``: the first node of
    the largest score ``base[j] + recip[j]·γ_a·w_j^a[a]`` (0 where every score is ``-inf``, as
    ``argmax`` of a row of ``-inf``; the first NaN where one is)."""
    best_v, J = NEG, 0
    for i in range(cnt):
        j = lst[i]
        if keep and fails[j] & keep:
            continue
        v = base[j] + recip[j] * ga * col[j]
        if v > best_v:
            best_v, J = v, j
        elif v != v:
            return j
    if ng < rows and col[ng] >= rho_a and not (keep and fails[ng] & keep):
        v = base[ng] + recip[ng] * ga * col[ng]
        if v > best_v or v != v:
            J = ng
    return J
