"""TD-FALCON's act and learn on the CPU, each as one compiled call around FusionART's kernels.

In torch code, TD-FALCON's act and learn are a dozen small tensor operations each around the
readout and the learn kernels of :mod:`~.fusion_art_kernels`: the state test and code, the
values of the winners, the TD target, the inputs of the learn. At TD-FALCON's sizes each of those costs more than its arithmetic, so
on the CPU the two run here instead, as one Numba loop each, in the float32 operations the
torch code performs: the same actions, values, targets and learning, bit for bit
(``tests/modules/test_td_falcon_kernels.py``).

- :func:`act` tests and codes the observations of the networks read, finds the node that
  answers each action (:func:`~.fusion_art_kernels.readout`), reads its value, and keeps each
  network's observation and winners.
- :func:`learn` reads ``Q(s, a)`` from those kept winners, where the learned observation is the
  one acted on and the networks have not changed since; otherwise (a replayed batch, a second
  update of the same one, SARSA's next action) the torch code learns the step. It forms the
  target of eqs. (7)-(9) (``Q(s', ·)`` through the readout kernel where the target reads it) and
  learns ``(S, A, (Q_new, 1 - Q_new))`` through :func:`~.fusion_art_kernels.learn_rows`.

Any bad input (a value outside [0, 1], an action out of range, a target outside [0, 1]) makes
the kernel return before it writes anything, and the torch code then raises its error.
"""
from __future__ import annotations

import numpy as np
import torch
from numba import njit

from . import fusion_art_kernels as kernels
from .fusion_art_checks import full
from .fusion_art_readout import check_keep

_EMPTY = np.empty((0, 0), np.float32)
_NO_MASK = np.empty((0, 0), np.bool_)
_STATE_ONLY = np.asarray([True, False, False])


@njit(cache=True, nogil=True, inline="always")
def _in_unit(obs, g):  # every value of row g in [0, 1] (NaN is not)
    for d in range(obs.shape[1]):
        v = obs[g, d]
        if not (v >= 0 and v <= 1):
            return False
    return True


@njit(cache=True, nogil=True, inline="always")
def _code(obs, g, code_idx, lo, hi, x, s):  # ComplementCoder: the gathered dims, those in [lo, hi) complemented
    one = np.float32(1.0)
    for d in range(code_idx.shape[0]):
        v = obs[g, code_idx[d]]
        x[s, d] = one - v if lo <= d < hi else v


@njit(cache=True, nogil=True, inline="always")
def _value(w2, n, g, j, first, has_unc, unc):  # the value node j of network g reads out (FusionART.q_values)
    if has_unc and j >= n[g]:
        return unc
    if first:
        return w2[g, j, 0]
    return (w2[g, j, 0] + np.float32(1.0) - w2[g, j, 1]) / np.float32(2.0)


@njit(cache=True, nogil=True)
def act(obs, nets, code_idx, lo, hi, w0, w1, w2, n0, n1, n2, t0, t1, t2, n, lists, count, masks, mdims, sparse,
        skip_at, alpha, gamma, use, union, pstart, pend, prho, P, action_vig, rho_a, fallback, keep_bits, readout_vig,
        rho_s, first, has_unc, unc, x, J, q, upper, seen, seen_obs, seen_J):
    """Read ``Q(s, ·)`` ``q`` ``[G, A]`` (and the winners' upper ends ``upper``) of the networks
    ``nets`` ``[S]`` from raw observations ``obs`` ``[G, D]``, coded into ``x`` ``[S, D']``; the
    winners go to ``J`` ``[S, 1, A]``, and each network read keeps its observation and winners
    (``seen``, ``seen_obs``, ``seen_J``; the others are marked unseen). Returns False, writing
    no value, where an observation read holds a value outside [0, 1] or NaN."""
    S = nets.shape[0]
    for s in range(S):
        if not _in_unit(obs, nets[s]):
            return False
    for s in range(S):
        _code(obs, nets[s], code_idx, lo, hi, x, s)
    kernels.readout(w0, w1, w2, n0, n1, n2, t0, t1, t2, x, _EMPTY, _EMPTY, _STATE_ONLY, nets, n, 1, skip_at, alpha,
                    gamma, use, 1, 0, union, pstart, pend, prho, P, action_vig, rho_a, fallback, keep_bits,
                    readout_vig, rho_s, lists, count, masks, mdims, sparse, J)
    one = np.float32(1.0)
    seen[:] = False
    for s in range(S):
        g = nets[s]
        seen[g] = True
        for d in range(obs.shape[1]):
            seen_obs[g, d] = obs[g, d]
        for a in range(J.shape[2]):
            j = J[s, 0, a]
            seen_J[g, a] = j
            q[g, a] = _value(w2, n, g, j, first, has_unc, unc)
            upper[g, a] = unc if has_unc and j >= n[g] else one - w2[g, j, 1]
    return True


@njit(cache=True, nogil=True)
def learn(obs, nobs, action, reward, no_boot, nmask, nets, seen, seen_obs, seen_J, code_idx, lo, hi,
          w0, w1, w2, n0, n1, n2, t0, t1, t2, n, lists, count, thr, masks, mdims, sparse, skip_at, alpha, gamma, use,
          union, pstart, pend, prho, P, action_vig, rho_a, fallback, keep_bits, readout_vig, rho_s, first, has_unc, unc,
          read_next, as_target, bounded, rate, visits, learns, discount, overwrites, extra, cap_l, error_at, alpha_l,
          gamma_l, use_l, rho, ks, union_l, pstart_l, pend_l, prho_l, tracking, step_, overwrite, ow, beta, fuzzy,
          x, xn, Jn, x1, x2, td, ones, won, new):
    """The inputs ``x`` (state code), ``x1`` (one-hot action) and ``x2`` (``(Q_new, 1 - Q_new)``)
    that the networks ``nets`` ``[S]`` learn from one step (per network ``[G, ·]``: raw
    observations ``obs`` and ``nobs``, ``action``, ``reward``, ``no_boot`` and the next action
    mask ``nmask`` (empty: none)), and each one's TD error ``td`` ``[S]``: eqs. (7)-(9), or
    ``Q_new = clip(r, 0, 1)`` under ``as_target``. ``Q(s, a)`` is read from the winners
    :func:`act` kept; ``max Q(s', ·)`` (where ``read_next``) from a readout of ``nobs`` into
    ``xn``, ``Jn``. ``visits``: ``α = max(rate, 1 / (learns[g, J] + 1))``. Then the networks
    learn those inputs (:func:`~.fusion_art_kernels.learn_rows`, from ``overwrites`` to ``fuzzy``
    its arguments; ``won`` ``[S]`` the nodes learned into, ``new[0]`` the new nodes), and
    ``visits`` counts each node learned into. Returns 0; 1 where a network's observation is
    not the one acted on (or the kept winners are unseen), 2 where an input is bad, 3 where a
    network needs a node past the cap under ``on_full="error"``; then nothing is written but
    the scratch arrays."""
    S, A = nets.shape[0], x1.shape[1]
    for g in range(action.shape[0]):  # every agent's action, as the torch code tests
        if not 0 <= action[g] < A:
            return 2
    for s in range(S):
        g = nets[s]
        if not _in_unit(obs, g) or not _in_unit(nobs, g):
            return 2
        if not seen[g]:
            return 1
        for d in range(obs.shape[1]):
            if obs[g, d] != seen_obs[g, d]:
                return 1
    for s in range(S):
        _code(obs, nets[s], code_idx, lo, hi, x, s)
        if read_next:
            _code(nobs, nets[s], code_idx, lo, hi, xn, s)
    if read_next:
        kernels.readout(w0, w1, w2, n0, n1, n2, t0, t1, t2, xn, _EMPTY, _EMPTY, _STATE_ONLY, nets, n, 1, skip_at,
                        alpha, gamma, use, 1, 0, union, pstart, pend, prho, P, action_vig, rho_a, fallback,
                        keep_bits, readout_vig, rho_s, lists, count, masks, mdims, sparse, Jn)
    zero, one = np.float32(0.0), np.float32(1.0)
    for s in range(S):
        g = nets[s]
        a = action[g]
        j = seen_J[g, a]
        q_sa = _value(w2, n, g, j, first, has_unc, unc)
        if as_target:
            r = reward[g]
            q_new = r if not (r < zero or r > one) else (zero if r < zero else one)  # clamp; NaN stays NaN
            err = q_new - q_sa
        else:
            q_next = zero
            if read_next:  # max over the allowed actions (all, where none is)
                any_ok = nmask.shape[0] == 0
                if not any_ok:
                    for b in range(A):
                        any_ok = any_ok or nmask[g, b]
                best = -np.inf
                for b in range(A):
                    v = _value(w2, n, g, Jn[s, 0, b], first, has_unc, unc)
                    if nmask.shape[0] and any_ok and not nmask[g, b]:
                        v = np.float32(-1.0)
                    if v > best or v != v:
                        best = v
                    if v != v:
                        break
                q_next = np.float32(best)
            keep = zero if no_boot[g] else one
            err = reward[g] + discount * q_next * keep - q_sa
            alpha_td = rate
            if visits:
                m = learns[g, min(j, learns.shape[1] - 1)]
                alpha_td = max(one / np.float32(m + 1), rate)
            step = alpha_td * err * (one - q_sa) if bounded else alpha_td * err
            q_new = q_sa + step
            q_new = q_new if not (q_new < zero or q_new > one) else (zero if q_new < zero else one)
        if not (q_new >= zero and q_new <= one):
            return 2
        for b in range(A):
            x1[s, b] = zero
        x1[s, a] = one
        x2[s, 0], x2[s, 1] = q_new, one - q_new
        td[s] = err
    before = 0
    for s in range(S):
        before += n[nets[s]]
    if not kernels.learn_rows(w0, w1, w2, n0, n1, n2, t0, t1, t2, x, x1, x2, nets, ones, n, overwrites, extra,
                              cap_l, error_at, alpha_l, gamma_l, use_l, rho, ks, union_l, pstart_l, pend_l, prho_l,
                              tracking, step_, overwrite, ow, beta, fuzzy, lists, count, thr, masks, mdims, sparse,
                              won):
        return 3
    new[0] = -before
    for s in range(S):
        new[0] += n[nets[s]]
        if visits and won[s] >= 0:
            learns[nets[s], won[s]] += 1
    return 0


# ---------------------------------------------------------------------- from the policy's tensors
def applies(policy) -> bool:
    """Whether ``policy`` acts and learns through these kernels: a network that runs on
    FusionART's kernels (:func:`~.fusion_art_kernels.applies`), state channel first."""
    return kernels.applies(policy.net) and policy.net.state_channel == 0


def _readout_settings(policy) -> tuple:
    """The readout's settings after the arrays (``n`` .. ``unc``), rebuilt when FusionART's change."""
    net = policy.net
    c = kernels._settings(net)
    key = (id(c), net.readout_action_vigilance, net.readout_part_fallback, net.readout_vigilance,
           net.value_readout, net.uncommitted_value)
    hit = policy._kernel_readout
    if hit is not None and hit[0] == key:
        return hit[1]
    if net.readout_part_fallback and net.readout_fallback_keep:
        check_keep(net, net.channel_dims[1])
    keep_bits = c["keep_bits"] if net.readout_fallback_keep else np.zeros(net.channel_dims[1], np.int64)
    unc = net.uncommitted_value
    enc = policy.encoder
    out = ((c["skip_at"], c["alpha"], c["gamma"], c["use"], c["union"], c["pstart"], c["pend"], c["prho"], c["P"],
            bool(net.readout_action_vigilance), c["rho"][1], bool(net.readout_part_fallback), keep_bits,
            bool(net.readout_vigilance), c["rho_s"], net.value_readout == "first", unc is not None,
            np.float32(0.0 if unc is None else unc)),
           (enc.code_idx.numpy(), enc.complement_idx.numel(), 2 * enc.complement_idx.numel()))
    policy._kernel_readout = (key, out)
    return out


def _stamp(net) -> tuple:
    """What the winners :func:`act` kept are valid for: the weights and the counts as they were."""
    return tuple((w.data_ptr(), w._version, w.shape[1]) for w in net.weights), net.num_committed._version


def _seen(policy, D: int):
    G, A = policy.num_networks, policy.num_actions
    s = policy._kernel_seen
    if s is None or s[1].shape[1] != D:
        s = policy._kernel_seen = (np.zeros(G, np.bool_), np.empty((G, D), np.float32), np.empty((G, A), np.int64))
    return s


def act_values(policy, obs: torch.Tensor, nets: np.ndarray) -> tuple[torch.Tensor, torch.Tensor] | None:
    """``(Q, upper)`` ``[G, A]`` of the networks ``nets`` from float32 observations ``obs``
    ``[G, D]`` (NaN and 0 for the others), or None where an observation read is bad."""
    net = policy.net
    if obs.shape[1] != policy.encoder.observation_dim:
        return None
    (settings, (code_idx, lo, hi)) = _readout_settings(policy)
    arrays = kernels._arrays(net)[2]
    G, A = policy.num_networks, policy.num_actions
    o = obs.contiguous().numpy()
    x = np.empty((nets.shape[0], code_idx.shape[0]), np.float32)
    J = np.empty((nets.shape[0], 1, A), np.int64)
    q, up = np.full((G, A), np.nan, np.float32), np.zeros((G, A), np.float32)
    seen = _seen(policy, o.shape[1])
    policy._kernel_stamp = None
    if not act(o, nets, code_idx, lo, hi, *arrays[:10], arrays[12], arrays[13], *arrays[15:18], *settings, x, J,
               q, up, *seen):
        return None
    policy._kernel_stamp = _stamp(net)
    return torch.from_numpy(q), torch.from_numpy(up)


def learn_step(policy, obs, nobs, action, reward, no_boot, nmask, nets: np.ndarray, read_next: bool):
    """Learn one step of the networks ``nets`` (per network ``[G, ·]`` tensors as
    :meth:`TDFalconPolicy._learn_step` reads them): ``(|TD_err|`` summed, new nodes``)``, or None
    where the torch code must learn it (see :func:`learn`)."""
    net, cfg = policy.net, policy.config
    if policy._kernel_stamp is None or policy._kernel_stamp != _stamp(net) or obs.dtype != torch.float32 or \
            nobs.dtype != torch.float32 or nobs.shape != obs.shape:
        return None
    (settings, (code_idx, lo, hi)) = _readout_settings(policy)
    net._ensure_capacity(int(net.num_committed.numpy().max()) + 2)  # the uncommitted node always exists
    visits = cfg.td_learning_schedule == "visits"
    learns = policy._node_learns().numpy() if visits else np.zeros((0, 0), np.int64)
    weights, norms, arrays = kernels._arrays(net)
    S, D, A = nets.shape[0], code_idx.shape[0], policy.num_actions
    x, x1, x2 = np.empty((S, D), np.float32), np.empty((S, A), np.float32), np.empty((S, 2), np.float32)
    xn = np.empty((S if read_next else 0, D), np.float32)
    Jn, td = np.empty((S if read_next else 0, 1, A), np.int64), np.empty(S, np.float32)
    won, new = np.empty(S, np.int64), np.zeros(1, np.int64)
    code = learn(obs.contiguous().numpy(), nobs.contiguous().numpy(), action.contiguous().numpy(),
                 reward.contiguous().numpy(), no_boot.contiguous().numpy(),
                 _NO_MASK if nmask is None else nmask.contiguous().numpy(), nets, *_seen(policy, obs.shape[1]),
                 code_idx, lo, hi, *arrays[:10], *arrays[12:18], *settings, read_next, cfg.reward_as_target,
                 cfg.td_update == "bounded", np.float32(cfg.td_learning_rate), visits, learns,
                 np.float32(cfg.td_discount), arrays[10], *kernels.learn_settings(net), x, xn, Jn, x1, x2, td,
                 np.ones(S, np.bool_), won, new)
    if code == 3:
        raise full(net.max_nodes)
    if code:
        return None
    kernels.learned(net, weights, norms, arrays)
    policy._kernel_stamp = None
    return float(torch.from_numpy(td).abs().sum()), int(new[0])
