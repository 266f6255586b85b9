"""The compiled ε-greedy choice against the torch functions it stands for."""
import pytest
import torch

from torchrl_falcon.modules.exploration import allowed_actions, epsilon_greedy, explore, greedy_random_ties


def _torch_choice(q, mask, eps, gen, explore_, secondary):
    allowed = allowed_actions(mask, q)
    action = greedy_random_ties(q, allowed, gen, secondary=secondary)
    return explore(action, allowed, eps, gen) if explore_ else action


@pytest.mark.parametrize("explore_", [True, False])
@pytest.mark.parametrize("with_mask, with_secondary", [(True, False), (False, False), (True, True)])
def test_compiled_choice_equals_the_torch_functions(explore_, with_mask, with_secondary):
    g = torch.Generator().manual_seed(0)
    for trial in range(40):
        G, A = 1 + trial % 7, 2 + trial % 5
        q = torch.randint(0, 3, (G, A), generator=g).float() / 2  # many ties
        q[torch.rand(G, A, generator=g) < 0.05] = float("nan")
        q[torch.rand(G, A, generator=g) < 0.05] = float("-inf")
        mask = torch.rand(G, A, generator=g) < 0.6 if with_mask else None  # some rows allow nothing
        secondary = torch.randint(0, 2, (G, A), generator=g).float() if with_secondary else None
        eps = torch.rand(G, generator=g)
        a, b = torch.Generator().manual_seed(trial), torch.Generator().manual_seed(trial)
        got = epsilon_greedy(q, mask, eps, a, explore_, secondary=secondary)
        want = _torch_choice(q, mask, eps, b, explore_, secondary)
        assert torch.equal(got, want), (trial, q, mask)
        assert torch.equal(a.get_state(), b.get_state())  # the same numbers drawn


def test_compiled_choice_never_picks_a_masked_action():
    g = torch.Generator().manual_seed(1)
    mask = torch.tensor([[True, False, True, False]]).expand(500, 4)
    action = epsilon_greedy(torch.rand(500, 4, generator=g), mask, torch.full((500,), 0.5), g)
    assert set(action.unique().tolist()) == {0, 2}


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_compiled_explore_equals_the_torch_code(dtype):
    g = torch.Generator().manual_seed(2)
    for trial in range(30):
        G, A = 1 + trial % 6, 2 + trial % 4
        action = torch.randint(0, A, (G,), generator=g)
        mask = torch.rand(G, A, generator=g) < 0.6  # some rows allow nothing: action 0, as argmax gives
        eps = torch.rand(G, generator=g).to(dtype)
        a, b = torch.Generator().manual_seed(trial), torch.Generator().manual_seed(trial)
        got = explore(action, mask, eps, a)
        rand_a = torch.where(mask, torch.rand(mask.shape, generator=b), -1.0).argmax(-1)  # the torch code
        want = torch.where(torch.rand(G, generator=b) < eps, rand_a, action)
        assert torch.equal(got, want), trial
        assert torch.equal(a.get_state(), b.get_state())
