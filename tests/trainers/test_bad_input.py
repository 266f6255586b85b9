"""Bad input fails early with a ValueError that names what is wrong: fuzzed ``key=value`` overrides
and fuzzed action tensors (hypothesis)."""
import dataclasses

import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from tensordict import TensorDict

from torchrl_falcon.envs import MinefieldEnv, PursuitEnv
from torchrl_falcon.trainers.config import experiment_config
from torchrl_falcon.trainers.registry import ENVS, LEARNERS

ENV_KEYS = {name: [f"env.{f.name}" for f in dataclasses.fields(ENVS[name].config)] for name in ("minefield", "pursuit")}
LEARNER_KEYS = {name: [f"learner.{f.name}" for f in dataclasses.fields(LEARNERS[name].config)]
                for name in ("td_falcon", "bp", "rprop")}
TRAINER_KEYS = ["trainer.trials", "trainer.seeds", "trainer.window", "trainer.checkpoint_every", "trainer.threads",
                "trainer.device", "logging.loggers"]
VALUES = st.one_of(st.integers(-3, 40).map(str), st.sampled_from(["0.5", "-0.1", "1.5", "nan", "inf", "", "none",
                                                                   "true", "2,3", "x", "cuda:7", "0.9,0.9,0.9"]),
                   st.text(alphabet="abc:,[]*.-_0123456789", max_size=8))
TRIED = {"overrides": 0, "actions": 0}


@st.composite
def overrides(draw):
    env = draw(st.sampled_from(sorted(ENV_KEYS)))
    learner = draw(st.sampled_from(sorted(LEARNER_KEYS)))
    keys = ENV_KEYS[env] + LEARNER_KEYS[learner] + TRAINER_KEYS
    key = draw(st.sampled_from(keys))
    return env, learner, key, draw(VALUES)


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(overrides())
def test_fuzzed_overrides_build_or_fail_naming_the_option(case):
    env_name, learner, key, value = case
    TRIED["overrides"] += 1
    base = ([f"config={'pursuit_cat' if env_name == 'pursuit' else 'minefield'}"]
            + [f"learner={learner}", "seeds=1", "progress=false"])
    try:
        cfg = experiment_config([*base, f"{key}={value}"])
        env = ENVS[cfg.env].make(cfg.env_options, batch_size=1, seed=0, device=cfg.trainer.device)
        LEARNERS[cfg.learner].cls(env, cfg.learner_options, 1)
    except ValueError as err:
        message = str(err)
        assert "\n" not in message.strip(), message  # one line
        name = key.split(".", 1)[1]
        assert name in message or value in message, (key, value, message)


@st.composite
def actions(draw):
    dtype = draw(st.sampled_from([torch.int64, torch.int32, torch.float32, torch.bool]))
    shape = draw(st.sampled_from([(2, 3), (2, 3, 1), (2, 3, 5)]))  # what the group's [2, 3] entries accept
    values = draw(st.lists(st.integers(-2, 9), min_size=1, max_size=1))[0]
    return dtype, shape, values


@settings(max_examples=80, deadline=None)
@given(actions(), st.sampled_from(["minefield", "pursuit"]))
def test_fuzzed_actions_step_or_fail_naming_the_action(case, which):
    dtype, shape, value = case
    TRIED["actions"] += 1
    env = MinefieldEnv(num_agents=3, batch_size=[2], seed=0) if which == "minefield" else \
        PursuitEnv(num_predators=3, batch_size=[2], seed=0)
    td = env.reset()
    td.set(("agents", "action"), torch.full(shape, value).to(dtype))
    n = int(env.full_action_spec["agents", "action"].n)
    valid = shape == (2, 3) and dtype in (torch.int64, torch.int32) and 0 <= value < n
    if valid:
        env.step(td)
        return
    with pytest.raises(ValueError, match="action"):
        env.step(td)


def test_the_fuzz_tried_its_cases():
    # run after the two fuzz tests in this module (pytest keeps the file's order in one worker)
    if TRIED["overrides"] == 0:
        pytest.skip("the fuzz tests ran in another worker")
    assert TRIED["overrides"] >= 100 and TRIED["actions"] >= 50
    print(f"fuzzed {TRIED['overrides']} overrides and {TRIED['actions']} action tensors")


def test_td_falcon_update_rejects_bad_batches():
    env = MinefieldEnv(num_agents=2, batch_size=[2], seed=0)
    from torchrl_falcon.modules import TDFalconPolicy

    policy = TDFalconPolicy.for_env(env, "lab", seed=0)
    batch = env.rollout(2, policy, break_when_any_done=False)
    bad = batch.clone()
    bad["next", "agents", "reward"] = torch.full_like(bad["next", "agents", "reward"], float("nan"))
    with pytest.raises(ValueError, match="reward"):
        policy.update(bad)
    bad = batch.clone()
    bad["agents", "observation"] = bad["agents", "observation"] * 3
    with pytest.raises(ValueError, match="observation"):
        policy.update(bad)
    with pytest.raises(ValueError, match="batch_size"):
        policy.update(TensorDict({"agents": batch["agents"][:1], "next": batch["next"][:1]}, batch_size=[1, 2]))
