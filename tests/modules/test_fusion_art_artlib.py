"""Cross-check FusionART's choice, match and template-update arithmetic against PyPI ``artlib``.

artlib's search differs from the paper's by design (its uncommitted node does not compete,
and its FusionART stops searching after a partial mismatch), so the stream is run through
artlib and, at every step, our arithmetic is checked against artlib's on artlib's own
templates: choice values (eq. 1) and per-channel matches (eq. 4) of every node, the
template update (eq. 5) of the node artlib learned into, and a new node equal to the input.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_falcon.modules import FusionART

artlib = pytest.importorskip("artlib", reason="artlib is not installed (pip install artlib; it is in the test extra)")

DIMS = (6, 6, 2)  # complement-coded: 3 state values, 3-action one-hot, reward (Q, 1 - Q)


def ours(alpha, beta, gamma, rho, n, W, **kw):
    net = FusionART(DIMS, alpha, beta, gamma, rho, dtype=torch.float64, initial_capacity=max(2, n + 1), **kw)
    for j, w in enumerate(W):
        for k in range(3):
            net.weights[k][0, j] = torch.from_numpy(np.asarray(w[k], dtype=np.float64))
    net.num_committed[0] = n
    return net


@pytest.mark.parametrize("beta", [1.0, 0.5])
def test_arithmetic_matches_artlib(beta):
    alpha, gamma, rho = (0.01, 0.01, 0.01), (0.4, 0.4, 0.2), (0.8, 0.5, 0.7)
    modules = [artlib.FuzzyART(rho=r, alpha=a, beta=beta) for r, a in zip(rho, alpha)]
    fa = artlib.FusionART(modules=modules, gamma_values=np.array(gamma), channel_dims=list(DIMS))
    rng = np.random.default_rng(0)
    created = updated = 0
    for step in range(150):
        s, q = rng.random(3), rng.random(1)
        a = np.eye(3)[rng.integers(3)]
        parts = [np.concatenate((v, 1 - v)) for v in (s, a, q)]
        x = np.concatenate(parts)
        W = [list(map(np.copy, w)) for w in fa.W] if step else []
        n = len(W)
        xt = [torch.from_numpy(p)[None] for p in parts]
        if n:
            net = ours(alpha, beta, gamma, rho, n, W)
            T_ref = np.array([fa.category_choice(x, w, fa.params)[0] for w in W])
            np.testing.assert_allclose(net.activation(xt)[0, :n].numpy(), T_ref, rtol=1e-12, atol=1e-12)
            m = net.match(xt)
            for k in range(3):
                m_ref = [fa.modules[k].match_criterion(parts[k], w[k], fa.modules[k].params)[0] for w in W]
                np.testing.assert_allclose(m[k][0, :n].numpy(), m_ref, rtol=1e-12, atol=1e-12)
            top = int(np.argmax(T_ref))
            top_passes = all(m[k][0, top].item() > rho[k] for k in range(3))
        fa.partial_fit(x[None], match_tracking="MT~")
        label = int(fa.labels_[-1])
        if n and top_passes:
            assert label == top  # both pick the top node when it resonates
        if label == n:  # artlib created a node: ours creates the same template from the input
            created += 1
            fresh = FusionART(DIMS, alpha, beta, gamma, rho, dtype=torch.float64)
            fresh.learn(xt)
            for k in range(3):
                np.testing.assert_allclose(fresh.weights[k][0, 0].numpy(), fa.W[label][k], rtol=0, atol=1e-15)
        else:  # eq. (5) on artlib's chosen node: a one-node network with no uncommitted candidate
            updated += 1
            one = ours(alpha, beta, gamma, (0.0, 0.0, 0.0), 1, [W[label]], max_nodes=1, on_full="skip")
            assert one.learn(xt).tolist() == [0]
            for k in range(3):
                np.testing.assert_allclose(one.weights[k][0, 0].numpy(), fa.W[label][k], rtol=1e-12, atol=1e-15)
    assert created > 5 and updated > 20  # the stream exercised both branches
