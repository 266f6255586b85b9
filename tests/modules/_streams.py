"""Shared checks for FusionART's caches: a network fed a random stream agrees bit for bit with
one whose caches are emptied before every call and whose search sorts every candidate."""
from __future__ import annotations

import torch

from torchrl_falcon.modules import FusionART


def torch_ops(net: FusionART) -> FusionART:
    """``net`` running its torch code on the CPU too, instead of the compiled kernels."""
    net._compiled = lambda: False
    return net


def uncached(net: FusionART) -> FusionART:
    """``net`` on its torch code with every cache emptied before each read or learn, and a
    search that sorts all candidates."""
    torch_ops(net)
    net.search_steps = 0

    def fresh(method):
        def call(*args, **kwargs):
            net._norm_cache, net._binary, net._winners, net._part_cache = {}, {}, None, []
            net._overlaps.entries, net._overlaps.dims_first = [], None
            net._part_w = net._terms_a = None
            return method(*args, **kwargs)
        return call

    for name in ("q_values", "learn", "activation", "action_winners"):
        setattr(net, name, fresh(getattr(net, name)))
    return net


def assert_same_on_stream(fast, slow, query, gen, G: int, A: int, cfg, steps: int = 30, odd_every: int = 7) -> None:
    """Feed ``fast`` and ``slow`` (FusionART, state/action/value channels) ``steps`` random
    states from ``query(gen, *lead, fraction=...)`` (every ``odd_every``-th with fractional
    values), each read over all networks and over a random subset, two queries at once and
    one, as ``activation`` with its action, then learned under a random mask (or by a subset)
    and the next state read again (read before, as a TD target); states often repeat. Every value,
    upper end, winner, learn, count and weight must be equal (``cfg`` names the case)."""
    x = query(gen, G)
    for t in range(steps):
        new = query(gen, G, fraction=0.3 if t % odd_every == odd_every - 1 else 0.0)
        nxt = torch.where(torch.rand(G, 1, generator=gen) < (0.4 if t % 2 else 1.0), new, x)  # often the same state
        q = torch.rand(G, 1, generator=gen)
        a = torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float()
        mask = torch.rand(G, generator=gen) < 0.8
        nets = mask.nonzero()[:, 0]
        two = torch.stack((x, nxt), 1)  # s and s', read before s is learned (a TD target)
        for net_args in ({}, {"networks": nets}):
            xs = two if not net_args else two[nets]
            got = [net.q_values([xs, None, None], upper=True, winners=True, **net_args) for net in (fast, slow)]
            assert all(torch.equal(f, s) for f, s in zip(*got)), cfg
        got = [net.q_values([x, None, None], winners=True) for net in (fast, slow)]
        assert all(torch.equal(f, s) for f, s in zip(*got)), cfg
        assert torch.equal(*[net.activation([x, a, None]) for net in (fast, slow)]), cfg
        got = [net.q_values([nxt, None, None], winners=True) for net in (fast, slow)]  # s' alone, as a TD target
        assert all(torch.equal(f, s) for f, s in zip(*got)), cfg
        if t % 2:  # learn a subset of the networks, as under move_order="turns"
            learned = [net.learn([x[nets], a[nets], torch.cat((q, 1 - q), -1)[nets]], networks=nets)
                       for net in (fast, slow)]
        else:
            learned = [net.learn([x, a, torch.cat((q, 1 - q), -1)], mask) for net in (fast, slow)]
        assert torch.equal(*learned), cfg
        assert torch.equal(fast.num_committed, slow.num_committed) and torch.equal(fast.overwrites, slow.overwrites)
        assert all(torch.equal(wf, ws) for wf, ws in zip(fast.weights, slow.weights)), cfg
        nxt = torch.where(torch.rand(G, 1, generator=gen) < 0.25, query(gen, G), nxt)  # some networks reset
        got = [net.q_values([nxt, None, None], upper=True, winners=True) for net in (fast, slow)]  # s' after the learn
        assert all(torch.equal(f, s) for f, s in zip(*got)), cfg
        x = nxt
