"""The learn kernel's resonance search (:meth:`FusionART._search` as one compiled loop): the
candidates in descending choice, the first that resonates at the vigilance reached."""
from __future__ import annotations

import numpy as np
from numba import njit

NEG = -np.inf
#: the stoppers a learn's search tries one pass at a time before it sorts them
LAZY = 4


@njit(cache=True, nogil=True, inline="always")
def _before(tc, c, tp, p):  # whether candidate c comes before p in the search: a larger T, or a tie and a lower index
    return tc > tp or (tc == tp and c < p)


@njit(cache=True, nogil=True)
def search(T, mks, ok, exact, rows, rho_s, tracking, step, overwrite, stop, stop_t, bmax):
    """:meth:`FusionART._search` over the nodes ``j < rows``: ``(J, accepted)``, ``J = -1`` where
    no node resonates. ``T``: each node's choice (``-inf``: not a candidate); ``mks``: its state
    match; ``ok``: whether it passes the other channels and the parts; ``exact``: whether it
    matches perfectly (the overwrite rule's test).

    The candidates come in descending ``T`` order (ties: the lower index), and the search stops at
    the first that resonates at the vigilance reached (match tracking raises it past each
    candidate to ``min(m + step, 1)``) or, under the overwrite rule, matches perfectly. Only a
    *stopper*, a candidate that resonates at ``ρ`` or matches perfectly, can end it: the first
    :data:`LAZY` stoppers are tried in turn, each against the candidates before it in one pass;
    past them the stoppers are sorted and one pass over the nodes finds the vigilance before
    each."""
    neg, one = np.float32(NEG), np.float32(1.0)
    nst = 0
    for j in range(rows):
        if T[j] > neg and ((ok[j] and mks[j] >= rho_s) or (overwrite and exact[j])):
            stop[nst], stop_t[nst] = j, T[j]
            nst += 1
    prev_t, prev = np.float32(np.inf), -1
    for _ in range(min(LAZY, nst)):
        q = -1
        for i in range(nst):  # the next stopper after the last one tried
            if _before(prev_t, prev, stop_t[i], stop[i]) and (q < 0 or _before(stop_t[i], stop[i], stop_t[q], stop[q])):
                q = i
        c, tc = stop[q], stop_t[q]
        vig = rho_s
        if tracking:
            for j in range(rows):
                if _before(T[j], j, tc, c):
                    vig = max(vig, min(mks[j] + step, one))
        accepted = ok[c] and mks[c] >= vig
        if accepted or (overwrite and exact[c]):
            return c, accepted
        prev_t, prev = tc, c
    if nst <= LAZY:
        return -1, False
    order = np.argsort(-stop_t[:nst], kind="mergesort")  # the search's order: ties stay by index
    if tracking:  # bmax[b]: the largest min(m + step, 1) of the candidates with b stoppers before them or them
        bmax[:nst + 1] = neg
        for j in range(rows):
            if T[j] == neg:
                continue
            lo, hi = 0, nst  # a binary search over the sorted stoppers
            while lo < hi:
                mid = (lo + hi) >> 1
                c = stop[order[mid]]
                if c == j or _before(stop_t[order[mid]], c, T[j], j):
                    lo = mid + 1
                else:
                    hi = mid
            bmax[lo] = max(bmax[lo], min(mks[j] + step, one))
    vig = rho_s
    for q in range(nst):
        c = stop[order[q]]
        if tracking:
            vig = max(vig, bmax[q])
        accepted = ok[c] and mks[c] >= vig
        if accepted or (overwrite and exact[c]):
            return c, accepted
    return -1, False
