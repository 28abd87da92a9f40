"""Model predictive controllers on the ARX ROM (PROBLEM.md §5, paper §III-B), in Pyomo.

Modules: :mod:`.forecast` (the day's forecast in each mode and the up-front checks),
:mod:`.disturbance` (the offset-free MPC's disturbance estimate), :mod:`.mpc_model` (the
Pyomo model), :mod:`.mpc_solver` (IPOPT / ripopt runners), :mod:`.mpc_controller`
(:class:`MPCController`). This module re-exports their public names.

The controllers share one class, :class:`MPCController`:

* **MPC-ROM** (``linearized=False``): a receding-horizon NLP on the *exact* first-order
  ARX ROM, with its bilinear ``ṁ·T`` and ``ṁ·T^da`` terms;
* **MPC-LIN** (``linearized=True``): the same problem with the dynamics replaced, at every
  control step, by their first-order Taylor expansion around the previously planned
  trajectory (the paper's MPC-LIN): the expansion point of step ``k`` is the previous
  plan's action for that step (shifted by one step; the last step repeats the fallback
  controller's action) and the zone temperatures that action sequence gives from the
  measured state; at the first step of a day, the rule-based rollout. The bilinear term
  ``ṁ (T - T^da)`` becomes ``(T̄ - T̄^da) ṁ + ṁ̄ (T - T^da) - ṁ̄ (T̄ - T̄^da)``; power and cost
  stay exact. One solve per step (no inner sequential-linearization loop).
* **MPC-ROM-OF** (``offset_free=True``): MPC-ROM with the standard integrating disturbance
  of offset-free MPC — per zone, the one-step prediction error of the last measured
  temperatures, filtered with the gain ``L`` (``d ← (1 - L) d + L e``, default L = 0.5), held
  constant over the horizon as an additive term ``+ d`` of every predicted step (a data
  variable of the Pyomo model, so the model is still built once); reset to 0 every episode
  (:mod:`.disturbance`). On the ROM itself ``e = 0``, so it is MPC-ROM there.

By default they receive perfect forecasts of ``T_out``, ``Q_solar``, ``Q_int`` and ``P̄``
(the episode's :class:`~torchrl_bldg.data.dataset.ExogenousSeries` rows and
:func:`~torchrl_bldg.data.dr.p_bar_series`); ``forecast="persistence"`` (yesterday's values)
or ``"noisy"`` (perfect + a seeded AR(1) error) replace the first three (:mod:`.forecast`).

Problem solved at step ``t`` of the day (DESIGN.md time conventions), ``n = min(H, 288 - t)``
steps ``k = 0..n-1`` (absolute step ``t + k``, exogenous row ``r0 + t + k``)::

    min  Σ_k  w1_{t+k} κ1 Σ_i D_k^i + w2_{t+k} κ2 P_k Δt + w3_{t+k} κ3 e_k²
    s.t. T_{k+1} = F(T_k, ṁ_k, T^da_k, T_out, Q_solar, Q_int of row r0+t+k)   (exact or linearized)
         T_0 = measured zone temperatures
         P_k = a (T_out - T^da_k) Σṁ_k + b (Σṁ_k)³ + c
         action bounds (PROBLEM.md §3) as variable bounds

The episodic objective only counts steps of the current day, so the horizon is truncated
at step 288 (``min(H, 288 - t)``): near the end of the day the receding horizon shrinks.
``horizon=None`` is the *shrinking horizon* to the end of the day (the oracle bound).

Exact smooth reformulations of the non-smooth stage-cost pieces (with ``δ`` the distance
outside the comfort band of step ``t+k``, evaluated on ``T_{k+1}`` as in the env):

* discomfort ``max(δ, δ²)``: split ``δ = v + u`` with ``v ∈ [0, 1]`` and ``u ≥ 0``, constraints
  ``v + u ≥ T - T_high`` and ``v + u ≥ T_low - T`` (both linear), cost ``v + 2u + u²``. A
  unit of ``v`` costs 1, a unit of ``u`` at least 2, so at the optimum ``v = min(δ, 1)``,
  ``u = max(δ - 1, 0)`` and the cost is δ for δ ≤ 1 and ``1 + 2(δ-1) + (δ-1)² = δ²`` above:
  exactly ``max(δ, δ²)``, convex, with two linear rows per zone and step (equivalent to the
  epigraph ``s ≥ δ, s ≥ δ²`` but without nonlinear constraints or extra rows).
* DR violation ``max(0, P - P̄)²``: ``e ≥ P - P̄``, ``e ≥ 0``, cost ``e²``.

The Pyomo model is built once per controller (its structure does not depend on the day;
the first ``reset`` builds it); everything that changes between steps and episodes is a
fixed "data variable", and steps past the end of the day are frozen (:mod:`.mpc_model`).
The default solver is real IPOPT (``solver="auto"`` → ``"cyipopt"`` where installed, else
``"ripopt"``; the controller logs once which one it uses, ``controller.solver_name``). With
IPOPT the ASL problem is built once and each solve only updates numpy bounds and warm
starts (:mod:`.mpc_solver`). Each solve is warm-started from the shifted previous plan
(re-simulated on the ROM from the measured state so the initial point satisfies the
dynamics) and, with IPOPT, the shifted multipliers of the previous solve — unless that start
is far from what the previous solve predicted (a mismatched plant, a new disturbance estimate):
then IPOPT starts cold with the adaptive barrier update, as it does once more after an attempt
stopped by its iteration cap (:mod:`.mpc_solver`). A failed,
non-converged or non-finite solve never raises: the controller falls back to the shifted
previous plan, else to the rule-based action, and counts/logs the event
(``fallback_count``, ``fallback_log``); the next solve starts from the failed solve's last
iterate, and after repeated failures solves are retried with an exponential back-off
(1, 2, 4, … ≤ ``max_backoff`` steps) so a struggling solver cannot stall an evaluation.
Forecasts and the initial state are checked once per day, up front
(:func:`~.forecast.check_forecast`): a non-finite or implausible series is one
:class:`~.forecast.ForecastError` naming the series and steps, not a failed solve per step.

EnergyPlus co-simulation: ``reset(None)`` is enough — the day (and no DR event) is taken
from ``obs["month"]``/``obs["day"]``; ``obs["warmup"]`` steps get the rule-based action
without planning; a day missing from the exogenous series falls back (counted).

Plan safeguard (MPC-ROM only, on by default): the new plan is kept only if its cost on the
exact ROM is not worse than that of the warm-start candidate (the shifted previous plan,
completed by the rule-based controller; at the first step, the rule-based rollout). On
the exact model with the shrinking horizon this makes the closed-loop cost ≤ the cost
predicted at ``t = 0`` ≤ the rule-based controller's cost. MPC-LIN does not get it (it has
only approximate model knowledge).
"""

from __future__ import annotations

from ..building.costs import hvac_power_np, stage_costs_np
from ..building.rom import RomNumpy
from .disturbance import DisturbanceEstimator
from .forecast import (
    FORECAST_MODES,
    PLAUSIBLE,
    EpisodeArrays,
    Forecaster,
    ForecastError,
    ForecastNoise,
    check_forecast,
    check_zone_temperatures,
)
from .mpc_controller import FallbackEvent, MPCController
from .mpc_model import DATA_VARS, ModelHandles, ProblemData, build_mpc_model
from .mpc_solver import (
    DEFAULT_SOLVER_OPTIONS,
    LIN_WARM_DUALS,
    SOLVERS,
    WARM_START_OPTIONS,
    PyomoSolver,
    SolveError,
    SolveInfo,
    default_solver,
    describe_solver,
    solver_available,
)

__all__ = [
    "DATA_VARS",
    "DEFAULT_SOLVER_OPTIONS",
    "FORECAST_MODES",
    "LIN_WARM_DUALS",
    "PLAUSIBLE",
    "SOLVERS",
    "WARM_START_OPTIONS",
    "DisturbanceEstimator",
    "EpisodeArrays",
    "FallbackEvent",
    "ForecastError",
    "ForecastNoise",
    "Forecaster",
    "MPCController",
    "ModelHandles",
    "ProblemData",
    "PyomoSolver",
    "RomNumpy",
    "SolveError",
    "SolveInfo",
    "build_mpc_model",
    "check_forecast",
    "check_zone_temperatures",
    "default_solver",
    "describe_solver",
    "hvac_power_np",
    "solver_available",
    "stage_costs_np",
]
