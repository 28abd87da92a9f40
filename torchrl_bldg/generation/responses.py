"""Step responses of a ROM of any order: how a zone answers a step of its supply flow or of T_out.

Per zone, the steady-state gain and the time constant (time to 63.2 % of the final change) of a
step of the zone's own supply flow (:data:`STEP_M_DOT`) and of the outdoor temperature
(:data:`STEP_T_OUT`) from the steady state at an operating point (:func:`operating_point`: the
rule-based run's July means), simulated in companion form (the state is the last ``L`` zone
temperatures, :meth:`~torchrl_bldg.building.rom_lagged.LaggedRom.state_matrix`). The ROM
ensemble's fit report shows their spread over the members (:func:`.ensemble.spread`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..building import constants as C
from ..building.rom import ARXParams
from ..building.rom_lagged import LaggedRom
from ..building.sysid import Signals
from ..data.dataset import BuildingDataset
from .fitting import TRAIN_MONTH

#: step sizes of the step responses: the zone's own supply flow [kg/s] and the outdoor temperature [K]
STEP_M_DOT = 0.1
STEP_T_OUT = 1.0
#: how long a step response is simulated (7 days) [steps]
STEP_HORIZON = 7 * C.STEPS_PER_DAY


def operating_point(ds: BuildingDataset) -> dict[str, Any]:
    """The step responses' operating point: the rule-based run's month-:data:`~.fitting.TRAIN_MONTH`
    means of ``T_out`` [°C], ``m_dot`` (5,) [kg/s], ``T_da`` [°C], ``Q_solar`` and ``Q_int`` (5,) [kW]."""
    sig = Signals.from_trace(ds.baseline)
    rows = np.flatnonzero(ds.baseline["month"].to_numpy() == TRAIN_MONTH)
    if rows.size == 0:
        raise ValueError(f"dataset {ds.folder}: the rule-based run has no month-{TRAIN_MONTH} rows")
    return {
        "T_out": float(sig.T_out[rows].mean()),
        "m_dot": sig.m_dot[rows].mean(0),
        "T_da": float(sig.T_da[rows].mean()),
        "Q_solar": sig.Q_solar[rows].mean(0),
        "Q_int": sig.Q_int[rows].mean(0),
    }


def _affine(params: ARXParams, op: dict[str, Any], m_dot: np.ndarray, T_out: float) -> tuple[np.ndarray, np.ndarray]:
    """``x[k+1] = Φ x[k] + γ`` of the ROM (any order) at constant inputs, ``x = [T[k], …, T[k-L+1]]``:
    ``Φ`` the companion matrix (:meth:`~torchrl_bldg.building.rom_lagged.LaggedRom.state_matrix`),
    ``γ`` the constant part of every lag's contribution in the first block (first order: ``T[k] = A T[k-1] + c``)."""
    lag = LaggedRom(params)
    m_dot = np.asarray(m_dot, dtype=np.float64)
    c = lag.offset + (
        -lag.bh * m_dot * op["T_da"]
        + lag.bo * T_out
        + lag.bs * np.asarray(op["Q_solar"])
        + lag.bi * np.asarray(op["Q_int"])
    ).sum(0)
    gamma = np.zeros(lag.lags * len(c))
    gamma[: len(c)] = c
    return lag.state_matrix(m_dot), gamma


def _steady(Phi: np.ndarray, gamma: np.ndarray) -> np.ndarray:
    """The steady state ``x = Φ x + γ`` (every block the same zone temperatures)."""
    return np.linalg.solve(np.eye(len(gamma)) - Phi, gamma)


def _time_constant_h(A: np.ndarray, c: np.ndarray, T0: np.ndarray, T1: np.ndarray) -> np.ndarray:
    """Per zone the time [h] the free response from the steady state ``T0`` (stacked, ``(5 L,)``)
    under ``(A, c)`` (:func:`_affine`) takes to cover 63.2 % of the way to its steady state ``T1``
    (stacked; linear interpolation between steps; NaN if never within :data:`STEP_HORIZON` or when
    the zone does not move). The zone temperatures are the first block."""
    thr = 1.0 - np.exp(-1.0)
    nz = C.N_ZONES
    d_final = (T1 - T0)[:nz]
    tau = np.full(nz, np.nan)
    todo = np.abs(d_final) > 1e-12
    x, y_prev = T0.copy(), np.zeros(nz)
    for k in range(1, STEP_HORIZON + 1):
        if not todo.any():
            break
        x = A @ x + c
        y = np.divide(x[:nz] - T0[:nz], d_final, out=np.zeros(nz), where=np.abs(d_final) > 1e-12)
        hit = todo & (y >= thr)
        if hit.any():
            frac = (thr - y_prev[hit]) / np.maximum(y[hit] - y_prev[hit], 1e-300)
            tau[hit] = (k - 1 + frac) * C.DT_HOURS
            todo &= ~hit
        y_prev = y
    return tau


def step_responses(params: ARXParams, op: dict[str, Any]) -> dict[str, np.ndarray]:
    """Per zone (arrays ``(5,)``): ``gain_m_dot`` [K per kg/s] and ``tau_m_dot_h`` [h] of a
    :data:`STEP_M_DOT` step of the zone's own supply flow (the other flows held), ``gain_T_out``
    [K/K] and ``tau_T_out_h`` [h] of a :data:`STEP_T_OUT` step of the outdoor temperature, each
    from the steady state at ``op`` (:func:`operating_point`). The ROM (any order) must be stable at ``op``."""
    m0 = np.asarray(op["m_dot"], dtype=np.float64)
    nz = len(m0)
    A0, c0 = _affine(params, op, m0, op["T_out"])
    T0 = _steady(A0, c0)
    gain_m, tau_m = np.zeros(nz), np.zeros(nz)
    for i in range(nz):
        m1 = m0.copy()
        m1[i] += STEP_M_DOT
        A1, c1 = _affine(params, op, m1, op["T_out"])
        T1 = _steady(A1, c1)
        gain_m[i] = (T1[i] - T0[i]) / STEP_M_DOT
        tau_m[i] = _time_constant_h(A1, c1, T0, T1)[i]
    A1, c1 = _affine(params, op, m0, op["T_out"] + STEP_T_OUT)
    T1 = _steady(A1, c1)
    return {
        "gain_m_dot": gain_m,
        "tau_m_dot_h": tau_m,
        "gain_T_out": (T1 - T0)[:nz] / STEP_T_OUT,
        "tau_T_out_h": _time_constant_h(A1, c1, T0, T1),
    }


__all__ = ["STEP_HORIZON", "STEP_M_DOT", "STEP_T_OUT", "operating_point", "step_responses"]
