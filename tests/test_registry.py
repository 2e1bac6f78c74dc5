"""Extension points are registries: a crafter defined outside the package is one class and its registration."""

from __future__ import annotations

import pytest
import torch

from torchrl_marl_attack.attacks import CRAFTER_OPTIONS, CRAFTERS, AttackSpec, Crafter, register_crafter
from torchrl_marl_attack.attacks.crafters import CRAFTER_REGISTRY, FGSM, jacobian, legal_argmax
from torchrl_marl_attack.experiments import Grid, evaluate_attack, run_grid


class TargetGradientStep(Crafter):
    """A toy targeted crafter: one step of ``step`` along the sign of the target's gradient."""

    name = "toy_step"
    options = {"step": 0.3, "on_failure": "keep"}

    def __init__(self, step: float = options["step"], **kwargs):
        super().__init__(**kwargs)
        if step <= 0:
            raise ValueError(f"step must be > 0, got {step}")
        self.step = float(step)

    def forward(self, x, target, q_fn, action_mask=None):
        x0 = x.detach()
        index = torch.arange(x0.shape[0])
        weights = torch.nn.functional.one_hot(target, action_mask.shape[-1] if action_mask is not None
                                              else q_fn(x0[:1], index[:1]).shape[-1]).to(x0.dtype)[:, None]
        _, grad = jacobian(q_fn, x0, index, weights)
        x_adv = self._project(x0 + self.step * grad[:, 0].sign(), x0)
        with torch.no_grad():
            success = legal_argmax(q_fn(x_adv, index), action_mask) == target
        return self._result(x_adv, x0, success, torch.ones_like(target))


@pytest.fixture
def registered():
    register_crafter(TargetGradientStep)
    yield
    CRAFTER_REGISTRY.unregister("toy_step")


def test_a_crafter_registered_from_outside_runs_through_spec_evaluation_and_grid(registered, tmp_path):
    assert "toy_step" in CRAFTERS and CRAFTER_OPTIONS["toy_step"]["step"] == 0.3
    spec = AttackSpec("perturb", target="lw", crafter="toy_step", crafter_options={"step": 0.5})
    s = evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=4, seed=0)
    assert s["crafter"] == "toy_step" and s["attacked_steps"] > 0 and s["mean_linf"] <= 0.5 + 1e-6
    with pytest.raises(ValueError, match="option 'theta' does not apply to crafter 'toy_step'"):
        AttackSpec("perturb", target="lw", crafter="toy_step", crafter_options={"theta": 0.5})
    with pytest.raises(ValueError, match="step must be > 0"):
        AttackSpec("perturb", target="lw", crafter="toy_step", crafter_options={"step": 0.0})
    grid = Grid.from_dict({"sections": {"toy": {"episodes": 2, "spec": {"threat": "perturb", "crafter": "toy_step",
                                                                         "target": "lw"}}}}, n_agents=5)
    results = run_grid(grid, "pretrained:qmix_2s3z", tmp_path, progress=False)
    assert results.get("toy")["crafter"] == "toy_step"


def test_without_its_registration_the_crafter_is_unknown():
    assert "toy_step" not in CRAFTERS
    with pytest.raises(ValueError, match=r"unknown crafter 'toy_step'; choose one of \['fgsm', 'itfgsm', 'jsma', 'djsma'\]"):
        AttackSpec("perturb", target="lw", crafter="toy_step")


def test_a_name_is_registered_once_and_a_class_must_declare_its_options():
    class Again(TargetGradientStep):
        name = "fgsm"

    with pytest.raises(ValueError, match="crafter 'fgsm' is already registered"):
        register_crafter(Again)

    class Bare(Crafter):
        pass

    with pytest.raises(TypeError, match="must declare name"):
        register_crafter(Bare)


def test_fgsm_has_one_default():
    """The class's default is the factory's (they disagreed: 0.1 in the class, 0.5 in the factory)."""
    assert FGSM().epsilon == CRAFTER_OPTIONS["fgsm"]["epsilon"] == 0.5



def _make_rank_loss():
    from torchrl_marl_attack.objectives import OWRLoss

    class RankOWR(OWRLoss):
        calls = 0

        def d_diff(self, q_adv, victim_q, legal):
            RankOWR.calls += 1
            pi = torch.softmax(q_adv.masked_fill(~legal, -torch.inf) / self.tau, dim=-1)
            better = (victim_q[..., None, :] > victim_q[..., :, None]) & legal[..., None, :]  # [*, a, b]: b beats a
            rank = better.float().sum(-1) / legal.float().sum(-1, keepdim=True).clamp(min=1)
            return -(pi * rank).sum(-1)

    return RankOWR


def _train(tmp_path, name):
    from pathlib import Path

    from omegaconf import OmegaConf

    from torchrl_marl_attack.training import train_adversary

    cfg = OmegaConf.load(Path(__file__).parent.parent / "recipes" / "config" / "train_adversary.yaml")
    cfg.pop("hydra")
    cfg.merge_with(OmegaConf.from_dotlist([
        "total_steps=2560", "eval.interval=2560", "eval.episodes=4", "buffer.warmup=640", "env.num_envs=16",
        "lambda_=0.1", "threads=1", f"loss.name={name}", f"output_dir={tmp_path / 'adv'}"]))
    return train_adversary(cfg)


def test_a_loss_registered_from_outside_trains_an_adversary(tmp_path):
    from torchrl_marl_attack.objectives import ADVERSARY_LOSSES, register_adversary_loss

    RankOWR = _make_rank_loss()
    register_adversary_loss("rank_owr")(RankOWR)
    try:
        summary = _train(tmp_path, "rank_owr")
    finally:
        ADVERSARY_LOSSES.unregister("rank_owr")
    assert RankOWR.calls > 0 and "win_rate" in summary  # its regulariser ran in the updates
    assert (tmp_path / "adv" / "best.safetensors").exists()


def test_without_its_registration_the_loss_is_refused_before_any_battle(tmp_path):
    with pytest.raises(ValueError, match=r"unknown adversary loss 'rank_owr'; choose one of \['owr'\]"):
        _train(tmp_path, "rank_owr")
    assert not (tmp_path / "adv").exists()


def test_train_team_chooses_its_loss_by_name_or_class(tmp_path):
    from pathlib import Path

    from torchrl_marl_attack.experiments import compose_config
    from torchrl_marl_attack.objectives import TEAM_LOSSES, RecurrentQMixerLoss, register_team_loss
    from torchrl_marl_attack.training import train_team

    class CountingQMixerLoss(RecurrentQMixerLoss):
        calls = 0

        def forward(self, tensordict):
            CountingQMixerLoss.calls += 1
            return super().forward(tensordict)

    cfg = compose_config(Path(__file__).parent.parent / "recipes" / "config", "train_team", [
        "map=3m", "total_steps=1280", "eval.interval=1280", "eval.episodes=4", "buffer.warmup_episodes=8",
        "buffer.batch_episodes=4", "threads=1", "loss.name=counting", f"output_dir={tmp_path / 'team'}"])
    with pytest.raises(ValueError, match=r"unknown team loss 'counting'; choose one of \['recurrent_qmix'\]"):
        train_team(cfg)
    register_team_loss("counting")(CountingQMixerLoss)
    try:
        train_team(cfg)
    finally:
        TEAM_LOSSES.unregister("counting")
    assert CountingQMixerLoss.calls > 0


def test_a_target_registered_from_outside_runs_through_spec_and_evaluation():
    from torchrl_marl_attack.attacks import TARGET_POLICIES, TARGET_REGISTRY, register_target
    from torchrl_marl_attack.attacks.targets import TargetPolicy

    class SecondBest(TargetPolicy):
        """The victim's second-highest legal score: the nearest lure."""

        in_keys = [("agents", "action_mask"), ("agents", "action_value")]

        def choose(self, tensordict, mask):
            q = tensordict.get(("agents", "action_value"))[..., self.victim, :].masked_fill(~mask, -torch.inf)
            best = q.argmax(-1, keepdim=True)
            second = q.scatter(-1, best, -torch.inf).argmax(-1)
            return torch.where(mask.sum(-1) > 1, second, best.squeeze(-1))

    with pytest.raises(ValueError, match="unknown target policy 'second_best'"):
        AttackSpec("direct", target="second_best")
    register_target("second_best", lambda team, victim, n_agents, adversary=None, seed=None: SecondBest(victim, n_agents))
    try:
        assert "second_best" in TARGET_POLICIES
        s = evaluate_attack(AttackSpec("perturb", target="second_best", crafter="djsma"), "pretrained:qmix_2s3z",
                            episodes=4)
        assert s["target"] == "second_best" and s["target_success_rate"] > 0.5
    finally:
        TARGET_REGISTRY.unregister("second_best")


def test_a_task_family_registered_from_outside_runs_end_to_end(tmp_path):
    """A family of one's own (here VMAS's navigation under another name, with its own defaults) is one function
    and its registration; make_task_env, a team's task and the evaluation read it; unregistered, it is refused."""
    from torchrl.envs import VmasEnv

    from torchrl_marl_attack.attacks import AttackSpec
    from torchrl_marl_attack.envs.tasks import (TASK_FAMILIES, TASK_FAMILY_REGISTRY, battle_seed, make_task_env,
                                                register_task_family, wrap_marl_env)
    from tensordict.nn import TensorDictModule, TensorDictSequential
    from torchrl.modules import MLP, QValueModule

    from torchrl_marl_attack.experiments import evaluate_attack
    from torchrl_marl_attack.teams import TorchRLTeam

    def toy(rest, *, name, num_envs, device, seed, stream, max_steps, **kwargs):
        base = VmasEnv(rest, num_envs=num_envs, device=device, continuous_actions=False, categorical_actions=True,
                       max_steps=max_steps or 7, seed=battle_seed(seed, stream), n_agents=2, **kwargs)
        return wrap_marl_env(base, name, max_steps or 7)

    register_task_family("toy", toy)
    try:
        assert "toy" in TASK_FAMILIES
        env = make_task_env("toy:navigation", num_envs=3, seed=0)
        assert env.task.name == "toy:navigation" and env.n_agents == 2 and env.task.episode_limit == 7
        net = TensorDictModule(MLP(in_features=env.layout.size, out_features=env.n_actions, num_cells=[8]),
                               in_keys=[("agents", "observation")], out_keys=[("agents", "action_value")])
        policy = TensorDictSequential(net, QValueModule(action_space="categorical",
                                                        action_value_key=("agents", "action_value")))
        team = TorchRLTeam(policy, task={"name": "toy:navigation", "max_steps": 7, "kwargs": {}})
        s = evaluate_attack(AttackSpec("perturb", target="lw", crafter="djsma"), team, episodes=3, seed=0)
        assert s["episodes"] == 3 and s["mean_length"] <= 7
    finally:
        TASK_FAMILY_REGISTRY.unregister("toy")
    with pytest.raises(ValueError, match="unknown task family 'toy'"):
        make_task_env("toy:navigation")


def test_an_access_mode_registered_from_outside_runs_through_spec_evaluation_and_grid(tmp_path):
    """A mode of one's own: the victim's values seen through additive noise (a noisy oracle), gradients by autograd
    on the noisy values; its option checked by the spec, its cells run by evaluate_attack and a grid."""
    from torchrl_marl_attack.attacks.access import (ACCESS, ACCESS_OPTIONS, ACCESS_REGISTRY, AccessBinding,
                                                    AccessMode, register_access)

    class NoisyValues(AccessMode):
        name, options = "noisy_values", {"sigma": 0.1}
        calls = 0

        @classmethod
        def check_options(cls, options, given=None):
            if not options["sigma"] >= 0:
                raise ValueError(f"access option sigma must be >= 0, got {options['sigma']!r}")

        def bind(self, team, env, victim, crafter, device):
            def of(agent):
                def victim_q(td):
                    q_fn = team.q_function(td, agent)

                    def noisy(x, index):
                        NoisyValues.calls += 1
                        q = q_fn(x, index)
                        return q + self.config["sigma"] * torch.randn(q.shape, generator=torch.Generator().manual_seed(0))
                    return noisy
                return victim_q
            return AccessBinding(of)

    with pytest.raises(ValueError, match="unknown access 'noisy_values'"):
        AttackSpec("perturb", target="lw", crafter="fgsm", access="noisy_values")
    register_access(NoisyValues)
    try:
        assert "noisy_values" in ACCESS and ACCESS_OPTIONS["noisy_values"] == {"sigma": 0.1}
        with pytest.raises(ValueError, match="access option sigma must be >= 0, got -1"):
            AttackSpec("perturb", target="lw", crafter="fgsm", access="noisy_values", access_options={"sigma": -1})
        spec = AttackSpec("perturb", target="lw", crafter="fgsm", access="noisy_values", access_options={"sigma": 0.5})
        s = evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=4, seed=0)
        assert s["access"] == "noisy_values" and s["attacked_steps"] > 0 and NoisyValues.calls > 0
        fields = {k: v for k, v in spec.to_dict().items() if k not in ("victim", "seed")}
        grid = Grid.from_dict({"sections": {"noisy": {"episodes": 2, "spec": fields}}}, n_agents=5)
        assert run_grid(grid, "pretrained:qmix_2s3z", tmp_path, progress=False).get("noisy")["access"] == "noisy_values"
    finally:
        ACCESS_REGISTRY.unregister("noisy_values")
    assert "noisy_values" not in ACCESS


def test_a_timing_registered_from_outside_runs_through_spec_and_evaluation():
    """A rule of one's own (attack the first steps of each battle only), under the budget AttackTiming keeps."""
    from torchrl_marl_attack.attacks.timing import TIMING_REGISTRY, TIMINGS, TimingRule, register_timing

    class Opening(TimingRule):
        name, options = "opening", {"fraction": None, "steps": 5}

        @classmethod
        def check_options(cls, options):
            if "steps" in options and not (isinstance(options["steps"], int) and options["steps"] >= 1):
                raise ValueError(f"timing option steps must be an integer >= 1, got {options['steps']!r}")

        def want(self, tensordict, q, mask, steps):
            return steps < self.config["steps"]

    with pytest.raises(ValueError, match="unknown timing 'opening'"):
        AttackSpec("direct", target="lw", timing="opening", timing_options={"fraction": 1.0})
    register_timing(Opening)
    try:
        assert "opening" in TIMINGS
        with pytest.raises(ValueError, match="timing option steps must be an integer >= 1, got 0"):
            AttackSpec("direct", target="lw", timing="opening", timing_options={"fraction": 1.0, "steps": 0})
        with pytest.raises(ValueError, match=r"timing 'opening' needs \['fraction'\]"):
            AttackSpec("direct", target="lw", timing="opening")
        spec = AttackSpec("direct", target="lw", timing="opening", timing_options={"fraction": 1.0, "steps": 3})
        s = evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=8, seed=0)
        # at most 3 attacked steps per battle (the rule), of battles of about 100 steps
        assert s["timing"] == "opening" and 0 < s["attacked_step_fraction"] * s["mean_length"] <= 3 + 1e-6
    finally:
        TIMING_REGISTRY.unregister("opening")
    assert "opening" not in TIMINGS
