"""Which node answers ``Q(s, a)``: the readout of :class:`~torchrl_falcon.modules.FusionART`
and its extensions, none of which is in the paper.

The paper's readout (eq. 2 with a one-hot action query) reads each action's value from its
node of highest choice. The extensions bound which nodes may answer:

* ``part_vigilance``: only nodes that pass every part's test (``|x_p ∧ w_p| / |x_p| ≥ ρ_p``),
  the nodes the query could have been learned into;
* ``readout_action_vigilance``: only nodes whose action template passes the action channel's
  vigilance for ``e_a`` (``w_j^a[a] ≥ ρ_a``);
* ``readout_prefer``: a committed node that also passes these parts, where one exists;
* ``readout_part_fallback`` (with ``readout_fallback_keep``): where only the uncommitted node
  passes the parts, the action's node of highest choice without them (or among the nodes that
  pass the parts kept for that action);
* ``readout_vigilance``: a winner whose state template fails the state vigilance is replaced
  by the uncommitted node.

The uncommitted node passes every test. The state templates' part dims and the action terms
are cached per weight version, and :meth:`FusionART.learn` refreshes the row it writes
(:func:`refresh`), so a readout reads them instead of rebuilding them.
"""
from __future__ import annotations

import math

import torch

NEG = float("-inf")


def weights_key(w: torch.Tensor) -> tuple:
    """What a cache derived from weight tensor ``w`` is valid for: its storage, shape and in-place version."""
    return w.data_ptr(), w._version, tuple(w.shape), w.device


def total(t: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
    """The sum over the last dim, accumulated in float64 and rounded to ``t``'s dtype: every
    overlap ``|x ∧ w|`` and norm ``|x|`` of the core is one. For float32 terms whose nonzero
    values span less than 2^53 / D in magnitude (those of the envs here do), the float64 sum is
    exact, so its value does not depend on the order of the terms, and the compiled CPU kernels
    (:mod:`~.fusion_art_kernels`) give the same bits.

    >>> t = torch.tensor([1.0, 2.0 ** -24, 2.0 ** -24])  # float32 sums: 1 in this order, 1 + 2^-23 reversed
    >>> total(t).item() == total(t.flip(0)).item() == 1 + 2.0 ** -23
    True
    """
    return t.sum(-1, keepdim=keepdim, dtype=torch.float64).to(t.dtype)


def pick(t: torch.Tensor, nets: torch.Tensor | None, rows: int | None = None) -> torch.Tensor:
    """Networks ``nets`` (None: all) of ``t`` ``[G, ...]``, and its first ``rows`` nodes if given."""
    t = t if rows is None else t[:, :rows]
    return t if nets is None else t.index_select(0, nets)


def kept(t: torch.Tensor, keep: torch.Tensor) -> torch.Tensor:
    """``t`` where ``keep``, else ``-inf``."""
    return torch.where(keep, t, NEG)


def first_max(t: torch.Tensor) -> torch.Tensor:
    """The index of the first largest value along the last dim (as ``argmax``, which ``max`` beats on CPU)."""
    return t.max(-1).indices


def runs(slices: list[tuple[int, int]]) -> list[tuple[int, int, int]]:
    """``(start, size, count)`` for each run of consecutive, adjacent ``(a, b)`` slices of one size.

    >>> runs([(0, 2), (2, 4), (4, 12), (12, 14)])
    [(0, 2, 2), (4, 8, 1), (12, 2, 1)]
    """
    out = []
    for a, b in slices:
        if out and out[-1][1] == b - a and out[-1][0] + out[-1][1] * out[-1][2] == a:
            out[-1][2] += 1
        else:
            out.append([a, b - a, 1])
    return [tuple(r) for r in out]


def onehot_parts(xp: torch.Tensor, slices: list[tuple[int, int]]) -> tuple[torch.Tensor, torch.Tensor] | None:
    """For part dims ``xp`` ``[G, M, U]`` laid out as ``slices``: where every value is 0 or 1 and
    no part holds more than one 1, ``(idx, empty)`` ``[G, M, P]`` (the dim of each part's 1, and
    whether it has none); else None.

    >>> [t.tolist() for t in onehot_parts(torch.tensor([[[0.0, 1.0, 0.0, 0.0]]]), [(0, 2), (2, 4)])]
    [[[[1, 2]]], [[[False, True]]]]
    """
    if not bool(((xp == 0) | (xp == 1)).all()):
        return None
    idx, counts = [], []
    for a, size, k in runs(slices):
        block = xp[..., a:a + k * size].unflatten(-1, (k, size))  # [G, M, k, size]
        counts.append(block.sum(-1))
        idx.append(block.argmax(-1) + a + size * torch.arange(k, device=xp.device))
    counts = torch.cat(counts, -1)
    if bool((counts > 1).any()):
        return None
    return torch.cat(idx, -1), counts == 0


def part_weights(net) -> torch.Tensor:
    """The state templates' part dims (``part_vigilance``'s, then ``readout_prefer``'s, end to
    end) ``[G, capacity, U]``, cached per weight version."""
    w = net.weights[net.state_channel]
    hit = net._part_w
    if hit is None or hit[0] != weights_key(w):
        hit = net._part_w = (weights_key(w), w.index_select(-1, net._part_layout[0].to(w.device)))
    return hit[1]


def action_terms(net, k: int) -> torch.Tensor:
    """Every node's choice term for each action's one-hot query, ``γ_a w_j^a[a] / (α_a + |w_j^a|)``
    (eq. 1 on action channel ``k``), ``-inf`` where ``readout_action_vigilance`` keeps the node
    from answering: ``[G, A, capacity]``, nodes last, cached per weight version."""
    w = net.weights[k]
    key = (k, net.alpha[k], net.gamma[k], net.rho[k], net.readout_action_vigilance, weights_key(w))
    hit = net._terms_a
    if hit is None or hit[0] != key:
        hit = net._terms_a = (key, _terms_of(net, w, net._norms(k), k).transpose(1, 2).contiguous())
    return hit[1]


def _terms_of(net, wa: torch.Tensor, norms: torch.Tensor, k: int) -> torch.Tensor:
    term = net.gamma[k] / (net.alpha[k] + norms)[..., None] * wa
    return torch.where(wa < net.rho[k], NEG, term) if net.readout_action_vigilance else term


def refresh(net, k: int, idx: torch.Tensor, upd: torch.Tensor, row_norms: torch.Tensor, nets: torch.Tensor | None,
            before: tuple, after: tuple) -> None:
    """After :meth:`FusionART.learn` wrote ``upd`` ``[S, D]`` at node ``idx`` ``[S]`` of channel
    ``k`` (of networks ``nets``), bring the caches that were current before the write up to date."""
    g = torch.arange(upd.shape[0], device=upd.device) if nets is None else nets
    hit = net._part_w
    if k == net.state_channel and hit is not None and hit[0] == before:
        hit[1].index_put_((g, idx), upd.index_select(-1, net._part_layout[0].to(upd.device)))
        net._part_w = (after, hit[1])
    hit = net._terms_a
    if hit is not None and hit[0][0] == k and hit[0][-1] == before:
        t = hit[1]
        t.index_put_((g[:, None], torch.arange(t.shape[1], device=t.device), idx[:, None]),
                     _terms_of(net, upd, row_norms, k))
        net._terms_a = ((*hit[0][:-1], after), t)


def part_matches(net, x: torch.Tensor, rows: int, nets: torch.Tensor | None) -> list[torch.Tensor]:
    """``|x_p ∧ w_p| / |x_p|`` ``[G, (M,) rows]`` per part of ``part_vigilance``, then of
    ``readout_prefer`` (1 where ``|x_p| = 0``), each contiguous. The matches of the last two queries are kept
    while the state weights, the rows and the networks read stay the same (a step presents a
    state to act, then to learn)."""
    w = net.weights[net.state_channel]
    xv = x if x.ndim == 3 else x[:, None]
    key = (weights_key(w), rows, None if nets is None else nets.tolist())
    live = [e for e in net._part_cache if e[0] == key]
    per_query, missing = [], []
    for m in range(xv.shape[1]):
        hit = next((e for e in live if torch.equal(e[1], xv[:, m])), None)
        per_query.append(None if hit is None else hit[2])
        if hit is None:
            missing.append(m)
    if missing:
        fresh = _fresh_matches(net, xv[:, missing], rows, nets)  # per part [G, len(missing), rows]
        for i, m in enumerate(missing):
            per_query[m] = [f[:, i] for f in fresh]
            live.insert(0, (key, xv[:, m].clone(), per_query[m]))
    net._part_cache = live[:2]
    if x.ndim == 2:
        return per_query[0]
    return [torch.stack([q[p] for q in per_query], 1) for p in range(len(net._part_layout[1]))]


def _fresh_matches(net, xv: torch.Tensor, rows: int, nets: torch.Tensor | None) -> list[torch.Tensor]:
    """:func:`part_matches` computed for queries ``xv`` ``[G, M, D]``: where each part of each
    query is one-hot or empty, the match is the template value at the part's 1 (one gather;
    ``min(1, w) = w`` and the other dims add exact zeros); otherwise each part's
    ``min``-then-``sum``, in its own dim order."""
    union, slices = net._part_layout
    wp = pick(part_weights(net), nets, rows)  # [G, rows, U]
    xp = xv.index_select(-1, union.to(xv.device))  # [G, M, U]
    hit = onehot_parts(xp, slices)
    if hit is not None:
        idx, empty = hit
        G, M, P = idx.shape
        vals = wp.gather(2, idx.reshape(G, 1, M * P).expand(-1, wp.shape[1], -1))  # [G, rows, M·P]
        vals = vals.view(G, wp.shape[1], M, P).permute(0, 2, 1, 3)  # [G, M, rows, P]
        return list(torch.where(empty[:, :, None, :], 1.0, vals).unbind(-1))
    mins = torch.minimum(xp[:, :, None, :], wp[:, None])  # [G, M, rows, U]
    out = []
    for a, size, k in runs(slices):  # k consecutive parts of one size: one sum for all
        block = mins[..., a:a + k * size].unflatten(-1, (k, size))  # [G, M, rows, k, size]
        ov = block[..., 0] + block[..., 1] if size == 2 else total(block)  # [G, M, rows, k]
        norm = total(xp[..., a:a + k * size].unflatten(-1, (k, size)))[:, :, None]  # [G, M, 1, k]
        out.extend(torch.where(norm > 0, ov / norm.clamp_min(1e-30), 1.0).unbind(-1))
    return out


def passes(matches: list, parts) -> torch.Tensor:
    """Whether each node passes every part's test: ``[G, (M,) rows]`` bool."""
    ok = None
    for m, (_, rho) in zip(matches, parts):
        ok = (m >= rho) if ok is None else ok & (m >= rho)
    return ok


def check_keep(net, num_actions: int) -> tuple:
    """``readout_fallback_keep``, with one entry per action."""
    keep = net.readout_fallback_keep
    if len(keep) != num_actions:
        raise ValueError(f"readout_fallback_keep has {len(keep)} entries; the action channel has {num_actions} "
                         f"dims (one entry per action)")
    return keep


def _keep_pass(net, matches: list, num_actions: int) -> torch.Tensor:
    """Whether each node passes, for each action, the parts ``readout_fallback_keep`` names for it: ``[G, (M,) A, rows]``."""
    keep = check_keep(net, num_actions)
    fails, out = {}, []
    for idx in keep:  # one OR per kept part: no [G, (M,) rows, P, A] tensor
        f = None
        for p in idx:
            if p not in fails:
                fails[p] = matches[p] < net.part_vigilance[p][1]
            f = fails[p] if f is None else f | fails[p]
        out.append(torch.ones_like(matches[0], dtype=torch.bool) if f is None else ~f)
    return torch.stack(out, -2)


def cached_winners(net, inputs: list, k: int, value_channel: int, num_actions: int | None,
                   nets: torch.Tensor | None, compute) -> tuple[torch.Tensor, int]:
    """``compute(net, inputs, k, nets)`` (:func:`winners`, or its compiled twin
    :func:`~.fusion_art_kernels.winners`), or the winners of the last readout where the query,
    the networks, the weights, the committed counts and every setting read are the same
    (TD-FALCON reads ``Q(s, a)`` of the state it acted on)."""
    x = inputs[net.state_channel]
    key = (k, value_channel, num_actions, tuple(weights_key(w) for w in net.weights), net.num_committed._version,
           net.alpha, net.gamma, net.rho, net.part_vigilance, net.readout_prefer, net.readout_part_fallback,
           net.readout_fallback_keep, net.readout_action_vigilance, net.readout_vigilance, net.max_nodes, net.on_full)
    hit = net._winners
    if (hit is not None and x is not None and hit[0] == key and (hit[1] is None) == (nets is None)
            and (nets is None or torch.equal(hit[1], nets)) and hit[2].shape == x.shape and torch.equal(hit[2], x)
            and all(v is None for i, v in enumerate(inputs) if i != net.state_channel)):
        return hit[3].clone(), hit[4]
    A = net.channel_dims[k]
    if num_actions is not None and num_actions != A:
        raise ValueError(f"num_actions={num_actions} differs from the action channel's {A} dims")
    J, rows = compute(net, inputs, k, nets)
    if x is not None:
        net._winners = (key, None if nets is None else nets.clone(), x.clone(), J.clone(), rows)
    return J, rows


def _scratch(net, shape: tuple, like: torch.Tensor) -> torch.Tensor:
    """A reused buffer of ``shape`` for the readout's choices (a fresh one that large is faulted in anew each step)."""
    n, buf = math.prod(shape), net._scratch
    if buf is None or buf.numel() < n or buf.dtype != like.dtype or buf.device != like.device:
        buf = net._scratch = like.new_empty(max(n, 2 * (0 if buf is None else buf.numel())))
    return buf[:n].view(shape)


def winners(net, inputs: list, k: int, nets: torch.Tensor | None) -> tuple[torch.Tensor, int]:
    """``(J, rows)``: the node that answers each action (``[G, (M,) A]``) and the rows read."""
    rows = net._rows(nets=nets)
    base, _ = net._terms(inputs, rows, need_match=False, skip=k, nets=nets)
    base = net._mask_rows(base, rows, nets)  # -inf + a finite term stays -inf
    term = pick(action_terms(net, k)[:, :, :rows], nets)  # [G, A, N]
    x = inputs[net.state_channel]
    parts = part_matches(net, x, rows, nets) if (net.part_vigilance or net.readout_prefer) and x is not None \
        else None
    P = len(net.part_vigilance)
    loose = base
    if net.part_vigilance and parts is not None:
        base = kept(base, passes(parts[:P], net.part_vigilance))
    term = term[:, None] if base.ndim == 3 else term
    Ta = torch.add(base[..., None, :], term, out=_scratch(net, base.shape[:-1] + term.shape[-2:], base))
    J = first_max(Ta)  # [G, (M,) A]
    n = pick(net.num_committed, nets)
    n = n.view(-1, *([1] * (J.ndim - 1)))
    if net.readout_prefer and parts is not None:
        prefer = passes(parts[P:], net.readout_prefer)
        prefer = prefer & net._valid_rows(rows, prefer.ndim, include_uncommitted=False, nets=nets)
        best = kept(Ta, prefer[..., None, :]).max(-1)
        J = torch.where(best.values > NEG, best.indices, J)
    if net.readout_part_fallback and parts is not None:
        Tl = loose[..., None, :] + term
        if net.readout_fallback_keep:
            Tl = kept(Tl, _keep_pass(net, parts[:P], Tl.shape[-2]))
        J_loose = first_max(Tl)
        J = torch.where((J == n) & (J_loose != n), J_loose, J)
    if net.readout_vigilance and x is not None:
        xv = x if x.ndim == 3 else x[:, None]
        overlap = net._state_overlap(xv, rows, nets)
        overlap = overlap if x.ndim == 3 else overlap[:, 0]
        fails = overlap.gather(-1, J) / total(x, keepdim=True).clamp_min(1e-30) < net.rho[net.state_channel] - 1e-6
        J = torch.where(fails, n.expand_as(J), J)
    return J, rows


def lacks_action(net, winners: torch.Tensor, k: int, networks: torch.Tensor | None) -> torch.Tensor:
    """Whether each winner ``[G, (M,) A]`` is a committed node whose action template fails the
    action vigilance for its action (the nodes ``readout_action_vigilance`` keeps from answering).

    >>> from torchrl_falcon.modules import FusionART
    >>> net = FusionART((2, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5)
    >>> _ = net.learn([torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 0.0]]), torch.tensor([[0.3, 0.7]])])
    >>> net.lacks_action(torch.tensor([[0, 0]])).tolist()  # node 0 holds action 0 only
    [[False, True]]
    """
    wa = pick(net.weights[k], networks)
    idx = winners.reshape(winners.shape[0], -1, winners.shape[-1])  # [G, M, A]
    held = wa.gather(1, idx.flatten(1)[..., None].expand(-1, -1, wa.shape[-1]))  # [G, M*A, A]
    held = held.view(*idx.shape, wa.shape[-1]).diagonal(dim1=-2, dim2=-1)  # w_{J(a)}[a]
    n = pick(net.num_committed, networks)
    return ((held < net.rho[k]) & (idx < n.view(-1, 1, 1))).view_as(winners)
