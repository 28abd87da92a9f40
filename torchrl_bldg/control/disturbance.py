"""The offset-free MPC's disturbance estimate (MPC-ROM-OF): a per-zone integrating disturbance.

The standard integrating-disturbance formulation of offset-free MPC: the plant is modelled as
the ROM plus an unknown additive term per zone and step, ``T_k = F(T_{k-1}, a_{k-1}, w_{k-1}) + d``
with ``d`` constant (``d_{k+1} = d_k``). At each step ``k`` (zone temperatures ``T_k`` measured)
the one-step prediction error of the *nominal* ROM ``F`` (:class:`~torchrl_bldg.building.rom.RomNumpy`)
from the previous measured state ``T_{k-1}``, the action ``a_{k-1}`` actually applied and the
exogenous inputs ``w_{k-1}`` of that interval is

    e_k = T_k - F(T_{k-1}, a_{k-1}, w_{k-1})                                    [K, per zone]

and the estimate is filtered with the gain ``L`` (``mpc.disturbance_gain``, default 0.5):

    d ← (1 - L) d + L e_k          (= d + L (T_k - (F + d)): the observer of the augmented model)

``L = 1`` takes the last error as it is (deadbeat: fastest, passes measurement noise through);
smaller ``L`` averages over about ``1/L`` steps (L = 0.5: the estimate of a constant offset
is within 0.1 % after 10 steps, 50 min). The estimate is held constant over the horizon as an
additive term of every predicted step (the Pyomo model's data variable ``d``, the numpy
rollouts' offset ``offset + d``: :meth:`DisturbanceEstimator.prediction_rom`), and reset to
zero at the start of every episode (no error at the first step: there is no previous step).

The exogenous inputs of the past interval are its actual values — measured after the fact
(``T_out`` is in the observation; the gains are the dataset's record of that interval), never
the forecast: ``d`` is an estimate of model error only, and the forecast modes
(:mod:`.forecast`) change only what the plan assumes about the future. On the ROM itself the
error is zero (to the rounding of the env's float64 step), so MPC-ROM-OF is MPC-ROM there.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..building.rom import ARXParams, RomNumpy
from ..building.rom_lagged import IntervalHistory, LaggedRom

#: default filter gain L of the estimate (``mpc.disturbance_gain``)
DEFAULT_GAIN = 0.5


class DisturbanceEstimator:
    """Per-zone disturbance estimate ``d`` (module docstring) and its statistics.

    Per decision at step ``t`` with measured ``T``: :meth:`update` when :meth:`expects` (the
    previous step ``t-1`` was recorded), then :meth:`record` with the applied action
    (:meth:`forget` when the step has none, e.g. a warm-up step).

    Args:
        params: the ROM the MPC plans with (the nominal model), any order: a ROM of ``L > 1``
            lags predicts after the intervals before the recorded step (``record(..., past)``).
        gain: the filter gain ``L`` in (0, 1].

    Attributes:
        d: ``(zones,)`` current estimate [K per step].
    """

    def __init__(self, params: ARXParams, gain: float = DEFAULT_GAIN) -> None:
        gain = float(gain)
        if not (0.0 < gain <= 1.0):
            raise ValueError(f"disturbance_gain={gain}: must be in (0, 1]")
        self.params = params
        self.gain = gain
        self.lags = max(params.n_a, params.n_b)
        self.rom = RomNumpy(params) if self.lags == 1 else LaggedRom(params)
        self.n_zones = params.n_zones
        self.reset()
        self.reset_stats()

    def reset(self) -> None:
        """New episode: ``d = 0`` and no previous step."""
        self.d = np.zeros(self.n_zones)
        self._prev: tuple[int, np.ndarray, np.ndarray, IntervalHistory | None] | None = None
        self._pred_rom: RomNumpy | LaggedRom | None = None

    def reset_stats(self) -> None:
        self._d_abs = np.zeros(self.n_zones)
        self._e_abs = np.zeros(self.n_zones)
        self._r_abs = np.zeros(self.n_zones)
        self.decisions = 0
        self.updates = 0

    def expects(self, t: int) -> bool:
        """Whether step ``t - 1`` was recorded (so the error of interval ``t - 1`` is defined)."""
        return self._prev is not None and self._prev[0] == int(t) - 1

    def update(self, T: np.ndarray, T_out: float, Q_solar: np.ndarray, Q_int: np.ndarray) -> np.ndarray:
        """Filter in the error of the recorded previous step given the measured ``T`` now and
        the actual exogenous inputs of that interval; returns the error ``e`` (zones,) [K]."""
        if self._prev is None:
            raise RuntimeError("DisturbanceEstimator.update without a recorded previous step")
        _, T_prev, a, past = self._prev
        if self.lags > 1:
            exo = (np.array([T_out], dtype=np.float64), np.asarray(Q_solar)[None], np.asarray(Q_int)[None])
            pred = self.rom.rollout(T_prev, a[None], *exo, past)[1]
        else:
            pred = self.rom.step(T_prev, a[:5], a[5], T_out, Q_solar, Q_int)
        e = np.asarray(T, dtype=np.float64) - pred
        self._e_abs += np.abs(e)
        self._r_abs += np.abs(e - self.d)  # the one-step error of the model with the estimate (ROM + d)
        self.updates += 1
        self.d = (1.0 - self.gain) * self.d + self.gain * e
        self._pred_rom = None
        return e

    def record(self, t: int, T: np.ndarray, action: np.ndarray, past: IntervalHistory | None = None) -> None:
        """The decision of step ``t``: measured ``T``, the action applied (physical (6,)) and, for
        a ROM of ``L > 1`` lags, the ``L - 1`` intervals before it."""
        if self.lags > 1 and past is None:
            raise ValueError(f"a ROM of {self.lags} lags: record() needs the intervals before step {t} (past)")
        self._prev = (int(t), np.array(T, dtype=np.float64), np.array(action, dtype=np.float64), past)
        self._d_abs += np.abs(self.d)
        self.decisions += 1

    def forget(self) -> None:
        """A step without a usable record: the next step has no error to filter in (``d`` is kept)."""
        self._prev = None

    def prediction_rom(self) -> RomNumpy | LaggedRom:
        """The model of the predictions: the ROM with offset ``offset + d`` (cached until ``d`` changes)."""
        if self._pred_rom is None:
            p = dataclasses.replace(self.params, offset=self.params.offset + self.d)
            self._pred_rom = RomNumpy(p) if self.lags == 1 else LaggedRom(p)
        return self._pred_rom

    def stats(self) -> dict[str, Any]:
        """``disturbance_gain``; ``disturbance_mean_abs_K``: mean ``|d|`` per zone over the
        decisions (also as scalars ``disturbance_mean_abs_K_z1`` … ``_z5``, which reach the KPI
        rows); ``prediction_error_mean_abs_K``: mean ``|e|`` (nominal ROM) and
        ``prediction_error_of_mean_abs_K``: mean ``|e - d|`` (ROM + the estimate) over the
        updates and zones [K]; ``disturbance_updates``."""
        d_mean = self._d_abs / max(self.decisions, 1)
        n = max(self.updates, 1)
        out: dict[str, Any] = {
            "disturbance_gain": self.gain,
            "disturbance_updates": self.updates,
            "disturbance_mean_abs_K": d_mean.tolist(),
            "prediction_error_mean_abs_K": float(self._e_abs.sum() / (n * self.n_zones)),
            "prediction_error_of_mean_abs_K": float(self._r_abs.sum() / (n * self.n_zones)),
        }
        out |= {f"disturbance_mean_abs_K_z{i + 1}": float(v) for i, v in enumerate(d_mean)}
        return out
