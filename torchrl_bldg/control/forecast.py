"""The MPC's perfect forecast of one day (:class:`EpisodeArrays`) and its up-front checks.

:meth:`EpisodeArrays.from_spec` takes rows ``r0 .. r0+287`` of the episode's day from the
env's :class:`~torchrl_bldg.data.dataset.ExogenousSeries` (DESIGN.md time conventions) plus
the comfort band, weights and P̄ of its DR event, as float64 numpy arrays.

Every series and the initial state are checked once, when the day is loaded
(:func:`check_forecast`): non-finite values and physically implausible ones (outside
:data:`PLAUSIBLE`) raise one :class:`ForecastError` that names each bad series, the steps
of the day and the values — instead of an NLP that fails (or "solves" nonsense) at every
step. The same ranges screen the measured zone temperatures (:func:`check_zone_temperatures`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..building import constants as C
from ..building.costs import comfort_band_np
from ..data.dataset import ExogenousSeries
from ..data.dr import EpisodeSpec, dr_mask_series, p_bar_series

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
