"""The analytic Jacobians that every JSMA step relies on, against autograd (float64, tight tolerances).

``AgentQNetwork.agent_q_function(td, agent).jacobian`` (GRU and MLP agent, with a zero,
a given and a reset hidden state) and ``crafters.sequential_jacobian`` (Linear / ReLU /
Tanh ``nn.Sequential``), full and weighted (``weights @ dQ/dx``, the two rows JSMA uses),
are compared with ``torch.autograd.functional.jacobian`` of the plain forward pass
(``torch.func`` cannot trace ``nn.GRU``).
"""

import pytest
import torch
from tensordict import TensorDict

from torchrl_marl_attack.attacks.crafters import has_sequential_jacobian, jacobian, sequential_jacobian
from torchrl_marl_attack.modules import AgentQNetwork

B, A, D, N_ACT, H = 5, 3, 10, 6, 16
ATOL = 1e-10


def _autograd(f, x):
    """Per-sample Jacobian [M, n, D] of a row-wise function, by autograd, one row at a time."""
    return torch.stack([torch.autograd.functional.jacobian(lambda z: f(z[None])[0], x[k]) for k in range(x.shape[0])])


def _qnet(recurrent, seed):
    torch.manual_seed(seed)
    net = AgentQNetwork(D, N_ACT, A, hidden_size=H, recurrent=recurrent).double()
    with torch.no_grad():  # biases too, so that ReLU / tanh / sigmoid work away from their centre
        for p in net.parameters():
            p.normal_(0.0, 0.6)
    return net


def _td(hidden, seed, is_init=None):
    g = torch.Generator().manual_seed(seed)
    td = TensorDict({"agents": {"observation": torch.rand(B, A, D, generator=g, dtype=torch.float64) * 2 - 1}}, [B])
    if hidden:
        td["agents", "rnn_hidden"] = torch.rand(B, A, H, generator=g, dtype=torch.float64) * 1.6 - 0.8
    if is_init is not None:
        td["is_init"] = is_init
    return td


def _inputs(seed, m=12):
    g = torch.Generator().manual_seed(seed + 100)
    x = torch.rand(m, D, generator=g, dtype=torch.float64) * 2 - 1
    index = torch.randint(B, (m,), generator=g)  # repeated and out of order: each row uses its battle's state
    weights = torch.randn(m, 2, N_ACT, generator=g, dtype=torch.float64)
    return x, index, weights


@pytest.mark.parametrize("recurrent", [True, False], ids=["gru", "mlp"])
@pytest.mark.parametrize("state", ["none", "hidden", "hidden+is_init"])
@pytest.mark.parametrize("seed", [0, 1])
def test_agent_q_function_jacobian_equals_autograd(recurrent, state, seed):
    net = _qnet(recurrent, seed)
    is_init = None
    if state == "hidden+is_init":  # battles 0 and 3 restart: their state is zero, whatever the TensorDict holds
        is_init = torch.zeros(B, 1, dtype=torch.bool)
        is_init[[0, 3]] = True
    td = _td(state != "none", seed, is_init)
    agent = 1
    q_fn = net.agent_q_function(td, agent)
    x, index, weights = _inputs(seed)
    q, jac = q_fn.jacobian(x, index)
    assert q.dtype == jac.dtype == torch.float64
    assert jac.shape == (x.shape[0], N_ACT, D)
    # the reference: autograd through the plain q_fn, one row (and its own hidden state) at a time
    ref = torch.stack([_autograd(lambda z, k=k: q_fn(z, index[k:k + 1]), x[k:k + 1])[0] for k in range(x.shape[0])])
    torch.testing.assert_close(q, q_fn(x, index).detach(), atol=ATOL, rtol=0)
    torch.testing.assert_close(jac, ref, atol=ATOL, rtol=0)
    assert ref.abs().max() > 1e-2  # not a vacuous comparison of two zero maps
    _, wjac = q_fn.jacobian(x, index, weights)
    torch.testing.assert_close(wjac, weights @ ref, atol=ATOL, rtol=0)
    # and q_fn itself is the network acting on that observation from that state
    if recurrent:
        k = 4
        single = td[index[k]:index[k] + 1].clone()
        single["agents", "observation"][:, agent] = x[k]
        with torch.no_grad():
            torch.testing.assert_close(net(single)["agents", "action_value"][0, agent], q[k], atol=ATOL, rtol=0)


def test_the_hidden_state_matters_to_the_gru_jacobian():
    """Otherwise the comparisons above could not tell a Jacobian that ignores the state."""
    net = _qnet(True, 0)
    x, index, _ = _inputs(0)
    _, with_state = net.agent_q_function(_td(True, 0), 1).jacobian(x, index)
    _, zero_state = net.agent_q_function(_td(False, 0), 1).jacobian(x, index)
    assert (with_state - zero_state).abs().max() > 1e-3


@pytest.mark.parametrize("layers", [
    ("linear",),
    ("linear", "relu", "linear"),
    ("linear", "tanh", "linear"),
    ("linear", "relu", "linear", "tanh", "linear"),
    ("linear", "tanh", "linear", "relu", "linear", "relu"),
    ("relu", "linear", "tanh"),
], ids="-".join)
def test_sequential_jacobian_equals_autograd(layers):
    torch.manual_seed(len(layers))
    n_linear, hidden = layers.count("linear"), iter([14, 9])
    modules, width, seen = [], D, 0
    for kind in layers:
        if kind == "linear":
            seen += 1
            out = N_ACT if seen == n_linear else next(hidden)
            modules.append(torch.nn.Linear(width, out))
            width = out
        else:
            modules.append(torch.nn.ReLU() if kind == "relu" else torch.nn.Tanh())
    net = torch.nn.Sequential(*modules).double()
    assert has_sequential_jacobian(net)
    g = torch.Generator().manual_seed(7)
    x = torch.rand(16, D, generator=g, dtype=torch.float64) * 2 - 1
    q, jac = sequential_jacobian(net, x)
    ref = _autograd(net, x)
    torch.testing.assert_close(q, net(x).detach(), atol=ATOL, rtol=0)
    torch.testing.assert_close(jac, ref, atol=ATOL, rtol=0)
    assert ref.abs().max() > 1e-2
    weights = torch.randn(16, 2, width, generator=g, dtype=torch.float64)
    _, wjac = sequential_jacobian(net, x, weights)
    torch.testing.assert_close(wjac, weights @ ref, atol=ATOL, rtol=0)


def test_sequential_jacobian_declines_other_architectures():
    assert sequential_jacobian(torch.nn.Sequential(torch.nn.Linear(3, 3), torch.nn.Sigmoid()), torch.zeros(2, 3)) is None
    assert sequential_jacobian(torch.nn.Linear(3, 3), torch.zeros(2, 3)) is None


def test_the_autograd_fallback_equals_the_analytic_path():
    """``crafters.jacobian`` without an analytic ``q_fn.jacobian`` (a generic ``q_fn``) gives the same rows."""
    net = _qnet(True, 1)
    q_fn = net.agent_q_function(_td(True, 1), 2)
    x, index, weights = _inputs(1)
    plain = lambda z, i: q_fn(z, i)  # noqa: E731  (no .jacobian attribute: autograd)
    for w in (None, weights):
        q_a, jac_a = jacobian(q_fn, x, index, w)
        q_b, jac_b = jacobian(plain, x, index, w)
        torch.testing.assert_close(q_a, q_b, atol=ATOL, rtol=0)
        torch.testing.assert_close(jac_a, jac_b, atol=ATOL, rtol=0)
