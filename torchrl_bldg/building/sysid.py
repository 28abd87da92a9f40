"""System identification of the per-zone ARX ROM by least squares (PROBLEM.md §2, paper §II-B).

Regression for zone ``i`` (see :mod:`torchrl_bldg.building.rom` for the alignment)::

    T^i[k] = Σ_{j=1..n_a} a^{ij} T^i[k-j] + Σ_{j=1..n_b} b^{ij} · u^i[k-j+1] + offset^i

fitted on the rows of the training window, scored by one-step and 24-hour free-run RMSE on
the validation days (each free run starts from the measured midnight temperatures and is
driven by the measured actions and gains of that day).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from . import constants as C
from .rom import N_INPUTS, ARXParams, other_zones


@dataclass
class Signals:
    """Aligned per-interval signals, N rows (row k = interval k; T[k] at its end).

    Attributes:
        T: ``(N, 5)`` zone temperatures at interval end [°C].
        T_out: ``(N,)`` [°C]; Q_solar, Q_int: ``(N, 5)`` [kW];
        m_dot: ``(N, 5)`` [kg/s]; T_da: ``(N,)`` [°C].
    """

    T: np.ndarray
    T_out: np.ndarray
    Q_solar: np.ndarray
    Q_int: np.ndarray
    m_dot: np.ndarray
    T_da: np.ndarray

    @classmethod
    def from_trace(cls, df) -> "Signals":
        z = range(1, C.N_ZONES + 1)
        g = lambda p: df[[f"{p}_{i}" for i in z]].to_numpy(dtype=np.float64)  # noqa: E731
        return cls(
            g("T"), df["T_out"].to_numpy(float), g("Q_solar"), g("Q_int"), g("m_dot"), df["T_da"].to_numpy(float)
        )

    def __len__(self) -> int:
        return len(self.T_out)


def inputs(sig: Signals, T_prev: np.ndarray, k: np.ndarray, i: int, c_p: float = C.C_P) -> np.ndarray:
    """``u^i[k]`` for rows ``k`` given the zone temperatures at the interval starts ``T_prev (len(k), 5)``.

    Returns ``(len(k), N_INPUTS)`` in :data:`~torchrl_bldg.building.rom.INPUT_NAMES` order.
    """
    q_hvac = c_p * sig.m_dot[k, i] * (T_prev[:, i] - sig.T_da[k])
    return np.column_stack([sig.T_out[k], q_hvac, sig.Q_solar[k, i], sig.Q_int[k, i], T_prev[:, other_zones(i)]])


def regression(sig: Signals, rows: np.ndarray, i: int, n_a: int, n_b: int) -> tuple[np.ndarray, np.ndarray]:
    """Design matrix ``X (len(rows), n_a + n_b·N_INPUTS + 1)`` and target ``y`` for zone ``i``.

    Every row ``k`` must have ``k - max(n_a, n_b) >= 0``.
    """
    rows = np.asarray(rows)
    if rows.min() < max(n_a, n_b):
        raise ValueError("regression rows need max(n_a, n_b) rows of history")
    cols = [sig.T[rows - j, i][:, None] for j in range(1, n_a + 1)]
    for j in range(1, n_b + 1):
        k = rows - j + 1
        cols.append(inputs(sig, sig.T[k - 1], k, i))
    cols.append(np.ones((len(rows), 1)))
    return np.hstack(cols), sig.T[rows, i]


def fit_arx(sig: Signals, train_rows: np.ndarray, n_a: int = 1, n_b: int = 1) -> ARXParams:
    """Least-squares ARX fit per zone on ``train_rows`` (numpy ``lstsq``, float64)."""
    return fit_arx_runs([(sig, train_rows)], n_a, n_b)


def fit_arx_runs(runs: Sequence[tuple[Signals, np.ndarray]], n_a: int = 1, n_b: int = 1) -> ARXParams:
    """:func:`fit_arx` on the rows of several traces at once: ``runs`` = ``[(signals, rows), ...]``,
    every run's regression rows stacked into one least-squares problem per zone."""
    nz = C.N_ZONES
    a = np.zeros((nz, n_a))
    b = np.zeros((nz, n_b, N_INPUTS))
    off = np.zeros(nz)
    for i in range(nz):
        parts = [regression(sig, rows, i, n_a, n_b) for sig, rows in runs]
        X, y = np.vstack([x for x, _ in parts]), np.concatenate([t for _, t in parts])
        # regressors that are identically zero (e.g. solar on the windowless core zone) carry
        # no information: their coefficients are exactly 0 rather than lstsq round-off
        keep = np.any(X != 0.0, axis=0)
        theta = np.zeros(X.shape[1])
        theta[keep], *_ = np.linalg.lstsq(X[:, keep], y, rcond=None)
        a[i] = theta[:n_a]
        b[i] = theta[n_a : n_a + n_b * N_INPUTS].reshape(n_b, N_INPUTS)
        off[i] = theta[-1]
    return ARXParams(a=a, b=b, offset=off)


def simulate(params: ARXParams, sig: Signals, start: int, n_steps: int, T_hist: np.ndarray | None = None) -> np.ndarray:
    """Free-run the ROM (any order) for rows ``start .. start+n_steps-1`` driven by ``sig``'s
    actions and gains, from the measured history before ``start``.

    Returns predicted ``T (n_steps, 5)`` at the ends of those intervals.
    """
    p = max(params.n_a, params.n_b)
    if start < p:
        raise ValueError(f"free run needs {p} rows of history before start")
    T = np.array(sig.T[start - p : start] if T_hist is None else T_hist, dtype=np.float64)  # (p, 5) history
    out = np.zeros((n_steps, C.N_ZONES))
    # u history for n_b > 1 is built from predicted temperatures (true free run)
    u_hist: list[np.ndarray] = []
    for j in range(params.n_b - 1, 0, -1):
        k = start - j
        u_hist.append(np.stack([inputs(sig, T[p - j - 1 : p - j], np.array([k]), i)[0] for i in range(C.N_ZONES)]))
    for s in range(n_steps):
        k = start + s
        u_now = np.stack([inputs(sig, T[-1:], np.array([k]), i)[0] for i in range(C.N_ZONES)])  # (5, N_INPUTS)
        us = [u_now] + u_hist[::-1]  # lag 1, lag 2, ...
        new = params.offset.copy()
        for j in range(params.n_a):
            new += params.a[:, j] * T[-1 - j]
        for j in range(params.n_b):
            new += np.einsum("zi,zi->z", params.b[:, j, :], us[j])
        out[s] = new
        T = np.vstack([T[1:], new[None]]) if p > 0 else T
        u_hist = ([u_now] + u_hist[::-1])[: params.n_b - 1][::-1]
    return out


def one_step_rmse(params: ARXParams, sig: Signals, rows: np.ndarray) -> np.ndarray:
    """Per-zone RMSE [K] of one-step predictions from measured history at ``rows``."""
    err = np.zeros((len(rows), C.N_ZONES))
    for i in range(C.N_ZONES):
        X, y = regression(sig, rows, i, params.n_a, params.n_b)
        theta = np.concatenate([params.a[i], params.b[i].reshape(-1), [params.offset[i]]])
        err[:, i] = X @ theta - y
    return np.sqrt((err**2).mean(0))


def _inputs_all(sig: Signals, T_prev: np.ndarray, k: np.ndarray, c_p: float) -> np.ndarray:
    """:func:`inputs` of every zone for rows ``k (D,)`` given ``T_prev (D, 5)``: ``(D, 5, N_INPUTS)``."""
    nz = T_prev.shape[1]
    others = np.array([other_zones(i, nz) for i in range(nz)])  # (5, 4)
    u = np.empty((len(k), nz, N_INPUTS))
    u[:, :, 0] = sig.T_out[k][:, None]
    u[:, :, 1] = c_p * sig.m_dot[k] * (T_prev - sig.T_da[k][:, None])
    u[:, :, 2] = sig.Q_solar[k]
    u[:, :, 3] = sig.Q_int[k]
    u[:, :, 4:] = T_prev[:, others]
    return u


def simulate_days(params: ARXParams, sig: Signals, starts: list[int], n_steps: int) -> np.ndarray:
    """:func:`simulate` (any order, from the measured history) for several start rows at once:
    the same per-step arithmetic, vectorized over the runs.

    Returns predicted ``T (len(starts), n_steps, 5)``.
    """
    p = max(params.n_a, params.n_b)
    starts = np.asarray(starts, dtype=np.int64)
    if starts.size == 0:
        return np.zeros((0, n_steps, params.n_zones))
    if starts.min() < p or starts.max() + n_steps > len(sig):
        raise ValueError(
            f"free runs of {n_steps} steps from rows {starts.tolist()} need {p} rows of history "
            f"and must not leave the {len(sig)}-row trace"
        )
    T = np.array(sig.T[starts[:, None] - p + np.arange(p)[None, :]], dtype=np.float64)  # (D, p, 5) history
    out = np.zeros((len(starts), n_steps, params.n_zones))
    # u history for n_b > 1 is built from predicted temperatures (true free run), as in simulate()
    u_hist = [_inputs_all(sig, T[:, p - j - 1], starts - j, params.c_p) for j in range(params.n_b - 1, 0, -1)]
    for s in range(n_steps):
        u_now = _inputs_all(sig, T[:, -1], starts + s, params.c_p)  # (D, 5, N_INPUTS)
        us = [u_now] + u_hist[::-1]  # lag 1, lag 2, ...
        new = np.broadcast_to(params.offset, T[:, -1].shape).copy()
        for j in range(params.n_a):
            new += params.a[:, j] * T[:, -1 - j]
        for j in range(params.n_b):
            new += np.einsum("zi,dzi->dz", params.b[:, j, :], us[j])
        out[:, s] = new
        T = np.concatenate([T[:, 1:], new[:, None]], axis=1)
        u_hist = ([u_now] + u_hist[::-1])[: params.n_b - 1][::-1]
    return out


def free_run_rmse(
    params: ARXParams, sig: Signals, day_starts: list[int], n_steps: int = C.STEPS_PER_DAY
) -> tuple[np.ndarray, dict[int, np.ndarray]]:
    """Per-zone RMSE [K] of 24-hour free runs started at each row in ``day_starts`` (all days
    at once: :func:`simulate_days`).

    Returns ``(rmse (5,), {start: predicted T (n_steps, 5)})``.
    """
    batch = simulate_days(params, sig, list(day_starts), n_steps)
    preds = {r: batch[j] for j, r in enumerate(day_starts)}
    sq = [(preds[r] - sig.T[r : r + n_steps]) ** 2 for r in day_starts]
    return np.sqrt(np.concatenate(sq).mean(0)), preds
