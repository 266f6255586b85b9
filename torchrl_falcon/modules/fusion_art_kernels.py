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

The arrays are the module's own buffers, seen through ``Tensor.numpy()``; a learn writes the
rows, their norms and the counts in place, and :meth:`FusionART.learn` then marks the buffers
changed (a version bump) so that every cache keyed on them is renewed.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit

from .fusion_art_readout import check_keep, weights_key

NEG = -np.inf


@njit(cache=True, nogil=True)
def _total(x):  # Σ x in float64, rounded to float32 (fusion_art_readout.total)
    acc = 0.0
    for d in range(x.shape[0]):
        acc += x[d]
    return np.float32(acc)


@njit(cache=True, nogil=True)
def _overlap(x, w):  # |x ∧ w| of two rows
    acc = 0.0
    for d in range(x.shape[0]):
        acc += min(x[d], w[d])
    return np.float32(acc)


@njit(cache=True, nogil=True)
def _part_match(x, w, union, a, b):  # |x_p ∧ w_p| / |x_p| on dims union[a:b] (1 where |x_p| = 0)
    if b - a == 2:  # fusion_art_readout._fresh_matches adds two minima in float32
        ov = min(x[union[a]], w[union[a]]) + min(x[union[a + 1]], w[union[a + 1]])
        nx = x[union[a]] + x[union[a + 1]]
    else:
        acc, nacc = 0.0, 0.0
        for i in range(a, b):
            acc += min(x[union[i]], w[union[i]])
            nacc += x[union[i]]
        ov, nx = np.float32(acc), np.float32(nacc)
    if nx > 0:
        return ov / max(nx, np.float32(1e-30))
    return np.float32(1.0)


@njit(cache=True, nogil=True)
def _first_max(v):  # the first index of the largest value (torch's max(-1).indices)
    best, at = v[0], 0
    for j in range(1, v.shape[0]):
        if v[j] > best:
            best, at = v[j], j
    return at


@njit(cache=True, nogil=True)
def readout(ws, norms, xs, given, nets, n, rows, cap_at, alpha, gamma, use, ka, ks, union, pstart, pend, prho,
            P, action_vig, rho_a, fallback, keep, has_keep, readout_vig, rho_s, out):
    """The node that answers each action, ``out`` ``[S, M, A]`` (int64), for queries ``xs[k]``
    ``[S, M, D_k]`` of the channels ``given`` (the action channel ``ka`` is not), networks
    ``nets`` ``[S]``: :func:`~.fusion_art_readout.winners`. ``cap_at``: the node cap under
    ``on_full="skip"`` (-1: none); parts ``union[pstart[p]:pend[p]]`` of the state channel
    ``ks``, the first ``P`` vigilance parts and the rest preferred; ``keep[a, p]``: the parts
    the fallback keeps for action ``a``."""
    S, M, A = out.shape
    C = len(ws)
    Q = pstart.shape[0]
    parts = given[ks] and Q > 0
    pm = np.empty(max(Q, 1), np.float32)
    ta = np.empty(A, np.float32)
    best, bestp, bestl = np.empty(A, np.float32), np.empty(A, np.float32), np.empty(A, np.float32)
    J, Jp, Jl = np.empty(A, np.int64), np.empty(A, np.int64), np.empty(A, np.int64)
    wa, na = ws[ka], norms[ka]
    for s in range(S):
        g = nets[s]
        ng = n[g]
        for m in range(M):
            bestp[:] = NEG
            Jp[:] = 0
            for j in range(rows):
                valid = j <= ng and not (cap_at >= 0 and j == ng and ng >= cap_at)
                T = np.float32(0.0)
                first = True
                for k in range(C):
                    if k == ka or not use[k]:
                        continue
                    nw = norms[k][g, j]
                    ov = _overlap(xs[k][s, m], ws[k][g, j]) if given[k] else nw
                    term = (gamma[k] * ov) / (alpha[k] + nw)
                    T = term if first else T + term
                    first = False
                base = T if valid else np.float32(NEG)
                loose = base
                passed, preferred = True, j < ng
                if parts:
                    xs_s, ws_s = xs[ks][s, m], ws[ks][g, j]
                    for p in range(Q):
                        pm[p] = _part_match(xs_s, ws_s, union, pstart[p], pend[p])
                        if pm[p] < prho[p]:
                            if p < P:
                                passed = False
                            else:
                                preferred = False
                    if P > 0 and not passed:
                        base = np.float32(NEG)
                recip = np.float32(1.0) / (alpha[ka] + na[g, j])
                for a in range(A):
                    t = recip * gamma[ka] * wa[g, j, a]
                    if action_vig and wa[g, j, a] < rho_a:
                        t = np.float32(NEG)
                    v = base + t
                    if j == 0 or v > best[a]:
                        best[a], J[a] = v, j
                    if parts and Q > P and preferred and v > bestp[a]:
                        bestp[a], Jp[a] = v, j
                    if fallback and parts:
                        vl = loose + t
                        if has_keep:
                            for p in range(P):
                                if keep[a, p] and pm[p] < prho[p]:
                                    vl = np.float32(NEG)
                        if j == 0 or vl > bestl[a]:
                            bestl[a], Jl[a] = vl, j
            for a in range(A):
                Ja = J[a]
                if parts and Q > P and bestp[a] > NEG:
                    Ja = Jp[a]
                if fallback and parts and Ja == ng and Jl[a] != ng:
                    Ja = Jl[a]
                if readout_vig and given[ks]:
                    ratio = _overlap(xs[ks][s, m], ws[ks][g, Ja]) / max(_total(xs[ks][s, m]), np.float32(1e-30))
                    if ratio < rho_s:
                        Ja = ng
                out[s, m, a] = Ja
    return out


@njit(cache=True, nogil=True)
def learn_rows(ws, norms, xs, nets, mask, n, overwrites, rows, cap_at, error_at, alpha, gamma, use, rho, ks, union,
          pstart, pend, prho, tracking, step, overwrite, ow, beta, fuzzy, search_steps, won):
    """Present ``xs[k]`` ``[S, D_k]`` to networks ``nets`` ``[S]`` and learn: the resonance search
    (:meth:`FusionART._search`) and eq. (5), writing the weights, their norms, ``n`` and
    ``overwrites`` in place. ``won`` ``[S]`` gets the node learned into (-1: masked, or no node
    resonated). ``cap_at``: the node cap under ``on_full="skip"``, ``error_at`` under
    ``"error"`` (-1: none); returns False, writing nothing, where a network needs a node past
    ``error_at``."""
    S = nets.shape[0]
    C = len(ws)
    P = pstart.shape[0]
    T = np.empty(rows, np.float32)
    local = np.empty(rows, np.bool_)
    perfect = np.empty(rows, np.bool_)
    ms = np.empty(rows, np.float32)
    tried = np.empty(rows, np.bool_)
    norm_x = np.empty(C, np.float32)
    over = np.zeros(S, np.bool_)
    found = np.zeros(S, np.bool_)
    one = np.float32(1.0)
    for s in range(S):
        g = nets[s]
        ng = n[g]
        for k in range(C):
            norm_x[k] = _total(xs[k][s])
        for j in range(rows):
            valid = j <= ng and not (cap_at >= 0 and j == ng and ng >= cap_at)
            Tj = np.float32(0.0)
            first = True
            ok, exact = True, j < ng
            for k in range(C):
                nw = norms[k][g, j]
                ov = _overlap(xs[k][s], ws[k][g, j])
                if use[k]:
                    term = (gamma[k] * ov) / (alpha[k] + nw)
                    Tj = term if first else Tj + term
                    first = False
                mk = ov / max(norm_x[k], np.float32(1e-30)) if norm_x[k] > 0 else one
                if k == ks:
                    ms[j] = mk
                elif mk < rho[k]:
                    ok = False
                if ow[k] and not mk >= np.float32(1.0 - 1e-6):
                    exact = False
            if not valid:
                Tj = np.float32(NEG)
            if P > 0 and ok:
                for p in range(P):
                    if _part_match(xs[ks][s], ws[ks][g, j], union, pstart[p], pend[p]) < prho[p]:
                        ok = False
                        break
            T[j] = Tj
            local[j] = ok and Tj > NEG
            perfect[j] = overwrite and exact and Tj > NEG
        if not tracking:  # every test is local: the resonant node of highest T
            at, bestv = 0, np.float32(NEG)
            for j in range(rows):
                v = T[j] if (local[j] and ms[j] >= rho[ks]) or perfect[j] else np.float32(NEG)
                if j == 0 or v > bestv:
                    at, bestv = j, v
            acc = local[at] and ms[at] >= rho[ks]
            found[s], won[s], over[s] = acc or perfect[at], at, not acc
        else:  # candidates in descending T order (ties: the lower index), the vigilance raised by each failure
            at = _first_max(T)
            won[s], over[s] = at, not (local[at] and ms[at] >= rho[ks])
            vig = rho[ks]
            tried[:] = False
            order = np.empty(0, np.int64)
            for i in range(rows):
                if i < search_steps:
                    c, bestv = -1, np.float32(NEG)
                    for j in range(rows):
                        if not tried[j] and (c < 0 or T[j] > bestv):
                            c, bestv = j, T[j]
                    tried[c] = True
                else:
                    if i == search_steps:
                        order = np.argsort(-T, kind="mergesort")
                    c = order[i]
                if T[c] == NEG:
                    break
                acc = local[c] and ms[c] >= vig
                if acc or perfect[c]:
                    found[s], won[s], over[s] = True, c, not acc
                    break
                vig = max(vig, min(ms[c] + step, one))
        found[s] = found[s] and mask[s]
        if error_at >= 0 and found[s] and won[s] == ng and ng >= error_at:
            return False
    for s in range(S):
        if not found[s]:
            won[s] = -1
            continue
        g, J = nets[s], won[s]
        new = J == n[g]
        for k in range(C):
            w, x = ws[k][g, J], xs[k][s]
            for d in range(x.shape[0]):
                f = min(x[d], w[d]) if fuzzy[k] else x[d]
                if over[s]:
                    f = x[d]
                elif beta[k] != 1.0:
                    b = one if new else beta[k]
                    f = (one - b) * w[d] + b * f
                w[d] = f
            norms[k][g, J] = _total(w)
        if new:
            n[g] += 1
        if over[s]:
            overwrites[g] += 1
    return True


# ---------------------------------------------------------------------- from FusionART's tensors
def applies(net) -> bool:
    """Whether ``net`` runs on these kernels: float32 networks on the CPU (any other device or
    dtype runs the torch code)."""
    w = net.weights_0
    return w.device.type == "cpu" and w.dtype == torch.float32


def _settings(net) -> tuple:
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
    keep = np.zeros((max(1, len(net.readout_fallback_keep)), max(1, P)), np.bool_)
    for a, idx in enumerate(net.readout_fallback_keep):
        keep[a, list(idx)] = True
    cap = -1 if net.max_nodes is None else net.max_nodes
    ow = np.zeros(net.num_channels, np.bool_)
    if net.overwrite_on_state_match:
        ow[list(net.overwrite_channels)] = True
    s = net.state_channel
    out = dict(alpha=f32(net.alpha), gamma=f32(net.gamma), use=np.asarray([g > 0 for g in net.gamma]),
               rho=f32(net.rho), beta=f32(net.beta), fuzzy=np.asarray([r == "fuzzy_and" for r in net.learning_rule]),
               union=union.cpu().numpy().astype(np.int64), pstart=np.asarray([a for a, _ in slices], np.int64),
               pend=np.asarray([b for _, b in slices], np.int64), prho=f32([r for _, r in every]), P=P, keep=keep,
               has_keep=bool(net.readout_fallback_keep), skip_at=cap if net.on_full == "skip" else -1,
               error_at=cap if net.on_full == "error" else -1, ow=ow, step=np.float32(net.match_tracking_step),
               rho_s=np.float32(net.rho[s] - 1e-6))
    net._kernel_settings = (key, out)
    return out


def _nets(net, nets: torch.Tensor | None) -> np.ndarray:
    return np.arange(net.num_networks, dtype=np.int64) if nets is None else nets.numpy()


def _queries(x: torch.Tensor, M: int) -> np.ndarray:  # [S, M, D], a 2-dim query repeated beside 3-dim ones
    a = (x if x.ndim == 3 else x[:, None]).contiguous().numpy()
    return a if a.shape[1] == M else np.repeat(a, M, axis=1)


def winners(net, inputs: list, k: int, num_actions: int | None, nets: torch.Tensor | None) -> tuple[torch.Tensor, int]:
    """:func:`~.fusion_art_readout.winners` of a CPU float32 ``net``: ``(J, rows)``."""
    c = _settings(net)
    if net.readout_part_fallback and net.readout_fallback_keep and inputs[net.state_channel] is not None:
        check_keep(net, net.channel_dims[k])
    rows = net._rows(nets=nets)
    queries = [x for x in inputs if x is not None]
    M = max((x.shape[1] for x in queries if x.ndim == 3), default=0)
    xs = tuple(_EMPTY if x is None else _queries(x, max(M, 1)) for x in inputs)
    S = net.num_networks if nets is None else nets.numel()
    out = np.empty((S, max(M, 1), net.channel_dims[k]), np.int64)
    s = net.state_channel
    given = np.asarray([x is not None for x in inputs])
    readout(tuple(net.weights[i].numpy() for i in range(net.num_channels)),
            tuple(net._norms(i).numpy() for i in range(net.num_channels)), xs, given, _nets(net, nets),
            net.num_committed.numpy(), rows, c["skip_at"], c["alpha"], c["gamma"], c["use"], k, s, c["union"],
            c["pstart"], c["pend"], c["prho"], c["P"], net.readout_action_vigilance, c["rho"][k],
            net.readout_part_fallback, c["keep"], c["has_keep"], net.readout_vigilance, c["rho_s"], out)
    J = torch.from_numpy(out)
    return (J if M else J[:, 0]), rows


def learn(net, inputs: list, mask: torch.Tensor, nets: torch.Tensor | None) -> torch.Tensor:
    """:meth:`FusionART.learn` of a CPU float32 ``net``, its checks and capacity done: the node each network learned into."""
    c = _settings(net)
    weights = net.weights
    norms = [net._norms(i) for i in range(net.num_channels)]
    won = np.empty(net.num_networks if nets is None else nets.numel(), np.int64)
    rows = net._rows(extra=1, nets=nets)
    ok = learn_rows(tuple(w.numpy() for w in weights), tuple(t.numpy() for t in norms),
                tuple(x.contiguous().numpy() for x in inputs), _nets(net, nets), mask.numpy(),
                net.num_committed.numpy(), net.overwrites.numpy(), rows, c["skip_at"],
                c["error_at"], c["alpha"], c["gamma"], c["use"], c["rho"], net.state_channel, c["union"],
                c["pstart"][:c["P"]], c["pend"][:c["P"]], c["prho"][:c["P"]], net.match_tracking, c["step"],
                net.overwrite_on_state_match, c["ow"], c["beta"], c["fuzzy"],
                net.search_steps if rows > net.sort_rows else 0, won)
    if not ok:
        raise RuntimeError(f"a network reached max_nodes={net.max_nodes} committed nodes and needs another; "
                           f"raise max_nodes or use on_full='skip'")
    for t in (*weights, net.num_committed, net.overwrites):  # written through numpy: renew the caches keyed on them
        t.view(-1)[:0].zero_()
    for i, (w, t) in enumerate(zip(weights, norms)):  # the norms were written with the rows
        net._norm_cache[i] = (weights_key(w), t)
    return torch.from_numpy(won)


_EMPTY = np.empty((0, 0, 0), np.float32)
