"""The one model of a forecast's error: the MPC's ``noisy`` forecast and the env's noisy observation forecast.

A day's error is a stationary AR(1) trajectory per series, ``x_0 ~ N(0, 1)``,
``x_{k+1} = φ x_k + sqrt(1 - φ²) ε_k`` (unit variance, lag-k correlation ``φ^k``), applied as
``T_out + σ_T x^T`` and ``Q · max(0, 1 + σ_Q x^Q)`` with an independent ``x^Q`` per gain series and
zone (:class:`ForecastNoise`: σ_T = 1 K, σ_Q = 20 %, φ = 0.95 per 5-min step, i.e. 0.54 after an
hour). The trajectory is drawn from ``numpy.random.default_rng([seed, month, day])``
(:func:`noise_rng`) over the channels ``[T_out, Q_solar_1..5, Q_int_1..5]`` (:func:`forecast_errors`):
every user with the same seed sees the same error on a given day.

A longer draw extends a shorter one (``forecast_errors(..., n=335)[:288]`` is the 288-step draw:
the normals fill the ``(n, 11)`` array row by row and the recursion is causal), so the env's
forecast window past midnight (steps 288 … 334 of the day's trajectory) continues the very error
the MPC plans with inside the day.

Users: :class:`torchrl_bldg.control.forecast.Forecaster` (``mpc.forecast=noisy``) and the env's
observation forecast (``ObservationSpec(forecast="noisy")``, :mod:`torchrl_bldg.envs.layout`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..building import constants as C

__all__ = ["ForecastNoise", "apply_errors", "ar1_noise", "forecast_errors", "noise_rng"]


@dataclass
class ForecastNoise:
    """Size of the ``noisy`` forecast's error (``mpc.forecast_noise``; module docstring).

    Attributes:
        T_out_std: stationary standard deviation of the outdoor-temperature error [K].
        Q_rel_std: stationary standard deviation of the gains' relative error [-]
            (``Q_solar`` and ``Q_int``, each zone its own error).
        ar: AR(1) coefficient of the errors per 5-minute step, in [0, 1).
    """

    T_out_std: float = 1.0  # K
    Q_rel_std: float = 0.2  # relative (0.2 = 20 %)
    ar: float = 0.95  # per 5-min step (0.95^12 = 0.54 after an hour)

    def __post_init__(self) -> None:
        for k in ("T_out_std", "Q_rel_std"):
            v = getattr(self, k)
            if not (np.isfinite(v) and 0.0 <= v <= 10.0):
                raise ValueError(f"forecast_noise.{k}={v}: must be in [0, 10]")
        if not (np.isfinite(self.ar) and 0.0 <= self.ar < 1.0):
            raise ValueError(f"forecast_noise.ar={self.ar}: must be in [0, 1)")


def ar1_noise(rng: np.random.Generator, n: int, channels: int, ar: float) -> np.ndarray:
    """``(n, channels)`` stationary unit-variance AR(1) series: ``x_0 = ε_0``,
    ``x_{k+1} = ar·x_k + sqrt(1 - ar²)·ε_{k+1}``, ``ε`` i.i.d. standard normal from ``rng``."""
    eps = rng.standard_normal((n, channels))
    x = np.empty_like(eps)
    x[0] = eps[0]
    c = float(np.sqrt(1.0 - ar * ar))
    for k in range(1, n):
        x[k] = ar * x[k - 1] + c * eps[k]
    return x


def noise_rng(seed: int, month: int, day: int) -> np.random.Generator:
    """The generator of a day's forecast error: ``default_rng([seed, month, day])``."""
    return np.random.default_rng([int(seed), int(month), int(day)])


def forecast_errors(
    noise: ForecastNoise, seed: int, month: int, day: int, n: int = C.STEPS_PER_DAY
) -> dict[str, np.ndarray]:
    """The errors of a day's noisy forecast, steps ``0 … n-1`` from the day's 00:00 interval:
    ``T_out`` additive [K] ``(n,)``, ``Q_solar`` and ``Q_int`` relative ``(n, 5)`` (before the clip
    of the gains at zero, :func:`apply_errors`)."""
    x = ar1_noise(noise_rng(seed, month, day), int(n), 1 + 2 * C.N_ZONES, noise.ar)
    nz = C.N_ZONES
    return {
        "T_out": noise.T_out_std * x[:, 0],
        "Q_solar": noise.Q_rel_std * x[:, 1 : 1 + nz],
        "Q_int": noise.Q_rel_std * x[:, 1 + nz :],
    }


def apply_errors(
    T_out: np.ndarray, Q_solar: np.ndarray, Q_int: np.ndarray, errors: dict[str, np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The noisy forecast of the actual ``T_out (n,)``, ``Q_solar``, ``Q_int (n, 5)`` under
    ``errors`` (:func:`forecast_errors` of at least ``n`` steps): ``T_out + e``, ``Q · max(0, 1 + e)``."""
    n = np.shape(T_out)[0]
    return (
        T_out + errors["T_out"][:n],
        Q_solar * np.maximum(1.0 + errors["Q_solar"][:n], 0.0),
        Q_int * np.maximum(1.0 + errors["Q_int"][:n], 0.0),
    )
