"""A shared check for FusionART speed paths: two networks fed the same random stream agree bit for bit."""
from __future__ import annotations

import torch


def assert_same_on_stream(fast, slow, query, gen, G: int, A: int, cfg, steps: int = 30, odd_every: int = 7) -> None:
    """Feed ``fast`` and ``slow`` (FusionART, state/action/value channels) ``steps`` random
    states from ``query(gen, *lead, fraction=...)`` (every ``odd_every``-th with fractional
    values), each read over all networks and over a random subset, two queries at once and
    one, as ``activation`` with its action, then learned under a random mask: every value,
    upper end, winner, learn, count and weight must be equal (``cfg`` names the case)."""
    for t in range(steps):
        x = query(gen, G, fraction=0.3 if t % odd_every == odd_every - 1 else 0.0)
        q = torch.rand(G, 1, generator=gen)
        a = torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float()
        mask = torch.rand(G, generator=gen) < 0.8
        nets = mask.nonzero()[:, 0]
        two = torch.stack((x, query(gen, G)), 1)
        for net_args in ({}, {"networks": nets}):
            xs = two if not net_args else two[nets]
            got = [net.q_values([xs, None, None], upper=True, winners=True, **net_args) for net in (fast, slow)]
            assert all(torch.equal(f, s) for f, s in zip(*got)), cfg
        got = [net.q_values([x, None, None], winners=True) for net in (fast, slow)]
        assert all(torch.equal(f, s) for f, s in zip(*got)), cfg
        assert torch.equal(*[net.activation([x, a, None]) for net in (fast, slow)]), cfg
        learned = [net.learn([x, a, torch.cat((q, 1 - q), -1)], mask) for net in (fast, slow)]
        assert torch.equal(*learned), cfg
        assert torch.equal(fast.num_committed, slow.num_committed) and torch.equal(fast.overwrites, slow.overwrites)
        assert all(torch.equal(wf, ws) for wf, ws in zip(fast.weights, slow.weights)), cfg
