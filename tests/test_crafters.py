"""Attack step 2: crafter invariants on small random networks (hypothesis)."""

import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_marl_attack.attacks import make_crafter
from torchrl_marl_attack.attacks.crafters import FGSM, JSMA, DynamicJSMA, ItFGSM, best_pair, legal_argmax, pair_saliency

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


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), name=st.sampled_from(sorted(CRAFTERS)),
       budget=st.sampled_from([{}, {"max_l1": 1.5}, {"max_linf": 0.25}, {"max_l0": 3}]), masked=st.booleans())
def test_crafter_invariants(seed, name, budget, masked):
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
