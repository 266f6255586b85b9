"""What the package's batched grid tasks share: resets, checkpoints, observation packing, random actions.

A subclass keeps its state in tensors with a leading field dimension ``[B, ...]`` and
provides:

* ``_STATE`` / ``_RNGS``: the names of those tensors and of its ``torch.Generator`` s;
* ``_random_layout(n) -> dict`` and ``_place(ids, **layout)``: start trials in fields ``ids``;
* ``_observation(ids) -> (agents, root)``: dicts of observation tensors for fields ``ids``
  (a slice or an index tensor);
* ``self.n_agents`` (the group size) and ``self.n_actions``; the group is ``"agents"``.
"""
from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs import EnvBase


class BatchedGridEnv(EnvBase):
    _STATE: tuple[str, ...] = ()
    _RNGS: tuple[str, ...] = ()

    def _init_runtime(self, n_agents: int, n_actions: int) -> None:
        self.n_agents, self.n_actions = n_agents, n_actions
        self._group_batch = torch.Size((*self.batch_size, n_agents))
        self._pending_layout: dict | None = None
        self._obs_cache: tuple[dict, dict] | None = None
        self._resume = False

    def _init_turns(self, turns: bool, n_agents: int) -> None:
        """State of ``move_order="turns"``: ``_turn [B]``, the agent that moves next in each
        field (saved with the env state only in that mode, so older checkpoints still load)."""
        self._turn = torch.zeros(self.batch_size[0], dtype=torch.long, device=self.device)
        self._agent_index = torch.arange(n_agents, device=self.device)
        if turns:
            self._STATE = type(self)._STATE + ("_turn",)

    def _turn_mask(self, active: torch.Tensor, ids) -> torch.Tensor:
        """``active [n, K]`` restricted to the agent whose turn it is in fields ``ids``."""
        return active & (self._agent_index == self._turn[ids][:, None])

    # ------------------------------------------------------------------ checkpoints
    def get_extra_state(self) -> dict:
        """The whole simulation state and every generator, for ``state_dict()``."""
        return {"state": {name: getattr(self, name).clone() for name in self._STATE},
                "rngs": {name: getattr(self, name).get_state() for name in self._RNGS}}

    def set_extra_state(self, state: dict) -> None:
        """Restore :meth:`get_extra_state`; the next full ``reset()`` then resumes.

        After ``env.load_state_dict(sd)`` the env holds exactly the saved fields
        mid-trial. The next ``reset()`` without a ``"_reset"`` mask returns their current
        observation instead of starting new trials, so that a collector built on a
        restored env (collectors reset their env once) continues the interrupted trials
        bit for bit.
        """
        for name in self._STATE:
            value, current = state["state"][name], getattr(self, name)
            if value.shape != current.shape:
                raise ValueError(f"saved env state {name} has shape {tuple(value.shape)}; this env has "
                                 f"{tuple(current.shape)} (batch_size, agent count or size differ)")
            current.copy_(value)
        rngs = state.get("rngs")
        if rngs is None:  # checkpoints written before this base class named each generator
            rngs = {name: state.get(name, state.get(name.lstrip("_"))) for name in self._RNGS}
        for name in self._RNGS:
            getattr(self, name).set_state(rngs[name])
        self._obs_cache, self._resume = None, True

    # ------------------------------------------------------------------ reset
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.batch_size[0]
        if self._resume and (tensordict is None or "_reset" not in tensordict.keys()):
            self._resume = False
            return self._observe(reward=None)
        self._resume = False
        which = None
        if tensordict is not None:
            which = tensordict.get("_reset", None)
            if which is None and ("agents", "_reset") in tensordict.keys(True):
                which = tensordict.get(("agents", "_reset")).any(-2)
        which = torch.ones(B, dtype=torch.bool, device=self.device) if which is None else which.reshape(B)
        ids = which.nonzero().squeeze(-1)
        if ids.numel():
            self._place(ids, **(self._pending_layout or self._random_layout(ids.numel())))
        self._pending_layout = None
        return self._observe(reward=None, ids=None if ids.numel() == B else ids)

    def _reset_fields(self, ids: torch.Tensor, layout: dict) -> TensorDictBase:
        """Reset fields ``ids`` from ``layout`` through TorchRL's reset path (for ``reset_from_layout``)."""
        self._pending_layout = layout
        which = torch.zeros(self.batch_size[0], 1, dtype=torch.bool, device=self.device)
        which[ids] = True
        return self.reset(TensorDict({"_reset": which}, batch_size=self.batch_size, device=self.device))

    # ------------------------------------------------------------------ observation
    #: whether a partial reset observes only the reset fields and takes the others from the
    #: previous observation; otherwise every field is observed again (the same values, since
    #: the other fields' state did not change). Which is cheaper depends on the observation's
    #: cost against that of merging its tensors.
    _observe_subset = True

    def _observe(self, reward: torch.Tensor | None, ids: torch.Tensor | None = None) -> TensorDictBase:
        """Pack the current state; with ``ids`` (and :attr:`_observe_subset`) only those fields
        are recomputed."""
        if ids is None or self._obs_cache is None or not self._observe_subset:
            agents, root = self._observation(slice(None))
        else:
            sub_agents, sub_root = self._observation(ids)
            agents = {k: v.index_put((ids,), sub_agents[k]) for k, v in self._obs_cache[0].items()}
            root = {k: v.index_put((ids,), sub_root[k]) for k, v in self._obs_cache[1].items()}
        if self._observe_subset:
            self._obs_cache = (agents, root)
        if reward is not None:
            agents = dict(agents, reward=reward[..., None].float())
        # the shapes are the env's own (check_env_specs holds them to the specs): no per-step validation
        group = TensorDict._new_unsafe(agents, batch_size=self._group_batch, device=self.device)
        return TensorDict._new_unsafe(dict(root, agents=group), batch_size=self.batch_size, device=self.device)

    # ------------------------------------------------------------------ helpers
    #: appended to the out-of-range action error (e.g. what the last action means).
    _ACTION_HINT = ""

    def _check_action(self, action: torch.Tensor | None, values: bool = True) -> torch.Tensor:
        """``("agents", "action")`` as long ``[B, K]``, or a ValueError naming what is wrong;
        ``values=False`` leaves the range test to the caller."""
        shape = (*self.batch_size, self.n_agents)
        if action is None:
            raise ValueError("the input tensordict has no ('agents', 'action') entry")
        if action.shape != shape:
            raise ValueError(f"('agents', 'action') has shape {tuple(action.shape)}; expected {shape}")
        if action.is_floating_point() or action.dtype == torch.bool or action.is_complex():
            raise ValueError(f"('agents', 'action') has dtype {action.dtype}; expected an integer dtype")
        if values and action.numel() and (action.min() < 0 or action.max() >= self.n_actions):
            raise ValueError(f"('agents', 'action') holds values in [{int(action.min())}, {int(action.max())}]; "
                             f"valid actions are 0..{self.n_actions - 1}{self._ACTION_HINT}")
        return action.to(self.device).long()

    def rand_action(self, tensordict: TensorDictBase | None = None) -> TensorDictBase:
        """Uniform random actions among those ``("agents", "action_mask")`` allows.

        Drawn from the env's own generator, so a seeded env gives the same random rollout.
        """
        if tensordict is None:
            tensordict = TensorDict(batch_size=self.batch_size, device=self.device)
        mask = tensordict.get(("agents", "action_mask"), None)
        if mask is None:
            mask = torch.ones(*self.batch_size, self.n_agents, self.n_actions, dtype=torch.bool, device=self.device)
        keys = torch.rand(mask.shape, generator=self._action_rng, device=self.device)
        tensordict.set(("agents", "action"), torch.where(mask, keys, -1.0).argmax(-1))
        return tensordict
