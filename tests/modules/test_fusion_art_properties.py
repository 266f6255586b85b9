"""Property tests (hypothesis) of FusionART on random complement-coded streams."""
from __future__ import annotations

import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_falcon.modules import FusionART

from ._streams import uncached

params = st.fixed_dictionaries(dict(
    seed=st.integers(0, 2**31 - 1),
    G=st.integers(1, 4),
    steps=st.integers(1, 40),
    rho=st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0), st.floats(0.0, 1.0)),
    alpha=st.floats(0.001, 1.0),
    beta=st.floats(0.0, 1.0),
    match_tracking=st.booleans(),
    overwrite=st.booleans(),
    overwrite_action=st.booleans(),
))


def make(p, G=None, beta=None):
    return FusionART((6, 3, 2), p["alpha"], p["beta"] if beta is None else beta, (0.5, 0.5, 0.0), p["rho"],
                     num_networks=p["G"] if G is None else G, initial_capacity=2,
                     match_tracking=p["match_tracking"], overwrite_on_state_match=p["overwrite"],
                     overwrite_channels=(0, 1) if p["overwrite_action"] else None)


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


@settings(max_examples=40, deadline=None)
@given(params)
def test_caches_and_stepwise_search_change_nothing(p):
    """The state-overlap, part-match and readout caches and the stepwise match-tracking search
    are pure speed-ups: a network whose caches are emptied before every call and whose search
    sorts every candidate computes bit-identical values."""
    fast, slow = make(p), uncached(make(p))
    fast.search_steps, fast.sort_rows = 1, 0  # searches that go on past one candidate are sorted: both paths run
    gen = torch.Generator().manual_seed(p["seed"] + 1)
    previous = None
    for t, (x, mask) in enumerate(stream(p)):
        if previous is not None and t % 3 == 0:  # present an earlier state again, in some networks
            keep = torch.rand(p["G"], 1, generator=gen) < 0.5
            x[0] = torch.where(keep, previous, x[0])
        acted = [net.q_values([x[0], None, None]) for net in (fast, slow)]  # act on the state
        assert torch.equal(*acted) and torch.equal(fast.q_values([x[0], None, None]), acted[1])  # the same read again
        if t % 5 == 4:  # a setting the readout reads changes between two reads of the same state
            for net in (fast, slow):
                net.readout_action_vigilance = not net.readout_action_vigilance
            assert torch.equal(fast.q_values([x[0], None, None]), slow.q_values([x[0], None, None]))
        q_fast = fast.q_values([torch.stack((x[0], 1 - x[0]), 1), None, None])
        q_slow = slow.q_values([torch.stack((x[0], 1 - x[0]), 1), None, None])
        assert torch.equal(q_fast, q_slow)  # then read Q of (s, s') at once, then learn s
        fast.q_values([x[0], None, None])  # kept for x[0]: it must not answer after the learn
        assert torch.equal(fast.learn(x, mask), slow.learn(x, mask))
        assert torch.equal(fast.action_winners([x[0], None, None]), slow.action_winners([x[0], None, None]))
        # as a TD step reads s', learns s, then acts on s' where some trials began anew: overlaps
        # kept across the learn (its row recomputed) for some networks, computed for the others
        nxt = torch.where(torch.rand(p["G"], 1, generator=gen) < 0.7, x[0], 1 - x[0])
        assert torch.equal(fast.q_values([nxt, None, None]), slow.q_values([nxt, None, None]))
        assert torch.equal(fast.learn(x, mask), slow.learn(x, mask))
        nxt = torch.where(torch.rand(p["G"], 1, generator=gen) < 0.7, nxt, x[0])
        assert torch.equal(fast.q_values([nxt, None, None]), slow.q_values([nxt, None, None]))
        if t % 7 == 6:  # a write outside learn must invalidate the cache
            for net in (fast, slow):
                net.weights_0[:, 0] = net.weights_0[:, 0] * 0.5
            assert torch.equal(fast.action_winners([x[0], None, None]), slow.action_winners([x[0], None, None]))
        previous = x[0]
        for wf, ws in zip(fast.weights, slow.weights):
            assert torch.equal(wf, ws)
        assert torch.equal(fast.activation([x[0], None, None]), slow.activation([x[0], None, None]))


@settings(max_examples=40, deadline=None)
@given(params)
def test_reading_and_learning_a_subset_of_networks_equals_all(p):
    """``networks=`` (the active agents under turns) reads and learns exactly what a call over
    every network does for those networks, also when subset and full calls share the cache."""
    full, part = make(p), make(p)
    gen = torch.Generator().manual_seed(p["seed"] + 2)
    for t, (x, mask) in enumerate(stream(p)):
        nets = mask.nonzero()[:, 0]
        pick = [xk[nets] for xk in x]
        if t % 4 == 3:  # a full read on the subset network too: its cache then mixes both kinds
            assert torch.equal(part.q_values([x[0], None, None]), full.q_values([x[0], None, None]))
        both = torch.stack((x[0], x[0].roll(1, 0)), 1)
        q_full = full.q_values([both, None, None], upper=True)
        q_part = part.q_values([both[nets], None, None], upper=True, networks=nets)
        assert all(torch.equal(a[nets], b) for a, b in zip(q_full, q_part))
        J = part.action_winners([both[nets], None, None], networks=nets)  # the nodes those values came from
        assert torch.equal(part.weights_2[nets[:, None, None], J, 0], q_part[0])
        if torch.rand((), generator=gen) < 0.5:
            winners = full.learn(x, mask), part.learn(pick, networks=nets)
            assert torch.equal(winners[0][nets], winners[1])
        else:  # and a full learn on both: the subset's cache entries must stay current
            assert torch.equal(full.learn(x, mask), part.learn(x, mask))
        assert torch.equal(full.num_committed, part.num_committed)
        assert torch.equal(full.overwrites, part.overwrites)
        for wf, wp in zip(full.weights, part.weights):
            assert torch.equal(wf, wp)


def test_networks_argument_is_checked():
    import pytest
    net = FusionART((6, 3, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5, num_networks=3)
    x = [torch.full((2, 6), 0.5), None, None]
    for bad in (torch.tensor([0, 3]), torch.tensor([1, 1]), torch.tensor([2, 1]), torch.tensor([-1, 0]),
                torch.tensor([0.0, 1.0]), [0, 1]):
        with pytest.raises(ValueError, match="networks"):
            net.q_values(x, networks=bad)
    with pytest.raises(ValueError, match=r"len\(networks\)=1"):
        net.q_values(x, networks=torch.tensor([2]))
    empty = net.q_values([torch.zeros(0, 6), None, None], networks=torch.zeros(0, dtype=torch.long))
    assert empty.shape == (0, 3)
