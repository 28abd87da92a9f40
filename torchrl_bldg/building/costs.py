"""HVAC power, energy, discomfort and DR-violation costs (paper eqs. 1–5): torch and numpy.

Torch (the env, DPC; differentiable, float32/float64): :func:`hvac_power`, :func:`energy`,
:func:`discomfort`, :func:`dr_violation`, :func:`stage_cost`, :func:`comfort_band`.

Numpy float64 twins, same arguments and formulas, suffix ``_np`` (MPC, evaluation
post-processing; checked against the torch versions to 1e-9 in ``tests/test_costs.py``):
:func:`hvac_power_np`, :func:`energy_np`, :func:`discomfort_np`, :func:`dr_violation_np`,
:func:`stage_cost_np`, :func:`comfort_band_np`, plus two trajectory helpers:

* :func:`cost_terms_np` — every per-step term of a trajectory (``power``, ``energy``,
  ``discomfort`` (Σ over zones), ``dr_violation``, ``cost``) from zone temperatures at the
  end of each step, physical actions, T_out, comfort band, weights and P̄;
* :func:`stage_costs_np` — just the per-step stage cost of the same inputs.

All functions broadcast over leading batch dimensions.
Units: temperatures in °C, mass flows in kg/s, power in kW, energy in kWh, violation kW².
"""

from __future__ import annotations

import numpy as np
import torch

from . import constants as C


def hvac_power(
    m_dot: torch.Tensor,
    T_da: torch.Tensor,
    T_out: torch.Tensor,
    a: float = C.POWER_A,
    b: float = C.POWER_B,
    c: float = C.POWER_C,
) -> torch.Tensor:
    """HVAC electric power ``P = a (T_out - T_da) Σṁ + b (Σṁ)^3 + c`` in kW (paper eq. 2).

    Args:
        m_dot: zone supply air flows, shape ``(..., 5)`` [kg/s].
        T_da: discharge-air temperature, shape ``(...)`` [°C].
        T_out: outdoor dry-bulb temperature, shape ``(...)`` [°C].
    Returns:
        power, shape ``(...)`` [kW].
    """
    total = m_dot.sum(-1)
    return a * (T_out - T_da) * total + b * total**3 + c


def energy(power: torch.Tensor, dt_hours: float = C.DT_HOURS) -> torch.Tensor:
    """Energy of one control interval ``E = P Δt`` [kWh] from power [kW] (paper eq. 3)."""
    return power * dt_hours


def discomfort(T: torch.Tensor, T_low: torch.Tensor, T_high: torch.Tensor) -> torch.Tensor:
    """Per-zone thermal discomfort (paper eq. 1), elementwise.

    ``D = max(δ, δ²)`` with ``δ`` the distance [K] outside the band ``[T_low, T_high]``,
    0 inside: linear for deviations below 1 K, quadratic above.

    Args:
        T: zone temperatures ``(..., 5)`` [°C]; T_low/T_high broadcast against it [°C].
    Returns:
        discomfort ``(..., 5)`` [K or K², dimensionless cost units].
    """
    dev = torch.clamp(T - T_high, min=0.0) + torch.clamp(T_low - T, min=0.0)
    return torch.maximum(dev, dev * dev)


def dr_violation(power: torch.Tensor, P_bar: torch.Tensor) -> torch.Tensor:
    """DR power-limit violation ``V = (P - P̄)²`` if ``P ≥ P̄`` else 0 [kW²] (paper eq. 4)."""
    excess = torch.clamp(power - P_bar, min=0.0)
    return excess * excess


def stage_cost(
    weights: torch.Tensor,
    discomfort_sum: torch.Tensor,
    energy_kwh: torch.Tensor,
    violation: torch.Tensor,
    kappa: tuple[float, float, float] = C.KAPPA,
) -> torch.Tensor:
    """Weighted stage cost ``w · [κ1 ΣD, κ2 E, κ3 V]`` (paper eq. 5); reward = -cost.

    Args:
        weights: ``(..., 3)`` weights w_t.
        discomfort_sum: ``(...)`` sum over zones of D.
        energy_kwh: ``(...)`` energy of the step [kWh].
        violation: ``(...)`` DR violation [kW²].
    """
    return (
        weights[..., 0] * kappa[0] * discomfort_sum
        + weights[..., 1] * kappa[1] * energy_kwh
        + weights[..., 2] * kappa[2] * violation
    )


def comfort_band(
    hour_of_day: torch.Tensor,
    weekday: torch.Tensor,
    occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS,
    occupied: tuple[float, float] = C.COMFORT_OCCUPIED,
    unoccupied: tuple[float, float] = C.COMFORT_UNOCCUPIED,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Comfort band ``(T_low, T_high)`` [°C] for an interval starting at ``hour_of_day``.

    Occupied (the narrow band) on weekdays with ``occupied_hours[0] <= hour < occupied_hours[1]``.

    Args:
        hour_of_day: hours since midnight at the start of the interval, any shape.
        weekday: bool/0-1 tensor broadcastable to ``hour_of_day``.
    """
    occ = (weekday.to(torch.bool)) & (hour_of_day >= occupied_hours[0]) & (hour_of_day < occupied_hours[1])
    dtype = hour_of_day.dtype if hour_of_day.is_floating_point() else torch.get_default_dtype()
    low = torch.where(occ, torch.tensor(occupied[0], dtype=dtype), torch.tensor(unoccupied[0], dtype=dtype))
    high = torch.where(occ, torch.tensor(occupied[1], dtype=dtype), torch.tensor(unoccupied[1], dtype=dtype))
    return low, high


# ============================================================================ numpy twins
def hvac_power_np(m_dot, T_da, T_out, a: float = C.POWER_A, b: float = C.POWER_B, c: float = C.POWER_C) -> np.ndarray:
    """Numpy :func:`hvac_power`: ``m_dot (..., 5)`` [kg/s], ``T_da, T_out (...)`` [°C] → ``(...)`` [kW]."""
    total = np.asarray(m_dot, dtype=np.float64).sum(-1)
    return a * (np.asarray(T_out, dtype=np.float64) - np.asarray(T_da, dtype=np.float64)) * total + b * total**3 + c


def energy_np(power, dt_hours: float = C.DT_HOURS) -> np.ndarray:
    """Numpy :func:`energy`: ``E = P Δt`` [kWh] from power [kW]."""
    return np.asarray(power, dtype=np.float64) * dt_hours


def discomfort_np(T, T_low, T_high) -> np.ndarray:
    """Numpy :func:`discomfort`: per-zone ``max(δ, δ²)``, δ the distance [K] outside ``[T_low, T_high]``."""
    T = np.asarray(T, dtype=np.float64)
    dev = np.maximum(T - T_high, 0.0) + np.maximum(T_low - T, 0.0)
    return np.maximum(dev, dev * dev)


def dr_violation_np(power, P_bar) -> np.ndarray:
    """Numpy :func:`dr_violation`: ``max(P - P̄, 0)²`` [kW²]."""
    excess = np.maximum(np.asarray(power, dtype=np.float64) - P_bar, 0.0)
    return excess * excess


def stage_cost_np(
    weights, discomfort_sum, energy_kwh, violation, kappa: tuple[float, float, float] = C.KAPPA
) -> np.ndarray:
    """Numpy :func:`stage_cost`: ``w · [κ1 ΣD, κ2 E, κ3 V]``; ``weights (..., 3)``, others ``(...)``."""
    w = np.asarray(weights, dtype=np.float64)
    return w[..., 0] * kappa[0] * discomfort_sum + w[..., 1] * kappa[1] * energy_kwh + w[..., 2] * kappa[2] * violation


def comfort_band_np(
    hour_of_day,
    weekday,
    occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS,
    occupied: tuple[float, float] = C.COMFORT_OCCUPIED,
    unoccupied: tuple[float, float] = C.COMFORT_UNOCCUPIED,
) -> tuple[np.ndarray, np.ndarray]:
    """Numpy :func:`comfort_band`: ``(T_low, T_high)`` [°C] of intervals starting at ``hour_of_day``."""
    hour = np.asarray(hour_of_day, dtype=np.float64)
    occ = np.asarray(weekday).astype(bool) & (hour >= occupied_hours[0]) & (hour < occupied_hours[1])
    return np.where(occ, occupied[0], unoccupied[0]), np.where(occ, occupied[1], unoccupied[1])


def cost_terms_np(T_next, actions, T_out, T_low, T_high, weights, P_bar) -> dict[str, np.ndarray]:
    """Every stage-cost term of a trajectory (the env's ``td["next"]`` quantities), numpy float64.

    Args:
        T_next: ``(..., 5)`` zone temperatures at the end of each step [°C].
        actions: ``(..., 6)`` physical actions ``[ṁ1..ṁ5 kg/s, T_da °C]`` of each step.
        T_out, T_low, T_high, P_bar: ``(...)`` outdoor temperature, comfort band [°C] and
            power limit [kW] of each step.
        weights: ``(..., 3)`` cost weights w_t.
    Returns:
        dict of ``(...)`` arrays: ``power`` [kW], ``energy`` [kWh], ``discomfort`` (Σ over
        zones), ``dr_violation`` [kW²], ``cost`` (stage cost).
    """
    a = np.asarray(actions, dtype=np.float64)
    P = hvac_power_np(a[..., :5], a[..., 5], T_out)
    E = energy_np(P)
    D = discomfort_np(
        T_next, np.asarray(T_low, dtype=np.float64)[..., None], np.asarray(T_high, dtype=np.float64)[..., None]
    ).sum(-1)
    V = dr_violation_np(P, P_bar)
    return {"power": P, "energy": E, "discomfort": D, "dr_violation": V, "cost": stage_cost_np(weights, D, E, V)}


def stage_costs_np(T_next, actions, T_out, T_low, T_high, weights, P_bar) -> np.ndarray:
    """Per-step stage cost ``(...)`` of a trajectory: ``cost_terms_np(...)["cost"]`` (same arguments)."""
    return cost_terms_np(T_next, actions, T_out, T_low, T_high, weights, P_bar)["cost"]
