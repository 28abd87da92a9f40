"""Model predictive controllers on the ARX ROM (SPEC §5, paper §III-B), in Pyomo.

Two controllers share one class, :class:`MPCController`:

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

Both receive perfect forecasts of ``T_out``, ``Q_solar``, ``Q_int`` and ``P̄`` (the
episode's :class:`~torchrl_bldg.data.dataset.ExogenousSeries` rows and
:func:`~torchrl_bldg.data.dr.p_bar_series`).

Problem solved at step ``t`` of the day (DESIGN.md time conventions), ``n = min(H, 288 - t)``
steps ``k = 0..n-1`` (absolute step ``t + k``, exogenous row ``r0 + t + k``)::

    min  Σ_k  w1_{t+k} κ1 Σ_i D_k^i + w2_{t+k} κ2 P_k Δt + w3_{t+k} κ3 e_k²
    s.t. T_{k+1} = F(T_k, ṁ_k, T^da_k, T_out, Q_solar, Q_int of row r0+t+k)   (exact or linearized)
         T_0 = measured zone temperatures
         P_k = a (T_out - T^da_k) Σṁ_k + b (Σṁ_k)³ + c
         action bounds (SPEC §3) as variable bounds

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
the first ``reset`` builds it), with mutable parameters for everything that changes between
steps and episodes; steps past the end of the day are deactivated and their variables
fixed. Each solve is warm-started from the shifted previous plan (re-simulated on the ROM
from the measured state so the initial point satisfies the dynamics); with IPOPT
(``solver="cyipopt"``) the shifted multipliers of the previous solve are passed too. The
NL file goes through Pyomo's persistent APPSI writer, which only refreshes changed values
(see :class:`PyomoSolver`). A failed, non-converged or non-finite solve never raises: the
controller falls back to the shifted previous plan, else to the rule-based action, and
counts/logs the event (``fallback_count``, ``fallback_log``); the next solve starts from the
failed solve's last iterate, and after repeated failures solves are retried with an
exponential back-off (1, 2, 4, … ≤ ``max_backoff`` steps) so a struggling solver cannot
stall an evaluation.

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

import functools
import logging
import math
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import pyomo.environ as pyo
from pyomo.opt import SolverStatus, TerminationCondition

from ..building import constants as C
from ..building.rom import ARXParams
from ..building.rule_based import RuleBasedController
from ..data.dataset import ExogenousSeries
from ..data.dr import EpisodeSpec, dr_mask_series, p_bar_series

logger = logging.getLogger(__name__)

SOLVERS: tuple[str, ...] = ("ripopt", "cyipopt", "ipopt")
#: default options per solver (IPOPT option names; ripopt accepts the same)
#: (IPOPT's adaptive barrier update halves its iteration count on these warm-started
#: problems; ripopt's default is adaptive already)
DEFAULT_SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "ripopt": {"tol": 1e-6, "max_iter": 500, "print_level": 0},
    "cyipopt": {"tol": 1e-6, "max_iter": 500, "print_level": 0, "mu_strategy": "adaptive"},
    "ipopt": {"tol": 1e-6, "max_iter": 500, "print_level": 0, "mu_strategy": "adaptive"},
}
#: IPOPT options added when a solve is warm-started with the shifted previous multipliers
WARM_START_OPTIONS: dict[str, Any] = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-4,
    "warm_start_bound_push": 1e-6,
    "warm_start_bound_frac": 1e-6,
    "warm_start_slack_bound_push": 1e-6,
    "warm_start_slack_bound_frac": 1e-6,
    "warm_start_mult_bound_push": 1e-6,
}
_OK_TERMINATIONS = (TerminationCondition.optimal, TerminationCondition.locallyOptimal)
_ACTION_LOW = np.asarray(C.ACTION_LOW, dtype=np.float64)
_ACTION_HIGH = np.asarray(C.ACTION_HIGH, dtype=np.float64)


# ============================================================================ episode data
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
    ) -> "EpisodeArrays":
        """Rows ``r0 .. r0+287`` of the day of ``spec`` with its DR event."""
        n = C.STEPS_PER_DAY
        key = (int(spec.month), int(spec.day))
        if key not in exogenous.days or exogenous.days[key] + n > exogenous.T_out.shape[0]:
            raise KeyError(f"no forecast for day {key[0]:02d}-{key[1]:02d} in the exogenous series")
        r0 = exogenous.days[key]  # (no previous-day history needed, unlike the RL observation)
        sl = slice(r0, r0 + n)
        f = lambda x: x[sl].detach().cpu().numpy().astype(np.float64)  # noqa: E731
        hour = f(exogenous.hour)
        weekday = exogenous.weekday[sl].cpu().numpy().astype(bool)
        occ = weekday & (hour >= occupied_hours[0]) & (hour < occupied_hours[1])
        T_low = np.where(occ, C.COMFORT_OCCUPIED[0], C.COMFORT_UNOCCUPIED[0])
        T_high = np.where(occ, C.COMFORT_OCCUPIED[1], C.COMFORT_UNOCCUPIED[1])
        dr = dr_mask_series(spec.dr, n)
        weights = np.where(dr[:, None], np.asarray(C.W_DR), np.asarray(C.W_NORMAL))
        return cls(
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


# ============================================================================ numpy ROM/cost
class RomNumpy:
    """Fast numpy rollout of the first-order ROM (same formula as ``arx_step_numpy``).

    Matrices are taken once from :meth:`ARXParams.first_order` so a 288-step rollout costs
    about a millisecond (used for warm starts, the plan safeguard and tests).
    """

    def __init__(self, params: ARXParams) -> None:
        self.p = params.first_order()
        self.c_p = float(params.c_p)
        self.A = np.diag(self.p["a"]) + self.p["coupling"]  # (5, 5) T-coefficients

    def step(self, T: np.ndarray, m_dot: np.ndarray, T_da: float, T_out: float, Q_solar: np.ndarray, Q_int: np.ndarray) -> np.ndarray:
        """``T_next (5,)`` [°C] from ``T (5,)``, ``m_dot (5,)`` [kg/s], scalars T_da, T_out [°C], gains (5,) [kW]."""
        p = self.p
        return (
            self.A @ T
            + p["b_out"] * T_out
            + p["b_hvac"] * self.c_p * m_dot * (T - T_da)
            + p["b_solar"] * Q_solar
            + p["b_int"] * Q_int
            + p["offset"]
        )

    def rollout(self, T0: np.ndarray, actions: np.ndarray, T_out: np.ndarray, Q_solar: np.ndarray, Q_int: np.ndarray) -> np.ndarray:
        """States ``(n+1, 5)`` [°C] under ``actions (n, 6)`` with exogenous ``(n,)``, ``(n, 5)``."""
        n = actions.shape[0]
        T = np.empty((n + 1, T0.shape[0]))
        T[0] = T0
        for k in range(n):
            T[k + 1] = self.step(T[k], actions[k, :5], actions[k, 5], T_out[k], Q_solar[k], Q_int[k])
        return T

    def jacobian(self, T: np.ndarray, m_dot: np.ndarray, T_da: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Partial derivatives of ``F`` at a point: ``(∂F/∂T (5,5), ∂F/∂ṁ (5,5), ∂F/∂T_da (5,))``."""
        bh = self.p["b_hvac"] * self.c_p
        dT = self.A + np.diag(bh * m_dot)
        dm = np.diag(bh * (T - T_da))
        dda = -bh * m_dot
        return dT, dm, dda


def hvac_power_np(m_dot: np.ndarray, T_da: np.ndarray, T_out: np.ndarray) -> np.ndarray:
    """``P = a (T_out - T_da) Σṁ + b (Σṁ)³ + c`` [kW]; ``m_dot (..., 5)``, others ``(...)``."""
    s = m_dot.sum(-1)
    return C.POWER_A * (T_out - T_da) * s + C.POWER_B * s**3 + C.POWER_C


def stage_costs_np(
    T_next: np.ndarray, actions: np.ndarray, T_out: np.ndarray, T_low: np.ndarray, T_high: np.ndarray, weights: np.ndarray, P_bar: np.ndarray
) -> np.ndarray:
    """Per-step stage cost ``(n,)`` of DESIGN.md (numpy float64 mirror of ``building.costs``).

    Args:
        T_next: ``(n, 5)`` zone temperatures at the end of each step [°C].
        actions: ``(n, 6)`` physical actions; T_out, T_low, T_high, P_bar ``(n,)``; weights ``(n, 3)``.
    """
    dev = np.maximum(T_next - T_high[:, None], 0.0) + np.maximum(T_low[:, None] - T_next, 0.0)
    disc = np.maximum(dev, dev * dev).sum(-1)
    P = hvac_power_np(actions[:, :5], actions[:, 5], T_out)
    E = P * C.DT_HOURS
    V = np.maximum(P - P_bar, 0.0) ** 2
    k1, k2, k3 = C.KAPPA
    return weights[:, 0] * k1 * disc + weights[:, 1] * k2 * E + weights[:, 2] * k3 * V


# ============================================================================ Pyomo model
def build_mpc_model(params: ARXParams, n_steps: int, linearized: bool = False) -> pyo.ConcreteModel:
    """The MPC NLP over ``n_steps`` steps with mutable parameters (see module docstring).

    Mutable parameters (set before each solve): ``T0[i]`` initial temperatures [°C];
    per step ``k``: ``T_out[k]``, ``Q_solar[k,i]``, ``Q_int[k,i]``, ``T_low[k]``, ``T_high[k]``,
    ``w1[k]``, ``w2[k]``, ``w3[k]``, ``P_bar[k]``; for ``linearized`` the expansion point
    ``m_bar[k,i]``, ``T_da_bar[k]``, ``T_bar[k,i]`` (state at the start of step k).
    Variables: ``m_dot[k,i]``, ``T_da[k]`` (action bounds), ``T[k,i]`` for ``k = 1..n``
    (state at the end of step k-1), slacks ``v[k,i]`` ∈ [0, 1], ``u[k,i]``, ``e[k]`` ≥ 0, power ``P[k]``.
    Objective ``obj`` = predicted cost of the plan (same function as the env's stage cost).
    """
    p = params.first_order()
    nz = params.n_zones
    cp = float(params.c_p)
    m = pyo.ConcreteModel(name="mpc_lin" if linearized else "mpc_rom")
    m.K = pyo.RangeSet(0, n_steps - 1)
    m.K1 = pyo.RangeSet(1, n_steps)
    m.Z = pyo.RangeSet(0, nz - 1)
    mp = dict(mutable=True)
    m.T0 = pyo.Param(m.Z, initialize=24.0, **mp)
    m.T_out = pyo.Param(m.K, initialize=25.0, **mp)
    m.Q_solar = pyo.Param(m.K, m.Z, initialize=0.0, **mp)
    m.Q_int = pyo.Param(m.K, m.Z, initialize=0.0, **mp)
    m.T_low = pyo.Param(m.K, initialize=C.COMFORT_UNOCCUPIED[0], **mp)
    m.T_high = pyo.Param(m.K, initialize=C.COMFORT_UNOCCUPIED[1], **mp)
    m.w1 = pyo.Param(m.K, initialize=C.W_NORMAL[0], **mp)
    m.w2 = pyo.Param(m.K, initialize=C.W_NORMAL[1], **mp)
    m.w3 = pyo.Param(m.K, initialize=C.W_NORMAL[2], **mp)
    m.P_bar = pyo.Param(m.K, initialize=C.P_BAR_NORMAL, **mp)

    lo, hi = C.M_DOT_MIN, C.M_DOT_MAX
    m.m_dot = pyo.Var(m.K, m.Z, bounds=lambda _, k, i: (lo[i], hi[i]), initialize=lambda _, k, i: lo[i])
    m.T_da = pyo.Var(m.K, bounds=(C.T_DA_MIN, C.T_DA_MAX), initialize=13.0)
    m.T = pyo.Var(m.K1, m.Z, initialize=24.0)
    m.v = pyo.Var(m.K, m.Z, bounds=(0.0, 1.0), initialize=0.0)
    m.u = pyo.Var(m.K, m.Z, bounds=(0.0, None), initialize=0.0)
    m.e = pyo.Var(m.K, bounds=(0.0, None), initialize=0.0)

    def T_start(k: int, i: int):
        return m.T0[i] if k == 0 else m.T[k, i]

    if linearized:
        m.m_bar = pyo.Param(m.K, m.Z, initialize=1.0, **mp)
        m.T_da_bar = pyo.Param(m.K, initialize=13.0, **mp)
        m.T_bar = pyo.Param(m.K, m.Z, initialize=24.0, **mp)

        def hvac(k: int, i: int):
            # first-order Taylor expansion of ṁ (T - T_da) around (m̄, T̄, T̄_da)
            dT = m.T_bar[k, i] - m.T_da_bar[k]
            return dT * m.m_dot[k, i] + m.m_bar[k, i] * (T_start(k, i) - m.T_da[k]) - m.m_bar[k, i] * dT
    else:

        def hvac(k: int, i: int):
            return m.m_dot[k, i] * (T_start(k, i) - m.T_da[k])

    def rhs_rule(_, k, i):
        coupled = sum(p["coupling"][i, l] * T_start(k, l) for l in range(nz) if l != i and p["coupling"][i, l] != 0.0)
        return (
            p["a"][i] * T_start(k, i)
            + p["b_out"][i] * m.T_out[k]
            + p["b_hvac"][i] * cp * hvac(k, i)
            + p["b_solar"][i] * m.Q_solar[k, i]
            + p["b_int"][i] * m.Q_int[k, i]
            + coupled
            + p["offset"][i]
        )

    #: F[k, i]: the (exact or linearized) ROM's prediction of zone i at the end of step k
    m.F = pyo.Expression(m.K, m.Z, rule=rhs_rule)
    m.dyn = pyo.Constraint(m.K, m.Z, rule=lambda _, k, i: m.T[k + 1, i] == m.F[k, i])
    # distance outside the band δ = v + u (v ∈ [0, 1] the linear part, u ≥ 0 the part beyond 1 K)
    m.dev_hi = pyo.Constraint(m.K, m.Z, rule=lambda _, k, i: m.v[k, i] + m.u[k, i] >= m.T[k + 1, i] - m.T_high[k])
    m.dev_lo = pyo.Constraint(m.K, m.Z, rule=lambda _, k, i: m.v[k, i] + m.u[k, i] >= m.T_low[k] - m.T[k + 1, i])

    # power as a variable with its own (small) nonlinear equality: keeps the objective
    # separable and quadratic, so Hessian evaluations stay cheap
    m.P = pyo.Var(m.K, initialize=C.POWER_C)

    def power(_, k):
        s = sum(m.m_dot[k, i] for i in m.Z)
        return m.P[k] == C.POWER_A * (m.T_out[k] - m.T_da[k]) * s + C.POWER_B * s**3 + C.POWER_C

    m.power = pyo.Constraint(m.K, rule=power)
    m.viol = pyo.Constraint(m.K, rule=lambda _, k: m.e[k] >= m.P[k] - m.P_bar[k])
    k1, k2, k3 = C.KAPPA

    def stage(_, k):
        disc = sum(m.v[k, i] + 2.0 * m.u[k, i] + m.u[k, i] ** 2 for i in m.Z)
        return m.w1[k] * k1 * disc + m.w2[k] * k2 * C.DT_HOURS * m.P[k] + m.w3[k] * k3 * m.e[k] ** 2

    m.stage_cost = pyo.Expression(m.K, rule=stage)
    m.obj = pyo.Objective(expr=sum(m.stage_cost[k] for k in m.K), sense=pyo.minimize)
    m._n_steps = n_steps
    return m


class _StepHandles:
    """Per-step lists of Pyomo component data, so parameter updates avoid index lookups."""

    def __init__(self, m: pyo.ConcreteModel, linearized: bool) -> None:
        n = m._n_steps
        Z = list(m.Z)
        self.T0 = [m.T0[i] for i in Z]
        self.T_out = [m.T_out[k] for k in range(n)]
        self.Q_solar = [[m.Q_solar[k, i] for i in Z] for k in range(n)]
        self.Q_int = [[m.Q_int[k, i] for i in Z] for k in range(n)]
        self.T_low = [m.T_low[k] for k in range(n)]
        self.T_high = [m.T_high[k] for k in range(n)]
        self.w = [[m.w1[k], m.w2[k], m.w3[k]] for k in range(n)]
        self.P_bar = [m.P_bar[k] for k in range(n)]
        self.m_dot = [[m.m_dot[k, i] for i in Z] for k in range(n)]
        self.T_da = [m.T_da[k] for k in range(n)]
        self.T = [[m.T[k + 1, i] for i in Z] for k in range(n)]  # T[k] = end of step k
        self.v = [[m.v[k, i] for i in Z] for k in range(n)]
        self.u = [[m.u[k, i] for i in Z] for k in range(n)]
        self.e = [m.e[k] for k in range(n)]
        self.P = [m.P[k] for k in range(n)]
        self.cons = [
            [m.dyn[k, i] for i in Z] + [m.dev_hi[k, i] for i in Z] + [m.dev_lo[k, i] for i in Z] + [m.viol[k], m.power[k]]
            for k in range(n)
        ]
        if linearized:
            self.m_bar = [[m.m_bar[k, i] for i in Z] for k in range(n)]
            self.T_da_bar = [m.T_da_bar[k] for k in range(n)]
            self.T_bar = [[m.T_bar[k, i] for i in Z] for k in range(n)]

    def step_vars(self, k: int) -> list:
        return self.m_dot[k] + [self.T_da[k]] + self.T[k] + self.v[k] + self.u[k] + [self.e[k], self.P[k]]


# ============================================================================ solvers
class SolveError(RuntimeError):
    """A solve that did not return a usable (converged, finite) solution."""


def solver_available(name: str) -> bool:
    """Whether solver ``name`` (one of :data:`SOLVERS`) can run here."""
    try:
        if name == "ripopt":
            return _ripopt_executable() is not None
        if name == "ipopt":
            return shutil.which("ipopt") is not None
        if name == "cyipopt":
            from pyomo.contrib.pynumero.asl import AmplInterface

            import cyipopt  # noqa: F401

            return bool(AmplInterface.available())
    except Exception:
        return False
    raise ValueError(f"unknown solver {name!r}; choose from {SOLVERS}")


def _ripopt_executable() -> str | None:
    try:
        from pyomo_ripopt.ripopt_solver import _bundled_binary
    except ImportError:  # pragma: no cover - pyomo-ripopt is a dependency
        return shutil.which("ripopt")
    return _bundled_binary() or shutil.which("ripopt")


def _appsi_available() -> bool:
    try:
        from pyomo.contrib.appsi.cmodel import cmodel_available

        return bool(cmodel_available)
    except Exception:
        return False


@dataclass
class SolveInfo:
    """Outcome of one solve: objective, solver code/message, wall times [s]."""

    objective: float
    code: int
    message: str
    write_time: float
    solve_time: float
    iterations: int = -1


class PyomoSolver:
    """One NLP solver for an MPC model: ``solve(model) -> SolveInfo`` or :class:`SolveError`.

    Solvers: ``"ripopt"`` (default; the bundled binary of PyPI ``pyomo-ripopt``),
    ``"cyipopt"`` (real IPOPT in-process through PyNumero; see ``ci/install_ipopt.sh``),
    ``"ipopt"`` (an ``ipopt`` executable on PATH), ``"auto"`` (cyipopt when installed, else
    ripopt). On these problems IPOPT needs 3–10× fewer iterations than ripopt 0.8.2 in DR
    periods (ripopt: 80–250 iterations there), so prefer it for long evaluations.

    Interfaces:
        ``"persistent"`` (default when Pyomo's compiled APPSI extension is present): the
            model is handed once to APPSI's persistent NL writer, which afterwards only
            refreshes changed parameter values, fixings and activity (≈10 ms per write
            instead of ≈100 ms for a fresh NL file); the NL file then goes to the ripopt /
            ipopt executable (AMPL protocol) or to IPOPT via PyNumero's ``AmplNLP`` +
            ``cyipopt``.
        ``"factory"``: Pyomo's standard ``SolverFactory(name).solve`` (fresh NL file every
            solve); used to cross-check the persistent path.

    A solve counts as successful only if the solver reports a converged (locally)
    optimal point (AMPL solve code 0–99; IPOPT status 0/1) with a finite objective; the
    solution is loaded into the model only then.
    """

    def __init__(
        self,
        name: str = "ripopt",
        options: dict[str, Any] | None = None,
        interface: str | None = None,
        time_limit: float | None = None,
    ) -> None:
        if name == "auto":
            name = "cyipopt" if solver_available("cyipopt") else "ripopt"
        if name not in SOLVERS:
            raise ValueError(f"unknown solver {name!r}; choose from {SOLVERS} or 'auto'")
        if interface is None:
            interface = "persistent" if _appsi_available() else "factory"
        if interface not in ("persistent", "factory"):
            raise ValueError(f"interface must be 'persistent' or 'factory', got {interface!r}")
        if interface == "persistent" and not _appsi_available():
            raise RuntimeError("the persistent interface needs Pyomo's compiled APPSI extension")
        self.name = name
        self.interface = interface
        self.options = {**DEFAULT_SOLVER_OPTIONS[name], **(options or {})}
        self.time_limit = time_limit
        self._writer = None
        self._writer_model = None
        self._tmpdir: str | None = None
        self._factory = None
        self._last_duals: tuple | None = None
        self._shift_cache: tuple | None = None
        #: primal values (by ``id(var)``) of the last *failed* solve's final iterate, if any
        self.last_iterate: dict[int, float] | None = None
        self.warm_duals = True
        self.last_info: SolveInfo | None = None

    def __del__(self) -> None:
        if getattr(self, "_tmpdir", None) is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __getstate__(self) -> dict:  # picklable before use (parallel evaluation)
        st = dict(self.__dict__)
        st.update(_writer=None, _writer_model=None, _tmpdir=None, _factory=None, _last_duals=None, _shift_cache=None, last_iterate=None)
        return st

    def available(self) -> bool:
        return solver_available(self.name)

    def _opts(self) -> dict[str, Any]:
        o = dict(self.options)
        if self.time_limit is not None:
            o["max_wall_time"] = float(self.time_limit)  # IPOPT >= 3.14 and ripopt
        return o

    # ------------------------------------------------------------------ persistent path
    def _write(self, model: pyo.ConcreteModel) -> str:
        from pyomo.contrib.appsi.writers import NLWriter

        if self._tmpdir is None:
            self._tmpdir = tempfile.mkdtemp(prefix="mpc_nl_")
        if self._writer is None or self._writer_model is not model:
            self._writer = NLWriter()
            self._writer.config.symbolic_solver_labels = False
            self._writer_model = model
        path = os.path.join(self._tmpdir, "mpc.nl")
        self._writer.write(model, path)
        return path

    def _run_executable(self, nl: str) -> tuple[list[float], int, str]:
        from pyomo.contrib.solver.solvers.asl_sol_reader import parse_asl_sol_file

        exe = _ripopt_executable() if self.name == "ripopt" else shutil.which("ipopt")
        if exe is None:
            raise SolveError(f"{self.name} executable not found")
        sol = nl[:-3] + ".sol"
        if os.path.exists(sol):
            os.remove(sol)
        cmd = [exe, nl, "-AMPL"] + [f"{k}={v}" for k, v in self._opts().items()]
        timeout = None if self.time_limit is None else 2.0 * self.time_limit + 10.0
        try:
            out = subprocess.run(cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, timeout=timeout, check=False, text=True).stdout
        except subprocess.TimeoutExpired as e:
            raise SolveError(f"{self.name}: killed after {timeout} s") from e
        if not os.path.exists(sol):
            raise SolveError(f"{self.name}: no .sol file written")
        with open(sol) as f:
            data = parse_asl_sol_file(f)
        msg = (data.message or "").strip()
        it = re.search(r"after (\d+) iterations", out or "")
        if it:
            msg += f" after {it.group(1)} iterations"
        return list(data.primals or []), int(data.solve_code if data.solve_code is not None else -1), msg

    def _run_cyipopt(self, nl: str, shift: Callable[[Any], Any] | None, key: Any) -> tuple[list[float], int, str]:
        import cyipopt  # noqa: F401
        from pyomo.contrib.pynumero.interfaces.ampl_nlp import AmplNLP
        from pyomo.contrib.pynumero.interfaces.cyipopt_interface import CyIpoptNLP

        it = [0]

        def count(nlp_, alg_mod, iter_count, *rest) -> bool:  # 12-argument PyNumero callback
            it[0] = int(iter_count)
            return True

        nlp = AmplNLP(nl)
        prob = CyIpoptNLP(nlp, intermediate_callback=count)
        opts = {"sb": "yes", **self._opts()}
        duals = self._shifted_duals(shift, key, nlp.n_primals(), nlp.n_constraints()) if self.warm_duals else None
        if duals is not None:
            opts = {**WARM_START_OPTIONS, **opts}
        for k, v in opts.items():
            prob.add_option(k, v)
        try:
            if duals is None:
                x, info = prob.solve(nlp.init_primals())
            else:
                x, info = prob.solve(nlp.init_primals(), lagrange=duals[0], zl=duals[1], zu=duals[2])
        finally:
            prob.close()
        status = int(info["status"])
        # IPOPT: 0 = Solve_Succeeded, 1 = Solved_To_Acceptable_Level; map to AMPL codes
        code = 0 if status in (0, 1) else (200 if status == 2 else (400 if status in (-1, -4) else 500))
        msg = info["status_msg"]
        msg = (msg.decode() if isinstance(msg, bytes) else str(msg)) + f" after {it[0]} iterations"
        if 0 <= code <= 99:
            self._last_duals = (key, self._writer.get_ordered_vars(), self._writer.get_ordered_cons(),
                                np.asarray(info["mult_g"], float), np.asarray(info["mult_x_L"], float), np.asarray(info["mult_x_U"], float))
        else:
            self._last_duals = None
        return list(np.asarray(x, dtype=float)), code, msg

    def _shifted_duals(self, shift: Callable[[Any], Any] | None, key: Any, n: int, m: int) -> tuple[np.ndarray, ...] | None:
        """Multipliers of the previous solve moved one step earlier (``shift(new_component)
        -> previous component``), in this NL file's order; None when unavailable."""
        if shift is None or self._last_duals is None:
            return None
        pkey, pvars, pcons, lam, zl, zu = self._last_duals
        cache_key = (pkey, key)
        if self._shift_cache is None or self._shift_cache[0] != cache_key:
            vpos = {id(v): j for j, v in enumerate(pvars)}
            cpos = {id(c): j for j, c in enumerate(pcons)}
            vs = np.array([vpos.get(id(shift(v)), -1) for v in self._writer.get_ordered_vars()], dtype=np.int64)
            cs = np.array([cpos.get(id(shift(c)), -1) for c in self._writer.get_ordered_cons()], dtype=np.int64)
            self._shift_cache = (cache_key, vs, cs)
        _, vs, cs = self._shift_cache
        if len(vs) != n or len(cs) != m:
            return None
        lam0 = np.where(cs >= 0, lam[np.maximum(cs, 0)], 0.0)
        zl0 = np.where(vs >= 0, zl[np.maximum(vs, 0)], 1.0)
        zu0 = np.where(vs >= 0, zu[np.maximum(vs, 0)], 1.0)
        return lam0, zl0, zu0

    # ------------------------------------------------------------------ factory path
    def _solve_factory(self, model: pyo.ConcreteModel) -> tuple[int, str]:
        if self._factory is None:
            if self.name == "ripopt":
                import pyomo_ripopt  # noqa: F401
            self._factory = pyo.SolverFactory(self.name)
        if self.name == "cyipopt":
            res = self._factory.solve(model, tee=False, load_solutions=False, options={"sb": "yes", **self._opts()})
        else:
            self._factory.options.update(self._opts())
            res = self._factory.solve(model, tee=False, load_solutions=False)
        term = res.solver.termination_condition
        if term not in _OK_TERMINATIONS or res.solver.status not in (SolverStatus.ok, SolverStatus.warning):
            return 500, f"status {res.solver.status}, termination {term}"
        model.solutions.load_from(res)
        return 0, str(term)

    # ------------------------------------------------------------------ main
    def solve(self, model: pyo.ConcreteModel, shift: Callable[[Any], Any] | None = None, key: Any = None) -> SolveInfo:
        """Solve ``model`` in place (solution loaded only on success).

        Args:
            shift: for dual warm starts (cyipopt): maps a constraint/variable of this
                problem to the one of the previous solve whose multiplier it inherits.
            key: hashable structure tag of this problem (mappings are cached per pair).
        """
        t0 = time.perf_counter()
        if self.interface == "factory":
            code, msg = self._solve_factory(model)
            t1 = t0
        else:
            nl = self._write(model)
            t1 = time.perf_counter()
            x, code, msg = self._run_cyipopt(nl, shift, key) if self.name == "cyipopt" else self._run_executable(nl)
            self.last_iterate = None
            if not (0 <= code <= 99) and x:
                variables = self._writer.get_ordered_vars()
                if len(x) == len(variables) and np.all(np.isfinite(x)):
                    self.last_iterate = {id(v): float(val) for v, val in zip(variables, x)}
            if 0 <= code <= 99:
                variables = self._writer.get_ordered_vars()
                if len(x) != len(variables):
                    raise SolveError(f"{self.name}: {len(x)} primal values for {len(variables)} variables")
                if not np.all(np.isfinite(x)):
                    raise SolveError(f"{self.name}: non-finite primal values")
                for v, val in zip(variables, x):
                    v.set_value(val, skip_validation=True)
        t2 = time.perf_counter()
        if not (0 <= code <= 99):
            raise SolveError(f"{self.name}: solve code {code} ({msg})")
        obj = float(pyo.value(model.obj))
        if not math.isfinite(obj):
            raise SolveError(f"{self.name}: non-finite objective {obj}")
        it = re.search(r"after (\d+) iterations", msg)
        self.last_info = SolveInfo(obj, code, msg, t1 - t0, t2 - t1, int(it.group(1)) if it else -1)
        return self.last_info


# ============================================================================ controller
@dataclass
class FallbackEvent:
    """One fallback: step of day, day, why, and which action was used instead."""

    month: int
    day: int
    step: int
    reason: str
    source: str  # "shifted_plan" | "rule_based"


class MPCController:
    """MPC-ROM / MPC-LIN controller with the DESIGN.md controller interface.

    ``controller.reset(spec)`` at the start of an episode, then ``controller(obs) -> (6,)``
    physical action ``[ṁ1..ṁ5 kg/s, T_da °C]`` each step. Needs ``obs["step_of_day"]``,
    ``obs["T"]`` (5,) [°C] and, when ``reset`` got no spec, ``obs["month"]``/``obs["day"]``
    (the day is then assumed to have no DR event).

    Args:
        params: the ROM (n_a = n_b = 1); the model the MPC plans with.
        exogenous: exogenous series providing the perfect forecasts (rows ``r0..r0+287``).
        horizon: look-ahead in steps (default 48 = the DR notice); ``None`` = shrinking
            horizon to the end of the day (oracle bound). Always truncated at step 288.
        linearized: MPC-LIN (dynamics linearized around the previous plan) instead of MPC-ROM.
        solver: ``"ripopt"`` (default), ``"cyipopt"`` (real IPOPT, in-process; faster and
            more robust here), ``"ipopt"`` (executable) or ``"auto"`` (cyipopt if installed).
        solver_options: overrides of :data:`DEFAULT_SOLVER_OPTIONS` (IPOPT option names).
        interface: ``"persistent"`` (default) or ``"factory"``, see :class:`PyomoSolver`.
        time_limit: wall-time limit per solve [s] (a solve over it counts as failed);
            ``"auto"`` = ``5 + 0.05·n`` s for an ``n``-step model, ``None`` = no limit.
        fallback: controller used when no previous plan is available (default
            :class:`RuleBasedController`); also completes warm-start candidates.
        safeguard: keep a new plan only if it is not worse on the exact ROM than the shifted
            previous plan (default: on for MPC-ROM, off for MPC-LIN).
        resolve_every: re-solve every this many steps and follow the plan in between
            (default 1 = classical receding horizon).
        occupied_hours: comfort schedule (must match the env's).
        max_backoff: after ``j`` consecutive failed solves the next solve is attempted
            ``min(2^(j-1), max_backoff)`` steps later (fallback actions in between, counted),
            so a solver that keeps failing cannot stall an evaluation.

    Attributes:
        fallback_count: number of steps whose action came from a fallback.
        fallback_log: list of :class:`FallbackEvent`.
        solve_times: wall time [s] of every decision (model update + solve + checks).
        n_solves: number of solver calls; plan_rejections: safeguard rejections.
        last_plan: ``(n, 6)`` most recent plan; last_predicted_cost: its predicted cost
            (exact-ROM cost for MPC-ROM, the NLP objective for MPC-LIN).
        prediction_log: ``(step, predicted cost)`` of every accepted plan this episode.
    """

    def __init__(
        self,
        params: ARXParams,
        exogenous: ExogenousSeries,
        horizon: int | None = 48,
        linearized: bool = False,
        solver: str = "ripopt",
        solver_options: dict[str, Any] | None = None,
        interface: str | None = None,
        time_limit: float | str | None = "auto",
        fallback: Callable[[dict], np.ndarray] | None = None,
        safeguard: bool | None = None,
        resolve_every: int = 1,
        occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS,
        max_backoff: int = 12,
    ) -> None:
        if horizon is not None and not (1 <= int(horizon) <= C.STEPS_PER_DAY):
            raise ValueError(f"horizon must be in 1..{C.STEPS_PER_DAY} or None, got {horizon}")
        if resolve_every < 1:
            raise ValueError("resolve_every must be >= 1")
        self.params = params
        self.exogenous = exogenous
        self.horizon = None if horizon is None else int(horizon)
        self.linearized = bool(linearized)
        n_model = C.STEPS_PER_DAY if horizon is None else int(horizon)
        if time_limit == "auto":
            time_limit = 5.0 + 0.05 * n_model
        elif isinstance(time_limit, str):
            raise ValueError(f"time_limit must be seconds, None or 'auto', got {time_limit!r}")
        self.solver = PyomoSolver(solver, solver_options, interface=interface, time_limit=time_limit)
        self.fallback = fallback if fallback is not None else RuleBasedController(occupied_hours=occupied_hours)
        self.safeguard = (not self.linearized) if safeguard is None else bool(safeguard)
        self.resolve_every = int(resolve_every)
        self.occupied_hours = occupied_hours
        self.rom = RomNumpy(params)
        self.n_model = C.STEPS_PER_DAY if self.horizon is None else self.horizon
        self.model: pyo.ConcreteModel | None = None
        self._h: _StepHandles | None = None
        self._n_active = 0
        self.fallback_count = 0
        self.fallback_log: list[FallbackEvent] = []
        self.solve_times: list[float] = []
        self.n_solves = 0
        self.plan_rejections = 0
        self.prediction_log: list[tuple[int, float]] = []
        self.spec: EpisodeSpec | None = None
        self.ep: EpisodeArrays | None = None
        self.last_plan: np.ndarray | None = None
        self.last_predicted_cost: float = float("nan")
        self._plan: np.ndarray | None = None
        self._plan_t0 = -1
        self._last_solve_t = -1
        self._warm_iter: tuple[int, np.ndarray] | None = None
        self._fail_streak, self._next_try_t = 0, -1
        self.max_backoff = int(max_backoff)

    # ------------------------------------------------------------------ public API
    @property
    def name(self) -> str:
        h = "shrink" if self.horizon is None else f"H{self.horizon}"
        return f"MPC-{'LIN' if self.linearized else 'ROM'}-{h}"

    def reset(self, spec: EpisodeSpec | None = None) -> None:
        """Start an episode: load the day's forecasts (``spec``) and (once) build the model.

        With ``spec=None`` the day is taken from the first observation (no DR event).
        Counters (``fallback_count``, ``solve_times``…) accumulate across episodes; use
        :meth:`reset_stats` to clear them.
        """
        self._plan, self._plan_t0 = None, -1
        self._last_solve_t = -1
        self._warm_iter = None
        self._fail_streak, self._next_try_t = 0, -1
        self.solver._last_duals = None
        self.last_plan = None
        self.prediction_log = []
        self.spec, self.ep = None, None
        if spec is not None:
            self._start_episode(spec)

    def reset_stats(self) -> None:
        self.fallback_count, self.fallback_log, self.solve_times = 0, [], []
        self.n_solves, self.plan_rejections = 0, 0

    def __call__(self, obs: dict) -> np.ndarray:
        t0 = time.perf_counter()
        try:
            return self._act(obs)
        finally:
            self.solve_times.append(time.perf_counter() - t0)

    def stats(self) -> dict[str, Any]:
        """Solve-time and fallback summary (times in seconds)."""
        st = np.asarray(self.solve_times) if self.solve_times else np.zeros(1)
        return {
            "controller": self.name,
            "solver": self.solver.name,
            "decisions": len(self.solve_times),
            "solves": self.n_solves,
            "fallbacks": self.fallback_count,
            "plan_rejections": self.plan_rejections,
            "time_median_s": float(np.median(st)),
            "time_p95_s": float(np.percentile(st, 95)),
            "time_total_s": float(st.sum()),
        }

    # ------------------------------------------------------------------ internals
    def _start_episode(self, spec: EpisodeSpec) -> None:
        ep = EpisodeArrays.from_spec(self.exogenous, spec, self.occupied_hours)  # KeyError: unknown day
        self.spec, self.ep = spec, ep
        if self.model is None:
            self.model = build_mpc_model(self.params, self.n_model, self.linearized)
            self._h = _StepHandles(self.model, self.linearized)
            self._n_active = self.n_model
        self._set_active(self.n_model)

    def _set_active(self, n: int) -> None:
        """Activate steps ``k < n`` and deactivate/fix the tail ``k >= n`` (end-of-day truncation)."""
        h = self._h
        assert h is not None
        if n == self._n_active:
            return
        for k in range(self.n_model):
            on = k < n
            was = k < self._n_active
            if on == was:
                continue
            for c in h.cons[k]:
                c.activate() if on else c.deactivate()
            for v in h.step_vars(k):
                if on:
                    v.unfix()
                else:
                    v.fix(v.lb if v.lb is not None else 0.0)
            for p in h.w[k]:
                p.set_value(0.0)  # re-set from the episode data when active
        self._n_active = n

    def _shift_component(self, obj: Any, d: int = 1) -> Any:
        """The component of the previous solve (``d`` steps ago) that ``obj`` continues:
        same component, step index ``k + d`` (clamped to the model's last step)."""
        comp = obj.parent_component()
        idx = obj.index()
        if idx is None or not comp.is_indexed():
            return obj
        last = self.n_model if comp is self.model.T else self.n_model - 1
        if isinstance(idx, tuple):
            return comp[(min(idx[0] + d, last),) + idx[1:]]
        return comp[min(idx + d, last)]

    def _obs_context(self, obs: dict) -> tuple[int, np.ndarray]:
        """Validate the observation (raises ValueError) and switch to its day if needed
        (raises KeyError when the exogenous series has no forecast for that day)."""
        t = int(obs["step_of_day"])
        if not (0 <= t < C.STEPS_PER_DAY):
            raise ValueError(f"step_of_day {t} outside 0..{C.STEPS_PER_DAY - 1}")
        T = np.asarray(obs["T"], dtype=np.float64).reshape(-1)
        if T.shape != (self.params.n_zones,) or not np.all(np.isfinite(T)):
            raise ValueError(f"obs['T'] must be {self.params.n_zones} finite temperatures, got {T}")
        if self.spec is None or ("month" in obs and (int(obs["month"]), int(obs["day"])) != (self.spec.month, self.spec.day)):
            if "month" not in obs:
                raise ValueError("MPCController needs reset(spec) or obs['month'/'day']")
            self.reset(EpisodeSpec(int(obs["month"]), int(obs["day"]), None))
        return t, T

    def _fallback_obs(self, t: int, T: np.ndarray) -> dict:
        ep = self.ep
        assert ep is not None
        return {
            "step_of_day": t,
            "hour": float(ep.hour[t]),
            "weekday": bool(ep.weekday[t]),
            "month": self.spec.month if self.spec else 0,
            "day": self.spec.day if self.spec else 0,
            "T": T,
            "T_out": float(ep.T_out[t - 1]) if t > 0 else float("nan"),
        }

    def _rule_action(self, t: int, T: np.ndarray) -> np.ndarray:
        a = np.asarray(self.fallback(self._fallback_obs(t, T)), dtype=np.float64)
        return np.clip(a, _ACTION_LOW, _ACTION_HIGH)

    def _candidate(self, t: int, T: np.ndarray, n: int, source: tuple[int, np.ndarray] | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Actions ``(n, 6)`` and their ROM states ``(n+1, 5)`` from state ``T`` at step t: the
        shifted plan ``source = (t0, plan)`` (default: the previous accepted plan), completed
        by the fallback (rule-based) controller in closed loop on the ROM."""
        ep = self.ep
        assert ep is not None
        if source is None and self._plan is not None:
            source = (self._plan_t0, self._plan)
        acts = np.empty((n, 6))
        states = np.empty((n + 1, T.shape[0]))
        states[0] = T
        n_prev = 0
        if source is not None:
            t0, plan = source
            off = t - t0
            if 0 <= off < len(plan):
                n_prev = min(n, len(plan) - off)
                acts[:n_prev] = plan[off : off + n_prev]
        for k in range(n):
            tk = t + k
            if k >= n_prev:
                acts[k] = self._rule_action(tk, states[k])
            states[k + 1] = self.rom.step(states[k], acts[k, :5], acts[k, 5], ep.T_out[tk], ep.Q_solar[tk], ep.Q_int[tk])
        return acts, states

    def _iterate_plan(self, n: int) -> np.ndarray | None:
        """Actions ``(n, 6)`` of the failed solve's last iterate (warm start only), or None."""
        it, h = self.solver.last_iterate, self._h
        if it is None or h is None:
            return None
        plan = np.empty((n, 6))
        for k in range(n):
            for i in range(5):
                val = it.get(id(h.m_dot[k][i]))
                if val is None:
                    return None
                plan[k, i] = val
            val = it.get(id(h.T_da[k]))
            if val is None:
                return None
            plan[k, 5] = val
        return np.clip(plan, _ACTION_LOW, _ACTION_HIGH)

    def plan_cost(self, t: int, T: np.ndarray, actions: np.ndarray) -> float:
        """Exact-ROM cost of applying ``actions (n, 6)`` from state ``T`` at step ``t`` (steps t..t+n-1)."""
        ep = self.ep
        assert ep is not None
        n = actions.shape[0]
        sl = slice(t, t + n)
        states = self.rom.rollout(T, actions, ep.T_out[sl], ep.Q_solar[sl], ep.Q_int[sl])
        return float(stage_costs_np(states[1:], actions, ep.T_out[sl], ep.T_low[sl], ep.T_high[sl], ep.weights[sl], ep.P_bar[sl]).sum())

    def _load_params(self, t: int, T: np.ndarray, n: int, acts: np.ndarray, states: np.ndarray) -> None:
        """Write forecasts, weights, initial state, expansion point and warm start for steps t..t+n-1."""
        h, ep = self._h, self.ep
        assert h is not None and ep is not None
        for i, p in enumerate(h.T0):
            p.set_value(float(T[i]))
        P = hvac_power_np(acts[:, :5], acts[:, 5], ep.T_out[t : t + n])
        for k in range(n):
            tk = t + k
            h.T_out[k].set_value(float(ep.T_out[tk]))
            qs, qi = ep.Q_solar[tk], ep.Q_int[tk]
            for i in range(5):
                h.Q_solar[k][i].set_value(float(qs[i]))
                h.Q_int[k][i].set_value(float(qi[i]))
            h.T_low[k].set_value(float(ep.T_low[tk]))
            h.T_high[k].set_value(float(ep.T_high[tk]))
            w = ep.weights[tk]
            for j in range(3):
                h.w[k][j].set_value(float(w[j]))
            h.P_bar[k].set_value(float(ep.P_bar[tk]))
            # warm start (primal): actions, their ROM states and the implied slacks
            Tn = states[k + 1]
            dev = np.maximum(Tn - ep.T_high[tk], 0.0) + np.maximum(ep.T_low[tk] - Tn, 0.0)
            for i in range(5):
                h.m_dot[k][i].set_value(float(acts[k, i]), skip_validation=True)
                h.T[k][i].set_value(float(Tn[i]), skip_validation=True)
                h.v[k][i].set_value(float(min(dev[i], 1.0)), skip_validation=True)
                h.u[k][i].set_value(float(max(dev[i] - 1.0, 0.0)), skip_validation=True)
            h.T_da[k].set_value(float(acts[k, 5]), skip_validation=True)
            h.e[k].set_value(float(max(P[k] - ep.P_bar[tk], 0.0)), skip_validation=True)
            h.P[k].set_value(float(P[k]), skip_validation=True)
            if self.linearized:
                for i in range(5):
                    h.m_bar[k][i].set_value(float(acts[k, i]))
                    h.T_bar[k][i].set_value(float(states[k, i]))
                h.T_da_bar[k].set_value(float(acts[k, 5]))

    def _extract_plan(self, n: int) -> np.ndarray:
        h = self._h
        assert h is not None
        plan = np.empty((n, 6))
        for k in range(n):
            for i in range(5):
                plan[k, i] = h.m_dot[k][i].value
            plan[k, 5] = h.T_da[k].value
        if not np.all(np.isfinite(plan)):
            raise SolveError("solution contains NaN/inf")
        return np.clip(plan, _ACTION_LOW, _ACTION_HIGH)

    def _act(self, obs: dict) -> np.ndarray:
        if obs.get("warmup", False):  # EnergyPlus warm-up days: not evaluated, no planning
            return np.clip(np.asarray(self.fallback(obs), dtype=np.float64), _ACTION_LOW, _ACTION_HIGH)
        try:
            t, T = self._obs_context(obs)
        except KeyError as exc:  # a day without forecasts (e.g. outside the dataset)
            self.spec, self.ep = None, None
            return self._do_fallback(int(obs["step_of_day"]), np.asarray(obs["T"], dtype=np.float64), f"KeyError: {exc}", obs)
        # follow the current plan between re-solves
        if self.resolve_every > 1 and self._plan is not None:
            off = t - self._plan_t0
            if 0 < off < min(self.resolve_every, len(self._plan)):
                return self._plan[off].copy()
        if t < self._next_try_t:  # back off after consecutive failed solves
            return self._do_fallback(t, T, f"waiting after {self._fail_streak} failed solve(s)")
        n = min(self.n_model, C.STEPS_PER_DAY - t)
        try:
            self._set_active(n)
            base, base_states = self._candidate(t, T, n)  # shifted plan (else rule-based rollout)
            acts, states = base, base_states
            if self._warm_iter is not None and self._warm_iter[0] > self._plan_t0:
                acts, states = self._candidate(t, T, n, self._warm_iter)  # continue a failed solve
            self._load_params(t, T, n, acts, states)
            self.n_solves += 1
            d = t - self._last_solve_t if self._last_solve_t >= 0 else 1
            shift = functools.partial(self._shift_component, d=d)
            obj = self.solver.solve(self.model, shift=shift, key=(n, d)).objective
            self._last_solve_t = t
            plan = self._extract_plan(n)
        except Exception as exc:  # a failed solve must never crash an evaluation
            if self._h is not None:
                warm = self._iterate_plan(min(n, self.n_model))
                self._warm_iter = None if warm is None else (t, warm)
            self._fail_streak += 1
            self._next_try_t = t + min(2 ** (self._fail_streak - 1), self.max_backoff)
            return self._do_fallback(t, T, f"{type(exc).__name__}: {exc}")
        self._warm_iter = None
        self._fail_streak, self._next_try_t = 0, -1
        predicted = obj
        if self.safeguard:
            predicted = self.plan_cost(t, T, plan)
            alternatives = [base] if acts is base else [base, acts]
            for alt in alternatives:
                alt_cost = self.plan_cost(t, T, alt)
                if alt_cost < predicted - 1e-9 * max(1.0, abs(alt_cost)):
                    plan, predicted = alt, alt_cost
                    self.plan_rejections += 1
        self._plan, self._plan_t0 = plan, t
        self.last_plan, self.last_predicted_cost = plan, predicted
        self.prediction_log.append((t, predicted))
        return plan[0].copy()

    def _do_fallback(self, t: int, T: np.ndarray, reason: str, obs: dict | None = None) -> np.ndarray:
        self.fallback_count += 1
        src = "rule_based"
        action = None
        if self._plan is not None and self.spec is not None:
            off = t - self._plan_t0
            if 0 <= off < len(self._plan):
                action, src = self._plan[off].copy(), "shifted_plan"
        if action is None:
            if obs is not None:
                action = np.clip(np.asarray(self.fallback(obs), dtype=np.float64), _ACTION_LOW, _ACTION_HIGH)
            else:
                action = self._rule_action(t, T)
        month = int(obs["month"]) if obs is not None and "month" in obs else (self.spec.month if self.spec else 0)
        day = int(obs["day"]) if obs is not None and "day" in obs else (self.spec.day if self.spec else 0)
        ev = FallbackEvent(month, day, t, reason, src)
        self.fallback_log.append(ev)
        logger.warning("%s fallback #%d at %02d-%02d step %d (%s) -> %s", self.name, self.fallback_count, ev.month, ev.day, t, reason, src)
        return action
