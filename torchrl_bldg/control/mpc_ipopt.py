"""The MPC's persistent IPOPT problem: the ASL NLP of the Pyomo model, reduced to its
decision variables, handed to cyipopt without per-solve rebuilding.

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
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
from pyomo.contrib.pynumero.exceptions import PyNumeroEvaluationError


class ReducedNLP:
    """Callbacks (cyipopt ``problem_obj``) of the NLP restricted to the variables ``free``.

    Args:
        nlp: the PyNumero NLP (all variables, data variables included).
        free: NLP indices of the decision variables, strictly increasing.

    Per solve: :meth:`set_data` (values of the other variables), then :meth:`problem`
    with the decision variables' bounds gives a ``cyipopt.Problem`` to ``solve``.
    Attributes: ``n`` (decision variables), ``m`` (constraints), ``iterations`` (of the
    latest solve, from IPOPT's intermediate callback).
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

    # ------------------------------------------------------------------ per solve
    def set_data(self, idx: np.ndarray, values: np.ndarray) -> None:
        """Values of non-decision variables at NLP indices ``idx`` (pinned for the next solves)."""
        self._full[idx] = values
        self._x[:] = np.nan  # force the next evaluation to push the full vector

    def problem(self, lb: np.ndarray, ub: np.ndarray, options: dict[str, Any]):
        """A ``cyipopt.Problem`` over the decision variables with bounds ``lb``/``ub``."""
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
