"""Q-networks of the BP / RPROP baselines: TorchRL ``MultiAgentMLP`` over every agent of every field."""
from __future__ import annotations

from typing import Literal

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.modules import MultiAgentMLP, QValueModule

ARCHITECTURES = ("state_action", "state")
OUTPUTS = ("sigmoid", "linear")


class QNetwork(nn.Module):
    """Q-values of every action, for ``K`` agents in each of ``B`` fields, one MLP per network.

    Two architectures:

    * ``"state_action"`` (the paper's, Section V-D): the input is the state followed by a
      one-hot action (``D + A`` nodes: 18 + 5 for the minefield), one hidden layer of
      sigmoid units and a single output ``Q(s, a)``. ``Q(s, ·)`` for all ``A`` actions
      is one batched pass over the ``A`` (state, action) inputs.
    * ``"state"`` (the usual DQN head): the state in, one output per action.

    The networks are one TorchRL :class:`~torchrl.modules.MultiAgentMLP` with
    ``share_params=False`` whose "agents" are the ``G`` networks: ``G = B·K`` (one
    network per agent per field, as the paper has one per vehicle), or ``G = B`` with
    ``share_params=True`` (one network shared by a field's team; the agents then fold
    into a leading dimension). ``MultiAgentMLP`` stacks the ``G`` MLPs' parameters into
    ``[G, ...]`` tensors; :meth:`forward` runs them as one batched matmul per layer
    (:meth:`stacked_mlp`, the ops ``MultiAgentMLP``'s ``vmap`` issues, without its per-call
    setup), so nothing loops over networks in Python, and an element-wise optimizer (SGD,
    Rprop) on those tensors is ``G`` independent optimizers. The ``B`` seeds are simply more
    "agents" of it.

    Args:
        observation_dim: ``D``.
        num_actions: ``A``.
        num_fields: ``B``, the env's batch size.
        num_agents: ``K``, agents per field.
        architecture: ``"state_action"`` or ``"state"``.
        hidden: sigmoid hidden units (the paper's best: 36 for BP, 21 for RPROP).
        output: ``"sigmoid"`` (a classical three-layer perceptron; rewards and Q lie in
            ``[0, 1]``) or ``"linear"``.
        share_params: one network per field instead of one per agent.
        device: of the parameters.

    Shapes: ``forward(observation [..., B, K, D]) -> action_value [..., B, K, A]``.

    Examples:
        >>> net = QNetwork(18, 5, num_fields=3, num_agents=2, hidden=36)
        >>> net(torch.rand(3, 2, 18)).shape, net(torch.rand(7, 3, 2, 18)).shape
        (torch.Size([3, 2, 5]), torch.Size([7, 3, 2, 5]))
        >>> [tuple(p.shape) for p in net.parameters()][:2]  # G = 6 stacked networks
        [(6, 36, 23), (6, 36)]
    """

    def __init__(self, observation_dim: int, num_actions: int, num_fields: int, num_agents: int, *,
                 architecture: Literal["state_action", "state"] = "state_action", hidden: int = 36,
                 output: Literal["sigmoid", "linear"] = "sigmoid", share_params: bool = False,
                 device: str | torch.device | None = None):
        super().__init__()
        if architecture not in ARCHITECTURES:
            raise ValueError(f"architecture={architecture!r} is not valid; expected one of {ARCHITECTURES}")
        if output not in OUTPUTS:
            raise ValueError(f"output={output!r} is not valid; expected one of {OUTPUTS}")
        for name, v in (("observation_dim", observation_dim), ("num_actions", num_actions), ("hidden", hidden),
                        ("num_fields", num_fields), ("num_agents", num_agents)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}={v!r} must be an int >= 1")
        self.observation_dim, self.num_actions = observation_dim, num_actions
        self.num_fields, self.num_agents = num_fields, num_agents
        self.architecture, self.share_params = architecture, share_params
        self.num_networks = num_fields if share_params else num_fields * num_agents
        pairs = architecture == "state_action"
        self.mlp = MultiAgentMLP(
            observation_dim + num_actions if pairs else observation_dim, 1 if pairs else num_actions,
            self.num_networks, centralized=False, share_params=False, depth=1, num_cells=hidden,
            activation_class=nn.Sigmoid, activate_last_layer=output == "sigmoid", device=device)
        self.register_buffer("action_codes", torch.eye(num_actions, device=device), persistent=False)

    def network_index(self) -> torch.Tensor:
        """``[B, K]``: which of the ``G`` networks serves each agent."""
        B, K = self.num_fields, self.num_agents
        if self.share_params:
            return torch.arange(B).repeat_interleave(K).view(B, K)
        return torch.arange(B * K).view(B, K)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        B, K, D, A = self.num_fields, self.num_agents, self.observation_dim, self.num_actions
        if observation.shape[-3:] != (B, K, D):
            raise ValueError(f"observation has shape {tuple(observation.shape)}; expected [..., B={B}, K={K}, "
                             f"D={D}]")
        lead = observation.shape[:-3]
        # the networks first: [G, ..., D] (a shared network serves every agent of its field)
        x = observation.movedim(-3, 0) if self.share_params else \
            observation.reshape(*lead, B * K, D).movedim(-2, 0)
        inner = x.shape[1:-1]
        if self.architecture == "state_action":  # each state with every one-hot action: [G, ..., A, D + A]
            x = torch.cat((x.unsqueeze(-2).expand(*x.shape[:-1], A, D),
                           self.action_codes.to(x.dtype).expand(*x.shape[:-1], A, A)), -1)
        q = self.stacked_mlp(x.reshape(x.shape[0], -1, x.shape[-1]))  # [G, rows, 1 or A]
        q = q.view(q.shape[0], *inner, A)  # [G, ..., (K,) A]
        return q.movedim(0, -3) if self.share_params else q.movedim(0, -2).reshape(*lead, B, K, A)

    def stacked_mlp(self, x: torch.Tensor) -> torch.Tensor:
        """The ``G`` MLPs on their own rows, ``x`` ``[G, R, in] -> [G, R, out]``: each linear layer
        one ``bmm`` and one add over ``MultiAgentMLP``'s stacked parameters: the ops its ``vmap``
        runs without its per-call setup (the same values bit for bit for one network per agent
        and no leading dims; with them the ``vmap`` batches its matmuls otherwise, and the values
        agree to float rounding)."""
        for i, layer in enumerate(self.mlp._empty_net):
            if isinstance(layer, nn.Linear):
                p = self.mlp.params[str(i)]
                x = torch.bmm(x, p["weight"].mT) + p["bias"].unsqueeze(1)
            else:
                x = layer(x)
        return x


def q_value_network(qnet: QNetwork, group: str = "agents") -> TensorDictSequential:
    """The TorchRL value network: ``TensorDictModule(qnet)`` then ``QValueModule`` (greedy, masked).

    Reads ``(group, "observation")`` and ``(group, "action_mask")``; writes
    ``(group, "action_value")`` ``[..., B, K, A]``, the greedy allowed ``(group, "action")``
    and ``(group, "chosen_action_value")`` (its Q, ``max`` over allowed actions), the keys
    TorchRL's ``DQNLoss`` reads.

    Examples:
        >>> from tensordict import TensorDict
        >>> value = q_value_network(QNetwork(18, 5, num_fields=2, num_agents=1))
        >>> mask = torch.tensor([False, True, False, False, False]).expand(2, 1, 5)
        >>> td = value(TensorDict({("agents", "observation"): torch.rand(2, 1, 18),
        ...                        ("agents", "action_mask"): mask}, [2]))
        >>> td["agents", "action"].tolist()  # the only allowed action
        [[1], [1]]
    """
    keys = dict(observation=(group, "observation"), action_value=(group, "action_value"),
                action=(group, "action"), chosen=(group, "chosen_action_value"), mask=(group, "action_mask"))
    return TensorDictSequential(
        TensorDictModule(qnet, in_keys=[keys["observation"]], out_keys=[keys["action_value"]]),
        QValueModule(action_value_key=keys["action_value"], action_mask_key=keys["mask"],
                     out_keys=[keys["action"], keys["action_value"], keys["chosen"]], action_space="categorical"))
