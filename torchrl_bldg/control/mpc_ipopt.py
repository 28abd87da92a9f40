"""The MPC's persistent IPOPT problem: the ASL NLP of the Pyomo model, reduced to its
decision variables, handed to IPOPT without per-solve rebuilding.

:class:`ReducedNLP` wraps one PyNumero :class:`~pyomo.contrib.pynumero.interfaces.pyomo_nlp.PyomoNLP`
(built once per controller from :func:`~.mpc_model.build_mpc_model` with its data
variables unfixed). IPOPT sees only the decision variables (``n_free``); the data
variables (measured state, forecasts, weights, band, P̄, MPC-LIN's expansion point) are
written into the full primal vector before each solve and never reach IPOPT. Compared
with PyNumero's generic ``CyIpoptNLP`` wrapper, per solve this avoids

* evaluating the Jacobian and Hessian once more to learn their structure (cached here);
* passing ~800 pinned data variables through IPOPT's fixed-variable elimination;
* copying their Jacobian/Hessian entries through cyipopt's element-wise copy loops.

The maths is untouched: every function value and derivative is the ASL's exact sparse
evaluation of the Pyomo model; columns of data variables are dropped, nothing else.

IPOPT is called through its C interface (:class:`CProblem`, ``ctypes``) in the very library
cyipopt loaded, so the iterates are cyipopt's: cyipopt's Cython callbacks copy every Jacobian
and Hessian entry through a Python-level index (about 1 ms per Jacobian of the (3,3) ROM's
model, 14 % of a solve's instructions), the C-interface callbacks copy the arrays with one
``memmove``. Where that library cannot be located (not Linux, another IPOPT build), the same
callbacks run through ``cyipopt.Problem`` (``backend="cyipopt"``).
"""

from __future__ import annotations

import ctypes
import logging
import sys
from typing import Any, Callable

import numpy as np
from pyomo.contrib.pynumero.exceptions import PyNumeroEvaluationError

logger = logging.getLogger(__name__)

#: IPOPT's ``ApplicationReturnStatus`` codes and their names (IpReturnCodes_inc.h)
IPOPT_STATUS: dict[int, str] = {
    0: "Solve_Succeeded",
    1: "Solved_To_Acceptable_Level",
    2: "Infeasible_Problem_Detected",
    3: "Search_Direction_Becomes_Too_Small",
    4: "Diverging_Iterates",
    5: "User_Requested_Stop",
    6: "Feasible_Point_Found",
    -1: "Maximum_Iterations_Exceeded",
    -2: "Restoration_Failed",
    -3: "Error_In_Step_Computation",
    -4: "Maximum_CpuTime_Exceeded",
    -5: "Maximum_WallTime_Exceeded",
    -10: "Not_Enough_Degrees_Of_Freedom",
    -11: "Invalid_Problem_Definition",
    -12: "Invalid_Option",
    -13: "Invalid_Number_Detected",
    -100: "Unrecoverable_Exception",
    -101: "NonIpopt_Exception_Thrown",
    -102: "Insufficient_Memory",
    -199: "Internal_Error",
}
#: messages of the statuses a solve reports (the wording of cyipopt's, which the fallback log shows)
_STATUS_MSG = {
    0: "Algorithm terminated successfully at a locally optimal point, satisfying the convergence tolerances",
    1: "Algorithm stopped at a point that was converged, not to 'desired' tolerances, but to 'acceptable' tolerances",
    2: "Algorithm converged to a point of local infeasibility. Problem may be infeasible.",
    -1: "Maximum number of iterations exceeded (can be specified by an option).",
    -4: "Maximum CPU time exceeded.",
    -5: "Maximum wall time exceeded.",
}

_c_int, _c_double, _c_bool, _vp = ctypes.c_int, ctypes.c_double, ctypes.c_bool, ctypes.c_void_p
# the callbacks of IpStdCInterface.h (IPOPT 3.14: ipindex = int, ipnumber = double, bool);
# pointers as void* (Python ints; NULL = None)
_EVAL_F = ctypes.CFUNCTYPE(_c_bool, _c_int, _vp, _c_bool, _vp, _vp)
_EVAL_GRAD_F = ctypes.CFUNCTYPE(_c_bool, _c_int, _vp, _c_bool, _vp, _vp)
_EVAL_G = ctypes.CFUNCTYPE(_c_bool, _c_int, _vp, _c_bool, _c_int, _vp, _vp)
_EVAL_JAC_G = ctypes.CFUNCTYPE(_c_bool, _c_int, _vp, _c_bool, _c_int, _c_int, _vp, _vp, _vp, _vp)
_EVAL_H = ctypes.CFUNCTYPE(_c_bool, _c_int, _vp, _c_bool, _c_double, _c_int, _vp, _c_bool, _c_int, _vp, _vp, _vp, _vp)
_INTERMEDIATE = ctypes.CFUNCTYPE(
    _c_bool, _c_int, _c_int, *([_c_double] * 8), _c_int, _vp
)  # alg_mod, iter_count, obj, inf_pr, inf_du, mu, d_norm, reg, alpha_du, alpha_pr, ls_trials
_LIB: list = []  # [ctypes.CDLL or None] once looked up


def ipopt_c_library():
    """The IPOPT shared library cyipopt runs (its C interface through ``ctypes``), or None.

    Found among the libraries loaded into this process once ``cyipopt`` is imported (Linux
    ``/proc/self/maps``), so it is exactly cyipopt's IPOPT build; None elsewhere and for an
    IPOPT before 3.14 (whose C interface returns ``int``, not ``bool``)."""
    if _LIB:
        return _LIB[0]
    lib = None
    try:
        import cyipopt  # (loads libipopt)

        if sys.platform.startswith("linux") and tuple(cyipopt.IPOPT_VERSION) >= (3, 14):
            with open("/proc/self/maps") as f:
                paths = {line.split()[-1] for line in f if "libipopt" in line and "/" in line}
            for path in sorted(paths):
                cand = ctypes.CDLL(path)
                if all(hasattr(cand, fn) for fn in ("CreateIpoptProblem", "IpoptSolve", "SetIntermediateCallback")):
                    lib = cand
                    break
        if lib is not None:
            lib.CreateIpoptProblem.restype = _vp
            lib.CreateIpoptProblem.argtypes = [_c_int, _vp, _vp, _c_int, _vp, _vp, _c_int, _c_int, _c_int]
            lib.CreateIpoptProblem.argtypes += [_EVAL_F, _EVAL_G, _EVAL_GRAD_F, _EVAL_JAC_G, _EVAL_H]
            lib.FreeIpoptProblem.restype = None
            lib.FreeIpoptProblem.argtypes = [_vp]
            lib.AddIpoptStrOption.restype = _c_bool
            lib.AddIpoptStrOption.argtypes = [_vp, ctypes.c_char_p, ctypes.c_char_p]
            lib.AddIpoptNumOption.restype = _c_bool
            lib.AddIpoptNumOption.argtypes = [_vp, ctypes.c_char_p, _c_double]
            lib.AddIpoptIntOption.restype = _c_bool
            lib.AddIpoptIntOption.argtypes = [_vp, ctypes.c_char_p, _c_int]
            lib.SetIntermediateCallback.restype = _c_bool
            lib.SetIntermediateCallback.argtypes = [_vp, _INTERMEDIATE]
            lib.IpoptSolve.restype = _c_int
            lib.IpoptSolve.argtypes = [_vp] * 8
    except Exception as exc:  # pragma: no cover - depends on the installation
        logger.debug("IPOPT C interface not available (%s); using cyipopt.Problem", exc)
        lib = None
    _LIB.append(lib)
    return lib


class CProblem:
    """One IPOPT problem through the C interface, with the ``cyipopt.Problem`` methods the MPC
    uses (``add_option``, ``solve``, ``close``); callbacks are those of ``problem_obj``
    (:class:`ReducedNLP`), called with numpy arrays and copied back with ``memmove``."""

    def __init__(self, lib, cb: "_CCallbacks", lb: np.ndarray, ub: np.ndarray, cl: np.ndarray, cu: np.ndarray):
        self._lib, self._cb = lib, cb
        n, m = cb.n, cb.m
        lb, ub = np.ascontiguousarray(lb, dtype=np.float64), np.ascontiguousarray(ub, dtype=np.float64)
        cl, cu = np.ascontiguousarray(cl, dtype=np.float64), np.ascontiguousarray(cu, dtype=np.float64)
        self._keep = (lb, ub, cl, cu)
        self._p = lib.CreateIpoptProblem(
            n, lb.ctypes.data, ub.ctypes.data, m, cl.ctypes.data, cu.ctypes.data, cb.nele_jac, cb.nele_hess, 0,
            *cb.c_funcs,
        )  # fmt: skip
        if not self._p:
            raise RuntimeError("CreateIpoptProblem failed")
        lib.SetIntermediateCallback(self._p, cb.c_intermediate)

    def add_option(self, key: str, value: Any) -> None:
        k = key.encode()
        if isinstance(value, str):
            ok = self._lib.AddIpoptStrOption(self._p, k, value.encode())
        elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            ok = self._lib.AddIpoptIntOption(self._p, k, int(value))
        else:
            ok = self._lib.AddIpoptNumOption(self._p, k, float(value))
        if not ok:
            raise TypeError(f"Error while assigning an option: {key}={value!r}")

    def solve(self, x0: np.ndarray, lagrange=None, zl=None, zu=None) -> tuple[np.ndarray, dict]:
        n, m = self._cb.n, self._cb.m
        x = np.array(x0, dtype=np.float64).reshape(n)
        g = np.zeros(m)
        mult_g = np.zeros(m) if lagrange is None else np.array(lagrange, dtype=np.float64).reshape(m)
        mult_l = np.zeros(n) if zl is None else np.array(zl, dtype=np.float64).reshape(n)
        mult_u = np.zeros(n) if zu is None else np.array(zu, dtype=np.float64).reshape(n)
        obj = ctypes.c_double(0.0)
        self._cb.exception = None
        status = int(
            self._lib.IpoptSolve(
                self._p, x.ctypes.data, g.ctypes.data, ctypes.addressof(obj), mult_g.ctypes.data,
                mult_l.ctypes.data, mult_u.ctypes.data, None,
            )
        )  # fmt: skip
        if self._cb.exception is not None:
            exc, self._cb.exception = self._cb.exception, None
            raise exc
        msg = _STATUS_MSG.get(status, IPOPT_STATUS.get(status, f"IPOPT status {status}"))
        info = {"x": x, "g": g, "obj_val": obj.value, "mult_g": mult_g, "mult_x_L": mult_l, "mult_x_U": mult_u}
        info.update(status=status, status_msg=msg)
        return x, info

    def close(self) -> None:
        if self._p:
            self._lib.FreeIpoptProblem(self._p)
            self._p = None

    def __del__(self) -> None:
        self.close()


class _CCallbacks:
    """The C-interface callbacks of one :class:`ReducedNLP` (built once: ``ctypes`` function
    objects must outlive every problem that uses them). A PyNumero evaluation error returns
    false (IPOPT cuts the step, as cyipopt does); any other exception is raised after the solve."""

    def __init__(self, r: "ReducedNLP") -> None:
        self.r = r
        self.n, self.m = r.n, r.m
        self.nele_jac, self.nele_hess = int(r._jrow.size), int(r._hrow.size)
        self._x = np.zeros(self.n)
        self._y = np.zeros(self.m)
        self.exception: BaseException | None = None
        self.c_funcs = (
            _EVAL_F(self._f),
            _EVAL_G(self._g),
            _EVAL_GRAD_F(self._grad),
            _EVAL_JAC_G(self._jac),
            _EVAL_H(self._hess),
        )
        self.c_intermediate = _INTERMEDIATE(self._intermediate)

    def _xin(self, x: int) -> np.ndarray:
        ctypes.memmove(self._x.ctypes.data, x, 8 * self.n)
        return self._x

    @staticmethod
    def _out(ptr: int, values: np.ndarray, size: int) -> None:
        v = np.ascontiguousarray(values, dtype=np.float64)
        if v.size != size:
            raise ValueError(f"callback returned {v.size} values, IPOPT expects {size}")
        ctypes.memmove(ptr, v.ctypes.data, 8 * size)

    def _call(self, fn: Callable[[], None]) -> bool:
        try:
            fn()
            return True
        except Exception as exc:
            import cyipopt

            if not isinstance(exc, (cyipopt.CyIpoptEvaluationError, PyNumeroEvaluationError)):
                self.exception = exc
            return False

    def _f(self, n, x, new_x, obj, _ud) -> bool:
        return self._call(lambda: setattr(_c_double.from_address(obj), "value", self.r.objective(self._xin(x))))

    def _grad(self, n, x, new_x, out, _ud) -> bool:
        return self._call(lambda: self._out(out, self.r.gradient(self._xin(x)), self.n))

    def _g(self, n, x, new_x, m, out, _ud) -> bool:
        return self._call(lambda: self._out(out, self.r.constraints(self._xin(x)), self.m))

    def _jac(self, n, x, new_x, m, nele, irow, jcol, values, _ud) -> bool:
        if values is None:  # structure
            return self._call(lambda: (self._out_i(irow, self.r._jrow), self._out_i(jcol, self.r._jcol)))
        return self._call(lambda: self._out(values, self.r.jacobian(self._xin(x)), self.nele_jac))

    def _hess(self, n, x, new_x, obj_factor, m, lam, new_lam, nele, irow, jcol, values, _ud) -> bool:
        if values is None:
            return self._call(lambda: (self._out_i(irow, self.r._hrow), self._out_i(jcol, self.r._hcol)))

        def ev() -> None:
            ctypes.memmove(self._y.ctypes.data, lam, 8 * self.m)
            self._out(values, self.r.hessian(self._xin(x), self._y, obj_factor), self.nele_hess)

        return self._call(ev)

    @staticmethod
    def _out_i(ptr: int, idx: np.ndarray) -> None:
        v = np.ascontiguousarray(idx, dtype=np.int32)
        ctypes.memmove(ptr, v.ctypes.data, 4 * v.size)

    def _intermediate(self, alg_mod, iter_count, *rest) -> bool:
        self.r.iterations = int(iter_count)
        return True


class ReducedNLP:
    """Callbacks (cyipopt ``problem_obj``) of the NLP restricted to the variables ``free``.

    Args:
        nlp: the PyNumero NLP (all variables, data variables included).
        free: NLP indices of the decision variables, strictly increasing.

    Per solve: :meth:`set_data` (values of the other variables), then :meth:`problem`
    with the decision variables' bounds gives an IPOPT problem to ``solve``.
    Attributes: ``n`` (decision variables), ``m`` (constraints), ``iterations`` (of the
    latest solve, from IPOPT's intermediate callback), ``backend`` (see :meth:`problem`).
    """

    def __init__(self, nlp, free: np.ndarray) -> None:
        free = np.asarray(free, dtype=np.int64)
        if free.ndim != 1 or np.any(np.diff(free) <= 0):
            raise ValueError("free indices must be strictly increasing")
        self.nlp = nlp
        self.free = free
        self.n, self.m = int(free.size), int(nlp.n_constraints())
        self._full = nlp.init_primals().copy()
        n_all = self._full.size
        pos = np.full(n_all, -1, dtype=np.int64)
        pos[free] = np.arange(self.n)
        nlp.set_primals(self._full)
        jac = nlp.evaluate_jacobian()
        self._jac = jac
        self._jmask = pos[jac.col] >= 0
        self._jrow = np.ascontiguousarray(jac.row[self._jmask], dtype=np.int32)
        self._jcol = np.ascontiguousarray(pos[jac.col[self._jmask]], dtype=np.int32)
        hess = nlp.evaluate_hessian_lag()
        self._hess = hess
        self._hmask = (hess.row >= hess.col) & (pos[hess.row] >= 0) & (pos[hess.col] >= 0)
        self._hrow = np.ascontiguousarray(pos[hess.row[self._hmask]], dtype=np.int32)
        self._hcol = np.ascontiguousarray(pos[hess.col[self._hmask]], dtype=np.int32)
        self.cl = np.asarray(nlp.constraints_lb(), dtype=np.float64).copy()
        self.cu = np.asarray(nlp.constraints_ub(), dtype=np.float64).copy()
        self._x = np.full(self.n, np.nan)  # decision variables last written to the ASL
        self._y = np.full(self.m, np.nan)
        self._obj_factor = np.nan
        self.iterations = 0
        #: ``"auto"`` (C interface where available, else cyipopt), ``"c"`` or ``"cyipopt"``
        self.backend = "auto"
        self._ccb: _CCallbacks | None = None

    # ------------------------------------------------------------------ per solve
    def set_data(self, idx: np.ndarray, values: np.ndarray) -> None:
        """Values of non-decision variables at NLP indices ``idx`` (pinned for the next solves)."""
        self._full[idx] = values
        self._x[:] = np.nan  # force the next evaluation to push the full vector

    def problem(self, lb: np.ndarray, ub: np.ndarray, options: dict[str, Any], backend: str | None = None):
        """An IPOPT problem over the decision variables with bounds ``lb``/``ub``: a
        :class:`CProblem` (``backend="c"``, the default where :func:`ipopt_c_library` finds
        cyipopt's library) or a ``cyipopt.Problem`` (``"cyipopt"``); the same IPOPT either way."""
        backend = backend or self.backend
        lib = ipopt_c_library() if backend in ("auto", "c") else None
        if lib is None and backend == "c":
            raise RuntimeError("the IPOPT C interface is not available here")
        if lib is not None:
            if self._ccb is None:
                self._ccb = _CCallbacks(self)
            prob = CProblem(lib, self._ccb, lb, ub, self.cl, self.cu)
        else:
            import cyipopt

            prob = cyipopt.Problem(n=self.n, m=self.m, problem_obj=self, lb=lb, ub=ub, cl=self.cl, cu=self.cu)
        for k, v in options.items():
            prob.add_option(k, v)
        self.iterations = 0
        return prob

    # ------------------------------------------------------------------ cyipopt callbacks
    def _primals(self, x: np.ndarray) -> None:
        if not np.array_equal(x, self._x):
            self._full[self.free] = x
            self.nlp.set_primals(self._full)
            self._x[:] = x

    def _eval(self, fn: Callable, what: str, **kw):
        """``fn(**kw)``; an ASL evaluation error becomes cyipopt's, so IPOPT cuts the step."""
        try:
            return fn(**kw)
        except PyNumeroEvaluationError as exc:
            import cyipopt

            raise cyipopt.CyIpoptEvaluationError(f"error in {what} evaluation: {exc}") from exc

    def objective(self, x: np.ndarray) -> float:
        self._primals(x)
        return self._eval(self.nlp.evaluate_objective, "objective")

    def gradient(self, x: np.ndarray) -> np.ndarray:
        self._primals(x)
        return self._eval(self.nlp.evaluate_grad_objective, "gradient")[self.free]

    def constraints(self, x: np.ndarray) -> np.ndarray:
        self._primals(x)
        return self._eval(self.nlp.evaluate_constraints, "constraint")

    def jacobianstructure(self) -> tuple[np.ndarray, np.ndarray]:
        return self._jrow, self._jcol

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        self._primals(x)
        self._eval(self.nlp.evaluate_jacobian, "Jacobian", out=self._jac)
        return self._jac.data[self._jmask]

    def hessianstructure(self) -> tuple[np.ndarray, np.ndarray]:
        return self._hrow, self._hcol

    def hessian(self, x: np.ndarray, y: np.ndarray, obj_factor: float) -> np.ndarray:
        self._primals(x)
        if not np.array_equal(y, self._y):
            self.nlp.set_duals(y)
            self._y[:] = y
        if obj_factor != self._obj_factor:
            self.nlp.set_obj_factor(obj_factor)
            self._obj_factor = obj_factor
        self._eval(self.nlp.evaluate_hessian_lag, "Hessian", out=self._hess)
        return self._hess.data[self._hmask]

    def intermediate(self, alg_mod, iter_count, *rest) -> bool:
        self.iterations = int(iter_count)
        return True
