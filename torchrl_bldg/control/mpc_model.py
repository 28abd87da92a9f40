"""The MPC's Pyomo model (PROBLEM.md §5): the NLP over a fixed number of steps, built once.

:func:`build_mpc_model` writes the problem of the module docstring of
:mod:`torchrl_bldg.control.mpc` symbolically. Everything that changes between solves — the
measured state, the forecasts, the cost weights, the comfort band, P̄ and (MPC-LIN) the
expansion point — is a **fixed Pyomo variable** ("data variable", :data:`DATA_VARS`), not a
constant: Pyomo's NL writers treat fixed variables as constants (ripopt/ipopt executables,
``SolverFactory``), while the persistent PyNumero path of :mod:`.mpc_solver` unfixes them
once, builds the ASL problem once, and then pins them each solve through equal lower and
upper bounds (IPOPT's ``fixed_variable_treatment = make_parameter`` removes them from the
problem). So the same model serves every solver without being regenerated.

Offset-free MPC (``disturbance=True``, MPC-ROM-OF): one more data variable ``d[i]``, the
per-zone disturbance estimate [K per step], added to every predicted step of the dynamics
(``T[k+1] = F(T[k], …) + d``, constant over the horizon); set before each solve like the
other data, so the model is still built once. Without it the model is exactly the one
MPC-ROM / MPC-LIN always had.

A ROM of ``L = max(n_a, n_b) > 1`` lags (every variant): the prediction at the end of step ``k``
is the sum of the contributions ``c_j`` of the steps ``k+1-j ≥ 0`` of the plan
(:mod:`torchrl_bldg.building.rom_lagged`) plus the data variable ``hist[k, i]`` (``k < L - 1``):
what the measured intervals before the plan contribute
(:meth:`~torchrl_bldg.building.rom_lagged.LaggedRom.history_terms`). MPC-LIN linearizes each
step's bilinear term ``ṁ (T - T_da)`` around its expansion point wherever that step contributes;
the history's terms are measured, so they stay exact.

The structure never changes within a controller's life: near the end of the day the
horizon shrinks from ``n_model`` to ``n < n_model`` steps by *freezing* the tail steps
``k >= n`` (their actions and slacks fixed, weights 0, comfort band ±1e3 °C, P̄ = 1e6 kW):
the tail's states and power are then determined by its equalities, cost nothing and do
not constrain the active steps (see :class:`ProblemData`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pyomo.environ as pyo

from ..building import constants as C
from ..building.rom import ARXParams
from ..building.rom_lagged import LaggedRom

#: names of the data variables (fixed in Pyomo; pinned by bounds in the PyNumero path)
DATA_VARS: tuple[str, ...] = ("T0", "T_out", "Q_solar", "Q_int", "T_low", "T_high", "w1", "w2", "w3", "P_bar")
#: extra data variables of MPC-LIN: the expansion point
LIN_DATA_VARS: tuple[str, ...] = ("m_bar", "T_da_bar", "T_bar")
#: extra data variable of the offset-free MPC: the per-zone disturbance estimate ``d[i]``
DIST_DATA_VARS: tuple[str, ...] = ("d",)
#: extra data variable of a higher-order ROM: the history's part of the first ``L - 1`` predictions
HIST_DATA_VARS: tuple[str, ...] = ("hist",)
#: decision variables indexed by step ``k = 0..n-1`` (``T[k+1, i]`` for the states)
STEP_VARS: tuple[str, ...] = ("m_dot", "T_da", "T", "v", "u", "e", "P")
#: decision variables frozen (fixed) on tail steps; ``T`` and ``P`` stay free there
FROZEN_VARS: tuple[str, ...] = ("m_dot", "T_da", "v", "u", "e")
#: constraints indexed by step
STEP_CONS: tuple[str, ...] = ("dyn", "dev_hi", "dev_lo", "power", "viol")
#: comfort band and power limit of frozen tail steps (never binding)
TAIL_T_LOW, TAIL_T_HIGH, TAIL_P_BAR = -1.0e3, 1.0e3, 1.0e6


def build_mpc_model(
    params: ARXParams, n_steps: int, linearized: bool = False, disturbance: bool = False
) -> pyo.ConcreteModel:
    """The MPC NLP over ``n_steps`` steps.

    Data variables (fixed; set before each solve): ``T0[i]`` initial temperatures [°C];
    per step ``k``: ``T_out[k]``, ``Q_solar[k,i]``, ``Q_int[k,i]``, ``T_low[k]``, ``T_high[k]``,
    ``w1[k]``, ``w2[k]``, ``w3[k]``, ``P_bar[k]``; for ``linearized`` the expansion point
    ``m_bar[k,i]``, ``T_da_bar[k]``, ``T_bar[k,i]`` (state at the start of step k); for
    ``disturbance`` (offset-free MPC) ``d[i]``, added to every step's prediction [K].
    Decision variables: ``m_dot[k,i]``, ``T_da[k]`` (action bounds), ``T[k,i]`` for
    ``k = 1..n`` (state at the end of step k-1), slacks ``v[k,i]`` ∈ [0, 1], ``u[k,i]``,
    ``e[k]`` ≥ 0, power ``P[k]``. Objective ``obj`` = predicted cost of the plan (the env's
    stage cost, :func:`~torchrl_bldg.building.costs.stage_costs_np`).
    """
    lags = max(params.n_a, params.n_b)
    p = params.first_order() if lags == 1 else None
    lag = LaggedRom(params) if lags > 1 else None
    nz = params.n_zones
    cp = float(params.c_p)
    m = pyo.ConcreteModel(name="mpc_lin" if linearized else "mpc_rom")
    m.K = pyo.RangeSet(0, n_steps - 1)
    m.K1 = pyo.RangeSet(1, n_steps)
    m.Z = pyo.RangeSet(0, nz - 1)

    def data(*sets, init):  # fixed once attached to the model (see the end)
        return pyo.Var(*sets, initialize=init)

    m.T0 = data(m.Z, init=24.0)
    m.T_out = data(m.K, init=25.0)
    m.Q_solar = data(m.K, m.Z, init=0.0)
    m.Q_int = data(m.K, m.Z, init=0.0)
    m.T_low = data(m.K, init=C.COMFORT_UNOCCUPIED[0])
    m.T_high = data(m.K, init=C.COMFORT_UNOCCUPIED[1])
    m.w1 = data(m.K, init=C.W_NORMAL[0])
    m.w2 = data(m.K, init=C.W_NORMAL[1])
    m.w3 = data(m.K, init=C.W_NORMAL[2])
    m.P_bar = data(m.K, init=C.P_BAR_NORMAL)
    if disturbance:
        m.d = data(m.Z, init=0.0)
    n_hist = min(lags - 1, n_steps)
    if n_hist:
        m.H = pyo.RangeSet(0, n_hist - 1)
        m.hist = data(m.H, m.Z, init=0.0)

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
        m.m_bar = data(m.K, m.Z, init=1.0)
        m.T_da_bar = data(m.K, init=13.0)
        m.T_bar = data(m.K, m.Z, init=24.0)

        def hvac(k: int, i: int):
            # first-order Taylor expansion of ṁ (T - T_da) around (m̄, T̄, T̄_da)
            dT = m.T_bar[k, i] - m.T_da_bar[k]
            return dT * m.m_dot[k, i] + m.m_bar[k, i] * (T_start(k, i) - m.T_da[k]) - m.m_bar[k, i] * dT
    else:

        def hvac(k: int, i: int):
            return m.m_dot[k, i] * (T_start(k, i) - m.T_da[k])

    def lagged_rule(_, k, i):  # L > 1: the plan's own steps' contributions, then the history's
        f = 0.0
        for j in range(1, min(lags, k + 1) + 1):
            s, A = k + 1 - j, lag.A[j - 1]
            f += sum(A[i, z] * T_start(s, z) for z in range(nz) if A[i, z] != 0.0)
            f += lag.bh[j - 1, i] * hvac(s, i) + lag.bo[j - 1, i] * m.T_out[s]
            f += lag.bs[j - 1, i] * m.Q_solar[s, i] + lag.bi[j - 1, i] * m.Q_int[s, i]
        f = f + lag.offset[i] + (m.hist[k, i] if k < n_hist else 0.0)
        return f + m.d[i] if disturbance else f

    def rhs_rule(_, k, i):
        coupled = sum(p["coupling"][i, j] * T_start(k, j) for j in range(nz) if j != i and p["coupling"][i, j] != 0.0)
        f = (
            p["a"][i] * T_start(k, i)
            + p["b_out"][i] * m.T_out[k]
            + p["b_hvac"][i] * cp * hvac(k, i)
            + p["b_solar"][i] * m.Q_solar[k, i]
            + p["b_int"][i] * m.Q_int[k, i]
            + coupled
            + p["offset"][i]
        )
        return f + m.d[i] if disturbance else f

    #: F[k, i]: the (exact or linearized) ROM's prediction of zone i at the end of step k
    m.F = pyo.Expression(m.K, m.Z, rule=rhs_rule if lags == 1 else lagged_rule)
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
        # the weight multiplies each zone's term: one element per zone in the ASL's (partially
        # separable) Hessian, not one over all ten slacks of the step (its structure had a dense
        # 10 × 10 block per step: 4,449 entries instead of 2,529 for the (3,3) ROM at h = 48,
        # and IPOPT's solves took 7 % (MPC-ROM) / 9 % (MPC-LIN) more instructions; writing the
        # bilinear ṁ (T - T_da) and power terms out as products cost more than it saved)
        disc = sum(m.w1[k] * k1 * (m.v[k, i] + 2.0 * m.u[k, i] + m.u[k, i] ** 2) for i in m.Z)
        return disc + m.w2[k] * k2 * C.DT_HOURS * m.P[k] + m.w3[k] * k3 * m.e[k] ** 2

    m.stage_cost = pyo.Expression(m.K, rule=stage)
    m.obj = pyo.Objective(expr=sum(m.stage_cost[k] for k in m.K), sense=pyo.minimize)
    extra = (LIN_DATA_VARS if linearized else ()) + (DIST_DATA_VARS if disturbance else ())
    for name in DATA_VARS + extra + (HIST_DATA_VARS if n_hist else ()):
        getattr(m, name).fix()
    m._n_steps = n_steps
    m._linearized = bool(linearized)
    m._disturbance = bool(disturbance)
    m._n_hist = n_hist
    return m


@dataclass
class ProblemData:
    """The numbers of one solve on an ``N``-step model (numpy float64).

    Steps ``k < n`` are optimized; steps ``k >= n`` (past the end of the day) are frozen:
    their ``m_dot``, ``T_da``, ``v``, ``u``, ``e`` are fixed at the values given here, their
    weights are 0, band ``[TAIL_T_LOW, TAIL_T_HIGH]`` and ``P_bar = TAIL_P_BAR``.

    Attributes:
        n: number of active steps (1..N).
        T0: ``(5,)`` measured zone temperatures [°C].
        T_out, T_low, T_high, P_bar: ``(N,)``; Q_solar, Q_int: ``(N, 5)``; w: ``(N, 3)``.
        m_dot, v, u, T: ``(N, 5)``; T_da, e, P: ``(N,)``: the primal warm start (``T[k]`` the
            state at the *end* of step k) and, on the tail, the frozen values.
        m_bar, T_bar: ``(N, 5)``, T_da_bar ``(N,)``: MPC-LIN expansion point (``T_bar[k]`` the
            state at the start of step k); None for MPC-ROM.
        d: ``(5,)`` disturbance estimate of the offset-free MPC [K per step]; None without.
        hist: ``(min(L - 1, N), 5)`` the history's part of the first predictions of a ROM of
            ``L > 1`` lags [°C]; None for a first-order ROM.
    """

    n: int
    T0: np.ndarray
    T_out: np.ndarray
    Q_solar: np.ndarray
    Q_int: np.ndarray
    T_low: np.ndarray
    T_high: np.ndarray
    w: np.ndarray
    P_bar: np.ndarray
    m_dot: np.ndarray
    T_da: np.ndarray
    T: np.ndarray
    v: np.ndarray
    u: np.ndarray
    e: np.ndarray
    P: np.ndarray
    m_bar: np.ndarray | None = None
    T_da_bar: np.ndarray | None = None
    T_bar: np.ndarray | None = None
    d: np.ndarray | None = None
    hist: np.ndarray | None = None

    def data_values(self) -> dict[str, np.ndarray]:
        """Values of every data variable, keyed as :data:`DATA_VARS` (+ LIN)."""
        d = {
            "T0": self.T0,
            "T_out": self.T_out,
            "Q_solar": self.Q_solar,
            "Q_int": self.Q_int,
            "T_low": self.T_low,
            "T_high": self.T_high,
            "w1": self.w[:, 0],
            "w2": self.w[:, 1],
            "w3": self.w[:, 2],
            "P_bar": self.P_bar,
        }
        if self.m_bar is not None:
            d.update(m_bar=self.m_bar, T_da_bar=self.T_da_bar, T_bar=self.T_bar)
        if self.d is not None:
            d["d"] = self.d
        if self.hist is not None:
            d["hist"] = self.hist
        return d

    def step_values(self) -> dict[str, np.ndarray]:
        """Warm-start/frozen values of the decision variables, keyed as :data:`STEP_VARS`."""
        return {"m_dot": self.m_dot, "T_da": self.T_da, "T": self.T, "v": self.v, "u": self.u, "e": self.e, "P": self.P}


class ModelHandles:
    """Component data of a model as nested lists (``[k][i]``), so updates avoid index lookups.

    ``self.var[name]`` for every data and step variable (``var["T"][k]`` is ``T[k+1, ·]``, the
    end of step k) and ``self.con[name]`` for the step constraints; shapes ``(N,)`` or
    ``(N, 5)`` (``T0`` and ``d``: ``(5,)``).
    """

    def __init__(self, m: pyo.ConcreteModel) -> None:
        n = m._n_steps
        Z = list(m.Z)
        self.model = m
        self.n_steps = n
        self.linearized = bool(m._linearized)
        self.disturbance = bool(getattr(m, "_disturbance", False))
        self.var: dict[str, list] = {"T0": [m.T0[i] for i in Z]}
        if self.disturbance:
            self.var["d"] = [m.d[i] for i in Z]
        self.n_hist = int(getattr(m, "_n_hist", 0))
        if self.n_hist:
            self.var["hist"] = [[m.hist[k, i] for i in Z] for k in range(self.n_hist)]
        names = DATA_VARS[1:] + (LIN_DATA_VARS if self.linearized else ()) + STEP_VARS
        for name in names:
            comp = getattr(m, name)
            if name == "T":
                self.var[name] = [[m.T[k + 1, i] for i in Z] for k in range(n)]
            elif comp.dim() == 2:
                self.var[name] = [[comp[k, i] for i in Z] for k in range(n)]
            else:
                self.var[name] = [comp[k] for k in range(n)]
        self.con: dict[str, list] = {}
        for name in STEP_CONS:
            comp = getattr(m, name)
            self.con[name] = (
                [[comp[k, i] for i in Z] for k in range(n)] if comp.dim() == 2 else [comp[k] for k in range(n)]
            )
        self._n_active = n

    def data_names(self) -> tuple[str, ...]:
        return (
            DATA_VARS
            + (LIN_DATA_VARS if self.linearized else ())
            + (DIST_DATA_VARS if self.disturbance else ())
            + (HIST_DATA_VARS if self.n_hist else ())
        )

    def flat(self, name: str) -> list:
        """Component data of variable ``name`` in row-major ``(k, i)`` order."""
        v = self.var[name]
        return [x for row in v for x in row] if v and isinstance(v[0], list) else list(v)

    def write(self, data: ProblemData) -> None:
        """Write ``data`` into the Pyomo model (the NL-file paths): data-variable values,
        warm-start values, and the tail freeze (fix/unfix only where ``n`` changed)."""
        for name, val in data.data_values().items():
            for var, x in zip(self.flat(name), np.asarray(val, dtype=np.float64).reshape(-1).tolist()):
                var.set_value(x, skip_validation=True)
        for name, val in data.step_values().items():
            for var, x in zip(self.flat(name), np.asarray(val, dtype=np.float64).reshape(-1).tolist()):
                var.set_value(x, skip_validation=True)
        n = int(data.n)
        for k in range(self.n_steps):
            on, was = k < n, k < self._n_active
            for name in FROZEN_VARS:
                row = self.var[name][k]
                for var in row if isinstance(row, list) else [row]:
                    if not on:
                        var.fix()  # at the value just written
                    elif not was:
                        var.unfix()
        self._n_active = n

    def read(self, names: tuple[str, ...] = STEP_VARS) -> dict[str, np.ndarray]:
        """Current values of the decision variables as arrays ``(N, 5)`` / ``(N,)``."""
        out = {}
        for name in names:
            v = self.var[name]
            arr = np.array(
                [[x.value for x in row] for row in v] if isinstance(v[0], list) else [x.value for x in v],
                dtype=np.float64,
            )
            out[name] = arr
        return out
