"""Threat models of step 2: a query-only victim (finite differences, queries counted) and transfer from a surrogate."""

import pytest
import torch

from torchrl_marl_attack.attacks import FGSM, JSMA, AttackSpec, DynamicJSMA, ItFGSM
from torchrl_marl_attack.attacks.access import QueryOracle, check_access_options
from torchrl_marl_attack.attacks.crafters import jacobian
from torchrl_marl_attack.experiments import evaluate_attack

from tiny_checkpoints import tiny_checkpoints


def _net(D=6, A=4, hidden=None, seed=0):
    torch.manual_seed(seed)
    if hidden is None:
        return torch.nn.Linear(D, A)
    return torch.nn.Sequential(torch.nn.Linear(D, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, A))


@pytest.mark.parametrize("difference", ["central", "forward"])
def test_zoo_recovers_a_linear_victims_jacobian_and_counts_its_queries(difference):
    net = _net()
    oracle = QueryOracle(lambda x, index: net(x), n=3, estimator="zoo", difference=difference)
    x = torch.rand(3, 6)
    q, jac = oracle.jacobian(x, torch.arange(3))
    torch.testing.assert_close(jac, net.weight.detach().expand(3, 4, 6), atol=2e-3, rtol=0)
    torch.testing.assert_close(q, net(x).detach())
    per_estimate = 12 if difference == "central" else 6
    assert oracle.queries.tolist() == [1 + per_estimate] * 3
    oracle(x, torch.arange(3))  # an answer the attacker already has is free
    assert oracle.queries.tolist() == [1 + per_estimate] * 3


def test_spsa_is_an_unbiased_direction_estimate_restricted_to_the_allowed_features():
    net = _net(D=20, A=3)
    mask = torch.zeros(20, dtype=torch.bool)
    mask[:10] = True
    oracle = QueryOracle(lambda x, index: net(x), n=1, estimator="spsa", directions=2000, feature_mask=mask)
    _, jac = oracle.jacobian(torch.zeros(1, 20), torch.arange(1))
    true = net.weight.detach()[:, :10]
    assert (jac[0, :, 10:] == 0).all()  # features the crafter may not change are never probed
    cosine = torch.nn.functional.cosine_similarity(jac[0, :, :10], true, dim=-1)
    assert (cosine > 0.95).all(), cosine
    assert oracle.queries.tolist() == [1 + 2000]


def test_the_answers_are_detached_so_no_crafter_can_reach_the_victims_gradient():
    net = _net()
    oracle = QueryOracle(lambda x, index: net(x), n=2)
    x = torch.zeros(2, 6, requires_grad=True)
    with pytest.raises(RuntimeError):
        torch.autograd.grad(oracle(x, torch.arange(2)).sum(), x)


@pytest.mark.parametrize("make", [lambda: JSMA(theta=0.3, max_iter=10), lambda: DynamicJSMA(thetas=(0.1, 0.5), max_iter=8),
                                  lambda: ItFGSM(epsilon=0.5, step_size=0.05), lambda: FGSM(epsilon=0.3)])
def test_a_crafter_on_exact_finite_differences_of_a_linear_victim_does_what_it_does_white_box(make):
    net = _net(D=6, A=4)
    torch.manual_seed(1)
    x, target = torch.rand(16, 6) * 0.4, torch.randint(4, (16,))
    white = make()(x, target, lambda z, index: net(z))
    oracle = QueryOracle(lambda z, index: net(z), n=16, estimator="zoo", difference="central", fd_step=0.01)
    black = make()(x, target, oracle)
    torch.testing.assert_close(black.x, white.x, atol=1e-5, rtol=0)
    assert torch.equal(black.success, white.success)
    assert (oracle.queries > 0).all()


def test_the_query_budget_per_step_is_never_exceeded_and_reuse_saves_queries():
    net = _net(D=10, A=5, hidden=16)
    torch.manual_seed(2)
    x, target = torch.rand(64, 10) * 0.2, torch.randint(5, (64,))
    costs = {}
    for reuse in (1, 4):
        oracle = QueryOracle(lambda z, index: net(z), n=64, estimator="zoo", max_queries=45, reuse=reuse)
        DynamicJSMA(thetas=(0.1, 0.3, 0.9), max_iter=10)(x, target, oracle)
        assert int(oracle.queries.max()) <= 45
        costs[reuse] = oracle.queries.float().mean()
        unlimited = QueryOracle(lambda z, index: net(z), n=64, estimator="zoo", reuse=reuse)
        DynamicJSMA(thetas=(0.1, 0.3, 0.9), max_iter=10)(x, target, unlimited)
        assert int(unlimited.queries.max()) > 45  # the budget binds
    assert costs[4] < costs[1]


def test_the_jacobian_helper_uses_the_oracles_estimate():
    net = _net()
    oracle = QueryOracle(lambda x, index: net(x), n=2, estimator="zoo", difference="central")
    w = torch.zeros(2, 1, 4)
    w[:, 0, 1] = 1.0
    _, rows = jacobian(oracle, torch.zeros(2, 6), torch.arange(2), w)
    torch.testing.assert_close(rows[:, 0], net.weight.detach()[1].expand(2, 6), atol=2e-3, rtol=0)


@pytest.mark.parametrize("access, options, message", [
    ("quries", {}, "unknown access 'quries'; choose one of ['white_box', 'queries', 'transfer']"),
    ("queries", {"max_queries": 0}, "max_queries must be an integer >= 1"),
    ("queries", {"estimator": "nes"}, "unknown estimator 'nes'; choose one of ['zoo', 'spsa']"),
    ("queries", {"estimator": "zoo", "directions": 4}, "'directions' is for estimator 'spsa'"),
    ("queries", {"fd_step": -1}, "fd_step must be a number > 0"),
    ("queries", {"surrogate": "x"}, "'surrogate' does not apply to access 'queries' (an option of ['transfer'])"),
    ("transfer", {}, "access 'transfer' needs surrogate="),
    ("transfer", {"surrogate": "pretrained:nope"}, "unknown pretrained team 'nope'"),
])
def test_bad_access_is_refused_naming_the_value_and_the_valid_ones(access, options, message):
    with pytest.raises(ValueError) as e:
        AttackSpec("perturb", target="lw", crafter="jsma", access=access, access_options=options)
    assert message in str(e.value)


def test_access_needs_a_crafter_and_appears_in_the_spec_only_when_set():
    with pytest.raises(ValueError, match="needs threat model 'perturb'"):
        AttackSpec("direct", target="lw", access="queries")
    white = AttackSpec("perturb", target="lw", crafter="jsma")
    assert "access" not in white.to_dict() and "access_options" not in white.to_dict()  # 0.5's signatures hold
    black = AttackSpec("perturb", target="lw", crafter="jsma", access="QUERIES", access_options={"max_queries": 200})
    assert black.to_dict()["access"] == "queries"
    assert AttackSpec.from_dict(black.to_dict()) == black and hash(black) != hash(white)
    assert check_access_options("queries", {})["estimator"] == "spsa"


@pytest.mark.parametrize("estimator", [{"estimator": "spsa", "directions": 4}, {"estimator": "zoo"}],
                         ids=["spsa", "zoo"])
def test_a_query_only_cell_counts_its_queries_within_the_budget(estimator):
    """Through the spec and a battle, for both estimators (zoo with spsa's default 'directions' filled in was once
    refused at the first battle, after the spec's checks had passed)."""
    spec = AttackSpec("perturb", target="lw", crafter="djsma", crafter_options={"thetas": [0.5, 2.0], "max_iter": 4},
                      access="queries", access_options={**estimator, "max_queries": 30})
    s = evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=3, seed=0, threads=1)
    assert 1 <= s["mean_queries"] <= s["max_queries"] <= 30
    assert s["access"] == "queries" and s["access_options"]["max_queries"] == 30


def test_transfer_from_the_team_itself_is_the_white_box_attack_bit_for_bit():
    """The surrogate's GRU state, carried on what the victim saw, is the victim's own: same battles."""
    options = {"thetas": [0.3, 0.9], "max_iter": 6}
    white = evaluate_attack(AttackSpec("perturb", target="lw", crafter="djsma", crafter_options=options),
                            "pretrained:qmix_2s3z", episodes=4, seed=0, threads=1)
    transfer = evaluate_attack(AttackSpec("perturb", target="lw", crafter="djsma", crafter_options=options,
                                          access="transfer", access_options={"surrogate": "pretrained:qmix_2s3z"}),
                               "pretrained:qmix_2s3z", episodes=4, seed=0, threads=1)
    for key in ("win_rate", "mean_return", "target_success_rate", "crafter_success_rate", "mean_l1", "mean_iterations"):
        assert transfer[key] == white[key], key


def test_a_surrogate_of_another_map_is_refused_before_any_battle(tmp_path):
    team_3m, _ = tiny_checkpoints(tmp_path, "3m")
    spec = AttackSpec("perturb", target="lw", crafter="jsma", access="transfer", access_options={"surrogate": str(team_3m)})
    with pytest.raises(ValueError, match="3m"):
        evaluate_attack(spec, "pretrained:qmix_2s3z", episodes=2, seed=0)


def test_the_threats_grid_and_its_report_are_valid_as_shipped():
    """recipes/config/threats.yaml: every cell an AttackSpec, every table's and figure's cell in the grid."""
    from pathlib import Path

    from omegaconf import OmegaConf

    from torchrl_marl_attack.experiments import Grid, check_report, compose_config

    cfg = compose_config(Path(__file__).resolve().parents[1] / "recipes" / "config", "threats",
                         ["output_dir=unused", "surrogate=pretrained:qmix_2s3z"])
    grid = Grid.from_dict(OmegaConf.to_container(cfg.grid, resolve=True), n_agents=5)
    check_report(grid, grid.report)
    several = grid.select("several_direct", target="owr", k="2")[0]
    # no checkpoint given for the subset: each victim's shipped OWR
    assert several.spec.victims == [0, 1] and grid.adversaries[several.adversary].checkpoint is None
    joint = grid.select("several_joint")[0]
    from torchrl_marl_attack.pretrained import read_adversary_metadata, resolve_adversary_path

    assert read_adversary_metadata(resolve_adversary_path(grid.adversaries[joint.adversary].checkpoint))["victims"] \
        == joint.spec.victims == [0, 1]  # the shipped joint adversary is for exactly that subset
    assert {c.spec.access for c in grid.cells} == {"white_box", "queries", "transfer"}
    learned = grid.select("timing_learned_direct")[0]
    from torchrl_marl_attack.pretrained import adversary_budget, load_adversary, resolve_adversary_path

    shipped = load_adversary(resolve_adversary_path(grid.adversaries[learned.adversary].checkpoint))
    assert adversary_budget(shipped.metadata) == learned.spec.timing_options["fraction"]  # the budget it was trained under
