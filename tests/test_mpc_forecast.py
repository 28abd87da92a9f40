"""Issue 11 item 9: the MPC checks its forecasts and initial state up front — one clear error
naming the series and the steps, never a failed (or nonsense) solve per step."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest
from test_mpc_common import exogenous_of, obs_at

from torchrl_bldg.control.forecast import _steps_text
from torchrl_bldg.control.mpc import EpisodeArrays, ForecastError, MPCController
from torchrl_bldg.data.dr import evaluation_cases

CASE = next(c for c in evaluation_cases() if (c.month, c.day) == (8, 2) and c.dr is not None)


@pytest.fixture(scope="module")
def exo(building_data):
    return exogenous_of(building_data[0])


def corrupt(exo, name: str, steps, value, zone: int | None = None):
    """A copy of ``exo`` with ``name`` set to ``value`` at steps ``steps`` of CASE's day."""
    x = getattr(exo, name).clone()
    rows = [exo.day_row(CASE.month, CASE.day) + s for s in steps]
    if zone is None:
        x[rows] = value
    else:
        x[rows, zone] = value
    return dataclasses.replace(exo, **{name: x})


def no_solver_warnings(caplog) -> None:
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING and "fallback" in r.getMessage()]


def test_nan_in_t_out_forecast_is_one_error_naming_series_and_steps(building_data, exo, caplog):
    bad = corrupt(exo, "T_out", [100, 101, 102, 200], float("nan"))
    ctl = MPCController(building_data[1], bad, horizon=12)
    with caplog.at_level(logging.WARNING), pytest.raises(ForecastError) as err:
        ctl.reset(CASE)
    msg = str(err.value)
    assert "T_out is not finite at step(s) 100–102, 200" in msg and CASE.label in msg
    assert "Q_solar" not in msg and "Q_int" not in msg  # only the bad series is named
    assert ctl.n_solves == 0 and ctl.fallback_count == 0
    no_solver_warnings(caplog)
    # the lazy path (day taken from the observation) raises the same error before solving
    ctl2 = MPCController(building_data[1], bad, horizon=12)
    with pytest.raises(ForecastError, match="T_out is not finite"):
        ctl2(obs_at(exo, CASE, 5, np.full(5, 24.0)))
    assert ctl2.n_solves == 0


def test_implausible_t_out_is_rejected(building_data, exo):
    """A T_out of 1e6 °C used to "solve" with 0 fallbacks."""
    bad = corrupt(exo, "T_out", list(range(288)), 1.0e6)
    with pytest.raises(
        ForecastError, match=r"T_out outside the plausible range \[-60, 60\] at step\(s\) 0–287 .*max 1e\+06"
    ):
        MPCController(building_data[1], bad, horizon=12).reset(CASE)


def test_negative_gains_and_bad_initial_state_are_rejected(building_data, exo):
    bad = corrupt(exo, "Q_int", [7], -5.0, zone=2)
    with pytest.raises(ForecastError, match=r"Q_int outside the plausible range .* at step\(s\) 7 "):
        EpisodeArrays.from_spec(bad, CASE)
    bad = corrupt(exo, "Q_solar", [3], float("inf"), zone=0)
    with pytest.raises(ForecastError, match=r"Q_solar is not finite at step\(s\) 3 \(1 value"):
        EpisodeArrays.from_spec(bad, CASE)
    # initial state: the baseline's zone temperatures at the end of the previous day
    x = exo.T_init.clone()
    x[exo.day_row(CASE.month, CASE.day) - 1, 4] = float("nan")
    with pytest.raises(ForecastError, match="initial zone temperatures T0"):
        EpisodeArrays.from_spec(dataclasses.replace(exo, T_init=x), CASE)
    # several problems: all of them in the one message
    bad = corrupt(corrupt(exo, "T_out", [0], float("nan")), "Q_int", [1], -1.0, zone=0)
    with pytest.raises(ForecastError) as err:
        EpisodeArrays.from_spec(bad, CASE)
    assert "T_out is not finite" in str(err.value) and "Q_int outside" in str(err.value)
    # the shipped data pass
    EpisodeArrays.from_spec(exo, CASE)


def test_implausible_measured_state_is_rejected(building_data, exo):
    ctl = MPCController(building_data[1], exo, horizon=6)
    ctl.reset(CASE)
    with pytest.raises(ValueError, match="plausible range"):
        ctl(obs_at(exo, CASE, 0, np.array([24.0, 24.0, 1.0e6, 24.0, 24.0])))


def test_steps_text_groups_ranges():
    assert _steps_text(np.array([5, 1, 2, 3, 9])) == "1–3, 5, 9"
    assert "more ranges" in _steps_text(np.arange(0, 40, 2))
