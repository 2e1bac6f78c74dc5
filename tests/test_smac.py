"""The SMACv2 task adapter against an env with the specs of TorchRL's ``SMACv2Env`` (no game binary here).

``FakeSMACv2`` records ``torchrl/envs/libs/smacv2.py``'s ``_make_specs`` (torchrl 0.15): its keys, shapes,
dtypes and bounds, with random observations, SMAC's masks (the no-op legal exactly for dead agents) and a
win reported in ``("info", "battle_won")`` at the end of a battle."""

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_marl_attack.envs.smac import make_smacv2_env
from torchrl_marl_attack.envs.tasks import make_task_env

N_AGENTS, N_ENEMIES, N_ACTIONS, OBS, STATE = 5, 5, 11, 80, 120  # SMAC's 2s3z


class FakeSMACv2(EnvBase):
    """TorchRL's ``SMACv2Env`` specs (categorical_actions=True), batch size (), a battle of ``length`` steps."""

    def __init__(self, seed=0, length=6, won=True):
        super().__init__(device="cpu", batch_size=())
        self.episode_limit, self.length, self.won = 120, length, won
        self.gen = torch.Generator().manual_seed(seed)
        self.reward_spec = Unbounded(shape=torch.Size((1,)))
        self.done_spec = Categorical(n=2, shape=torch.Size((1,)), dtype=torch.bool)
        self.full_action_spec = Composite({"agents": Composite(
            {"action": Categorical(N_ACTIONS, shape=torch.Size((N_AGENTS,)), dtype=torch.long)},
            shape=torch.Size((N_AGENTS,)))})
        info = Composite({"battle_won": Categorical(2, dtype=torch.bool), "episode_limit": Categorical(2, dtype=torch.bool),
                          "dead_allies": Bounded(low=0, high=N_AGENTS, dtype=torch.long, shape=()),
                          "dead_enemies": Bounded(low=0, high=N_ENEMIES, dtype=torch.long, shape=())})
        self.observation_spec = Composite({
            "agents": Composite({"observation": Bounded(low=-1.0, high=1.0, shape=torch.Size([N_AGENTS, OBS])),
                                 "action_mask": Categorical(2, torch.Size([N_AGENTS, N_ACTIONS]), dtype=torch.bool)},
                                shape=torch.Size((N_AGENTS,))),
            "state": Bounded(low=-1.0, high=1.0, shape=torch.Size((STATE,))),
            "info": info})

    def _observe(self, dead: int):
        obs = torch.rand(N_AGENTS, OBS, generator=self.gen) * 2 - 1
        mask = torch.ones(N_AGENTS, N_ACTIONS, dtype=torch.bool)
        mask[:, 0] = False
        mask[:dead] = False
        mask[:dead, 0] = True
        obs[:dead] = 0
        return obs, mask

    def _reset(self, tensordict=None):
        self.t = 0
        obs, mask = self._observe(0)
        return TensorDict({"agents": TensorDict({"observation": obs, "action_mask": mask}, [N_AGENTS]),
                           "state": torch.rand(STATE, generator=self.gen), "info": self.observation_spec["info"].zero(),
                           "done": torch.zeros(1, dtype=torch.bool), "terminated": torch.zeros(1, dtype=torch.bool)}, [])

    def _step(self, tensordict):
        self.t += 1
        done = self.t >= self.length
        obs, mask = self._observe(min(self.t // 2, N_AGENTS - 1))
        info = self.observation_spec["info"].zero()
        info["battle_won"] = torch.tensor(done and self.won)
        return TensorDict({"agents": TensorDict({"observation": obs, "action_mask": mask}, [N_AGENTS]),
                           "state": torch.rand(STATE, generator=self.gen), "info": info,
                           "reward": torch.ones(1), "done": torch.tensor([done]), "terminated": torch.tensor([done])}, [])

    def _set_seed(self, seed):
        pass


def test_the_adapter_gives_the_battles_layout_and_reads_the_win():
    env = make_smacv2_env("2s3z", num_envs=3, env_factory=lambda i: FakeSMACv2(seed=i, won=i != 1))
    battle = make_task_env("2s3z", num_envs=3, seed=0)
    for key in (("agents", "observation"), ("agents", "action_mask"), "state", "battle_won"):
        ours, theirs = env.observation_spec[key], battle.observation_spec[key]
        assert ours.shape == theirs.shape and ours.dtype == theirs.dtype, key
    assert env.layout.names == battle.layout.names  # SMAC's features, named: the crafters perturb the continuous ones
    assert env.task.has_win and env.task.noop_means_dead and env.task.name == "smacv2:2s3z"
    td = env.reset()
    obs = td["agents", "observation"]
    assert obs[..., OBS:OBS + N_ACTIONS].eq(0).all()  # no last action at the first step, as pymarl feeds it
    assert torch.equal(obs[..., OBS + N_ACTIONS:], torch.eye(N_AGENTS).expand(3, N_AGENTS, N_AGENTS))
    td["agents", "action"] = torch.full((3, N_AGENTS), 4)
    nxt = env.step(td)["next"]
    assert nxt["agents", "observation"][..., OBS + 4].eq(1).all()
    assert nxt["agents", "observation"][..., OBS:OBS + N_ACTIONS].sum(-1).eq(1).all()
    rollout = env.rollout(6, break_when_any_done=False)
    assert rollout["next", "battle_won"][:, -1].flatten().tolist() == [True, False, True]
    assert not rollout["next", "battle_won"][:, :-1].any()


def test_the_shipped_team_and_a_pymarl_team_play_it(tmp_path, shipped_team):
    from torchrl_marl_attack.attacks import AttackSpec, build_attack_policy
    from torchrl_marl_attack.pretrained import check_compatible
    from torchrl_marl_attack.teams import export_pymarl_team, load_pymarl_team

    env = make_smacv2_env("2s3z", num_envs=2, env_factory=lambda i: FakeSMACv2(seed=i))
    paths = export_pymarl_team(shipped_team, tmp_path)
    team = load_pymarl_team(paths["agent"], paths["mixer"], config=paths["config"], task="smacv2:2s3z")
    assert team.metadata["map"] == "smacv2:2s3z" and team.metadata["task"]["name"] == "smacv2:2s3z"
    check_compatible(team.metadata, env, "pymarl team")
    wrapped = team.wrap_env(env)
    policy = build_attack_policy(AttackSpec("perturb", target="lw", crafter="djsma"), team, wrapped)
    td = wrapped.rollout(5, policy, break_when_any_done=False)
    assert td["agents", "action"].shape == (2, 5, N_AGENTS)
    legal = td["agents", "action_mask"].gather(-1, td["agents", "action"][..., None])
    assert legal.all()


def test_without_the_game_the_error_says_what_to_install():
    with pytest.raises(ImportError, match="StarCraft II .*smacv2"):
        make_task_env("smacv2:2s3z", num_envs=1)
    with pytest.raises(ValueError, match="max_steps does not apply"):
        make_task_env("smacv2:2s3z", max_steps=10)
