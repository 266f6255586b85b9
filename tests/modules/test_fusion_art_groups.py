"""The readout by action group (``FusionART.grouped_readout``): each action's competition among
the nodes of that action, the others and the uncommitted node picks the node that the full
``[G, A, N]`` sum picks, so every read, learn and weight is that of the summed readout."""
from __future__ import annotations

import torch

import torchrl_falcon.modules.fusion_art as fusion_art
from torchrl_falcon.modules import FusionART
from torchrl_falcon.modules.fusion_art_groups import MIXED, ZERO, ActionGroups, action_groups

from ._streams import assert_same_on_stream

D, A = 10, 4


def few_states(gen, *lead, fraction=0.0):
    """0/1 states from a small set (4 free bits, a one-hot of 4, 2 bits always 1), so that
    many nodes tie; with ``fraction`` some values fractional."""
    x = torch.zeros(*lead, D)
    x[..., :4] = (torch.rand(*lead, 4, generator=gen) < 0.5).float()
    x[..., 4:8] = torch.nn.functional.one_hot(torch.randint(0, 4, lead, generator=gen), 4).float()
    x[..., 8:] = 1.0
    if fraction:
        x = torch.where(torch.rand(x.shape, generator=gen) < fraction, torch.rand(x.shape, generator=gen), x)
    return x


def make(cfg: dict, G: int) -> FusionART:
    gamma, rho = (1.0 - cfg["gamma_a"], cfg["gamma_a"], 0.0), (cfg["rho"], cfg["rho_a"], 0.5)
    return FusionART((D, A, 2), cfg["alpha"], cfg["beta"], gamma, rho, num_networks=G, initial_capacity=2,
                     readout_action_vigilance=cfg["rav"],
                     readout_vigilance=cfg["vigilance"], match_tracking=cfg["tracking"],
                     overwrite_on_state_match=cfg["overwrite"], max_nodes=cfg["max_nodes"],
                     on_full="skip" if cfg["max_nodes"] else "error",
                     overwrite_channels=(0, 1) if cfg["overwrite"] else None)


def test_grouped_readout_reads_what_the_full_sum_gives(monkeypatch):
    """Random tie-heavy streams with β 1 and 0.5 (fractional action templates: the full sum),
    an action vigilance of 0 (a node learns a second action and its template turns 0),
    the overwrite rule (a node changes its action), the readout's action vigilance, a node cap,
    subsets of networks and two queries at once: a network with ``grouped_readout`` and one
    without agree bit for bit, and the grouped readout is used (at every size here)."""
    monkeypatch.setattr(fusion_art, "_GROUPED_ABOVE", 0)
    gen = torch.Generator().manual_seed(0)
    used = 0
    for c in range(18):
        flip = lambda p=0.5: bool(torch.rand((), generator=gen) < p)  # noqa: E731
        cfg = dict(alpha=0.001 if flip() else 0.1, beta=0.5 if c % 6 == 5 else 1.0,
                   gamma_a=0.0 if c % 9 == 4 else 0.5, rho=float(torch.rand((), generator=gen)) * 0.95,
                   rho_a=0.0 if flip(0.3) else 0.9, rav=flip(0.2), vigilance=flip(0.3), tracking=flip(0.2),
                   overwrite=flip(0.3), max_nodes=5 if flip(0.2) else None)
        G = int(torch.randint(1, 5, (1,), generator=gen))
        fast, slow = make(cfg, G), make(cfg, G)
        slow.grouped_readout = False
        inner = fast._grouped_winners

        def counted(*args, inner=inner):
            nonlocal used
            out = inner(*args)
            used += out is not None
            return out
        fast._grouped_winners = counted
        assert_same_on_stream(fast, slow, few_states, gen, G, A, cfg, steps=40)
    assert used > 200


def test_learn_keeps_the_lists_current(monkeypatch):
    """New nodes are appended to their action's list (not rebuilt) and the lists then equal a
    fresh build; a node that changes its action has them rebuilt, equal all the same."""
    monkeypatch.setattr(fusion_art, "_GROUPED_ABOVE", 0)
    gen = torch.Generator().manual_seed(1)
    G = 3
    net = FusionART((D, A, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.95, 0.9, 0.5), num_networks=G, initial_capacity=4)
    net.q_values([few_states(gen, G), None, None])
    built = net._groups
    for step in range(40):
        x, q = few_states(gen, G), torch.rand(G, 1, generator=gen)
        a = torch.nn.functional.one_hot(torch.randint(0, A, (G,), generator=gen), A).float()
        if step % 4 == 3:
            nets = torch.tensor([0, 2])
            net.learn([x[nets], a[nets], torch.cat((q, 1 - q), -1)[nets]], networks=nets)
        else:
            net.learn([x, a, torch.cat((q, 1 - q), -1)])
        net.q_values([x, None, None])
        groups = net._groups
        if net.capacity == built.group.shape[1]:
            assert groups is built  # patched in place while the capacity lasts
        built = groups
        fresh = ActionGroups(None, net.weights_1, net._action_terms(1))
        n = int(groups.counts.max())
        assert torch.equal(groups.group, fresh.group) and torch.equal(groups.counts, fresh.counts)
        assert torch.equal(groups.lists[..., :n], fresh.lists[..., :n]) and not groups.lists[..., n:].any()
        assert torch.equal(groups.own, fresh.own) and torch.equal(groups.first_mixed, fresh.first_mixed)
        assert torch.equal(groups.first_mixed, net.num_committed)
    assert int(net.num_committed.min()) > 8
    # a committed node turned to another action: the lists cannot be patched and are rebuilt
    w = net.weights_1.clone()
    old = int(w[0, 0].argmax())
    w[0, 0] = torch.nn.functional.one_hot(torch.tensor((old + 1) % A), A).float()
    assert not groups.learned(torch.tensor([0]), w[0, 0][None], net._action_terms(1), torch.tensor([0]))


def test_action_groups_and_the_fallback():
    """Groups of one-hot, zero and other templates; a committed node with a fractional action
    template, or an uncommitted node that is not all 1, turns the grouped readout off."""
    wa = torch.tensor([[[0.0, 0.0, 1.0], [0.0, 0.0, 0.0], [1.0, 0.0, 1.0], [0.2, 0.0, 0.0], [1.0, 1.0, 1.0]]])
    assert action_groups(wa).tolist() == [[2, ZERO, MIXED, MIXED, MIXED]]
    groups = ActionGroups(None, wa, torch.zeros(1, 3, 5))
    assert groups.first_mixed.tolist() == [2]
    assert groups.usable(torch.tensor([2]), None) and not groups.usable(torch.tensor([3]), None)
    assert not groups.usable(torch.tensor([1]), None)  # node 1 (zero) as the uncommitted node


def test_small_readouts_are_summed():
    """Below ``_GROUPED_ABOVE`` the readout sums (the grouped one's fixed cost is larger there)."""
    net = FusionART((D, A, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.9, 0.9, 0.5), num_networks=2)
    net.q_values([torch.ones(2, D), None, None])
    assert net._groups is None


def test_mask_rows_writes_what_kept_gives():
    """The in-place mask of the rows past each network's uncommitted node equals the masked copy,
    for two and three dims, subsets, equal counts (nothing to mask) and the node cap's skip rule."""
    gen = torch.Generator().manual_seed(3)
    for cap in (None, 6):
        net = FusionART((D, A, 2), 0.01, 1.0, (0.5, 0.5, 0.0), (0.9, 0.9, 0.5), num_networks=4, max_nodes=cap,
                        on_full="skip" if cap else "error", initial_capacity=16)
        for counts in ([3, 7, 5, 6], [4, 4, 4, 4], [0, 6, 2, 6]):
            net.num_committed.copy_(torch.tensor(counts).clamp(max=cap or 99))
            for nets in (None, torch.tensor([0, 2])):
                rows = net._rows(nets=nets)
                S = 4 if nets is None else 2
                for shape in ((S, rows), (S, 2, rows)):
                    T = torch.rand(shape, generator=gen)
                    want = fusion_art._kept(T, net._valid_rows(rows, T.ndim, nets=nets))
                    assert torch.equal(net._mask_rows(T.clone(), rows, nets), want)
            x = [torch.rand(4, D, generator=gen), None, None]
            T, _ = net._terms(net._check(x, allow_none=True)[0], net._rows(), need_match=False)
            want = fusion_art._kept(T, net._valid_rows(net._rows(), T.ndim))
            assert torch.equal(net.activation(x), want)  # activation masks through _mask_rows
