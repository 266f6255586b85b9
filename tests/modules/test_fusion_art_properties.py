"""Property tests (hypothesis) of FusionART on random complement-coded streams."""
from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_falcon.modules import FusionART

params = st.fixed_dictionaries(dict(
    seed=st.integers(0, 2**31 - 1),
    G=st.integers(1, 4),
    steps=st.integers(1, 40),
    rho=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
    alpha=st.floats(0.001, 1.0),
    beta=st.floats(0.0, 1.0),
    match_tracking=st.booleans(),
    overwrite=st.booleans(),
))


def make(p, G=None, beta=None):
    return FusionART((6, 3, 2), p["alpha"], p["beta"] if beta is None else beta, (0.5, 0.5, 0.0), p["rho"],
                     num_networks=p["G"] if G is None else G, initial_capacity=2,
                     match_tracking=p["match_tracking"], overwrite_on_state_match=p["overwrite"])


def stream(p):
    gen = torch.Generator().manual_seed(p["seed"])
    for _ in range(p["steps"]):
        s = torch.rand(p["G"], 3, generator=gen)
        # snap some values so that exact (perfect) matches and ties actually occur
        s = torch.where(torch.rand(p["G"], 3, generator=gen) < 0.5, (s * 4).round() / 4, s)
        q = torch.rand(p["G"], 1, generator=gen)
        a = torch.nn.functional.one_hot(torch.randint(0, 3, (p["G"],), generator=gen), 3).float()
        mask = torch.rand(p["G"], generator=gen) < 0.8
        yield [torch.cat((s, 1 - s), -1), a, torch.cat((q, 1 - q), -1)], mask


@settings(max_examples=40, deadline=None)
@given(params)
def test_weights_in_unit_interval_and_at_most_one_node_per_learn(p):
    net = make(p)
    for x, mask in stream(p):
        before = net.num_committed.clone()
        winners = net.learn(x, mask)
        grown = net.num_committed - before
        assert ((grown == 0) | (grown == 1)).all()
        assert (grown[~mask] == 0).all() and (winners[~mask] == -1).all()
        assert ((winners >= 0) == mask).all()  # no cap: every unmasked input is learned
        for w in net.weights:
            assert ((w >= 0) & (w <= 1)).all()
            j = torch.arange(net.capacity)
            assert (w[j[None, :] >= net.num_committed[:, None]] == 1).all()  # uncommitted rows stay all ones


@settings(max_examples=40, deadline=None)
@given(params)
def test_fast_learning_never_increases_committed_templates(p):
    net = make(p, beta=1.0)
    for x, mask in stream(p):
        n = net.num_committed.clone()
        old = [w.clone() for w in net.weights]
        winners = net.learn(x, mask)
        for k, (w_old, w_new) in enumerate(zip(old, net.weights)):
            rows = torch.arange(w_old.shape[1])[None, :] < n[:, None]  # committed before this learn
            if p["overwrite"]:
                # the overwrite rule replaces a template outright; every other node only shrinks
                rows = rows & (torch.arange(w_old.shape[1])[None, :] != winners[:, None])
            assert (w_new[:, : w_old.shape[1]][rows] <= w_old[rows]).all()


@settings(max_examples=25, deadline=None)
@given(params)
def test_batched_networks_equal_separate_networks(p):
    batched = make(p)
    single = [make(p, G=1) for _ in range(p["G"])]
    for x, mask in stream(p):
        wb = batched.learn(x, mask)
        for g, net in enumerate(single):
            wg = net.learn([xk[g : g + 1] for xk in x], mask[g : g + 1])
            assert wg.item() == wb[g].item()
    for g, net in enumerate(single):
        n = net.num_committed.item()
        assert batched.num_committed[g].item() == n
        for wb_k, ws_k in zip(batched.weights, net.weights):
            assert torch.equal(wb_k[g, :n], ws_k[0, :n])
