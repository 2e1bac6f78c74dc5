"""The agents' shared Q-network, QMIX's mixers, and the acting policies built on them.

:class:`AgentQNetwork` is pymarl's ``RNNAgent`` as a TensorDict module: one network
shared by all agents (the agent id is part of the observation), Linear-ReLU, a GRU
with hidden size 64 (or an MLP with ``recurrent=False``), Linear to one Q-value per
action. It runs in two modes:

* step by step while acting: it reads ``("agents", "observation")`` and the hidden
  state ``("agents", "rnn_hidden")`` and writes ``("agents", "action_value")`` and
  ``("next", "agents", "rnn_hidden")``, so that TorchRL's ``step_mdp`` carries the
  state from step to step; :meth:`AgentQNetwork.make_primer` gives the env the
  ``TensorDictPrimer`` that puts a zero state into every reset;
* over whole sequences while training: :meth:`AgentQNetwork.unroll` runs the GRU
  over ``[B, T, n_agents, obs]`` from a zero state, as pymarl does on episodes.

Why not ``torchrl.modules.GRUModule``: it expects time as the last batch dimension
and ``is_init`` beside its input, while multi-agent data is ``[B, T, n_agents]``
with ``is_init`` at the root; reshaping both ways on every call costs more code than
this small module. Mixers are TorchRL's own (:func:`make_mixer`).
"""

from __future__ import annotations

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from torch import nn
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, EnvBase, InitTracker, TensorDictPrimer, TransformedEnv
from torchrl.modules import EGreedyModule, QMixer, QValueModule, VDNMixer

__all__ = ["AgentQNetwork", "AnnealedEGreedy", "HyperQMixer", "make_mixer", "make_team_policy", "make_exploration", "team_env"]

from torchrl_marl_attack.keys import ACTION_KEY, HIDDEN_KEY, MASK_KEY, OBS_KEY, VALUE_KEY


class AgentQNetwork(TensorDictModuleBase):
    """Shared per-agent Q-network (GRU by default), pymarl's ``RNNAgent``.

    Args:
        obs_dim: observation size (96 for 2s3z).
        n_actions: number of actions (11 for 2s3z).
        n_agents: number of agents, for the hidden-state spec.
        hidden_size: width of the hidden layer and the GRU (pymarl: 64).
        recurrent: GRU if True, else a two-layer MLP.
        init_blank: a feature range ``(start, stop)`` read as zeros at a battle's first step (where
            ``"is_init"`` is set): pymarl feeds a zero last action there, where this battle's observation
            holds the no-op's one-hot (:func:`torchrl_marl_attack.teams.load_pymarl_team` sets it); None
            for this project's teams.

    Example:
        >>> import torch
        >>> from tensordict import TensorDict
        >>> net = AgentQNetwork(obs_dim=96, n_actions=11, n_agents=5)
        >>> td = TensorDict({"agents": {"observation": torch.zeros(4, 5, 96)}}, [4])
        >>> net(td)["agents", "action_value"].shape
        torch.Size([4, 5, 11])
        >>> net.unroll(torch.zeros(2, 7, 5, 96)).shape     # [B, T, agents, actions]
        torch.Size([2, 7, 5, 11])
    """

    def __init__(self, obs_dim: int, n_actions: int, n_agents: int, hidden_size: int = 64, recurrent: bool = True,
                 init_blank: tuple[int, int] | None = None):
        super().__init__()
        self.obs_dim, self.n_actions, self.n_agents = obs_dim, n_actions, n_agents
        self.hidden_size, self.recurrent = hidden_size, recurrent
        if init_blank is not None:
            start, stop = (int(v) for v in init_blank)
            if not 0 <= start < stop <= obs_dim:
                raise ValueError(f"init_blank={tuple(init_blank)} must be a range (start, stop) within the "
                                 f"{obs_dim} features")
            init_blank = (start, stop)
        self.init_blank = init_blank
        self.fc1 = nn.Linear(obs_dim, hidden_size)
        if recurrent:
            self.rnn = nn.GRU(hidden_size, hidden_size, batch_first=True)
        else:
            self.rnn = nn.Sequential(nn.Linear(hidden_size, hidden_size), nn.ReLU())
        self.fc2 = nn.Linear(hidden_size, n_actions)
        self.in_keys = [OBS_KEY, HIDDEN_KEY, "is_init"] if recurrent else [OBS_KEY]
        self.out_keys = [VALUE_KEY, ("next", *HIDDEN_KEY)] if recurrent else [VALUE_KEY]

    def config(self) -> dict:
        """The constructor arguments (checkpoint metadata; ``init_blank`` only where it is set)."""
        config = dict(obs_dim=self.obs_dim, n_actions=self.n_actions, n_agents=self.n_agents,
                      hidden_size=self.hidden_size, recurrent=self.recurrent)
        if self.init_blank is not None:
            config["init_blank"] = list(self.init_blank)
        return config

    def _blank(self, x: torch.Tensor, is_init: torch.Tensor | None) -> torch.Tensor:
        """``x`` with the :attr:`init_blank` features zeroed where ``is_init`` (broadcast over the trailing
        feature dimension); ``x`` itself where nothing is blanked."""
        if self.init_blank is None or is_init is None:
            return x
        start, stop = self.init_blank
        keep = torch.ones(x.shape[-1], dtype=torch.bool, device=x.device)
        keep[start:stop] = False
        return torch.where(keep | ~is_init.unsqueeze(-1), x, 0.0)

    def make_primer(self) -> TensorDictPrimer | None:
        """The transform that gives the env a zero GRU state (None for the MLP)."""
        if not self.recurrent:
            return None
        spec = Composite(
            agents=Composite(rnn_hidden=Unbounded(shape=(self.n_agents, self.hidden_size)), shape=(self.n_agents,))
        )
        return TensorDictPrimer(spec, reset_key="_reset", expand_specs=True)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get(OBS_KEY)
        is_init = tensordict.get("is_init", None)
        if self.init_blank is not None and is_init is not None:  # [*B, 1] -> [*B, 1 (agents)]
            obs = self._blank(obs, is_init)
        x = torch.relu(self.fc1(obs))
        if self.recurrent:
            hidden = tensordict.get(HIDDEN_KEY, None)
            if hidden is None:
                hidden = torch.zeros(*obs.shape[:-1], self.hidden_size, device=obs.device, dtype=obs.dtype)
            if is_init is not None:  # a new battle starts from a zero state: [*B, 1] -> [*B, 1, 1]
                hidden = torch.where(is_init.unsqueeze(-1), 0.0, hidden)
            flat = x.reshape(-1, 1, self.hidden_size)
            out, h = self.rnn(flat, hidden.reshape(1, -1, self.hidden_size).contiguous())
            x = out.reshape(*obs.shape[:-1], self.hidden_size)
            tensordict.set(("next", *HIDDEN_KEY), h.reshape(*obs.shape[:-1], self.hidden_size))
        else:
            x = self.rnn(x)
        tensordict.set(VALUE_KEY, self.fc2(x))
        return tensordict

    def agent_q_function(self, tensordict: TensorDictBase, agent: int):
        """``q_fn(x, index)``: this agent's Q-values for candidate observations ``x``.

        The crafters' protocol (:mod:`torchrl_marl_attack.attacks.crafters`): ``x``
        [M, obs] are candidate observations of ``agent`` in the battles ``index`` [M]
        of ``tensordict`` (batch [B]); each is evaluated from that battle's current
        hidden state, so the Q-values are the ones the agent would act on if it saw
        ``x``. Differentiable in ``x``; the hidden state is a constant.
        """
        hidden, init = None, None
        if self.init_blank is not None and tensordict.get("is_init", None) is not None:
            init = tensordict.get("is_init").reshape(-1)  # per battle
        if self.recurrent:
            obs = tensordict.get(OBS_KEY)
            hidden = tensordict.get(HIDDEN_KEY, None)
            hidden = (torch.zeros(*obs.shape[:-1], self.hidden_size, device=obs.device, dtype=obs.dtype)
                      if hidden is None else hidden)
            hidden = hidden[..., agent, :]
            is_init = tensordict.get("is_init", None)
            if is_init is not None:
                hidden = torch.where(is_init, 0.0, hidden)
            hidden = hidden.reshape(-1, self.hidden_size).detach()

        def q_fn(x: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
            if init is not None:
                x = self._blank(x, init[index])
            z = torch.relu(self.fc1(x))
            if self.recurrent:
                out, _ = self.rnn(z[:, None], hidden[index][None].contiguous())
                z = out[:, 0]
            else:
                z = self.rnn(z)
            return self.fc2(z)

        def q_and_jacobian(x: torch.Tensor, index: torch.Tensor, weights: torch.Tensor | None = None):
            # analytic dQ/dx of one step (fc1 -> ReLU -> GRU cell -> fc2), batched matmuls only;
            # with weights [M, k, n], weights @ dQ/dx (see attacks.crafters.jacobian)
            with torch.no_grad():
                if init is not None:
                    x = self._blank(x, init[index])
                pre = self.fc1(x)
                z = torch.relu(pre)
                gate = (pre > 0).to(x.dtype)[:, None, :]  # [M, 1, H]
                w2 = self.fc2.weight if weights is None else weights @ self.fc2.weight  # [n or M x k, H]
                w2 = w2 if w2.dim() == 3 else w2[None]
                if not self.recurrent:
                    lin1 = self.rnn[0]
                    pre2 = lin1(z)
                    out = torch.relu(pre2)
                    dz = (w2 * (pre2 > 0).to(x.dtype)[:, None, :]) @ lin1.weight  # [M, k, H]
                else:
                    h = hidden[index]
                    H = self.hidden_size
                    gi = z @ self.rnn.weight_ih_l0.T + self.rnn.bias_ih_l0
                    gh = h @ self.rnn.weight_hh_l0.T + self.rnn.bias_hh_l0
                    r = torch.sigmoid(gi[:, :H] + gh[:, :H])
                    u = torch.sigmoid(gi[:, H:2 * H] + gh[:, H:2 * H])
                    hn = gh[:, 2 * H:]
                    n = torch.tanh(gi[:, 2 * H:] + r * hn)
                    out = (1 - u) * n + u * h
                    c_n = (1 - u) * (1 - n * n)  # dh'/d(input of n)
                    # d h'/dz = diag(c_n) W_in + diag(c_n hn r(1-r)) W_ir + diag((h - n) u(1-u)) W_iz
                    coeff = torch.cat([c_n * hn * r * (1 - r), (h - n) * u * (1 - u), c_n], dim=-1)  # [M, 3H]
                    dz = (w2.repeat(1, 1, 3) * coeff[:, None, :]) @ self.rnn.weight_ih_l0  # [M, k, H]
                q = self.fc2(out)
                jac = (dz * gate) @ self.fc1.weight  # [M, k, obs]
                if init is not None:  # the blanked features do not move the first step's Q-values
                    jac = self._blank(jac, init[index][:, None])
                return q, jac

        q_fn.jacobian = q_and_jacobian
        return q_fn

    def hidden_states(self, obs: torch.Tensor) -> torch.Tensor | None:
        """The GRU state each step starts from, over whole sequences from a zero state: [B, T, A, obs] ->
        [B, T, A, hidden] (zeros at t = 0; the state :meth:`unroll` reaches after t - 1); None for the MLP."""
        if not self.recurrent:
            return None
        B, T, A, _ = obs.shape
        seq = torch.relu(self.fc1(obs)).permute(0, 2, 1, 3).reshape(B * A, T, self.hidden_size)
        out, _ = self.rnn(seq)
        after = out.reshape(B, A, T, self.hidden_size).permute(0, 2, 1, 3)
        return torch.cat([torch.zeros_like(after[:, :1]), after[:, :-1]], dim=1)

    def unroll(self, obs: torch.Tensor) -> torch.Tensor:
        """Q-values over whole sequences from a zero state: [B, T, A, obs] -> [B, T, A, n_actions]."""
        B, T, A, _ = obs.shape
        x = torch.relu(self.fc1(obs))
        if self.recurrent:
            seq = x.permute(0, 2, 1, 3).reshape(B * A, T, self.hidden_size)
            out, _ = self.rnn(seq)
            x = out.reshape(B, A, T, self.hidden_size).permute(0, 2, 1, 3)
        else:
            x = self.rnn(x)
        return self.fc2(x)


class HyperQMixer(QMixer):
    """TorchRL's ``QMixer`` with two-layer hypernetworks for the mixing weights (pymarl's and EPyMARL's
    ``hypernet_layers: 2``, the default of their QMIX configs): ``hyper_w_1`` and ``hyper_w_final`` are
    ``Linear(state, hypernet_embed) -> ReLU -> Linear``, the rest (``hyper_b_1``, ``V``, the mixing) is
    ``QMixer``'s. Written here because TorchRL's ``QMixer`` has one-layer hypernetworks only; its
    parameter names are pymarl's, so a pymarl ``mixer.th`` loads as it is.

        >>> m = HyperQMixer(state_shape=(120,), mixing_embed_dim=32, n_agents=5, hypernet_embed=64, device="cpu")
        >>> m.mix(torch.zeros(4, 5, 1), torch.zeros(4, 120)).shape
        torch.Size([4, 1])
    """

    def __init__(self, state_shape, mixing_embed_dim: int, n_agents: int, hypernet_embed: int = 64, device="cpu"):
        super().__init__(state_shape=state_shape, mixing_embed_dim=mixing_embed_dim, n_agents=n_agents, device=device)
        self.hypernet_embed = hypernet_embed
        self.hyper_w_1 = nn.Sequential(nn.Linear(self.state_dim, hypernet_embed, device=device), nn.ReLU(),
                                       nn.Linear(hypernet_embed, self.embed_dim * n_agents, device=device))
        self.hyper_w_final = nn.Sequential(nn.Linear(self.state_dim, hypernet_embed, device=device), nn.ReLU(),
                                           nn.Linear(hypernet_embed, self.embed_dim, device=device))


def make_mixer(kind: str, n_agents: int, state_dim: int, embed_dim: int = 32, device="cpu",
               hypernet_layers: int = 1, hypernet_embed: int = 64) -> TensorDictModule:
    """TorchRL's ``QMixer`` or ``VDNMixer`` as a TensorDict module on ``"state"``.

    Reads ``("agents", "chosen_action_value")`` [*B, n_agents, 1] (and ``"state"``
    for QMIX) and writes ``"chosen_action_value"`` [*B, 1], the team's Q_total.
    ``hypernet_layers=2`` gives QMIX two-layer hypernetworks of width ``hypernet_embed``
    (:class:`HyperQMixer`, pymarl's default); this project's teams have one.
    """
    if kind == "qmix":
        if hypernet_layers == 1:
            mixer = QMixer(state_shape=(state_dim,), mixing_embed_dim=embed_dim, n_agents=n_agents, device=device)
        elif hypernet_layers == 2:
            mixer = HyperQMixer(state_shape=(state_dim,), mixing_embed_dim=embed_dim, n_agents=n_agents,
                                hypernet_embed=hypernet_embed, device=device)
        else:
            raise ValueError(f"hypernet_layers={hypernet_layers!r}; valid: [1, 2] (pymarl's QMixer has no other)")
        in_keys = [("agents", "chosen_action_value"), "state"]
    elif kind == "vdn":
        mixer = VDNMixer(n_agents=n_agents, device=device)
        in_keys = [("agents", "chosen_action_value")]
    else:
        raise ValueError(f"unknown mixer {kind!r}; choose 'qmix' or 'vdn'")
    return TensorDictModule(mixer, in_keys=in_keys, out_keys=["chosen_action_value"])


def make_team_policy(qnet: AgentQNetwork) -> TensorDictSequential:
    """Greedy masked policy: Q-network then TorchRL's ``QValueModule`` over the mask."""
    qvalue = QValueModule(
        action_space="categorical",
        action_value_key=VALUE_KEY,
        action_mask_key=MASK_KEY,
        out_keys=[ACTION_KEY, VALUE_KEY, ("agents", "chosen_action_value")],
    )
    return TensorDictSequential(qnet, qvalue)


class AnnealedEGreedy(EGreedyModule):
    """TorchRL's ``EGreedyModule`` with a cheaper :meth:`step`, to the same bits.

    Why: ``EGreedyModule.step(frames)`` runs ``frames`` tensor operations (one per frame), 36 ms per
    collector batch of 1280 frames here (2% of a training run's time), and keeps running them once epsilon
    has reached its floor. This one runs the same recurrence,
    ``eps = max(eps_end, eps - (eps_init - eps_end) / annealing_num_steps)``, on 0-d numpy arrays of the
    tensors' dtypes (IEEE arithmetic, as the tensors) and stops at the floor.

    Example:
        >>> from torchrl.data import Categorical
        >>> greedy = AnnealedEGreedy(Categorical(4), eps_init=1.0, eps_end=0.05, annealing_num_steps=100)
        >>> greedy.step(60); round(float(greedy.eps), 4)
        0.43
        >>> greedy.step(1000); float(greedy.eps) == float(greedy.eps_end)
        True
    """

    def step(self, frames: int = 1) -> None:
        # TorchRL's arithmetic on 0-d numpy arrays: the decrement as it computes it, each frame's
        # max(floor, eps - decrement) in the promoted dtype, stored in eps's own dtype (float32)
        decrement = ((self.eps_init - self.eps_end) / self.annealing_num_steps).cpu().numpy()
        floor, eps = self.eps_end.cpu().numpy(), self.eps.cpu().numpy()
        for _ in range(int(frames)):
            if eps <= floor:  # at the floor every further frame gives the floor
                eps = floor.astype(eps.dtype)
                break
            eps = np.maximum(floor, eps - decrement).astype(eps.dtype)
        self.eps.data.copy_(torch.as_tensor(eps))


def make_exploration(env, eps_init: float = 1.0, eps_end: float = 0.05, annealing_steps: int = 50_000) -> EGreedyModule:
    """Epsilon-greedy over the env's action spec and mask (random = legal): :class:`AnnealedEGreedy`."""
    return AnnealedEGreedy(
        env.full_action_spec[ACTION_KEY],
        eps_init=float(eps_init),
        eps_end=float(eps_end),
        annealing_num_steps=int(annealing_steps),
        action_key=ACTION_KEY,
        action_mask_key=MASK_KEY,
    )


def team_env(env: EnvBase, qnet: AgentQNetwork) -> TransformedEnv:
    """``env`` with what the Q-network needs to act step by step.

    ``InitTracker`` marks the first step of every battle (``"is_init"``) and, for the
    GRU, a ``TensorDictPrimer`` carries ``("agents", "rnn_hidden")`` from step to
    step and zeroes it on reset.
    """
    return TransformedEnv(env, Compose(*team_env_transforms(qnet)))


def team_env_transforms(qnet: AgentQNetwork) -> list:
    """The transforms of :func:`team_env`: ``InitTracker``, then the GRU state's primer (none for the MLP)."""
    transforms = [InitTracker()]
    primer = qnet.make_primer()
    if primer is not None:
        transforms.append(primer)
    return transforms
