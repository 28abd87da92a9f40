"""The MPC's forecast modes (torchrl_bldg.control.forecast.Forecaster, mpc.forecast): perfect is the
day itself (the very arrays of before), persistence is the previous day's rows, noisy is perfect plus
a seeded AR(1) error of the documented size — the same for every controller on a given day."""

from __future__ import annotations

import numpy as np
import pytest
from test_mpc_common import exogenous_of, obs_at

from torchrl_bldg.building import constants as C
from torchrl_bldg.control.forecast import (
    FORECAST_MODES,
    EpisodeArrays,
    Forecaster,
    ForecastNoise,
    ar1_noise,
    noise_rng,
    previous_day_row,
)
from torchrl_bldg.control.mpc import MPCController, solver_available
from torchrl_bldg.data.dr import EpisodeSpec, evaluation_cases

CASES = [c for c in evaluation_cases() if (c.month, c.day) == (8, 2)]
CASE, CASE_DR = CASES
N = C.STEPS_PER_DAY
SOLVER = "cyipopt" if solver_available("cyipopt") else "ripopt"


@pytest.fixture(scope="module")
def exo(building_data):
    return exogenous_of(building_data[0])


@pytest.fixture(scope="module")
def actual(exo):
    return EpisodeArrays.from_spec(exo, CASE_DR)


def test_perfect_is_the_day_itself(building_data, exo, actual):
    assert FORECAST_MODES == ("perfect", "persistence", "noisy")
    assert Forecaster().apply(actual, exo, CASE_DR) is actual
    ctl = MPCController(building_data[1], exo, horizon=4)
    ctl.reset(CASE_DR)
    assert ctl.ep is ctl.ep_actual and ctl.forecaster.mode == "perfect" and ctl.name == "MPC-ROM-H4"


def test_persistence_is_the_previous_days_rows(building_data, exo, actual):
    """T_out, Q_solar, Q_int from rows r0-288 .. r0-1 (Aug 1 for Aug 2); the calendar, band,
    weights, P̄ (the announced DR limit) and the initial state are today's."""
    r0 = exo.day_row(8, 2)
    rp = previous_day_row(exo, r0)
    assert rp == r0 - N == exo.days[(8, 1)]
    fc = Forecaster("persistence").apply(actual, exo, CASE_DR)
    np.testing.assert_array_equal(fc.T_out, exo.T_out[rp:r0].numpy())
    np.testing.assert_array_equal(fc.Q_solar, exo.Q_solar[rp:r0].numpy())
    np.testing.assert_array_equal(fc.Q_int, exo.Q_int[rp:r0].numpy())
    for k in ("hour", "weekday", "T_low", "T_high", "weights", "P_bar", "T0"):
        assert getattr(fc, k) is getattr(actual, k)
    assert fc.row0 == actual.row0 and not np.array_equal(fc.T_out, actual.T_out)
    with pytest.raises(KeyError, match="no previous day"):
        previous_day_row(exo, min(exo.days.values()))
    # in the controller: the plan uses the forecast, the rest (fallback obs, estimate) the actual day
    ctl = MPCController(building_data[1], exo, horizon=4, forecast="persistence")
    ctl.reset(CASE_DR)
    np.testing.assert_array_equal(ctl.ep.T_out, fc.T_out)
    np.testing.assert_array_equal(ctl.ep_actual.T_out, actual.T_out)
    assert ctl.name == "MPC-ROM-H4-persistence" and ctl.stats()["forecast"] == "persistence"


def test_noisy_forecast_is_reproducible_by_seed_and_the_same_for_every_controller(building_data, exo, actual):
    fa = Forecaster("noisy", seed=5).apply(actual, exo, CASE_DR)
    fb = Forecaster("noisy", {"T_out_std": 1.0}, seed=5).apply(actual, exo, CASE_DR)
    for k in ("T_out", "Q_solar", "Q_int"):
        np.testing.assert_array_equal(getattr(fa, k), getattr(fb, k))
    # perfect plus the documented error: additive on T_out, relative on the gains (clipped at 0)
    e = Forecaster("noisy", seed=5).noise_series(8, 2)
    np.testing.assert_array_equal(fa.T_out, actual.T_out + e["T_out"])
    np.testing.assert_array_equal(fa.Q_solar, actual.Q_solar * np.maximum(1 + e["Q_solar"], 0))
    np.testing.assert_array_equal(fa.Q_int, actual.Q_int * np.maximum(1 + e["Q_int"], 0))
    assert np.all(fa.Q_solar >= 0) and np.all(fa.Q_int >= 0) and np.all(fa.P_bar == actual.P_bar)
    # another seed or another day: another error; the day's two cases (DR or not) share it
    assert not np.array_equal(Forecaster("noisy", seed=6).apply(actual, exo, CASE_DR).T_out, fa.T_out)
    assert not np.array_equal(Forecaster("noisy", seed=5).noise_series(8, 3)["T_out"], e["T_out"])
    no_dr = Forecaster("noisy", seed=5).apply(EpisodeArrays.from_spec(exo, CASE), exo, CASE)
    np.testing.assert_array_equal(no_dr.T_out, fa.T_out)
    # every controller (MPC-ROM, MPC-LIN, MPC-ROM-OF) plans with the same noisy forecast
    rom = building_data[1]
    eps = []
    for kw in ({}, {"linearized": True}, {"offset_free": True}):
        ctl = MPCController(rom, exo, horizon=4, forecast="noisy", forecast_seed=5, **kw)
        ctl.reset(CASE_DR)
        eps.append(ctl.ep)
    for ep in eps:
        np.testing.assert_array_equal(ep.T_out, fa.T_out)
        np.testing.assert_array_equal(ep.Q_int, fa.Q_int)


def test_noisy_forecast_error_has_the_documented_size():
    """Stationary AR(1): standard deviation σ (T_out 1 K, gains 20 %), lag-1 correlation 0.95."""
    x = ar1_noise(np.random.default_rng(0), 100_000, 2, 0.95)
    assert np.allclose(x.std(0), 1.0, atol=0.05) and np.allclose(x.mean(0), 0.0, atol=0.05)
    lag1 = [np.corrcoef(x[:-1, j], x[1:, j])[0, 1] for j in range(2)]
    assert np.allclose(lag1, 0.95, atol=0.005)
    assert np.allclose([np.corrcoef(x[:-12, j], x[12:, j])[0, 1] for j in range(2)], 0.95**12, atol=0.03)
    # a day's errors over 100 seeds: the sizes of ForecastNoise's defaults
    noise = ForecastNoise()
    assert (noise.T_out_std, noise.Q_rel_std, noise.ar) == (1.0, 0.2, 0.95)
    es = [Forecaster("noisy", seed=s).noise_series(8, 2) for s in range(100)]
    T_err = np.stack([e["T_out"] for e in es])
    Q_err = np.stack([np.concatenate([e["Q_solar"], e["Q_int"]], 1) for e in es])
    assert T_err.shape == (100, N) and Q_err.shape == (100, N, 10)
    assert T_err.std() == pytest.approx(1.0, rel=0.1) and Q_err.std() == pytest.approx(0.2, rel=0.1)
    # the first step is already stationary (no burn-in): std over seeds at step 0 and 287 alike
    assert T_err[:, 0].std() == pytest.approx(1.0, rel=0.25) and T_err[:, -1].std() == pytest.approx(1.0, rel=0.25)
    assert noise_rng(1, 8, 2).random() == noise_rng(1, 8, 2).random()
    x = Forecaster("noisy", {"T_out_std": 2.0, "Q_rel_std": 0.0}, seed=0).noise_series(8, 2)
    np.testing.assert_array_equal(x["T_out"], 2.0 * es[0]["T_out"])
    assert np.all(x["Q_solar"] == 0) and np.all(x["Q_int"] == 0)


def test_bad_forecast_options_are_refused(building_data, exo):
    with pytest.raises(ValueError, match="forecast='psychic'"):
        MPCController(building_data[1], exo, horizon=4, forecast="psychic")
    with pytest.raises(ValueError, match=r"forecast_noise.ar=1.0: must be in \[0, 1\)"):
        Forecaster("noisy", {"ar": 1.0})
    with pytest.raises(ValueError, match="forecast_noise.T_out_std=-1"):
        ForecastNoise(T_out_std=-1)
    with pytest.raises(ValueError, match="unknown key"):
        Forecaster("noisy", {"sigma": 1.0})


def test_noisy_and_persistence_forecasts_drive_the_plan(building_data, exo):
    """The forecast reaches the NLP: the plans differ from the perfect-forecast plan, and the
    numpy rollouts (warm start, safeguard) use the forecast too (the plan's cost under the
    forecast equals the NLP's objective). Occupied hours before the DR event, warm zones."""
    rom = building_data[1]
    T = np.array([25.4, 25.8, 25.2, 25.9, 25.6])
    t = 120
    plans = {}
    for mode in FORECAST_MODES:
        ctl = MPCController(rom, exo, horizon=6, solver=SOLVER, forecast=mode, forecast_seed=1, safeguard=False)
        ctl.reset(CASE_DR)
        ctl(obs_at(exo, CASE_DR, t, T))
        assert ctl.fallback_count == 0
        plans[mode] = ctl.last_plan
        assert ctl.plan_cost(t, T, ctl.last_plan) == pytest.approx(ctl.solver.last_info.objective, rel=1e-4)
    assert not np.allclose(plans["persistence"], plans["perfect"], atol=1e-4)
    assert not np.allclose(plans["noisy"], plans["perfect"], atol=1e-4)


def test_day_without_previous_day_falls_back_lazily(building_data, exo):
    """EnergyPlus-style use (the day from the observation): a persistence forecast without a
    previous day is a counted fallback, not a crash (the same as a day without data)."""
    first = min(exo.days, key=exo.days.get)
    ctl = MPCController(building_data[1], exo, horizon=4, forecast="persistence")
    ctl.reset(None)
    spec = EpisodeSpec(*first, None)
    obs = {**obs_at(exo, EpisodeSpec(8, 2, None), 100, np.full(5, 24.5)), "month": spec.month, "day": spec.day}
    ctl(obs)
    assert ctl.fallback_count == 1 and "previous day" in ctl.fallback_log[0].reason
