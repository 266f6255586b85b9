"""TD-FALCON on TorchRL envs other than the project's: EnvAdapter and TDFalconPolicy.for_env."""
import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import SerialEnv, TicTacToeEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_falcon.envs import MinefieldEnv
from torchrl_falcon.modules import TDFalconPolicy
from torchrl_falcon.modules.env_adapter import EnvAdapter

from ._toy_envs import CueEnv

LAYOUTS = {
    "root, batched": (lambda: CueEnv(batch_size=(4,)), 4),
    "root, unbatched, T=10": (lambda: CueEnv(), 10),
    "group of 2 agents": (lambda: CueEnv(batch_size=(2,), group="agents", agents=2), 4),
    "one-hot action": (lambda: CueEnv(batch_size=(4,), one_hot=True), 4),
    "unbounded observation": (lambda: CueEnv(batch_size=(4,), unbounded=True), 4),
    "SerialEnv": (lambda: SerialEnv(2, lambda: CueEnv()), 4),
}


def _reward(td, env_adapter):
    return td.get(("next", *env_adapter.reward_key)).float().mean().item()


@pytest.mark.parametrize("layout", list(LAYOUTS))
def test_for_env_learns_the_cue_task_in_every_layout(layout):
    make, frames_per_batch = LAYOUTS[layout]
    env = make()
    policy = TDFalconPolicy.for_env(env, seed=0)
    assert policy.adapter is not None and policy.config.td_update == "plain"  # the generic set
    collector = Collector(env, policy, frames_per_batch=frames_per_batch, total_frames=480)
    for batch in collector:
        metrics = policy.update(batch)
    collector.shutdown()
    assert int(metrics["learned"]) == frames_per_batch * policy.adapter.num_agents
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        greedy = env.rollout(40, policy, break_when_any_done=False)
    generator = torch.Generator().manual_seed(1)

    def random_policy(td):
        action = torch.randint(0, 3, policy.adapter.env_batch + policy.adapter.agent_shape, generator=generator)
        policy.adapter.write_action(td, action.reshape(policy.adapter.num_fields, -1))
        return td

    random = env.rollout(40, random_policy, break_when_any_done=False)
    assert _reward(random, policy.adapter) < 0.45  # 1/3 expected
    assert _reward(greedy, policy.adapter) > 0.6, layout


def test_update_learns_every_step_of_a_batch_in_time_order_across_episode_ends():
    env = CueEnv(batch_size=(2,), length=3)
    policy = TDFalconPolicy.for_env(env, seed=0)
    batch = env.rollout(7, policy, break_when_any_done=False)  # [2, 7]: episodes end at steps 3 and 6
    assert batch.batch_size == (2, 7)
    view = policy.adapter.transitions(batch)
    assert view["next", "done"][:, :, 0].tolist() == [[False, False, True, False, False, True, False]] * 2
    assert torch.equal(view["agents", "action"][:, :, 0], batch["action"])
    before = policy.trials.clone()
    metrics = policy.update(batch)
    assert int(metrics["learned"]) == 14
    assert (policy.trials - before).tolist() == [2, 2]  # ε decays once per ended episode


def test_observation_encoding_follows_the_specs():
    class Mixed(CueEnv):
        def __init__(self):
            super().__init__(batch_size=(2,))
            self.observation_spec = Composite(
                position=Bounded(-2.0, 2.0, (2, 1)), speed=Unbounded((2, 1)),
                kind=Categorical(3, (2, 1)), flag=Categorical(2, (2, 1), dtype=torch.bool), shape=(2,))

    adapter = EnvAdapter(Mixed())
    assert adapter.part_dims == {"position": 1, "speed": 1, "kind": 3, "flag": 1}
    assert adapter.complement_dims == (0, 1)  # the scaled dims; one-hot and binary dims stay as they are
    td = TensorDict(position=torch.tensor([[-1.0], [2.0]]), speed=torch.tensor([[5.0], [-7.0]]),
                    kind=torch.tensor([[2], [0]]), flag=torch.tensor([[True], [False]]), batch_size=[2])
    x = adapter.observation(td, torch.Size([]))
    # position (x + 2) / 4; speed by each network's own running range (one value seen: 0.5)
    assert x.tolist() == [[0.25, 0.5, 0, 0, 1, 1], [1.0, 0.5, 1, 0, 0, 0]]
    td["speed"] = torch.tensor([[7.0], [-9.0]])
    assert adapter.observation(td, torch.Size([]))[:, 1].tolist() == [1.0, 0.0]
    td["speed"] = torch.tensor([[6.0], [-7.0]])
    assert adapter.observation(td, torch.Size([]))[:, 1].tolist() == [0.5, 1.0]
    td["position"] = torch.tensor([[3.0], [0.0]])
    with pytest.raises(ValueError, match=r"'position'.*outside its spec's bounds"):
        adapter.observation(td, torch.Size([]))


def test_rewards_scale_into_the_value_range():
    env = CueEnv(batch_size=(2,))
    adapter = EnvAdapter(env, discount=0.9)
    batch = TensorDict(next=TensorDict(reward=torch.tensor([[2.0], [-1.0]]), batch_size=[2]), batch_size=[2])
    # the running range holds 0 and each network's rewards: [0, 2] and [-1, 0]; times 1 - γ
    assert adapter.reward(batch, torch.Size([])).tolist() == pytest.approx([0.1, 0.0])
    batch["next", "reward"] = torch.tensor([[1.0], [-0.5]])
    assert adapter.reward(batch, torch.Size([])).tolist() == pytest.approx([0.05, 0.05])
    fixed = EnvAdapter(env, reward_range=(-1.0, 1.0))
    assert fixed.reward(batch, torch.Size([])).tolist() == [1.0, 0.25]
    batch["next", "reward"] = torch.tensor([[1.5], [0.0]])
    with pytest.raises(ValueError, match=r"'reward'.*outside the range \[-1.0, 1.0\]"):
        fixed.reward(batch, torch.Size([]))
    with pytest.raises(ValueError, match="reward_range"):
        EnvAdapter(env, reward_range=(1.0, 1.0))


def test_tictactoe_plays_legal_moves_and_learns():
    env = TicTacToeEnv()
    with pytest.raises(ValueError, match=r"rewards \[\('player0', 'reward'\), \('player1', 'reward'\)\].*reward_key"):
        TDFalconPolicy.for_env(env)
    policy = TDFalconPolicy.for_env(env, reward_key=("player0", "reward"), seed=0)
    assert policy.adapter.action_mask_key == ("mask",)
    batch = env.rollout(9, policy)
    for t in range(batch.shape[0]):
        assert batch["mask"][t, batch["action"][t]]
    metrics = policy.update(batch)
    assert int(metrics["learned"]) == batch.shape[0] and int(metrics["nodes"].sum()) > 0


def test_unsupported_specs_fail_naming_the_spec():
    class Continuous(CueEnv):
        def __init__(self):
            super().__init__()
            self.action_spec = Bounded(-1.0, 1.0, (2,))

    with pytest.raises(ValueError, match=r"action spec at \('action',\) is BoundedContinuous.*Categorical and "
                                         r"OneHot"):
        TDFalconPolicy.for_env(Continuous())

    class Pixels(CueEnv):
        def __init__(self):
            super().__init__()
            self.observation_spec = Composite(pixels=Unbounded((3, 8, 8)), shape=())

    with pytest.raises(ValueError, match=r"'pixels',\) has feature shape \(3, 8, 8\).*FlattenObservation"):
        TDFalconPolicy.for_env(Pixels())


def test_adapted_policy_resumes_bit_exactly_from_its_state_dict():
    env = CueEnv(batch_size=(2,), unbounded=True)
    policy = TDFalconPolicy.for_env(env, seed=0)
    policy.update(env.rollout(20, policy, break_when_any_done=False))
    fresh = TDFalconPolicy.for_env(CueEnv(batch_size=(2,), unbounded=True), seed=5)
    fresh.load_state_dict(policy.state_dict())  # the running bounds travel with the weights
    assert torch.equal(fresh.adapter.low_0, policy.adapter.low_0)
    td = env.reset()
    assert torch.equal(policy(td.clone())["action"], fresh(td.clone())["action"])


def test_the_project_envs_are_read_as_they_are():
    env = MinefieldEnv(num_agents=2, batch_size=[3], seed=0)
    assert EnvAdapter.native(env)
    policy = TDFalconPolicy.for_env(env, seed=0)
    assert policy.adapter is None and policy.config.rho == (0.5, 0.2, 0.5)  # "paper"


def test_for_env_acts_and_learns_on_a_parallel_env():
    import functools

    from torchrl.envs import ParallelEnv

    env = ParallelEnv(2, functools.partial(CueEnv))
    policy = TDFalconPolicy.for_env(env, seed=0)
    collector = Collector(env, policy, frames_per_batch=4, total_frames=40, auto_register_policy_transforms=False)
    for batch in collector:
        metrics = policy.update(batch)
    collector.shutdown()  # closes the env's workers too
    assert batch.batch_size == (2, 2) and int(metrics["learned"]) == 4
    assert (policy.net.num_committed > 0).all()
