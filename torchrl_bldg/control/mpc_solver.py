"""NLP solvers for the MPC model (PROBLEM.md §5): IPOPT by default, ripopt as the pip-only fallback.

Solvers (:data:`SOLVERS`; ``"auto"`` = :func:`default_solver`):

* ``"cyipopt"`` — real IPOPT (3.14, MUMPS) in-process through Pyomo's PyNumero/cyipopt
  interface; installed by ``ci/install_ipopt.sh`` (``make test``). **The default wherever
  it is available.**
* ``"ripopt"`` — the bundled binary of PyPI ``pyomo-ripopt`` (AMPL protocol); the
  fallback when IPOPT is not installed (pip only). It needs 3–10× more iterations than
  IPOPT in DR periods and may hit its time limit there.
* ``"ipopt"`` — an ``ipopt`` executable on PATH (AMPL protocol).

Interfaces (``interface=``):

* ``"persistent"`` (default). For ``cyipopt``: one PyNumero :class:`PyomoNLP` is built from
  the Pyomo model **once per controller** (the ASL problem with exact sparse first and
  second derivatives) and reduced to the decision variables
  (:class:`~.mpc_ipopt.ReducedNLP`): each solve only writes numpy arrays — the data
  variables of :mod:`.mpc_model` (state, forecasts, weights, expansion point) into the
  ASL's primal vector, the tail freeze as equal bounds (IPOPT
  ``fixed_variable_treatment = make_parameter``), the primal warm start — and passes the
  shifted multipliers of the previous solve (``warm_start_init_point``). No NL file is
  written after the first solve and no value goes through Pyomo components; IPOPT is
  called through its C interface in cyipopt's library (:class:`~.mpc_ipopt.CProblem`).
  A warm start whose cost on the steps it shares with the previous solve is far from what
  that solve predicted (:data:`WARM_START_SURPRISE`: the measured state or the offset-free
  MPC's disturbance estimate moved the optimum) starts cold instead, with the adaptive
  barrier update (:data:`ROBUST_OPTIONS`), and an attempt that fails with a retryable status
  (:data:`RETRY_STATUSES`, e.g. the iteration cap) is solved once more that way before it
  counts as failed (:class:`SolveInfo` ``start``). For the
  executables: Pyomo's persistent APPSI NL writer (refreshes only changed values) + the
  AMPL ``.sol`` reader.
* ``"factory"``: Pyomo's standard ``SolverFactory(name).solve`` (a fresh NL file every
  solve), to cross-check the persistent paths.

A solve counts as successful only if the solver reports a converged (locally) optimal point
(AMPL solve code 0–99; IPOPT status 0/1) with finite values; :meth:`PyomoSolver.solve`
raises :class:`SolveError` otherwise (the controller then falls back).
"""

from __future__ import annotations

import gc
import logging
import os
import re
import shutil
import subprocess
import tempfile
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pyomo.environ as pyo
from pyomo.opt import SolverStatus, TerminationCondition

from ..building import constants as C
from .mpc_model import FROZEN_VARS, STEP_CONS, STEP_VARS, ModelHandles, ProblemData

logger = logging.getLogger(__name__)

SOLVERS: tuple[str, ...] = ("cyipopt", "ripopt", "ipopt")
#: default options per solver (IPOPT option names; ripopt accepts the same).
#:
#: IPOPT (``cyipopt``), measured on the benchmark day (``benchmarks/mpc_solve_time.py``,
#: MPC-ROM h = 48, 288 warm-started solves; README "MPC solve time"):
#:
#: * ``mu_strategy = monotone`` with the warm-start ``mu_init = 1e-6`` of
#:   :data:`WARM_START_OPTIONS` and ``tol = 1e-5``: 699 iterations per day against 1451
#:   with the adaptive (quality-function) update at ``tol = 1e-6``, which also does extra
#:   linear solves per iteration; the day's closed-loop cost moves by 2e-5 (relative).
#:   Most warm-started solves then take one Newton step; a larger warm ``mu_init`` (1e-5)
#:   doubled the iterations and a smaller one (1e-7) tripled the hardest solve's.
#: * ``mumps_pivot_order = 0`` (AMD) and ``min_refinement_steps = 0``: the KKT system is
#:   small (~2,400 rows) and block-banded; MUMPS's automatic choice (AMF) and the forced
#:   refinement step cost ~15 % each without changing an iterate that matters.
#: * ``nlp_scaling_method = none``: the model is scaled by construction (stage costs O(1),
#:   temperatures O(10) °C); IPOPT's gradient-based scaling left every factor at 1 here
#:   (identical iterates) and cost a gradient and Jacobian evaluation per solve.
DEFAULT_SOLVER_OPTIONS: dict[str, dict[str, Any]] = {
    "ripopt": {"tol": 1e-6, "max_iter": 500, "print_level": 0},
    "cyipopt": {
        "tol": 1e-5,
        "max_iter": 500,
        "print_level": 0,
        "mu_strategy": "monotone",
        "fixed_variable_treatment": "make_parameter",
        "nlp_scaling_method": "none",
        "mumps_pivot_order": 0,
        "min_refinement_steps": 0,
    },
    "ipopt": {"tol": 1e-6, "max_iter": 500, "print_level": 0, "mu_strategy": "adaptive"},
}
#: IPOPT options added when a solve is warm-started with the shifted previous multipliers:
#: start the barrier near the previous solution's complementarity and leave its iterates
#: (almost) where they are
WARM_START_OPTIONS: dict[str, Any] = {
    "warm_start_init_point": "yes",
    "mu_init": 1e-6,
    "warm_start_bound_push": 1e-8,
    "warm_start_bound_frac": 1e-8,
    "warm_start_slack_bound_push": 1e-8,
    "warm_start_slack_bound_frac": 1e-8,
    "warm_start_mult_bound_push": 1e-8,
}
#: MPC-LIN starts every IPOPT solve cold (no shifted multipliers, IPOPT's default ``mu_init``
#: and bound pushes; the primal start is still the shifted plan) under the same options: its
#: expansion point moves with every plan, so the previous solution's multipliers are far from
#: the new optimum (20–60 iterations per occupied-hours solve either way). Measured on the
#: benchmark day (MPC-LIN h = 48, CPU seconds of one quiet core): cold + monotone at ``tol`` 1e-5
#: 49.7 s, 5,983 iterations, day cost 88.68; the previous warm start with the adaptive update at
#: ``tol`` 1e-6 from ``mu_init`` 1e-4: 97.2 s, 7,747 iterations, 88.45; warm + monotone from
#: ``mu_init`` 1e-3: 89.0 s, 8,786 iterations, 91.45; cold + adaptive: 61.7 s, 6,355, 89.40
#: (the linearized problems have several local optima, so the day cost moves by ~1 %).
LIN_WARM_DUALS = False
#: IPOPT options of a *robust* solve (cyipopt persistent, under the user's options): a cold start
#: (no multipliers, IPOPT's default ``mu_init`` and bound pushes) with the adaptive barrier
#: update. Used instead of the warm start when the warm start is far from what the previous
#: solve predicted (:data:`WARM_START_SURPRISE`), and for one re-solve of a solve that failed
#: with a retryable status (:data:`RETRY_STATUSES`) from the normal start. The warm-start
#: settings (``mu_init`` 1e-6, bound pushes 1e-8, monotone) make IPOPT take tiny steps along the
#: bounds when the optimum has moved far: on the EnergyPlus plant the offset-free MPC's estimate
#: changes sign from step to step in DR hours, the shifted plan re-simulated under the new
#: estimate costs up to 27× what the previous solve predicted for the same steps, and those
#: solves took 100–370 warm iterations (and the 500-iteration cap on other days); the robust
#: start solves them in 20–90 (benchmarks/mpc_solve_time.py, ``--plant energyplus``).
ROBUST_OPTIONS: dict[str, Any] = {"mu_strategy": "adaptive"}
#: a warm start whose predicted cost over the steps it shares with the previous solve differs
#: from the cost that solve predicted for them by more than this factor (either way) is replaced
#: by a robust (cold) start. On the ROM itself the two agree to the solver tolerance (ratio
#: 1 ± 1e-4: MPC-ROM never changes its start there); on a mismatched plant they part when the
#: measured state or the disturbance estimate moves the optimum
WARM_START_SURPRISE = 1.2
#: ... and by more than this much (cost units; a stage costs ~0.1–1): costs near zero (DR hours
#: without energy weight, inside the band) do not make a ratio
WARM_START_SURPRISE_ABS = 1e-2
#: IPOPT statuses after which one robust re-solve is tried before the solve counts as failed:
#: iteration cap, restoration failure, step computation error, search direction too small,
#: diverging iterates, invalid number (not the time limits, not infeasibility)
RETRY_STATUSES: frozenset[int] = frozenset({-1, -2, -3, 3, 4, -13})
_OK_TERMINATIONS = (TerminationCondition.optimal, TerminationCondition.locallyOptimal)


class SolveError(RuntimeError):
    """A solve that did not return a usable (converged, finite) solution."""


def solver_available(name: str) -> bool:
    """Whether solver ``name`` (one of :data:`SOLVERS`) can run here."""
    if name not in SOLVERS:
        raise ValueError(f"unknown solver {name!r}; choose from {SOLVERS}")
    try:
        if name == "ripopt":
            return _ripopt_executable() is not None
        if name == "ipopt":
            return shutil.which("ipopt") is not None
        import cyipopt  # noqa: F401
        from pyomo.contrib.pynumero.asl import AmplInterface

        return bool(AmplInterface.available())
    except Exception:
        return False


def default_solver() -> str:
    """``"cyipopt"`` (real IPOPT) when installed, else ``"ripopt"``."""
    return "cyipopt" if solver_available("cyipopt") else "ripopt"


def describe_solver(name: str) -> str:
    """One line naming the solver in use (and the IPOPT version for cyipopt)."""
    if name == "cyipopt":
        try:
            import cyipopt

            ver = ".".join(map(str, cyipopt.IPOPT_VERSION))
        except Exception:  # pragma: no cover
            ver = "?"
        return f"IPOPT {ver} in-process (cyipopt + PyNumero ASL)"
    if name == "ripopt":
        return (
            f"ripopt (pyomo-ripopt bundled binary {_ripopt_executable()}); IPOPT not installed: run ci/install_ipopt.sh"
        )
    return f"ipopt executable {shutil.which('ipopt')}"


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
    """Outcome of one solve: objective, solver code/message, wall times [s], iterations.

    ``setup_time``: writing the problem's numbers (bounds and warm start arrays, or Pyomo
    values + NL file); ``solve_time``: the solver call (incl. derivative evaluations);
    ``load_time``: reading the solution back. ``start`` (cyipopt persistent): ``"warm"``
    (shifted multipliers), ``"cold"``, ``"robust"`` (a cold robust start instead of a warm
    start far from the previous prediction) or ``"retry"`` (the first attempt failed; the
    robust re-solve converged); ``iterations`` counts every attempt.
    """

    objective: float
    code: int
    message: str
    setup_time: float
    solve_time: float
    load_time: float = 0.0
    iterations: int = -1
    start: str = ""

    @property
    def write_time(self) -> float:  # name of the setup phase in earlier versions
        return self.setup_time


def nlp_stage_costs(data: ProblemData, sol: dict[str, np.ndarray]) -> np.ndarray:
    """The model's stage costs ``(N,)`` (:func:`~.mpc_model.build_mpc_model`) at ``sol``."""
    k1, k2, k3 = C.KAPPA
    v, u, e, P = sol["v"], sol["u"], sol["e"], sol["P"]
    disc = (v + 2.0 * u + u * u).sum(-1)
    return data.w[:, 0] * k1 * disc + data.w[:, 1] * k2 * C.DT_HOURS * P + data.w[:, 2] * k3 * e * e


def nlp_objective(data: ProblemData, sol: dict[str, np.ndarray]) -> float:
    """The model's objective (:func:`~.mpc_model.build_mpc_model`) at solution ``sol``."""
    return float(nlp_stage_costs(data, sol).sum())


class PyomoSolver:
    """One NLP solver bound to one MPC model: ``bind(handles)`` once, then
    ``solve(data, shift) -> dict of solution arrays`` (or :class:`SolveError`).

    Args:
        name: one of :data:`SOLVERS` or ``"auto"`` (:func:`default_solver`).
        options: overrides of :data:`DEFAULT_SOLVER_OPTIONS` (IPOPT option names).
        linearized: the model is MPC-LIN's: solves start cold (:data:`LIN_WARM_DUALS`).
        interface: ``"persistent"`` (default) or ``"factory"`` (module docstring).
        time_limit: time limit per solve [s]: IPOPT ``max_cpu_time`` for the in-process
            ``cyipopt`` (CPU seconds of this process, so a loaded machine does not turn slow
            solves into failures), ``max_wall_time`` for the executables.

    Attributes:
        last_info: :class:`SolveInfo` of the latest successful solve.
        last_iterate: ``{"m_dot": (N, 5), "T_da": (N,)}`` of the last *failed* solve's final
            iterate when finite (the controller's next warm start), else None.
        warm_duals: pass the shifted multipliers of the previous solve (cyipopt).
    """

    def __init__(
        self,
        name: str = "auto",
        options: dict[str, Any] | None = None,
        interface: str | None = None,
        time_limit: float | None = None,
        linearized: bool = False,
    ) -> None:
        if name == "auto":
            name = default_solver()
        if name not in SOLVERS:
            raise ValueError(f"unknown solver {name!r}; choose from {SOLVERS} or 'auto'")
        if interface is None:
            interface = "persistent" if (name == "cyipopt" or _appsi_available()) else "factory"
        if interface not in ("persistent", "factory"):
            raise ValueError(f"interface must be 'persistent' or 'factory', got {interface!r}")
        if interface == "persistent" and name != "cyipopt" and not _appsi_available():
            raise RuntimeError("the persistent interface of the executables needs Pyomo's compiled APPSI extension")
        self.name = name
        self.interface = interface
        self.options = {**DEFAULT_SOLVER_OPTIONS[name], **(options or {})}
        #: options of warm-started solves (cyipopt persistent), under ``options``
        self.warm_options = dict(WARM_START_OPTIONS)
        #: options of robust solves (cyipopt persistent), over the defaults, under the user's options
        self.robust_options = {**DEFAULT_SOLVER_OPTIONS[name], **ROBUST_OPTIONS, **(options or {})}
        #: warm starts replaced by a robust start (:data:`WARM_START_SURPRISE`; None: never)
        self.warm_start_surprise: float | None = WARM_START_SURPRISE
        #: robust re-solves after a failed attempt (:data:`RETRY_STATUSES`)
        self.retry = True
        self.time_limit = time_limit
        self.warm_duals = LIN_WARM_DUALS if linearized else True
        self.last_info: SolveInfo | None = None
        self.last_iterate: dict[str, np.ndarray] | None = None
        self._h: ModelHandles | None = None
        self._clear()

    def _clear(self) -> None:
        self._nlp = None
        self._idx: dict[str, np.ndarray] = {}
        self._data_idx: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        self._cidx: dict[str, np.ndarray] = {}
        self._lb0 = self._ub0 = self._x_init = None
        self._duals: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._prev_stage: np.ndarray | None = None  # stage costs the previous solve predicted
        self._shift_maps: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._writer = None
        self._tmpdir: str | None = None
        self._factory = None

    def __del__(self) -> None:
        if getattr(self, "_tmpdir", None) is not None:
            shutil.rmtree(self._tmpdir, ignore_errors=True)

    def __getstate__(self) -> dict:  # picklable before use (parallel evaluation)
        st = dict(self.__dict__)
        st.update(
            _h=None,
            _nlp=None,
            _idx={},
            _data_idx={},
            _cidx={},
            _lb0=None,
            _ub0=None,
            _x_init=None,
            _duals=None,
            _prev_stage=None,
            _shift_maps={},
            _writer=None,
            _tmpdir=None,
            _factory=None,
            last_iterate=None,
        )
        return st

    def available(self) -> bool:
        return solver_available(self.name)

    def describe(self) -> str:
        return describe_solver(self.name) + f", {self.interface} interface"

    def reset_warm_start(self) -> None:
        """Forget the previous solve's multipliers and prediction (new episode)."""
        self._duals = None
        self._prev_stage = None
        self.last_iterate = None

    def _opts(self, robust: bool = False) -> dict[str, Any]:
        o = dict(self.robust_options if robust else self.options)
        if self.name != "cyipopt":
            o.pop("fixed_variable_treatment", None)
        if self.time_limit is not None:
            # in-process IPOPT: a CPU-time limit (robust to a loaded machine); executables: wall
            o["max_cpu_time" if self.name == "cyipopt" else "max_wall_time"] = float(self.time_limit)
        return o

    # ------------------------------------------------------------------ binding
    def bind(self, handles: ModelHandles) -> None:
        """Attach the model (its handles); the PyNumero NLP is built lazily at the first solve."""
        if handles is not self._h:
            self._clear()
            self._h = handles

    def _build_pynumero(self) -> None:
        """Build the ASL problem once (data variables unfixed) and its reduction to the
        decision variables (:class:`~.mpc_ipopt.ReducedNLP`): IPOPT never sees the data."""
        from pyomo.contrib.pynumero.interfaces.pyomo_nlp import PyomoNLP

        from .mpc_ipopt import ReducedNLP

        h = self._h
        assert h is not None
        data_vars = [v for name in h.data_names() for v in h.flat(name)]
        frozen = [v for v in (x for name in FROZEN_VARS for x in h.flat(name)) if v.fixed]
        for v in data_vars + frozen:
            v.unfix()
        try:
            nlp = PyomoNLP(h.model)
        finally:
            for v in data_vars + frozen:
                v.fix()
        pos = {id(v): j for j, v in enumerate(nlp.get_pyomo_variables())}
        nlp_idx: dict[str, np.ndarray] = {}
        for name in h.data_names() + STEP_VARS:
            shape = np.shape(np.asarray([[0.0] * len(r) if isinstance(r, list) else 0.0 for r in h.var[name]]))
            j = np.asarray([pos.get(id(v), -1) for v in h.flat(name)], dtype=np.int64).reshape(shape)
            if name in STEP_VARS and np.any(j < 0):
                raise RuntimeError(f"MPC model: decision variable {name} missing from the NLP")
            nlp_idx[name] = j
        # data variables that multiply a zero ROM coefficient vanish from the problem:
        # (flat positions in the data array, NLP indices) of those that remain
        self._data_idx = {}
        for name in h.data_names():
            j = nlp_idx[name].reshape(-1)
            keep = np.nonzero(j >= 0)[0]
            self._data_idx[name] = (keep, j[keep])
        free = np.sort(np.concatenate([nlp_idx[name].reshape(-1) for name in STEP_VARS]))
        n_data = sum(j.size for _, j in self._data_idx.values())
        if free.size + n_data != nlp.n_primals() or np.any(np.diff(free) <= 0):
            raise RuntimeError("MPC model: NLP variables are not exactly the decision plus the data variables")
        rnlp = ReducedNLP(nlp, free)
        red = np.full(nlp.n_primals(), -1, dtype=np.int64)
        red[free] = np.arange(free.size)
        self._idx = {name: red[nlp_idx[name]] for name in STEP_VARS}  # positions among the decision variables
        for name in STEP_CONS:
            c = h.con[name]
            flat = [x for row in c for x in row] if isinstance(c[0], list) else list(c)
            shape = (h.n_steps, len(c[0])) if isinstance(c[0], list) else (h.n_steps,)
            self._cidx[name] = np.asarray(nlp.get_constraint_indices(flat), dtype=np.int64).reshape(shape)
        self._nlp = rnlp
        self._x_init = nlp.init_primals()[free].copy()
        self._lb0, self._ub0 = nlp.primals_lb()[free].copy(), nlp.primals_ub()[free].copy()
        self._duals, self._prev_stage, self._shift_maps = None, None, {}

    def update_bounds_from_model(self) -> None:
        """Re-read the decision variables' bounds from the Pyomo model (after ``setlb``/
        ``setub`` on the model; the persistent PyNumero problem keeps its own copy)."""
        if self._nlp is None or self._h is None:
            return
        for name in STEP_VARS:
            for var, j in zip(self._h.flat(name), self._idx[name].reshape(-1)):
                self._lb0[j] = -np.inf if var.lb is None else var.lb
                self._ub0[j] = np.inf if var.ub is None else var.ub

    def _shift_map(self, d: int) -> tuple[np.ndarray, np.ndarray]:
        """Index maps (variables, constraints): entry j of a new solve inherits the multiplier
        of entry ``map[j]`` of the solve ``d`` steps earlier (same component, step k + d)."""
        if d not in self._shift_maps:
            N = self._h.n_steps
            src_k = np.minimum(np.arange(N) + d, N - 1)
            vmap = np.arange(self._nlp.n)
            cmap = np.arange(self._nlp.m)
            for name in STEP_VARS:
                j = self._idx[name]
                vmap[j] = j[src_k]
            for name in STEP_CONS:
                j = self._cidx[name]
                cmap[j] = j[src_k]
            self._shift_maps[d] = (vmap, cmap)
        return self._shift_maps[d]

    # ------------------------------------------------------------------ persistent PyNumero
    def _warm_start_surprised(self, data: ProblemData, shift: int) -> bool:
        """Whether the warm start of ``data`` and what the previous solve predicted for the steps
        they share (``shift`` steps later) differ in cost by more than the factor
        :attr:`warm_start_surprise` (either way: both mean the optimum has moved)."""
        prev = self._prev_stage
        if self.warm_start_surprise is None or prev is None or not (1 <= shift < prev.size):
            return False
        predicted = float(prev[shift:].sum())
        warm = float(nlp_stage_costs(data, data.step_values())[: prev.size - shift].sum())
        return max(warm, predicted) > self.warm_start_surprise * min(warm, predicted) + WARM_START_SURPRISE_ABS

    def _solve_pynumero(
        self, data: ProblemData, shift: int
    ) -> tuple[dict[str, np.ndarray], float, int, str, int, float, float, str]:
        t0 = time.perf_counter()
        if self._nlp is None:
            self._build_pynumero()
        rnlp, idx = self._nlp, self._idx
        for name, val in data.data_values().items():
            keep, j = self._data_idx[name]
            rnlp.set_data(j, np.asarray(val, dtype=np.float64).reshape(-1)[keep])
        x0 = self._x_init.copy()
        lb, ub = self._lb0.copy(), self._ub0.copy()
        for name, val in data.step_values().items():
            x0[idx[name]] = val
        if data.n < self._h.n_steps:  # freeze the tail
            for name in FROZEN_VARS:
                j = idx[name][data.n :]
                lb[j] = ub[j] = x0[j]
        x0 = np.clip(x0, lb, ub)
        start = "cold"
        duals = None
        if self.warm_duals and self._duals is not None and shift >= 1:
            if self._warm_start_surprised(data, shift):
                start = "robust"
            else:
                vmap, cmap = self._shift_map(int(shift))
                lam, zl, zu = self._duals
                duals, start = (lam[cmap], zl[vmap], zu[vmap]), "warm"
        t_setup = time.perf_counter() - t0
        t_solve, iters, first_msg = 0.0, 0, ""
        cpu0 = time.process_time()
        while True:
            t1 = time.perf_counter()
            robust = start in ("robust", "retry")
            opts = {"sb": "yes", **self._opts(robust)}
            if start == "warm":
                opts = {**self.warm_options, **opts}
            if start == "retry" and self.time_limit is not None:  # the limit holds for the whole solve
                opts["max_cpu_time"] = max(float(self.time_limit) - (time.process_time() - cpu0), 1e-3)
            prob = rnlp.problem(lb, ub, opts)
            t2 = time.perf_counter()
            gc_was_enabled = gc.isenabled()
            gc.disable()  # the solve allocates no cycles; collections would rescan the Pyomo model
            try:
                if duals is None:
                    x, info = prob.solve(x0)
                else:
                    x, info = prob.solve(x0, lagrange=duals[0], zl=duals[1], zu=duals[2])
            finally:
                if gc_was_enabled:
                    gc.enable()
                prob.close()
            t3 = time.perf_counter()
            t_setup += t2 - t1
            t_solve += t3 - t2
            iters += rnlp.iterations
            status = int(info["status"])
            msg = info["status_msg"]
            msg = (msg.decode() if isinstance(msg, bytes) else str(msg)) + f" after {rnlp.iterations} iterations"
            x = np.asarray(x, dtype=np.float64)
            ok = status in (0, 1) and bool(np.all(np.isfinite(x)))
            if ok or robust or not self.retry or status not in RETRY_STATUSES:
                break
            if self.time_limit is not None and time.process_time() - cpu0 >= float(self.time_limit):
                break
            first_msg, start, duals = msg, "retry", None  # one robust re-solve from the same start
        # IPOPT: 0 = Solve_Succeeded, 1 = Solved_To_Acceptable_Level; map to AMPL codes
        code = 0 if status in (0, 1) else (200 if status == 2 else (400 if status in (-1, -4, -5) else 500))
        if first_msg:
            msg += f" (robust re-solve; the first attempt: {first_msg})"
        sol = {name: x[idx[name]] for name in STEP_VARS}
        if 0 <= code <= 99 and np.all(np.isfinite(x)):
            self._duals = (
                np.asarray(info["mult_g"], float),
                np.asarray(info["mult_x_L"], float),
                np.asarray(info["mult_x_U"], float),
            )
            self._prev_stage = nlp_stage_costs(data, sol)
        else:
            self._duals = self._prev_stage = None
        return sol, float(info["obj_val"]), code, msg, iters, t_setup, t_solve, start

    # ------------------------------------------------------------------ NL-file executables
    def _solve_executable(self, data: ProblemData) -> tuple[dict[str, np.ndarray] | None, int, str, float, float]:
        from pyomo.contrib.appsi.writers import NLWriter
        from pyomo.contrib.solver.solvers.asl_sol_reader import parse_asl_sol_file

        t0 = time.perf_counter()
        h = self._h
        h.write(data)
        if self._tmpdir is None:
            self._tmpdir = tempfile.mkdtemp(prefix="mpc_nl_")
        if self._writer is None:
            self._writer = NLWriter()
            self._writer.config.symbolic_solver_labels = False
        nl = os.path.join(self._tmpdir, "mpc.nl")
        self._writer.write(h.model, nl)
        t1 = time.perf_counter()
        exe = _ripopt_executable() if self.name == "ripopt" else shutil.which("ipopt")
        if exe is None:
            raise SolveError(f"{self.name} executable not found")
        sol_path = nl[:-3] + ".sol"
        if os.path.exists(sol_path):
            os.remove(sol_path)
        cmd = [exe, nl, "-AMPL"] + [f"{k}={v}" for k, v in self._opts().items()]
        timeout = None if self.time_limit is None else 2.0 * self.time_limit + 10.0
        try:
            out = subprocess.run(
                cmd, stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, timeout=timeout, check=False, text=True
            ).stdout
        except (subprocess.TimeoutExpired, OSError) as e:
            raise SolveError(f"{self.name}: {type(e).__name__}: {e}") from e
        if not os.path.exists(sol_path):
            raise SolveError(f"{self.name}: no .sol file written")
        with open(sol_path) as f:
            res = parse_asl_sol_file(f)
        msg = (res.message or "").strip()
        m = re.search(r"after (\d+) iterations", out or "")
        if m:
            msg += f" after {m.group(1)} iterations"
        code = int(res.solve_code if res.solve_code is not None else -1)
        x = np.asarray(list(res.primals or []), dtype=np.float64)
        variables = self._writer.get_ordered_vars()
        t2 = time.perf_counter()
        if len(x) != len(variables) or not np.all(np.isfinite(x)):
            if 0 <= code <= 99:
                raise SolveError(
                    f"{self.name}: {len(x)} primal values for {len(variables)} variables or non-finite values"
                )
            return None, code, msg, t1 - t0, t2 - t1
        if 0 <= code <= 99:
            for v, val in zip(variables, x.tolist()):
                v.set_value(val, skip_validation=True)
            return h.read(), code, msg, t1 - t0, t2 - t1
        pos = {id(v): j for j, v in enumerate(variables)}
        it = {}
        for name in ("m_dot", "T_da"):
            flat = h.flat(name)
            vals = [x[pos[id(v)]] if id(v) in pos else np.nan for v in flat]
            it[name] = np.asarray(vals).reshape(np.shape(data.step_values()[name]))
        return it, code, msg, t1 - t0, t2 - t1

    # ------------------------------------------------------------------ SolverFactory
    def _solve_factory(self, data: ProblemData) -> tuple[dict[str, np.ndarray] | None, int, str, float, float]:
        t0 = time.perf_counter()
        self._h.write(data)
        model = self._h.model
        if self._factory is None:
            if self.name == "ripopt":
                import pyomo_ripopt  # noqa: F401
            self._factory = pyo.SolverFactory(self.name)
        t1 = time.perf_counter()
        if self.name == "cyipopt":
            res = self._factory.solve(model, tee=False, load_solutions=False, options={"sb": "yes", **self._opts()})
        else:
            self._factory.options.update(self._opts())
            res = self._factory.solve(model, tee=False, load_solutions=False)
        term = res.solver.termination_condition
        if term not in _OK_TERMINATIONS or res.solver.status not in (SolverStatus.ok, SolverStatus.warning):
            return None, 500, f"status {res.solver.status}, termination {term}", t1 - t0, time.perf_counter() - t1
        model.solutions.load_from(res)
        return self._h.read(), 0, str(term), t1 - t0, time.perf_counter() - t1

    # ------------------------------------------------------------------ main
    def solve(self, data: ProblemData, shift: int = 1) -> dict[str, np.ndarray]:
        """Solve the bound model for ``data``; returns the solution arrays of
        :data:`~.mpc_model.STEP_VARS` (``(N, 5)`` / ``(N,)``, ``T[k]`` = end of step k).

        Args:
            shift: steps since the previous solve (dual warm start, cyipopt persistent).
        Raises:
            SolveError: not converged, failed, non-finite.
        """
        if self._h is None:
            raise RuntimeError("PyomoSolver.solve before bind(handles)")
        self.last_iterate = None
        start = ""
        if self.name == "cyipopt" and self.interface == "persistent":
            sol, obj, code, msg, iters, t_set, t_solve, start = self._solve_pynumero(data, shift)
        else:
            fn = self._solve_factory if self.interface == "factory" else self._solve_executable
            sol, code, msg, t_set, t_solve = fn(data)
            m = re.search(r"after (\d+) iterations", msg)
            iters = int(m.group(1)) if m else -1
            obj = nlp_objective(data, sol) if (sol is not None and 0 <= code <= 99) else float("nan")
        t3 = time.perf_counter()
        if not (0 <= code <= 99):
            if sol is not None and np.all(np.isfinite(sol["m_dot"])) and np.all(np.isfinite(sol["T_da"])):
                self.last_iterate = {"m_dot": np.asarray(sol["m_dot"]), "T_da": np.asarray(sol["T_da"])}
            raise SolveError(f"{self.name}: solve code {code} ({msg})")
        if not all(np.all(np.isfinite(v)) for v in sol.values()):
            raise SolveError(f"{self.name}: non-finite primal values")
        if not np.isfinite(obj):
            raise SolveError(f"{self.name}: non-finite objective {obj}")
        self.last_info = SolveInfo(obj, code, msg, t_set, t_solve, time.perf_counter() - t3, iters, start)
        return sol
