"""Excitation controller for system identification (PROBLEM.md §2).

A randomized feedback design: each zone runs a proportional airflow loop whose setpoint
(uniform in ``setpoints``), proportional band (0.5–4 K) and an additive flow dither are
re-drawn independently after random hold times (log-uniform between ``min_hold`` and
``max_hold`` steps, i.e. 10 minutes to 8 hours); T_da is held at uniform random levels on
[10, 16] °C. The flows therefore sweep the whole action range while the zones stay in the
operating region (≈ 18–27 °C) a real building sees — a purely open-loop random design
(tried first) identified a ROM that free-ran well on its own validation days but missed
the rule-based operating regime by ≈ 1 K. Seeded and deterministic.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..building import constants as C


class ExcitationController:
    """Random-setpoint P control with random T_da and flow dither; obs dict → (6,) action."""

    def __init__(
        self,
        seed: int = 0,
        setpoints: tuple[float, float] = (21.5, 27.5),
        p_band: tuple[float, float] = (0.5, 4.0),
        dither: float = 0.3,
        min_hold: int = 2,
        max_hold: int = 96,
    ) -> None:
        self.seed = seed
        self.setpoints, self.p_band, self.dither = setpoints, p_band, dither
        self.min_hold, self.max_hold = min_hold, max_hold
        self.lo = np.asarray(C.ACTION_LOW)
        self.hi = np.asarray(C.ACTION_HIGH)
        self.reset()

    def reset(self, spec: Any = None) -> None:
        self.rng = np.random.default_rng(self.seed)
        n = C.N_ZONES
        self.sp = np.zeros(n)
        self.band = np.ones(n)
        self.offset = np.zeros(n)
        self.T_da = 0.5 * (C.T_DA_MIN + C.T_DA_MAX)
        # hold counters: n setpoint/band, n dither, 1 T_da
        self.left = np.zeros(2 * n + 1, dtype=int)

    def _hold(self) -> int:
        return int(np.exp(self.rng.uniform(np.log(self.min_hold), np.log(self.max_hold)))) + 1

    def __call__(self, obs: dict) -> np.ndarray:
        n = C.N_ZONES
        for j in range(2 * n + 1):
            if self.left[j] <= 0:
                self.left[j] = self._hold()
                if j < n:
                    self.sp[j] = self.rng.uniform(*self.setpoints)
                    self.band[j] = self.rng.uniform(*self.p_band)
                elif j < 2 * n:
                    self.offset[j - n] = self.rng.uniform(-1.0, 1.0) * self.dither
                else:
                    self.T_da = self.rng.uniform(C.T_DA_MIN, C.T_DA_MAX)
            self.left[j] -= 1
        T = np.asarray(obs["T"], dtype=np.float64)
        frac = np.clip((T - self.sp) / self.band + 0.5 + self.offset, 0.0, 1.0)
        m = self.lo[:n] + (self.hi[:n] - self.lo[:n]) * frac
        return np.concatenate([m, [self.T_da]])
