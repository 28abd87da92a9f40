"""What the MPC knows of one day (:class:`EpisodeArrays`): the forecast modes and the up-front checks.

:meth:`EpisodeArrays.from_spec` takes rows ``r0 .. r0+287`` of the episode's day from the
env's :class:`~torchrl_bldg.data.dataset.ExogenousSeries` (DESIGN.md time conventions) plus
the comfort band, weights and P̄ of its DR event, as float64 numpy arrays: the day as it
happens (the *perfect* forecast).

**Forecast modes** (:class:`Forecaster`, ``mpc.forecast``; the one place the MPC's view of
the future is made). Only ``T_out``, ``Q_solar`` and ``Q_int`` are forecast; the calendar,
comfort band, weights and the DR limit P̄ stay the announced ones (perfect):

* ``perfect`` (default): the day's own rows — the MPCs' behaviour before the modes existed,
  bit for bit (the very same arrays).
* ``persistence``: yesterday's values at the same time of day, rows ``r0-288 .. r0-1`` (the
  dataset holds the previous day of every test day; a day without one is a ``KeyError``).
* ``noisy``: perfect plus a stationary AR(1) error per series, ``x_0 ~ N(0, 1)``,
  ``x_{k+1} = φ x_k + sqrt(1 - φ²) ε_k`` (unit variance, lag-k correlation ``φ^k``):
  ``T_out + σ_T x^T`` and ``Q · max(0, 1 + σ_Q x^Q)`` with an independent ``x^Q`` per gain
  series and zone (:class:`ForecastNoise`: σ_T = 1 K, σ_Q = 20 %, φ = 0.95 per 5-min step,
  i.e. 0.54 after an hour). The error is one trajectory over the day, drawn from
  ``numpy.random.default_rng([seed, month, day])``: every controller with the same
  ``mpc.forecast_seed`` sees the same error on a given day (both cases of a day share it —
  the weather does not know about the DR event), so comparisons are fair. The noise model
  (:class:`ForecastNoise`, the draw and its application) is
  :mod:`torchrl_bldg.data.forecast_noise`, shared with the env's noisy observation forecast.

Every series and the initial state are checked once, when the day is loaded
(:func:`check_forecast`; a non-perfect forecast is checked too): non-finite values and
physically implausible ones (outside :data:`PLAUSIBLE`) raise one :class:`ForecastError`
that names each bad series, the steps of the day and the values — instead of an NLP that
fails (or "solves" nonsense) at every step. The same ranges screen the measured zone
temperatures (:func:`check_zone_temperatures`).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..building import constants as C
from ..building.costs import comfort_band_np
from ..data.dataset import ExogenousSeries
from ..data.dr import EpisodeSpec, dr_mask_series, p_bar_series
from ..data.forecast_noise import ForecastNoise, apply_errors, ar1_noise, forecast_errors, noise_rng

#: the noise model lives in the data layer (one implementation, shared with the env's noisy observation
#: forecast); its names stay importable from here
__all__ = [
    "EpisodeArrays",
    "FORECAST_MODES",
    "ForecastError",
    "ForecastNoise",
    "Forecaster",
    "PLAUSIBLE",
    "ar1_noise",
    "check_forecast",
    "check_zone_temperatures",
    "noise_rng",
    "previous_day_row",
]

#: plausible ranges ``(low, high)`` of each checked series (inclusive), units in comments
PLAUSIBLE: dict[str, tuple[float, float]] = {
    "T_out": (-60.0, 60.0),  # °C, outdoor dry bulb
    "Q_solar": (0.0, 1.0e3),  # kW per zone, window-transmitted solar gains
    "Q_int": (0.0, 1.0e3),  # kW per zone, internal sensible gains
    "P_bar": (0.0, 1.0e4),  # kW, power limit
    "T0": (-60.0, 60.0),  # °C, zone temperatures (initial state and measurements)
}
#: gains may be a rounding error below zero
_GAIN_TOL = 1e-6


class ForecastError(ValueError):
    """A forecast series or the initial state is non-finite or physically implausible."""


def _steps_text(steps: np.ndarray, limit: int = 8) -> str:
    """``"3, 7–9, 12"`` (ranges of consecutive steps; at most ``limit`` groups, then "…")."""
    steps = np.unique(np.asarray(steps, dtype=np.int64))
    groups: list[tuple[int, int]] = []
    for s in steps.tolist():
        if groups and s == groups[-1][1] + 1:
            groups[-1] = (groups[-1][0], s)
        else:
            groups.append((s, s))
    parts = [f"{a}" if a == b else f"{a}–{b}" for a, b in groups[:limit]]
    more = f", … ({len(groups) - limit} more ranges)" if len(groups) > limit else ""
    return ", ".join(parts) + more


def _problems(name: str, x: np.ndarray, lo: float, hi: float) -> list[str]:
    """Messages for non-finite / out-of-range entries of ``x`` (``(n,)`` or ``(n, zones)``)."""
    x = np.asarray(x, dtype=np.float64)
    flat = x.reshape(x.shape[0], -1) if x.ndim > 1 else x[:, None]
    out = []
    bad = ~np.isfinite(flat)
    if bad.any():
        steps = np.nonzero(bad.any(1))[0]
        out.append(f"{name} is not finite at step(s) {_steps_text(steps)} ({int(bad.sum())} value(s))")
    with np.errstate(invalid="ignore"):
        rng = np.isfinite(flat) & ((flat < lo) | (flat > hi))
    if rng.any():
        steps = np.nonzero(rng.any(1))[0]
        vals = flat[rng]
        out.append(
            f"{name} outside the plausible range [{lo:g}, {hi:g}] at step(s) {_steps_text(steps)} "
            f"(min {vals.min():.6g}, max {vals.max():.6g})"
        )
    return out


def check_forecast(ep: "EpisodeArrays", label: str = "") -> None:
    """Raise one :class:`ForecastError` listing every non-finite/implausible series of ``ep``.

    Checked: ``T_out``, ``Q_solar``, ``Q_int``, ``P_bar`` per step of the day (see
    :data:`PLAUSIBLE`), the cost weights (finite, ≥ 0) and the initial state ``T0``.
    """
    msgs: list[str] = []
    for name in ("T_out", "Q_solar", "Q_int", "P_bar"):
        lo, hi = PLAUSIBLE[name]
        if name.startswith("Q_"):
            lo -= _GAIN_TOL
        msgs += _problems(name, getattr(ep, name), lo, hi)
    msgs += _problems("weights", ep.weights, 0.0, np.inf)
    lo, hi = PLAUSIBLE["T0"]
    t0 = np.asarray(ep.T0, dtype=np.float64)
    if t0.shape != (C.N_ZONES,) or not np.all(np.isfinite(t0)) or np.any((t0 < lo) | (t0 > hi)):
        msgs.append(
            f"initial zone temperatures T0 = {t0.tolist()} must be {C.N_ZONES} finite values in [{lo:g}, {hi:g}] °C"
        )
    if msgs:
        where = f" for {label}" if label else ""
        raise ForecastError(f"MPC forecast{where} (dataset rows from {ep.row0}) rejected: " + "; ".join(msgs))


def check_zone_temperatures(T: np.ndarray, n_zones: int = C.N_ZONES, what: str = "obs['T']") -> np.ndarray:
    """``T`` as a float64 ``(n_zones,)`` array; ValueError unless finite and plausible [°C]."""
    T = np.asarray(T, dtype=np.float64).reshape(-1)
    lo, hi = PLAUSIBLE["T0"]
    if T.shape != (n_zones,) or not np.all(np.isfinite(T)):
        raise ValueError(f"{what} must be {n_zones} finite temperatures [°C], got {T}")
    if np.any((T < lo) | (T > hi)):
        raise ValueError(f"{what} = {T.tolist()} outside the plausible range [{lo:g}, {hi:g}] °C")
    return T


@dataclass
class EpisodeArrays:
    """The day's exogenous inputs and cost parameters as float64 numpy arrays (n = 288 steps).

    Attributes:
        T_out: ``(n,)`` outdoor temperature of each step [°C].
        Q_solar, Q_int: ``(n, 5)`` gains [kW].
        hour: ``(n,)`` hour of day at step start [h]; weekday: ``(n,)`` bool.
        T_low, T_high: ``(n,)`` comfort band of each step [°C].
        weights: ``(n, 3)`` cost weights w_t (W_DR inside the DR event).
        P_bar: ``(n,)`` power limit [kW].
        T0: ``(5,)`` initial zone temperatures (baseline midnight values) [°C].
        row0: dataset row of the day's 00:00 interval.
    """

    T_out: np.ndarray
    Q_solar: np.ndarray
    Q_int: np.ndarray
    hour: np.ndarray
    weekday: np.ndarray
    T_low: np.ndarray
    T_high: np.ndarray
    weights: np.ndarray
    P_bar: np.ndarray
    T0: np.ndarray
    row0: int

    @classmethod
    def from_spec(
        cls,
        exogenous: ExogenousSeries,
        spec: EpisodeSpec,
        occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS,
        check: bool = True,
    ) -> "EpisodeArrays":
        """Rows ``r0 .. r0+287`` of the day of ``spec`` with its DR event.

        Raises:
            KeyError: the exogenous series has no forecast for the day.
            ForecastError: (``check=True``) a series or the initial state is non-finite or
                implausible (:func:`check_forecast`).
        """
        n = C.STEPS_PER_DAY
        key = (int(spec.month), int(spec.day))
        if key not in exogenous.days or exogenous.days[key] + n > exogenous.T_out.shape[0]:
            raise KeyError(f"no forecast for day {key[0]:02d}-{key[1]:02d} in the exogenous series")
        r0 = exogenous.days[key]  # (no previous-day history needed, unlike the RL observation)
        sl = slice(r0, r0 + n)
        f = lambda x: x[sl].detach().cpu().numpy().astype(np.float64)  # noqa: E731
        hour = f(exogenous.hour)
        weekday = exogenous.weekday[sl].cpu().numpy().astype(bool)
        T_low, T_high = comfort_band_np(hour, weekday, occupied_hours)
        dr = dr_mask_series(spec.dr, n)
        weights = np.where(dr[:, None], np.asarray(C.W_DR), np.asarray(C.W_NORMAL))
        ep = cls(
            T_out=f(exogenous.T_out),
            Q_solar=f(exogenous.Q_solar),
            Q_int=f(exogenous.Q_int),
            hour=hour,
            weekday=weekday,
            T_low=T_low.astype(np.float64),
            T_high=T_high.astype(np.float64),
            weights=weights.astype(np.float64),
            P_bar=p_bar_series(spec.dr, n).astype(np.float64),
            T0=exogenous.T_init[max(r0 - 1, 0)].detach().cpu().numpy().astype(np.float64),
            row0=r0,
        )
        if check:
            check_forecast(ep, getattr(spec, "label", f"{key[0]:02d}-{key[1]:02d}"))
        return ep


# ----------------------------------------------------------------------------- forecast modes
#: the MPC's forecast modes (``mpc.forecast``); module docstring
FORECAST_MODES: tuple[str, ...] = ("perfect", "persistence", "noisy")


def previous_day_row(exogenous: ExogenousSeries, r0: int) -> int:
    """Row of the 00:00 interval of the day before the day starting at row ``r0`` (``r0 - 288``).

    Raises:
        KeyError: the series has no complete previous day (a ``persistence`` forecast needs it).
    """
    rp = int(r0) - C.STEPS_PER_DAY
    if rp < 0 or rp not in set(exogenous.days.values()):
        raise KeyError(f"no previous day before dataset row {r0} for a persistence forecast")
    return rp


@dataclass
class Forecaster:
    """The MPC's forecast of a day's ``T_out``, ``Q_solar``, ``Q_int`` (module docstring).

    Args:
        mode: one of :data:`FORECAST_MODES`.
        noise: the ``noisy`` mode's error size (a :class:`ForecastNoise` or its fields as a dict).
        seed: the ``noisy`` mode's seed (with the day's month and day, :func:`noise_rng`).
    """

    mode: str = "perfect"
    noise: Any = field(default_factory=ForecastNoise)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.mode not in FORECAST_MODES:
            raise ValueError(f"forecast={self.mode!r}: use one of {', '.join(FORECAST_MODES)}")
        if self.noise is None:
            self.noise = ForecastNoise()
        elif isinstance(self.noise, dict):
            unknown = set(self.noise) - {f.name for f in dataclasses.fields(ForecastNoise)}
            if unknown:
                raise ValueError(f"forecast_noise: unknown key(s) {sorted(unknown)} (use T_out_std, Q_rel_std, ar)")
            self.noise = ForecastNoise(**self.noise)
        elif not isinstance(self.noise, ForecastNoise):
            raise TypeError(f"forecast_noise must be a ForecastNoise or a dict, got {type(self.noise).__name__}")
        self.seed = int(self.seed)

    @property
    def perfect(self) -> bool:
        return self.mode == "perfect"

    def noise_series(self, month: int, day: int, n: int = C.STEPS_PER_DAY) -> dict[str, np.ndarray]:
        """The ``noisy`` mode's errors of a day: ``T_out`` additive [K] ``(n,)``, ``Q_solar`` and
        ``Q_int`` relative ``(n, 5)`` (before the clip of the gains at zero)."""
        return forecast_errors(self.noise, self.seed, month, day, n)

    def apply(self, actual: EpisodeArrays, exogenous: ExogenousSeries, spec: EpisodeSpec) -> EpisodeArrays:
        """The forecast of the day whose actual arrays are ``actual``: ``actual`` itself
        (the same object) when ``perfect``, else a copy with forecast ``T_out``, ``Q_solar``
        and ``Q_int`` (checked, :func:`check_forecast`).

        Raises:
            KeyError: ``persistence`` without a previous day in the series.
            ForecastError: the forecast is non-finite or implausible.
        """
        if self.perfect:
            return actual
        n = actual.T_out.shape[0]
        if self.mode == "persistence":
            rp = previous_day_row(exogenous, actual.row0)
            sl = slice(rp, rp + n)
            f = lambda x: x[sl].detach().cpu().numpy().astype(np.float64)  # noqa: E731
            T_out, Q_solar, Q_int = f(exogenous.T_out), f(exogenous.Q_solar), f(exogenous.Q_int)
        else:
            e = self.noise_series(spec.month, spec.day, n)
            T_out, Q_solar, Q_int = apply_errors(actual.T_out, actual.Q_solar, actual.Q_int, e)
        fc = dataclasses.replace(actual, T_out=T_out, Q_solar=Q_solar, Q_int=Q_int)
        check_forecast(fc, f"{getattr(spec, 'label', f'{spec.month:02d}-{spec.day:02d}')} ({self.mode} forecast)")
        return fc
