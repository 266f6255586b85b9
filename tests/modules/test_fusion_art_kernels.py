"""The compiled CPU kernels (fusion_art_kernels) compute what FusionART's torch code computes,
bit for bit: on random streams for every switch the named configs use, a CPU network equals
one that runs the torch code with every cache emptied (growth, subsets, the node cap, several
queries at once, and searches past the first stoppers on seeded networks included)."""
from __future__ import annotations

import pytest
import torch

from torchrl_falcon.modules import FusionART
from torchrl_falcon.modules import fusion_art_kernels as fk

from ._streams import assert_same_on_stream, torch_ops, uncached
from .test_fusion_art_streams import CONFIGS, RAYS, A, binary_query, make, query


@pytest.fixture
def masks_always(monkeypatch):
    """The part masks (fusion_art_masks) serve every query they can, however many nodes pass."""
    monkeypatch.setattr(fk.masks_, "SPARSE", 0)


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("stream", [query, binary_query])
def test_kernels_equal_the_torch_code_on_random_streams(name, stream, masks_always):
    G = 6
    gen = torch.Generator().manual_seed(3)
    compiled, plain = make(CONFIGS[name], G), uncached(make(CONFIGS[name], G))
    assert compiled._compiled() and not plain._compiled()
    assert_same_on_stream(compiled, plain, stream, gen, G, A, name, steps=25)
    assert int(compiled.num_committed.max()) > 2  # grown past the initial capacity
    if CONFIGS[name].get("max_nodes"):
        assert int(compiled.num_committed.max()) == CONFIGS[name]["max_nodes"]  # at the cap, skipping


def test_the_node_cap_raises_before_any_write():
    net = FusionART((2, 2, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.9, num_networks=2, max_nodes=1)
    assert net._compiled()
    v = torch.tensor([[0.5, 0.5], [0.5, 0.5]])
    x = [torch.tensor([[1.0, 0.0], [1.0, 0.0]]), torch.tensor([[1.0, 0.0], [0.0, 1.0]]), v]
    net.learn(x)
    before = [w.clone() for w in net.weights]
    with pytest.raises(RuntimeError, match="max_nodes=1"):
        net.learn([x[0], x[1].flip(-1), v])
    assert net.num_committed.tolist() == [1, 1]
    assert all(torch.equal(a, b) for a, b in zip(before, net.weights))


def test_only_three_channel_float32_networks_on_the_cpu_run_compiled():
    assert FusionART((2, 2, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5)._compiled()
    assert not FusionART((2, 2), 0.1, 1.0, (0.5, 0.5), 0.5)._compiled()
    assert not FusionART((2, 2, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5, dtype=torch.float64)._compiled()
    assert not torch_ops(FusionART((2, 2, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5))._compiled()


def test_a_compiled_learn_renews_the_caches_keyed_on_the_weights():
    """The kernels write through numpy, which leaves a tensor's version alone: the learn bumps
    it, so a torch read after it (activation) and a cached readout see the new weights."""
    net = FusionART((2, 2, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.9)
    x = torch.tensor([[1.0, 0.0]])
    assert net.action_winners([x, None, None]).tolist() == [[0, 0]]  # kept for this state
    net.learn([x, torch.tensor([[1.0, 0.0]]), torch.tensor([[0.25, 0.75]])])
    assert net.action_winners([x, None, None]).tolist() == [[0, 1]]  # node 0 holds action 0 now
    assert net.activation([x, None, None]).shape == (1, 2)
    assert torch.equal(net.activation([x, None, None]), torch_ops(net).activation([x, None, None]))


def test_a_query_that_requires_grad_reads_as_any_other():
    net = FusionART((2, 2, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5)
    x = torch.tensor([[1.0, 0.0]], requires_grad=True)
    net.learn([x, torch.tensor([[1.0, 0.0]]), torch.tensor([[0.25, 0.75]])])
    assert net.q_values([x, None, None]).tolist() == [[0.25, 1.0]]


def seeded(net: FusionART, nodes: int, seed: int, states=lambda gen, *lead: query(gen, *lead, fraction=0.3)):
    """``net`` with ``nodes`` committed random templates per network (states of ``states``,
    :func:`query` by default, random actions and values), as a network that has learned for a
    while holds."""
    gen = torch.Generator().manual_seed(seed)
    G = net.num_networks
    q = torch.rand(G, nodes, generator=gen)
    templates = (states(gen, G, nodes),
                 torch.nn.functional.one_hot(torch.randint(0, A, (G, nodes), generator=gen), A).float(),
                 torch.stack((q, 1 - q), -1))
    net._ensure_capacity(nodes + 2)
    with torch.no_grad():
        for k, t in enumerate(templates):
            getattr(net, f"weights_{k}")[:, :nodes] = t
    net.num_committed.fill_(nodes)
    return net


@pytest.mark.parametrize("name", ["lab", "best"])
def test_long_searches_equal_the_torch_code(name):
    """Networks seeded with many random templates: match tracking blocks stopper after stopper,
    so the search goes past its first stoppers to the sorted ones."""
    G = 4
    gen = torch.Generator().manual_seed(11)
    compiled, plain = seeded(make(CONFIGS[name], G), 60, 5), uncached(seeded(make(CONFIGS[name], G), 60, 5))
    assert_same_on_stream(compiled, plain, query, gen, G, A, name, steps=40)


def test_the_action_lists_follow_every_write():
    """Under the readout's action vigilance the readout scores only each action's list of nodes
    (fusion_art_lists), which the learn kernel keeps as it writes. With graded actions and slow
    learning (β 0.5) nodes leave lists and join others; every readout still equals the torch
    code's, and the kept lists those built afresh."""
    cfg = dict(alpha=0.1, beta=0.5, rho=(0.6, 0.3, 0.5), readout_action_vigilance=True, part_vigilance=RAYS[:2],
               readout_part_fallback=True, readout_fallback_keep=((0,),) * A)
    G = 5
    gen = torch.Generator().manual_seed(4)
    compiled, plain = make(cfg, G), uncached(make(cfg, G))
    changed = False
    for t in range(60):
        x, a, q = query(gen, G), torch.rand(G, A, generator=gen), torch.rand(G, 1, generator=gen)
        before = compiled.weights_1 >= 0.3  # [G, capacity, A]: the lists each node is in
        n = compiled.num_committed.clone()
        assert torch.equal(*[net.learn([x, a, torch.cat((q, 1 - q), -1)]) for net in (compiled, plain)])
        after = (compiled.weights_1 >= 0.3)[:, :before.shape[1]]
        changed |= bool((after != before).any(-1)[torch.arange(before.shape[1]) < n[:, None]].any())
        y = query(gen, G)
        got = [net.q_values([y, None, None], upper=True, winners=True) for net in (compiled, plain)]
        assert all(torch.equal(f, s) for f, s in zip(*got)), t
    assert changed  # a committed node joined or left a list
    arrays = fk._arrays(compiled)[2]
    lists, count = arrays[12], arrays[13]
    fresh_lists, fresh_count = lists.copy(), count.copy()
    fk.lists_.build(arrays[7], arrays[9], arrays[14], fresh_lists, fresh_count)
    assert (count == fresh_count).all() and count.sum() > 0
    for g in range(G):
        for b in range(A):
            assert (lists[g, b, :count[g, b]] == fresh_lists[g, b, :count[g, b]]).all()


def test_the_action_lists_at_the_node_cap():
    """At the node cap (``on_full="skip"``) the uncommitted node drops out of every action's
    readout, lists or not: the same winners as the torch code."""
    cfg = dict(alpha=0.1, rho=(0.8, 0.6, 0.5), readout_action_vigilance=True, max_nodes=7, on_full="skip",
               part_vigilance=RAYS[:2], readout_part_fallback=True, readout_fallback_keep=((0,),) * A)
    G = 6
    gen = torch.Generator().manual_seed(9)
    compiled, plain = make(cfg, G), uncached(make(cfg, G))
    assert_same_on_stream(compiled, plain, query, gen, G, A, "cap", steps=30)
    assert int(compiled.num_committed.min()) == 7  # every network at the cap


def near_one(gen, *lead):
    """States of :func:`binary_query` whose 1s are, at random, 1, the largest float32 below 1 (a
    part of several dims then rounds its match up to 1) or ``1 - 2^-11`` (its match stays below 1)."""
    x = binary_query(gen, *lead)
    r = torch.rand(x.shape, generator=gen)
    x = torch.where((x == 1) & (r < 0.2), torch.tensor(1 - 2.0 ** -24), x)
    return torch.where((x == 1) & (r > 0.9), torch.tensor(1 - 2.0 ** -11), x)


@pytest.mark.parametrize("beta", [1.0, 0.5])
@pytest.mark.parametrize("sparse", [0, 64])
def test_the_part_masks_on_templates_near_one(beta, sparse, monkeypatch):
    """Under part vigilances of 1 the kernels score only the nodes whose part masks
    (fusion_art_masks) cover a 0/1 query's (where few enough do: every query, or those at
    most one node in 64 passes, the rest scanned in full). Templates a float32 step below 1
    pass a part of several dims and fail one of one; those further below fail both: every
    readout and learn still equals the torch code's, and the kept masks equal masks built
    afresh."""
    monkeypatch.setattr(fk.masks_, "SPARSE", sparse)
    cfg = dict(CONFIGS["exact"], beta=beta)
    G = 5
    gen = torch.Generator().manual_seed(2)
    compiled, plain = seeded(make(cfg, G), 80, 3, near_one), uncached(seeded(make(cfg, G), 80, 3, near_one))
    assert_same_on_stream(compiled, plain, binary_query, gen, G, A, f"near one, beta {beta}", steps=30)
    arrays = fk._arrays(compiled)[2]
    masks, dims = arrays[15], arrays[16]
    assert masks.shape[:2] == compiled.weights_0.shape[:2] and dims.tolist()[:2] == [0, 5]
    fresh = masks.copy()
    fk.masks_.build(arrays[0], dims, fresh)
    assert (masks == fresh).all()


def test_the_kernels_read_the_part_masks(masks_always):
    """With every committed node's mask cleared, a readout of a learned state reads the
    uncommitted node for every action and a learn commits a new node: the masks decide which
    nodes the kernels score."""
    G = 3
    gen = torch.Generator().manual_seed(5)
    net = make(CONFIGS["exact"], G)
    x = binary_query(gen, G)
    a = torch.nn.functional.one_hot(torch.arange(G) % A, A).float()
    v = torch.tensor([[0.75, 0.25]]).expand(G, 2)
    net.learn([x, a, v])
    assert net.learn([x, a, v]).tolist() == [0] * G  # the node of x resonates again
    J = net.q_values([x, None, None], winners=True)[-1]
    assert (J[torch.arange(G), torch.arange(G) % A] == 0).all()
    fk._arrays(net)[2][15][:, 0] = 0  # node 0 can pass no part now
    net._winners = None  # the readout's cache of its last winners
    J = net.q_values([x, None, None], winners=True)[-1]
    assert (J == 1).all()  # the uncommitted node
    assert net.learn([x, a, v]).tolist() == [1] * G
