"""Classical controllers: the rule-based baseline and the MPC baselines (Pyomo lives here only).

``from torchrl_bldg.control import MPCController, solver_available, default_solver`` — the
MPC names are loaded lazily (Pyomo is imported on first use, not by ``import
torchrl_bldg.control``); the forecast modes (``Forecaster``, ``ForecastNoise``,
``FORECAST_MODES``) and ``DisturbanceEstimator`` need no Pyomo.
"""

from __future__ import annotations

from typing import Any

from .rule_based import RuleBasedController

_LIGHT_NAMES = {
    "FORECAST_MODES": "forecast",
    "Forecaster": "forecast",
    "ForecastNoise": "forecast",
    "DisturbanceEstimator": "disturbance",
}
_MPC_NAMES = (
    "EpisodeArrays",
    "FallbackEvent",
    "ForecastError",
    "MPCController",
    "PyomoSolver",
    "SolveError",
    "SolveInfo",
    "build_mpc_model",
    "check_forecast",
    "default_solver",
    "describe_solver",
    "solver_available",
)

__all__ = ["RuleBasedController", *_LIGHT_NAMES, *_MPC_NAMES]


def __getattr__(name: str) -> Any:
    if name in _LIGHT_NAMES:
        import importlib

        return getattr(importlib.import_module(f".{_LIGHT_NAMES[name]}", __name__), name)
    if name in _MPC_NAMES:
        from . import mpc

        return getattr(mpc, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
