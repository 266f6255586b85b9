"""The readout brought up to date after a learn (``FusionART.patch_readout``): reading a query,
learning, then reading the same query again (TD-FALCON's target, learn, next action) gives the
winners, values and upper ends of a readout computed afresh, bit for bit."""
from __future__ import annotations

import itertools

import pytest
import torch

import torchrl_falcon.modules.fusion_art as fusion_art
import torchrl_falcon.modules.fusion_art_since as since
from torchrl_falcon.modules import FusionART

from .test_fusion_art_groups import A, D, few_states


@pytest.fixture(autouse=True)
def patched_from_any_size(monkeypatch):
    monkeypatch.setattr(since, "PATCHED_ABOVE", 0)


def make(beta: float, overwrite: bool, tracking: bool, rho_a: float, G: int) -> FusionART:
    net = FusionART((D, A, 2), 0.001, beta, (0.5, 0.5, 0.0), (0.9, rho_a, 0.5), num_networks=G,
                    initial_capacity=2, match_tracking=tracking, overwrite_on_state_match=overwrite,
                    overwrite_channels=(0, 1) if overwrite else None)
    return net


def grown(seed: int, G: int, learns: int) -> tuple[FusionART, torch.Generator]:
    """A network of ``G`` that learned ``learns`` random states (one-hot actions, Q 0.5)."""
    gen = torch.Generator().manual_seed(seed)
    net = make(1.0, False, False, 0.0, G)
    for _ in range(learns):
        a = torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float()
        net.learn([few_states(gen, G), a, torch.tensor([[0.5, 0.5]]).expand(G, 2)])
    return net, gen


def td_stream(fast: FusionART, slow: FusionART, gen: torch.Generator, G: int, steps: int, fraction: float) -> None:
    """Act on ``s``, read ``s'`` for a target, learn ``(s, a, q)`` under a random mask, read
    ``s'`` again to act: ``s'`` keeps most networks' ``s`` or is new (a reset), sometimes
    with fractional values. Every read and learn of ``fast`` must equal ``slow``'s."""
    x = few_states(gen, G)
    for t in range(steps):
        redraw = torch.rand(G, generator=gen) < (1.0 if t % 5 == 0 else 0.2)
        nxt = torch.where(redraw[:, None], few_states(gen, G, fraction=fraction if t % 3 == 0 else 0.0), x)
        for query in (x, nxt):
            got = [net.q_values([query, None, None], upper=True, winners=True) for net in (fast, slow)]
            assert all(torch.equal(f, s) for f, s in zip(*got, strict=True)), t
        a = torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float()
        q = torch.rand(G, 1, generator=gen).mul(4).round().div(4)  # few values: ties
        mask = torch.rand(G, generator=gen) < 0.85
        learned = [net.learn([x, a, torch.cat((q, 1 - q), -1)], mask) for net in (fast, slow)]
        assert torch.equal(*learned), t
        assert all(torch.equal(wf, ws) for wf, ws in zip(fast.weights, slow.weights, strict=True)), t
        x = nxt


@pytest.mark.parametrize("grouped", [True, False])
def test_patched_readout_reads_what_a_fresh_readout_gives(monkeypatch, grouped):
    """Tie-heavy streams with β 1 and 0.5, overwrites, match tracking and action vigilance,
    the grouped readout on (from any size) and off: the patched path answers most second
    reads, and every answer is the fresh one's."""
    if grouped:
        monkeypatch.setattr(fusion_art, "_GROUPED_ABOVE", 0)
    answered = {"patched": 0, "calls": 0}
    orig = since.patched_winners

    def counting(*args, **kwargs):
        out = orig(*args, **kwargs)
        answered["calls"] += 1
        answered["patched"] += out is not None
        return out

    monkeypatch.setattr(fusion_art, "patched_winners", counting)
    gen = torch.Generator().manual_seed(5)
    for beta, overwrite, tracking, rho_a in itertools.product((1.0, 0.5), (False, True), (False, True), (0.0, 0.9)):
        G = 12
        fast, slow = make(beta, overwrite, tracking, rho_a, G), make(beta, overwrite, tracking, rho_a, G)
        slow.patch_readout = False
        td_stream(fast, slow, gen, G, steps=40, fraction=0.4)
        assert int(fast.num_committed.min()) > 3  # the stream grew networks
    # the second read of s' after each learn, where at most half the networks reset (4 of every 5 steps)
    assert answered["patched"] >= 0.6 * 16 * 40 * 4 / 5 / 2, answered


def test_a_change_besides_the_learn_reads_afresh():
    """Weights edited in place after the learn (another version) or a readout over a subset:
    no patch, and the fresh answer."""
    gen = torch.Generator().manual_seed(2)
    G = 6
    net = make(1.0, False, False, 0.0, G)
    x = few_states(gen, G)
    for _ in range(10):
        a = torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float()
        net.learn([x, a, torch.tensor([[0.5, 0.5]]).expand(G, 2)])
        x = few_states(gen, G)
    key = lambda: net._winners_key(1, 2, None)  # noqa: E731
    net.q_values([x, None, None])
    hit = net._winners_cache
    a = torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float()
    net.learn([x, a, torch.tensor([[0.2, 0.8]]).expand(G, 2)])
    assert since.patched_winners(net, hit, key(), [x, None, None], 1, None) is not None
    with torch.no_grad():
        net.weights_0[0, 0, 0] = 0.0  # an edit the learn did not make (a new in-place version)
    assert since.patched_winners(net, hit, key(), [x, None, None], 1, None) is None
    assert not since.applies(net, x, torch.tensor([0, 2]), None, 1)
    fresh = FusionART((D, A, 2), 0.001, 1.0, (0.5, 0.5, 0.0), (0.9, 0.0, 0.5), num_networks=G)
    fresh.load_state_dict(net.state_dict())
    assert torch.equal(net.action_winners([x, None, None]), fresh.action_winners([x, None, None]))


def test_a_rewritten_winner_is_read_afresh():
    """A network whose winner for some action is the committed node it just rewrote is read
    again: node 0 wins action 0 for ``s`` (a tie with node 1, the lower index), the learn takes
    ``s``'s bit from node 0, and node 1 wins. The other network did not learn: patched."""
    one = lambda *v: torch.tensor([list(v)] * 2, dtype=torch.float32)  # noqa: E731  two networks alike
    net = FusionART((3, 2, 2), 0.001, 1.0, (0.5, 0.5, 0.0), (0.6, 0.0, 0.5), num_networks=2)
    net.learn([one(1, 1, 0), one(1, 0), one(0.9, 0.1)])  # node 0
    net.learn([one(0, 1, 1), one(1, 0), one(0.2, 0.8)])  # node 1 (state match 1/2 < 0.6)
    s = one(0, 1, 0)
    assert net.action_winners([s, None, None])[:, 0].tolist() == [0, 0]
    net.learn([one(1, 0, 0), one(1, 0), one(0.5, 0.5)], torch.tensor([True, False]))  # node 0 -> [1, 0, 0]
    assert net._learned[3].tolist()[0] == 0 and not bool(net._learned[5][0])
    key = net._winners_key(1, 2, None)
    patched = since.patched_winners(net, net._winners_cache, key, [s, None, None], 1, None)
    assert patched is not None and patched[0][:, 0].tolist() == [1, 0]
    net.patch_readout = False
    net._winners_cache = None
    assert torch.equal(patched[0], net.action_winners([s, None, None]))


def test_a_rewritten_winner_whose_value_rose_is_patched(monkeypatch):
    """Node 0 ``[1, 1, 0]`` wins action 0 for ``s = [1, 0, 0]``; the learn of ``[1, 0, 1]``
    takes its second bit, which ``s`` lacks, so its value for ``s`` rises and it still wins.
    No network is read afresh, and the answer is the fresh one's."""
    one = lambda *v: torch.tensor([list(v)] * 2, dtype=torch.float32)  # noqa: E731  two networks alike
    net = FusionART((3, 2, 2), 0.001, 1.0, (0.5, 0.5, 0.0), (0.4, 0.0, 0.5), num_networks=2)
    net.learn([one(1, 1, 0), one(1, 0), one(0.9, 0.1)])  # node 0
    s = one(1, 0, 0)
    assert net.action_winners([s, None, None])[:, 0].tolist() == [0, 0]
    net.learn([one(1, 0, 1), one(1, 0), one(0.5, 0.5)], torch.tensor([True, False]))  # node 0 -> [1, 0, 0]
    assert net._learned[3].tolist()[0] == 0 and bool(net._learned[4][0]) and not bool(net._learned[5][0])
    assert net.weights_0[0, 0].tolist() == [1.0, 0.0, 0.0]
    fresh_reads = []
    orig = net._action_winners_fresh
    monkeypatch.setattr(net, "_action_winners_fresh", lambda *a: fresh_reads.append(a[3]) or orig(*a))
    key = net._winners_key(1, 2, None)
    patched = since.patched_winners(net, net._winners_cache, key, [s, None, None], 1, None)
    assert patched is not None and fresh_reads == []
    monkeypatch.undo()
    net.patch_readout = False
    net._winners_cache = None
    assert torch.equal(patched[0], net.action_winners([s, None, None]))
    assert patched[0][:, 0].tolist() == [0, 0]


def test_a_subset_query_keeps_one_entry_of_every_network(monkeypatch):
    """Under ``patch_readout`` a state query of networks 1 and 3 that partly matches the kept
    query of every network leaves one entry of every network, its overlaps those of a fresh
    computation, and a query of every network on it computes nothing."""
    G = 5
    net, gen = grown(4, G, 6)
    rows = int(net.num_committed.max()) + 1
    x = few_states(gen, G)
    net._state_overlap(x[:, None], rows)
    nets = torch.tensor([1, 3])
    y = torch.stack((x[1], 1.0 - x[3]))  # network 1's query kept, network 3's new
    net._state_overlap(y[:, None], rows, nets)
    entry = net._overlap_cache[0]
    both = x.clone().index_copy_(0, nets, y)
    assert bool(entry.filled.all()) and torch.equal(entry.x, both)
    assert torch.equal(entry.ov, net._overlaps(net.state_channel, both[:, None], rows)[:, 0])
    calls = []
    monkeypatch.setattr(net, "_overlaps", lambda *a, **k: calls.append(a) or None)
    net._state_overlap(both[:, None], rows)
    assert calls == []


def test_below_the_size_the_readout_is_read(monkeypatch):
    """Below ``PATCHED_ABOVE`` networks × rows nothing is patched and no winner values are kept;
    at it, they are."""
    G = 4
    net, gen = grown(3, G, 5)
    x = few_states(gen, G)
    monkeypatch.setattr(since, "PATCHED_ABOVE", G * net._rows() + 1)
    net.q_values([x, None, None])
    assert not since.in_use(net) and net._winners_cache[4] is None
    monkeypatch.setattr(since, "PATCHED_ABOVE", G * net._rows())
    net.q_values([1.0 - x, None, None])
    assert since.in_use(net) and net._winners_cache[4] is not None
