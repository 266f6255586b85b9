"""Bit masks of the state templates' parts: which nodes can pass a part vigilance of 1.

Under ``part_vigilance`` with every ``ρ_p = 1``, a query whose part dims hold only 0 or 1
passes part ``p`` at node ``j`` only where the node's template holds 1, or 1 to within
float32 rounding, at every dim of the part that the query holds at 1. A template value below
:data:`HIGH` leaves the part's float32 match ``|x_p ∧ w_p| / |x_p|`` below 1: the match's sum,
over at most a few thousand dims, is rounded by far less than ``1 - HIGH``. So
``masks[g, j]``, with bit ``i`` set where node ``j`` of network ``g`` holds at least ``HIGH`` at
part dim ``dims[i]``, marks a superset of the nodes that pass: those whose mask covers the
query's. Pursuit's states are of this kind (sonar cells, a one-hot bearing and a one-hot
distance). Where each node stands for about one state, a query passes at a handful of a
network's thousands of nodes.

The readout (:func:`readout_query`) and the learn's search (:func:`learn_search`) then score
only those nodes. They use the float operations of the full scans in
:mod:`~.fusion_art_kernels`, so they return the same nodes, and they test each candidate's
parts exactly as the scans do. :func:`build` forms the masks when the kernels take a network's
arrays; the learn kernel keeps them with :func:`update` as it writes each row.
"""
from __future__ import annotations

import numpy as np
from numba import njit

NEG = -np.inf
#: a template value at or above this may pass a part vigilance of 1 (see the module's docstring)
HIGH = np.float32(1.0 - 2.0 ** -10)
#: the masks serve a query only where at most one node in this many can pass its parts (the
#: kernels take it when they take a network's arrays): a node scored alone reads its template's
#: row from memory (about 0.6 µs at 31,000 nodes), while a full scan streams every template's
#: columns (about 20 ns a node; docs/performance.md)
SPARSE = 64


@njit(cache=True, nogil=True)
def update(w, g, j, dims, masks):
    """Renew node ``j``'s mask from its row-major state template ``w[g, j]``."""
    for k in range(masks.shape[2]):
        masks[g, j, k] = np.uint64(0)
    for i in range(dims.shape[0]):
        if w[g, j, dims[i]] >= HIGH:
            masks[g, j, i >> 6] |= np.uint64(1) << np.uint64(i & 63)


@njit(cache=True, nogil=True)
def build(w, dims, masks):
    """Fill ``masks`` ``[G, capacity, words]`` from the state templates ``w`` ``[G, capacity, D]``."""
    for g in range(masks.shape[0]):
        for j in range(masks.shape[1]):
            update(w, g, j, dims, masks)


@njit(cache=True, nogil=True)
def query(x, q, dims, qm):
    """Query ``x[q]``'s mask into ``qm``: False where a part dim holds a value other than 0 and 1
    (then the masks say nothing, and the full scan runs)."""
    qm[:] = np.uint64(0)
    for i in range(dims.shape[0]):
        v = x[q, dims[i]]
        if v == 1.0:
            qm[i >> 6] |= np.uint64(1) << np.uint64(i & 63)
        elif v != 0.0:
            return False
    return True


@njit(cache=True, nogil=True)
def _keep_mask(qm, keep, pstart, pend, km):  # the bits of qm that lie in the parts of bit set keep
    km[:] = np.uint64(0)
    for p in range(pstart.shape[0]):
        if (keep >> p) & 1:
            for i in range(pstart[p], pend[p]):
                bit = np.uint64(1) << np.uint64(i & 63)
                km[i >> 6] |= qm[i >> 6] & bit


@njit(cache=True, nogil=True, inline="always")
def _covers(m, qm):  # whether mask m covers qm
    for k in range(qm.shape[0]):
        if (qm[k] & ~m[k]) != 0:
            return False
    return True


@njit(cache=True, nogil=True)
def candidates(masks, g, lim, qm, out):
    """The nodes ``j < lim`` of network ``g`` whose mask covers ``qm``, in increasing order, into
    ``out``; their count."""
    c = 0
    m = masks[g]
    for j in range(lim):
        if _covers(m[j], qm):
            out[c] = j
            c += 1
    return c


@njit(cache=True, nogil=True, inline="always")
def _overlap(dims, vals, c, w, g, j):  # fusion_art_kernels._columns at one node: the same float64 adds, in order
    acc = 0.0
    for i in range(c):
        v, u = vals[i], w[g, j, dims[i]]
        acc += v if v < u else u
    return acc


@njit(cache=True, nogil=True, inline="always")
def part_fails(w, g, j, pd, pv, pa, pb, nxp, prho):
    """The bit mask of the query's parts (from ``_query_parts``) that node ``j`` fails:
    ``fusion_art_kernels._part_fails`` at one node, in the same float operations."""
    fails = np.int64(0)
    for p in range(pa.shape[0]):
        a, b, den = pa[p], pb[p], nxp[p]
        if den == 0:  # an empty part matches 1
            continue
        if b - a == 1:
            r = np.float32(min(pv[a], w[g, j, pd[a]])) / den
        else:
            acc = np.float64(min(pv[a], w[g, j, pd[a]]))
            for i in range(a + 1, b - 1):
                acc += min(pv[i], w[g, j, pd[i]])
            r = np.float32(acc + min(pv[b - 1], w[g, j, pd[b - 1]])) / den
        if r < prho[p]:
            fails |= np.int64(1) << p
    return fails


@njit(cache=True, nogil=True, inline="always")
def valid(j, ng, cap_at):  # a committed node or the uncommitted one, unless the cap takes it out (on_full="skip")
    return j <= ng and not (cap_at >= 0 and j == ng and ng >= cap_at)


@njit(cache=True, nogil=True, inline="always")
def _score(j, q, stamp, ws, ns, na, nv, g, ng, cap_at, sd, sv, cs, use_s, use_v, gs, gv, al_s, al_a, al_v,
           pd, pv, pa, pb, nxp, prho, loose, recip, fails):
    """Node ``j``'s choice without the action term, ``1 / (α_a + |w^a|)`` and failed parts for
    query ``q``, as the readout's scan forms them (once per query: ``stamp``)."""
    if stamp[j] == q:
        return
    stamp[j] = q
    T = np.float32(0.0)
    if use_s:
        T = (gs * np.float32(_overlap(sd, sv, cs, ws, g, j))) / (al_s + ns[g, j])
    if use_v:  # the third channel, not given: its overlap is its norm
        tv = (gv * nv[g, j]) / (al_v + nv[g, j])
        T = T + tv if use_s else tv
    loose[j] = T if valid(j, ng, cap_at) else np.float32(NEG)
    recip[j] = np.float32(1.0) / (al_a + na[g, j])
    fails[j] = part_fails(ws, g, j, pd, pv, pa, pb, nxp, prho)


@njit(cache=True, nogil=True, inline="always")
def _best(cand, nc, skip, loose, recip, fails, ga, col, action_vig, rho_a):
    """The first candidate of the largest ``loose[j] + recip[j]·γ_a·w_j^a[a]`` among those that
    pass the action vigilance and no part of ``skip``: ``argmax`` over a full row where every
    other node scores ``-inf`` (0 where all do; the first NaN where one is)."""
    J, bv = 0, NEG
    for i in range(nc):
        j = cand[i]
        if fails[j] & skip or (action_vig and col[j] < rho_a):
            continue
        v = loose[j] + recip[j] * ga * col[j]
        if v > bv:
            J, bv = j, v
        elif v != v:
            return j
    return J


@njit(cache=True, nogil=True)
def readout_query(ws, ns, na, nv, tat, g, ng, rows, cap_at, sd, sv, cs, use_s, use_v, gs, ga, gv, al_s, al_a, al_v,
                  pd, pv, pa, pb, nxp, prho, pstart, pend, action_vig, rho_a, fallback, keep_bits, listed, lists, count,
                  masks, qm, km, cand, cand2, stamp, q, loose, recip, fails, sparse, out):
    """``out[a]``: the node the readout of ``fusion_art_kernels.readout`` picks for each action
    (before its readout vigilance) for query ``q`` of network ``g``, whose mask is ``qm``, under
    part vigilances of 1 and no preferred parts. The fallback, where the action's pick is the
    uncommitted node, scores the nodes whose masks cover the kept parts' bits: those of the
    action's list where ``listed`` (:mod:`~.fusion_art_lists`), and the uncommitted node.
    Returns False, its picks incomplete, where more than one node in ``sparse`` can pass the
    parts, or the kept parts of an action's fallback."""
    lim = min(rows, ng + 1)
    nc = candidates(masks, g, lim, qm, cand)
    if nc * sparse > lim:
        return False
    for i in range(nc):
        _score(cand[i], q, stamp, ws, ns, na, nv, g, ng, cap_at, sd, sv, cs, use_s, use_v, gs, gv, al_s, al_a, al_v,
               pd, pv, pa, pb, nxp, prho, loose, recip, fails)
    every = (np.int64(1) << pa.shape[0]) - 1
    for a in range(out.shape[0]):
        col = tat[g, a]
        Ja = _best(cand, nc, every, loose, recip, fails, ga, col, action_vig, rho_a)
        if fallback and Ja == ng:  # the action's best node of those that pass the kept parts
            keep = keep_bits[a]
            _keep_mask(qm, keep, pstart, pend, km)
            if listed:  # the action's nodes that can pass the kept parts
                nk = 0
                lst = lists[g, a]
                for i in range(count[g, a]):
                    j = lst[i]
                    if _covers(masks[g, j], km):
                        cand2[nk] = j
                        nk += 1
                if ng < lim:
                    cand2[nk] = ng
                    nk += 1
            else:
                nk = candidates(masks, g, lim, km, cand2)
            if nk * sparse > lim:  # as many as a full scan costs: leave the query to it
                return False
            for i in range(nk):
                _score(cand2[i], q, stamp, ws, ns, na, nv, g, ng, cap_at, sd, sv, cs, use_s, use_v, gs, gv, al_s,
                       al_a, al_v, pd, pv, pa, pb, nxp, prho, loose, recip, fails)
            Jl = _best(cand2, nk, keep, loose, recip, fails, ga, col, action_vig, rho_a)
            if Jl != ng:
                Ja = Jl
        out[a] = Ja
    return True


@njit(cache=True, nogil=True, inline="always")
def pick(k, a0, a1, a2):  # channel k's array of a network's three (outside the row loops: no views inside)
    if k == 0:
        return a0
    if k == 1:
        return a1
    return a2


@njit(cache=True, nogil=True)
def learn_search(w0, w1, w2, n0, n1, n2, g, ng, rows, cap_at, d0, v0, c0, d1, v1, c1, d2, v2, c2, nx, use, gamma,
                 alpha, rk, rho_s, ks, pd, pv, pa, pb, nxp, prho, masks, qm, cand, sparse):
    """The node the learn's search (``fusion_art_search.search``, without match tracking or the
    overwrite rule) resonates at for network ``g``'s query of mask ``qm``: the first node of the
    largest choice (eq. 1) among those that pass every vigilance (eq. 4) and part, scoring only
    the nodes whose masks cover ``qm``; -1 where none does, and -2 (nothing searched) where more
    than one node in ``sparse`` can pass the parts."""
    J, bt = -1, np.float32(NEG)
    one = np.float32(1.0)
    lim = min(rows, ng + 1)
    nc = candidates(masks, g, lim, qm, cand)
    if nc * sparse > lim:
        return -2
    for i in range(nc):
        j = cand[i]
        if not valid(j, ng, cap_at):
            continue
        T = np.float32(0.0)
        ok = True
        ms = one
        for k in range(3):
            ov = np.float32(_overlap(pick(k, d0, d1, d2), pick(k, v0, v1, v2), pick(k, c0, c1, c2),
                                     pick(k, w0, w1, w2), g, j))
            if use[k]:
                T += (gamma[k] * ov) / (alpha[k] + pick(k, n0, n1, n2)[g, j])
            m = ov / max(nx[k], np.float32(1e-30)) if nx[k] > 0 else one
            ok = ok and m >= rk[k]
            if k == ks:
                ms = m
        if not (T > NEG and ok and ms >= rho_s):
            continue
        if J >= 0 and not T > bt:
            continue
        if part_fails(pick(ks, w0, w1, w2), g, j, pd, pv, pa, pb, nxp, prho) == 0:
            J, bt = j, T
    return J
