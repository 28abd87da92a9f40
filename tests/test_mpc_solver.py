"""The persistent IPOPT path (torchrl_bldg.control.mpc_solver): one PyNumero NLP per
controller, data pinned by bounds, the frozen tail, warm starts — checked against Pyomo's
own SolverFactory path and against a model without a tail."""

from __future__ import annotations

import numpy as np
import pytest
from test_mpc_common import exogenous_of, obs_at, rom_closed_loop

from torchrl_bldg.building.rom import RomNumpy
from torchrl_bldg.control.mpc import MPCController, solver_available
from torchrl_bldg.data.dr import evaluation_cases

CASE_DR = next(c for c in evaluation_cases() if (c.month, c.day) == (8, 2) and c.dr is not None)
TIGHT = {"tol": 1e-10, "constr_viol_tol": 1e-10, "compl_inf_tol": 1e-10, "dual_inf_tol": 1e-8, "max_iter": 1000}

pytestmark = pytest.mark.skipif(
    not solver_available("cyipopt"), reason="cyipopt + PyNumero ASL not installed (ci/install_ipopt.sh)"
)


@pytest.fixture(scope="module")
def exo(first_order_data):
    return exogenous_of(first_order_data[0])


def test_persistent_nlp_closed_loop_matches_solverfactory(first_order_data, exo):
    """6 closed-loop steps into the DR event (MPC-ROM and MPC-LIN, H = 12): the persistent
    NLP (built once, data through bounds, shifted duals) gives the plans of Pyomo's standard
    cyipopt SolverFactory path (a fresh problem from the Pyomo model every step)."""
    rom = first_order_data[1]
    for linearized in (False, True):
        runs = {}
        for interface in ("persistent", "factory"):
            ctl = MPCController(
                rom,
                exo,
                horizon=12,
                linearized=linearized,
                interface=interface,
                solver="cyipopt",
                solver_options=TIGHT,
                time_limit=None,
            )
            ctl.reset(CASE_DR)
            T = np.array([24.4, 24.8, 24.2, 24.9, 24.6])
            rom_np = RomNumpy(rom)
            plans, objs = [], []
            for t in range(144, 150):
                a = ctl(obs_at(exo, CASE_DR, t, T))
                plans.append(ctl.last_plan)
                objs.append(ctl.solver.last_info.objective)
                T = rom_np.step(T, a[:5], a[5], ctl.ep.T_out[t], ctl.ep.Q_solar[t], ctl.ep.Q_int[t])
            assert ctl.fallback_count == 0
            runs[interface] = (np.array(plans), np.array(objs), ctl)
        (pp, op, cp), (pf, of, cf) = runs["persistent"], runs["factory"]
        np.testing.assert_allclose(op, of, rtol=1e-6, atol=1e-7)  # (tight tolerances, different iterates)
        # the applied actions agree before the DR event; inside it (t >= 147) the energy
        # weight is 0 and the objective is flat along some flow/T_da directions, so only
        # the objective (above) and the plans' exact-ROM costs are unique there
        np.testing.assert_allclose(pp[:3, 0], pf[:3, 0], atol=1e-2)
        T_chk = np.array([24.4, 24.8, 24.2, 24.9, 24.6])
        np.testing.assert_allclose(cp.plan_cost(149, T_chk, pp[-1]), cf.plan_cost(149, T_chk, pf[-1]), rtol=1e-4)
        # one NLP for the whole run, and warm-started duals after the first step
        assert cp.solver._nlp is not None and cf.solver._nlp is None
        assert cp.stats()["interface"] == "persistent"


def test_frozen_tail_equals_shorter_model(first_order_data, exo):
    """Near midnight (t = 280, 8 steps left) a 12-step model with 4 frozen tail steps solves
    exactly the 8-step problem: same plan and objective as an 8-step model."""
    rom = first_order_data[1]
    T = np.array([24.5, 25.5, 24.0, 26.0, 25.0])
    sols = {}
    for h in (8, 12):
        ctl = MPCController(rom, exo, horizon=h, solver="cyipopt", solver_options=TIGHT, safeguard=False)
        ctl.reset(CASE_DR)
        ctl(obs_at(exo, CASE_DR, 280, T))
        assert ctl.fallback_count == 0 and ctl.last_plan.shape == (8, 6)
        sols[h] = (ctl.last_plan, ctl.solver.last_info.objective, ctl.last_solution["T"])
    np.testing.assert_allclose(sols[12][0], sols[8][0], atol=1e-5)
    assert sols[12][1] == pytest.approx(sols[8][1], rel=1e-7)
    np.testing.assert_allclose(sols[12][2], sols[8][2], atol=1e-6)


def test_data_changes_reach_the_persistent_problem(first_order_data, exo):
    """The NLP is built once; a different state or day changes the solution (the data really
    goes through the bounds), and re-solving the same data reproduces it."""
    rom = first_order_data[1]
    ctl = MPCController(rom, exo, horizon=12, solver="cyipopt", solver_options=TIGHT, safeguard=False)
    ctl.reset(CASE_DR)
    ctl(obs_at(exo, CASE_DR, 150, np.full(5, 24.0)))
    nlp, plan_a, obj_a = ctl.solver._nlp, ctl.last_plan, ctl.solver.last_info.objective
    ctl.reset(CASE_DR)
    ctl(obs_at(exo, CASE_DR, 150, np.full(5, 27.0)))  # hotter: more cooling, higher cost
    assert ctl.solver._nlp is nlp
    assert ctl.solver.last_info.objective > obj_a + 1e-3
    assert ctl.last_plan[0, :5].sum() > plan_a[0, :5].sum()
    ctl.reset(CASE_DR)
    ctl(obs_at(exo, CASE_DR, 150, np.full(5, 24.0)))
    np.testing.assert_allclose(ctl.last_plan, plan_a, atol=1e-6)
    assert ctl.solver._nlp is nlp


def test_short_closed_loop_mpc_lin_beats_rule_based(first_order_data, exo):
    """MPC-LIN on the default solver still controls sensibly (first 4 h of the DR day)."""
    from torchrl_bldg.control import RuleBasedController

    rom = first_order_data[1]
    lin = rom_closed_loop(MPCController(rom, exo, horizon=12, linearized=True), rom, exo, CASE_DR, n_steps=48)
    rb = rom_closed_loop(RuleBasedController(), rom, exo, CASE_DR, n_steps=48)
    assert lin["cost"].sum() < rb["cost"].sum()


def test_reduced_nlp_equals_full_nlp_on_decision_columns(first_order_data, exo):
    """The problem IPOPT sees (ReducedNLP) is the full ASL problem with the data columns
    dropped: objective, gradient, constraints, Jacobian and Hessian (lower triangle) at a
    random point equal PyNumero's own evaluations of the full NLP restricted to the
    decision variables; data written with set_data reaches the ASL."""
    import gc

    rom = first_order_data[1]
    ctl = MPCController(rom, exo, horizon=6, solver="cyipopt", safeguard=False)
    ctl.reset(CASE_DR)
    ctl(obs_at(exo, CASE_DR, 150, np.full(5, 24.5)))
    assert gc.isenabled()  # the solve turned the collector off and back on
    r = ctl.solver._nlp
    nlp, free = r.nlp, r.free
    rng = np.random.default_rng(0)
    full = r._full.copy()
    other = np.setdiff1d(np.arange(full.size), free)
    assert other.size > 0 and free.size == r.n
    full[other] = rng.uniform(0.5, 2.0, other.size)  # new data values
    r.set_data(other, full[other])
    x = rng.uniform(0.5, 2.0, r.n)
    y = rng.normal(size=r.m)
    full[free] = x
    nlp.set_primals(full)
    f_ref, g_ref, c_ref = (
        nlp.evaluate_objective(),
        nlp.evaluate_grad_objective()[free],
        nlp.evaluate_constraints().copy(),
    )
    J_ref = nlp.evaluate_jacobian().toarray()[:, free]
    nlp.set_duals(y)
    nlp.set_obj_factor(0.7)
    H_ref = np.tril(nlp.evaluate_hessian_lag().toarray()[np.ix_(free, free)])
    nlp.set_obj_factor(1.0)
    nlp.set_primals(np.zeros_like(full))  # the reduced problem must push its own vector
    r._x[:] = np.nan
    assert r.objective(x) == pytest.approx(f_ref, rel=1e-12)
    np.testing.assert_allclose(r.gradient(x), g_ref, rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(r.constraints(x), c_ref, rtol=1e-12, atol=1e-12)
    J = np.zeros((r.m, r.n))
    rows, cols = r.jacobianstructure()
    np.add.at(J, (rows, cols), r.jacobian(x))
    np.testing.assert_allclose(J, J_ref, rtol=1e-12, atol=1e-12)
    H = np.zeros((r.n, r.n))
    rows, cols = r.hessianstructure()
    assert np.all(rows >= cols)
    np.add.at(H, (rows, cols), r.hessian(x, y, 0.7))
    np.testing.assert_allclose(H, H_ref, rtol=1e-12, atol=1e-12)


def test_mpc_lin_solves_start_cold_and_mpc_rom_warm():
    """MPC-ROM warm-starts IPOPT with the shifted multipliers and a small barrier; MPC-LIN,
    whose expansion point moves with each plan, starts each solve cold (its measured best).
    Both run the same IPOPT options; user options override them."""
    from torchrl_bldg.control.mpc import PyomoSolver

    rom_s, lin_s = PyomoSolver("cyipopt"), PyomoSolver("cyipopt", linearized=True)
    assert rom_s.warm_duals and rom_s.warm_options["mu_init"] == 1e-6 and rom_s.options["mu_strategy"] == "monotone"
    assert not lin_s.warm_duals and lin_s.options == rom_s.options
    assert PyomoSolver("cyipopt", {"mu_strategy": "adaptive"}, linearized=True).options["mu_strategy"] == "adaptive"
