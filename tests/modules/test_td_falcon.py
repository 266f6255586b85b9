"""TD-FALCON policy: eqs. (8)-(10) by hand, acting rules, the update hook, configs, bad input."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_falcon.envs import MinefieldEnv
from torchrl_falcon.modules import FALCON_CONFIGS, TDFalconConfig, TDFalconPolicy, bounded_q_target, make_config

A = 5


def transition(obs, action, reward, next_obs, done=False, terminated=None, root_done=None, mask=None):
    """A hand-built transition TensorDict ``[B]`` with ``K`` agents from ``[B, K, ...]`` pieces."""
    B, K = obs.shape[:2]
    full = lambda v, dt=torch.bool: torch.as_tensor(v, dtype=dt).expand(B, K, 1).clone()  # noqa: E731
    done_t = full(done)
    term = done_t if terminated is None else full(terminated)
    nxt = TensorDict(agents=TensorDict(observation=next_obs, reward=full(reward, torch.float32), done=done_t,
                                       terminated=term, truncated=done_t & ~term, batch_size=[B, K]),
                     done=done_t.all(1) if root_done is None else torch.as_tensor(root_done).expand(B, 1).clone(),
                     batch_size=[B])
    agents = TensorDict(observation=obs, action=torch.as_tensor(action).expand(B, K).clone(), batch_size=[B, K])
    if mask is not None:
        agents["mask"] = torch.as_tensor(mask).expand(B, K).clone()
    return TensorDict(agents=agents, next=nxt, batch_size=[B])


def rand_obs(B=1, K=1, seed=0):
    g = torch.Generator().manual_seed(seed)
    sonar = torch.rand(B, K, 10, generator=g)
    bearing = torch.nn.functional.one_hot(torch.randint(0, 8, (B, K), generator=g), 8).float()
    return torch.cat((sonar, bearing), -1)


# ---------------------------------------------------------------------- eqs (8)-(10) by hand
def test_bounded_q_target_hand_computed():
    q, r = torch.tensor([0.5, 0.5, 0.0, 0.5]), torch.tensor([0.3, 0.3, 0.3, 1.0])
    q_next = torch.tensor([0.5, 0.5, 0.0, 1.0])
    no_boot = torch.tensor([False, True, False, False])
    lr = torch.tensor([0.5, 0.5, 0.5, 1.0])
    q_new, td = bounded_q_target(q, r, q_next, no_boot, 0.5, 0.95)
    torch.testing.assert_close(td[:3], torch.tensor([0.3 + 0.475 - 0.5, 0.3 - 0.5, 0.3]))
    torch.testing.assert_close(q_new[:3], torch.tensor([0.5 + 0.5 * 0.275 * 0.5, 0.5 - 0.5 * 0.2 * 0.5, 0.15]))
    # 0.5 + 1 * (1 + 1 - 0.5) * 0.5 = 1.25, clipped to 1 (eq. 9 then the bound)
    assert bounded_q_target(q[3:], r[3:], q_next[3:], no_boot[3:], float(lr[3]), 1.0)[0].item() == 1.0


@pytest.mark.parametrize("initial_q, done, expected", [(0.0, False, 0.15), (0.5, False, 0.56875), (0.5, True, 0.45)])
def test_update_encodes_bounded_q_as_reward_vector(initial_q, done, expected):
    """An empty network reads Q = initial_q everywhere; the learned node holds R = (Q_new, 1 - Q_new) (eq. 10)."""
    policy = TDFalconPolicy(18, A, 1, "paper", initial_q=initial_q, seed=0)
    obs = rand_obs()
    metrics = policy.update(transition(obs, [[2]], 0.3, rand_obs(seed=1), done=done))
    assert policy.net.num_committed.tolist() == [1]
    torch.testing.assert_close(policy.net.weights[2][0, 0], torch.tensor([expected, 1 - expected]))
    torch.testing.assert_close(policy.net.weights[1][0, 0], torch.nn.functional.one_hot(torch.tensor(2), A).float())
    torch.testing.assert_close(policy.net.weights[0][0, 0], policy.encoder(obs[0, 0]))
    assert metrics["new_node_fraction"].item() == 1.0 and metrics["learned"].item() == 1
    torch.testing.assert_close(metrics["td_error"], torch.tensor(abs(expected - initial_q) / (0.5 * (1 - initial_q))))


def test_inactive_agents_do_not_learn():
    policy = TDFalconPolicy(18, A, 2, "paper", seed=0)
    td = transition(rand_obs(1, 2), [[1, 3]], 0.3, rand_obs(1, 2, seed=1), mask=[[True, False]])
    policy.update(td)
    assert policy.net.num_committed.tolist() == [1, 0]


def test_sarsa_uses_next_action_of_the_batch():
    torch.manual_seed(0)
    env = MinefieldEnv(num_agents=1, batch_size=[2], seed=3)
    policy = TDFalconPolicy.for_env(env, "paper", seed=0, td_rule="sarsa", initial_q=0.5)
    policy.update(env.rollout(60, policy, break_when_any_done=False))  # give Q some structure
    batch = env.rollout(2, policy, break_when_any_done=False)
    captured = []
    learn = policy.net.learn
    policy.net.learn = lambda inputs, mask=None, **kw: (captured.append(inputs[2][:, 0].clone()),
                                                        learn(inputs, mask, **kw))[1]
    q = policy.q_values(torch.stack((batch["agents", "observation"][:, 0, 0],
                                     batch["next", "agents", "observation"][:, 0, 0]), 1))
    policy.update(batch)
    a, a_next = batch["agents", "action"][:, 0, 0], batch["agents", "action"][:, 1, 0]
    q_sa, q_next = q[:, 0].gather(1, a[:, None])[:, 0], q[:, 1].gather(1, a_next[:, None])[:, 0]
    r = batch["next", "agents", "reward"][:, 0, 0, 0]
    no_boot = batch["next", "agents", "done"][:, 0, 0, 0]
    expected, _ = bounded_q_target(q_sa, r, q_next, no_boot, 0.5, 0.95)
    torch.testing.assert_close(captured[0], expected)


# ---------------------------------------------------------------------- acting
def test_forward_never_learns_and_writes_keys():
    env = MinefieldEnv(num_agents=3, batch_size=[2], seed=0)
    policy = TDFalconPolicy.for_env(env, "lab", seed=0)
    policy.update(env.rollout(10, policy, break_when_any_done=False))
    # every tensor of the state (weights, node counts, ε, trials); the extra state holds the
    # exploration generator, which acting consumes by design
    before = {k: v.clone() for k, v in policy.state_dict().items() if isinstance(v, torch.Tensor)}
    td = policy(env.reset())
    for _ in range(5):
        td = policy(td)
    after = {k: v for k, v in policy.state_dict().items() if isinstance(v, torch.Tensor)}
    assert before.keys() == after.keys() and all(torch.equal(before[k], after[k]) for k in before)
    assert td["agents", "action_value"].shape == (2, 3, A)
    assert td["agents", "action"].shape == (2, 3) and td["agents", "action"].dtype == torch.long


def test_masked_actions_never_chosen_and_ties_broken_at_random():
    G = 400
    policy = TDFalconPolicy(18, A, G, "paper", seed=0, epsilon=1.0)
    mask = torch.rand(G, A, generator=torch.Generator().manual_seed(0)) < 0.5
    mask[:, 4] = True  # at least one allowed action
    td = TensorDict(agents=TensorDict(observation=rand_obs(G, 1)[:, 0], action_mask=mask, batch_size=[G]),
                    batch_size=[])
    for eps in (1.0, 0.0):
        policy.epsilon.fill_(eps)
        actions = torch.cat([policy(td.clone())["agents", "action"] for _ in range(10)])
        assert mask.repeat(10, 1).gather(1, actions[:, None]).all()
        # an empty network has equal Q everywhere: greedy ties are broken at random, over every action
        assert torch.bincount(actions, minlength=A).min() > 0


def test_greedy_under_deterministic_exploration():
    torch.manual_seed(0)
    policy = TDFalconPolicy(18, A, 1, "paper", seed=0, epsilon=1.0)
    obs = rand_obs()
    for a in range(A):  # teach distinct values for the five actions of one state
        policy.update(transition(obs, [[a]], 0.1 * (a + 1), obs, done=True, root_done=[[False]]))
    td = TensorDict(agents=TensorDict(observation=obs, batch_size=[1, 1]), batch_size=[1])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        actions = {policy(td.clone())["agents", "action"].item() for _ in range(20)}
    assert actions == {int(policy(td.clone())["agents", "action_value"].argmax())} == {4}
    explored = {policy(td.clone())["agents", "action"].item() for _ in range(50)}
    assert len(explored) > 1  # ε = 1 explores


def test_epsilon_decays_once_per_trial_per_field():
    policy = TDFalconPolicy(18, A, 4, "paper", seed=0)  # 2 fields x 2 agents
    obs = rand_obs(2, 2)
    td = transition(obs, [[0, 1]], 0.2, obs, done=True, root_done=[[True], [False]])
    policy.update(td)
    torch.testing.assert_close(policy.epsilon, torch.tensor([0.598, 0.598, 0.6, 0.6]))
    assert policy.trials.tolist() == [1, 1, 0, 0]
    policy.epsilon.fill_(0.0005)
    policy.update(td)
    assert policy.epsilon[:2].tolist() == [0.0, 0.0]  # floor: epsilon_min = 0 in the paper's set


# ---------------------------------------------------------------------- TorchRL wiring
def test_collector_post_collect_hook_learns_online():
    from torchrl.collectors import Collector

    env = MinefieldEnv(num_agents=2, batch_size=[3], seed=1)
    policy = TDFalconPolicy.for_env(env, "lab", seed=0)
    seen = []

    def hook(batch):
        seen.append((batch.batch_size, int(batch["agents", "mask"].sum()), int(batch["next", "done"].sum())))
        seen[-1] += (policy.update(batch),)

    collector = Collector(env, policy, frames_per_batch=3, total_frames=3 * 80, post_collect_hook=hook)
    assert policy.net.num_committed.sum() == 0  # constructing the collector ran the policy, learning nothing
    for _ in collector:
        pass
    collector.shutdown()
    assert len(seen) == 80 and all(s[0] == torch.Size([3, 1]) for s in seen)
    assert sum(s[3]["learned"].item() for s in seen) == sum(s[1] for s in seen)
    assert policy.trials.sum().item() == 2 * sum(s[2] for s in seen) > 0
    assert (policy.net.num_committed > 0).all()


def test_state_dict_round_trip_of_a_grown_policy():
    env = MinefieldEnv(num_agents=1, batch_size=[2], seed=0)
    policy = TDFalconPolicy.for_env(env, "paper", seed=0, initial_capacity=2, rho=(0.95, 0.2, 0.5))
    policy.update(env.rollout(40, policy, break_when_any_done=False))
    fresh = TDFalconPolicy.for_env(env, "paper", seed=0, initial_capacity=2, rho=(0.95, 0.2, 0.5))
    fresh.load_state_dict(policy.state_dict())
    obs = env.reset()["agents", "observation"].reshape(2, -1)
    torch.testing.assert_close(fresh.q_values(obs), policy.q_values(obs))
    assert fresh.net.capacity == policy.net.capacity > 2


# ---------------------------------------------------------------------- configs and bad input
def test_named_configs():
    assert make_config("paper") == TDFalconConfig() == FALCON_CONFIGS["minefield"]
    p = make_config("pursuit")
    assert p.rho == (0.9, 0.9, 0.9) and p.epsilon_decay == 0.0004 and p.td_discount == 0.01
    lab = make_config("lab")
    assert lab.match_tracking and lab.overwrite_on_state_match and lab.initial_q == 0.5 and lab.alpha[0] == 0.1
    policy = TDFalconPolicy(18, A, 1, "lab", td_discount=0.9)
    assert policy.config.td_discount == 0.9 and policy.net.match_tracking and policy.net.uncommitted_value == 0.5


@pytest.mark.parametrize("kwargs, match", [
    (dict(config="nope"), "config='nope'"), (dict(td_discount=1.5), "td_discount"), (dict(epsilon=-0.1), "epsilon"),
    (dict(td_rule="td_lambda"), "td_rule"), (dict(lr=0.1), "unknown"), (dict(gamma=(0.5, 0.5, 0.5)), "sum"),
    (dict(rho=(0.5, 0.5)), "triple"), (dict(epsilon=0.1, epsilon_min=0.2), "epsilon_min"),
    (dict(value_learning="average"), "value_learning='average'"),
    (dict(readout=dict(tie_break="first")), "readout.tie_break='first'"),
    (dict(part_vigilance=()), "readout.part_vigilance"), (dict(readout=dict(prefer_parts=())), "unknown readout option"),
    (dict(readout="upper"), "must be a ReadoutConfig"), (dict(readout=dict(part_fallback=True)), "needs readout.part_vigilance"),
    (dict(td_learning_schedule="1/n"), "td_learning_schedule='1/n'"),
    (dict(initial_q=1.0), "initial_q=1.0 is a fixed point"),
])
def test_bad_configs(kwargs, match):
    with pytest.raises(ValueError, match=match):
        TDFalconPolicy(18, A, 1, **kwargs)


def test_bad_inputs():
    policy = TDFalconPolicy(18, A, 2, "paper")
    with pytest.raises(KeyError, match="observation"):
        policy(TensorDict(batch_size=[]))
    with pytest.raises(ValueError, match="num_networks=2"):
        policy(TensorDict(agents=TensorDict(observation=rand_obs(3, 1), batch_size=[3, 1]), batch_size=[3]))
    with pytest.raises(ValueError, match="outside"):
        policy(TensorDict(agents=TensorDict(observation=rand_obs(2, 1) * 2, batch_size=[2, 1]), batch_size=[2]))
    with pytest.raises(ValueError, match="ComplementCoder expects 18"):
        policy(TensorDict(agents=TensorDict(observation=torch.rand(2, 1, 7), batch_size=[2, 1]), batch_size=[2]))
    with pytest.raises(ValueError, match="batch_size"):
        policy.update(transition(rand_obs(3, 1), [[0]], 0.1, rand_obs(3, 1)))
    with pytest.raises(ValueError, match=r"outside \[0, 4\]"):
        policy.update(transition(rand_obs(2, 1), [[7]], 0.1, rand_obs(2, 1)))
    # the policy tests each observation once, naming its key, and the Q targets a reward gives
    with pytest.raises(ValueError, match=r"\('next', 'agents', 'observation'\) holds values outside"):
        policy.update(transition(rand_obs(2, 1), [[0]], 0.1, rand_obs(2, 1) * float("nan")))
    with pytest.raises(ValueError, match=r"\('agents', 'observation'\) holds values outside"):
        policy.update(transition(rand_obs(2, 1) + 1.5, [[0]], 0.1, rand_obs(2, 1)))
    with pytest.raises(ValueError, match="reward"):
        policy.update(transition(rand_obs(2, 1), [[0]], float("nan"), rand_obs(2, 1)))
    with pytest.raises(ValueError, match="observation_dim=20"):
        TDFalconPolicy(20, A, 1)


def test_reward_as_target_learns_the_reward_itself():
    """The lab code's rule under immediate rewards: Q_new = r, no TD formula."""
    policy = TDFalconPolicy(18, A, 1, "paper", reward_as_target=True, initial_q=0.5)
    policy.update(transition(rand_obs(), [[1]], 0.3, rand_obs(seed=1)))
    torch.testing.assert_close(policy.net.weights[2][0, 0], torch.tensor([0.3, 0.7]))
    assert make_config("lab").reward_as_target and not make_config("paper").reward_as_target
    vigilant = make_config("vigilant")  # the lab set, the TD target, reward vigilance 0.9
    assert not vigilant.reward_as_target and vigilant.rho == (0.2, 0.2, 0.9) and vigilant.match_tracking


def test_reward_as_target_reads_no_next_state_and_learns_as_the_full_target():
    """Under Q-learning with Q_new = r the update reads only Q(s, ·): it learns what the full
    TD path (SARSA, which still reads Q(s', ·)) learns from the same transitions, node for
    node, and its TD error is |r - Q(s, a)|."""
    obs = [rand_obs(seed=s) for s in range(6)]
    policies = {rule: TDFalconPolicy(18, A, 1, "paper", reward_as_target=True, initial_q=0.5, td_rule=rule, seed=0)
                for rule in ("q_learning", "sarsa")}
    queries = []
    reads = {rule: policy.q_values for rule, policy in policies.items()}
    fast = policies["q_learning"]
    fast.q_values = lambda o, **k: (queries.append(o.ndim), reads["q_learning"](o, **k))[1]
    for rule, policy in policies.items():
        for t in range(5):
            q = reads[rule](obs[t][0]).clone()
            m = policy.update(transition(obs[t], [[t % A]], 0.2 * t, obs[t + 1]))
            # TD_err is measured against the target the node learns, r, under either rule
            torch.testing.assert_close(m["td_error"], (0.2 * t - q[0, t % A]).abs())
    assert queries == [2] * 5  # one Q(s, ·) read per step, never the stacked [G, 2, A]
    a, b = policies.values()
    assert torch.equal(a.net.num_committed, b.net.num_committed)
    assert all(torch.equal(x, y) for x, y in zip(a.net.weights, b.net.weights))


@pytest.mark.parametrize("schedule", ["fixed", "visits"])
def test_zero_discount_reads_no_next_state_and_learns_as_the_full_target(schedule):
    """Under Q-learning with γ = 0 the update reads Q(s, ·) alone (one [G, A] query, no
    Q(s', ·)): it learns what the full path (SARSA with γ = 0, which reads Q(s', ·) beside
    Q(s, ·)) learns from the same transitions, node for node, and under either schedule."""
    obs = [rand_obs(seed=s) for s in range(8)]
    policies = {rule: TDFalconPolicy(18, A, 1, "paper", td_discount=0.0, initial_q=0.5, td_rule=rule, seed=0,
                                     td_learning_schedule=schedule, rho=(0.6, 0.2, 0.0))
                for rule in ("q_learning", "sarsa")}
    queries = []
    fast = policies["q_learning"]
    read = fast.q_values
    fast.q_values = lambda o, **k: (queries.append(o.ndim), read(o, **k))[1]
    for rule, policy in policies.items():
        for t in range(7):
            q = read(obs[t][0]).clone()
            m = policy.update(transition(obs[t], [[t % A]], 0.1 * t, obs[t + 1]))
            if rule == "q_learning":
                torch.testing.assert_close(m["td_error"], (0.1 * t - q[0, t % A]).abs())
    assert queries == [2] * 7  # one Q(s, ·) read per step, never the stacked [G, 2, A]
    a, b = policies.values()
    assert int(a.net.num_committed) > 1
    assert torch.equal(a.net.num_committed, b.net.num_committed)
    assert all(torch.equal(x, y) for x, y in zip(a.net.weights, b.net.weights))
    if schedule == "visits":
        assert torch.equal(a._node_learns(), b._node_learns()) and int(a._node_learns().sum()) == 7


def test_value_learning_replace_raises_q():
    """Eq. (5) with β = 1 keeps min(Q, Q_new); value_learning="replace" stores Q_new."""
    for rule, expected in (("fuzzy_and", [0.3, 0.4]), ("replace", [0.6, 0.4])):
        policy = TDFalconPolicy(18, A, 1, "paper", reward_as_target=True, value_learning=rule)
        obs, nxt = rand_obs(), rand_obs(seed=1)
        policy.update(transition(obs, [[1]], 0.3, nxt))
        policy.update(transition(obs, [[1]], 0.6, nxt))
        assert int(policy.net.num_committed) == 1  # the same node both times
        torch.testing.assert_close(policy.net.weights[2][0, 0], torch.tensor(expected))


@pytest.mark.parametrize("floor", [0.0, 0.3])
def test_visits_schedule_steps_by_one_over_the_learns_of_the_answering_node(floor):
    """``td_learning_schedule="visits"``: the k-th learn of a node (k = 1, 2, ...) steps by
    ``max(floor, 1/k)``, through the bounded rule; "fixed" keeps ``α``."""
    rewards = [0.3, 0.1, 0.2, 0.4, 0.0]
    policy = TDFalconPolicy(18, A, 1, "paper", td_discount=0.0, value_learning="replace", rho=(0.5, 0.2, 0.0),
                            td_learning_rate=floor, td_learning_schedule="visits", initial_q=0.5,
                            initial_capacity=2)
    obs, nxt = rand_obs(), rand_obs(seed=1)
    q = 0.5  # the uncommitted node's initial Q answers the first read
    for k, r in enumerate(rewards, start=1):
        policy.update(transition(obs, [[1]], r, nxt))
        alpha = max(floor, 1.0 / k)
        q = q + alpha * (r - q) * (1 - q)
        assert int(policy.net.num_committed) == 1  # one node learns every time
        torch.testing.assert_close(policy.net.weights[2][0, 0], torch.tensor([q, 1 - q]))
    assert policy.node_learns[0, :2].tolist() == [len(rewards), 0]
    fresh = TDFalconPolicy(18, A, 1, "paper", td_learning_schedule="visits", initial_capacity=2)
    fresh.load_state_dict(policy.state_dict())
    assert torch.equal(fresh.node_learns, policy.node_learns)
    fixed = TDFalconPolicy(18, A, 1, "paper", td_discount=0.0, value_learning="replace", rho=(0.5, 0.2, 0.0),
                           td_learning_rate=0.5, initial_q=0.5)
    fixed.update(transition(obs, [[1]], 0.3, nxt))
    fixed.update(transition(obs, [[1]], 0.1, nxt))
    q = 0.5 + 0.5 * (0.3 - 0.5) * 0.5
    q = q + 0.5 * (0.1 - q) * (1 - q)
    torch.testing.assert_close(fixed.net.weights[2][0, 0], torch.tensor([q, 1 - q]))
    assert not hasattr(fixed, "node_learns")


def test_visits_schedule_counts_only_the_active_networks_node_rows():
    """Counts follow the node each network learned into, for a masked and a subset update alike."""
    env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
    policy = TDFalconPolicy.for_env(env, "paper", seed=0, initial_capacity=2, td_learning_schedule="visits",
                                    rho=(0.95, 0.2, 0.5))
    metrics = policy.update(env.rollout(30, policy, break_when_any_done=False))
    learns = policy.node_learns
    assert learns.shape[1] == policy.net.capacity > 2
    assert int(learns.sum()) == int(metrics["learned"]) > 6 * 10  # one count per learned transition
    n = policy.net.num_committed
    rows = torch.arange(learns.shape[1])
    assert bool(((learns > 0) == (rows[None] < n[:, None])).all())  # exactly the committed nodes learned


def test_tie_break_upper_prefers_the_node_that_also_learned_better_values():
    """Two actions read Q = 0 (their nodes each absorbed a 0); ``tie_break="upper"`` takes the
    one whose node also absorbed 0.4, the default breaks the tie at random."""
    obs = rand_obs()
    td = TensorDict(agents=TensorDict(observation=obs, action_mask=torch.tensor([[[True, True, False, False, False]]]),
                                      batch_size=[1, 1]), batch_size=[1])
    picks = {}
    for rule in ("random", "upper"):
        policy = TDFalconPolicy(18, A, 1, "paper", reward_as_target=True, rho=(0.5, 0.2, 0.5), seed=0,
                                readout=dict(tie_break=rule))
        for action, rewards in ((0, (0.0,)), (1, (0.4, 0.0))):
            for r in rewards:
                policy.update(transition(obs, [[action]], r, obs))
        q, hi = policy.q_values(obs[0], upper=True)
        torch.testing.assert_close(q[0, :2], torch.zeros(2))
        torch.testing.assert_close(hi[0, :2], torch.tensor([0.0, 0.4]))
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            picks[rule] = {policy(td.clone())["agents", "action"].item() for _ in range(40)}
    assert picks["upper"] == {1} and picks["random"] == {0, 1}


def test_state_dict_carries_the_exploration_generator():
    from torchrl_falcon.envs import MinefieldEnv

    env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
    a = TDFalconPolicy.for_env(env, "lab", seed=1)
    td = env.reset()
    for _ in range(5):
        td = env.step_and_maybe_reset(a(td))[1]
    b = TDFalconPolicy.for_env(env, "lab", seed=99)
    b.load_state_dict(a.state_dict())
    probe = env.reset()
    for _ in range(5):  # same weights, same ε, same random stream: the same choices
        assert torch.equal(a(probe.clone())["agents", "action"], b(probe.clone())["agents", "action"])


def test_part_vigilance_names_env_parts():
    """``part_vigilance`` names the env's observation parts; they map to the encoded dims
    (a complement-coded minefield sonar: each dim and its complement)."""
    from torchrl_falcon.envs import PursuitEnv

    env = MinefieldEnv(num_agents=2, size=8, num_mines=4, batch_size=[2], seed=0)
    policy = TDFalconPolicy.for_env(env, "lab", seed=0, readout=dict(part_vigilance=(("vehicle_sonar", 0.8),)))
    assert policy.net.part_vigilance == ((tuple(i for d in range(5, 10) for i in (d, d + 10)), 0.8),)
    pursuit = PursuitEnv(num_predators=2, size=8, batch_size=[2], seed=0)
    policy = TDFalconPolicy.for_env(pursuit, "pursuit", complement_dims=(),
                                    readout=dict(part_vigilance=[["sonar", 1]]))
    assert policy.net.part_vigilance == ((tuple(range(2, 18)), 1.0),)  # after the 2 prey-distance dims
    assert policy.config.readout.part_vigilance == (("sonar", 1.0),)
    each = TDFalconPolicy.for_env(env, "lab",
                                  readout=dict(part_vigilance=(("mine_sonar[*]", 0.75), ("vehicle_sonar[4]", 0.5))))
    assert each.net.part_vigilance == tuple(((d, d + 10), 0.75) for d in range(5)) + (((9, 19), 0.5),)
    for bad in ("mine_sonar[5]", "mine_sonar[x]", "mine_sonar[1"):
        with pytest.raises(ValueError, match="'name\\[i\\]'"):
            TDFalconPolicy.for_env(env, "lab", readout=dict(part_vigilance=((bad, 0.8),)))
    with pytest.raises(ValueError, match="'radar'.*'mine_sonar'"):
        TDFalconPolicy.for_env(env, "lab", readout=dict(part_vigilance=(("radar", 0.8),)))
    with pytest.raises(ValueError, match="observation_parts"):
        TDFalconPolicy(18, 5, 2, "lab", readout=dict(part_vigilance=(("mine_sonar", 0.8),)))
    with pytest.raises(ValueError, match="sum to 17 dims"):
        TDFalconPolicy(18, 5, 2, "lab", observation_parts={"a": 9, "b": 8},
                       readout=dict(part_vigilance=(("a", 0.8),)))
    for bad in ((("mine_sonar", 1.2),), (("mine_sonar", 0.5), ("mine_sonar", 0.6)), ("mine_sonar",)):
        with pytest.raises(ValueError, match="part_vigilance"):
            TDFalconPolicy.for_env(env, "lab", readout=dict(part_vigilance=bad))
    # readout.prefer names parts the same way, and its errors name it
    prefer = TDFalconPolicy.for_env(env, "lab",
                                    readout=dict(part_vigilance=(("mine_sonar[*]", 0.6),),
                                                 prefer=(("target_bearing", 1.0),)))
    assert prefer.net.readout_prefer == ((tuple(range(20, 28)), 1.0),)  # the bearing one-hot, after 20 sonar dims
    assert len(prefer.net.part_vigilance) == 5
    with pytest.raises(ValueError, match="readout.prefer names the part 'radar'"):
        TDFalconPolicy.for_env(env, "lab", readout=dict(prefer=(("radar", 1.0),)))
    with pytest.raises(ValueError, match="readout.prefer"):
        TDFalconPolicy.for_env(env, "lab", readout=dict(prefer=(("target_bearing", 2.0),)))


def test_complemented_parts_pair_each_sonar_bit_with_its_complement():
    """In a pursuit observation the sonar holds 8 bits, then their 8 complements
    (``env.complemented_parts``): ``"sonar[j]"`` is bit ``j`` with its complement, and
    ``"sonar[@?]"`` keeps the sonar cell of each move in the fallback, none for the stay."""
    from torchrl_falcon.envs import PursuitEnv
    from torchrl_falcon.envs.prey import STAY

    env = PursuitEnv(num_predators=2, size=8, batch_size=[2], seed=0)  # prey distance (2 dims), then the sonar
    assert env.complemented_parts == ("sonar",)
    policy = TDFalconPolicy.for_env(env, "pursuit", complement_dims=(),
                                    readout=dict(part_vigilance=(("sonar[*]", 1.0), ("sonar[3]", 0.5))))
    assert policy.net.part_vigilance == tuple(((2 + j, 10 + j), 1.0) for j in range(8)) + (((5, 13), 0.5),)
    whole = TDFalconPolicy.for_env(env, "pursuit", complement_dims=(), readout=dict(part_vigilance=(("sonar", 1.0),)))
    assert whole.net.part_vigilance == ((tuple(range(2, 18)), 1.0),)  # the whole part is unchanged
    with pytest.raises(ValueError, match="one of its 8 inputs, with its complement"):
        TDFalconPolicy.for_env(env, "pursuit", complement_dims=(), readout=dict(part_vigilance=(("sonar[8]", 1.0),)))
    parts = (("sonar[*]", 1.0), ("prey_bearing", 1.0))
    keep = TDFalconPolicy.for_env(env, "pursuit", complement_dims=(),
                                  readout=dict(part_vigilance=parts, part_fallback=True,
                                               fallback_keep=("sonar[@?]", "prey_bearing")))
    assert keep.net.readout_fallback_keep == tuple((j, 8) for j in range(8)) + ((8,),)  # the stay keeps the bearing
    assert len(keep.net.readout_fallback_keep) == STAY + 1
    assert keep(env.reset())["agents", "action"].shape == (2, 2)
    with pytest.raises(ValueError, match="'sonar\\[8\\]'"):  # [@] wants a part for every action, the stay too
        TDFalconPolicy.for_env(env, "pursuit", complement_dims=(),
                               readout=dict(part_vigilance=parts, part_fallback=True, fallback_keep=("sonar[@]",)))
    with pytest.raises(ValueError, match="no action has a part of"):  # a misspelt optional part is not dropped
        TDFalconPolicy.for_env(env, "pursuit", complement_dims=(),
                               readout=dict(part_vigilance=parts, part_fallback=True, fallback_keep=("sonr[@?]",)))
    with pytest.raises(ValueError, match="complemented_parts"):
        TDFalconPolicy.for_env(env, "pursuit", complement_dims=(), complemented_parts=("radar",),
                               readout=dict(part_vigilance=parts))
    with pytest.raises(ValueError, match="complemented_parts"):  # checked when no part is tested, too
        TDFalconPolicy.for_env(env, "pursuit", complement_dims=(), complemented_parts=("radar",))
    with pytest.raises(ValueError, match="complemented_parts=.*observation's parts are unknown"):
        TDFalconPolicy(env.observation_dim, STAY + 1, 2, complement_dims=(), complemented_parts=("sonar",))


def test_lookahead_values_replace_q_when_acting_only():
    """The env's lookahead aid (NaN: no say) overrides the predicted Q in forward; learning ignores it."""
    from tensordict import TensorDict

    policy = TDFalconPolicy(18, A, 2, "lab", seed=0)  # empty: every Q reads initial_q = 0.5
    nan = float("nan")
    look = torch.tensor([[[nan, nan, nan, 1.0, nan], [0.0, nan, 0.0, 0.0, 0.0]]])
    td = TensorDict({("agents", "observation"): rand_obs(1, 2), ("agents", "lookahead"): look}, [1])
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        out = policy(td.clone())
    assert out["agents", "action"].tolist() == [[3, 1]]  # onto the target; the one move not onto a mine
    torch.testing.assert_close(out["agents", "action_value"][0, 1], torch.tensor([0.0, 0.5, 0.0, 0.0, 0.0]))
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        plain = policy(td.exclude(("agents", "lookahead")))
    assert torch.equal(plain["agents", "action_value"], torch.full((1, 2, A), 0.5))
    with pytest.raises(ValueError, match="lookahead"):
        policy(TensorDict({("agents", "observation"): rand_obs(1, 2),
                           ("agents", "lookahead"): torch.zeros(1, 2, A - 1)}, [1]))


def test_readout_fallback_keep_names_the_part_of_each_move():
    """``"name[@]"`` is the part ``name[a]`` for move ``a``, a plain name is kept for every move,
    and names that part_vigilance does not test, or a keep without the fallback, fail early."""
    env = MinefieldEnv(num_agents=2, batch_size=[2], seed=0)
    parts = (("mine_sonar[*]", 0.6), ("vehicle_sonar[*]", 0.6), ("target_bearing", 1.0))
    policy = TDFalconPolicy.for_env(env, "lab",
                                    readout=dict(part_vigilance=parts, part_fallback=True,
                                                 fallback_keep=("mine_sonar[@]", "target_bearing")))
    assert policy.net.readout_fallback_keep == tuple((a, 10) for a in range(5))  # ray a, then the bearing
    td = policy(env.reset())
    assert td["agents", "action"].shape == (2, 2)
    with pytest.raises(ValueError, match="'target_bearing\\[0\\]'"):
        TDFalconPolicy.for_env(env, "lab",
                               readout=dict(part_vigilance=parts, part_fallback=True,
                                            fallback_keep=("target_bearing[@]",)))
    with pytest.raises(ValueError, match="needs readout.part_fallback=True"):
        TDFalconPolicy.for_env(env, "lab", readout=dict(part_vigilance=parts, fallback_keep=("mine_sonar[@]",)))
    with pytest.raises(ValueError, match="distinct part names"):
        TDFalconPolicy.for_env(env, "lab",
                               readout=dict(part_vigilance=parts, part_fallback=True,
                                            fallback_keep=("mine_sonar[@]", "mine_sonar[@]")))


def test_initial_q_one_is_refused_because_the_bounded_rule_cannot_lower_it():
    """At Q = 1 the bounded rule's step is 0 whatever the reward, which is why initial_q=1.0
    is refused; just below 1 a reward of 0 lowers the value, and with reward_as_target
    (the target is the reward itself) 1.0 is allowed."""
    q, r, nxt, stop = torch.tensor([1.0, 0.99]), torch.zeros(2), torch.zeros(2), torch.tensor([True, True])
    q_new, _ = bounded_q_target(q, r, nxt, stop, 1.0, 0.01)
    assert q_new[0] == 1.0 and q_new[1] < 0.99
    assert TDFalconConfig(initial_q=1.0, reward_as_target=True).initial_q == 1.0
    assert TDFalconConfig(initial_q=0.99).initial_q == 0.99


@pytest.mark.parametrize("td_update", ["bounded", "plain"])
def test_a_value_of_one_is_lowered_only_by_the_plain_update(td_update):
    """A node that learned Q = 1 (a first target of 1 at α = 1) then learns a reward of 0 on the
    same (state, action): the bounded rule's step is 0 at Q = 1, so the node keeps 1 and the
    target of 1 is learned again; the plain rule moves it to the sample mean 0.5."""
    policy = TDFalconPolicy(18, A, 1, "lab", seed=0, td_update=td_update, reward_as_target=False, td_discount=0.0,
                            initial_q=0.0, td_learning_schedule="visits", value_learning="replace",
                            td_learning_rate=0.05)
    obs = rand_obs()
    for reward in (1.0, 0.0):
        policy.update(transition(obs, [[2]], reward, rand_obs(seed=1), done=True))
    assert policy.net.num_committed.tolist() == [1]
    q = policy.net.weights[2][0, 0, 0].item()
    assert q == (1.0 if td_update == "bounded" else 0.5)
    with pytest.raises(ValueError, match="td_update='clipped' is not valid"):
        TDFalconConfig(td_update="clipped")
