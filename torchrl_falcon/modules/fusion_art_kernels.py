"""The compiled CPU kernels of :class:`~torchrl_falcon.modules.FusionART`: the readout (which
node answers each action, :func:`~.fusion_art_readout.winners`) and a learn (the resonance
search and eq. (5), :meth:`FusionART.learn`), as Numba loops over networks and nodes.

At the sizes TD-FALCON runs (tens of networks, tens to thousands of nodes) a step of eager
tensor operations costs its number of operations, not its arithmetic; one compiled loop per
readout or learn costs its arithmetic. Each kernel computes what the torch code computes, in
the same float32 operations: choice terms ``(γ·|x ∧ w|) / (α + |w|)`` added channel by
channel, the action term ``(1 / (α + |w|))·γ·w[a]``, ratios for the matches, and every sum as
:func:`~.fusion_art_readout.total` forms it (float64, rounded once), so a network on the CPU
gives the bits the torch code gives (``tests/modules/test_fusion_art_kernels.py``). No
``fastmath``: a reassociated or contracted float op would change them.

The arrays are the module's own buffers, seen through ``Tensor.numpy()``, and a dims-first copy
of the templates kept beside them; a learn writes the rows (in both), their norms and the
counts in place, and :func:`learn` then marks the buffers changed (a version bump) so that
every cache keyed on them is renewed.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit
from torch.autograd.graph import increment_version

from . import fusion_art_lists as lists_
from . import fusion_art_masks as masks_
from .fusion_art_checks import full
from .fusion_art_masks import pick as _pick
from .fusion_art_masks import valid as _valid
from .fusion_art_readout import check_keep, weights_key
from .fusion_art_search import search as _search

NEG = -np.inf
#: the most parts (``part_vigilance`` and ``readout_prefer`` together) the kernels test: each
#: row's failed parts are one bit mask.
MAX_PARTS = 62


@njit(cache=True, nogil=True)
def _total(x, s):  # Σ x[s] in float64, rounded to float32 (fusion_art_readout.total)
    acc = 0.0
    for d in range(x.shape[1]):
        acc += x[s, d]
    return np.float32(acc)


@njit(cache=True, nogil=True)
def _support(x, s, dims, vals):
    """The dims of query ``x[s]`` that hold a value above 0, into ``dims`` and ``vals``; their count.
    A dim at 0 adds an exact 0 to ``|x ∧ w|`` (templates lie in [0, 1]), so the sums skip it."""
    c = 0
    for d in range(x.shape[1]):
        if x[s, d] > 0:
            dims[c], vals[c] = d, x[s, d]
            c += 1
    return c


@njit(cache=True, nogil=True, inline="always")
def _overlap(dims, vals, c, w, g, j):
    """``|x ∧ w[g, j]|`` over the query's support: four float64 sums, exact (so equal to
    :func:`~.fusion_art_readout.total` of the minima) where that is."""
    a0 = a1 = a2 = a3 = 0.0
    i = 0
    while i + 4 <= c:
        a0 += min(vals[i], w[g, j, dims[i]])
        a1 += min(vals[i + 1], w[g, j, dims[i + 1]])
        a2 += min(vals[i + 2], w[g, j, dims[i + 2]])
        a3 += min(vals[i + 3], w[g, j, dims[i + 3]])
        i += 4
    while i < c:
        a0 += min(vals[i], w[g, j, dims[i]])
        i += 1
    return np.float32((a0 + a1) + (a2 + a3))


@njit(cache=True, nogil=True)
def _columns(dims, vals, c, wT, g, rows, acc):
    """``acc[j] = |x ∧ w_j|`` (float64, exact where :func:`~.fusion_art_readout.total` is) for
    every node ``j < rows``, from the dims-first templates ``wT[g, d, j]``: one pass over the
    nodes per dim of the query's support, which the compiler vectorizes."""
    for j in range(rows):
        acc[j] = 0.0
    for i in range(c):
        v = vals[i]
        col = wT[g, dims[i]]
        for j in range(rows):
            u = col[j]
            acc[j] += v if v < u else u


@njit(cache=True, nogil=True)
def _query_parts(x, s, union, pstart, pend, pd, pv, pa, pb, nxp):
    """Query ``x[s]``'s parts: each part ``p``'s dims above 0 at ``pd[pa[p]:pb[p]]`` (values
    ``pv``), and its ``max(|x_p|, 1e-30)`` (0 for an empty part, which matches 1)."""
    c = 0
    for p in range(pstart.shape[0]):
        pa[p] = c
        acc = 0.0
        for i in range(pstart[p], pend[p]):
            v = x[s, union[i]]
            if v > 0:
                pd[c], pv[c] = union[i], v
                acc += v
                c += 1
        pb[p] = c
        nx = np.float32(acc)  # a part of two dims: the float32 sum the torch code forms
        nxp[p] = max(nx, np.float32(1e-30)) if nx > 0 else np.float32(0.0)


@njit(cache=True, nogil=True)
def _part_fails(pd, pv, pa, pb, nxp, prho, wT, g, rows, acc, fails):
    """``fails[j]``: the bit mask of the query's parts (from :func:`_query_parts`) whose match
    ``|x_p ∧ w_p| / |x_p|`` at node ``j < rows`` is below ``ρ_p``, from the dims-first templates
    ``wT``: each part's float64 sum over its support, the last dim's pass testing it."""
    fails[:rows] = 0
    for p in range(pa.shape[0]):
        a, b, den, rp, bit = pa[p], pb[p], nxp[p], prho[p], np.int64(1) << p
        if den == 0:  # an empty part matches 1
            continue
        for i in range(a, b - 1):
            v, col = pv[i], wT[g, pd[i]]
            if i == a:
                for j in range(rows):
                    acc[j] = min(v, col[j])
            else:
                for j in range(rows):
                    acc[j] += min(v, col[j])
        v, col = pv[b - 1], wT[g, pd[b - 1]]
        if b - a == 1:
            for j in range(rows):
                if np.float32(min(v, col[j])) / den < rp:
                    fails[j] |= bit
        else:
            for j in range(rows):
                if np.float32(acc[j] + min(v, col[j])) / den < rp:
                    fails[j] |= bit


@njit(cache=True, nogil=True)
def _best_action_node(base, recip, ga, col, rows, action_vig, rho_a, keep, fails, v):
    """The first ``j < rows`` of the largest score ``v[j]``, ``base[j]`` plus the action term
    ``γ_a w_j^a[a] / (α_a + |w_j^a|)`` (``-inf`` where the action vigilance or a kept part,
    ``keep & fails[j]``, fails): torch's ``max(-1).indices``. ``v``: a buffer of ``rows``, left
    holding the scores."""
    for j in range(rows):
        v[j] = base[j] + recip[j] * ga * col[j]
    if action_vig:
        for j in range(rows):
            if col[j] < rho_a:
                v[j] = NEG
    if keep:
        for j in range(rows):
            if fails[j] & keep:
                v[j] = NEG
    return np.argmax(v[:rows])


@njit(cache=True, nogil=True)
def _rows_of(n, nets, extra, cap):  # the rows read: the largest count among the networks, plus extra (FusionART._rows)
    top = 0
    for s in range(nets.shape[0]):
        top = max(top, n[nets[s]])
    return min(top + extra, cap)


@njit(cache=True, nogil=True)
def readout(w0, w1, w2, n0, n1, n2, t0, t1, t2, x0, x1, x2, given, nets, n, extra, cap_at, alpha, gamma, use, ka, ks,
            union, pstart, pend, prho, P, action_vig, rho_a, fallback, keep_bits, readout_vig, rho_s, lists, count,
            masks, mdims, sparse, out):
    """The node that answers each action, ``out`` ``[S, M, A]`` (int64), for queries ``x_k``
    ``[S·M, D_k]`` (query ``m`` of network ``s`` at row ``s·M + m``) of the channels ``given``
    (the action channel ``ka`` is not), networks ``nets`` ``[S]``:
    :func:`~.fusion_art_readout.winners`. ``w_k`` ``[G, cap, D_k]``, ``t_k`` ``[G, D_k, cap]``
    and ``n_k`` ``[G, cap]`` are the templates, the same dims first, and their norms; ``cap_at``:
    the node cap under ``on_full="skip"`` (-1: none); parts ``union[pstart[p]:pend[p]]`` of the
    state channel ``ks``, the first ``P`` vigilance parts and the rest preferred;
    ``keep_bits[a]``: the parts the fallback keeps for action ``a``; ``lists``, ``count``: the
    nodes that pass the action vigilance of channel 1 (:mod:`~.fusion_art_lists`; empty: none
    kept), which a readout of that channel under the action vigilance scores alone; ``masks``,
    ``mdims``: the part masks of :mod:`~.fusion_art_masks` (empty: none kept), with which a query
    of 0/1 parts under vigilances of 1 scores only the nodes that can pass them, where at most one
    in ``sparse`` can. Returns the rows read (``extra`` past the largest count, as
    :meth:`FusionART._rows`)."""
    S, M, A = out.shape
    rows = _rows_of(n, nets, extra, w0.shape[1])
    Q = pstart.shape[0]
    kv = 3 - ka - ks  # the third channel
    parts = given[ks] and Q > 0
    vig_mask = (1 << P) - 1
    ws, wv = _pick(ks, w0, w1, w2), _pick(kv, w0, w1, w2)
    ns, na, nv = _pick(ks, n0, n1, n2), _pick(ka, n0, n1, n2), _pick(kv, n0, n1, n2)
    xs_, xv_ = _pick(ks, x0, x1, x2), _pick(kv, x0, x1, x2)
    pd, pv = np.empty(union.shape[0], np.int64), np.empty(union.shape[0], np.float32)
    pa, pb, nxp = np.empty(Q, np.int64), np.empty(Q, np.int64), np.empty(Q, np.float32)
    sd, sv = np.empty(xs_.shape[1], np.int64), np.empty(xs_.shape[1], np.float32)
    vd, vv = np.empty(xv_.shape[1], np.int64), np.empty(xv_.shape[1], np.float32)
    cs = cv = 0
    nq = np.float32(1.0)
    base, loose, recip = np.empty(rows, np.float32), np.empty(rows, np.float32), np.empty(rows, np.float32)
    buf = np.empty(rows, np.float32)
    fails = np.zeros(rows, np.int64)
    acc = np.empty(rows, np.float64)
    tst, tat = _pick(ks, t0, t1, t2), _pick(ka, t0, t1, t2)
    gs, ga, gv, al_s, al_a, al_v = gamma[ks], gamma[ka], gamma[kv], alpha[ks], alpha[ka], alpha[kv]
    neg = np.float32(NEG)
    listed = action_vig and ka == 1 and count.shape[0] > 0 and not (parts and Q > P)  # no scores read back
    indexed = masks.shape[0] > 0 and parts and Q == P and not given[kv] and al_a > 0
    W = masks.shape[2] if indexed else 0
    qm, km = np.empty(W, np.uint64), np.empty(W, np.uint64)
    cand, cand2 = np.empty(rows if indexed else 0, np.int64), np.empty(rows if indexed else 0, np.int64)
    stamp = np.full(rows if indexed else 0, -1, np.int64)
    for s in range(S):
        g = nets[s]
        ng = n[g]
        for m in range(M):
            q = s * M + m
            if given[ks]:
                cs = _support(xs_, q, sd, sv)
                if readout_vig:
                    nq = max(_total(xs_, q), np.float32(1e-30))  # |x| for the readout vigilance
            if parts:
                _query_parts(xs_, q, union, pstart, pend, pd, pv, pa, pb, nxp)
            if indexed and masks_.query(xs_, q, mdims, qm):  # only the nodes that can pass the parts
                done = masks_.readout_query(ws, ns, na, nv, tat, g, ng, rows, cap_at, sd, sv, cs, use[ks], use[kv],
                                            gs, ga, gv, al_s, al_a, al_v, pd, pv, pa, pb, nxp, prho, pstart, pend,
                                            action_vig, rho_a, fallback, keep_bits, listed, lists, count, masks, qm,
                                            km, cand, cand2, stamp, q, loose, recip, fails, sparse, out[s, m])
                if done:
                    if readout_vig:
                        for a in range(A):
                            if _overlap(sd, sv, cs, ws, g, out[s, m, a]) / nq < rho_s:
                                out[s, m, a] = ng
                    continue
            if given[ks]:
                _columns(sd, sv, cs, tst, g, rows, acc)
            if given[kv]:
                cv = _support(xv_, q, vd, vv)
            for j in range(rows):  # each node's choice without the action term
                T = np.float32(0.0)
                if use[ks]:
                    ov = np.float32(acc[j]) if given[ks] else ns[g, j]
                    T = (gs * ov) / (al_s + ns[g, j])
                if use[kv]:  # two terms: their sum is the same in either order
                    ov = _overlap(vd, vv, cv, wv, g, j) if given[kv] else nv[g, j]
                    tv = (gv * ov) / (al_v + nv[g, j])
                    T = T + tv if use[ks] else tv
                loose[j] = T if _valid(j, ng, cap_at) else neg
                recip[j] = np.float32(1.0) / (al_a + na[g, j])
            if parts:  # each node's failed parts, as a bit mask
                _part_fails(pd, pv, pa, pb, nxp, prho, tst, g, rows, acc, fails)
            for j in range(rows):
                base[j] = neg if fails[j] & vig_mask else loose[j]
            for a in range(A):
                col = tat[g, a]
                if listed:
                    Ja = lists_.best(base, recip, ga, col, lists[g, a], count[g, a], ng, rows, rho_a, 0, fails)
                else:
                    Ja = _best_action_node(base, recip, ga, col, rows, action_vig, rho_a, 0, fails, buf)
                if parts and Q > P:  # a committed node that passes the preferred parts, where one exists
                    Jp, bp = 0, neg
                    for j in range(min(rows, ng)):
                        if (fails[j] >> P) == 0 and buf[j] > bp:  # buf: the scores just formed
                            Jp, bp = j, buf[j]
                    if bp > neg:
                        Ja = Jp
                if fallback and parts and Ja == ng:  # the action's best node without the parts (but those kept)
                    if listed:
                        Jl = lists_.best(loose, recip, ga, col, lists[g, a], count[g, a], ng, rows, rho_a,
                                         keep_bits[a], fails)
                    else:
                        Jl = _best_action_node(loose, recip, ga, col, rows, action_vig, rho_a, keep_bits[a], fails,
                                               buf)
                    if Jl != ng:
                        Ja = Jl
                if readout_vig and given[ks]:
                    if _overlap(sd, sv, cs, ws, g, Ja) / nq < rho_s:
                        Ja = ng
                out[s, m, a] = Ja
    return rows


@njit(cache=True, nogil=True)
def learn_rows(w0, w1, w2, n0, n1, n2, t0, t1, t2, x0, x1, x2, nets, mask, n, overwrites, extra, cap_at, error_at,
               alpha, gamma, use, rho, ks, union, pstart, pend, prho, tracking, step, overwrite, ow, beta, fuzzy,
               lists, count, thr, masks, mdims, sparse, won):
    """Present ``x_k`` ``[S, D_k]`` to networks ``nets`` ``[S]`` and learn where ``mask``: the
    resonance search (:func:`~.fusion_art_search.search`) and eq. (5), writing the weights, their
    norms, ``n`` and ``overwrites`` in place. ``won`` ``[S]`` gets the node learned into (-1: masked, or no node
    resonated); the rows searched reach ``extra`` past the largest count (as
    :meth:`FusionART._rows`). ``cap_at``: the node cap under ``on_full="skip"``, ``error_at`` under
    ``"error"`` (-1: none); returns False, writing nothing, where a network needs a node past
    ``error_at``. Every node's choice (eq. 1), matches (eq. 4) and parts are formed from the
    dims-first templates, one pass over the nodes per dim of the query's support; each node
    written is kept in the action lists ``lists``, ``count`` at vigilance ``thr``
    (:func:`~.fusion_art_lists.update`; empty: none kept) and the part masks ``masks``, ``mdims``
    (:mod:`~.fusion_art_masks`), with which a search without match tracking or the overwrite
    rule, of a query of 0/1 parts under vigilances of 1, scores only the nodes that can pass them
    where at most one in ``sparse`` can."""
    S = nets.shape[0]
    rows = _rows_of(n, nets, extra, w0.shape[1])
    T = np.empty(rows, np.float32)
    ov, acc = np.empty((3, rows), np.float64), np.empty(rows, np.float64)
    mm, ok, exact = np.empty((3, rows), np.float32), np.empty(rows, np.bool_), np.empty(rows, np.bool_)
    fails = np.empty(rows, np.int64)
    stop, stop_t, bmax = np.empty(rows, np.int64), np.empty(rows, np.float32), np.empty(rows + 1, np.float32)
    over = np.zeros(S, np.bool_)
    P = pstart.shape[0]
    pd, pv = np.empty(union.shape[0], np.int64), np.empty(union.shape[0], np.float32)
    pa, pb, nxp = np.empty(P, np.int64), np.empty(P, np.int64), np.empty(P, np.float32)
    d0, v0 = np.empty(x0.shape[1], np.int64), np.empty(x0.shape[1], np.float32)
    d1, v1 = np.empty(x1.shape[1], np.int64), np.empty(x1.shape[1], np.float32)
    d2, v2 = np.empty(x2.shape[1], np.int64), np.empty(x2.shape[1], np.float32)
    zero, one, exact_at, neg = np.float32(0.0), np.float32(1.0), np.float32(1.0 - 1e-6), np.float32(NEG)
    rk = np.where(np.arange(3) == ks, zero, rho)  # the vigilances a node must pass outside the state channel
    ek = np.where(ow, exact_at, zero)  # the perfect match's, on the overwrite channels
    tst, xs = _pick(ks, t0, t1, t2), _pick(ks, x0, x1, x2)
    indexed = masks.shape[0] > 0 and P > 0 and not tracking and not overwrite
    qm = np.empty(masks.shape[2] if indexed else 0, np.uint64)
    cand = np.empty(rows if indexed else 0, np.int64)
    for s in range(S):
        won[s] = -1
        if not mask[s]:
            continue
        g = nets[s]
        ng = n[g]
        nx = (_total(x0, s), _total(x1, s), _total(x2, s))
        c0, c1, c2 = _support(x0, s, d0, v0), _support(x1, s, d1, v1), _support(x2, s, d2, v2)
        if P > 0:  # the parts of the state channel
            _query_parts(xs, s, union, pstart, pend, pd, pv, pa, pb, nxp)
        J, accepted = -2, True
        if indexed and masks_.query(xs, s, mdims, qm):  # only the nodes that can pass the parts
            J = masks_.learn_search(w0, w1, w2, n0, n1, n2, g, ng, rows, cap_at, d0, v0, c0, d1, v1, c1, d2, v2, c2,
                                    nx, use, gamma, alpha, rk, rho[ks], ks, pd, pv, pa, pb, nxp, prho, masks, qm, cand,
                                    sparse)
        if J == -2:  # every node
            T[:] = 0.0
            for k in range(3):  # every channel's |x ∧ w_j| and match; eq. (1): the terms of the channels with γ > 0
                ovk, mk = ov[k], mm[k]
                _columns(_pick(k, d0, d1, d2), _pick(k, v0, v1, v2), _pick(k, c0, c1, c2), _pick(k, t0, t1, t2), g,
                         rows, ovk)
                if use[k]:
                    nk, gk, ak = _pick(k, n0, n1, n2), gamma[k], alpha[k]
                    for j in range(rows):
                        T[j] += (gk * np.float32(ovk[j])) / (ak + nk[g, j])
                if nx[k] > 0:
                    den = max(nx[k], np.float32(1e-30))
                    for j in range(rows):
                        mk[j] = np.float32(ovk[j]) / den
                else:  # an empty input matches 1
                    mk[:] = one
            a0, a1, a2 = mm[0], mm[1], mm[2]
            for j in range(rows):
                if not _valid(j, ng, cap_at):
                    T[j] = neg
                ok[j] = (a0[j] >= rk[0]) & (a1[j] >= rk[1]) & (a2[j] >= rk[2])
                exact[j] = (a0[j] >= ek[0]) & (a1[j] >= ek[1]) & (a2[j] >= ek[2]) & (j < ng)
            if P > 0:  # each node's failed parts
                _part_fails(pd, pv, pa, pb, nxp, prho, tst, g, rows, acc, fails)
                for j in range(rows):
                    ok[j] = ok[j] & (fails[j] == 0)
            J, accepted = _search(T, mm[ks], ok, exact, rows, rho[ks], tracking, step, overwrite, stop, stop_t, bmax)
        if J >= 0 and error_at >= 0 and J == ng and ng >= error_at:
            return False
        won[s], over[s] = J, not accepted
    for s in range(S):
        if won[s] < 0:
            continue
        g, J = nets[s], won[s]
        new = J == n[g]
        for k in range(3):
            _write(_pick(k, x0, x1, x2), s, _pick(k, w0, w1, w2), _pick(k, t0, t1, t2), _pick(k, n0, n1, n2), g, J,
                   fuzzy[k], over[s], beta[k], new)
        if new:
            n[g] += 1
        if over[s]:
            overwrites[g] += 1
        if count.shape[0]:
            lists_.update(t1, g, J, n, thr, lists, count)
        if masks.shape[0]:
            masks_.update(_pick(ks, w0, w1, w2), g, J, mdims, masks)
    return True


@njit(cache=True, nogil=True)
def _write(x, s, w, wT, nw, g, J, fuzzy, overwrite, beta, new):  # eq. (5) (or the overwrite) at node J, its norm
    one = np.float32(1.0)
    acc = 0.0
    for d in range(x.shape[1]):
        f = min(x[s, d], w[g, J, d]) if fuzzy else x[s, d]
        if overwrite:
            f = x[s, d]
        elif beta != 1.0:
            b = one if new else beta
            f = (one - b) * w[g, J, d] + b * f
        w[g, J, d] = f
        wT[g, d, J] = f
        acc += f
    nw[g, J] = np.float32(acc)


# ---------------------------------------------------------------------- from FusionART's tensors
def applies(net) -> bool:
    """Whether ``net`` runs on these kernels: float32 networks of three channels (TD-FALCON's
    state, action and value) on the CPU, with at most :data:`MAX_PARTS` parts. Any other
    network runs the torch code."""
    w = net.weights_0
    return (w.device.type == "cpu" and w.dtype == torch.float32 and net.num_channels == 3
            and len(net.part_vigilance) + len(net.readout_prefer) <= MAX_PARTS)


def _settings(net) -> dict:
    """The kernels' view of ``net``'s settings, rebuilt when one of them changes."""
    key = (net.alpha, net.gamma, net.rho, net.beta, net.learning_rule, net.part_vigilance, net.readout_prefer,
           net.readout_fallback_keep, net.readout_action_vigilance, net.readout_vigilance, net.match_tracking,
           net.match_tracking_step, net.overwrite_on_state_match, net.overwrite_channels, net.max_nodes,
           net.on_full, net.state_channel, net.channel_dims)
    hit = net._kernel_settings
    if hit is not None and hit[0] == key:
        return hit[1]
    f32 = lambda v: np.asarray(v, dtype=np.float32)  # noqa: E731
    union, slices = net._part_layout
    every = net.part_vigilance + net.readout_prefer
    P = len(net.part_vigilance)
    keep_bits = np.zeros(len(net.readout_fallback_keep), np.int64)  # one entry per action (check_keep)
    for a, idx in enumerate(net.readout_fallback_keep):
        for p in idx:
            keep_bits[a] |= 1 << p
    cap = -1 if net.max_nodes is None else net.max_nodes
    ow = np.zeros(net.num_channels, np.bool_)
    if net.overwrite_on_state_match:
        ow[list(net.overwrite_channels)] = True
    s = net.state_channel
    out = dict(alpha=f32(net.alpha), gamma=f32(net.gamma), use=np.asarray([g > 0 for g in net.gamma]),
               rho=f32(net.rho), beta=f32(net.beta), fuzzy=np.asarray([r == "fuzzy_and" for r in net.learning_rule]),
               union=union.cpu().numpy().astype(np.int64), pstart=np.asarray([a for a, _ in slices], np.int64),
               pend=np.asarray([b for _, b in slices], np.int64), prho=f32([r for _, r in every]), P=P,
               keep_bits=keep_bits, skip_at=cap if net.on_full == "skip" else -1,
               error_at=cap if net.on_full == "error" else -1, ow=ow, step=np.float32(net.match_tracking_step),
               rho_s=np.float32(net.rho[s] - 1e-6))
    net._kernel_settings = (key, out)
    return out


def _arrays(net) -> tuple:
    """``(weights, norm tensors, arrays)``: the arrays the kernels read and write (per channel
    the templates, their norms and the templates dims first ``[G, D_k, capacity]``; the counts,
    the overwrites, every network's index, the action lists, their counts and vigilance of
    :mod:`~.fusion_art_lists`, empty without the readout's action vigilance, and the part masks
    and their dims of :mod:`~.fusion_art_masks`, empty unless every part vigilance is 1, and its
    ``SPARSE``), kept while the weights are the tensors and versions they were taken from (a
    compiled learn writes them all, then keeps them for the weights' new versions)."""
    w0, w1, w2 = net.weights_0, net.weights_1, net.weights_2
    listed = net.readout_action_vigilance, float(net.rho[1]), net.part_vigilance, net.state_channel
    hit = net._dims_first
    if hit is not None and hit[0][0] is w0 and hit[0][1] is w1 and hit[0][2] is w2 and \
            hit[1] == (w0._version, w1._version, w2._version) and hit[3] == listed:
        return hit[2]
    weights, norms = [w0, w1, w2], [net._norms(i) for i in range(3)]
    dims_first = [w.transpose(1, 2).contiguous().numpy() for w in weights]
    G, A, cap = dims_first[1].shape
    counts, thr = net.num_committed.numpy(), np.float32(net.rho[1])
    if net.readout_action_vigilance:  # the action lists (fusion_art_lists), kept by the learn kernel
        lists, count = np.empty((G, A, cap), np.int32), np.empty((G, A), np.int64)
        lists_.build(dims_first[1], counts, thr, lists, count)
    else:
        lists, count = np.empty((0, 0, 0), np.int32), np.empty((0, 0), np.int64)
    P = len(net.part_vigilance)
    if P and all(r == 1.0 for _, r in net.part_vigilance):  # the part masks (fusion_art_masks), kept likewise
        union, slices = net._part_layout
        mdims = union[:slices[P - 1][1]].cpu().numpy().astype(np.int64)
        masks = np.empty((G, cap, (mdims.shape[0] + 63) // 64), np.uint64)
        masks_.build(weights[net.state_channel % 3].numpy(), mdims, masks)
    else:
        masks, mdims = np.empty((0, 0, 0), np.uint64), np.empty(0, np.int64)
    arrays = (*[w.numpy() for w in weights], *[t.numpy() for t in norms], *dims_first, counts,
              net.overwrites.numpy(), np.arange(G, dtype=np.int64), lists, count, thr, masks, mdims, masks_.SPARSE)
    net._dims_first = (weights, (w0._version, w1._version, w2._version), (weights, norms, arrays), listed)
    return net._dims_first[2]


def _queries(x: torch.Tensor, M: int) -> np.ndarray:  # [S·M, D], a 2-dim query repeated beside 3-dim ones
    x = x.detach()
    if x.ndim == 2 and M == 1 and x.is_contiguous():
        return x.numpy()
    a = (x if x.ndim == 3 else x[:, None]).contiguous().numpy()
    a = a if a.shape[1] == M else np.repeat(a, M, axis=1)
    return a.reshape(-1, a.shape[-1])


def winners(net, inputs: list, k: int, nets: torch.Tensor | None) -> tuple[torch.Tensor, int]:
    """:func:`~.fusion_art_readout.winners` of a compiled ``net``: ``(J, rows)``."""
    c = _settings(net)
    if net.readout_part_fallback and net.readout_fallback_keep and inputs[net.state_channel] is not None:
        check_keep(net, net.channel_dims[k])
    M = max((x.shape[1] for x in inputs if x is not None and x.ndim == 3), default=0)
    xs = tuple(_EMPTY if x is None else _queries(x, max(M, 1)) for x in inputs)
    out = np.empty((net.num_networks if nets is None else nets.numel(), max(M, 1), net.channel_dims[k]), np.int64)
    given = np.asarray([x is not None for x in inputs])
    keep_bits = c["keep_bits"] if net.readout_fallback_keep else np.zeros(out.shape[-1], np.int64)
    arrays = _arrays(net)[2]
    rows = readout(*arrays[:9], *xs, given, arrays[11] if nets is None else nets.numpy(), arrays[9], 1, c["skip_at"],
                   c["alpha"], c["gamma"], c["use"], k, net.state_channel % 3, c["union"], c["pstart"], c["pend"],
                   c["prho"], c["P"], net.readout_action_vigilance, c["rho"][k], net.readout_part_fallback,
                   keep_bits, net.readout_vigilance, c["rho_s"], arrays[12], arrays[13], *arrays[15:18], out)
    J = torch.from_numpy(out)
    return (J if M else J[:, 0]), rows


def learn_settings(net) -> tuple:
    """:func:`learn_rows`' arguments from ``extra`` to ``fuzzy``: its view of ``net``'s settings."""
    c = _settings(net)
    P = c["P"]
    return (1, c["skip_at"], c["error_at"], c["alpha"], c["gamma"], c["use"], c["rho"], net.state_channel % 3,
            c["union"], c["pstart"][:P], c["pend"][:P], c["prho"][:P], net.match_tracking, c["step"],
            net.overwrite_on_state_match, c["ow"], c["beta"], c["fuzzy"])


def learned(net, weights: list, norms: list, arrays: tuple) -> None:
    """After :func:`learn_rows` wrote ``net``'s buffers through numpy: renew the caches keyed on them."""
    increment_version([*weights, net.num_committed])
    for i, (w, t) in enumerate(zip(weights, norms)):  # the norms were written with the rows
        net._norm_cache[i] = (weights_key(w), t)
    net._dims_first = (weights, tuple(w._version for w in weights), (weights, norms, arrays), net._dims_first[3])


def learn(net, inputs: list, mask: torch.Tensor, nets: torch.Tensor | None) -> torch.Tensor:
    """:meth:`FusionART.learn` of a compiled ``net``, its checks and capacity done: each network's node learned into."""
    weights, norms, arrays = _arrays(net)
    won = np.empty(net.num_networks if nets is None else nets.numel(), np.int64)
    ok = learn_rows(*arrays[:9], *[x.detach().contiguous().numpy() for x in inputs],
                    arrays[11] if nets is None else nets.numpy(), mask.numpy(), arrays[9], arrays[10],
                    *learn_settings(net), *arrays[12:18], won)
    if not ok:
        raise full(net.max_nodes)
    learned(net, weights, norms, arrays)
    return torch.from_numpy(won)


_EMPTY = np.empty((0, 0), np.float32)
