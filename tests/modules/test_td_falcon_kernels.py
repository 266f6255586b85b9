"""TD-FALCON's compiled act and learn against its torch code: the same actions, values,
learning and metrics, bit for bit, under every readout option, target rule and move order."""
from __future__ import annotations

import pytest
import torch

from torchrl_falcon.envs import MinefieldEnv, PursuitEnv
from torchrl_falcon.modules import TDFalconPolicy, fusion_art_masks

OPTIONS = {
    "lab": ("lab", {}),
    "paper": ("paper", {}),  # reads Q(s', ·) for γ·max Q(s', ·)
    "paper_center_upper": ("paper", dict(initial_q=0.3, readout=dict(value="center", tie_break="upper"))),
    "visits": ("lab", dict(td_learning_schedule="visits", reward_as_target=False, td_learning_rate=0.1,
                           td_discount=0.5, bootstrap_truncated=True)),
    "plain_update": ("paper", dict(td_update="plain", td_discount=0.9)),
    "readout_vigilance": ("lab", dict(rho=(0.6, 0.2, 0.5), readout=dict(vigilance=True))),
    "parts": ("lab", dict(readout=dict(part_vigilance=(("sonar", 0.9),), prefer=(("bearing", 1.0),),
                                       action_vigilance=True))),
    "fallback_keep": ("lab", dict(readout=dict(part_fallback=True, action_vigilance=True,
                                               part_vigilance=(("sonar[*]", 0.9), ("bearing", 0.9)),
                                               fallback_keep=("sonar[@?]",)))),
    "exact_parts": ("pursuit", dict(rho=(0.95, 0.9, 0.9), value_learning="replace",  # the pursuit stand-in's
                                    readout=dict(part_vigilance=(("sonar[*]", 1.0), ("bearing", 1.0)),
                                                 action_vigilance=True, part_fallback=True,
                                                 fallback_keep=("sonar[@?]", "bearing")))),
    "capped": ("lab", dict(max_nodes=6, on_full="skip")),
    "sarsa": ("paper", dict(td_rule="sarsa")),  # acts compiled over every network, learns in torch
}
PARTS = {"minefield": {"sonar": "mine_sonar", "bearing": "target_bearing"},
         "pursuit": {"sonar": "sonar", "bearing": "prey_bearing"}}


def _env(name: str, order: str):
    if name == "minefield":
        return MinefieldEnv(num_agents=3, size=8, num_mines=4, move_order=order, batch_size=[4], seed=0)
    return PursuitEnv(num_predators=4, size=8, move_order=order, prey_policy="stationary", batch_size=[4], seed=0)


def _named(value, env_name):  # the option's part names in the env's words
    if isinstance(value, dict):
        return {k: _named(v, env_name) for k, v in value.items()}
    if isinstance(value, tuple):
        return tuple(_named(v, env_name) for v in value)
    if isinstance(value, str):
        for generic, own in PARTS[env_name].items():
            value = value.replace(generic, own)
    return value


def _run(env_name, order, option, compiled, steps=100):
    env = _env(env_name, order)
    preset, extra = OPTIONS[option]
    extra = {k: _named(v, env_name) for k, v in extra.items()}
    complement = "minefield" if env_name == "minefield" else ()
    policy = TDFalconPolicy.for_env(env, preset, seed=1, complement_dims=complement, initial_capacity=2, **extra)
    assert policy._compiled()
    if not compiled:
        policy._compiled = lambda: False
    torch_learns = []
    learn_torch = policy._learn_torch
    policy._learn_torch = lambda *a: torch_learns.append(1) or learn_torch(*a)
    td, trace, metrics = env.reset(), [], []
    for _ in range(steps):
        td = policy(td)
        trace.append((td["agents", "action"].clone(), td["agents", "action_value"].clone(),
                      td["agents", "mask"].clone()))
        out, td = env.step_and_maybe_reset(td)
        m = policy.update(out)
        metrics.append((m["td_error"].item(), m["new_node_fraction"].item(), m["learned"].item()))
    state = [w.clone() for w in policy.net.weights] + [policy.net.num_committed.clone(), policy.epsilon.clone()]
    if policy.config.td_learning_schedule == "visits":
        state.append(policy.node_learns.clone())
    return trace, metrics, state, len(torch_learns)


@pytest.mark.parametrize("option", list(OPTIONS))
@pytest.mark.parametrize("order", ["simultaneous", "turns"])
@pytest.mark.parametrize("env_name", ["minefield", "pursuit"])
def test_compiled_step_equals_the_torch_code(env_name, order, option, monkeypatch):
    monkeypatch.setattr(fusion_art_masks, "SPARSE", 0)  # the part masks serve every 0/1 query, however small the net
    fast, slow = _run(env_name, order, option, True), _run(env_name, order, option, False)
    for (a, q, mask), (a2, q2, mask2) in zip(fast[0], slow[0]):
        assert torch.equal(mask, mask2) and torch.equal(a[mask], a2[mask])
        assert torch.equal(q.isnan(), q2.isnan()) and torch.equal(q.nan_to_num(-7.0), q2.nan_to_num(-7.0))
        if order == "turns" and option != "sarsa":  # inactive agents are not read
            assert q[~mask].isnan().all() and not q[mask].isnan().any()
    assert fast[1] == slow[1]  # every step's TD error, new-node share and count
    assert all(torch.equal(x, y) for x, y in zip(fast[2], slow[2]))
    assert int(fast[2][3].min()) > 1 and any(m[1] > 0 for m in fast[1])  # the networks grew
    # the compiled learn took every step (SARSA's target is the torch code's)
    assert fast[3] == (100 if option == "sarsa" else 0) and slow[3] == 100


def test_a_learn_of_a_step_not_acted_on_runs_the_torch_code():
    """A second update of the same step (the networks changed since acting) is learned by the
    torch code, exactly as the torch code alone learns it."""
    runs = []
    for compiled in (True, False):
        env = _env("minefield", "simultaneous")
        policy = TDFalconPolicy.for_env(env, "paper", seed=1, initial_capacity=2)
        if not compiled:
            policy._compiled = lambda: False
        td = env.reset()
        for _ in range(30):
            td = policy(td)
            out, td = env.step_and_maybe_reset(td)
            policy.update(out)
            policy.update(out)
        runs.append([w.clone() for w in policy.net.weights] + [policy.net.num_committed.clone()])
    assert all(torch.equal(x, y) for x, y in zip(*runs))


def test_compiled_learn_names_bad_input():
    env = _env("minefield", "simultaneous")
    policy = TDFalconPolicy.for_env(env, "paper", seed=1)
    td = policy(env.reset())
    out, _ = env.step_and_maybe_reset(td)
    bad = out.clone()
    bad["next", "agents", "reward"] = torch.full_like(bad["next", "agents", "reward"], float("nan"))
    before = [w.clone() for w in policy.net.weights]
    with pytest.raises(ValueError, match="Q targets outside"):
        policy.update(bad)
    assert all(torch.equal(x, y) for x, y in zip(before, policy.net.weights))  # nothing learned
    bad = out.clone()
    bad["agents", "action"][0, 0] = 9
    with pytest.raises(ValueError, match="outside"):
        policy.update(bad)


@pytest.mark.parametrize("compiled", [True, False])
def test_a_learn_past_the_cap_raises_and_writes_nothing(compiled):
    env = _env("minefield", "simultaneous")
    policy = TDFalconPolicy.for_env(env, "lab", seed=1, max_nodes=3, on_full="error")
    if not compiled:
        policy._compiled = lambda: False
    td = env.reset()
    with pytest.raises(RuntimeError, match="max_nodes=3"):
        for _ in range(50):
            td = policy(td)
            out, td = env.step_and_maybe_reset(td)
            before = [w.clone() for w in policy.net.weights] + [policy.net.num_committed.clone()]
            policy.update(out)
    assert all(torch.equal(x, y) for x, y in zip(before, [*policy.net.weights, policy.net.num_committed]))
    assert int(policy.net.num_committed.max()) == 3
