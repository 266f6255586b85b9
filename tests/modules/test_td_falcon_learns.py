"""TD-FALCON learns the minefield: one vehicle per field, several fields as independent runs."""
from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_falcon.envs import MinefieldEnv
from torchrl_falcon.modules import TDFalconPolicy


def run_trials(env, policy, trials: int, learn: bool, random: bool = False) -> torch.Tensor:
    """Play until every field has ended ``trials`` trials; ``[B, trials]`` success flags in order."""
    B = env.batch_size[0]
    results = [[] for _ in range(B)]
    td = env.reset()
    while min(len(r) for r in results) < trials:
        td = env.rand_action(td) if random else policy(td)
        td, nxt = env.step_and_maybe_reset(td)
        if learn:
            policy.update(td)
        for b in td["next", "done"].reshape(-1).nonzero().flatten().tolist():
            results[b].append(bool(td["next", "agents", "success"][b, 0, 0]))
        td = nxt
    return torch.tensor([r[:trials] for r in results], dtype=torch.float32)


def learn_and_evaluate(config: str, train_trials: int, eval_trials: int, seed: int = 0, **overrides):
    torch.manual_seed(seed)
    env = MinefieldEnv(num_agents=1, batch_size=[8], seed=seed)
    policy = TDFalconPolicy.for_env(env, config, seed=seed, **overrides)
    random = run_trials(env, policy, eval_trials, learn=False, random=True).mean().item()
    train = run_trials(env, policy, train_trials, learn=True)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = run_trials(env, policy, eval_trials, learn=False).mean().item()
    return random, train, greedy, policy


def test_lab_config_learns_minefield():
    """300 training trials per field (8 fields, seed 0), then 40 greedy trials without learning.

    Measured when written (seed 0): random 0.09; training success per 100 trials 0.04,
    0.13, 0.22 (ε 0.5 -> 0.35); greedy 0.55; 17-56 nodes per agent. The "lab" set learns
    Q = r (immediate reward); with the TD target instead, it stays near the random rate.
    """
    random, train, greedy, policy = learn_and_evaluate("lab", 300, 40)
    assert random < 0.15
    assert train[:, :100].mean() < train[:, 200:].mean()  # it improves while ε is still 0.35-0.4
    assert greedy > max(0.3, 3 * random), (random, greedy)
    assert (policy.net.num_committed > 10).all()


PAPER_COLLAPSES = pytest.mark.xfail(
    reason="the paper's parameter set with the bounded TD target collapses to ~12 nodes per agent; measured "
           "(seed 0, 1,000 trials): greedy 0.034 vs random 0.060, and 0.035 with match tracking", strict=False)


# the paper sets' curves are marked slow (CI runs -m "not slow"): they are expected to fail
# (3.5 min each here), so they record the collapse rather than guard against a regression.
# The "lab" curve is slow too (89 s, the suite's longest): its claim, that the lab set learns
# past random, is guarded with a stricter bound by test_lab_config_learns_minefield above.
@pytest.mark.parametrize("config, overrides", [
    pytest.param("lab", {}, marks=pytest.mark.slow),
    pytest.param("paper", {}, marks=[PAPER_COLLAPSES, pytest.mark.slow]),
    pytest.param("paper", {"match_tracking": True}, marks=[PAPER_COLLAPSES, pytest.mark.slow]),
])
def test_learning_curves_long(config, overrides):
    """1,000 trials per field, then 100 greedy trials; prints the numbers.

    Measured when written (seed 0): "lab" success per 100 trials 0.06 -> 0.78, greedy
    0.845, 164 nodes per agent; "paper" stays at 0.03-0.07 with 11-12 nodes.
    """
    random, train, greedy, policy = learn_and_evaluate(config, 1000, 100, **overrides)
    blocks = train.view(8, 10, 100).mean((0, 2))
    print(f"{config} {overrides}: random {random:.3f} blocks {blocks.tolist()} greedy {greedy:.3f} "
          f"nodes {policy.net.num_committed.float().mean():.0f}")
    assert greedy > random
