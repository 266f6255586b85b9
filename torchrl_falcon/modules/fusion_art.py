"""Fusion ART (Section III of Xiao & Tan): ``G`` multi-channel fuzzy ART networks as one module."""
from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from torch import nn

from . import fusion_art_checks as checks, fusion_art_kernels as kernels, fusion_art_readout as readout
from .fusion_art_checks import Inputs
from .fusion_art_overlaps import StateOverlaps, binary, binary_weights, overlap as _overlap
from .fusion_art_readout import NEG, first_max, kept, pick as _pick, total, weights_key


class FusionART(nn.Module):
    """``G`` independent fusion-ART networks with ``C`` input channels, as one module.

    Equations (1)-(5) of the paper, batched over networks: code activation
    ``T_j = Σ_k γ_k |x_k ∧ w_jk| / (α_k + |w_jk|)`` (1), code competition ``J = argmax_j T_j`` (2),
    readout ``x_k ∧ w_Jk`` (3), template matching ``m_Jk = |x_k ∧ w_Jk| / |x_k| ≥ ρ_k`` (4) with
    reset and search, and template learning ``w_Jk ← (1 - β_k) w_Jk + β_k (x_k ∧ w_Jk)`` (5), with
    ``β = 1`` for an uncommitted node. One uncommitted node (all ones) is kept per network and
    competes in (2) like any other; a channel presented as ``None`` reads as all ones. An input
    with ``|x_k| = 0`` has match 1.

    ``weights[k]`` is a ``[G, capacity, D_k]`` buffer; rows at or past ``num_committed[g]`` hold
    the uncommitted template; the capacity doubles when needed. Overlaps and norms are float64
    sums rounded once (:func:`~.fusion_art_readout.total`). A CPU float32 network of three channels
    reads and learns through compiled kernels (:mod:`~.fusion_art_kernels`, the same bits); the
    tensor code below runs elsewhere and keeps recent state overlaps (:mod:`~.fusion_art_overlaps`).

    **Switches** (all off is the paper, eqs. (1)-(5) verbatim): ``match_tracking`` (a candidate
    that fails any test raises the state vigilance to ``min(m_state + match_tracking_step, 1)``
    for the rest of the search); ``overwrite_on_state_match`` (a committed candidate whose
    ``overwrite_channels``, the state by default, match perfectly but that fails another test is
    overwritten with the input: the lab code's rule); ``uncommitted_value`` (what :meth:`q_values`
    reads from the uncommitted node; None: 1.0); ``learning_rule`` per channel (``"fuzzy_and"``
    is eq. (5), ``"replace"`` learns ``w ← (1-β)w + βx``, so a value can rise); ``value_readout``
    (``"first"`` reads ``w0`` of a value template ``(w0, w1)``, ``"center"`` its interval's
    midpoint); ``part_vigilance`` (``(dims, ρ_p)`` parts of the state that must match too, eq. (4)
    on those dims). The readout's extensions are in :mod:`~.fusion_art_readout`.

    Args:
        channel_dims: ``D_k`` per channel, e.g. ``(28, 5, 2)`` for state, action, value.
        alpha, beta, gamma, rho: ``α_k > 0``, ``β_k ∈ [0, 1]``, ``γ_k ∈ [0, 1]`` summing to 1,
            ``ρ_k ∈ [0, 1]`` (a scalar is used for every channel).
        num_networks: ``G``. initial_capacity: rows allocated at first.
        max_nodes: cap on committed nodes per network; at the cap ``on_full="error"`` raises
            and ``"skip"`` takes the uncommitted node out of the search (winner ``-1``).
        state_channel: the channel match tracking, the parts and the overwrite rule read.

    Examples:
        >>> net = FusionART((4, 3), alpha=0.001, beta=1.0, gamma=(0.5, 0.5), rho=(0.5, 0.5), num_networks=2)
        >>> x = [torch.tensor([[0.2, 0.6, 0.8, 0.4]] * 2), torch.tensor([[0.0, 1.0, 0.0]] * 2)]
        >>> net.learn(x).tolist(), net.num_committed.tolist()
        ([0, 0], [1, 1])
        >>> net.predict(x).tolist()
        [0, 0]
    """

    #: candidates tried one at a time under match tracking before a sort, and the rows below which all are sorted.
    search_steps, sort_rows = 8, 64

    def __init__(self, channel_dims: Sequence[int], alpha: float | Sequence[float], beta: float | Sequence[float],
                 gamma: Sequence[float], rho: float | Sequence[float], *, num_networks: int = 1,
                 initial_capacity: int = 16, max_nodes: int | None = None, on_full: Literal["error", "skip"] = "error",
                 match_tracking: bool = False, match_tracking_step: float = 0.001,
                 overwrite_on_state_match: bool = False, overwrite_channels: Sequence[int] | None = None,
                 uncommitted_value: float | None = None, learning_rule: str | Sequence[str] = "fuzzy_and",
                 value_readout: Literal["first", "center"] = "first", readout_vigilance: bool = False,
                 part_vigilance: Sequence[tuple[Sequence[int], float]] = (), readout_action_vigilance: bool = False,
                 readout_prefer: Sequence[tuple[Sequence[int], float]] = (), readout_part_fallback: bool = False,
                 readout_fallback_keep: Sequence[Sequence[int]] = (), state_channel: int = 0,
                 dtype: torch.dtype = torch.float32, device: str | torch.device | None = None):
        super().__init__()
        settings = checks.settings(channel_dims, alpha, beta, gamma, rho, num_networks, initial_capacity, max_nodes,
                                   on_full, match_tracking, match_tracking_step, overwrite_on_state_match,
                                   overwrite_channels, uncommitted_value, learning_rule, value_readout,
                                   readout_vigilance, part_vigilance, readout_action_vigilance, readout_prefer,
                                   readout_part_fallback, readout_fallback_keep, state_channel, dtype)
        for name, value in settings.items():
            setattr(self, name, value)
        self._part_layout = checks.part_layout(self.part_vigilance + self.readout_prefer, device)
        cap = initial_capacity if max_nodes is None else min(initial_capacity, max_nodes + 1)
        for k, d in enumerate(self.channel_dims):
            self.register_buffer(f"weights_{k}", torch.ones(num_networks, cap, d, dtype=dtype, device=device))
        self.register_buffer("num_committed", torch.zeros(num_networks, dtype=torch.long, device=device))
        #: learns per network that the overwrite rule stopped (a diagnostic; not saved).
        self.register_buffer("overwrites", torch.zeros_like(self.num_committed), persistent=False)
        # channel -> (weights key, |w_jk| [G, capacity]) and (weights key, whether every template value is 0 or 1)
        self._norm_cache, self._binary = {}, {}
        self._overlaps, self._winners, self._part_cache = StateOverlaps(), None, []  # winners: (key, nets, x, J, rows)
        self._part_w = self._terms_a = self._scratch = self._kernel_settings = self._dims_first = None

    # ------------------------------------------------------------------ storage
    weights = property(lambda self: [getattr(self, f"weights_{k}") for k in range(self.num_channels)],
                       doc="The per-channel ``[G, capacity, D_k]`` weight buffers.")

    capacity = property(lambda self: self.weights_0.shape[1], doc="Rows allocated per network.")
    _compiled = kernels.applies  # whether the readout and learn run as compiled CPU kernels

    def _norms(self, k: int) -> torch.Tensor:  # |w_jk| [G, capacity], kept (and patched by learn)
        w = getattr(self, f"weights_{k}")
        hit = self._norm_cache.get(k)
        if hit is None or hit[0] != weights_key(w):
            hit = self._norm_cache[k] = (weights_key(w), total(w))
        return hit[1]

    def _resize(self, capacity: int) -> None:
        for k, w in enumerate(self.weights):  # new rows hold the uncommitted template
            setattr(self, f"weights_{k}", torch.cat((w[:, :capacity], w.new_ones(w.shape[0], max(0, capacity - w.shape[1]),
                                                                                  w.shape[2])), 1))

    def _ensure_capacity(self, rows: int) -> None:
        """Room for ``rows`` rows (doubling), up to ``max_nodes + 1``."""
        new = int(min(max(2 * self.capacity, rows), float("inf") if self.max_nodes is None else self.max_nodes + 1))
        if rows > self.capacity and new > self.capacity:
            self._resize(new)

    def _load_from_state_dict(self, state_dict, prefix, *args, **kwargs):
        stored = state_dict.get(prefix + "weights_0")  # a grown network: take the stored capacity first
        if stored is not None and stored.ndim == 3 and stored.shape[1] != self.capacity:
            self._resize(stored.shape[1])
        super()._load_from_state_dict(state_dict, prefix, *args, **kwargs)

    # ------------------------------------------------------------------ eqs. (1) and (4)
    def _rows(self, extra: int = 1, nets: torch.Tensor | None = None) -> int:
        n = _pick(self.num_committed, nets)
        return min((int(n.max()) if n.numel() else 0) + extra, self.capacity)

    def _terms(self, inputs: list, rows: int, need_match: bool, skip: int | None = None,
               nets: torch.Tensor | None = None):
        """Choice ``T`` (eq. 1) ``[S, (M,) rows]`` and, if ``need_match``, each channel's match (eq. 4)."""
        T, matches = None, []
        queries = any(x is not None and x.ndim == 3 for x in inputs)
        for k, x in enumerate(inputs):
            if k == skip or (x is None and self.gamma[k] == 0):
                continue
            norm_w = _pick(self._norms(k), nets, rows)  # [S, rows]
            if x is None:  # N ∧ w = w
                overlap = norm_w = norm_w[:, None] if queries else norm_w
            else:
                xv = x if x.ndim == 3 else x[:, None]
                exact01 = binary_weights(self, k) and binary(xv)
                overlap = self._state_overlap(xv, rows, nets, exact01) if k == self.state_channel else \
                    _overlap(xv, getattr(self, f"weights_{k}")[:, :rows], nets, exact01)
                overlap, norm_w = (overlap[:, 0], norm_w) if x.ndim == 2 else (overlap, norm_w[:, None])
            if self.gamma[k] > 0:
                term = (self.gamma[k] * overlap).div_(self.alpha[k] + norm_w)
                T = term if T is None else T.add_(term) if T.shape == term.shape else T + term
            if need_match:
                norm_x = total(x, keepdim=True)
                ratio = overlap / norm_x.clamp_min(1e-30)
                matches.append(ratio if bool((norm_x > 0).all()) else torch.where(norm_x > 0, ratio, 1.0))
        if T is None:  # every γ_k is 0 on these channels: no node is preferred
            S = self.num_networks if nets is None else nets.numel()
            lead = next(x.shape[:-1] for x in inputs if x is not None)[1:] if queries else ()
            T = self.weights_0.new_zeros(S, *lead, rows)
        return T, matches

    def _state_overlap(self, x: torch.Tensor, rows: int, nets: torch.Tensor | None = None,
                       exact01: bool | None = None) -> torch.Tensor:
        """``|x_m ∧ w_j|`` ``[S, M, rows]`` on the state channel (:mod:`~.fusion_art_overlaps`)."""
        s = self.state_channel
        exact01 = binary_weights(self, s) and binary(x) if exact01 is None else exact01
        return self._overlaps.read(self.weights[s], x, rows, nets, exact01)

    def _valid_rows(self, rows: int, ndim: int, include_uncommitted: bool = True,
                    nets: torch.Tensor | None = None) -> torch.Tensor:
        j = torch.arange(rows, device=self.num_committed.device)
        n = _pick(self.num_committed, nets)[:, None]
        valid = j <= n if include_uncommitted else j < n
        if include_uncommitted and self.max_nodes is not None and self.on_full == "skip":
            valid = valid & ~((j == n) & (n >= self.max_nodes))
        return valid if ndim == 2 else valid[:, None]

    def _mask_rows(self, T: torch.Tensor, rows: int, nets: torch.Tensor | None = None) -> torch.Tensor:
        """``T`` with ``-inf`` on the rows past each network's uncommitted node (in place)."""
        if self.max_nodes is not None and self.on_full == "skip":
            return kept(T, self._valid_rows(rows, T.ndim, nets=nets))
        n = _pick(self.num_committed, nets)
        lo = int(n.min()) + 1 if n.numel() else rows  # only columns from the smallest count on can be past
        if lo < rows:
            past = torch.arange(lo, rows, device=T.device) > n.view(-1, *([1] * (T.ndim - 1)))
            T[..., lo:].masked_fill_(past, NEG)
        return T

    # ------------------------------------------------------------------ eqs. (2) and (3), the readout
    def activation(self, inputs: Inputs) -> torch.Tensor:
        """Choice values ``T`` (eq. 1) ``[G, (M,) N]`` of rows ``0..max_g n_g``; ``-inf`` beyond ``n_g``."""
        inputs = checks.inputs(inputs, self.channel_dims, self.num_networks, True, self.weights_0.dtype)
        rows = self._rows()
        return self._mask_rows(self._terms(inputs, rows, need_match=False)[0], rows)

    def match(self, inputs: Inputs) -> list[torch.Tensor]:
        """Match values ``m_k`` (eq. 4), one ``[G, N]`` tensor per channel, for rows ``0..max_g n_g``."""
        inputs = checks.inputs(inputs, self.channel_dims, self.num_networks, False, self.weights_0.dtype)
        return self._terms(inputs, self._rows(), need_match=True)[1]

    def predict(self, inputs: Inputs) -> torch.Tensor:
        """Winner ``J`` (eq. 2) per network (and query), ``[G]`` or ``[G, M]``; ``n_g`` is the uncommitted node."""
        return self.activation(inputs).argmax(-1)

    def readout(self, winners: torch.Tensor, channel: int, inputs: Inputs | None = None) -> torch.Tensor:
        """Readout ``x_k ∧ w_Jk`` (eq. 3) of ``channel`` for ``winners`` ``[G]`` / ``[G, M]``."""
        w = self.weights[channel]
        idx = winners if winners.ndim == 2 else winners[:, None]
        out = w.gather(1, idx[..., None].expand(-1, -1, w.shape[-1])).view(*winners.shape, w.shape[-1])
        x = None if inputs is None else inputs[channel]
        return out if x is None else torch.minimum(out, x)

    def action_winners(self, inputs: Inputs, action_channel: int = 1, value_channel: int = 2,
                       networks: torch.Tensor | None = None, check: bool = True) -> torch.Tensor:
        """The node :meth:`q_values` reads for each action, ``[G, (M,) A]`` (the uncommitted node is ``n_g``).

        >>> net = FusionART((2, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5)
        >>> _ = net.learn([torch.tensor([[1.0, 0.0]]), torch.tensor([[0.0, 1.0]]), torch.tensor([[0.3, 0.7]])])
        >>> net.action_winners([torch.tensor([[1.0, 0.0]]), None, None]).tolist()  # action 0 only has the new node
        [[1, 0]]
        """
        return self._action_winners(inputs, action_channel, value_channel, None, check, networks)[0]

    def _action_winners(self, inputs, action_channel, value_channel, num_actions, do_check, nets):
        if inputs[action_channel] is not None or inputs[value_channel] is not None:
            raise ValueError(f"inputs[{action_channel}] (action) and inputs[{value_channel}] (value) must be None")
        if do_check:
            nets = checks.networks(nets, self.num_networks, self.num_committed.device)
            inputs = checks.inputs(inputs, self.channel_dims, self.num_networks if nets is None else nets.numel(),
                                   True, self.weights_0.dtype, subset=nets is not None)
        compute = kernels.winners if self._compiled() else readout.winners
        return (*readout.cached_winners(self, inputs, action_channel, value_channel, num_actions, nets, compute), nets)

    def lacks_action(self, winners: torch.Tensor, action_channel: int = 1,
                     networks: torch.Tensor | None = None) -> torch.Tensor:
        """:func:`~.fusion_art_readout.lacks_action`: the winners whose action template fails the action vigilance."""
        return readout.lacks_action(self, winners, action_channel, networks)

    def node_values(self, value_channel: int = 2, networks: torch.Tensor | None = None) -> torch.Tensor:
        """``[G, capacity]``: the value each node reads out (what :meth:`q_values` gives when it answers).

        >>> net = FusionART((2, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, value_readout="center")
        >>> _ = net.learn([torch.tensor([[1.0, 0.0]]), torch.tensor([[1.0, 0.0]]), torch.tensor([[0.3, 0.7]])])
        >>> round(net.node_values()[0, 0].item(), 4)  # (w0 + 1 - w1) / 2 of node 0
        0.3
        """
        if not 0 <= value_channel < self.num_channels:
            raise ValueError(f"value_channel={value_channel} is not valid; expected 0..{self.num_channels - 1}")
        return self._value(_pick(self.weights[value_channel], networks))

    def _value(self, wv: torch.Tensor) -> torch.Tensor:  # value_readout of templates [..., 2]
        return wv[..., 0] if self.value_readout == "first" else (wv[..., 0] + 1.0 - wv[..., 1]) / 2

    def q_values(self, inputs: Inputs, action_channel: int = 1, value_channel: int = 2,
                 num_actions: int | None = None, check: bool = True, upper: bool = False,
                 networks: torch.Tensor | None = None, winners: bool = False) -> torch.Tensor | tuple:
        """``Q(s, a)`` ``[G, (M,) A]`` of every action of a one-hot action channel, in one shot: with
        ``x_a = e_a``, ``|e_a ∧ w_j^a| = w_j^a[a]``, so each action's choice is the other channels'
        terms plus ``γ_a w_j^a[a] / (α_a + |w_j^a|)``, one ``argmax`` over nodes per action. The
        value is the winner's (``uncommitted_value`` for the uncommitted node, if set). The action
        and value inputs must be None; ``networks`` ``[S]`` reads only those, from ``[S, (M,) D]``.
        With ``upper`` also the winners' upper ends ``1 - w1``, with ``winners`` also the nodes read."""
        J, rows, nets = self._action_winners(inputs, action_channel, value_channel, num_actions, check, networks)
        wv = _pick(self.weights[value_channel], nets, rows)
        flat = J.flatten(1)
        q = self._value(wv).gather(1, flat).view_as(J)
        if self.uncommitted_value is not None:
            n = _pick(self.num_committed, nets).view(-1, *([1] * (J.ndim - 1)))
            fresh = torch.as_tensor(self.uncommitted_value, dtype=q.dtype, device=q.device)
            q = torch.where(J >= n, fresh, q)
        out = (q,)
        if upper:
            hi = (1.0 - wv[..., 1]).gather(1, flat).view_as(J)
            out += (hi if self.uncommitted_value is None else torch.where(J >= n, fresh, hi),)
        if winners:
            out += (J,)
        return out[0] if len(out) == 1 else out

    # ------------------------------------------------------------------ the resonance search (eq. 4)
    def _search(self, inputs: list, rows: int, nets: torch.Tensor | None, n: torch.Tensor):
        """``(stopped, J, overwrite)`` ``[S]``: the first candidate in ``T`` order that resonates
        (or that the overwrite rule stops at), whether one did, and whether it is overwritten."""
        T, m = self._terms(inputs, rows, need_match=True, nets=nets)
        T = self._mask_rows(T, rows, nets)
        s = self.state_channel
        local = T > NEG  # every test but the state vigilance
        for k, mk in enumerate(m):
            if k != s:
                local = local & (mk >= self.rho[k])
        if self.part_vigilance:  # a failed part is a reset like any failed test
            P = len(self.part_vigilance)
            pm = readout.part_matches(self, inputs[s], rows, nets)[:P]
            local = local & readout.passes(pm, self.part_vigilance)
        perfect = torch.zeros_like(local)
        if self.overwrite_on_state_match:
            perfect = (torch.arange(rows, device=T.device) < n[:, None]) & (T > NEG)
            for k in self.overwrite_channels:
                perfect = perfect & (m[k] >= 1.0 - 1e-6)
        if not self.match_tracking:  # every test is local: the resonant node of highest T
            accept = local & (m[s] >= self.rho[s])
            J = first_max(kept(T, accept | perfect))[:, None]
            return (accept | perfect).gather(1, J)[:, 0], J[:, 0], ~accept.gather(1, J)[:, 0]
        return self._tracked(T, m[s], local, perfect)

    def _tracked(self, T: torch.Tensor, ms: torch.Tensor, local: torch.Tensor, perfect: torch.Tensor):
        """The search under match tracking: candidates in stable descending ``T`` order (ties: the
        lower index), the state vigilance at each raised to the largest ``min(m_state + step, 1)``
        of the candidates before it. Only a candidate that passes its tests at the baseline (or
        that the overwrite rule stops at) can stop the search, so those are tried in order, each
        against the vigilance its predecessors raised: one masked ``max`` over the nodes ranked
        before it. Most searches stop at the first; after :attr:`search_steps` tries, the networks
        still searching are scanned fully sorted."""
        S, rho, step = T.shape[0], self.rho[self.state_channel], self.match_tracking_step
        g, j = torch.arange(S, device=T.device), torch.arange(T.shape[1], device=T.device)
        raised = (ms + step).clamp(max=1.0)
        first = first_max(T)  # a search where nothing stops reports its first candidate
        over = ~(local & (ms >= rho)).gather(1, first[:, None])[:, 0]
        left = (local & (ms >= rho)) | perfect  # the candidates that can stop the search
        stopped, J = torch.zeros(S, dtype=torch.bool, device=T.device), first.clone()
        for _ in range(self.search_steps if T.shape[1] > self.sort_rows else 0):
            c = first_max(kept(T, left))
            Tc = T[g, c][:, None]
            live = left[g, c]  # False: no candidate left, nothing stops
            ahead = (T > Tc) | ((T == Tc) & (j < c[:, None]))
            vig = kept(raised, ahead).amax(-1).clamp(min=rho)
            accept = local[g, c] & (ms[g, c] >= vig)
            stop = live & (accept | perfect[g, c])
            J, over, stopped = torch.where(stop, c, J), torch.where(stop, ~accept, over), stopped | stop
            left = left & ~stop[:, None]  # a stopped network has nothing left to try
            left[g, c] = False
            if not bool(left.any()):
                return stopped, J, over
        r = left.any(-1).nonzero()[:, 0]
        Ts, order = T[r].sort(dim=-1, descending=True, stable=True)
        mss = ms[r].gather(1, order)
        prev = torch.cat((torch.full_like(mss[:, :1], rho), raised[r].gather(1, order)[:, :-1]), 1).cummax(1).values
        accept = local[r].gather(1, order) & (mss >= torch.clamp(prev, min=rho))
        stop = accept | perfect[r].gather(1, order)
        at = stop.int().argmax(1)[:, None]
        found = stop.gather(1, at)[:, 0]
        J[r] = torch.where(found, order.gather(1, at)[:, 0], J[r])
        over[r] = torch.where(found, ~accept.gather(1, at)[:, 0], over[r])
        stopped[r] = found
        return stopped, J, over

    # ------------------------------------------------------------------ eq. (5), learning
    @torch.no_grad()
    def learn(self, inputs: Inputs, mask: torch.Tensor | None = None,
              networks: torch.Tensor | None = None, check: bool = True) -> torch.Tensor:
        """Present one input per network (``C`` tensors ``[G, D_k]`` in ``[0, 1]``) and learn it:
        the resonance search, then eq. (5). ``mask`` ``[G]`` leaves the networks where it is False
        unchanged; ``networks`` ``[S]`` (ascending, distinct) learns only those, from inputs
        ``[S, D_k]``, exactly as a call over all would; ``check=False`` skips the input tests.

        Returns ``[G]`` (``[S]``) long: the node each network learned into (``-1`` where masked or
        skipped at the cap); one equal to the old ``num_committed[g]`` is a new node.
        """
        dev = self.num_committed.device
        nets = checks.networks(networks, self.num_networks, dev) if check else networks
        G = self.num_networks if nets is None else nets.numel()
        inputs = checks.inputs(inputs, self.channel_dims, G, False, self.weights_0.dtype, subset=nets is not None) \
            if check else [x.to(self.weights_0.dtype) for x in inputs]
        mask = checks.mask(mask, G, dev, nets is not None)
        self._ensure_capacity(int(self.num_committed.max()) + 2)  # the uncommitted node always exists
        if self._compiled():  # the search and eq. (5) below, compiled
            return kernels.learn(self, inputs, mask, nets)
        if G == 0:
            return torch.zeros(0, dtype=torch.long, device=dev)
        rows = self._rows(extra=1, nets=nets)
        n = _pick(self.num_committed, nets)
        stopped, J, overwrite = self._search(inputs, rows, nets, n)
        found = stopped & mask
        new = found & (J == n)
        if self.max_nodes is not None and self.on_full == "error" and bool((new & (n >= self.max_nodes)).any()):
            raise checks.full(self.max_nodes)
        idx = J.clamp(max=self.capacity - 1)
        g = torch.arange(G, device=dev) if nets is None else nets
        for k, (x, w) in enumerate(zip(inputs, self.weights)):
            before = weights_key(w)
            old = w[g, idx]
            fuzzy = torch.minimum(x, old) if self.learning_rule[k] == "fuzzy_and" else x
            if self.beta[k] == 1.0:  # (1 - 1)·old + 1·fuzzy is fuzzy, exactly
                upd = fuzzy
            else:  # a new node learns with β = 1 (fast commit)
                beta = torch.where(new, torch.ones((), dtype=w.dtype, device=w.device),
                                   torch.tensor(self.beta[k], dtype=w.dtype, device=w.device))[:, None]
                upd = (1 - beta) * old + beta * fuzzy
            upd = torch.where(found[:, None], torch.where(overwrite[:, None], x, upd), old)
            norms, row_norms = self._norms(k), total(upd)
            w.index_put_((g, idx), upd)
            norms.index_put_((g, idx), row_norms)
            self._norm_cache[k] = (weights_key(w), norms)
            readout.refresh(self, k, idx, upd, row_norms, nets, before, weights_key(w))
            if self._binary.get(k, (None,))[0] == before:  # the rows written decide whether it stays 0/1
                self._binary[k] = (weights_key(w), self._binary[k][1] and binary(upd))
            if k == self.state_channel:  # the written row's overlap in every kept query
                self._overlaps.patch(before, weights_key(w), g, idx, upd, nets)
        self.num_committed.index_add_(0, g, new.long())
        self.overwrites.index_add_(0, g, (overwrite & found).long())
        return torch.where(found, J, -1)
