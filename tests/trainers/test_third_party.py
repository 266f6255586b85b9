"""Every learner and the trainer on TorchRL envs other than the project's: toy envs, Gym, PettingZoo, VMAS."""
import json

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_falcon.trainers import Trainer
from torchrl_falcon.trainers.config import experiment_config
from torchrl_falcon.trainers.q_learner import BPConfig, QLearner, RPROPConfig

from ..modules._toy_envs import CueEnv


@pytest.mark.parametrize("group", [None, "agents"])
def test_rprop_learns_the_cue_task_without_masks(group):
    env = CueEnv(batch_size=(4,), group=group, agents=2)
    learner = QLearner(env, RPROPConfig(epsilon_decay=0.01, discount=0.0), seed=0)
    assert learner.adapter is not None
    collector = Collector(env, learner.policy, frames_per_batch=4, total_frames=4 * 2000)
    for batch in collector:
        learner.update(batch)
    collector.shutdown()
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = env.rollout(40, learner.policy, break_when_any_done=False)
    reward = greedy.get(("next", *learner.adapter.reward_key)).float().mean().item()
    assert reward > 0.6  # a random policy earns 1/3


def test_bp_learns_from_any_env_without_masks():
    env = CueEnv(batch_size=(2,), group="agents", agents=2)
    learner = QLearner(env, BPConfig(discount=0.0), seed=0)
    before = [p.clone() for p in learner.params]
    batch = env.rollout(5, learner.policy, break_when_any_done=False)
    metrics = learner.update(batch)
    assert metrics["loss"] > 0 and all(not torch.equal(a, b) for a, b in zip(before, learner.params))


def _train(tmp_path, *overrides):
    cfg = experiment_config([*overrides, "seeds=2", "progress=false", "threads=1", f"out={tmp_path}"])
    return cfg, Trainer(cfg).train()


@pytest.mark.parametrize("learner", ["td_falcon", "bp", "rprop", "random"])
def test_the_trainer_runs_every_learner_on_a_gym_task(tmp_path, learner):
    pytest.importorskip("gymnasium")
    cfg, summary = _train(tmp_path, "env=gym:CartPole-v1", f"learner={learner}", "trials=6", "window=3")
    assert (cfg.env, cfg.env_options.task) == ("gym", "CartPole-v1")
    if learner == "td_falcon":
        assert cfg.learner_options.params == "generic"  # the env's default config
    assert summary["trials"] == 6 and summary["return"] >= 8 and summary["steps"] == summary["return"]
    header = (tmp_path / "metrics.csv").read_text().splitlines()[0].split(",")
    assert header[:5] == ["trial", "return", "return_std", "steps", "steps_std"]
    assert (tmp_path / "curves.png").exists()


def test_a_gym_run_resumes_with_its_learner_and_records(tmp_path):
    pytest.importorskip("gymnasium")
    _train(tmp_path, "env=gym:CartPole-v1", "trials=6", "window=3", "trainer.checkpoint_every=3")
    nodes = Trainer.from_run(tmp_path).learner.nodes().clone()
    assert int(nodes.min()) > 0  # the learner came back from the checkpoint
    summary = Trainer(experiment_config([f"resume={tmp_path}", "progress=false"]), trials=9).train()
    assert summary["trials"] == 9
    rows = (tmp_path / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["3", "6", "9"]
    assert json.loads((tmp_path / "summary_6.json").read_text())["trials"] == 6


def test_third_party_env_names_fail_clearly(tmp_path):
    pytest.importorskip("gymnasium")
    with pytest.raises(ValueError, match="task='NoSuchTask-v0' is not a registered Gymnasium id"):
        _train(tmp_path, "env=gym:NoSuchTask-v0", "trials=2", "window=1")
    with pytest.raises(ValueError, match="task='no.such.module' is not an importable module"):
        _train(tmp_path, "env=pettingzoo:no.such.module", "trials=2", "window=1")


def test_the_trainer_runs_td_falcon_on_a_pettingzoo_task(tmp_path):
    pytest.importorskip("mpe2")
    cfg, summary = _train(tmp_path, "env=pettingzoo:mpe2.simple_spread_v4", "env.max_cycles=5", "trials=2",
                          "window=1")
    assert summary["steps"] == 5 and summary["return"] < 0  # simple_spread's rewards are negative distances
    assert summary["nodes"] > 0


def test_the_trainer_runs_td_falcon_on_a_vmas_scenario(tmp_path):
    pytest.importorskip("vmas")
    cfg, summary = _train(tmp_path, "env=vmas:balance", "env.max_steps=5", "trials=2", "window=1")
    assert summary["steps"] == 5 and summary["nodes"] > 0
    assert torch.isfinite(torch.tensor(summary["return"]))
