"""Rule-based baseline controller (PROBLEM.md §6): what a building operator would configure.

Fixed discharge-air temperature and, per zone, a proportional (P-band) airflow on the
zone's deviation from its cooling setpoint. No DR awareness, no forecasts. It drives the
EnergyPlus baseline run and appears in every comparison.

Setpoints: occupied → 24 °C (middle of [23, 25]); unoccupied → 27 °C (setback inside
[22, 28]). Flow: ``ṁ = ṁ_min + (ṁ_max - ṁ_min) · clip((T - (sp - band/2)) / band, 0, 1)``,
i.e. minimum flow ``band/2`` below the setpoint rising linearly to full flow ``band/2`` above it.
The 3 K band keeps the loop gain per 5-minute step below one on this plant (zone air
responds ≈ 0.2 K per step per kg/s·K of cooling); a 2 K band limit-cycles between the flow
bounds, a 4 K band lets the zones run warm (both measured on the Aug 1–10 cases).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from ..building import constants as C


@dataclass
class RuleBasedController:
    """Proportional VAV control with fixed T_da; callable ``obs dict → (6,)`` physical action.

    Args:
        T_da: discharge air temperature [°C].
        occupied_setpoint / unoccupied_setpoint: cooling setpoints [°C].
        p_band: proportional band [K] over which flow goes from minimum to maximum.
        occupied_hours: ``[start, end)`` hours of occupancy on weekdays.
    """

    T_da: float = 13.0
    occupied_setpoint: float = 24.0
    unoccupied_setpoint: float = 27.0
    p_band: float = 3.0
    occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS

    def __post_init__(self) -> None:
        if not (C.T_DA_MIN <= self.T_da <= C.T_DA_MAX):
            raise ValueError(f"T_da {self.T_da} outside [{C.T_DA_MIN}, {C.T_DA_MAX}] °C")
        if self.p_band <= 0:
            raise ValueError("p_band must be positive")
        self._lo = np.asarray(C.M_DOT_MIN)
        self._hi = np.asarray(C.M_DOT_MAX)

    def reset(self, spec: Any = None) -> None:  # stateless; part of the controller interface
        return None

    def setpoint(self, hour: float, weekday: bool) -> float:
        occ = bool(weekday) and self.occupied_hours[0] <= hour < self.occupied_hours[1]
        return self.occupied_setpoint if occ else self.unoccupied_setpoint

    def __call__(self, obs: dict) -> np.ndarray:
        T = np.asarray(obs["T"], dtype=np.float64)
        sp = self.setpoint(float(obs["hour"]), bool(obs["weekday"]))
        frac = np.clip((T - (sp - 0.5 * self.p_band)) / self.p_band, 0.0, 1.0)
        m = self._lo + (self._hi - self._lo) * frac
        return np.concatenate([m, [self.T_da]])
