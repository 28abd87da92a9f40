"""Output-error (simulation-error) identification of the first-order ARX ROM.

The least-squares fit (:func:`torchrl_bldg.building.sysid.fit_arx`) minimizes the one-step
error; the env and MPC roll the ROM forward for a whole day. This module keeps the model
structure (n_a = n_b = 1, the Table I inputs, an offset) and re-identifies its parameters for
simulation accuracy: it minimizes the mean squared error of 24-hour free runs, one per
training day, each started from the measured midnight state and driven by the measured
actions and gains of that day. All five zones are simulated together (each zone's input holds
the other zones' *predicted* temperatures), with the differentiable torch
:class:`~torchrl_bldg.building.rom.ARXModel` in float64.

Optimizer: Levenberg–Marquardt (Marquardt's diagonal scaling) on the free-run residuals, with
the exact Jacobian by forward sensitivities through the whole roll-out (cross-checked against
``torch.func.jacfwd`` through :class:`ARXModel` in the tests), started from the least-squares
solution. No randomness, a fixed iteration cap and tolerance,
so a rerun on the same data gives the same parameters.

Identification for control (:func:`fit_arx_oe_blend`): the same optimizer on a weighted blend
of free-run criteria (:class:`OETerm`), e.g. the mean squared error of the ``n``-step free runs
started every few steps — the multi-step prediction error over the MPC's horizon — alone or
together with the 24-hour runs or the one-step error (a 1-step run from every row is the
one-step prediction). :func:`window_starts` gives the start rows of such runs inside a block.

Stability: ``a_i = A_MAX tanh(alpha_i)`` with ``A_MAX = 0.9999``, so ``|a_i| < 1`` per zone
holds for every iterate.
Regressors that are identically zero in the data (solar gains of the windowless core zone)
keep a coefficient of exactly 0, as in the least-squares fit.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
from torch.func import functional_call

from . import constants as C
from .rom import N_INPUTS, ARXModel, ARXParams, other_zones
from .rom_lagged import spectral_radius
from .sysid import Signals

#: per-zone parameter vector layout: [alpha (a = A_MAX tanh alpha), b (N_INPUTS), offset]
N_PER_ZONE = 1 + N_INPUTS + 1
#: bound of |a_i|: strictly below 1 even where tanh rounds to ±1.0 in float64
A_MAX = 1.0 - 1e-4
#: an initial |a_i| >= 1 (unstable least-squares start) is clipped to this before the fit
A_START_MAX = 0.99


@dataclass
class OEFitInfo:
    """What the output-error fit did (stored in ``ARXParams.meta['fit_info']``)."""

    iterations: int
    converged: bool
    cost_initial: float  # mean squared free-run error at the start [K²]
    cost_final: float  # [K²]
    wall_s: float
    cpu_s: float = float("nan")  # process CPU time (wall time is noisy on a shared machine)
    history: list[float] = field(default_factory=list)

    def to_dict(self) -> dict[str, Any]:
        return {
            "iterations": self.iterations,
            "converged": self.converged,
            "train_free_run_mse_K2_initial": self.cost_initial,
            "train_free_run_mse_K2_final": self.cost_final,
            "wall_s": round(self.wall_s, 2),
            "cpu_s": round(self.cpu_s, 2),
        }


def _pack(params: ARXParams) -> np.ndarray:
    """``(5 * N_PER_ZONE,)`` vector of the first-order model (a → atanh(a / A_MAX))."""
    if params.n_a != 1 or params.n_b != 1:
        raise ValueError(f"output-error fit needs n_a = n_b = 1, got n_a={params.n_a}, n_b={params.n_b}")
    a = np.clip(params.a[:, 0], -A_START_MAX, A_START_MAX)  # an unstable start is pulled inside |a| < 1
    rows = [
        np.concatenate([[np.arctanh(a[i] / A_MAX)], params.b[i, 0], [params.offset[i]]]) for i in range(params.n_zones)
    ]
    return np.concatenate(rows)


def _unpack(theta: np.ndarray, c_p: float) -> ARXParams:
    th = np.asarray(theta, dtype=np.float64).reshape(-1, N_PER_ZONE)
    return ARXParams(
        a=A_MAX * np.tanh(th[:, :1]), b=th[:, None, 1 : 1 + N_INPUTS].copy(), offset=th[:, -1].copy(), c_p=c_p
    )


def _buffers(theta: torch.Tensor, nz: int) -> dict[str, torch.Tensor]:
    """:class:`ARXModel` buffers (``first_order`` layout) as differentiable functions of ``theta``."""
    th = theta.reshape(nz, N_PER_ZONE)
    b = th[:, 1 : 1 + N_INPUTS]
    rows = []
    for i in range(nz):  # coupling[i, j] = coefficient of T^j in zone i (zero diagonal)
        cols, others = [], iter(range(4, N_INPUTS))
        for j in range(nz):
            cols.append(th.new_zeros(()) if j == i else b[i, next(others)])
        rows.append(torch.stack(cols))
    return {
        "a": A_MAX * torch.tanh(th[:, 0]),
        "b_out": b[:, 0],
        "b_hvac": b[:, 1],
        "b_solar": b[:, 2],
        "b_int": b[:, 3],
        "coupling": torch.stack(rows),
        "offset": th[:, -1],
    }


Runs = Sequence[tuple[Signals, Sequence[int]]]


class FreeRun:
    """Batched free runs of the ROM over a set of days, as a function of the parameters.

    Args:
        runs: ``[(signals, day_starts), ...]``; each run starts from ``signals.T[start - 1]``
            (the measured state at the start of row ``start``) and is driven by that trace's
            measured actions and gains. Runs of several traces are simulated as one batch.
        n_steps: steps per run (default one day).
        c_p: specific heat in Q_HVAC.
    """

    def __init__(self, runs: Runs, n_steps: int = C.STEPS_PER_DAY, c_p: float = C.C_P) -> None:
        parts: dict[str, list[np.ndarray]] = {
            k: [] for k in ("T0", "target", "m_dot", "T_da", "T_out", "Q_solar", "Q_int")
        }
        for sig, day_starts in runs:
            starts = np.asarray(day_starts, dtype=np.int64)
            if starts.size == 0:
                continue
            if starts.min() < 1 or starts.max() + n_steps > len(sig):
                raise ValueError(
                    f"free runs of {n_steps} steps from rows {starts.tolist()} leave the {len(sig)}-row trace"
                )
            idx = starts[None, :] + np.arange(n_steps)[:, None]  # (S, D)
            parts["T0"].append(sig.T[starts - 1])
            parts["target"].append(sig.T[idx])
            for k in ("m_dot", "T_da", "T_out", "Q_solar", "Q_int"):
                parts[k].append(getattr(sig, k)[idx])
        if not parts["T0"]:
            raise ValueError("free-run fit needs at least one day")

        def cat(k: str, ax: int) -> torch.Tensor:
            return torch.as_tensor(np.ascontiguousarray(np.concatenate(parts[k], axis=ax)), dtype=torch.float64)

        self.T0 = cat("T0", 0)  # (D, 5)
        self.target = cat("target", 1)  # (S, D, 5)
        self.m_dot, self.T_da, self.T_out = cat("m_dot", 1), cat("T_da", 1), cat("T_out", 1)
        self.Q_solar, self.Q_int = cat("Q_solar", 1), cat("Q_int", 1)
        self.n_steps, self.c_p = n_steps, c_p
        self.n_days = int(self.T0.shape[0])
        # the module whose forward is rolled out; its buffers are swapped for functions of theta
        zeros = ARXParams(np.zeros((C.N_ZONES, 1)), np.zeros((C.N_ZONES, 1, N_INPUTS)), np.zeros(C.N_ZONES), c_p=c_p)
        self.model = ARXModel(zeros, dtype=torch.float64)

    def _step(self, buf: dict[str, torch.Tensor], T: torch.Tensor, s: int) -> torch.Tensor:
        return functional_call(
            self.model, buf, (T, self.m_dot[s], self.T_da[s], self.T_out[s], self.Q_solar[s], self.Q_int[s])
        )

    def predict(self, theta: torch.Tensor) -> torch.Tensor:
        """Predicted temperatures ``(S, D, 5)`` [°C] (differentiable in ``theta``)."""
        buf = _buffers(theta, C.N_ZONES)
        T, out = self.T0, []
        for s in range(self.n_steps):
            T = self._step(buf, T, s)
            out.append(T)
        return torch.stack(out)

    def residuals(self, theta: torch.Tensor) -> torch.Tensor:
        """Flattened free-run errors [K], ``(S * D * 5,)``."""
        return (self.predict(theta) - self.target).reshape(-1)

    @torch.no_grad()
    def residuals_and_jacobian(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Residuals and their exact Jacobian ``(S * D * 5, 5 * N_PER_ZONE)`` by forward
        sensitivities ``dT[k]/dθ = A_k dT[k-1]/dθ + ∂f/∂θ|_k``.

        ``A_k = diag(a + b_hvac c_p ṁ[k]) + coupling`` is the step's state matrix and
        ``∂f_i/∂θ_i`` zone i's regressor row (``[(A_MAX - a_i²/A_MAX) T_i, u^i, 1]``, the one-step
        regression row evaluated on the *predicted* temperatures). Much cheaper than
        ``torch.func.jacfwd`` through the roll-out, with which it is cross-checked in the tests.
        """
        nz = C.N_ZONES
        buf = _buffers(theta, nz)
        a, b_hvac, coupling = buf["a"], buf["b_hvac"], buf["coupling"]
        others = [other_zones(i, nz) for i in range(nz)]
        oth = torch.as_tensor(others)  # (5, 4)
        D, P = self.n_days, nz * N_PER_ZONE
        T = self.T0
        S = T.new_zeros(D, nz, P)
        res, jac = [], []
        for s in range(self.n_steps):
            T_new = self._step(buf, T, s)
            q_hvac = self.c_p * self.m_dot[s] * (T - self.T_da[s].unsqueeze(-1))  # (D, 5)
            X = torch.cat(
                [
                    ((A_MAX - a * a / A_MAX) * T).unsqueeze(-1),  # da/dalpha · T
                    self.T_out[s][:, None, None].expand(D, nz, 1),
                    q_hvac.unsqueeze(-1),
                    self.Q_solar[s].unsqueeze(-1),
                    self.Q_int[s].unsqueeze(-1),
                    T[:, oth],  # (D, 5, 4): the other zones' temperatures in zone order
                    T.new_ones(D, nz, 1),
                ],
                dim=-1,
            )  # (D, 5, N_PER_ZONE)
            A = torch.diag_embed(a + b_hvac * self.c_p * self.m_dot[s]) + coupling  # (D, 5, 5)
            F = torch.diag_embed(X.transpose(1, 2)).permute(0, 2, 3, 1).reshape(D, nz, P)
            S = A @ S + F
            res.append(T_new - self.target[s])
            jac.append(S)
            T = T_new
        return torch.stack(res).reshape(-1), torch.stack(jac).reshape(-1, P)


def fixed_zero_mask(sig: Signals, rows: np.ndarray) -> np.ndarray:
    """``(5 * N_PER_ZONE,)`` bool: parameters whose regressor is identically zero on ``rows``
    (kept at exactly 0). Only gains can be identically zero (core zone's solar)."""
    mask = np.zeros((C.N_ZONES, N_PER_ZONE), dtype=bool)
    for i in range(C.N_ZONES):
        mask[i, 1 + 2] = not np.any(sig.Q_solar[rows, i] != 0.0)
        mask[i, 1 + 3] = not np.any(sig.Q_int[rows, i] != 0.0)
    return mask.reshape(-1)


def fit_arx_oe(
    runs: Runs,
    init: ARXParams,
    n_steps: int = C.STEPS_PER_DAY,
    max_iter: int = 200,
    rtol: float = 1e-12,
    progress: bool = False,
) -> tuple[ARXParams, OEFitInfo]:
    """Output-error fit of the first-order ARX ROM, started from ``init`` (least squares).

    Minimizes ``mean((T_free_run - T_measured)²)`` over the ``n_steps``-step free runs of
    ``runs`` (see :class:`FreeRun`) with Levenberg–Marquardt. Stops when an accepted step lowers
    the cost by less than ``rtol`` relative, when no damping gives a descent step, or after
    ``max_iter`` Jacobian evaluations (then ``info.converged`` is False).

    Runs on one torch thread (restored afterwards), so that the reductions, and with them
    the iterates, are the same bit for bit whatever the caller's thread setting.

    Returns the fitted parameters (``metrics``/``meta`` empty) and an :class:`OEFitInfo`.
    """
    return _fit_lm(
        lambda: (FreeRun(runs, n_steps, init.c_p), _free_mask(runs, n_steps)), init, max_iter, rtol, progress
    )


@dataclass(frozen=True)
class OETerm:
    """One term of a blended output-error criterion (:func:`fit_arx_oe_blend`): the mean squared
    error of the ``n_steps``-step free runs of ``runs`` (:class:`FreeRun`), times ``weight``."""

    runs: Runs
    n_steps: int
    weight: float = 1.0


class BlendedFreeRuns:
    """``Σ_t w_t mean(r_t²) / Σ_t w_t`` over the terms as the mean square of one residual vector:
    term ``t``'s residuals (and Jacobian rows) scaled by ``sqrt(w_t N / (N_t Σ w))`` (``N_t`` its
    residual count, ``N`` the total)."""

    def __init__(self, terms: Sequence[OETerm], c_p: float = C.C_P) -> None:
        if not terms:
            raise ValueError("a blended output-error criterion needs at least one term")
        if any(not np.isfinite(t.weight) or t.weight <= 0 for t in terms):
            raise ValueError(f"term weights must be > 0, got {[t.weight for t in terms]}")
        self.parts = [FreeRun(t.runs, t.n_steps, c_p) for t in terms]
        sizes = [fr.target.numel() for fr in self.parts]
        total_w, total_n = float(sum(t.weight for t in terms)), float(sum(sizes))
        self.weights = [t.weight / total_w for t in terms]
        self.scales = [float(np.sqrt(w * total_n / n)) for w, n in zip(self.weights, sizes)]

    def residuals_and_jacobian(self, theta: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        rs, js = zip(*(fr.residuals_and_jacobian(theta) for fr in self.parts))
        return (
            torch.cat([sc * r for sc, r in zip(self.scales, rs)]),
            torch.cat([sc * j for sc, j in zip(self.scales, js)]),
        )

    @torch.no_grad()
    def term_mse(self, theta: torch.Tensor) -> list[float]:
        """Each term's mean squared free-run error [K²] (unweighted)."""
        return [float(fr.residuals(theta).pow(2).mean()) for fr in self.parts]


def fit_arx_oe_blend(
    terms: Sequence[OETerm],
    init: ARXParams,
    max_iter: int = 200,
    rtol: float = 1e-12,
    progress: bool = False,
) -> tuple[ARXParams, OEFitInfo]:
    """:func:`fit_arx_oe` on the blend ``Σ_t w_t mean(r_t²) / Σ_t w_t`` of the terms'
    free-run criteria (:class:`BlendedFreeRuns`); one term of weight 1 is :func:`fit_arx_oe`'s
    criterion. ``info.cost_*`` are the blended costs."""

    def build() -> tuple[BlendedFreeRuns, np.ndarray]:
        obj = BlendedFreeRuns(terms, init.c_p)  # a parameter is fitted where any term's regressor is nonzero
        return obj, np.logical_or.reduce([_free_mask(t.runs, t.n_steps) for t in terms])

    return _fit_lm(build, init, max_iter, rtol, progress)


def window_starts(rows: np.ndarray, n_steps: int, every: int) -> list[int]:
    """Start rows of ``n_steps``-step runs every ``every`` rows inside the contiguous block
    ``rows``: ``rows[0], rows[0] + every, …`` while the run ends inside the block (so a run never
    reaches past it, e.g. into the validation days after the training month); a start at row 0
    (no measured state before it) is skipped."""
    rows = np.asarray(rows, dtype=np.int64)
    if n_steps < 1 or every < 1:
        raise ValueError(f"n_steps and every must be >= 1, got {n_steps}, {every}")
    if rows.size == 0:
        return []
    if np.any(np.diff(rows) != 1):
        raise ValueError("window_starts needs a contiguous block of rows")
    return [int(s) for s in range(int(rows[0]), int(rows[-1]) - n_steps + 2, every) if s >= 1]


def _free_mask(runs: Runs, n_steps: int) -> np.ndarray:
    """Parameters that are fitted: all but those whose regressor is zero on every run's rows."""
    used = [(sig, (np.asarray(st)[None, :] + np.arange(n_steps)[:, None]).reshape(-1)) for sig, st in runs if len(st)]
    if not used:
        raise ValueError("free-run fit needs at least one day")
    return ~np.logical_and.reduce([fixed_zero_mask(sig, rows) for sig, rows in used])


def _fit_lm(
    build: Callable[[], tuple[Any, np.ndarray]], init: ARXParams, max_iter: int, rtol: float, progress: bool
) -> tuple[ARXParams, OEFitInfo]:
    """Levenberg–Marquardt on ``fr.residuals_and_jacobian`` over the ``free`` parameters, where
    ``(fr, free) = build()``; on one torch thread (restored afterwards)."""
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        return _lm(build, init, max_iter, rtol, progress)
    finally:
        torch.set_num_threads(threads)


def _lm(
    build: Callable[[], tuple[Any, np.ndarray]], init: ARXParams, max_iter: int, rtol: float, progress: bool
) -> tuple[ARXParams, OEFitInfo]:
    t0, c0 = time.perf_counter(), time.process_time()
    fr, free = build()
    theta = torch.as_tensor(_pack(init), dtype=torch.float64)
    theta[torch.as_tensor(~free)] = 0.0
    free_t = torch.as_tensor(free)

    def full(x: torch.Tensor) -> torch.Tensor:
        th = theta.clone()
        th[free_t] = x
        return th

    x = theta[free_t].clone()
    r, J = fr.residuals_and_jacobian(full(x))
    cost = float(r.pow(2).mean())
    history, lam, converged, it = [cost], 1e-3, False, 0
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=max_iter, desc="OE fit (Levenberg-Marquardt)", leave=False)
    while it < max_iter:
        it += 1
        Jf = J[:, free_t]
        g, H = Jf.T @ r, Jf.T @ Jf
        d = torch.clamp(torch.diagonal(H), min=1e-300)
        improved = False
        for _ in range(40):  # raise the damping until the step lowers the cost
            x_new = x + torch.linalg.solve(H + lam * torch.diag(d), -g)
            r_new, J_new = fr.residuals_and_jacobian(full(x_new))
            c_new = float(r_new.pow(2).mean())
            if np.isfinite(c_new) and c_new < cost:
                improved = True
                break
            lam *= 10.0
        if bar is not None:
            bar.update(1)
            bar.set_postfix(rmse_K=f"{np.sqrt(cost):.4f}")
        if not improved:
            converged = True  # no damping gives descent: a (local) minimum to round-off
            break
        rel = (cost - c_new) / cost
        x, r, J, cost = x_new, r_new, J_new, c_new
        history.append(cost)
        lam = max(lam / 10.0, 1e-15)
        if rel < rtol:
            converged = True
            break
    if bar is not None:
        bar.close()
    params = _unpack(full(x).numpy(), init.c_p)
    if np.any(np.abs(params.a) >= 1.0):  # cannot happen: |a| <= A_MAX by construction
        raise FloatingPointError(f"output-error fit left the stable region: a = {params.a[:, 0].tolist()}")
    info = OEFitInfo(
        iterations=it,
        converged=converged,
        cost_initial=history[0],
        cost_final=cost,
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
        history=history,
    )
    return params, info


__all__ = [
    "BlendedFreeRuns",
    "FreeRun",
    "OEFitInfo",
    "OETerm",
    "fit_arx_oe",
    "fit_arx_oe_blend",
    "fixed_zero_mask",
    "spectral_radius",
    "window_starts",
]
