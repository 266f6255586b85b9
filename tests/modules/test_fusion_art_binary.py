"""Binary overlaps as one matrix product (``FusionART.binary_matmul``): where the query and a
channel's templates are all 0 or 1, the product gives exactly the ``min``-then-``sum`` values,
so reads, learns and weights are those of the plain computation."""
from __future__ import annotations

import torch

from torchrl_falcon.modules import FusionART
from torchrl_falcon.modules.fusion_art import _COPY_SUBSET_BELOW, _overlap, _weights_key

from ._streams import assert_same_on_stream

D, A = 14, 4
PARTS = [((0, 4), 1.0), ((1, 5), 1.0), (tuple(range(8, 12)), 1.0)]  # two sonar pairs, a bearing


def binary_query(gen, *lead, fraction=0.0):
    """States of 0/1 values: sonar pairs (bit, complement), a one-hot bearing, free bits; with
    ``fraction`` some values made fractional (the product then does not apply)."""
    x = torch.zeros(*lead, D)
    bit = torch.rand(*lead, 4, generator=gen) < 0.5
    x[..., :4], x[..., 4:8] = bit.float(), (~bit).float()
    x[..., 8:12] = torch.nn.functional.one_hot(torch.randint(0, 4, lead, generator=gen), 4).float()
    x[..., 12:] = (torch.rand(*lead, 2, generator=gen) < 0.5).float()
    if fraction:
        x = torch.where(torch.rand(x.shape, generator=gen) < fraction, torch.rand(x.shape, generator=gen), x)
    return x


def make(cfg: dict, G: int) -> FusionART:
    parts = dict(part_vigilance=PARTS, readout_part_fallback=True, readout_fallback_keep=[(2,)] * A) \
        if cfg["parts"] else {}
    return FusionART((D, A, 2), 0.1, cfg["beta"], (0.4, 0.4, 0.2), (cfg["rho"], 0.9, 0.5), num_networks=G,
                     initial_capacity=2, readout_action_vigilance=cfg["rav"], readout_vigilance=cfg["vigilance"],
                     match_tracking=cfg["tracking"], overwrite_on_state_match=cfg["overwrite"],
                     learning_rule=cfg["rule"], **parts)


def test_binary_overlaps_read_and_learn_what_min_then_sum_gives():
    """Random binary streams, plain and with part vigilance (where the part index reads rows),
    with β 0.5 (templates turn fractional and the product stops applying), fractional queries,
    subsets of networks, two queries at once, match tracking and the overwrite rule: a network
    with ``binary_matmul`` and one without agree bit for bit, and the product is used."""
    gen = torch.Generator().manual_seed(0)
    used = 0
    for c in range(16):
        flip = lambda p=0.5: bool(torch.rand((), generator=gen) < p)  # noqa: E731
        cfg = dict(beta=0.5 if c % 6 == 5 else 1.0, rho=float(torch.rand((), generator=gen)) * 0.95,
                   parts=flip(), rav=flip(0.7), vigilance=flip(0.3), tracking=flip(0.2), overwrite=flip(0.2),
                   rule=("fuzzy_and", "fuzzy_and", "replace" if flip() else "fuzzy_and"))
        G = int(torch.randint(1, 5, (1,), generator=gen))
        fast, slow = make(cfg, G), make(cfg, G)
        slow.binary_matmul = False
        inner = fast._multiplies

        def counted(k, x, inner=inner):
            nonlocal used
            out = inner(k, x)
            used += out
            return out

        fast._multiplies = counted
        assert_same_on_stream(fast, slow, binary_query, gen, G, A, cfg, odd_every=9)
        if cfg["beta"] < 1.0 and int(fast.num_committed.max()) > 1:
            assert not fast._binary_weights(0)  # fractional templates: the product no longer applies
    assert used > 1000, used


def test_the_product_equals_min_then_sum_on_large_binary_inputs():
    """At 300 dims and 2,000 nodes, binary queries and templates: the same values, every one, over
    all networks, a subset (read in place, or copied out at 60 nodes), most networks (every
    network's product), from a start row, on each query's own rows, and for sparse queries as
    sums of template rows."""
    gen = torch.Generator().manual_seed(1)
    G = 20
    net = FusionART((300, 3), 0.1, 1.0, (0.5, 0.5), 0.5, num_networks=G, initial_capacity=2000)
    net.weights_0.copy_((torch.rand(G, 2000, 300, generator=gen) < 0.4).float())
    x = (torch.rand(G, 5, 300, generator=gen) < 0.5).float()
    ref = _overlap(x, net.weights_0)
    assert torch.equal(net._overlaps(0, x, 2000), ref)
    assert torch.equal(net._overlaps(0, x, 1500, start=700), ref[:, :, 700:1500])
    assert 300 * 60 <= _COPY_SUBSET_BELOW < 300 * 1200  # 60 nodes: the subset's templates copied out
    for rows in (1200, 60):
        for nets in (torch.tensor([3, 17]), torch.arange(1, 10), torch.arange(1, 20)):  # in place, then all
            assert torch.equal(net._overlaps(0, x[nets], rows, nets), ref[nets, :, :rows])
    rows = net.weights_0[:, None, :700].expand(-1, 5, -1, -1)
    assert torch.equal(net._row_overlaps(0, x, rows), ref[..., :700])
    # sparse queries (30 ones in 300, some none): sums of template rows, all networks and subsets
    sparse = torch.zeros(G, 5, 300)
    sparse.scatter_(2, torch.randint(0, 300, (G, 5, 30), generator=gen), 1.0)
    sparse[4, 2] = 0.0
    ref = _overlap(sparse, net.weights_0)
    for nets, n in ((None, 2000), (None, 1200), (torch.tensor([3, 17]), 1900), (torch.arange(1, 20), 2000)):
        query = sparse if nets is None else sparse[nets]
        want = ref[:, :, :n] if nets is None else ref[nets, :, :n]
        assert net._bag_overlaps(net._weights_t(0, n), query, n, nets) is not None
        assert torch.equal(net._overlaps(0, query, n, nets), want)
    net.bag_overlaps = False
    assert torch.equal(net._overlaps(0, sparse, 2000), ref)
    assert net._bag_overlaps(net._weights_t(0, 2000), sparse, 2000, None) is None


def test_learn_keeps_the_dims_first_templates_current():
    """Learns write their column into the cached dims-first templates (re-keyed, not rebuilt),
    full and subset alike, and the cache then equals a fresh transposition."""
    gen = torch.Generator().manual_seed(2)
    G = 4
    net = FusionART((D, A, 2), 0.1, 1.0, (0.4, 0.4, 0.2), (0.6, 0.9, 0.5), num_networks=G, initial_capacity=64)
    for step in range(30):
        x = binary_query(gen, G)
        q = torch.rand(G, 1, generator=gen)
        inputs = [x, torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float(),
                  torch.cat((q, 1 - q), -1)]
        net.q_values([x, None, None])  # builds the cache (binary state queries and templates)
        cached = net._dims_first_cache[0][1]
        if step % 3 == 2:
            nets = torch.tensor([1, 3])
            net.learn([t[nets] for t in inputs], networks=nets)
        else:
            net.learn(inputs)
        key, t = net._dims_first_cache[0]
        assert t is cached and key == _weights_key(net.weights_0)
        assert torch.equal(t, net.weights_0.transpose(1, 2))
    assert int(net.num_committed.min()) > 3
    # at a large capacity the copy holds the nodes read and 1,024-2,047 more, kept while wide enough
    wide = FusionART((D, A), 0.1, 1.0, (0.5, 0.5), 0.5, num_networks=2, initial_capacity=8192)
    wide.weights_0.copy_((torch.rand(2, 8192, D, generator=gen) < 0.5).float())
    for rows, width in ((1, 2048), (2048, 2048), (2049, 4096), (4097, 6144), (7000, 8192)):
        t = wide._weights_t(0, rows)
        assert t.shape == (2, D, width) and torch.equal(t, wide.weights_0[:, :width].transpose(1, 2)), rows


def test_the_binary_answer_follows_the_weights():
    """Learns keep the cached answer keyed to the weights (no rebuild); a learn of a fractional
    row, or a write from outside, changes it."""
    net = FusionART((4, 2), 0.1, (0.5, 1.0), (0.5, 0.5), 0.5, num_networks=2)
    x = [torch.tensor([[1.0, 0.0, 0.0, 1.0]] * 2), torch.eye(2)]
    assert net._binary_weights(0)
    net.learn(x)  # new nodes learn with β = 1: still 0/1
    assert net._binary_cache[0] == (_weights_key(net.weights_0), True)
    net.learn([torch.tensor([[1.0, 0.0, 0.0, 0.0]] * 2), torch.eye(2)])  # β 0.5 on the committed node: a 0.5
    assert net._binary_cache[0] == (_weights_key(net.weights_0), False) and not net._binary_weights(0)
    net.weights_0.copy_(net.weights_0.round())  # a write from outside: checked again
    assert net._binary_weights(0)

