"""MPC-ROM with a higher-order ROM (n_a, n_b > 1): the plan's predictions are the plant's when
the plant is that ROM (the history the controller keeps is the one the plant has), the NLP
objective is the numpy cost of its plan, and MPC-LIN's linearized lagged dynamics are the exact ones
at their expansion point."""

from __future__ import annotations

import numpy as np
import pytest
from test_mpc_common import exogenous_of, obs_at

from torchrl_bldg.building.rom_lagged import IntervalHistory, LaggedRom
from torchrl_bldg.building.sysid import Signals, fit_arx
from torchrl_bldg.control.mpc import MPCController, build_mpc_model, solver_available
from torchrl_bldg.control.rule_based import RuleBasedController
from torchrl_bldg.data.dr import EpisodeSpec
from torchrl_bldg.generation.fitting import day_rows, train_days

SOLVER = "cyipopt" if solver_available("cyipopt") else "ripopt"
CASE = EpisodeSpec(8, 2, None)


@pytest.fixture(scope="module")
def rom22(building_data):
    ds = building_data[0]
    rows = np.concatenate([np.arange(r, r + 288) for r in day_rows(ds.excitation, train_days(ds.excitation))])
    return fit_arx(Signals.from_trace(ds.excitation), rows[rows >= 2], 2, 2)


def _start(ctl: MPCController):
    """``(t0, T, the actual day, the plant's own history)`` of the closed-loop tests: the history is
    what the controller assumes at its first step (steady intervals under the fallback's action)."""
    t0, T = 110, np.array([25.6, 25.9, 25.3, 26.0, 25.7])
    ea = ctl.ep_actual
    past = IntervalHistory.steady(
        1, T, RuleBasedController()(ctl._fallback_obs(t0, T)), ea.T_out[t0 - 1], ea.Q_solar[t0 - 1], ea.Q_int[t0 - 1]
    )
    return t0, T, ea, past


def test_model_carries_the_history_only_for_a_higher_order(first_order_rom, rom22):
    assert not hasattr(build_mpc_model(first_order_rom, 4), "hist")
    m = build_mpc_model(rom22, 4)
    assert m._n_hist == 1 and len(m.hist) == 5 and all(v.fixed for v in m.hist.values())
    assert build_mpc_model(rom22, 4, disturbance=True).d[0].fixed  # the offset-free MPC takes it
    assert build_mpc_model(rom22, 4, linearized=True)._n_hist == 1  # so does MPC-LIN


def test_linearized_lagged_dynamics_are_exact_at_the_expansion_point(rom22):
    """MPC-LIN with a (2,2) ROM: with the plan at its expansion point, every step's prediction equals
    the exact model's (and the numpy rollout after the same history); moving one step's flows by
    ``dm`` changes the two predictions it feeds by the bilinear remainder only."""
    import pyomo.environ as pyo

    n, rng = 4, np.random.default_rng(3)
    T_bar = rng.uniform(22, 27, (n + 1, 5))
    acts = np.column_stack([rng.uniform(0.3, 2.0, (n, 5)), rng.uniform(10.5, 15.5, n)])
    ex = {"T_out": rng.uniform(25, 33, n), "Q_solar": rng.uniform(0, 2, (n, 5)), "Q_int": rng.uniform(0, 3, (n, 5))}
    lag = LaggedRom(rom22)
    past = IntervalHistory(T_bar[:1] - 0.3, acts[:1] * 0.9, ex["T_out"][:1] - 1, ex["Q_solar"][:1], ex["Q_int"][:1])
    models = {lin: build_mpc_model(rom22, n, linearized=lin) for lin in (False, True)}
    for lin, m in models.items():
        for i in range(5):
            m.T0[i] = T_bar[0, i]
            m.hist[0, i] = lag.history_terms(past)[0, i]
        for k in range(n):
            m.T_out[k] = ex["T_out"][k]
            m.T_da[k].value = acts[k, 5]
            if lin:
                m.T_da_bar[k] = acts[k, 5]
            for i in range(5):
                m.Q_solar[k, i], m.Q_int[k, i] = ex["Q_solar"][k, i], ex["Q_int"][k, i]
                m.m_dot[k, i].value = acts[k, i]
                m.T[k + 1, i].value = T_bar[k + 1, i]
                if lin:
                    m.m_bar[k, i], m.T_bar[k, i] = acts[k, i], T_bar[k, i]

    def F(m):
        return np.array([[pyo.value(m.F[k, i]) for i in range(5)] for k in range(n)])

    np.testing.assert_allclose(F(models[True]), F(models[False]), rtol=0, atol=1e-11)
    # the exact model's predictions from the plan's states are the numpy one-step contributions after the history
    stepper_T = []
    for k in range(n):
        hist_k = past.then(T_bar[:k], acts[:k], ex["T_out"][:k], ex["Q_solar"][:k], ex["Q_int"][:k])
        one = lag.rollout(T_bar[k], acts[k : k + 1], ex["T_out"][k : k + 1], ex["Q_solar"][k : k + 1],
                          ex["Q_int"][k : k + 1], hist_k)  # fmt: skip
        stepper_T.append(one[1])
    np.testing.assert_allclose(F(models[False]), np.array(stepper_T), rtol=0, atol=1e-11)
    # away from the expansion point: step 1 feeds the predictions of steps 1 and 2 only
    dm = rng.normal(0, 0.1, 5)
    for m in models.values():
        for i in range(5):
            m.m_dot[1, i].value = acts[1, i] + dm[i]
    rem = F(models[False]) - F(models[True])
    np.testing.assert_allclose(rem[[0, 3]], 0.0, atol=1e-11)  # steps it does not feed (L = 2)
    assert np.abs(rem[1:3]).max() < 1e-11  # T[1] is at its expansion point: the expansion is exact in dm alone
    for m in models.values():  # now move step 1's start state too: a second-order remainder appears
        for i in range(5):
            m.T[1, i].value = T_bar[1, i] + 0.2
    rem = F(models[False]) - F(models[True])
    np.testing.assert_allclose(rem[1:3], lag.bh[:2] * dm * 0.2, rtol=1e-7, atol=1e-12)


def test_predictions_follow_a_plant_that_is_the_higher_order_rom(building_data, rom22):
    exo = exogenous_of(building_data[0])
    ctl = MPCController(rom22, exo, horizon=8, solver=SOLVER)
    ctl.reset(CASE)
    plant = LaggedRom(rom22)
    t0, T, ea, past = _start(ctl)
    for t in range(t0, t0 + 6):
        a = ctl(obs_at(exo, CASE, t, T))
        assert ctl.fallback_count == 0
        T_next = plant.rollout(T, a[None], ea.T_out[t : t + 1], ea.Q_solar[t : t + 1], ea.Q_int[t : t + 1], past)[1]
        # the plan's first predicted state is the plant's next state (NLP equalities, IPOPT's tolerance)
        np.testing.assert_allclose(ctl.last_solution["T"][0], T_next, atol=1e-5)
        assert ctl.plan_cost(t, T, ctl.last_plan) == pytest.approx(ctl.last_predicted_cost, rel=1e-9)
        past = past.then(T, a, ea.T_out[t], ea.Q_solar[t], ea.Q_int[t])
        T = T_next
    # the history the controller keeps is the plant's
    np.testing.assert_allclose(ctl._past.T, past.T, rtol=0, atol=0)
    np.testing.assert_allclose(ctl._past.actions, past.actions, rtol=0, atol=0)


def test_mpc_lin_in_closed_loop_on_a_higher_order_plant(building_data, rom22):
    """MPC-LIN with a (2,2) ROM on the plant that is that ROM: it solves every step and keeps the
    plant's history, and its predicted first state is the plant's next state less exactly the
    bilinear remainder of that step, ``bh_1 (ṁ - m̄) (T_da - T̄_da)`` (the expansion point's state is
    the measured one; the history's terms are exact)."""
    exo = exogenous_of(building_data[0])
    ctl = MPCController(rom22, exo, horizon=8, linearized=True, solver=SOLVER)
    seen = []
    problem_data = ctl._problem_data
    ctl._problem_data = lambda *a: seen.append(problem_data(*a)) or seen[-1]  # the expansion point of each solve
    ctl.reset(CASE)
    plant = LaggedRom(rom22)
    t0, T, ea, past = _start(ctl)
    gaps = []
    for t in range(t0, t0 + 5):
        a = ctl(obs_at(exo, CASE, t, T))
        T_next = plant.rollout(T, a[None], ea.T_out[t : t + 1], ea.Q_solar[t : t + 1], ea.Q_int[t : t + 1], past)[1]
        d = seen[-1]
        np.testing.assert_allclose(d.T_bar[0], T, rtol=0, atol=0)
        remainder = plant.bh[0] * (a[:5] - d.m_bar[0]) * (a[5] - d.T_da_bar[0])
        np.testing.assert_allclose(ctl.last_solution["T"][0], T_next + remainder, atol=1e-5)
        gaps.append(np.abs(remainder).max())
        past = past.then(T, a, ea.T_out[t], ea.Q_solar[t], ea.Q_int[t])
        T = T_next
    assert ctl.fallback_count == 0 and max(gaps) > 1e-3  # an approximation, really
    np.testing.assert_allclose(ctl._past.T, past.T, rtol=0, atol=0)


@pytest.mark.parametrize("delta", [0.0, 0.03], ids=["same plant", "offset error"])
def test_offset_free_estimate_on_a_higher_order_plant(building_data, rom22, delta):
    """MPC-ROM-OF with a (2,2) ROM: on a plant that is that ROM its estimate stays zero and it acts
    as MPC-ROM; on the ROM with its offsets shifted by ``delta`` the one-step error is exactly
    ``delta`` (the history is the plant's), so ``d`` follows the filter ``d <- (1 - L) d + L delta``."""
    import dataclasses

    exo = exogenous_of(building_data[0])
    of = MPCController(rom22, exo, horizon=6, solver=SOLVER, offset_free=True, disturbance_gain=0.5)
    ref = MPCController(rom22, exo, horizon=6, solver=SOLVER)
    for c in (of, ref):
        c.reset(CASE)
    plant = LaggedRom(dataclasses.replace(rom22, offset=rom22.offset + delta))
    t0, T, ea, past = _start(of)
    d_ref = np.zeros(5)
    for k, t in enumerate(range(t0, t0 + 5)):
        obs = obs_at(exo, CASE, t, T)
        a = of(obs)
        if k > 0:
            d_ref = 0.5 * d_ref + 0.5 * delta
        np.testing.assert_allclose(of.disturbance.d, d_ref, rtol=0, atol=1e-12)
        if delta == 0.0:
            np.testing.assert_allclose(a, ref(obs), rtol=0, atol=1e-6)
        T_next = plant.rollout(T, a[None], ea.T_out[t : t + 1], ea.Q_solar[t : t + 1], ea.Q_int[t : t + 1], past)[1]
        past = past.then(T, a, ea.T_out[t], ea.Q_solar[t], ea.Q_int[t])
        T = T_next
    assert of.fallback_count == 0


def test_objective_is_the_numpy_cost_of_the_plan(building_data, rom22):
    exo = exogenous_of(building_data[0])
    ctl = MPCController(rom22, exo, horizon=6, solver=SOLVER, safeguard=False)
    ctl.reset(CASE)
    T = np.array([25.4, 25.8, 25.2, 25.9, 25.6])
    for t in (120, 121):  # the second decision plans after the first's interval, not the steady assumption
        ctl(obs_at(exo, CASE, t, T))
        assert ctl.fallback_count == 0
        assert ctl.plan_cost(t, T, ctl.last_plan) == pytest.approx(ctl.solver.last_info.objective, rel=1e-4)
    assert ctl._past_t == 121


def test_an_evaluation_plans_with_a_rom_file_checked_on_load(building_data, rom22, tmp_path):
    from torchrl_bldg.evaluation.protocol import build_controllers, plan_with_rom

    ds = building_data[0]
    f = tmp_path / "rom22.json"
    rom22.meta = {"dataset_values_sha256": ds.meta["traces"]["excitation"]["values_sha256"]}
    rom22.save(f)
    specs, records = build_controllers(["mpc-rom", "rule-based"], {"horizon": 6}, load=None)
    plan_with_rom(specs, records, str(f), ds)
    assert specs[0].rom.n_a == 2 and records["MPC-ROM"]["rom"]["n_b"] == 2 and specs[1].rom is None
    lin, lin_records = build_controllers(["mpc-lin"], {}, load=None)
    plan_with_rom(lin, lin_records, str(f), ds)  # MPC-LIN plans with any order too
    assert lin[0].rom.n_a == 2 and lin_records["MPC-LIN"]["rom"]["sha256"] == records["MPC-ROM"]["rom"]["sha256"]
    with pytest.raises(FileNotFoundError, match="no ROM file"):
        plan_with_rom(specs, records, str(tmp_path / "none.json"), ds)
    (tmp_path / "bad.json").write_text('{"a": [[0.9]], "b": [[[0.1]]]}')
    with pytest.raises(ValueError, match="not a valid ROM file"):
        plan_with_rom(specs, records, str(tmp_path / "bad.json"), ds)
    rom22.meta = {"dataset_values_sha256": "0" * 64}
    rom22.save(f)
    with pytest.raises(ValueError, match="fitted on another dataset"):
        plan_with_rom(specs, records, str(f), ds)


def test_tail_states_at_the_end_of_the_day_continue_the_plan(building_data, rom22):
    """Near midnight (n < N active steps) the frozen tail's warm-start states continue the plan's
    own intervals: they equal one rollout of the padded plan from the measured state."""
    exo = exogenous_of(building_data[0])
    ctl = MPCController(rom22, exo, horizon=6, solver=SOLVER)
    ctl.reset(CASE)
    T, t = np.array([24.1, 24.3, 23.9, 24.4, 24.0]), 284
    ctl(obs_at(exo, CASE, t - 1, T))  # a decision before: the history is the controller's own
    past = ctl._history(t, T)
    ctl._past_now = past
    n = 288 - t
    acts, states = ctl._candidate(t, T, n)
    data = ctl._problem_data(t, T, n, acts, states)
    ep = ctl.ep
    pad = np.concatenate([acts, np.repeat(acts[-1:], 6 - n, axis=0)])
    sl = np.minimum(np.arange(t, t + 6), 287)
    ref = LaggedRom(rom22).rollout(T, pad, ep.T_out[sl], ep.Q_solar[sl], ep.Q_int[sl], past)
    np.testing.assert_allclose(data.T, ref[1:], rtol=0, atol=1e-9)
