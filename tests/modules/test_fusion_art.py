"""FusionART: equations (1)-(5) by hand, paper mode against a per-network loop, the switches."""
from __future__ import annotations

import pytest
import torch

from torchrl_falcon.modules import FusionART
from torchrl_falcon.modules import fusion_art_readout as readouts
from torchrl_falcon.modules.fusion_art_readout import total

T = torch.tensor


def cc(*s):
    """Complement-code a state vector."""
    s = T([list(s)])
    return torch.cat((s, 1 - s), -1)


def two_channel_net(**kw):
    args = dict(alpha=0.1, beta=1.0, gamma=(0.5, 0.5), rho=(0.5, 0.5), num_networks=1)
    args.update(kw)
    return FusionART((4, 2), **args)


# ---------------------------------------------------------------------- hand-computed eqs (1)-(5)
def test_hand_computed_choice_match_learning():
    net = two_channel_net()
    a0, a1 = T([[1.0, 0.0]]), T([[0.0, 1.0]])
    # first input: the uncommitted node (row 0) wins and becomes committed with w = x (β = 1).
    assert net.learn([cc(0.2, 0.6), a0]).tolist() == [0]
    assert net.num_committed.tolist() == [1]
    torch.testing.assert_close(net.weights[0][0, 0], cc(0.2, 0.6)[0])
    x2 = [cc(0.3, 0.6), a0]
    # eq (1): node 0: 0.5 * 1.9 / (0.1 + 2.0) + 0.5 * 1 / (0.1 + 1); uncommitted: 0.5 * 2/4.1 + 0.5 * 1/2.1
    expected = T([[0.5 * 1.9 / 2.1 + 0.5 / 1.1, 0.5 * 2.0 / 4.1 + 0.5 * 1.0 / 2.1]])
    torch.testing.assert_close(net.activation(x2), expected)
    # eq (4): m_state = 1.9 / 2, m_action = 1, uncommitted matches 1.
    m_state, m_action = net.match(x2)
    torch.testing.assert_close(m_state, T([[0.95, 1.0]]))
    torch.testing.assert_close(m_action, T([[1.0, 1.0]]))
    assert net.predict(x2).tolist() == [0]  # eq (2)
    # eq (5) with β = 1: w <- x ∧ w.
    assert net.learn(x2).tolist() == [0]
    torch.testing.assert_close(net.weights[0][0, 0], T([0.2, 0.6, 0.7, 0.4]))
    assert net.num_committed.tolist() == [1]
    # a different action: node 0's action term is 0, so T_0 = 0.5 * 1.9/2.0 = 0.475 < T_u = 0.482.
    assert net.learn([cc(0.2, 0.6), a1]).tolist() == [1]
    assert net.num_committed.tolist() == [2]
    # reset and search: node 0 ranks first (T = 0.6545) but m_state = 0.8 / 2 = 0.4 < 0.5.
    x4 = [cc(0.9, 0.1), a0]
    torch.testing.assert_close(net.activation(x4)[0, 0], T(0.5 * 0.8 / 2.0 + 0.5 / 1.1))
    assert net.learn(x4).tolist() == [2]
    assert net.num_committed.tolist() == [3]
    # eq (3): readout x ∧ w_J; a channel presented as N reads the template itself.
    torch.testing.assert_close(net.readout(T([0]), 0), T([[0.2, 0.6, 0.7, 0.4]]))
    torch.testing.assert_close(net.readout(T([0]), 0, [cc(0.5, 0.5), None]), T([[0.2, 0.5, 0.5, 0.4]]))


def test_slow_learning_rule():
    net = two_channel_net(beta=(0.5, 0.5))
    a0 = T([[1.0, 0.0]])
    net.learn([cc(0.2, 0.6), a0])  # uncommitted node: β = 1 regardless
    torch.testing.assert_close(net.weights[0][0, 0], cc(0.2, 0.6)[0])
    net.learn([cc(0.3, 0.6), a0])  # 0.5 * w + 0.5 * (x ∧ w)
    torch.testing.assert_close(net.weights[0][0, 0], T([0.2, 0.6, 0.75, 0.4]))


def test_replace_learning_rule_raises_a_value():
    """Fuzzy AND (eq. 5, β = 1) can only lower a complement-coded value; "replace" stores it."""
    q = lambda v: T([[v, 1 - v]])  # noqa: E731
    for rule, expected in (("fuzzy_and", [0.2, 0.4]), (("fuzzy_and", "replace"), [0.6, 0.4])):
        net = FusionART((4, 2), alpha=0.1, beta=1.0, gamma=(1.0, 0.0), rho=(0.5, 0.5), learning_rule=rule)
        net.learn([cc(0.2, 0.6), q(0.2)])
        assert net.learn([cc(0.2, 0.6), q(0.6)]).tolist() == [0]  # resonates: |0.6 - 0.2| <= 0.5
        torch.testing.assert_close(net.weights[1][0, 0], T(expected))
        torch.testing.assert_close(net.weights[0][0, 0], cc(0.2, 0.6)[0])  # the state channel: eq. (5) alike


def test_readout_vigilance_reads_a_foreign_winner_as_uncommitted():
    """Without the switch an action's Q comes from its node of highest choice, whatever its
    state match; with it, a winner that fails the state vigilance reads as uncommitted."""
    x1, x2 = torch.tensor([[1.0, 0.0, 1.0, 0.0]]), torch.tensor([[0.0, 1.0, 1.0, 0.0]])  # match 1/2
    out = {}
    for flag in (False, True):
        net = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.9, 0.5, 0.0), uncommitted_value=0.0,
                        readout_vigilance=flag)
        net.learn([x1, torch.tensor([[1.0, 0.0]]), torch.tensor([[0.7, 0.3]])])
        out[flag] = (net.q_values([x1, None, None]), net.q_values([x2, None, None]),
                     net.action_winners([x2, None, None]), net.q_values([torch.stack((x1, x2), 1), None, None]))
    torch.testing.assert_close(out[False][0], out[True][0])  # the node's own state: same reads
    assert out[False][0][0, 0].item() == pytest.approx(0.7)
    assert out[False][1][0, 0].item() == pytest.approx(0.7)  # another state still reads the node
    assert out[True][1].tolist() == [[0.0, 0.0]] and out[True][2].tolist() == [[1, 1]]  # the uncommitted node
    torch.testing.assert_close(out[True][3][:, 1], out[True][1])  # [G, M, D] queries alike
    torch.testing.assert_close(out[True][3][:, 0], out[True][0])
    with pytest.raises(ValueError, match="readout_vigilance"):
        FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, readout_vigilance=1)


def test_part_vigilance_resets_a_node_that_differs_on_the_part():
    """The whole state matches at 0.5, but the part (feature ``a``, dims 0 and 2 of ``cc(a, b)``)
    differs entirely: with a 0.9 vigilance on the part the input gets a node of its own; a
    close ``a`` resonates."""
    a0, q = T([[1.0, 0.0]]), T([[0.5, 0.5]])
    counts = {}
    for parts in ((), (((0, 2), 0.9),)):
        net = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.5, 0.5, 0.0), part_vigilance=parts)
        net.learn([cc(1.0, 0.5), a0, q])
        counts[parts] = [net.learn([cc(0.0, 0.5), a0, q]).item(), net.learn([cc(0.95, 0.5), a0, q]).item()]
    assert counts[()] == [0, 0]  # one node absorbs all three
    assert counts[(((0, 2), 0.9),)] == [1, 0]  # a new node for a = 0; a = 0.95 resonates with node 0
    # under match tracking a failed part raises the state vigilance like any failed test
    net = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.5, 0.5, 0.0), match_tracking=True,
                    part_vigilance=(((0, 2), 0.9),))
    net.learn([cc(1.0, 0.5), a0, q])
    assert net.learn([cc(0.0, 0.5), a0, q]).item() == 1


@pytest.mark.parametrize("layout", ["mixed", "equal_sizes", "runs"])
def test_part_matches_equal_a_separate_min_and_sum_per_part(layout):
    """The parts' matches, computed from one gather of their dims, equal eq. (4) on each part
    alone, bit for bit: parts of 1 to 10 dims, a dim in two parts, runs of pairs between
    larger parts, one or several queries, all networks or a subset."""
    torch.manual_seed(0)
    D, G = 30, 7
    if layout == "equal_sizes":  # as name[*] gives: one complement-coded pair per part
        parts = tuple(((i, i + 10), 0.6) for i in range(5)) + (((2, 25), 0.5),)
    elif layout == "runs":  # as the minefield's rays: pairs, then an 8-dim part, a pair, a 3-dim part
        parts = tuple(((i, i + 5), 0.6) for i in range(4)) + ((tuple(range(12, 20)), 0.9), ((20, 21), 0.9),
                                                              ((22, 23, 24), 0.5))
    else:
        parts = ((tuple(range(10)), 0.5), ((3, 17), 0.6), (tuple(range(12, 29, 2)), 0.7), ((5,), 0.9))
    net = FusionART((D, 5, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.2, num_networks=G, part_vigilance=parts)
    for _ in range(200):
        q = torch.rand(G, 1)
        net.learn([torch.rand(G, D), torch.nn.functional.one_hot(torch.randint(5, (G,)), 5).float(),
                   torch.cat((q, 1 - q), -1)])
    assert int(net.num_committed.min()) > 50
    x1 = torch.rand(G, D)
    for step in range(3):  # the same query again, and after a learn that changes the weights (kept matches go)
        rows = int(net.num_committed.max()) + 1
        for nets in (None, T([1, 4, 5])):
            xs = x1 if nets is None else x1[nets]
            got, want = readouts.part_matches(net, xs, rows, nets), readouts._fresh_matches(net, xs[:, None], rows, nets)
            assert all(torch.equal(g, w[:, 0]) for g, w in zip(got, want))
        q = torch.rand(G, 1)
        net.learn([x1 if step else torch.rand(G, D), torch.nn.functional.one_hot(torch.randint(5, (G,)), 5).float(),
                   torch.cat((q, 1 - q), -1)])
    rows = int(net.num_committed.max()) + 1
    for x in (torch.rand(G, D), torch.rand(G, 3, D), torch.stack((x1, torch.rand(G, D)), 1)):
        for nets in (None, T([1, 4, 5])):
            xs = x if nets is None else x[nets]
            w = net.weights_0[:, :rows] if nets is None else net.weights_0[nets, :rows]
            xv = xs if xs.ndim == 3 else xs[:, None]
            for (dims, _), got in zip(parts, readouts.part_matches(net, xs, rows, nets)):
                idx = T(dims)
                xp, wp = xv[..., idx], w[..., idx]
                want = total(torch.minimum(xp[:, :, None], wp[:, None])) / total(xp, keepdim=True)
                assert torch.equal(got, want if xs.ndim == 3 else want[:, 0])


def test_part_matches_of_one_hot_parts_are_gathered_with_the_same_values():
    """Where every part of a query holds at most one 1 and zeros elsewhere (the pursuit
    state's sonar pairs, bearing and distance), the matches come from one gather of the
    templates. They equal the ``min``-then-``sum`` of eq. (4) on each part bit for bit, on fractional templates too (β < 1), for one or several queries, all networks
    or a subset, empty parts included. A query with two 1s in a part, or a fraction, is
    computed the ordinary way."""

    gen = torch.Generator().manual_seed(0)
    G, D = 6, 21
    parts = tuple(((i, i + 8), 1.0) for i in range(8)) + ((tuple(range(16, 20)), 0.9),)

    def query(*lead):  # each sonar pair: its bit, its complement or neither; the 4-dim part one-hot or empty
        x = torch.zeros(*lead, D)
        pick = torch.randint(0, 3, (*lead, 8), generator=gen)
        x[..., :8] = (pick == 0).float()
        x[..., 8:16] = (pick == 1).float()
        hot = torch.randint(0, 5, lead, generator=gen)
        x[..., 16:20] = torch.nn.functional.one_hot(hot, 5)[..., :4].float()
        x[..., 20] = torch.rand(lead, generator=gen)  # a dim in no part may hold anything
        return x

    net = FusionART((D, 5, 2), 0.1, 0.5, (0.5, 0.5, 0.0), 0.2, num_networks=G, part_vigilance=parts)
    for t in range(150):
        q = torch.rand(G, 1, generator=gen)
        x = query(G) if t % 2 else torch.rand(G, D, generator=gen)
        net.learn([x, torch.nn.functional.one_hot(torch.randint(5, (G,), generator=gen), 5).float(),
                   torch.cat((q, 1 - q), -1)])
    w = net.weights_0[:, :int(net.num_committed.max()) + 1]
    assert bool(((w > 0) & (w < 1)).any())  # fractional templates
    rows = int(net.num_committed.max()) + 1
    union, slices = net._part_layout
    for M in (1, 3):
        xv = query(G, M)
        xv[0, 0, :16] = 0.0  # every sonar part of one query empty
        for nets in (None, T([0, 2, 5])):
            xs = xv if nets is None else xv[nets]
            assert readouts.onehot_parts(xs.index_select(-1, union), slices) is not None
            fast = readouts._fresh_matches(net, xs, rows, nets)
            w = net.weights_0[:, :rows] if nets is None else net.weights_0[nets, :rows]
            slow = []
            for dims, _ in parts:
                xp, wp = xs[..., T(dims)], w[..., T(dims)]
                norm = total(xp, keepdim=True)
                ov = total(torch.minimum(xp[:, :, None], wp[:, None]))
                slow.append(torch.where(norm > 0, ov / norm.clamp_min(1e-30), 1.0))
            assert len(fast) == len(slow) == len(parts)
            assert all(torch.equal(f, s) for f, s in zip(fast, slow))
    twice, fraction = query(G, 1), query(G, 1)
    twice[..., 16:18] = 1.0
    fraction[..., 3] = 0.5
    for x in (twice, fraction):
        assert readouts.onehot_parts(x.index_select(-1, union), slices) is None


def test_part_vigilance_reads_the_best_node_that_passes_the_parts():
    """The node of highest choice fails the part for the query; the readout takes the next
    node that passes (the uncommitted one if none does), from the same weights."""
    a0 = T([[1.0, 0.0]])
    parts = (((0, 2), 0.9),)
    net = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.5, 0.5, 0.0), uncommitted_value=0.0,
                    part_vigilance=parts)
    net.learn([cc(1.0, 0.0), a0, T([[0.8, 0.2]])])
    assert net.learn([cc(0.0, 1.0), a0, T([[0.2, 0.8]])]).item() == 1
    plain = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.5, 0.5, 0.0), uncommitted_value=0.0)
    plain.load_state_dict(net.state_dict())
    x = cc(0.05, 0.0)  # choice: node 0 (1.05) above node 1 (0.95); part match 0.05 and 0.95
    assert plain.q_values([x, None, None])[0, 0].item() == pytest.approx(0.8)
    assert net.q_values([x, None, None])[0, 0].item() == pytest.approx(0.2)
    assert net.action_winners([x, None, None]).tolist() == [[1, 2]]  # action 1: only the uncommitted node
    both = net.q_values([torch.stack((x, cc(0.5, 0.0)), 1), None, None])  # [G, M, D]: no node passes the second
    torch.testing.assert_close(both[:, 0], net.q_values([x, None, None]))
    assert both[0, 1].tolist() == [0.0, 0.0]
    for bad in ([((0, 9), 0.9)], [((0, 0), 0.9)], [((), 0.9)], [((0,), 1.5)], [((0,), True)], "dims"):
        with pytest.raises(ValueError, match="part_vigilance"):
            FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, part_vigilance=bad)


def test_readout_part_fallback_reads_the_ordinary_winner_where_no_node_passes_the_parts():
    """Where the part-tested readout reads the uncommitted node, the fallback reads the node
    the readout without parts would (a node of the action under readout_action_vigilance);
    where a node passes the parts it changes nothing, and learning is unchanged."""
    a0 = T([[1.0, 0.0]])
    parts = (((0, 2), 0.9),)

    def make(**kw):
        net = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.5, 0.5, 0.0), uncommitted_value=0.0,
                        part_vigilance=parts, **kw)
        net.learn([cc(1.0, 0.0), a0, T([[0.8, 0.2]])])
        net.learn([cc(0.0, 1.0), a0, T([[0.2, 0.8]])])
        return net

    strict, fall, fall_rav = make(), make(readout_part_fallback=True), \
        make(readout_part_fallback=True, readout_action_vigilance=True)
    assert all(torch.equal(a, b) for a, b in zip(strict.weights, fall.weights))  # learning is unchanged
    x = cc(0.05, 0.0)  # node 1 passes the part: the fallback changes nothing
    torch.testing.assert_close(fall.q_values([x, None, None]), strict.q_values([x, None, None]))
    y = cc(0.5, 0.0)  # no node passes the part: the strict readout reads 0 for both actions
    assert strict.action_winners([y, None, None]).tolist() == [[2, 2]]
    assert strict.q_values([y, None, None])[0].tolist() == [0.0, 0.0]
    for net, rav in ((fall, False), (fall_rav, True)):  # the winners of the readout without parts
        plain = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.5, 0.5, 0.0), uncommitted_value=0.0,
                          readout_action_vigilance=rav)
        plain.load_state_dict(net.state_dict())
        assert net.action_winners([y, None, None]).tolist() == plain.action_winners([y, None, None]).tolist()
    assert fall.action_winners([y, None, None]).tolist() == [[0, 2]]  # action 0: node 0 wins the plain choice
    assert fall.q_values([y, None, None])[0].tolist() == pytest.approx([0.8, 0.0])
    both = fall_rav.q_values([torch.stack((x, y), 1), None, None])  # [G, M, D] as [G, D] one by one
    torch.testing.assert_close(both[:, 1], fall_rav.q_values([y, None, None]))
    torch.testing.assert_close(both[:, 0], fall_rav.q_values([x, None, None]))
    with pytest.raises(ValueError, match="readout_part_fallback"):
        FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, readout_part_fallback=True)
    with pytest.raises(ValueError, match="readout_part_fallback"):
        FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, part_vigilance=parts, readout_part_fallback=1)


def test_readout_fallback_keep_borrows_only_from_nodes_that_pass_the_actions_kept_parts():
    """Two rays, one part each, action a kept on ray a. No node passes both parts for the
    query. The plain fallback reads action 0 from node 0, whose ray 0 differs; keeping ray 0
    reads node 1, which holds ray 0. Keeping a part no node passes reads the uncommitted node."""
    a0 = T([[1.0, 0.0]])
    parts = (((0, 2), 0.9), ((1, 3), 0.9))  # ray 0 and ray 1, complement-coded

    def make(**kw):
        net = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.5, 0.5, 0.0), uncommitted_value=0.0,
                        part_vigilance=parts, readout_part_fallback=True, **kw)
        net.learn([cc(0.1, 0.0), a0, T([[0.8, 0.2]])])  # node 0: ray 0 far from the query's, ray 1 equal
        net.learn([cc(1.0, 1.0), a0, T([[0.2, 0.8]])])  # node 1: ray 0 equal, ray 1 far
        return net

    plain, keep = make(), make(readout_fallback_keep=((0,), (1,)))
    assert all(torch.equal(a, b) for a, b in zip(plain.weights, keep.weights))  # learning is unchanged
    y = cc(1.0, 0.0)
    assert plain.action_winners([y, None, None]).tolist() == [[0, 2]]  # node 0 has the higher choice
    assert keep.action_winners([y, None, None]).tolist() == [[1, 2]]  # only node 1 holds ray 0
    assert keep.q_values([y, None, None])[0].tolist() == pytest.approx([0.2, 0.0])
    both = make(readout_fallback_keep=((0, 1), (0, 1)))  # every part kept: the fallback never borrows
    assert both.action_winners([y, None, None]).tolist() == [[2, 2]]
    x = cc(0.1, 0.0)  # node 0 passes every part: the kept parts change nothing
    assert keep.action_winners([x, None, None]).tolist() == plain.action_winners([x, None, None]).tolist()
    queries = torch.stack((x, y), 1)  # [G, M, D] as [G, D] one by one
    torch.testing.assert_close(keep.q_values([queries, None, None])[:, 1], keep.q_values([y, None, None]))
    with pytest.raises(ValueError, match="readout_fallback_keep"):
        FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, part_vigilance=parts, readout_fallback_keep=((0,), (1,)))
    with pytest.raises(ValueError, match="readout_fallback_keep"):
        FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, part_vigilance=parts, readout_part_fallback=True,
                  readout_fallback_keep=((0,), (2,)))  # there is no part 2
    with pytest.raises(ValueError, match="readout_fallback_keep has 1 entries"):
        make(readout_fallback_keep=((0,),)).q_values([y, None, None])  # one entry for two actions


def test_readout_prefer_reads_a_committed_node_that_holds_the_part():
    """Node 0 absorbed two bearings (its bearing dims are 0) and has the highest choice; node 1
    holds the query's bearing. readout_prefer reads node 1; where no committed node holds the
    bearing, the usual winner answers (not the uncommitted node). Learning is unchanged."""
    a0 = T([[1.0, 0.0]])

    def state(sonar, bearing):  # one complement-coded sonar and a 2-bearing one-hot
        return torch.cat((cc(sonar), torch.nn.functional.one_hot(T([bearing]), 2).float()), -1)

    def make(**kw):
        net = FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.2, 0.5, 0.0), uncommitted_value=0.5,
                        readout_action_vigilance=True, **kw)
        net.learn([state(0.5, 0), a0, T([[0.1, 0.9]])])
        net.learn([state(0.5, 1), a0, T([[0.1, 0.9]])])  # into node 0: it holds no bearing now
        return net

    plain, prefer = make(), make(readout_prefer=(((2, 3), 1.0),))
    assert all(torch.equal(a, b) for a, b in zip(plain.weights, prefer.weights))  # learning is unchanged
    assert plain.weights[0][0, 0, 2:].tolist() == [0.0, 0.0]
    # node 1: bearing 0, action 0, a sonar box away from the query, so node 0 wins the plain choice
    for net in (plain, prefer):
        net.weights[0][0, 1] = state(0.9, 0)[0]
        net.weights[1][0, 1] = a0[0]
        net.weights[2][0, 1] = T([0.4, 0.6])
        net.num_committed.fill_(2)
    x = state(0.5, 0)
    assert plain.action_winners([x, None, None]).tolist() == [[0, 2]]
    assert prefer.action_winners([x, None, None]).tolist() == [[1, 2]]  # action 1: no committed node, uncommitted
    assert prefer.q_values([x, None, None])[0, 0].item() == pytest.approx(0.4)
    assert plain.q_values([x, None, None])[0, 0].item() == pytest.approx(0.1)
    y = state(0.5, 1)  # no committed node holds bearing 1: the usual winner answers
    assert prefer.action_winners([y, None, None]).tolist() == plain.action_winners([y, None, None]).tolist()
    with pytest.raises(ValueError, match="readout_prefer"):
        FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, readout_prefer=[((9,), 1.0)])


def test_readout_action_vigilance_reads_only_nodes_of_the_action():
    """Without the switch, a node coded for action 0 answers for actions 1 and 2 where it has
    the highest choice; with it, those actions read the uncommitted node."""
    x = cc(0.2, 0.6, 0.9)
    out = {}
    for flag in (False, True):
        net = FusionART((6, 3, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.5, 0.2, 0.0), uncommitted_value=0.0,
                        readout_action_vigilance=flag)
        net.learn([x, T([[1.0, 0.0, 0.0]]), T([[0.7, 0.3]])])
        out[flag] = (net.q_values([x, None, None]), net.action_winners([x, None, None]),
                     net.q_values([torch.stack((x, x), 1), None, None]))
    assert out[False][0][0].tolist() == pytest.approx([0.7, 0.7, 0.7]) and out[False][1].tolist() == [[0, 0, 0]]
    assert out[True][0][0].tolist() == pytest.approx([0.7, 0.0, 0.0]) and out[True][1].tolist() == [[0, 1, 1]]
    torch.testing.assert_close(out[True][2][:, 1], out[True][0])
    with pytest.raises(ValueError, match="readout_action_vigilance"):
        FusionART((4, 2, 2), 0.01, 1.0, (0.5, 0.5, 0.0), 0.5, readout_action_vigilance="yes")


def test_value_readout_first_or_center():
    q = lambda v: T([[v, 1 - v]])  # noqa: E731
    reads, nodes = {}, {}
    for readout in ("first", "center"):
        net = FusionART((4, 2, 2), alpha=0.1, beta=1.0, gamma=(0.5, 0.5, 0.0), rho=(0.5, 0.0, 0.5),
                        value_readout=readout)
        a = T([[1.0, 0.0]])
        net.learn([cc(0.2, 0.6), a, q(0.2)])
        net.learn([cc(0.2, 0.6), a, q(0.6)])  # the node's interval is now [0.2, 0.6]
        reads[readout] = net.q_values([cc(0.2, 0.6), None, None])[0, 0].item()
        nodes[readout] = net.node_values()[0, 0].item()  # the same readout, per node
        assert net.node_values(networks=torch.tensor([0])).shape == (1, net.capacity)
    assert reads == pytest.approx({"first": 0.2, "center": 0.4})
    assert nodes == pytest.approx(reads)
    with pytest.raises(ValueError, match="value_channel=3"):
        net.node_values(value_channel=3)


def _search_net(**kw):
    """State channel (γ = 1) and reward channel; nodes A and B inserted directly."""
    net = FusionART((2, 2), alpha=0.1, beta=1.0, gamma=(1.0, 0.0), rho=(0.5, 0.5), **kw)
    return net


def _insert(net, rows):
    for j, (ws, wr) in enumerate(rows):
        net.weights[0][0, j] = T(ws)
        net.weights[1][0, j] = T(wr)
    net.num_committed[0] = len(rows)


def test_match_tracking_and_overwrite_hand_computed():
    x = [T([[0.5, 0.5]]), T([[1.0, 0.0]])]
    # A: m_s = 0.9, T = 0.9, reward mismatch; B: m_s = 0.8, T = 0.889, reward match; T_u = 0.476.
    rows = [([0.5, 0.4], [0.0, 1.0]), ([0.3, 0.5], [1.0, 0.0])]
    plain = _search_net()
    _insert(plain, rows)
    torch.testing.assert_close(plain.activation(x), T([[0.9, 0.8 / 0.9, 1 / 2.1]]))
    assert plain.learn(x).tolist() == [1]  # paper mode: B resonates
    assert plain.num_committed.tolist() == [2]
    mt = _search_net(match_tracking=True)
    _insert(mt, rows)
    assert mt.learn(x).tolist() == [2]  # ρ_state raised to 0.901 > 0.8: B is reset too
    assert mt.num_committed.tolist() == [3]
    low_step = _search_net(match_tracking=True, match_tracking_step=0.0)
    _insert(low_step, [([0.5, 0.4], [0.0, 1.0]), ([0.45, 0.45], [1.0, 0.0])])  # B: m_s = 0.9 >= 0.9
    assert low_step.learn(x).tolist() == [1]
    # overwrite: A matches the state perfectly but fails the reward test.
    rows_perfect = [([0.5, 0.5], [0.0, 1.0]), ([0.3, 0.5], [1.0, 0.0])]
    ow = _search_net(overwrite_on_state_match=True)
    _insert(ow, rows_perfect)
    assert ow.learn(x).tolist() == [0]
    torch.testing.assert_close(ow.weights[1][0, 0], T([1.0, 0.0]))
    assert ow.num_committed.tolist() == [2] and ow.overwrites.tolist() == [1]
    no_ow = _search_net()
    _insert(no_ow, rows_perfect)
    assert no_ow.learn(x).tolist() == [1]


def test_overwrite_channels_state_action_keeps_one_node_per_state_and_action():
    def net(**kw):
        # 4 actions: the uncommitted node's T (0.36) is below the same-state node's (0.45)
        n = FusionART((2, 4, 2), alpha=0.1, beta=1.0, gamma=(0.5, 0.5, 0.0), rho=(0.5, 0.5, 0.5),
                      overwrite_on_state_match=True, **kw)
        n.weights[0][0, 0], n.weights[1][0, 0], n.weights[2][0, 0] = T([0.5, 0.5]), T([1.0, 0, 0, 0]), T([0.9, 0.1])
        n.num_committed[0] = 1
        return n
    other_action = [T([[0.5, 0.5]]), T([[0.0, 1.0, 0, 0]]), T([[0.2, 0.8]])]
    # the state alone: the node of action 0 is overwritten with action 1.
    state = net()
    assert state.learn(other_action).tolist() == [0] and state.num_committed.tolist() == [1]
    torch.testing.assert_close(state.weights[1][0, 0], T([0.0, 1.0, 0, 0]))
    # state and action: action 1 gets a node of its own; action 0's node is kept.
    sa = net(overwrite_channels=(0, 1))
    assert sa.learn(other_action).tolist() == [1] and sa.num_committed.tolist() == [2]
    torch.testing.assert_close(sa.weights[1][0, 0], T([1.0, 0, 0, 0]))
    torch.testing.assert_close(sa.weights[2][0, 0], T([0.9, 0.1]))
    # the same state and action, failing the reward test (0.3 < 0.5): overwritten, Q replaced.
    same_action = [T([[0.5, 0.5]]), T([[1.0, 0, 0, 0]]), T([[0.2, 0.8]])]
    assert sa.overwrites.tolist() == [0]
    assert sa.learn(same_action).tolist() == [0] and sa.num_committed.tolist() == [2]
    assert sa.overwrites.tolist() == [1] and "overwrites" not in sa.state_dict()
    torch.testing.assert_close(sa.weights[2][0, 0], T([0.2, 0.8]))
    for bad in ((), (0, 0), (3,), (True,), 0):
        with pytest.raises(ValueError, match="overwrite_channels"):
            FusionART((2, 2, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5, overwrite_channels=bad)


def test_q_values_one_shot_equals_per_action_prediction():
    torch.manual_seed(0)
    G, A = 3, 4
    net = FusionART((6, A, 2), alpha=0.01, beta=1.0, gamma=(0.5, 0.5, 0.0), rho=(0.7, 0.5, 0.5),
                    num_networks=G, uncommitted_value=0.25)
    for _ in range(40):
        s, q = torch.rand(G, 3), torch.rand(G, 1)
        a = torch.nn.functional.one_hot(torch.randint(0, A, (G,)), A).float()
        net.learn([torch.cat((s, 1 - s), -1), a, torch.cat((q, 1 - q), -1)])
    s = torch.rand(G, 3)
    xs = torch.cat((s, 1 - s), -1)
    q = net.q_values([xs, None, None])
    for a in range(A):
        onehot = torch.nn.functional.one_hot(torch.full((G,), a), A).float()
        J = net.predict([xs, onehot, None])
        expect = net.readout(J, 2)[:, 0]
        expect = torch.where(J == net.num_committed, 0.25, expect)
        torch.testing.assert_close(q[:, a], expect)
    # several queries per network in one pass
    q2 = net.q_values([torch.stack((xs, xs.flip(0)), 1), None, None])
    torch.testing.assert_close(q2[:, 0], q)
    # an empty network reads the uncommitted value, or its all-ones template verbatim.
    assert FusionART((2, 3, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5).q_values([T([[0.2, 0.8]]), None, None]).tolist() == [[1.0] * 3]


# ---------------------------------------------------------------------- paper mode vs a plain loop
def reference_learn(W, n, x, alpha, beta, gamma, rho):
    """Straightforward fusion ART for one network: lists of float64 templates per channel."""
    C = len(x)
    cands = list(range(n + 1))  # committed nodes and the uncommitted one (row n)
    ones = [torch.ones_like(xk) for xk in x]
    tmpl = lambda j, k: W[k][j] if j < n else ones[k]  # noqa: E731
    Tj = {j: sum(gamma[k] * torch.minimum(x[k], tmpl(j, k)).sum() / (alpha[k] + tmpl(j, k).sum())
                 for k in range(C)) for j in cands}
    while True:
        J = max(cands, key=lambda j: (Tj[j], -j))  # eq (2), lowest index among ties
        ok = all(torch.minimum(x[k], tmpl(J, k)).sum() / x[k].sum() >= rho[k] for k in range(C))
        if ok:
            break
        Tj[J] = -1.0  # mismatch reset
    b = [1.0 if J == n else beta[k] for k in range(C)]
    new = [(1 - b[k]) * tmpl(J, k) + b[k] * torch.minimum(x[k], tmpl(J, k)) for k in range(C)]
    if J == n:
        for k in range(C):
            W[k].append(new[k])
        n += 1
    else:
        for k in range(C):
            W[k][J] = new[k]
    return J, n


@pytest.mark.parametrize("beta", [1.0, 0.4])
def test_paper_mode_equals_per_network_loop(beta):
    gen = torch.Generator().manual_seed(1)
    G, dims = 4, (6, 3, 2)
    alpha, gamma, rho = (0.01, 0.01, 0.01), (0.5, 0.5, 0.0), (0.75, 0.2, 0.6)
    net = FusionART(dims, alpha, beta, gamma, rho, num_networks=G, initial_capacity=2, dtype=torch.float64)
    ref = [([[] for _ in dims], 0) for _ in range(G)]
    for _ in range(120):
        s = torch.rand(G, 3, generator=gen, dtype=torch.float64)
        q = torch.rand(G, 1, generator=gen, dtype=torch.float64)
        a = torch.nn.functional.one_hot(torch.randint(0, 3, (G,), generator=gen), 3).double()
        x = [torch.cat((s, 1 - s), -1), a, torch.cat((q, 1 - q), -1)]
        winners = net.learn(x)
        for g in range(G):
            W, n = ref[g]
            J, n = reference_learn(W, n, [xk[g] for xk in x], alpha, (beta,) * 3, gamma, rho)
            ref[g] = (W, n)
            assert winners[g].item() == J
    for g in range(G):
        W, n = ref[g]
        assert net.num_committed[g].item() == n
        for k in range(len(dims)):
            torch.testing.assert_close(net.weights[k][g, :n], torch.stack(W[k]), rtol=0, atol=1e-12)
            assert (net.weights[k][g, n:] == 1).all()
    assert net.num_committed.min() > 5  # the stream really exercised the search


# ---------------------------------------------------------------------- storage, caps, devices
def test_capacity_grows_and_state_dict_round_trips():
    net = FusionART((2, 2), 0.1, 1.0, (0.5, 0.5), 0.99, num_networks=2, initial_capacity=2)
    gen = torch.Generator().manual_seed(0)
    for _ in range(20):
        net.learn([torch.rand(2, 2, generator=gen), torch.rand(2, 2, generator=gen)])
    assert net.capacity > int(net.num_committed.max()) >= 10
    fresh = FusionART((2, 2), 0.1, 1.0, (0.5, 0.5), 0.99, num_networks=2, initial_capacity=2)
    fresh.load_state_dict(net.state_dict())
    assert fresh.capacity == net.capacity and torch.equal(fresh.num_committed, net.num_committed)
    for a, b in zip(fresh.weights, net.weights):
        assert torch.equal(a, b)


def test_max_nodes_error_and_skip():
    x = lambda v: [T([[v, 1 - v]]), T([[1.0, 0.0]])]  # noqa: E731
    strict = FusionART((2, 2), 0.1, 1.0, (0.5, 0.5), 0.99, max_nodes=2)
    strict.learn(x(0.1))
    strict.learn(x(0.5))
    with pytest.raises(RuntimeError, match="max_nodes=2"):
        strict.learn(x(0.9))
    skip = FusionART((2, 2), 0.1, 1.0, (0.5, 0.5), (0.5, 0.5), max_nodes=1, on_full="skip")
    skip.learn(x(0.1))
    assert skip.learn(x(0.3)).tolist() == [0]  # resonates with the committed node
    assert skip.learn(x(0.95)).tolist() == [-1]  # needs a new node: not learned
    assert skip.num_committed.tolist() == [1] and skip.capacity == 2


def test_learn_mask_leaves_networks_unchanged():
    net = FusionART((2,), 0.1, 1.0, (1.0,), 0.5, num_networks=3)
    net.learn([T([[0.2, 0.8]] * 3)], mask=T([True, False, True]))
    assert net.num_committed.tolist() == [1, 0, 1]
    assert (net.weights[0][1] == 1).all()


@pytest.mark.gpu
def test_cuda_matches_cpu():
    gen = torch.Generator().manual_seed(0)
    nets = [FusionART((4, 2), 0.1, 1.0, (0.5, 0.5), 0.8, num_networks=5, device=d) for d in ("cpu", "cuda")]
    for _ in range(30):
        x = [torch.rand(5, 4, generator=gen), torch.rand(5, 2, generator=gen)]
        w = [net.learn([xk.to(net.num_committed.device) for xk in x]).cpu() for net in nets]
        assert torch.equal(*w)
    assert torch.equal(nets[0].num_committed, nets[1].num_committed.cpu())


# ---------------------------------------------------------------------- bad input
@pytest.mark.parametrize("kwargs, match", [
    (dict(alpha=0.0), "alpha"), (dict(alpha=(0.1,)), "one per channel"), (dict(beta=1.5), "beta"),
    (dict(gamma=(0.5, 0.6)), "sum"), (dict(gamma=(-0.5, 1.5)), "gamma"), (dict(rho=float("nan")), "rho"),
    (dict(num_networks=0), "num_networks"), (dict(on_full="wrap"), "on_full"), (dict(max_nodes=0), "max_nodes"),
    (dict(uncommitted_value=2.0), "uncommitted_value"), (dict(initial_capacity=1), "initial_capacity"),
    (dict(learning_rule="copy"), "learning_rule"), (dict(value_readout="mean"), "value_readout"), (dict(learning_rule=("replace",)), "learning_rule"),
])
def test_bad_parameters(kwargs, match):
    args = dict(alpha=0.1, beta=1.0, gamma=(0.5, 0.5), rho=0.5)
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        FusionART((2, 2), **args)


def test_bad_channel_dims():
    with pytest.raises(ValueError, match="channel_dims"):
        FusionART((2, 0), 0.1, 1.0, (0.5, 0.5), 0.5)


@pytest.mark.parametrize("inputs, match", [
    ([T([[0.1, 0.2]])], "list of 2"),
    ([T([[0.1, 0.2, 0.3]]), T([[0.1, 0.2]])], r"inputs\[0\] has shape"),
    ([T([[0.1, 0.2]] * 2), T([[0.1, 0.2]])], r"inputs\[0\] has shape"),
    ([T([[0.1, 1.2]]), T([[0.1, 0.2]])], "outside"),
    ([T([[0.1, float("nan")]]), T([[0.1, 0.2]])], "NaN"),
    ([T([[1, 0]]), T([[0.1, 0.2]])], "floating"),
    ([T([[0.1, 0.2]]), None], "None"),
])
def test_bad_inputs(inputs, match):
    net = FusionART((2, 2), 0.1, 1.0, (0.5, 0.5), 0.5)
    with pytest.raises(ValueError, match=match):
        net.learn(inputs)


def test_bad_mask():
    net = FusionART((2,), 0.1, 1.0, (1.0,), 0.5, num_networks=2)
    with pytest.raises(ValueError, match="mask"):
        net.learn([T([[0.1, 0.2]] * 2)], mask=T([1, 0]))


def test_full_network_keeps_its_buffers():
    """At the cap, learning must not reallocate the weights on every call."""
    net = FusionART((2,), 0.1, 1.0, (1.0,), 0.5, max_nodes=1, on_full="skip", initial_capacity=2)
    net.learn([T([[0.2, 0.8]])])
    ptr = net.weights_0.data_ptr()
    for _ in range(3):
        net.learn([T([[0.25, 0.75]])])
    assert net.weights_0.data_ptr() == ptr and net.capacity == 2
