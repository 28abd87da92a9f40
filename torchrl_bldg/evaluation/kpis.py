"""Per-step trace format, the stage terms of a trace, and daily KPIs (PROBLEM.md §7).

One trace format serves every controller (neural policy or classical controller) and
every plant (the ROM env or EnergyPlus): a pandas DataFrame with one row per 5-minute
step of the day and the columns :data:`TRACE_COLUMNS` (units in :data:`TRACE_UNITS`).

* ``T_i`` are the zone temperatures at the step's start, ``T_next_i`` at its end [°C];
  ``T_out`` the step's outdoor temperature [°C]; ``m_dot_i`` [kg/s] and ``T_da`` [°C] the
  applied (clipped) action.
* ``power`` [kW], ``energy`` [kWh], ``discomfort`` (Σ over zones of ``max(δ, δ²)`` on
  ``T_next``, cost units), ``dr_violation`` [kW²], ``cost`` (weighted stage cost) and
  ``reward = -cost``; ``cost_discomfort`` / ``cost_energy`` / ``cost_dr`` are its three
  weighted terms (they sum to ``cost``).
* ``comfort_low``/``comfort_high`` the band of the step [°C], ``weekday`` (0/1) and
  ``occupied`` (0/1: weekday and occupied hours, from the hour and weekday directly),
  ``p_bar`` the power limit of the step [kW], ``dr`` (0/1) inside the DR event, and
  ``decision_time`` the controller's wall time for the step [s] (a batched policy's call
  time divided by the batch size).

Every number is computed with the one cost implementation, :mod:`torchrl_bldg.building.costs`:
the ROM traces take the env's own step outputs, the EnergyPlus traces go through
:func:`stage_terms` (the same functions on the plant's trajectory), and
:func:`episode_kpis` sums a trace into the daily KPIs.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd
import torch

from ..building import constants as C
from ..building.costs import comfort_band, discomfort, dr_violation, energy, hvac_power, stage_cost

ZONES = range(1, C.N_ZONES + 1)
TRACE_UNITS: dict[str, str] = {
    "step": "step of day (0..287)",
    "hour": "h (step start)",
    "T_out": "degC",
    **{f"T_{i}": "degC (step start)" for i in ZONES},
    **{f"T_next_{i}": "degC (step end)" for i in ZONES},
    **{f"m_dot_{i}": "kg/s" for i in ZONES},
    "T_da": "degC",
    "power": "kW",
    "energy": "kWh",
    "discomfort": "sum over zones of max(d, d^2), d in K",
    "dr_violation": "kW^2",
    "cost": "weighted stage cost",
    "reward": "-cost",
    "cost_discomfort": "w_D k_1 discomfort",
    "cost_energy": "w_E k_2 energy",
    "cost_dr": "w_V k_3 dr_violation",
    "comfort_low": "degC",
    "comfort_high": "degC",
    "weekday": "0/1",
    "occupied": "0/1",
    "p_bar": "kW",
    "dr": "0/1",
    "decision_time": "s",
}
TRACE_COLUMNS: tuple[str, ...] = tuple(TRACE_UNITS)
#: columns of the long-format trace file (``traces.csv.gz``): case identifiers, then a trace
ID_COLUMNS: tuple[str, ...] = ("plant", "controller", "case", "month", "day", "has_dr")

#: KPI keys of :func:`episode_kpis` (in table order)
KPI_KEYS: tuple[str, ...] = (
    "cost",
    "cost_discomfort",
    "cost_energy",
    "cost_dr",
    "occupied_discomfort_Kh",
    "energy",
    "peak_power",
    "dr_energy_above_limit_kwh",
    "dr_max_exceedance_kw",
    "discomfort",
    "dr_violation",
    "decision_time_mean_s",
    "decision_time_median_s",
    "decision_time_p95_s",
    "decision_time_total_s",
)


def occupied(
    hour: np.ndarray, weekday: np.ndarray, occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS
) -> np.ndarray:
    """Occupied steps (bool): weekday and ``occupied_hours[0] <= hour < occupied_hours[1]``
    (the condition :func:`~torchrl_bldg.building.costs.comfort_band` applies)."""
    h = np.asarray(hour, dtype=np.float64)
    return np.asarray(weekday, dtype=bool) & (h >= occupied_hours[0]) & (h < occupied_hours[1])


def stage_weights(dr: np.ndarray) -> np.ndarray:
    """Cost weights ``w_t`` (n, 3): ``W_DR`` inside the DR event, else ``W_NORMAL``."""
    return np.where(np.asarray(dr, dtype=bool)[:, None], np.asarray(C.W_DR), np.asarray(C.W_NORMAL)).astype(np.float64)


def cost_terms(weights: np.ndarray, disc: np.ndarray, e: np.ndarray, v: np.ndarray) -> dict[str, np.ndarray]:
    """The three weighted terms of :func:`~torchrl_bldg.building.costs.stage_cost` and their sum."""
    t = lambda x: torch.tensor(np.asarray(x, dtype=np.float64))  # noqa: E731
    w = t(weights)
    z = torch.zeros_like(t(disc))
    out = {}
    for key, j in (("cost_discomfort", 0), ("cost_energy", 1), ("cost_dr", 2)):
        mask = torch.zeros(3, dtype=torch.float64)
        mask[j] = 1.0
        out[key] = stage_cost(w * mask, t(disc) if j == 0 else z, t(e) if j == 1 else z, t(v) if j == 2 else z).numpy()
    out["cost"] = stage_cost(w, t(disc), t(e), t(v)).numpy()
    return out


def stage_terms(
    T_next: np.ndarray,
    m_dot: np.ndarray,
    T_da: np.ndarray,
    T_out: np.ndarray,
    hour: np.ndarray,
    weekday: np.ndarray,
    dr: np.ndarray,
    p_bar: np.ndarray,
    occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS,
) -> dict[str, np.ndarray]:
    """Stage terms of a trajectory with the env's cost functions (DESIGN.md stage cost).

    Args:
        T_next: ``(n, 5)`` zone temperatures at each step's end [°C].
        m_dot: ``(n, 5)`` [kg/s]; T_da, T_out: ``(n,)`` [°C] of each step.
        hour: ``(n,)`` hour at the step's start; weekday: ``(n,)`` bool.
        dr: ``(n,)`` bool, step inside the DR event; p_bar: ``(n,)`` limit [kW].
    Returns:
        numpy float64 arrays ``power``, ``energy``, ``discomfort``, ``dr_violation``, ``cost``,
        ``cost_discomfort``, ``cost_energy``, ``cost_dr``, ``comfort_low``, ``comfort_high``.
    """
    t = lambda x: torch.tensor(np.asarray(x, dtype=np.float64))  # noqa: E731
    P = hvac_power(t(m_dot), t(T_da), t(T_out))
    E = energy(P)
    lo, hi = comfort_band(t(hour), torch.as_tensor(np.asarray(weekday, dtype=bool)), occupied_hours)
    D = discomfort(t(T_next), lo[:, None], hi[:, None]).sum(-1)
    V = dr_violation(P, t(p_bar))
    out = {"power": P.numpy(), "energy": E.numpy(), "discomfort": D.numpy(), "dr_violation": V.numpy()}
    out.update(cost_terms(stage_weights(dr), out["discomfort"], out["energy"], out["dr_violation"]))
    out["comfort_low"], out["comfort_high"] = lo.numpy(), hi.numpy()
    return out


def make_trace(columns: dict[str, np.ndarray], occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS) -> pd.DataFrame:
    """Assemble a :data:`TRACE_COLUMNS` DataFrame; fills the derived columns ``occupied``,
    ``reward`` and the cost terms when absent (``weekday``, ``dr`` and the stage terms needed)."""
    cols = dict(columns)
    n = len(cols["step"])
    cols.setdefault("occupied", occupied(cols["hour"], cols["weekday"], occupied_hours))
    if "cost_discomfort" not in cols:
        terms = cost_terms(stage_weights(cols["dr"]), cols["discomfort"], cols["energy"], cols["dr_violation"])
        cols.update({k: v for k, v in terms.items() if k != "cost"})
    cols.setdefault("reward", -np.asarray(cols["cost"], dtype=np.float64))
    missing = [c for c in TRACE_COLUMNS if c not in cols]
    if missing:
        raise KeyError(f"trace lacks columns {missing}")
    df = pd.DataFrame({c: np.asarray(cols[c]).reshape(n) for c in TRACE_COLUMNS})
    for c in ("step",):
        df[c] = df[c].astype(np.int64)
    for c in ("weekday", "occupied", "dr"):
        df[c] = df[c].astype(bool).astype(np.int64)
    return df


def episode_kpis(trace: pd.DataFrame) -> dict[str, float]:
    """Daily totals and PROBLEM.md §7 KPIs of a :data:`TRACE_COLUMNS` trace.

    Returns:
        ``cost`` (Σ stage cost) and its terms ``cost_discomfort`` / ``cost_energy`` /
        ``cost_dr``; ``discomfort`` (Σ ΣD, cost units), ``energy`` [kWh], ``dr_violation``
        [kW²], ``return`` (Σ reward); ``occupied_discomfort_Kh`` (Σ over occupied steps and
        zones of the distance outside the band × Δt [K·h]), ``peak_power`` [kW],
        ``dr_energy_above_limit_kwh`` (Σ over DR steps of max(0, P − P̄) Δt),
        ``dr_max_exceedance_kw`` (max over DR steps of max(0, P − P̄), 0 without DR),
        ``decision_time_mean_s`` / ``_median_s`` / ``_p95_s`` / ``_total_s``.
    """
    Tn = trace[[f"T_next_{i}" for i in ZONES]].to_numpy(dtype=np.float64)
    lo = trace["comfort_low"].to_numpy(dtype=np.float64)[:, None]
    hi = trace["comfort_high"].to_numpy(dtype=np.float64)[:, None]
    dev = np.maximum(Tn - hi, 0.0) + np.maximum(lo - Tn, 0.0)
    occ = trace["occupied"].to_numpy().astype(bool)
    P = trace["power"].to_numpy(dtype=np.float64)
    exceed = np.maximum(P - trace["p_bar"].to_numpy(dtype=np.float64), 0.0)
    dr = trace["dr"].to_numpy().astype(bool)
    dtm = trace["decision_time"].to_numpy(dtype=np.float64)
    s = lambda c: float(trace[c].to_numpy(dtype=np.float64).sum())  # noqa: E731
    return {
        "cost": s("cost"),
        "cost_discomfort": s("cost_discomfort"),
        "cost_energy": s("cost_energy"),
        "cost_dr": s("cost_dr"),
        "return": s("reward"),
        "discomfort": s("discomfort"),
        "energy": s("energy"),
        "dr_violation": s("dr_violation"),
        "occupied_discomfort_Kh": float(dev[occ].sum() * C.DT_HOURS),
        "peak_power": float(P.max()) if len(P) else 0.0,
        "dr_energy_above_limit_kwh": float(exceed[dr].sum() * C.DT_HOURS),
        "dr_max_exceedance_kw": float(exceed[dr].max()) if dr.any() else 0.0,
        "decision_time_mean_s": float(dtm.mean()) if len(dtm) else 0.0,
        "decision_time_median_s": float(np.median(dtm)) if len(dtm) else 0.0,
        "decision_time_p95_s": float(np.percentile(dtm, 95)) if len(dtm) else 0.0,
        "decision_time_total_s": float(dtm.sum()),
    }


def kpis_from_traces(traces: pd.DataFrame, by: Sequence[str] = ID_COLUMNS) -> pd.DataFrame:
    """One KPI row per case of a long-format trace table (columns ``by`` + a trace)."""
    rows = []
    for key, g in traces.groupby(list(by), sort=False):
        rows.append({**dict(zip(by, key)), **episode_kpis(g.sort_values("step"))})
    return pd.DataFrame(rows)
