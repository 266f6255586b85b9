"""FusionART's caches and stepwise search (its torch code) change no value: on random streams,
for every switch the named configs use, a network equals one that recomputes everything, bit for
bit (growth past the initial capacity, reads of a subset of networks, the node cap and a resume
included)."""
from __future__ import annotations

import pytest
import torch

from torchrl_falcon.modules import FusionART

from ._streams import assert_same_on_stream, torch_ops, uncached

D, A = 14, 5
RAYS = tuple(((i, i + 5), 0.6) for i in range(5))  # five complement-coded pairs, as the minefield's sonar rays
EXACT = tuple((d, 1.0) for d, _ in RAYS[:3]) + (((10, 11, 12, 13), 1.0), ((3, 4, 8, 9), 1.0))


def query(gen, *lead, fraction=0.0):
    """A state of five graded pairs (value, complement), a one-hot bearing of 3 and a bit: many
    values repeat, so ties and perfect matches occur; with ``fraction`` the bearing is graded too."""
    v = (torch.rand(*lead, 5, generator=gen) * 3).round() / 3
    bearing = torch.nn.functional.one_hot(torch.randint(0, 3, lead, generator=gen), 3).float()
    if fraction:
        bearing = torch.where(torch.rand(bearing.shape, generator=gen) < fraction,
                              torch.rand(bearing.shape, generator=gen), bearing)
    bit = (torch.rand(*lead, 1, generator=gen) < 0.5).float()
    return torch.cat((v, 1 - v, bearing, bit), -1)


CONFIGS = {
    "paper": dict(alpha=(0.1, 0.1, 0.5), rho=(0.5, 0.2, 0.5)),
    "lab": dict(alpha=0.1, rho=(0.2, 0.2, 0.5), match_tracking=True, overwrite_on_state_match=True,
                uncommitted_value=0.5),
    "best": dict(alpha=0.1, rho=(0.2, 0.2, 0.5), match_tracking=True, overwrite_on_state_match=True,
                 part_vigilance=RAYS + (((10, 11, 12), 1.0),), readout_action_vigilance=True,
                 readout_part_fallback=True, readout_fallback_keep=((0,), (1,), (2,), (3,), (4,)),
                 uncommitted_value=0.0, learning_rule=("fuzzy_and", "fuzzy_and", "replace")),
    "prefer": dict(alpha=0.01, beta=0.5, rho=(0.6, 0.5, 0.5), readout_prefer=(((10, 11, 12), 1.0),),
                   readout_vigilance=True, overwrite_on_state_match=True, overwrite_channels=(0, 1)),
    "cap": dict(alpha=0.1, rho=(0.7, 0.2, 0.5), match_tracking=True, max_nodes=6, on_full="skip",
                part_vigilance=RAYS[:2]),
    # pursuit's set: parts at 1 (three pairs, the one-hot, two pairs in one: the kernels' part masks)
    "exact": dict(alpha=0.1, rho=(0.9, 0.9, 0.5), part_vigilance=EXACT, readout_action_vigilance=True,
                  readout_part_fallback=True, readout_fallback_keep=((0, 3), (1, 3), (2, 3), (3,), (3, 4)),
                  readout_vigilance=True, learning_rule=("fuzzy_and", "fuzzy_and", "replace")),
}


def make(cfg: dict, G: int) -> FusionART:
    kw = dict(cfg)
    return FusionART((D, A, 2), kw.pop("alpha"), kw.pop("beta", 1.0), (0.5, 0.5, 0.0), kw.pop("rho"),
                     num_networks=G, initial_capacity=2, **kw)


@pytest.mark.parametrize("name", list(CONFIGS))
def test_caches_change_nothing_on_random_streams(name):
    G = 6
    gen = torch.Generator().manual_seed(7)
    fast, slow = torch_ops(make(CONFIGS[name], G)), uncached(make(CONFIGS[name], G))
    fast.search_steps, fast.sort_rows = 2, 0  # searches past two candidates go to the sort: both paths run
    assert_same_on_stream(fast, slow, query, gen, G, A, name, steps=25)
    assert int(fast.num_committed.max()) > 2  # grown past the initial capacity
    resumed = torch_ops(make(CONFIGS[name], G))  # a resume: the same weights in a network with no caches
    resumed.load_state_dict(fast.state_dict())
    resumed.overwrites.copy_(fast.overwrites)  # a diagnostic counter, not saved
    assert_same_on_stream(resumed, slow, query, gen, G, A, name, steps=10)


def binary_query(gen, *lead, fraction=0.0):
    """A pursuit-like 0/1 state: five bits and their complements, a one-hot of 4 (with
    ``fraction`` some values fractional, after which the templates are no longer all 0 or 1)."""
    bits = (torch.rand(*lead, 5, generator=gen) < 0.5).float()
    x = torch.cat((bits, 1 - bits, torch.nn.functional.one_hot(torch.randint(0, 4, lead, generator=gen), 4).float()),
                  -1)
    if fraction:
        x = torch.where(torch.rand(x.shape, generator=gen) < fraction, torch.rand(x.shape, generator=gen), x)
    return x


@pytest.mark.parametrize("name", ["paper", "lab", "best"])
def test_binary_overlaps_are_the_min_and_sum(name, monkeypatch):
    """On 0/1 states under fast learning the overlaps are matrix products; they equal the
    ``min``-then-``sum`` bit for bit (blocks of one node force the blockwise paths too), before
    and after a fractional state makes the templates graded."""
    import torchrl_falcon.modules.fusion_art_overlaps as overlaps

    G = 6
    gen = torch.Generator().manual_seed(11)
    fast, slow = torch_ops(make(CONFIGS[name], G)), uncached(make(CONFIGS[name], G))
    products = []
    real = overlaps.overlap
    monkeypatch.setattr(overlaps, "BLOCK", 1)
    monkeypatch.setattr(overlaps, "overlap", lambda x, w, nets=None, exact01=False: (
        products.append(exact01), real(x, w, nets, exact01))[1])
    assert_same_on_stream(fast, slow, binary_query, gen, G, A, name, steps=12, odd_every=9)
    assert any(products) and not all(products)  # both the product and the min-then-sum ran
