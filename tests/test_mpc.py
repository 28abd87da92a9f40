"""MPC-ROM / MPC-LIN (torchrl_bldg.control.mpc): model, objective, linearization, solvers,
fallbacks and the shrinking-horizon oracle bound, checked against the ROM directly.
(Persistent-NLP details: test_mpc_solver.py; forecast checks: test_mpc_forecast.py.)"""

from __future__ import annotations

import os

import numpy as np
import pyomo.environ as pyo
import pytest
from pyomo.core.expr.calculus.derivatives import differentiate
from test_mpc_common import exogenous_of, obs_at, rom_closed_loop, rom_open_loop_cost

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.costs import stage_costs_np
from torchrl_bldg.building.rom import RomNumpy, arx_step_numpy
from torchrl_bldg.control import RuleBasedController
from torchrl_bldg.control.mpc import (
    EpisodeArrays,
    MPCController,
    build_mpc_model,
    default_solver,
    solver_available,
)
from torchrl_bldg.data.dr import EpisodeSpec, dr_mask_series, evaluation_cases, p_bar_series

#: Aug 2 with a DR event starting at step 147 (12:15): the fixed test problem is at step 140
CASE_DR = next(c for c in evaluation_cases() if (c.month, c.day) == (8, 2) and c.dr is not None)
T_FIX = 140
TIGHT = {"tol": 1e-10, "constr_viol_tol": 1e-10, "compl_inf_tol": 1e-10, "dual_inf_tol": 1e-8, "max_iter": 1000}
REQUIRE_IPOPT = os.environ.get("TORCHRL_BLDG_REQUIRE_IPOPT", "") not in ("", "0")


@pytest.fixture(scope="module")
def exo(first_order_data):
    return exogenous_of(first_order_data[0])


@pytest.fixture(scope="module")
def rom(first_order_data):
    return first_order_data[1]


@pytest.fixture(scope="module")
def state_fix(rom, exo):
    """Zone temps at step T_FIX of CASE_DR under the rule-based controller, pushed 6–8 K up
    so the quadratic discomfort branch (> 1 K outside the band) is active in the plan."""
    out = rom_closed_loop(RuleBasedController(), rom, exo, CASE_DR, n_steps=T_FIX)
    return out["T"][-1] + np.array([6.0, 6.0, 6.0, 6.0, 8.0])


def solve_once(rom, exo, T, t=T_FIX, spec=CASE_DR, **kw) -> MPCController:
    ctl = MPCController(rom, exo, **kw)
    ctl.reset(spec)
    ctl(obs_at(exo, spec, t, T))
    return ctl


# ------------------------------------------------------------------ data / helpers
def test_numpy_rom_matches_arx_step_numpy(rom):
    rng = np.random.default_rng(1)
    r = RomNumpy(rom)
    for _ in range(5):
        T = rng.uniform(20, 30, 5)
        m = rng.uniform(0.22, 2.2, 5)
        args = (T, m, rng.uniform(10, 16), rng.uniform(20, 35), rng.uniform(0, 3, 5), rng.uniform(0, 3, 5))
        np.testing.assert_allclose(r.step(*args), arx_step_numpy(rom, *args), rtol=0, atol=1e-12)


def test_episode_arrays_follow_design_conventions(exo):
    ep = EpisodeArrays.from_spec(exo, CASE_DR)
    r0 = exo.day_row(8, 2)
    assert ep.row0 == r0
    np.testing.assert_array_equal(ep.T0, exo.T_init[r0 - 1].numpy())
    np.testing.assert_array_equal(ep.T_out, exo.T_out[r0 : r0 + 288].numpy())
    np.testing.assert_array_equal(ep.P_bar, p_bar_series(CASE_DR.dr, 288))
    dr = dr_mask_series(CASE_DR.dr)
    np.testing.assert_array_equal(ep.weights[dr], np.tile(C.W_DR, (dr.sum(), 1)))
    np.testing.assert_array_equal(ep.weights[~dr], np.tile(C.W_NORMAL, ((~dr).sum(), 1)))
    # Aug 2 is a weekday: narrow band exactly on [07:00, 19:00)
    occ = (ep.hour >= 7) & (ep.hour < 19)
    assert bool(ep.weekday.all())
    assert np.all(ep.T_low[occ] == 23) and np.all(ep.T_high[occ] == 25)
    assert np.all(ep.T_low[~occ] == 22) and np.all(ep.T_high[~occ] == 28)


# ------------------------------------------------------------------ objective = env cost
@pytest.mark.parametrize("linearized", [False, True])
def test_plan_objective_equals_rom_cost(rom, exo, state_fix, linearized):
    """MPC-ROM: the NLP objective at the optimum is the env's stage cost of the plan on the
    ROM (smooth slack reformulations are exact). MPC-LIN: its objective is the same cost
    function evaluated on its own (linearized) predicted states."""
    ctl = solve_once(rom, exo, state_fix, horizon=12, linearized=linearized, solver_options=TIGHT)
    assert ctl.fallback_count == 0
    plan = ctl.last_plan
    assert plan.shape == (12, 6)
    assert np.all(plan >= np.asarray(C.ACTION_LOW) - 1e-9) and np.all(plan <= np.asarray(C.ACTION_HIGH) + 1e-9)
    ref, states = rom_open_loop_cost(rom, exo, CASE_DR, T_FIX, state_fix, plan)
    obj = ctl.solver.last_info.objective
    # the quadratic discomfort branch and the DR term are really exercised
    dev = np.maximum(states[1:] - 25.0, 0)
    assert dev.max() > 1.0
    T_pred = ctl.last_solution["T"]  # the NLP's predicted states (end of each step)
    # ... which are the Pyomo model's variables once loaded
    ctl.load_solution()
    np.testing.assert_array_equal(T_pred, [[pyo.value(ctl.model.T[k + 1, i]) for i in range(5)] for k in range(12)])
    if not linearized:
        assert obj == pytest.approx(ref, rel=1e-6)
        assert ctl.last_predicted_cost == pytest.approx(ref, rel=1e-9)
        # predicted states of the NLP are the ROM's
        np.testing.assert_allclose(T_pred, states[1:], atol=1e-6)
    else:
        # objective = the same cost on the model's predicted (linearized) trajectory
        ep = ctl.ep
        sl = slice(T_FIX, T_FIX + 12)
        lin_cost = stage_costs_np(
            T_pred, plan, ep.T_out[sl], ep.T_low[sl], ep.T_high[sl], ep.weights[sl], ep.P_bar[sl]
        ).sum()
        assert obj == pytest.approx(lin_cost, rel=1e-6)
        # the linear prediction differs from the ROM (expansion around the rule-based
        # warm start here, far from the plan), but stays in the right range over 1 h
        assert 1e-6 < np.max(np.abs(T_pred - states[1:])) < 2.0


def test_mpc_beats_rule_based_open_loop(rom, exo, state_fix):
    ctl = solve_once(rom, exo, state_fix, horizon=12)
    rb_cost, _ = rom_open_loop_cost(rom, exo, CASE_DR, T_FIX, state_fix, rule_rollout_actions(rom, exo, state_fix, 12))
    mpc_cost, _ = rom_open_loop_cost(rom, exo, CASE_DR, T_FIX, state_fix, ctl.last_plan)
    assert mpc_cost < rb_cost


def rule_rollout_actions(rom, exo, T0, n):
    rb, T, acts = RuleBasedController(), np.asarray(T0, float), []
    r0 = exo.day_row(CASE_DR.month, CASE_DR.day)
    for k in range(n):
        a = rb(obs_at(exo, CASE_DR, T_FIX + k, T))
        r = r0 + T_FIX + k
        T = arx_step_numpy(rom, T, a[:5], a[5], exo.T_out[r].numpy(), exo.Q_solar[r].numpy(), exo.Q_int[r].numpy())
        acts.append(a)
    return np.array(acts)


# ------------------------------------------------------------------ linearization
def test_linearization_exact_at_expansion_point_and_jacobian_matches_fd(rom):
    """MPC-LIN dynamics F_lin: equal to the ROM at the expansion point; its (constant)
    Jacobian equals central finite differences of the nonlinear ROM there; away from it
    the error is second order (exactly the bilinear remainder)."""
    n = 3
    m = build_mpc_model(rom, n, linearized=True)
    rng = np.random.default_rng(7)
    T_bar = rng.uniform(22, 27, (n, 5))
    m_bar = rng.uniform(0.3, 2.0, (n, 5))
    da_bar = rng.uniform(10.5, 15.5, n)
    ex = {"T_out": rng.uniform(25, 33, n), "Q_solar": rng.uniform(0, 2, (n, 5)), "Q_int": rng.uniform(0, 3, (n, 5))}
    for k in range(n):
        m.T_out[k] = ex["T_out"][k]
        m.T_da_bar[k] = da_bar[k]
        for i in range(5):
            m.Q_solar[k, i] = ex["Q_solar"][k, i]
            m.Q_int[k, i] = ex["Q_int"][k, i]
            m.m_bar[k, i] = m_bar[k, i]
            m.T_bar[k, i] = T_bar[k, i]
            m.T0[i] = T_bar[0, i]

    def set_point(T1, mk, dak, k=1):
        for i in range(5):
            m.T[k, i].value = T1[i]
            m.m_dot[k, i].value = mk[i]
        m.T_da[k].value = dak

    def F_lin(k=1):
        return np.array([pyo.value(m.F[k, i]) for i in range(5)])

    def F_nl(T, mk, dak, k=1):
        return arx_step_numpy(rom, T, mk, dak, ex["T_out"][k], ex["Q_solar"][k], ex["Q_int"][k])

    k = 1  # state T[1] is a decision variable at step 1 (T[0] is the measured state)
    set_point(T_bar[k], m_bar[k], da_bar[k])
    np.testing.assert_allclose(F_lin(k), F_nl(T_bar[k], m_bar[k], da_bar[k]), rtol=0, atol=1e-12)
    # step 0 (T from the measurement parameter) too
    for i in range(5):
        m.m_dot[0, i].value = m_bar[0, i]
    m.T_da[0].value = da_bar[0]
    np.testing.assert_allclose(F_lin(0), F_nl(T_bar[0], m_bar[0], da_bar[0], 0), rtol=0, atol=1e-12)

    # Jacobian of the Pyomo linear model vs central finite differences of the ROM
    wrt = [m.T[k, i] for i in range(5)] + [m.m_dot[k, i] for i in range(5)] + [m.T_da[k]]
    x0 = np.concatenate([T_bar[k], m_bar[k], [da_bar[k]]])
    J_lin = np.array([[pyo.value(d) for d in differentiate(m.F[k, i].expr, wrt_list=wrt)] for i in range(5)])
    h = 1e-5
    J_fd = np.empty((5, 11))
    for j in range(11):
        xp, xm = x0.copy(), x0.copy()
        xp[j] += h
        xm[j] -= h
        J_fd[:, j] = (F_nl(xp[:5], xp[5:10], xp[10]) - F_nl(xm[:5], xm[5:10], xm[10])) / (2 * h)
    np.testing.assert_allclose(J_lin, J_fd, rtol=1e-7, atol=1e-9)
    assert np.abs(J_lin[:, 5:10]).max() > 1e-3  # the flow sensitivities are really there
    # and the analytic Jacobian of RomNumpy agrees too
    dT, dm, dda = RomNumpy(rom).jacobian(T_bar[k], m_bar[k], da_bar[k])
    np.testing.assert_allclose(np.hstack([dT, dm, dda[:, None]]), J_fd, rtol=1e-7, atol=1e-9)

    # away from the expansion point: F_nl - F_lin = b_hvac c_p (Δm ∘ (ΔT - ΔT_da)) exactly
    d = rng.normal(0, 0.1, 11)
    x1 = x0 + d
    set_point(x1[:5], x1[5:10], x1[10])
    rem = F_nl(x1[:5], x1[5:10], x1[10]) - F_lin(k)
    b_hvac = rom.first_order()["b_hvac"] * rom.c_p
    np.testing.assert_allclose(rem, b_hvac * d[5:10] * (d[:5] - d[10]), rtol=1e-7, atol=1e-12)
    assert np.abs(rem).max() > 0  # MPC-LIN really is an approximation


# ------------------------------------------------------------------ solvers
def test_persistent_and_factory_interfaces_agree(rom, exo, state_fix):
    """The fast persistent-NL path and Pyomo's standard SolverFactory path solve the same NLP."""
    a = solve_once(rom, exo, state_fix, horizon=12, solver_options=TIGHT, interface="persistent")
    b = solve_once(rom, exo, state_fix, horizon=12, solver_options=TIGHT, interface="factory")
    assert a.fallback_count == b.fallback_count == 0
    assert a.solver.last_info.objective == pytest.approx(b.solver.last_info.objective, rel=1e-6)
    np.testing.assert_allclose(a.last_plan, b.last_plan, atol=1e-4)


def test_ripopt_and_ipopt_agree_on_fixed_problem(rom, exo, state_fix):
    """Done-criterion of issue 5: ripopt and real IPOPT (cyipopt) agree on a fixed MPC-ROM
    problem, objective within 1e-6 relative. CI installs IPOPT (ci/install_ipopt.sh) and sets
    TORCHRL_BLDG_REQUIRE_IPOPT=1 so the test cannot be skipped there."""
    if not solver_available("cyipopt"):
        if REQUIRE_IPOPT:
            pytest.fail(
                "cyipopt/IPOPT required (TORCHRL_BLDG_REQUIRE_IPOPT) but not available: run ci/install_ipopt.sh"
            )
        pytest.skip("cyipopt + PyNumero ASL not installed (ci/install_ipopt.sh)")
    kw = dict(horizon=24, solver_options=TIGHT, safeguard=False)
    rip = solve_once(rom, exo, state_fix, solver="ripopt", **kw)
    ipo = solve_once(rom, exo, state_fix, solver="cyipopt", **kw)
    assert rip.fallback_count == 0 and ipo.fallback_count == 0
    o1, o2 = rip.solver.last_info.objective, ipo.solver.last_info.objective
    assert abs(o1 - o2) <= 1e-6 * abs(o2), (o1, o2)
    np.testing.assert_allclose(rip.last_plan, ipo.last_plan, atol=1e-3)
    # both through Pyomo's own SolverFactory interfaces as well
    ipo_f = solve_once(rom, exo, state_fix, solver="cyipopt", interface="factory", **kw)
    assert ipo_f.solver.last_info.objective == pytest.approx(o2, rel=1e-6)


def test_unknown_solver_is_rejected(rom, exo):
    with pytest.raises(ValueError, match="unknown solver"):
        MPCController(rom, exo, solver="nope")
    assert solver_available("ripopt")


def test_default_solver_is_ipopt_where_installed(rom, exo, caplog):
    """IPOPT (cyipopt) is the default wherever it is installed, ripopt the fallback; the
    controller says which one it uses (log once, ``solver_name``, ``stats()``)."""
    import torchrl_bldg.control.mpc_controller as mc

    expected = "cyipopt" if solver_available("cyipopt") else "ripopt"
    if REQUIRE_IPOPT:
        assert expected == "cyipopt"
    assert default_solver() == expected
    mc._LOGGED_SOLVERS.clear()
    with caplog.at_level("INFO", logger="torchrl_bldg.control.mpc_controller"):
        ctl = MPCController(rom, exo, horizon=6)
        MPCController(rom, exo, horizon=6)
    assert ctl.solver_name == expected and ctl.stats()["solver"] == expected
    lines = [r for r in caplog.records if "MPC solver" in r.getMessage()]
    assert len(lines) == 1 and (
        "IPOPT" in lines[0].getMessage() if expected == "cyipopt" else "ripopt" in lines[0].getMessage()
    )


# ------------------------------------------------------------------ fallbacks
def make_infeasible(ctl, on: bool) -> None:
    """Require zone 1 to be at >= 100 °C at the end of the first step (unreachable)."""
    ctl.model.T[1, 0].setlb(100.0 if on else None)
    ctl.solver.update_bounds_from_model()


@pytest.mark.parametrize("solver", ["auto", "ripopt"])
def test_infeasible_solve_falls_back_and_is_counted(rom, exo, state_fix, caplog, solver):
    ctl = MPCController(rom, exo, horizon=6, solver=solver)
    ctl.reset(CASE_DR)  # builds the model
    make_infeasible(ctl, True)
    obs = obs_at(exo, CASE_DR, T_FIX, state_fix)
    with caplog.at_level("WARNING"):
        a0 = ctl(obs)
    assert ctl.fallback_count == 1
    ev = ctl.fallback_log[0]
    assert ev.source == "rule_based" and ev.step == T_FIX and "code" in ev.reason
    np.testing.assert_allclose(a0, RuleBasedController()(obs))
    assert "fallback" in caplog.text
    # a good solve gives a plan; a later failure falls back to the shifted previous plan
    make_infeasible(ctl, False)
    T1 = state_fix
    ctl(obs_at(exo, CASE_DR, T_FIX + 1, T1))
    assert ctl.fallback_count == 1 and ctl.last_plan is not None
    plan = ctl.last_plan.copy()
    make_infeasible(ctl, True)
    a2 = ctl(obs_at(exo, CASE_DR, T_FIX + 2, T1))
    assert ctl.fallback_count == 2 and ctl.fallback_log[-1].source == "shifted_plan"
    np.testing.assert_array_equal(a2, plan[1])
    a3 = ctl(obs_at(exo, CASE_DR, T_FIX + 3, T1))
    assert ctl.fallback_count == 3
    np.testing.assert_array_equal(a3, plan[2])
    assert ctl.stats()["fallbacks"] == 3
    assert len(ctl.solve_times) == 4


def test_nonconverged_and_crashed_solves_fall_back(rom, exo, state_fix, monkeypatch):
    ctl = MPCController(rom, exo, horizon=12, solver_options={"max_iter": 1})
    ctl.reset(CASE_DR)
    a = ctl(obs_at(exo, CASE_DR, T_FIX, state_fix))
    assert ctl.fallback_count == 1 and "400" in ctl.fallback_log[0].reason  # iteration limit
    assert np.all(np.isfinite(a)) and np.all(a >= np.asarray(C.ACTION_LOW)) and np.all(a <= np.asarray(C.ACTION_HIGH))
    # repeated failures: every step falls back (counted), solves are retried with back-off
    for t in range(T_FIX + 1, T_FIX + 21):
        ctl(obs_at(exo, CASE_DR, t, state_fix))
    assert ctl.fallback_count == 21
    assert ctl.n_solves == 5  # attempts at T_FIX + 0, 1, 3, 7, 15 (next one at + 27)
    assert "waiting after" in ctl.fallback_log[2].reason
    # solver binary missing / crashing: still no exception
    import torchrl_bldg.control.mpc_solver as solver_mod

    monkeypatch.setattr(solver_mod, "_ripopt_executable", lambda: "/nonexistent/ripopt")
    ctl2 = MPCController(rom, exo, horizon=12, solver="ripopt")
    ctl2.reset(CASE_DR)
    ctl2(obs_at(exo, CASE_DR, T_FIX, state_fix))
    assert ctl2.fallback_count == 1 and ctl2.fallback_log[0].source == "rule_based"


def test_bad_observation_raises(rom, exo):
    ctl = MPCController(rom, exo, horizon=12)
    ctl.reset(CASE_DR)
    with pytest.raises(ValueError, match="finite"):
        ctl(obs_at(exo, CASE_DR, 0, np.array([24.0, np.nan, 24, 24, 24])))
    with pytest.raises(ValueError, match="step_of_day"):
        ctl({**obs_at(exo, CASE_DR, 0, np.full(5, 24.0)), "step_of_day": 288})


# ------------------------------------------------------------------ horizons
def test_horizon_truncated_at_end_of_day(rom, exo):
    """Receding horizon near midnight: only steps < 288 are optimized (episodic objective)."""
    ctl = MPCController(rom, exo, horizon=12)
    spec = EpisodeSpec(8, 2, None)
    ctl.reset(spec)
    T = np.full(5, 24.0)
    ctl(obs_at(exo, spec, 280, T))
    assert ctl.last_plan.shape == (8, 6) and ctl.fallback_count == 0
    ctl(obs_at(exo, spec, 287, T))
    assert ctl.last_plan.shape == (1, 6) and ctl.fallback_count == 0
    # the full horizon comes back for the next episode
    ctl.reset(spec)
    ctl(obs_at(exo, spec, 100, T))
    assert ctl.last_plan.shape == (12, 6)


def test_lazy_reset_from_observation(rom, exo):
    ctl = MPCController(rom, exo, horizon=6)
    ctl.reset(None)
    ctl(obs_at(exo, EpisodeSpec(8, 3, None), 10, np.full(5, 24.0)))
    assert ctl.spec == EpisodeSpec(8, 3, None) and ctl.fallback_count == 0


def test_shrinking_horizon_never_worse_than_rule_based(rom, exo):
    """MPC-ROM with the shrinking horizon (oracle) is never worse than the rule-based
    controller: two test days (a weekday and a weekend day) with and without DR, with IPOPT
    (installed in CI; ≈ 15 s). ripopt 0.8.2 needs minutes for the 288-step DR-day NLPs (and
    often does not converge), so without IPOPT only the weekday without DR runs. All 20 test
    cases: benchmarks/mpc_solve_time.py. Re-planning every 144 steps keeps the test short;
    the plan safeguard makes the bound hold by construction on the exact model."""
    cases = [c for c in evaluation_cases() if (c.month, c.day) in ((8, 2), (8, 5))]
    solver = "cyipopt" if solver_available("cyipopt") else "ripopt"
    if solver == "ripopt":
        if REQUIRE_IPOPT:
            pytest.fail("cyipopt/IPOPT required (TORCHRL_BLDG_REQUIRE_IPOPT) but not available")
        cases = [c for c in cases if c.dr is None][:1]
    for spec in cases:
        mpc = MPCController(rom, exo, horizon=None, resolve_every=144, solver=solver)
        out_m = rom_closed_loop(mpc, rom, exo, spec)
        out_r = rom_closed_loop(RuleBasedController(), rom, exo, spec)
        assert out_m["cost"].sum() <= out_r["cost"].sum() + 1e-9, spec.label
        assert out_m["cost"].sum() < 0.9 * out_r["cost"].sum(), spec.label  # and clearly better
        assert mpc.fallback_count == 0 and mpc.n_solves == 2, mpc.fallback_log
        # exact model: the closed-loop cost is at most the cost predicted at t = 0
        t0, predicted = mpc.prediction_log[0]
        assert t0 == 0 and out_m["cost"].sum() <= predicted + 1e-6


def test_energyplus_style_use_warmup_and_unknown_days(rom, exo):
    """As in the EnergyPlus co-simulation: reset(None), warm-up steps, then days that come
    from the observations; a day without forecasts falls back (counted) instead of crashing."""
    ctl = MPCController(rom, exo, horizon=6)
    ctl.reset(None)
    T = np.full(5, 24.5)
    obs = obs_at(exo, EpisodeSpec(8, 2, None), 100, T)
    a = ctl({**obs, "warmup": True})
    np.testing.assert_allclose(a, RuleBasedController()(obs))
    assert ctl.fallback_count == 0 and ctl.n_solves == 0
    a = ctl({**obs, "month": 12, "day": 24})  # not in the dataset
    assert ctl.fallback_count == 1 and "no forecast" in ctl.fallback_log[0].reason
    assert ctl.fallback_log[0].source == "rule_based" and (ctl.fallback_log[0].month, ctl.fallback_log[0].day) == (
        12,
        24,
    )
    ctl(obs)  # a known day again: planning resumes
    assert ctl.fallback_count == 1 and ctl.n_solves == 1 and ctl.spec == EpisodeSpec(8, 2, None)
