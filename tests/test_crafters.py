"""Attack step 2 on small random networks: invariants of every crafter x budget x action mask,
success on targets known to be reachable, make_crafter's options, d-JSMA's semantics."""

import re

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_marl_attack.attacks import CRAFTERS as CRAFTER_NAMES
from torchrl_marl_attack.attacks import make_crafter
from torchrl_marl_attack.attacks import stateless_q
from torchrl_marl_attack.attacks.crafters import (FGSM, JSMA, DynamicJSMA, ItFGSM, best_pair, compiled_sequential_jacobian,
                                                 legal_argmax, pair_saliency, sequential_jacobian)
from torchrl_marl_attack.attacks.factory import CRAFTER_OPTIONS
from torchrl_marl_attack.envs import ObservationLayout

D, N_ACT = 12, 5


def _setup(seed, n=24):
    g = torch.Generator().manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(D, 16), torch.nn.Tanh(), torch.nn.Linear(16, N_ACT))
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=g))
    x = torch.rand(n, D, generator=g) * 2 - 1
    target = torch.randint(N_ACT, (n,), generator=g)
    mask = torch.rand(D, generator=g) > 0.3
    return net, x, target, mask


def _legal(seed, target):
    """Random legal-action masks that always allow the target."""
    g = torch.Generator().manual_seed(seed + 1)
    legal = torch.rand(target.shape[0], N_ACT, generator=g) > 0.4
    return legal.scatter(1, target[:, None], True)


CRAFTERS = {
    "fgsm": lambda **kw: FGSM(epsilon=0.3, **kw),
    "itfgsm": lambda **kw: ItFGSM(epsilon=0.6, step_size=0.1, **kw),
    "jsma": lambda **kw: JSMA(theta=0.4, max_iter=8, **kw),
    "djsma": lambda **kw: DynamicJSMA(thetas=(0.2, 0.6), max_iter=6, **kw),
}
TARGETED = ("itfgsm", "jsma", "djsma")
BUDGETS = {"none": {}, "l1": {"max_l1": 1.5}, "linf": {"max_linf": 0.25}, "l0": {"max_l0": 3}}


@pytest.mark.parametrize("masked", [False, True], ids=["all-legal", "action-mask"])
@pytest.mark.parametrize("budget", sorted(BUDGETS))
@pytest.mark.parametrize("name", sorted(CRAFTERS))
@settings(max_examples=3, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_crafter_invariants(name, budget, masked, seed):
    """Every crafter x budget x action-mask combination runs (hypothesis draws only the random inputs)."""
    budget = BUDGETS[budget]
    net, x, target, mask = _setup(seed)
    legal = _legal(seed, target) if masked else None
    crafter = CRAFTERS[name](feature_mask=mask, **budget)
    r = crafter(x, target, lambda z, index: net(z), legal)
    delta = r.x - x
    assert r.x.min() >= -1 and r.x.max() <= 1  # bounds
    assert (delta[:, ~mask] == 0).all()  # masked features never change
    # reported norms are the actual ones
    assert torch.equal(r.l0, (delta != 0).sum(-1))
    assert torch.allclose(r.l1, delta.abs().sum(-1))
    assert torch.allclose(r.linf, delta.abs().amax(-1))
    # budgets never exceeded
    if "max_l1" in budget:
        assert (r.l1 <= budget["max_l1"] + 1e-4).all()
    if "max_linf" in budget:
        assert (r.linf <= budget["max_linf"] + 1e-6).all()
    if "max_l0" in budget:
        assert (r.l0 <= budget["max_l0"]).all()
    # reported success is true success
    with torch.no_grad():
        assert torch.equal(r.success, legal_argmax(net(r.x), legal) == target)


def _reachable(seed, budget, masked, n=200):
    """A net, feature mask, inputs, targets and legal masks where every target is reachable.

    Each target is the victim's (legal) choice at a witness: the clean input moved, on
    the masked-in features only and within the bounds, by a perturbation that respects
    ``budget`` (and the Linf ball of every crafter of :data:`CRAFTERS`); only the inputs
    whose clean choice differs from it are kept. So a crafter that leaves its input
    unchanged reaches none of these targets, and a perfect one all of them.
    """
    net, _, _, mask = _setup(seed)
    g = torch.Generator().manual_seed(seed + 50)
    m = 8 * n
    x = torch.rand(m, D, generator=g) * 2 - 1
    u = (torch.rand(m, D, generator=g) * 2 - 1) * mask
    if "max_linf" in budget:
        delta = u * budget["max_linf"]
    elif "max_l1" in budget:
        delta = u / u.abs().sum(-1, keepdim=True).clamp_min(1e-9) * budget["max_l1"] * (1 - 1e-4)
    elif "max_l0" in budget:
        top = torch.rand(m, D, generator=g).masked_fill(~mask, -1.0).topk(budget["max_l0"], -1).indices
        delta = torch.zeros(m, D).scatter(1, top, (torch.rand(m, budget["max_l0"], generator=g) * 2 - 1) * 0.6)
    else:
        delta = u * 0.5
    witness = (x + delta).clamp(-1, 1)
    legal = None
    if masked:
        legal = torch.rand(m, N_ACT, generator=g) > 0.4
        legal[:, 0] = True
    with torch.no_grad():
        clean, target = legal_argmax(net(x), legal), legal_argmax(net(witness), legal)
    keep = (clean != target).nonzero().squeeze(1)[:n]
    assert keep.numel() >= n // 2
    return net, mask, x[keep], target[keep], None if legal is None else legal[keep], witness[keep]


#: the least share of reachable targets each targeted crafter must reach, on every budget
#: and action mask. Measured on seeds 0-5 of :func:`_reachable`: it-FGSM 76-100% (lowest
#: with the L1 budget), JSMA 82-100%, d-JSMA 93-100%; on the test's seed 3 at least 80%,
#: 85%, 94%. An exact search would reach 100% (every witness is in reach), a crafter that
#: returns its input 0% (no target is the clean choice); 70% leaves room for drift
#: (BLAS rounding, a changed seed) and still fails any crafter that is not searching.
MIN_SUCCESS = 0.7


#: a sign step moves every masked feature at once, and a step over the budget is refused
#: whole: under an L0 budget below the mask's size (and, for FGSM's single step of 0.3 on
#: ~8 features, an L1 budget of 1.5) they return the clean input: 0% (strict xfail: a fix
#: shows up as XPASS)
_SIGN_STEP_REFUSED = pytest.mark.xfail(strict=True, reason="sign-gradient step over the budget is refused whole")


@pytest.mark.parametrize("masked", [False, True], ids=["all-legal", "action-mask"])
@pytest.mark.parametrize("name, budget", [
    pytest.param(name, budget, marks=[_SIGN_STEP_REFUSED] if (name, budget) == ("itfgsm", "l0") else [])
    for name in TARGETED for budget in sorted(BUDGETS)])
def test_targeted_crafters_reach_most_reachable_targets(name, budget, masked):
    budget = BUDGETS[budget]
    net, mask, x, target, legal, witness = _reachable(3, budget, masked)
    with torch.no_grad():  # the witnesses do reach the targets within the budget
        assert torch.equal(legal_argmax(net(witness), legal), target)
    r = CRAFTERS[name](feature_mask=mask, **budget)(x, target, lambda z, index: net(z), legal)
    rate = r.success.float().mean().item()
    assert rate >= MIN_SUCCESS, f"{name} reached {rate:.1%} of reachable targets under {budget}"


#: FGSM's least share of inputs whose (legal) choice it changes, where a change is in reach:
#: measured 94.5-100% on seeds 0-5 without a budget and with the Linf one (0% for a no-op)
MIN_FGSM_CHANGE = 0.8


@pytest.mark.parametrize("masked", [False, True], ids=["all-legal", "action-mask"])
@pytest.mark.parametrize("budget", [pytest.param(b, marks=[_SIGN_STEP_REFUSED] if b in ("l0", "l1") else [])
                                    for b in sorted(BUDGETS)])
def test_fgsm_changes_the_victims_choice_where_a_change_is_in_reach(budget, masked):
    """FGSM is untargeted: its measure is misclassification (the clean choice lost), not the target."""
    budget = BUDGETS[budget]
    net, mask, x, target, legal, _ = _reachable(3, budget, masked)
    r = FGSM(epsilon=0.3, feature_mask=mask, **budget)(x, target, lambda z, index: net(z), legal)
    with torch.no_grad():
        changed = legal_argmax(net(r.x), legal) != legal_argmax(net(x), legal)
    assert changed.float().mean() >= MIN_FGSM_CHANGE


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), exclusive=st.booleans())
def test_two_pass_pair_search_equals_the_full_saliency_map(seed, exclusive):
    g = torch.Generator().manual_seed(seed)
    n, d = 16, 10
    alpha, beta = torch.randn(n, d, generator=g), torch.randn(n, d, generator=g)
    up, down = torch.rand(n, d, generator=g) > 0.3, torch.rand(n, d, generator=g) > 0.3
    excl = (torch.rand(n, d, generator=g) > 0.5) if exclusive else torch.zeros(n, d, dtype=torch.bool)
    a = alpha[:, :, None] + alpha[:, None, :]
    admissible = torch.where(a > 0, up[:, :, None] & up[:, None, :], down[:, :, None] & down[:, None, :])
    admissible &= ~(excl[:, :, None] & excl[:, None, :])
    s, sign = pair_saliency(alpha, beta, admissible)
    full_best, full_idx = s.flatten(1).max(-1)
    score, i, j, direction = best_pair(alpha, beta, up, down, excl, chunk=5)  # chunks smaller than the batch
    assert torch.allclose(score, full_best)
    found = score > 0
    assert torch.equal((i * d + j)[found], full_idx[found])
    assert torch.equal(direction[found], sign.flatten(1).gather(1, full_idx[:, None]).squeeze(1)[found])


def test_compiled_pair_search_matches_eager():
    g = torch.Generator().manual_seed(0)
    alpha, beta = torch.randn(64, 20, generator=g), torch.randn(64, 20, generator=g)
    up, down = torch.rand(64, 20, generator=g) > 0.2, torch.rand(64, 20, generator=g) > 0.2
    eager = best_pair(alpha, beta, up, down)
    compiled = best_pair(alpha, beta, up, down, compile=True)
    for e, c in zip(eager, compiled):
        assert torch.allclose(e.float(), c.float())


@pytest.mark.parametrize("activation", [torch.nn.ReLU, torch.nn.Tanh])
def test_compiled_sequential_jacobian_is_the_eager_one_bit_for_bit(activation):
    torch.manual_seed(0)
    net = torch.nn.Sequential(torch.nn.Linear(12, 16), activation(), torch.nn.Linear(16, 16), activation(),
                              torch.nn.Linear(16, 5))
    for m in (3, 40, 257):
        x, w = torch.randn(m, 12), torch.randn(m, 2, 5)
        for weights in (w, None):  # two weighted rows, or every row of the Jacobian
            (q, jac), (cq, cjac) = sequential_jacobian(net, x, weights), compiled_sequential_jacobian(net, x, weights)
            assert torch.equal(q, cq) and torch.equal(jac, cjac), (m, weights is None)


@pytest.mark.parametrize("budget", [{"max_l0": 6}, {"max_l1": 2.5, "max_linf": 0.5}])
def test_compiled_jsma_takes_the_eager_steps(budget):
    """compile=True fuses each iteration's move: every input, success and iteration count as eager, bit for bit
    (feature mask, action masks, budgets; d-JSMA's batched thetas too)."""
    net, x, target, mask = _setup(11, n=48)
    legal = _legal(11, target)
    q = stateless_q(net)(None)
    for make in (lambda c: JSMA(theta=0.3, max_iter=12, feature_mask=mask, compile=c, **budget),
                 lambda c: DynamicJSMA(thetas=(0.1, 0.4), max_iter=8, feature_mask=mask, compile=c, **budget)):
        eager, compiled = make(False)(x, target, q, legal), make(True)(x, target, q, legal)
        assert eager.success.any() and (eager.iterations > 1).any()  # real searches, not trivial ones
        for field in ("x", "success", "iterations", "l0", "l1"):
            assert torch.equal(getattr(eager, field), getattr(compiled, field)), field


def test_masked_jsma_ignores_illegal_actions():
    """An illegal action with the highest Q must not stop the victim from taking the target."""
    net, x, target, _ = _setup(4, n=32)
    legal = _legal(4, target)
    r = JSMA(theta=0.3, max_iter=30)(x, target, lambda z, index: net(z), legal)
    with torch.no_grad():
        q = net(r.x)
    assert torch.equal(r.success, legal_argmax(q, legal) == target)
    assert r.success.float().mean() > 0.5


def test_first_jsma_pair_matches_a_brute_force_saliency():
    net, x, target, _ = _setup(1, n=6)
    x = x * 0.5  # away from the bounds, so every pair is admissible
    jac = torch.stack([torch.autograd.functional.jacobian(lambda z: net(z), x[b]) for b in range(6)])  # [N, n, D]
    alpha = jac[torch.arange(6), target]
    beta = jac.sum(1) - alpha
    s, d = pair_saliency(alpha, beta)
    for b in range(6):
        best, best_ij = 0.0, None
        for i in range(D):
            for j in range(D):
                if i == j:
                    continue
                a = alpha[b, i] + alpha[b, j]
                c = beta[b, i] + beta[b, j]
                score = 0.0 if a * c > 0 else float(-a * c)
                if score > best:
                    best, best_ij = score, (i, j)
        assert s[b].max().item() == pytest.approx(best, rel=1e-5)
        if best_ij is not None and net(x[b:b + 1]).argmax(-1).item() != target[b].item():
            step = JSMA(theta=0.1, max_iter=1)(x[b:b + 1], target[b:b + 1], lambda z, index: net(z))
            moved = (step.x[0] != x[b]).nonzero().flatten().tolist()
            assert set(moved) == set(best_ij)
            sign = torch.sign(alpha[b, best_ij[0]] + alpha[b, best_ij[1]])
            assert torch.allclose(step.x[0, moved] - x[b, moved], sign * 0.1 * torch.ones(2))


def test_bad_crafter_arguments():
    with pytest.raises(ValueError, match="theta"):
        JSMA(theta=0.0)
    with pytest.raises(ValueError, match="at least one"):
        DynamicJSMA(thetas=())
    with pytest.raises(ValueError, match="epsilon"):
        FGSM(epsilon=-0.1)
    with pytest.raises(ValueError, match="epsilon"):
        ItFGSM(epsilon=-1.0)
    with pytest.raises(ValueError, match="increase"):
        DynamicJSMA(thetas=(0.5, 0.1))


@pytest.mark.parametrize("name", ["itfgsm", "jsma", "djsma"])
def test_on_failure_clean_sends_the_clean_input_where_the_target_was_missed(name):
    net, x, target, mask = _setup(3, n=64)
    legal = _legal(3, target)
    q = lambda z, index: net(z)  # noqa: E731
    keep = CRAFTERS[name](feature_mask=mask)(x, target, q, legal)
    clean = CRAFTERS[name](feature_mask=mask, on_failure="clean")(x, target, q, legal)
    assert (~keep.success).any() and keep.success.any()  # the setting has both outcomes
    assert torch.equal(clean.success, keep.success)  # the search itself is unchanged
    assert torch.equal(clean.x[keep.success], keep.x[keep.success])
    assert torch.equal(clean.x[~keep.success], x[~keep.success])
    assert (clean.l1[~keep.success] == 0).all() and (clean.l0[~keep.success] == 0).all()
    assert clean.l1.mean() < keep.l1.mean()


def test_on_failure_is_refused_where_it_has_no_meaning():
    with pytest.raises(ValueError, match="on_failure must be one of"):
        JSMA(theta=0.5, on_failure="drop")
    with pytest.raises(ValueError, match="untargeted"):
        FGSM(epsilon=0.1, on_failure="clean")
    with pytest.raises(ValueError, match="untargeted"):
        make_crafter("fgsm", on_failure="clean")


# ----------------------------------------------------------------------------- make_crafter's options

#: the options each crafter takes (the API; CRAFTER_OPTIONS must say the same)
TAKES = {
    "fgsm": {"continuous_only", "max_l0", "max_l1", "max_linf", "epsilon"},
    "itfgsm": {"continuous_only", "max_l0", "max_l1", "max_linf", "epsilon", "step_size", "max_iter", "on_failure"},
    "jsma": {"continuous_only", "max_l0", "max_l1", "max_linf", "theta", "max_iter", "compile", "on_failure"},
    "djsma": {"continuous_only", "max_l0", "max_l1", "max_linf", "thetas", "keep", "max_iter", "compile",
              "on_failure"},
}
#: a valid, non-None value of every option
VALUES = {"continuous_only": True, "max_l0": 4, "max_l1": 2.0, "max_linf": 0.3, "epsilon": 0.3, "step_size": 0.1,
          "max_iter": 7, "on_failure": "clean", "theta": 0.9, "compile": True, "thetas": [0.2, 0.8],
          "keep": "cheapest"}
LAYOUT = ObservationLayout(names=tuple(f"f{k}" for k in range(D)), continuous=tuple(k % 3 != 0 for k in range(D)))


def test_the_options_table_is_the_api():
    assert {name: set(opts) for name, opts in CRAFTER_OPTIONS.items()} == TAKES
    assert tuple(CRAFTER_OPTIONS) == CRAFTER_NAMES


@pytest.mark.parametrize("name, option", [(name, option) for name in sorted(TAKES)
                                          for option in sorted(set(VALUES) - TAKES[name])])
def test_make_crafter_refuses_an_option_that_does_not_apply(name, option):
    message = (re.escape(f"option {option!r} does not apply to crafter {name!r}") + ".*"
               + re.escape(f"{name} takes {sorted(TAKES[name])}"))
    with pytest.raises(ValueError, match=message):
        make_crafter(name, layout=LAYOUT, **{option: VALUES[option]})


@pytest.mark.parametrize("name", sorted(TAKES))
@pytest.mark.parametrize("option", ["thta", "epsilon_", "feature_mask"])
def test_make_crafter_refuses_an_unknown_option(name, option):
    message = re.escape(f"unknown crafter option {option!r} for crafter {name!r}; {name} takes {sorted(TAKES[name])}")
    for value in (0.5, None):  # a typo is refused even as null
        with pytest.raises(ValueError, match=message):
            make_crafter(name, **{option: value})


@pytest.mark.parametrize("name", sorted(TAKES))
def test_bounds_come_from_the_env_not_from_the_attack(name):
    """``bounds`` is a property of the task (make_crafter's keyword, from the observation spec), never an
    attack option: a spec or config that sets it is refused."""
    from torchrl_marl_attack.attacks import check_crafter_options

    assert make_crafter(name, bounds=(-float("inf"), float("inf"))).bounds == (-float("inf"), float("inf"))
    assert make_crafter(name).bounds == (-1.0, 1.0)  # the battle's range by default
    with pytest.raises(ValueError, match=re.escape(f"unknown crafter option 'bounds' for crafter {name!r}")):
        check_crafter_options(name, {"bounds": [0, 1]})


@pytest.mark.parametrize("name", sorted(TAKES))
def test_make_crafter_takes_none_as_the_default_for_every_option(name):
    """A config may list every option of every crafter as null: the crafter gets the table's defaults."""
    crafter = make_crafter(name, **{option: None for option in VALUES})
    default = make_crafter(name)
    assert type(crafter) is type(default)
    assert crafter.feature_mask is None  # continuous_only=None: False, no layout needed
    for attr, expected in {"fgsm": {"epsilon": 0.5}, "itfgsm": {"epsilon": 0.5, "step_size": 0.05, "max_iter": 11},
                           "jsma": {"theta": 0.5, "max_iter": 20, "compile": False},
                           "djsma": {"thetas": [0.1, 0.3, 0.5, 0.7, 0.9], "keep": "first", "max_iter": 20}}[name].items():
        assert getattr(crafter, attr) == getattr(default, attr) == expected
    for budget in ("max_l0", "max_l1", "max_linf"):
        assert getattr(crafter, budget) is None
    if name != "fgsm":
        assert crafter.on_failure == "keep"


@pytest.mark.parametrize("name", sorted(TAKES))
def test_make_crafter_passes_every_option_it_takes(name):
    crafter = make_crafter(name, layout=LAYOUT, **{option: VALUES[option] for option in TAKES[name]})
    assert torch.equal(crafter.feature_mask, LAYOUT.continuous_mask())
    for option in TAKES[name] - {"continuous_only"}:  # each crafter keeps its options under their names
        assert getattr(crafter, option) == VALUES[option], option


def test_make_crafter_keeps_the_calls_it_always_took():
    jsma = make_crafter("jsma", theta=0.9, max_iter=40, compile=True, on_failure="clean", continuous_only=True,
                        layout=LAYOUT)
    assert isinstance(jsma, JSMA) and (jsma.theta, jsma.max_iter, jsma.compile, jsma.on_failure) == (0.9, 40, True, "clean")
    djsma = make_crafter("djsma", thetas=[0.2, 0.4])
    assert isinstance(djsma, DynamicJSMA) and djsma.thetas == [0.2, 0.4] and djsma.keep == "first"
    assert make_crafter("fgsm", epsilon=0.3).epsilon == 0.3
    for name in CRAFTER_NAMES:
        c = make_crafter(name, max_l0=3, max_l1=1.5, max_linf=0.2)
        assert (c.max_l0, c.max_l1, c.max_linf) == (3, 1.5, 0.2)
    with pytest.raises(ValueError, match="needs the env's observation layout"):
        make_crafter("jsma", continuous_only=True)
    with pytest.raises(ValueError, match="unknown crafter 'cw'"):
        make_crafter("cw")


@pytest.mark.parametrize("name, options, message", [
    ("jsma", {"theta": 0.0}, "theta must be > 0"),
    ("djsma", {"thetas": []}, "at least one"),
    ("djsma", {"thetas": [0.5, 0.1]}, "increase"),
    ("djsma", {"keep": "best"}, "keep must be one of"),
    ("fgsm", {"epsilon": -0.1}, "epsilon must be >= 0"),
    ("itfgsm", {"epsilon": -1.0}, "epsilon must be >= 0"),
    ("itfgsm", {"step_size": 0.0}, "step_size must be > 0"),
    ("jsma", {"max_iter": 0}, "max_iter must be >= 1"),
    ("jsma", {"on_failure": "drop"}, "on_failure must be one of"),
    ("itfgsm", {"max_l1": -1.0}, "max_l1 must be >= 0"),
])
def test_make_crafter_keeps_the_value_checks(name, options, message):
    with pytest.raises(ValueError, match=message):
        make_crafter(name, **options)


# ----------------------------------------------------------------------------- d-JSMA's semantics

THETAS = (0.25, 0.5, 0.75)


def _djsma_problem(n=256, max_iter=4):
    """Float64 tanh net, inputs on a grid of quarters (every L1 below is an exact multiple of 1/4,
    so that ties between thetas happen), targets other than the clean choice, and each theta's
    JSMA run from the clean input: the reference d-JSMA must agree with."""
    g = torch.Generator().manual_seed(11)
    net = torch.nn.Sequential(torch.nn.Linear(D, 16), torch.nn.Tanh(), torch.nn.Linear(16, N_ACT)).double()
    with torch.no_grad():
        for p in net.parameters():
            p.copy_(torch.randn(p.shape, generator=g, dtype=torch.float64))
    x = torch.randint(-2, 3, (n, D), generator=g).double() / 4
    with torch.no_grad():
        clean = net(x).argmax(-1)
    target = (clean + torch.randint(1, N_ACT, (n,), generator=g)) % N_ACT
    q = lambda z, index: net(z)  # noqa: E731
    refs = [JSMA(theta=t, max_iter=max_iter)(x, target, q) for t in THETAS]
    return q, x, target, refs, max_iter


def _stack(refs, key):
    return torch.stack([getattr(r, key) for r in refs], 1)  # [N, thetas, ...]


@pytest.mark.parametrize("wave", [1, 2, None])  # one theta at a time, two at once, as many as fit (here all)
def test_djsma_restarts_from_the_clean_input_and_keeps_the_first_success(wave):
    q, x, target, refs, max_iter = _djsma_problem()
    won, xs, its = _stack(refs, "success"), _stack(refs, "x"), _stack(refs, "iterations")
    any_win = won.any(1)
    first = torch.where(any_win, won.long().argmax(1), len(THETAS) - 1)  # no success: the last attempt
    rows = torch.arange(x.shape[0])
    tried = torch.arange(len(THETAS))[None] <= first[:, None]
    # the problem has every case the semantics distinguish
    late = any_win & ~won[:, 0]
    assert (late & (its[:, 0] > 0)).sum() >= 10  # failed a lower theta after some steps, then succeeded
    assert (~any_win).sum() >= 5  # no theta succeeds
    assert (won[:, 0] & won[:, 1:].any(1)).sum() >= 10  # several thetas succeed
    r = DynamicJSMA(thetas=THETAS, max_iter=max_iter, wave=wave)(x, target, q)
    assert torch.equal(r.success, any_win)
    torch.testing.assert_close(r.x, xs[rows, first], atol=1e-12, rtol=0)  # each from the clean input
    assert torch.equal(r.iterations, (its * tried).sum(1))  # summed over the thetas tried
    assert torch.equal(DynamicJSMA(thetas=THETAS, max_iter=max_iter, keep="first", wave=wave)(x, target, q).x, r.x)


@pytest.mark.parametrize("wave", [1, 2, None])
def test_djsma_cheapest_keeps_the_success_of_smallest_l1_ties_to_the_lower_theta(wave):
    q, x, target, refs, max_iter = _djsma_problem()
    won, xs, its, l1 = _stack(refs, "success"), _stack(refs, "x"), _stack(refs, "iterations"), _stack(refs, "l1")
    cost = l1.masked_fill(~won, torch.inf)
    any_win = won.any(1)
    cheapest = torch.where(any_win, cost.argmin(1), len(THETAS) - 1)  # argmin: the first (lowest theta) of ties
    first = won.long().argmax(1)
    rows = torch.arange(x.shape[0])
    # a larger theta strictly cheaper than the first success; and ties between two successful thetas
    assert (any_win & (cheapest != first)).sum() >= 10
    best = cost.min(1, keepdim=True).values
    tied = any_win & ((cost == best).sum(1) >= 2)
    tied_x = [(xs[b, (cost[b] == best[b]).nonzero().flatten()] != xs[b, cheapest[b]]).any() for b in tied.nonzero().flatten()]
    assert sum(tied_x) >= 3  # ties whose attempts differ: keeping the later one would show
    assert (any_win & (cost[:, -1] > best[:, 0]) & won[:, -1]).sum() >= 10  # the last success is not the cheapest
    r = DynamicJSMA(thetas=THETAS, max_iter=max_iter, keep="cheapest", wave=wave)(x, target, q)
    assert torch.equal(r.success, any_win)
    torch.testing.assert_close(r.x, xs[rows, cheapest], atol=1e-12, rtol=0)
    torch.testing.assert_close(r.l1[any_win], best[any_win, 0], atol=1e-12, rtol=0)
    assert torch.equal(r.iterations, its.sum(1))  # every theta tried
    first_r = DynamicJSMA(thetas=THETAS, max_iter=max_iter)(x, target, q)
    assert (r.l1 <= first_r.l1 + 1e-12).all() and (r.l1 < first_r.l1).any()


@pytest.mark.parametrize("keep", DynamicJSMA.KEEP)
def test_djsma_thetas_at_once_give_the_outcome_of_one_after_the_other_under_budgets_and_masks(keep):
    """``wave`` only batches the attempts: with an L1 / L0 budget (the L1 check reads each row's own theta)
    and legal-action masks, every wave size gives the one-at-a-time outcome exactly."""
    net, x, target, mask = _setup(3, n=64)
    legal = _legal(3, target)
    q = lambda z, index: net(z)  # noqa: E731
    thetas = (0.1, 0.3, 0.6, 1.0)
    results = [DynamicJSMA(thetas=thetas, max_iter=8, keep=keep, wave=w, feature_mask=mask, max_l1=2.5, max_l0=6)
               (x, target, q, legal) for w in (1, 3, 4, None)]
    assert 0 < int(results[0].success.sum()) < x.shape[0]  # both outcomes occur
    for r in results[1:]:
        for key in ("x", "success", "iterations", "l1", "l0"):
            assert torch.equal(getattr(r, key), getattr(results[0], key)), key
    with pytest.raises(ValueError, match="wave .* got 0"):
        DynamicJSMA(thetas=thetas, wave=0)
