"""What every ROM fit of a dataset shares: the training month, the validation days, the free-run
target and the scores (PROBLEM.md §2).

A ROM is fitted on July (:data:`TRAIN_MONTH`) and scored on Aug 1–10 (:data:`VALIDATION_DAYS`),
which no fit sees: 24-hour free runs from the measured midnight state, all zones together,
driven by the measured actions and gains (:func:`score`); target ≤ 0.5 K per zone
(:data:`FREE_RUN_TARGET_K`). Used by :mod:`.generate` (the shipped ROM), :mod:`.ensemble`
(its members) and :mod:`.selection` (the closed-loop choice).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..building import constants as C
from ..building.rom_lagged import max_spectral_radius, spectral_radius
from ..building.sysid import Signals, free_run_rmse, one_step_rmse
from ..data.dataset import BuildingDataset, day_index

TRAIN_MONTH = 7
VALIDATION_DAYS = [(8, d) for d in range(1, 11)]
#: free-run RMSE target per zone on the validation days (excitation run) [K]
FREE_RUN_TARGET_K = 0.5


def day_rows(df, days: list[tuple[int, int]]) -> list[int]:
    """First rows of those ``(month, day)`` of ``days`` that the trace ``df`` holds (in order)."""
    di = day_index(df)
    return [di[d] for d in days if d in di]


def train_rows(df, lags: int = 1) -> np.ndarray:
    """The trace's :data:`TRAIN_MONTH` rows that have ``lags`` rows of history before them (the
    least-squares rows of an ARX of ``max(n_a, n_b) = lags``)."""
    rows = np.flatnonzero(df["month"].to_numpy() == TRAIN_MONTH)
    return rows[rows >= lags]


def train_days(df) -> list[tuple[int, int]]:
    """The ``(month, day)`` of the trace's :data:`TRAIN_MONTH` days, in calendar order."""
    return [(m, d) for (m, d) in day_index(df) if m == TRAIN_MONTH]


def score(params, ds: BuildingDataset) -> tuple[dict[str, Any], dict[int, np.ndarray]]:
    """Fit quality on Aug 1–10: one-step and 24-h free-run RMSE per zone on the excitation
    run, and the free-run RMSE on the baseline run (the rule-based operating regime).
    Returns ``(metrics, {start row: excitation free-run prediction (288, 5)})``."""
    sig, bsig = Signals.from_trace(ds.excitation), Signals.from_trace(ds.baseline)
    val_starts = day_rows(ds.excitation, VALIDATION_DAYS)
    if not val_starts:
        raise ValueError(f"dataset has none of the validation days {VALIDATION_DAYS}")
    val_rows = np.concatenate([np.arange(r, r + C.STEPS_PER_DAY) for r in val_starts])
    fr, preds = free_run_rmse(params, sig, val_starts)
    fr_base, _ = free_run_rmse(params, bsig, day_rows(ds.baseline, VALIDATION_DAYS))
    metrics = {
        "validation_days": [f"{m:02d}-{d:02d}" for m, d in VALIDATION_DAYS],
        "one_step_rmse_K": one_step_rmse(params, sig, val_rows).tolist(),
        "free_run_24h_rmse_K": fr.tolist(),
        "free_run_24h_rmse_baseline_run_K": fr_base.tolist(),
    }
    return metrics, preds


def stability(params) -> dict[str, float]:
    """``max |a_i|`` and the spectral radius of the state matrix (any order: the companion matrix)
    at the minimum and maximum supply flows (all < 1 for a ROM that settles)."""
    lo, hi = np.asarray(C.M_DOT_MIN, dtype=float), np.asarray(C.M_DOT_MAX, dtype=float)
    return {
        "max_abs_a": float(np.max(np.abs(params.a))),
        "spectral_radius_min_flow": spectral_radius(params, lo),
        "spectral_radius_max_flow": spectral_radius(params, hi),
    }


__all__ = [
    "FREE_RUN_TARGET_K",
    "TRAIN_MONTH",
    "VALIDATION_DAYS",
    "day_rows",
    "max_spectral_radius",
    "score",
    "stability",
    "train_days",
    "train_rows",
]
