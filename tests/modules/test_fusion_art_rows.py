"""The part index (``FusionART.part_index``): reading and learning on the rows that pass the
query's one-hot part tests gives the values, winners and weights of the full computation."""
from __future__ import annotations

import itertools

import torch

from torchrl_falcon.modules import FusionART
from torchrl_falcon.modules.fusion_art import _weights_key

from ._streams import assert_same_on_stream

SONAR, D, A = 4, 16, 5  # 4 sonar pairs (bit, complement), a 4-dim bearing, a 3-dim distance, a free dim
PARTS = [((i, i + SONAR), 1.0) for i in range(SONAR)] + [(tuple(range(8, 12)), 1.0), (tuple(range(12, 15)), 1.0)]
KEEP = [(a, SONAR, SONAR + 1) for a in range(SONAR)] + [(SONAR, SONAR + 1)]  # a move's ray; the stay none


def query(gen, *lead, fraction=0.0):
    """Pursuit-like states: each sonar pair its bit, its complement or neither; bearing one-hot
    or empty; distance one-hot; the free dim anything; with ``fraction`` some values not 0/1."""
    x = torch.zeros(*lead, D)
    pick = torch.randint(0, 3, (*lead, SONAR), generator=gen)
    x[..., :SONAR], x[..., SONAR:2 * SONAR] = (pick == 0).float(), (pick == 1).float()
    x[..., 8:12] = torch.nn.functional.one_hot(torch.randint(0, 5, lead, generator=gen), 5)[..., :4].float()
    x[..., 12:15] = torch.nn.functional.one_hot(torch.randint(0, 3, lead, generator=gen), 3).float()
    x[..., 15] = torch.rand(lead, generator=gen)
    if fraction:
        x = torch.where(torch.rand(x.shape, generator=gen) < fraction, torch.rand(x.shape, generator=gen), x)
    return x


def make(cfg: dict, G: int) -> FusionART:
    return FusionART((D, A, 2), 0.1, cfg["beta"], (0.5, 0.5, 0.0), (cfg["rho"], 0.9, 0.5), num_networks=G,
                     initial_capacity=2, part_vigilance=[(d, cfg["part_rho"]) for d, _ in PARTS],
                     readout_action_vigilance=cfg["rav"], readout_part_fallback=cfg["fallback"],
                     readout_fallback_keep=KEEP if cfg["fallback"] and cfg["keep"] else (),
                     readout_prefer=[(tuple(range(12, 15)), 1.0)] if cfg["prefer"] else (),
                     readout_vigilance=cfg["vigilance"], max_nodes=cfg["max_nodes"],
                     on_full="skip", uncommitted_value=0.0 if cfg["uncommitted"] else None,
                     match_tracking=cfg["tracking"], overwrite_on_state_match=cfg["overwrite"])


def configs(gen, count):
    for _ in range(count):
        flip = lambda p=0.5: bool(torch.rand((), generator=gen) < p)  # noqa: E731
        fallback = flip()
        yield dict(beta=1.0 if flip(0.7) else 0.5, rho=float(torch.rand((), generator=gen)) * 0.95,
                   part_rho=1.0 if flip(0.7) else 0.6, rav=flip(0.7), fallback=fallback, keep=flip(0.8),
                   prefer=flip(0.3), vigilance=flip(0.3), max_nodes=6 if flip(0.2) else None,
                   uncommitted=flip(), tracking=flip(0.15), overwrite=flip(0.15))


def test_the_part_index_reads_and_learns_what_every_row_gives():
    """Random pursuit-like streams under every readout switch, with subsets of networks, two
    queries at once, fractional templates (β 0.5), part vigilance below 1, a node cap, match
    tracking and the overwrite rule (the learn's index then stays off). A network with
    ``part_index`` (forced on at any share of the rows) and one without agree bit for bit,
    and the index is actually used in reads and in learns."""
    gen = torch.Generator().manual_seed(0)
    used = {"read": 0, "learn": 0}
    for cfg in configs(gen, 40):
        G = int(torch.randint(1, 5, (1,), generator=gen))
        fast, slow = make(cfg, G), make(cfg, G)
        fast.part_index_fraction, slow.part_index = 1.0, False
        read, search = fast._action_winners_indexed, fast._search_indexed

        def counted_read(*a, **k):
            out = read(*a, **k)
            used["read"] += out is not None
            return out

        def counted_search(*a, **k):
            out = search(*a, **k)
            used["learn"] += out is not None
            return out

        fast._action_winners_indexed, fast._search_indexed = counted_read, counted_search
        assert_same_on_stream(fast, slow, query, gen, G, A, cfg)
    assert used["read"] > 500 and used["learn"] > 200, used


def test_the_part_index_stays_off_where_it_cannot_apply():
    """No part vigilance, a query part that is not one-hot, or a share of rows above
    ``part_index_fraction``: the full computation runs (the index returns None)."""
    gen = torch.Generator().manual_seed(1)
    cfg = dict(beta=1.0, rho=0.2, part_rho=1.0, rav=True, fallback=True, keep=True, prefer=False,
               vigilance=False, max_nodes=None, uncommitted=False, tracking=False, overwrite=False)
    net = make(cfg, 2)
    for _ in range(40):
        x = query(gen, 2)
        net.learn([x, torch.eye(A)[:2], torch.tensor([[0.5, 0.5]] * 2)])
    rows = net._rows()
    x = query(gen, 2, 1)
    net.part_index_fraction = 1.0
    assert net._candidates(x, rows, None, [SONAR, SONAR + 1]) is not None
    net.part_index_fraction = 0.0
    assert net._candidates(x, rows, None, [SONAR, SONAR + 1]) is None
    net.part_index_fraction = 1.0
    x[0, 0, 8:10] = 1.0  # two 1s in the bearing part
    assert net._candidates(x, rows, None, [SONAR, SONAR + 1]) is None
    net.readout_fallback_keep = ()  # the fallback then tests no part: no part is common to every read
    assert net._action_winners_indexed([query(gen, 2), None, None], 1, None, None, rows) is None
    plain = FusionART((D, A, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5, num_networks=2)
    assert plain._candidates(query(gen, 2, 1), 2, None, []) is None
    for combo in itertools.product((True, False), repeat=2):  # match tracking or the overwrite rule: no indexed learn
        if any(combo):
            other = make(dict(cfg, tracking=combo[0], overwrite=combo[1]), 2)
            x = query(gen, 2)
            assert other._search_indexed([x, torch.eye(A)[:2], torch.tensor([[0.5, 0.5]] * 2)], 2, None,
                                         other.num_committed) is None


def test_learn_keeps_both_part_dim_caches_current():
    """After a learn, of all networks or of a subset, the row-major and the dims-first caches of
    the templates' part dims are re-keyed to the new weights and hold their part dims (no rebuild)."""

    net = FusionART((6, 3, 2), 0.1, 1.0, (0.5, 0.5, 0.0), 0.5, num_networks=3,
                    part_vigilance=[((0, 1), 1.0), ((2, 3), 1.0)])
    x = [torch.tensor([[1.0, 0, 0, 1, 0.3, 0.7]] * 3), torch.eye(3), torch.tensor([[0.5, 0.5]] * 3)]
    net.learn(x)
    net._part_weights(), net._part_weights_t()
    x[0] = torch.tensor([[0.0, 1, 1, 0, 0.2, 0.8]] * 3)
    for nets in (None, torch.tensor([0, 2])):
        net.learn(x if nets is None else [xk[nets] for xk in x], networks=nets)
        w = net.weights_0
        want = w.index_select(-1, net._part_layout[0])
        assert net._part_w_cache[0] == _weights_key(w) and net._part_wt_cache[0] == _weights_key(w)
        assert torch.equal(net._part_w_cache[1], want) and torch.equal(net._part_wt_cache[1], want.transpose(1, 2))


def test_learn_keeps_the_action_terms_current():
    """The readout's cached action terms ``[G, A, capacity]`` are refreshed by learns of all
    networks and of a subset (re-keyed, no rebuild), and equal a fresh build after each,
    with and without ``readout_action_vigilance``."""
    for rav in (False, True):
        net = FusionART((4, 3, 2), 0.1, 1.0, (0.4, 0.4, 0.2), (0.5, 0.9, 0.5), num_networks=3,
                        readout_action_vigilance=rav)
        x = [torch.tensor([[1.0, 0, 0, 1]] * 3), torch.eye(3), torch.tensor([[0.5, 0.5]] * 3)]
        net.learn(x)
        net.q_values([x[0], None, None])
        for nets, state in ((None, [0.0, 1, 1, 0]), (torch.tensor([0, 2]), [1.0, 1, 0, 0]), (None, [1.0, 0, 0, 1])):
            x[0] = torch.tensor([state] * 3)
            x[1] = torch.eye(3).roll(1, 0)
            before = net._action_term_cache[3]
            net.learn(x if nets is None else [xk[nets] for xk in x], networks=nets)
            hit = net._action_term_cache
            assert hit[3] is before and hit[2] == _weights_key(net.weights_1)
            net._action_term_cache = None
            assert torch.equal(net._action_terms(1), before)
