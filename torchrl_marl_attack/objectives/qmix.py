"""A QMIX / VDN loss that is correct for recurrent agents.

Why not ``torchrl.objectives.QMixerLoss``: with a GRU agent network its target is
wrong. The online pass writes the next hidden state into the batch, and the target
network is then evaluated at t+1 from a restarted state, not from its own state
carried over the episode. pymarl's QMIX, the reference implementation, unrolls both
networks over whole episodes: the online network over t = 0..T-1 and the target
network over t = 0..T, so that the target's Q at t+1 comes from its own hidden
state after seeing o_0..o_{t+1}. :class:`RecurrentQMixerLoss` does exactly that, on
batches of padded episodes ``[B, T]`` with a validity mask.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict, TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey

from torchrl_marl_attack.modules.qnet import AgentQNetwork
from torchrl_marl_attack.objectives.common import TD0LossModule

__all__ = ["RecurrentQMixerLoss"]


class RecurrentQMixerLoss(TD0LossModule):
    """QMIX (or VDN) TD loss over padded episodes, with a recurrent-correct target.

    For every valid step t of every episode b::

        Q_tot(b, t)  = mixer(Q_a(o_{<=t}, u_t) for every agent a, s_t)
        y(b, t)      = r_t + gamma * (1 - terminated_t) * mixer'(max_u Q'_a(o_{<=t+1}, u), s_{t+1})
        loss         = mean over valid (b, t) of (Q_tot - y)^2

    where the primed networks are the target copies (updated with TorchRL's
    ``HardUpdate`` / ``SoftUpdate``), the max runs over the legal actions of t+1,
    and with ``double_q=True`` the action is chosen by the online network and
    valued by the target network (pymarl's default).

    Adversarial training (:mod:`torchrl_marl_attack.defences`): where the batch has
    ``("attack", "forced")`` ([B, T, A] bool, an agent whose action an attacker chose),
    a forced agent's next-step value is its target Q at the action it actually took at
    t+1 (the attacker's), not at its own greedy one: the team cannot count on the
    compromised agent to act well. At an episode's last step, where t+1 has no action,
    the greedy one stands (its value is multiplied by ``1 - terminated`` anyway).

    Args:
        local_value_network: the shared :class:`AgentQNetwork`.
        mixer_network: a TensorDict module around TorchRL's ``QMixer`` or
            ``VDNMixer`` (see :func:`~torchrl_marl_attack.modules.make_mixer`).

    Keyword Args:
        double_q: double Q-learning target (default True).
        delay_value: keep target copies of both networks (default True).

    The input is a TensorDict ``[B, T]`` of padded episodes (see
    :class:`~torchrl_marl_attack.data.EpisodeAssembler`) with the keys of
    :class:`_AcceptedKeys`, changed with :meth:`set_keys`. Gamma is set with
    ``make_value_estimator(ValueEstimators.TD0, gamma=...)`` (default 0.99).

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> from torchrl.objectives import HardUpdate, ValueEstimators
        >>> from torchrl_marl_attack.modules import AgentQNetwork, make_mixer
        >>> net = AgentQNetwork(obs_dim=8, n_actions=4, n_agents=2)
        >>> loss = RecurrentQMixerLoss(net, make_mixer("qmix", n_agents=2, state_dim=6))
        >>> loss.make_value_estimator(ValueEstimators.TD0, gamma=0.99)
        >>> updater = HardUpdate(loss, value_network_update_interval=200)
        >>> B, T = 3, 5
        >>> agents = lambda: {"observation": torch.randn(B, T, 2, 8),
        ...                   "action_mask": torch.ones(B, T, 2, 4, dtype=torch.bool)}
        >>> batch = TensorDict({
        ...     "agents": {**agents(), "action": torch.randint(4, (B, T, 2))},
        ...     "state": torch.randn(B, T, 6),
        ...     ("collector", "mask"): torch.ones(B, T, dtype=torch.bool),
        ...     "next": {"agents": agents(), "state": torch.randn(B, T, 6),
        ...              "reward": torch.rand(B, T, 1),
        ...              "terminated": torch.zeros(B, T, 1, dtype=torch.bool)},
        ... }, [B, T])
        >>> loss(batch)["loss"].backward()
    """

    @dataclass
    class _AcceptedKeys:
        """Keys the loss reads; change them with ``loss.set_keys(name=key)``.

        Attributes:
            observation: agents' observations. Default ``("agents", "observation")``.
            action: agents' actions (indices). Default ``("agents", "action")``.
            action_mask: agents' legal actions. Default ``("agents", "action_mask")``.
            state: global state for the mixer. Default ``"state"``.
            reward: team reward (under ``"next"``). Default ``"reward"``.
            terminated: termination flag (under ``"next"``). Default ``"terminated"``.
            mask: valid (non-padding) steps. Default ``("collector", "mask")``.
            forced: optional, agents whose action an attacker chose. Default ``("attack", "forced")``.
        """

        observation: NestedKey = ("agents", "observation")
        action: NestedKey = ("agents", "action")
        action_mask: NestedKey = ("agents", "action_mask")
        state: NestedKey = "state"
        reward: NestedKey = "reward"
        terminated: NestedKey = "terminated"
        mask: NestedKey = ("collector", "mask")
        forced: NestedKey = ("attack", "forced")

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    out_keys = ["loss", "q_total", "td_target"]

    local_value_network: AgentQNetwork
    local_value_network_params: TensorDictParams
    target_local_value_network_params: TensorDictParams
    mixer_network: TensorDictModule
    mixer_network_params: TensorDictParams
    target_mixer_network_params: TensorDictParams

    def __init__(
        self,
        local_value_network: AgentQNetwork,
        mixer_network: TensorDictModule,
        *,
        double_q: bool = True,
        delay_value: bool = True,
    ):
        super().__init__()
        if not hasattr(local_value_network, "unroll"):
            raise TypeError("local_value_network must provide unroll(obs [B, T, A, D]) -> [B, T, A, n_actions], "
                            "like torchrl_marl_attack.modules.AgentQNetwork")
        self.double_q = double_q
        self.delay_value = delay_value
        self.convert_to_functional(local_value_network, "local_value_network", create_target_params=delay_value)
        self.convert_to_functional(mixer_network, "mixer_network", create_target_params=delay_value)

    @property
    def in_keys(self):
        k = self.tensor_keys
        return [k.observation, k.action, k.state, k.mask, ("next", k.observation), ("next", k.action_mask),
                ("next", k.state), ("next", k.reward), ("next", k.terminated)]

    def _q_unroll(self, params, obs: torch.Tensor) -> torch.Tensor:
        with params.to_module(self.local_value_network):
            return self.local_value_network.unroll(obs)

    def _mix(self, params, chosen: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
        mixer = self.mixer_network.module
        chosen, state = chosen.contiguous(), state.contiguous()  # TorchRL's QMixer uses .view()
        with params.to_module(self.mixer_network):
            return mixer(chosen, state) if mixer.needs_state else mixer(chosen)

    def forward(self, tensordict: TensorDictBase) -> TensorDict:
        k = self.tensor_keys
        obs = tensordict.get(k.observation)  # [B, T, A, D]
        next_obs = tensordict.get(("next", k.observation))
        action = tensordict.get(k.action)  # [B, T, A]
        valid = tensordict.get(k.mask).float()  # [B, T]
        reward = tensordict.get(("next", k.reward)).reshape(valid.shape)
        terminated = tensordict.get(("next", k.terminated)).reshape(valid.shape).float()
        # padding steps have no legal action; let them be all-legal to keep the max finite
        next_legal = tensordict.get(("next", k.action_mask)) | (valid == 0)[..., None, None]  # [B, T, A, n]

        # o_0 .. o_T: the observations of the episode, then the one after its last step
        obs_all = torch.cat([obs[:, :1], next_obs], dim=1)
        q_all = self._q_unroll(self.local_value_network_params, obs_all)  # [B, T+1, A, n]
        chosen = q_all[:, :-1].gather(-1, action.unsqueeze(-1))  # [B, T, A, 1]
        q_total = self._mix(self.mixer_network_params, chosen, tensordict.get(k.state)).squeeze(-1)

        with torch.no_grad():
            target_params = self.target_local_value_network_params if self.delay_value else self.local_value_network_params
            target_mixer = self.target_mixer_network_params if self.delay_value else self.mixer_network_params
            q_next_target = self._q_unroll(target_params, obs_all)[:, 1:]  # [B, T, A, n]
            online = q_all[:, 1:].detach() if self.double_q else q_next_target  # who chooses the next action
            best = online.masked_fill(~next_legal, -torch.inf).argmax(-1, keepdim=True)  # [B, T, A, 1]
            forced = tensordict.get(k.forced, None)
            if forced is not None:  # a compromised agent's next action is the attacker's, taken at t+1
                taken = torch.cat([action[:, 1:], action[:, -1:]], dim=1).unsqueeze(-1)
                known = torch.cat([forced[:, 1:] & (valid[:, 1:, None] > 0), torch.zeros_like(forced[:, :1])], dim=1)
                best = torch.where(known.unsqueeze(-1), taken, best)
            q_next = q_next_target.gather(-1, best)
            next_total = self._mix(target_mixer, q_next, tensordict.get(("next", k.state))).squeeze(-1)
            target = reward + self.gamma * (1.0 - terminated) * next_total

        td_error = (q_total - target) * valid
        loss = td_error.pow(2).sum() / valid.sum().clamp(min=1.0)
        return TensorDict({"loss": loss, "q_total": (q_total.detach() * valid).sum() / valid.sum().clamp(min=1.0),
                           "td_target": (target * valid).sum() / valid.sum().clamp(min=1.0)}, [])
