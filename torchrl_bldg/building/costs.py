"""HVAC power, energy, discomfort and DR-violation costs (paper eqs. 1–4), batched torch.

All functions broadcast over leading batch dimensions and work for float32 and float64.
Units: temperatures in °C, mass flows in kg/s, power in kW, energy in kWh.
"""

from __future__ import annotations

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
