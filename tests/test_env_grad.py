"""The differentiable rollout (``evaluate_policy(..., differentiable=True)``, DPC).

It runs the same step and observation code as the lean path, so (float64):
* episode costs equal the lean path's to 1e-6;
* gradients w.r.t. policy weights equal central finite differences of the lean path;
* truncated BPTT changes gradients, never values.
"""

from __future__ import annotations

import pytest
import torch

from torchrl_bldg.data.dr import DREvent, EpisodeSpec
from torchrl_bldg.envs import OBS_DIM

CASES = [
    EpisodeSpec(8, 3, None),
    EpisodeSpec(8, 3, DREvent(start=150, duration=40, p_limit=35.0)),
    EpisodeSpec(7, 17, DREvent(start=0, duration=30, p_limit=42.0)),
]


def make_policy(hidden: int | None = None, seed: int = 0) -> torch.nn.Module:
    """A tiny float64 policy: tanh(linear) or a one-hidden-layer tanh MLP."""
    torch.manual_seed(seed)
    if hidden is None:
        net = torch.nn.Sequential(torch.nn.Linear(OBS_DIM, 6), torch.nn.Tanh())
    else:
        net = torch.nn.Sequential(
            torch.nn.Linear(OBS_DIM, hidden), torch.nn.Tanh(), torch.nn.Linear(hidden, 6), torch.nn.Tanh()
        )
    net = net.double()
    with torch.no_grad():
        for p in net.parameters():
            p.mul_(0.5)
    return net


def total_cost(env, policy, **kw) -> torch.Tensor:
    return env.evaluate_policy(policy, CASES, **kw)["cost"].sum()


def agrees_with_differences(analytic: float, f_minus: float, f_0: float, f_plus: float, h: float) -> str:
    """Check a directional derivative against central differences of the (lean) cost.

    The day's cost is piecewise smooth (the discomfort ``max(δ, δ²)`` and the band edges
    have kinks). Normally the central difference must match to 1e-4. If a kink lies within
    ``h`` of the point (the one-sided differences disagree), the derivative must match the
    one-sided difference of the smooth side. Returns ``"smooth"`` or ``"kink"``.
    """
    central = (f_plus - f_minus) / (2 * h)
    if analytic == pytest.approx(central, rel=1e-4, abs=1e-6):
        return "smooth"
    fwd, bwd = (f_plus - f_0) / h, (f_0 - f_minus) / h
    tol = 1e-2 * abs(analytic) + 1e-5
    assert abs(fwd - bwd) > tol, f"no kink within h, yet d/dθ {analytic} != central difference {central}"
    assert min(abs(analytic - fwd), abs(analytic - bwd)) <= tol, (analytic, fwd, bwd)
    return "kink"


def test_differentiable_costs_equal_lean(make_env):
    env = make_env(len(CASES), dtype=torch.float64)
    pol = make_policy(hidden=8)
    lean = env.evaluate_policy(pol, CASES)
    diff = env.evaluate_policy(pol, CASES, differentiable=True)
    for key in ("return", "cost", "discomfort", "energy", "dr_violation", "peak_power"):
        torch.testing.assert_close(diff[key].detach(), lean[key], rtol=0, atol=1e-6)
        assert not lean[key].requires_grad
    assert diff["cost"].requires_grad and diff["cost"].grad_fn is not None
    # the lean path never builds a graph, even when called with grad enabled
    with torch.enable_grad():
        assert not env.evaluate_policy(pol, CASES)["cost"].requires_grad
    # the differentiable path keeps the graph even inside no_grad
    with torch.no_grad():
        assert env.evaluate_policy(pol, CASES, differentiable=True)["cost"].requires_grad


@pytest.mark.parametrize("hidden", [None, 4])
def test_gradient_matches_central_differences(make_env, hidden):
    env = make_env(len(CASES), dtype=torch.float64)
    pol = make_policy(hidden=hidden, seed=1)
    params = list(pol.parameters())
    cost = total_cost(env, pol, differentiable=True)
    grads = torch.autograd.grad(cost, params)
    assert all(torch.isfinite(g).all() for g in grads)
    assert sum(float(g.abs().sum()) for g in grads) > 0

    h = 1e-5  # roundoff of the day's cost dominates below ~1e-6
    gen = torch.Generator().manual_seed(7)

    f_0 = float(total_cost(env, pol))  # lean path: an independent forward

    def shifted(direction: list[torch.Tensor], sign: float) -> float:
        with torch.no_grad():
            for p, v in zip(params, direction):
                p.add_(sign * h * v)
        val = float(total_cost(env, pol))
        with torch.no_grad():
            for p, v in zip(params, direction):
                p.sub_(sign * h * v)
        return val

    # random directions through all weights, plus the last layer's bias coordinates
    directions = [[torch.randn(p.shape, generator=gen, dtype=p.dtype) for p in params] for _ in range(2)]
    e = [torch.zeros_like(p) for p in params]
    e[-1][5] = 1.0  # the T_da output's bias
    directions.append(e)
    kinds = []
    for v in directions:
        analytic = sum(float((g * d).sum()) for g, d in zip(grads, v))
        kinds.append(agrees_with_differences(analytic, shifted(v, -1.0), f_0, shifted(v, 1.0), h))
    assert kinds.count("smooth") >= 2, kinds


def test_gradient_wrt_initial_state(make_env):
    """The graph reaches ``T_init`` too: dCost/dT_init equals central differences."""
    env = make_env(len(CASES), dtype=torch.float64)
    pol = make_policy(seed=2)
    cases = env.cases_to_td(CASES)
    T0 = cases["T_init"].clone().requires_grad_(True)
    cases.set("T_init", T0)
    g = torch.autograd.grad(env.evaluate_policy(pol, cases, differentiable=True)["cost"].sum(), T0)[0]
    h = 1e-4  # the cost sum carries ~1e-10 roundoff; central differences are O(h²) accurate
    f_0 = float(env.evaluate_policy(pol, CASES)["cost"].sum())
    kinds = []
    for i, z in ((0, 0), (1, 4), (2, 2)):
        vals = []
        for sign in (-1.0, 1.0):
            c = env.cases_to_td(CASES)
            c["T_init"][i, z] += sign * h
            vals.append(float(env.evaluate_policy(pol, c)["cost"].sum()))
        kinds.append(agrees_with_differences(float(g[i, z]), vals[0], f_0, vals[1], h))
    assert kinds.count("smooth") >= 2, kinds


def test_bptt_truncation(make_env):
    env = make_env(len(CASES), dtype=torch.float64)
    pol = make_policy(hidden=4, seed=3)
    params = list(pol.parameters())
    full = env.evaluate_policy(pol, CASES, differentiable=True)
    g_full = torch.autograd.grad(full["cost"].sum(), params)
    whole_day = env.evaluate_policy(pol, CASES, differentiable=True, bptt_truncation=288)
    g_day = torch.autograd.grad(whole_day["cost"].sum(), params)
    trunc = env.evaluate_policy(pol, CASES, differentiable=True, bptt_truncation=12)
    g_trunc = torch.autograd.grad(trunc["cost"].sum(), params)
    # truncation never changes the values ...
    torch.testing.assert_close(trunc["cost"].detach(), full["cost"].detach(), rtol=0, atol=1e-9)
    # ... a window of the whole day is full BPTT, a shorter window drops the long-range terms
    for a, b in zip(g_full, g_day):
        torch.testing.assert_close(a, b, rtol=1e-12, atol=1e-12)
    diff = max(float((a - b).abs().max()) for a, b in zip(g_full, g_trunc))
    assert diff > 1e-6
    with pytest.raises(ValueError, match="differentiable=True"):
        env.evaluate_policy(pol, CASES, bptt_truncation=12)
    with pytest.raises(ValueError, match="positive"):
        env.evaluate_policy(pol, CASES, differentiable=True, bptt_truncation=0)


def test_float32_differentiable_runs_and_backprops(make_env):
    env = make_env(1)
    pol = make_policy(seed=4).float()
    out = env.evaluate_policy(pol, CASES[1:2], differentiable=True)
    out["cost"].mean().backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in pol.parameters())
    torch.testing.assert_close(out["cost"].detach(), env.evaluate_policy(pol, CASES[1:2])["cost"], rtol=1e-6, atol=1e-4)
