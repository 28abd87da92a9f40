"""The ROM of any order with its interval history (numpy float64): what a higher-order MPC plans with.

:class:`~.rom.RomNumpy` is the first-order step (``n_a = n_b = 1``: the state is the five zone
temperatures). With ``L = max(n_a, n_b) > 1`` the ARX of :mod:`.rom` reads, for the interval
``k`` ending at ``T[k]``::

    T[k] = offset + Σ_{j=1..L} c_j(k - j + 1)
    c_j(s) = A_j T[s-1] + bh_j ṁ[s] (T[s-1] - T_da[s]) + bo_j T_out[s] + bs_j Q_solar[s] + bi_j Q_int[s]

with ``A_j = diag(a_j) + coupling_j`` (``a_j = 0`` for ``j > n_a``; the coupling, ``bh_j = c_p b_j^hvac``,
``bo_j``, ``bs_j``, ``bi_j`` from ``b_j``, zero for ``j > n_b``): each interval ``s`` contributes to
the ``L`` temperatures that follow it through numbers known once the interval starts (its start
temperature, its action, its exogenous inputs). So the state of the model is the last ``L - 1``
intervals (:class:`IntervalHistory`), and their part of the next ``L - 1`` predictions,
:meth:`LaggedRom.history_terms`, is all a plan needs of the past — the MPC model takes it as data
(``control/mpc_model.py``); :class:`LaggedARXModel` is the torch twin the env steps, with the
history terms as part of its state, and :class:`LaggedEnsembleModel` the same step with per-entry
parameters (an env whose episodes carry their own member of a ROM ensemble of that order). With
``L = 1`` the history is empty and the rollout is :class:`~.rom.RomNumpy`'s
(``tests/test_rom_lagged.py``, which also checks the rollout against the identification's free
run, :func:`~.sysid.simulate`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from . import constants as C
from .rom import ARXParams, check_members, other_zones


@dataclass
class IntervalHistory:
    """The intervals before a step, oldest first: their start temperatures ``T (P, 5)`` [°C],
    actions ``(P, 6)`` (physical ``[ṁ1..ṁ5 kg/s, T_da °C]``), ``T_out (P,)`` [°C], ``Q_solar``,
    ``Q_int (P, 5)`` [kW]. ``P = L - 1`` for a ROM of ``L`` lags."""

    T: np.ndarray
    actions: np.ndarray
    T_out: np.ndarray
    Q_solar: np.ndarray
    Q_int: np.ndarray

    def __post_init__(self) -> None:
        self.T = np.asarray(self.T, dtype=np.float64)
        if self.T.ndim != 2:
            raise ValueError(f"IntervalHistory.T must be (intervals, zones), got shape {self.T.shape}")
        p, nz = self.T.shape
        self.actions = np.asarray(self.actions, dtype=np.float64).reshape(p, nz + 1)
        self.T_out = np.asarray(self.T_out, dtype=np.float64).reshape(p)
        self.Q_solar = np.asarray(self.Q_solar, dtype=np.float64).reshape(p, nz)
        self.Q_int = np.asarray(self.Q_int, dtype=np.float64).reshape(p, nz)
        for name in ("T", "actions", "T_out", "Q_solar", "Q_int"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"IntervalHistory.{name} contains NaN/inf")

    def __len__(self) -> int:
        return int(self.T.shape[0])

    @classmethod
    def steady(cls, n: int, T, action, T_out: float, Q_solar, Q_int) -> "IntervalHistory":
        """``n`` identical intervals: the assumption of a controller that starts without a history."""
        T, action = np.asarray(T, dtype=np.float64), np.asarray(action, dtype=np.float64)
        return cls(
            np.tile(T, (n, 1)),
            np.tile(action, (n, 1)),
            np.full(n, float(T_out)),
            np.tile(np.asarray(Q_solar, dtype=np.float64), (n, 1)),
            np.tile(np.asarray(Q_int, dtype=np.float64), (n, 1)),
        )

    def then(self, T, actions, T_out, Q_solar, Q_int) -> "IntervalHistory":
        """The history after the intervals given (start temperatures ``(m, 5)``, actions ``(m, 6)``,
        exogenous ``(m,)`` / ``(m, 5)``; or one interval, unbatched): the last ``len(self)`` of both."""
        p = len(self)
        nz = self.T.shape[1]

        def cat(old: np.ndarray, new, shape: tuple[int, ...]) -> np.ndarray:
            return np.concatenate([old, np.asarray(new, dtype=np.float64).reshape(-1, *shape)])[-p:] if p else old

        return IntervalHistory(
            cat(self.T, T, (nz,)),
            cat(self.actions, actions, (nz + 1,)),
            cat(self.T_out, T_out, ()),
            cat(self.Q_solar, Q_solar, (nz,)),
            cat(self.Q_int, Q_int, (nz,)),
        )


def carry(pending, c):
    """One interval's contributions ``c (..., L, 5)`` added to what is ``pending (..., L - 1, 5)``
    for the next ends: ``(..., L, 5)``, row 0 the prediction at this interval's end (less the
    offset), rows 1… the new pending. numpy or torch (the one recurrence of :class:`Stepper`,
    :meth:`LaggedRom.history_terms` and :func:`lagged_step`)."""
    if isinstance(c, torch.Tensor):
        return c + torch.cat([pending, torch.zeros_like(c[..., :1, :])], dim=-2)
    return c + np.concatenate([pending, np.zeros_like(c[..., :1, :])], axis=-2)


class LaggedRom:
    """The ARX of :mod:`.rom` of any order as per-interval contributions (module docstring).

    Args:
        params: the ROM (any ``n_a``, ``n_b``).

    Attributes:
        lags: ``L = max(n_a, n_b)``; a history has ``L - 1`` intervals.
        A: ``(L, 5, 5)``; bh, bo, bs, bi: ``(L, 5)``; offset: ``(5,)``.
    """

    def __init__(self, params: ARXParams) -> None:
        self.params = params
        nz, L = params.n_zones, max(params.n_a, params.n_b)
        self.lags = L
        self.A = np.zeros((L, nz, nz))
        self.bh, self.bo, self.bs, self.bi = (np.zeros((L, nz)) for _ in range(4))
        for j in range(L):
            if j < params.n_a:
                self.A[j][np.diag_indices(nz)] = params.a[:, j]
            if j < params.n_b:
                b = params.b[:, j, :]
                for i in range(nz):
                    self.A[j, i, other_zones(i, nz)] += b[i, 4:]
                self.bo[j], self.bh[j], self.bs[j], self.bi[j] = b[:, 0], b[:, 1] * params.c_p, b[:, 2], b[:, 3]
        self.offset = params.offset.copy()

    def state_matrix(self, m_dot) -> np.ndarray:
        """The ``(5 L, 5 L)`` companion matrix of the roll-out at constant supply flows ``m_dot (5,)``
        [kg/s]: the state ``[T[k], T[k-1], …, T[k-L+1]]`` maps to the next one through the block row
        ``M_j = A_j + diag(bh_j ṁ)`` (``∂T[k+1]/∂T[k+1-j]``) and the shift below it. The roll-out
        settles at constant inputs when its spectral radius is < 1 (first order: ``M_1`` alone)."""
        L, nz = self.lags, self.offset.shape[0]
        M = self.A + self.bh[:, :, None] * np.eye(nz) * np.asarray(m_dot, dtype=np.float64)[None, None, :]
        Phi = np.zeros((L * nz, L * nz))
        Phi[:nz] = np.concatenate(list(M), axis=1)
        Phi[nz:, : (L - 1) * nz] = np.eye((L - 1) * nz)
        return Phi

    def empty_history(self) -> IntervalHistory:
        nz = self.offset.shape[0]
        return IntervalHistory(
            np.zeros((0, nz)), np.zeros((0, nz + 1)), np.zeros(0), np.zeros((0, nz)), np.zeros((0, nz))
        )

    def contributions(self, T, action, T_out, Q_solar, Q_int) -> np.ndarray:
        """``c_j(s)`` for ``j = 1..L`` of intervals with start temperatures ``T (..., 5)``, actions
        ``(..., 6)``, ``T_out (...)``, gains ``(..., 5)``: shape ``(..., L, 5)``."""
        T = np.asarray(T, dtype=np.float64)
        action = np.asarray(action, dtype=np.float64)
        m, T_da = action[..., None, :-1], action[..., None, -1:]
        Ts = T[..., None, :]
        return (
            np.einsum("lij,...j->...li", self.A, T)
            + self.bh * m * (Ts - T_da)
            + self.bo * np.asarray(T_out, dtype=np.float64)[..., None, None]
            + self.bs * np.asarray(Q_solar, dtype=np.float64)[..., None, :]
            + self.bi * np.asarray(Q_int, dtype=np.float64)[..., None, :]
        )

    def check_history(self, past: IntervalHistory | None) -> IntervalHistory:
        if past is None:
            if self.lags > 1:
                raise ValueError(f"a ROM of {self.lags} lags needs the {self.lags - 1} intervals before the step")
            return self.empty_history()
        if len(past) != self.lags - 1:
            raise ValueError(f"history of {len(past)} intervals; a ROM of {self.lags} lags takes {self.lags - 1}")
        return past

    def history_terms(self, past: IntervalHistory | None) -> np.ndarray:
        """``(L - 1, 5)``: row ``k`` is the history's part of the prediction at the end of the
        ``k``-th interval from now, ``Σ_{j ≥ k+2} c_j(k + 1 - j)`` (the offset not included): the
        past intervals carried through :func:`carry`, oldest first, from nothing pending."""
        past = self.check_history(past)
        pending = np.zeros((self.lags - 1, self.offset.shape[0]))
        c = self.contributions(past.T, past.actions, past.T_out, past.Q_solar, past.Q_int)  # (P, L, 5)
        for cq in c:
            pending = carry(pending, cq)[1:]
        return pending

    def rollout(self, T0, actions, T_out, Q_solar, Q_int, past: IntervalHistory | None = None) -> np.ndarray:
        """States ``(n+1, 5)`` [°C] from ``T0 (5,)`` after ``past`` under ``actions (n, 6)`` with
        exogenous ``T_out (n,)``, ``Q_solar, Q_int (n, 5)``."""
        actions = np.asarray(actions, dtype=np.float64)
        stepper = Stepper(self, T0, past)
        T = np.empty((actions.shape[0] + 1, np.shape(T0)[-1]))
        T[0] = T0
        for k in range(actions.shape[0]):
            T[k + 1] = stepper.advance(actions[k], T_out[k], Q_solar[k], Q_int[k])
        return T


class Stepper:
    """Step-by-step rollout of a :class:`LaggedRom` (each interval's contributions computed once,
    when it starts), for closed-loop completions where the next action depends on the state."""

    def __init__(self, rom: LaggedRom, T0, past: IntervalHistory | None = None) -> None:
        self.rom = rom
        # pending[k]: what the intervals so far contribute to the end of the k-th next interval
        self.pending = rom.history_terms(past)
        self.T = np.asarray(T0, dtype=np.float64).copy()

    def advance(self, action, T_out, Q_solar, Q_int) -> np.ndarray:
        """The zone temperatures at the end of the next interval under ``action`` (6,)."""
        total = carry(self.pending, self.rom.contributions(self.T, action, T_out, Q_solar, Q_int))
        self.T, self.pending = total[0] + self.rom.offset, total[1:]
        return self.T.copy()


KEYS: tuple[str, ...] = ("A", "bh", "bo", "bs", "bi", "offset")


def lagged_contributions(p: dict[str, torch.Tensor], T, m_dot, T_da, T_out, Q_solar, Q_int) -> torch.Tensor:
    """``c_j`` (torch) of one interval with start temperatures ``T (n, 5)``, flows and gains
    ``(n, 5)``, ``T_da, T_out (n,)``: ``(n, L, 5)``. ``p`` holds :data:`KEYS`, shared by every
    entry (``A (L, 5, 5)``, ``bh… (L, 5)``, ``offset (5,)``: :meth:`LaggedARXModel.coefficients`) or
    per entry (a leading ``n``: :meth:`LaggedEnsembleModel.gather`); the same terms either way (one
    einsum for ``A T``: for shared coefficients the single-ROM product as before, per entry faster
    than a batched ``matmul`` of the entries' matrices, 1.3 vs 1.7 ms at n = 16384, one thread)."""
    return (
        torch.einsum("...lij,...j->...li", p["A"], T)
        + p["bh"] * m_dot.unsqueeze(-2) * (T.unsqueeze(-2) - T_da[..., None, None])
        + p["bo"] * T_out[..., None, None]
        + p["bs"] * Q_solar.unsqueeze(-2)
        + p["bi"] * Q_int.unsqueeze(-2)
    )


def lagged_history_terms(p: dict[str, torch.Tensor], T, m_dot, T_da, T_out, Q_solar, Q_int) -> torch.Tensor:
    """``pending (n, L - 1, 5)`` after the ``L - 1`` intervals given oldest first (``T, m_dot,
    Q_solar, Q_int (n, L - 1, 5)``, ``T_da, T_out (n, L - 1)``): :meth:`LaggedRom.history_terms`
    in torch, under ``p`` (:func:`lagged_contributions`)."""
    pending = torch.zeros_like(T)
    for q in range(T.shape[1]):
        c = lagged_contributions(p, T[:, q], m_dot[:, q], T_da[:, q], T_out[:, q], Q_solar[:, q], Q_int[:, q])
        pending = carry(pending, c)[:, 1:]
    return pending


def lagged_step(p: dict[str, torch.Tensor], T, pending, m_dot, T_da, T_out, Q_solar, Q_int):
    """``(T_next (n, 5), pending_next (n, L - 1, 5))`` after one interval under ``p``
    (:func:`lagged_contributions`; pure: autograd passes)."""
    total = carry(pending, lagged_contributions(p, T, m_dot, T_da, T_out, Q_solar, Q_int))
    return total[..., 0, :] + p["offset"], total[..., 1:, :]


class LaggedARXModel(nn.Module):
    """The torch twin of :class:`LaggedRom` (batched, differentiable): the env's ROM of ``L > 1``
    lags, whose state is the zone temperatures ``T (n, 5)`` and the ``pending (n, L - 1, 5)``
    contributions of the last ``L - 1`` intervals to the next predictions (the history terms);
    its :meth:`coefficients` go to :func:`lagged_step` / :func:`lagged_history_terms`.

    Args:
        params: the ROM (any order); dtype: float dtype of the buffers.
    """

    def __init__(self, params: ARXParams, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        lag = LaggedRom(params)
        self.params, self.lags = params, lag.lags
        for k in KEYS:
            self.register_buffer(k, torch.as_tensor(getattr(lag, k), dtype=dtype))

    def coefficients(self) -> dict[str, torch.Tensor]:
        """The shared coefficients (:data:`KEYS`) as :func:`lagged_contributions` takes them."""
        return {k: getattr(self, k) for k in KEYS}


class LaggedEnsembleModel(nn.Module):
    """Stacked ROMs of one order ``L > 1``: each entry's own ``A (L, 5, 5)``, ``bh, bo, bs, bi
    (L, 5)`` and ``offset (5,)`` (buffers of the ``M`` members stacked once; :meth:`gather` picks
    ``n`` entries' coefficients once per episode set, which :func:`lagged_step` then takes). An
    entry's result equals :class:`LaggedARXModel` of its member to round-off (the same terms; ``A T``
    over the entries' own matrices).

    Args:
        members: ``M ≥ 1`` ROMs of one order; dtype: float dtype of the buffers.
    """

    def __init__(self, members: list[ARXParams] | tuple[ARXParams, ...], dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        if not members:
            raise ValueError("LaggedEnsembleModel needs at least one member")
        check_members(members)
        lags = [LaggedRom(m) for m in members]
        self.lags, self.n_members = lags[0].lags, len(members)
        for k in KEYS:
            self.register_buffer(k, torch.as_tensor(np.stack([getattr(g, k) for g in lags]), dtype=dtype))

    def gather(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-entry coefficients of members ``index`` (``(n,)`` long, 0 … M-1): ``A (n, L, 5, 5)``,
        ``bh, bo, bs, bi (n, L, 5)``, ``offset (n, 5)``, fresh and contiguous."""
        index = index.to(device=self.A.device, dtype=torch.long)
        return {k: getattr(self, k).index_select(0, index) for k in KEYS}


# ----------------------------------------------------------------------------- stability
def spectral_radius(params: ARXParams, m_dot) -> float:
    """Spectral radius of the ROM's state matrix at constant supply flows ``m_dot (5,)`` [kg/s]
    (:meth:`LaggedRom.state_matrix`, any order; the roll-out settles when it is < 1)."""
    return float(np.max(np.abs(np.linalg.eigvals(LaggedRom(params).state_matrix(m_dot)))))


def max_spectral_radius(params: ARXParams) -> float:
    """The largest :func:`spectral_radius` over the corners of the supply-flow box (all 2⁵
    combinations of each zone's ``C.M_DOT_MIN`` and ``C.M_DOT_MAX``, both ends included) [-]."""
    lo, hi = np.asarray(C.M_DOT_MIN, dtype=float), np.asarray(C.M_DOT_MAX, dtype=float)
    n = len(lo)
    corners = ((np.arange(2**n)[:, None] >> np.arange(n)[None, :]) & 1).astype(bool)
    return float(max(spectral_radius(params, np.where(c, hi, lo)) for c in corners))


def check_stable(params: ARXParams, what: str) -> float:
    """:func:`max_spectral_radius` of ``params``, or a one-line ``ValueError`` ``"<what> is unstable:
    spectral radius ρ >= 1 …"`` when it is not < 1 (its roll-outs diverge: the env's states and a
    policy's actions become NaN/inf). ``what`` names the ROM, e.g. ``"ROM file <path>"`` or
    ``"ROM ensemble file <path>: member 3"``."""
    rho = max_spectral_radius(params)
    if not rho < 1.0:
        raise ValueError(
            f"{what} is unstable: spectral radius {rho:.4f} >= 1 at a corner of the supply-flow box "
            f"({list(C.M_DOT_MIN)}..{list(C.M_DOT_MAX)} kg/s), so its roll-outs diverge; refit it"
        )
    return rho


__all__ = [
    "IntervalHistory",
    "KEYS",
    "LaggedARXModel",
    "LaggedEnsembleModel",
    "LaggedRom",
    "Stepper",
    "carry",
    "check_stable",
    "lagged_contributions",
    "lagged_history_terms",
    "lagged_step",
    "max_spectral_radius",
    "spectral_radius",
]
