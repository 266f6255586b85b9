"""A hand-written TorchRL env in every layout TD-FALCON's adapter reads, for the tests.

``CueEnv``: each step shows a cue (one of ``n`` intervals of [-3, 5], plus a distractor dim);
the action that names the cue's interval earns 1, any other 0; an episode lasts ``length``
steps. A random policy earns ``1 / n``.
"""
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, OneHot, Unbounded
from torchrl.envs import EnvBase

class CueEnv(EnvBase):
    def __init__(self, batch_size=(), group=None, agents=2, one_hot=False, unbounded=False, n=3, seed=0, length=5):
        super().__init__(batch_size=torch.Size(batch_size))
        self.group, self.K, self.n, self.length, self.unb = group, agents, n, length, unbounded
        self.one_hot = one_hot
        B = self.batch_size
        ash = B + ((agents,) if group else ())
        obs = Unbounded(ash + (2,)) if unbounded else Bounded(-3.0, 5.0, ash + (2,))
        act = OneHot(n, ash + (n,)) if one_hot else Categorical(n, ash)
        rew = Unbounded(ash + (1,))
        if group:
            self.observation_spec = Composite({group: Composite(observation=obs, shape=ash)}, shape=B)
            self.action_spec = Composite({group: Composite(action=act, shape=ash)}, shape=B)
            self.reward_spec = Composite({group: Composite(reward=rew, shape=ash)}, shape=B)
        else:
            self.observation_spec = Composite(observation=obs, shape=B)
            self.action_spec = act
            self.reward_spec = rew
        self.gen = torch.Generator().manual_seed(seed)

    def _cue(self):
        shape = self.batch_size + ((self.K,) if self.group else ())
        c = torch.randint(0, self.n, shape, generator=self.gen)
        x = (c.float() * (8.0 / self.n) - 3.0) + torch.rand(shape, generator=self.gen) * (8.0 / self.n) * 0.9
        self._c = c
        if self.unb:
            x = x * 10
        return torch.stack([x, torch.rand(shape, generator=self.gen) * (50 if self.unb else 1)], -1)

    def _wrap(self, td, obs):
        if self.group:
            td.set(self.group, TensorDict(observation=obs, batch_size=self.batch_size + (self.K,)))
        else:
            td.set("observation", obs)
        return td

    def _reset(self, td=None):
        self._t = torch.zeros(self.batch_size + (1,), dtype=torch.long)
        out = TensorDict(batch_size=self.batch_size)
        self._wrap(out, self._cue())
        d = torch.zeros(self.batch_size + (1,), dtype=torch.bool)
        out.set("done", d); out.set("terminated", d.clone())
        return out

    def _step(self, td):
        a = td.get((self.group, "action") if self.group else "action")
        if self.one_hot:
            a = a.long().argmax(-1)
        r = (a == self._c).float()[..., None]
        self._t = self._t + 1
        out = TensorDict(batch_size=self.batch_size)
        self._wrap(out, self._cue())
        if self.group:
            out.get(self.group).set("reward", r)
        else:
            out.set("reward", r)
        done = self._t >= self.length
        out.set("done", done); out.set("terminated", done.clone())
        return out

    def _set_seed(self, seed):
        self.gen.manual_seed(seed or 0)
