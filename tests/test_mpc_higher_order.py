"""MPC-ROM with a higher-order ROM (n_a, n_b > 1): the plan's predictions are the plant's when
the plant is that ROM (the history the controller keeps is the one the plant has), the NLP
objective is the numpy cost of its plan, and the variants that need a first-order ROM refuse it."""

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


def test_model_carries_the_history_only_for_a_higher_order(building_data, rom22):
    assert not hasattr(build_mpc_model(building_data[1], 4), "hist")
    m = build_mpc_model(rom22, 4)
    assert m._n_hist == 1 and len(m.hist) == 5 and all(v.fixed for v in m.hist.values())
    with pytest.raises(ValueError, match="MPC-ROM and MPC-ROM-OF only"):
        build_mpc_model(rom22, 4, linearized=True)
    assert build_mpc_model(rom22, 4, disturbance=True).d[0].fixed  # the offset-free MPC takes it
    exo = exogenous_of(building_data[0])
    with pytest.raises(ValueError, match="MPC-LIN takes a first-order ROM"):
        MPCController(rom22, exo, horizon=4, linearized=True)


def test_predictions_follow_a_plant_that_is_the_higher_order_rom(building_data, rom22):
    exo = exogenous_of(building_data[0])
    ctl = MPCController(rom22, exo, horizon=8, solver=SOLVER)
    ctl.reset(CASE)
    plant = LaggedRom(rom22)
    t0, T = 110, np.array([25.6, 25.9, 25.3, 26.0, 25.7])
    ea = ctl.ep_actual
    # the plant's own history: what the controller assumes at its first step
    past = IntervalHistory.steady(
        1, T, RuleBasedController()(ctl._fallback_obs(t0, T)), ea.T_out[t0 - 1], ea.Q_solar[t0 - 1], ea.Q_int[t0 - 1]
    )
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
    t0, T = 110, np.array([25.6, 25.9, 25.3, 26.0, 25.7])
    ea = of.ep_actual
    past = IntervalHistory.steady(
        1, T, RuleBasedController()(of._fallback_obs(t0, T)), ea.T_out[t0 - 1], ea.Q_solar[t0 - 1], ea.Q_int[t0 - 1]
    )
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
    with pytest.raises(ValueError, match="MPC-ROM and MPC-ROM-OF only"):
        plan_with_rom(*build_controllers(["mpc-lin"], {}, load=None), str(f), ds)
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
