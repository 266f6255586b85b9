"""The BP and RPROP Q-learning baselines: networks, optimizers, targets, configs, resume, learning."""
from __future__ import annotations

import pytest
import torch
from torchrl.checkpoint import Checkpoint
from torchrl.modules import MLP

from torchrl_falcon.envs import MinefieldEnv
from torchrl_falcon.modules.q_network import QNetwork
from torchrl_falcon.trainers import ExperimentConfig, Trainer, apply_overrides
from torchrl_falcon.trainers.q_learner import BPConfig, QLearner, RPROPConfig, step_rows

torch.set_num_threads(1)


def rollout(learner, env, td, steps):
    """Act and learn ``steps`` env steps; return the actions taken and the last td."""
    actions = []
    for _ in range(steps):
        td = learner.policy(td)
        actions.append(td["agents", "action"].clone())
        step, td = env.step_and_maybe_reset(td)
        learner.update(step)
    return torch.stack(actions), td


# ---------------------------------------------------------------- stacked networks and optimizers
@pytest.mark.parametrize("make", [lambda ps: torch.optim.SGD(ps, lr=0.25, momentum=0.5),
                                  lambda ps: torch.optim.Rprop(ps, lr=0.25)], ids=["sgd", "rprop"])
def test_stacked_optimizer_equals_separate_optimizers(make):
    """One optimizer over [G, ...] parameters stepped with step_rows == G optimizers, each stepped when due."""
    G, gen = 4, torch.Generator().manual_seed(0)
    stacked = torch.nn.Parameter(torch.randn(G, 3, 2, generator=gen))
    separate = [torch.nn.Parameter(stacked.detach()[g].clone()) for g in range(G)]
    opt, opts = make([stacked]), [make([p]) for p in separate]
    stacked.grad = torch.zeros_like(stacked)
    opt.step()  # creates the state at its initial value, as QLearner does
    for t in range(12):
        x = torch.randn(G, 2, generator=gen)
        due = torch.rand(G, generator=gen) < 0.6
        stacked.grad = None
        ((stacked @ x[..., None]).squeeze(-1).sin().sum(-1) * due).sum().backward()
        step_rows(opt, due)
        for g in range(G):
            if due[g]:
                opts[g].zero_grad()
                (separate[g] @ x[g]).sin().sum().backward()
                opts[g].step()
    torch.testing.assert_close(stacked.detach(), torch.stack([p.detach() for p in separate]), rtol=1e-6, atol=1e-6)


@pytest.mark.parametrize("architecture", ["state_action", "state"])
def test_q_network_is_separate_mlps(architecture):
    """Network g of the stacked MultiAgentMLP is a plain torchrl MLP holding row g of the parameters."""
    B, K, D, A = 2, 3, 18, 5
    net = QNetwork(D, A, B, K, architecture=architecture, hidden=7)
    obs = torch.rand(4, B, K, D)
    q = net(obs)
    pairs = architecture == "state_action"
    for b in range(B):
        for k in range(K):
            g = b * K + k
            mlp = MLP(in_features=D + A if pairs else D, out_features=1 if pairs else A, depth=1, num_cells=7,
                      activation_class=torch.nn.Sigmoid, activate_last_layer=True)
            mlp.load_state_dict({name: p[g] for name, p in net.mlp.params.flatten_keys(".").items()})
            if pairs:
                x = torch.cat((obs[:, b, k, None].expand(4, A, D), torch.eye(A).expand(4, A, A)), -1)
                expected = mlp(x)[..., 0]
            else:
                expected = mlp(obs[:, b, k])
            torch.testing.assert_close(q[:, b, k], expected)


@pytest.mark.parametrize("share", [False, True], ids=["own", "shared"])
@pytest.mark.parametrize("architecture", ["state_action", "state"])
def test_stacked_forward_is_the_multi_agent_mlp(architecture, share):
    """QNetwork's one-bmm-per-layer pass gives MultiAgentMLP's own (vmapped) values, bit for bit
    for one network per agent with no leading dims (acting), and its gradients to float
    rounding (the vmap reduces the bias gradients, and with leading dims or agents folded into a
    shared network batches its matmul per row, in other orders)."""
    B, K, D, A = 3, 2, 18, 5
    for lead in ((), (7,)):
        torch.manual_seed(1)
        net = QNetwork(D, A, B, K, architecture=architecture, hidden=11, share_params=share)
        obs = torch.rand(*lead, B, K, D, generator=torch.Generator().manual_seed(2))
        if architecture == "state_action":  # MultiAgentMLP wants the networks at dim -2: [..., A, (K,) G, D + A]
            x = torch.cat((obs.unsqueeze(-2).expand(*lead, B, K, A, D), torch.eye(A).expand(*lead, B, K, A, A)), -1)
            if share:
                q_ref = net.mlp(x.permute(*range(len(lead)), -2, -3, -4, -1))[..., 0]
                q_ref = q_ref.permute(*range(len(lead)), -1, -2, -3)
            else:
                q_ref = net.mlp(x.reshape(*lead, B * K, A, D + A).transpose(-2, -3))[..., 0]
                q_ref = q_ref.transpose(-1, -2).reshape(*lead, B, K, A)
        elif share:
            q_ref = net.mlp(obs.transpose(-2, -3)).transpose(-2, -3)
        else:
            q_ref = net.mlp(obs.reshape(*lead, B * K, D)).reshape(*lead, B, K, A)
        grads_ref = torch.autograd.grad(q_ref.square().sum(), list(net.parameters()))
        q = net(obs)
        grads = torch.autograd.grad(q.square().sum(), list(net.parameters()))
        assert q.shape == (*lead, B, K, A)
        exact = not lead and not share
        assert torch.equal(q, q_ref) if exact else torch.allclose(q, q_ref, rtol=1e-6, atol=1e-7)
        for grad, ref in zip(grads, grads_ref):
            torch.testing.assert_close(grad, ref, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("options", [dict(discount=0.0), dict(discount=0.9),
                                     dict(discount=0.9, target_network=True, target_update_interval=2),
                                     dict(discount=0.9, bootstrap_truncated=True)],
                         ids=["immediate", "delayed", "target", "bootstrap"])
def test_squared_errors_are_dqn_loss(options):
    """QLearner's TD errors equal TorchRL's DQNLoss (l2, TD0, the loss mask, HardUpdate's target),
    bit for bit, on memories of steps where some agents have ended and some fields reset."""
    from torchrl.objectives import DQNLoss, HardUpdate, ValueEstimators

    env = MinefieldEnv(num_agents=3, size=8, num_mines=6, batch_size=[4], seed=2)
    learner = QLearner(env, RPROPConfig(replay_size=60, steps_per_update=7, **options), seed=0)
    g = "agents"
    loss = DQNLoss(learner.value_network, loss_function="l2", delay_value=learner.target_qnet is not None,
                   action_space="categorical", reduction="none")
    loss.set_keys(action_value=(g, "action_value"), action=(g, "action"), value=(g, "chosen_action_value"),
                  reward=(g, "reward"), done=(g, "done"),
                  terminated=(g, "terminated" if options.get("bootstrap_truncated") else "done"))
    loss.loss_mask_key = (g, "mask")
    loss.make_value_estimator(ValueEstimators.TD0, gamma=learner.discount)
    updater = HardUpdate(loss, value_network_update_interval=2) if learner.target_qnet is not None else None
    td, steps = env.reset(), []
    for t in range(40):
        step, td = env.step_and_maybe_reset(learner.policy(td))
        steps.append(step.select(*learner._keys))
        learner.update(step)
        if updater is not None and (t + 1) % 7 == 0:
            updater.step()
        memory = torch.stack(steps[-10:])
        assert torch.equal(learner._squared_errors(memory), loss(memory.clone())["loss"]), t
        one = steps[-1].unsqueeze(0)
        assert torch.equal(learner._squared_errors(one), loss(one.clone())["loss"]), t
    assert not memory["agents", "mask"].all() and memory["next", "done"].any()


def test_shared_parameters_one_network_per_field():
    net = QNetwork(18, 5, num_fields=2, num_agents=3, share_params=True)
    assert net.mlp.params["0", "weight"].shape[0] == 2
    obs = torch.rand(2, 1, 18).expand(2, 3, 18)
    q = net(obs)
    torch.testing.assert_close(q[:, 0], q[:, 2])  # same field, same state: same Q
    assert not torch.allclose(q[0], q[1])


# ---------------------------------------------------------------- acting
@pytest.mark.parametrize("epsilon", [0.0, 1.0])
def test_masked_actions_never_chosen(epsilon):
    env = MinefieldEnv(num_agents=4, size=5, num_mines=2, batch_size=[6], seed=3)
    learner = QLearner(env, BPConfig(epsilon=epsilon, epsilon_min=0.0), seed=0)
    td = env.reset()
    for _ in range(40):
        td = learner.policy(td)
        mask = td["agents", "action_mask"]
        assert mask.gather(-1, td["agents", "action"][..., None]).all()
        if epsilon == 0.0:  # greedy: the best allowed action
            q = td["agents", "action_value"].masked_fill(~mask, -torch.inf)
            assert torch.equal(td["agents", "action"], q.argmax(-1))
        step, td = env.step_and_maybe_reset(td)
        learner.update(step)


def test_epsilon_decays_per_trial_like_td_falcon():
    env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
    learner = QLearner(env, RPROPConfig(), seed=0)
    td = env.reset()
    ended = torch.zeros(3, dtype=torch.long)
    for _ in range(40):
        step, td = env.step_and_maybe_reset(learner.policy(td))
        learner.update(step)
        ended += step["next", "done"].reshape(-1).long()
    expected = (0.6 - 0.002 * ended.float())[:, None].expand(3, 2)
    torch.testing.assert_close(learner.epsilon(), expected)


# ---------------------------------------------------------------- learning rule
@pytest.mark.parametrize("name", ["bp", "rprop"])
def test_one_update_moves_q_toward_its_target(name):
    env = MinefieldEnv(num_agents=4, size=8, num_mines=8, batch_size=[4], seed=1)
    cls = BPConfig if name == "bp" else RPROPConfig
    learner = QLearner(env, cls(lr=0.01, momentum=0.0, steps_per_update=1, replay_size=0, discount=0.9), seed=0)
    td = env.reset()
    for _ in range(200):  # act until some agents have ended (inactive) while others go on
        step, td = env.step_and_maybe_reset(learner.policy(td))
        if step["agents", "mask"].any() and (~step["agents", "mask"]).any():
            break
    step = step.select(*learner._keys)
    with torch.no_grad():
        q_s = learner.qnet(step["agents", "observation"])
        q_next = learner.qnet(step["next", "agents", "observation"]).masked_fill(
            ~step["next", "agents", "action_mask"], -torch.inf).amax(-1)
        reward, done = step["next", "agents", "reward"][..., 0], step["next", "agents", "done"][..., 0]
        target = torch.where(done, reward, reward + 0.9 * q_next)  # env default: immediate, γ set to 0.9
        action = step["agents", "action"][..., None]
        before = q_s.gather(-1, action)[..., 0]
    weights = [p.detach().clone() for p in learner.params]
    learner.update(step)
    with torch.no_grad():
        after = learner.qnet(step["agents", "observation"]).gather(-1, action)[..., 0]
    active = step["agents", "mask"]
    assert active.any() and (~active).any()
    assert ((after - target).abs() < (before - target).abs())[active].all()
    # inactive agents' networks did not move at all
    inactive = (~active).reshape(-1)
    for w, p in zip(weights, learner.params):
        assert torch.equal(w[inactive], p.detach()[inactive])


def test_batch_of_one_trial():
    """steps_per_update=0: a field's network changes exactly when that field's trial ends."""
    env = MinefieldEnv(num_agents=1, batch_size=[3], seed=0)
    learner = QLearner(env, RPROPConfig(replay_size=0, steps_per_update=0), seed=0)
    td = env.reset()
    w, trials = learner.params[0].detach().clone(), 0
    for _ in range(120):
        step, td = env.step_and_maybe_reset(learner.policy(td))
        learner.update(step)
        moved = (learner.params[0].detach() != w).flatten(1).any(-1)
        ended = step["next", "done"].reshape(-1)
        assert torch.equal(moved, ended)
        w, trials = learner.params[0].detach().clone(), trials + int(ended.sum())
    assert trials > 5


def test_rprop_full_batch_on_its_memory_every_30_steps():
    env = MinefieldEnv(num_agents=2, batch_size=[2], seed=0)
    learner = QLearner(env, RPROPConfig(replay_size=40), seed=0)
    td = env.reset()
    w = learner.params[0].detach().clone()
    for t in range(1, 91):
        step, td = env.step_and_maybe_reset(learner.policy(td))
        learner.update(step)
        moved = bool((learner.params[0].detach() != w).any())
        assert moved == (t % 30 == 0), t
        assert len(learner.replay) == min(t, 40)
        w = learner.params[0].detach().clone()


# ---------------------------------------------------------------- configs
@pytest.mark.parametrize("bad, match", [
    (["learner=bp", "learner.optimizer=adam"], r"optimizer='adam' is not valid; expected one of \('sgd', 'rprop'\)"),
    (["learner=bp", "learner.hidden=0"], r"hidden=0 must be an int >= 1"),
    (["learner=rprop", "learner.hidden=-4"], r"hidden=-4 must be an int >= 1"),
    (["learner=bp", "learner.hidden=many"], r"learner.hidden='many' must be an int"),
    (["learner=bp", "learner.architecture=conv"], r"architecture='conv' is not valid"),
    (["learner=bp", "learner.lr=0"], r"lr=0.0 must be a number > 0"),
    (["learner=bp", "learner.discount=1.5"], r"discount=1.5 must be a number in \[0.0, 1.0\]"),
    (["learner=rprop", "learner.rprop_etas=1.2,0.5"], r"rprop_etas"),
    (["learner=bp", "learner.colour=red"], r"unknown option 'learner.colour'"),
])
def test_config_errors_name_parameter_value_and_valid(bad, match):
    with pytest.raises(ValueError, match=match):
        apply_overrides(ExperimentConfig(), bad)


def test_config_overrides_and_defaults():
    cfg = apply_overrides(ExperimentConfig(), ["learner=bp", "learner.hidden=12", "learner.target_network=true"])
    assert (cfg.learner_options.hidden, cfg.learner_options.target_network) == (12, True)
    bp, rprop = BPConfig(), RPROPConfig()
    assert (bp.hidden, bp.optimizer, bp.lr, bp.momentum, bp.steps_per_update) == (36, "sgd", 0.25, 0.5, 1)
    assert (rprop.hidden, rprop.optimizer, rprop.lr) == (21, "rprop", 0.25)
    assert (rprop.steps_per_update, rprop.replay_size, rprop.replay_batch) == (30, 1000, 0)


# ---------------------------------------------------------------- checkpoints
@pytest.mark.parametrize("options", [dict(), dict(target_network=True, target_update_interval=3),
                                     dict(replay_size=50, replay_batch=4), dict(share_params=True)],
                         ids=["online", "target", "replay", "shared"])
@pytest.mark.parametrize("cls", [BPConfig, RPROPConfig], ids=["bp", "rprop"])
def test_checkpoint_resumes_mid_trial_bit_exactly(tmp_path, cls, options):
    def make(seed):
        env = MinefieldEnv(num_agents=2, batch_size=[3], seed=4)
        return env, QLearner(env, cls(**options), seed=seed)

    env_a, a = make(0)
    _, td_a = rollout(a, env_a, env_a.reset(), 17)  # mid-trial for some fields: pending gradients
    Checkpoint(env=env_a, learner=a).save(tmp_path / "ckpt")
    env_b, b = make(99)
    Checkpoint(env=env_b, learner=b).load(tmp_path / "ckpt")
    td_b = td_a.clone()
    acts_a, _ = rollout(a, env_a, td_a, 25)
    acts_b, _ = rollout(b, env_b, td_b, 25)
    assert torch.equal(acts_a, acts_b)
    for p, q in zip(a.params, b.params):
        assert torch.equal(p, q)


def test_trainer_resume_is_bit_exact_for_rprop(tmp_path):
    def cfg(name, *extra):
        return apply_overrides(ExperimentConfig(), ["learner=rprop", "agents=2", "trials=8", "seeds=2", "window=4",
                                                    "checkpoint_every=3", "progress=false", "logging.figures=false",
                                                    f"out={tmp_path / name}", *extra])

    straight = Trainer(cfg("a")).train()

    def stop(trainer, rows):
        if int(trainer.recorder.completed().min()) >= 3:
            trainer._stop = True

    with pytest.raises(KeyboardInterrupt):
        Trainer(cfg("b"), callbacks=[stop]).train()
    resumed = Trainer(apply_overrides(ExperimentConfig(), [f"resume={tmp_path / 'b'}"])).train()
    drop = ("wall_time_s", "agent_steps_per_s")
    assert {k: v for k, v in resumed.items() if k not in drop} == {k: v for k, v in straight.items() if k not in drop}


# ---------------------------------------------------------------- it learns
def _success(tmp_path, learner, trials, field, *extra):
    cfg = apply_overrides(ExperimentConfig(), [f"learner={learner}", f"trials={trials}", *field, "agents=1",
                                               "seeds=8", "window=50", "progress=false", "logging.figures=false",
                                               "logging.loggers=", "threads=1", f"out={tmp_path / learner}", *extra])
    return Trainer(cfg).train()["success"]


def test_rprop_learns_on_a_tiny_field(tmp_path):
    """The default RPROP learner on a 6x6 field with 2 mines: ~0.85 after 400 trials, random ~0.23."""
    field = ["env.size=6", "env.num_mines=2", "env.max_steps=12"]
    random = _success(tmp_path, "random", 100, field)
    learned = _success(tmp_path, "rprop", 400, field)
    assert learned > random + 0.3, (learned, random)


def test_bp_learns_on_a_tiny_field(tmp_path):
    """BP (SGD lr 0.25, momentum 0.5, online) with the DQN head and a linear output, on a 5x5
    field without mines: ~0.45 after 400 trials, random ~0.28. With the paper's (state, action)
    input and sigmoid output, online BP needs far more updates than 400 trials give (the paper's
    BP is at 17.6% after 3000 trials on the real field); see docs/results/minefield.md."""
    field = ["env.size=5", "env.num_mines=0", "env.max_steps=8"]
    random = _success(tmp_path, "random", 100, field)
    learned = _success(tmp_path, "bp", 400, field, "learner.architecture=state", "learner.output=linear")
    assert learned > random + 0.1, (learned, random)


def test_lookahead_aid_steers_the_acting_policy_not_the_value_network():
    from torchrl.envs.utils import ExplorationType, set_exploration_type

    env = MinefieldEnv(num_agents=2, size=8, num_mines=8, batch_size=[3], seed=0, lookahead=True)
    learner = QLearner(env, RPROPConfig(), seed=0)
    td = env.reset()
    look = torch.full((3, 2, 5), float("nan"))
    look[..., 4] = 1.0  # pretend every right turn reaches the target
    td["agents", "lookahead"] = look
    td["agents", "action_mask"] = torch.ones(3, 2, 5, dtype=torch.bool)
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        acted = learner.policy(td.clone())
    assert (acted["agents", "action"] == 4).all() and (acted["agents", "action_value"][..., 4] == 1.0).all()
    valued = learner.value_network(td.clone())  # what DQNLoss reads: the network's own Q
    assert not (valued["agents", "action_value"][..., 4] == 1.0).any()


def test_turns_memory_packs_each_agents_own_rows_with_the_same_gradient():
    """Under turns a memory of M env steps holds about M / K transitions of each agent; the
    loss runs on those rows only (``_active_rows``), and every network's gradient and the
    summed squared TD error are those of the unpacked memory."""
    from torchrl_falcon.envs import PursuitEnv

    env = PursuitEnv(num_predators=4, size=8, state="cat", prey_policy="stationary", move_order="turns",
                     max_steps=6, batch_size=[3], seed=0)
    learner = QLearner(env, RPROPConfig(replay_size=40, steps_per_update=1000), seed=0)
    td = env.reset()
    for _ in range(40):
        step, td = env.step_and_maybe_reset(learner.policy(td))
        learner.update(step)
    memory = learner.replay[:]
    active = memory["agents", "mask"].bool()
    packed = learner._active_rows(memory)
    keep = int(active.sum(0).max())
    assert packed.batch_size == torch.Size([keep, 3]) and keep <= 0.75 * 40
    assert torch.equal(packed["agents", "mask"].sum(0), active.sum(0))  # every active row kept, once
    # each agent's kept rows are its active ones, in their order
    b, k = 1, 2
    rows = active[:, b, k].nonzero()[:, 0]
    torch.testing.assert_close(packed["agents", "observation"][:len(rows), b, k], memory["agents", "observation"][rows, b, k])
    torch.testing.assert_close(packed["next", "agents", "reward"][:len(rows), b, k],
                               memory["next", "agents", "reward"][rows, b, k])
    grads = {}
    for fraction in (0.0, QLearner.pack_fraction):  # 0: never pack
        for p in learner.params:
            p.grad.zero_()
        learner.pack_fraction = fraction
        out = learner._accumulate(memory)
        grads[fraction] = ([p.grad.clone() for p in learner.params], out)
    (g0, (sq0, n0)), (g1, (sq1, n1)) = grads.values()
    assert n0 == n1 == int(active.sum()) and sq1 == pytest.approx(sq0, rel=1e-5)
    assert any(bool(g.abs().sum() > 0) for g in g0)
    for a, b_ in zip(g0, g1):
        torch.testing.assert_close(a, b_, rtol=1e-5, atol=1e-7)
    simultaneous = PursuitEnv(num_predators=4, size=8, state="cat", batch_size=[3], seed=0)
    full = QLearner(simultaneous, RPROPConfig(replay_size=40), seed=0)
    td = simultaneous.reset()
    for _ in range(10):
        step, td = simultaneous.step_and_maybe_reset(full.policy(td))
        full.update(step)
    mem = full.replay[:]
    assert full._active_rows(mem) is mem  # every agent active in most steps: nothing to pack
