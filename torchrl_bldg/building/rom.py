"""Reduced-order building model: per-zone ARX (paper eqs. 6–7, PROBLEM.md §2).

For zone ``i`` and control interval ``k`` (the interval that ends at the temperature
stamp ``T[k]``)::

    T^i[k] = Σ_{j=1..n_a} a^{ij} T^i[k-j] + Σ_{j=1..n_b} b^{ij} · u^i[k-j+1] + offset^i
    u^i[k] = [T_out[k], Q_HVAC^i[k], Q_solar^i[k], Q_int^i[k], T^l[k-1] (l ≠ i, zone order)]
    Q_HVAC^i[k] = C_p ṁ^i[k] (T^i[k-1] - T_da[k])

i.e. the action and gains *of* interval ``k`` are paired with the temperature at its end,
and the zone temperatures entering ``u`` are those at its start. With ``n_a = n_b = 1``
(the paper's choice and the default) the model is a one-step map
``T[k] = F(T[k-1], ṁ[k], T_da[k], T_out[k], Q_solar[k], Q_int[k])``.

:class:`ARXParams` is plain data (JSON) — the single source of truth read by the torch
module (env), by numpy (system identification) and by Pyomo (MPC).

The step itself exists twice, once per array library, checked against each other in
``tests/test_rom.py``: :class:`ARXModel` (torch, batched, the env) and :class:`RomNumpy`
(numpy float64: MPC warm starts and safeguard, synthetic data, test references;
:func:`arx_step_numpy` is its one-call form). The Pyomo MPC model writes the same equation
symbolically (``control/mpc_model.py``).

A ROM *ensemble* (members 0 … M-1, e.g. fits on resampled data) is one JSON file
(:func:`save_rom_ensemble` / :func:`load_rom_ensemble`: format version, the members'
:meth:`ARXParams.to_dict`, free-form ``meta`` and a SHA-256 of the members' canonical JSON
that the loader verifies). :class:`ARXEnsembleModel` steps a batch whose entries each carry
their own member's parameters (the env's per-episode ROMs).
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from . import constants as C

#: names of the per-zone ARX inputs in ``u^i`` (``T_other_*`` are the other zones in order)
INPUT_NAMES: tuple[str, ...] = (
    "T_out",
    "Q_hvac",
    "Q_solar",
    "Q_int",
    "T_other_1",
    "T_other_2",
    "T_other_3",
    "T_other_4",
)
N_INPUTS: int = len(INPUT_NAMES)


def other_zones(i: int, n_zones: int = C.N_ZONES) -> list[int]:
    """Indices of the zones other than ``i`` in ascending order (0-based)."""
    return [j for j in range(n_zones) if j != i]


@dataclass
class ARXParams:
    """Parameters of the five per-zone ARX models.

    Attributes:
        a: ``(n_zones, n_a)`` autoregressive coefficients [-].
        b: ``(n_zones, n_b, N_INPUTS)`` input coefficients; column order :data:`INPUT_NAMES`.
            Units: K/K for temperatures, K per (kg/s·K) for Q_hvac, K/kW for solar/internal.
        offset: ``(n_zones,)`` constant term [°C].
        c_p: specific heat used in Q_HVAC (paper: 1.0).
        metrics: fit quality (RMSE per zone etc.), free-form.
        meta: provenance (dataset hash, fit window), free-form.
    """

    a: np.ndarray
    b: np.ndarray
    offset: np.ndarray
    c_p: float = C.C_P
    metrics: dict[str, Any] = field(default_factory=dict)
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.a = np.asarray(self.a, dtype=np.float64)
        self.b = np.asarray(self.b, dtype=np.float64)
        self.offset = np.asarray(self.offset, dtype=np.float64)
        nz = self.a.shape[0]
        if self.a.ndim != 2 or self.b.ndim != 3 or self.b.shape[0] != nz or self.b.shape[2] != N_INPUTS:
            raise ValueError(
                f"ARXParams shapes: a {self.a.shape} must be (zones, n_a), b {self.b.shape} must be "
                f"(zones, n_b, {N_INPUTS}), offset {self.offset.shape} must be (zones,)"
            )
        if self.offset.shape != (nz,):
            raise ValueError(f"offset shape {self.offset.shape} != ({nz},)")
        for name in ("a", "b", "offset"):
            if not np.all(np.isfinite(getattr(self, name))):
                raise ValueError(f"ARXParams.{name} contains NaN/inf")

    @property
    def n_zones(self) -> int:
        return int(self.a.shape[0])

    @property
    def n_a(self) -> int:
        return int(self.a.shape[1])

    @property
    def n_b(self) -> int:
        return int(self.b.shape[1])

    def first_order(self) -> dict[str, np.ndarray]:
        """The n_a = n_b = 1 model in matrix form (raises for higher orders).

        ``T_next = a*T + b_out*T_out + b_hvac*c_p*ṁ*(T - T_da) + b_solar*Q_solar
        + b_int*Q_int + coupling @ T + offset``, with ``coupling[i, l]`` the coefficient of
        ``T^l`` in zone ``i``'s model (zero diagonal). All arrays float64.
        """
        if self.n_a != 1 or self.n_b != 1:
            raise ValueError(f"first_order() needs n_a = n_b = 1, got n_a={self.n_a}, n_b={self.n_b}")
        nz = self.n_zones
        b = self.b[:, 0, :]
        coupling = np.zeros((nz, nz))
        for i in range(nz):
            coupling[i, other_zones(i, nz)] = b[i, 4:]
        return {
            "a": self.a[:, 0].copy(),
            "b_out": b[:, 0].copy(),
            "b_hvac": b[:, 1].copy(),
            "b_solar": b[:, 2].copy(),
            "b_int": b[:, 3].copy(),
            "coupling": coupling,
            "offset": self.offset.copy(),
        }

    # ---------------------------------------------------------------- I/O
    def to_dict(self) -> dict[str, Any]:
        return {
            "model": "ARX",
            "n_a": self.n_a,
            "n_b": self.n_b,
            "zones": list(C.ZONE_NAMES[: self.n_zones]),
            "inputs": list(INPUT_NAMES),
            "c_p": self.c_p,
            "a": self.a.tolist(),
            "b": self.b.tolist(),
            "offset": self.offset.tolist(),
            "metrics": self.metrics,
            "meta": self.meta,
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "ARXParams":
        missing = [k for k in ("a", "b", "offset") if k not in d]
        if missing:
            raise ValueError(f"ARX parameter record lacks keys {missing}")
        if list(d.get("inputs", INPUT_NAMES)) != list(INPUT_NAMES):
            raise ValueError(f"ARX inputs {d.get('inputs')} differ from this code's {list(INPUT_NAMES)}")
        return cls(
            a=np.asarray(d["a"]),
            b=np.asarray(d["b"]),
            offset=np.asarray(d["offset"]),
            c_p=float(d.get("c_p", C.C_P)),
            metrics=d.get("metrics", {}),
            meta=d.get("meta", {}),
        )

    def save(self, path: str | Path) -> None:
        """Write JSON (full float64 precision via repr)."""
        path = Path(path)
        tmp = path.with_suffix(path.suffix + ".tmp")
        tmp.write_text(json.dumps(self.to_dict(), indent=1))
        tmp.replace(path)

    @classmethod
    def load(cls, path: str | Path) -> "ARXParams":
        return cls.from_dict(json.loads(Path(path).read_text()))


class RomNumpy:
    """The numpy first-order ROM step — the one numpy implementation of eq. 6–7.

    ``T_next = A T + b_out T_out + b_hvac c_p ṁ (T - T_da) + b_solar Q_solar + b_int Q_int
    + offset`` with ``A = diag(a) + coupling`` (:meth:`ARXParams.first_order`). The matrices
    are taken once at construction, so a 288-step rollout costs about a millisecond (MPC
    warm starts, the plan safeguard, synthetic data, test references). The torch twin used
    by the env is :class:`ARXModel`; ``tests/test_rom.py`` checks the two agree to 1e-12.

    Args:
        params: the ROM (n_a = n_b = 1).
    """

    def __init__(self, params: ARXParams) -> None:
        self.params = params
        self.p = params.first_order()
        self.c_p = float(params.c_p)
        #: (5, 5) coefficients of the zone temperatures at the start of the step
        self.A = np.diag(self.p["a"]) + self.p["coupling"]
        self._bh = self.p["b_hvac"] * self.c_p

    def _exogenous(self, T_out, Q_solar, Q_int) -> np.ndarray:
        """The state-independent part ``b_out T_out + b_solar Q_solar + b_int Q_int + offset``
        ``(..., 5)`` of a step (any leading shape: one step or a whole rollout at once)."""
        p = self.p
        return (
            p["b_out"] * np.asarray(T_out, dtype=np.float64)[..., None]
            + p["b_solar"] * np.asarray(Q_solar, dtype=np.float64)
            + p["b_int"] * np.asarray(Q_int, dtype=np.float64)
            + p["offset"]
        )

    def _advance(self, T: np.ndarray, bm: np.ndarray, T_da: np.ndarray, exo: np.ndarray) -> np.ndarray:
        """``A T + bm (T - T_da) + exo`` with ``bm = b_hvac c_p ṁ`` (the state-dependent part)."""
        return T @ self.A.T + bm * (T - T_da) + exo

    def step(self, T, m_dot, T_da, T_out, Q_solar, Q_int) -> np.ndarray:
        """Zone temperatures ``(..., 5)`` [°C] at the end of the interval (batched).

        Args:
            T: ``(..., 5)`` zone temperatures at the start [°C]; m_dot: ``(..., 5)`` [kg/s];
            T_da, T_out: ``(...)`` [°C]; Q_solar, Q_int: ``(..., 5)`` [kW].
        """
        T = np.asarray(T, dtype=np.float64)
        T_da = np.asarray(T_da, dtype=np.float64)[..., None]
        return self._advance(
            T, self._bh * np.asarray(m_dot, dtype=np.float64), T_da, self._exogenous(T_out, Q_solar, Q_int)
        )

    def rollout(
        self, T0: np.ndarray, actions: np.ndarray, T_out: np.ndarray, Q_solar: np.ndarray, Q_int: np.ndarray
    ) -> np.ndarray:
        """States ``(n+1, 5)`` [°C] from ``T0 (5,)`` under ``actions (n, 6)`` (physical
        ``[ṁ1..ṁ5, T_da]``) with exogenous ``T_out (n,)``, ``Q_solar, Q_int (n, 5)``.
        The same arithmetic as :meth:`step`, with the state-independent terms of all steps
        computed at once (MPC warm starts and the plan safeguard call this every step)."""
        n = actions.shape[0]
        actions = np.asarray(actions, dtype=np.float64)
        exo = self._exogenous(T_out, Q_solar, Q_int)
        bm = self._bh * actions[:, :5]
        T_da = actions[:, 5:6]
        T = np.empty((n + 1, np.shape(T0)[-1]))
        T[0] = T0
        for k in range(n):
            T[k + 1] = self._advance(T[k], bm[k], T_da[k], exo[k])
        return T

    def jacobian(self, T: np.ndarray, m_dot: np.ndarray, T_da: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Partial derivatives of the step at one point: ``(∂F/∂T (5,5), ∂F/∂ṁ (5,5), ∂F/∂T_da (5,))``."""
        dT = self.A + np.diag(self._bh * m_dot)
        dm = np.diag(self._bh * (T - T_da))
        dda = -self._bh * m_dot
        return dT, dm, dda


def arx_step_numpy(
    params: ARXParams,
    T: np.ndarray,
    m_dot: np.ndarray,
    T_da: np.ndarray,
    T_out: np.ndarray,
    Q_solar: np.ndarray,
    Q_int: np.ndarray,
) -> np.ndarray:
    """One step of the first-order ROM in numpy; shapes as :meth:`ARXModel.forward`.

    Convenience form of :meth:`RomNumpy.step` (same code); build a :class:`RomNumpy` once
    when stepping many times.
    """
    return RomNumpy(params).step(T, m_dot, T_da, T_out, Q_solar, Q_int)


class ARXModel(nn.Module):
    """Batched torch ROM (first order, ``n_a = n_b = 1``).

    Parameters are registered as buffers (not trained); ``.to(dtype)`` switches precision.
    """

    def __init__(self, params: ARXParams, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        self.params = params
        for k, v in params.first_order().items():
            self.register_buffer(k, torch.as_tensor(v, dtype=dtype))
        self.c_p = float(params.c_p)

    def forward(
        self,
        T: torch.Tensor,
        m_dot: torch.Tensor,
        T_da: torch.Tensor,
        T_out: torch.Tensor,
        Q_solar: torch.Tensor,
        Q_int: torch.Tensor,
    ) -> torch.Tensor:
        """Zone temperatures at the end of the interval.

        Args:
            T: zone temperatures at the start, ``(..., 5)`` [°C].
            m_dot: supply air flows, ``(..., 5)`` [kg/s].
            T_da: discharge air temperature, ``(...)`` [°C].
            T_out: outdoor temperature of the interval, ``(...)`` [°C].
            Q_solar: window-transmitted solar gains, ``(..., 5)`` [kW].
            Q_int: internal sensible gains, ``(..., 5)`` [kW].
        Returns:
            ``(..., 5)`` [°C].
        """
        return first_order_step(self._buffers, self.c_p, T @ self.coupling.T, T, m_dot, T_da, T_out, Q_solar, Q_int)


def first_order_step(p, c_p, coupled, T, m_dot, T_da, T_out, Q_solar, Q_int) -> torch.Tensor:
    """The first-order ARX step, the one implementation behind :meth:`ARXModel.forward` (shared
    coefficients ``(5,)``) and :meth:`ARXEnsembleModel.step` (per-entry ``(n, 5)``): ``p`` holds
    ``a, b_out, b_hvac, b_solar, b_int, offset``; ``coupled`` is the other zones' term
    ``Σ_j c_ij T_j`` (the callers' matrix product); element-wise, in one fixed order."""
    q_hvac = c_p * m_dot * (T - T_da.unsqueeze(-1))
    return (
        p["a"] * T
        + p["b_out"] * T_out.unsqueeze(-1)
        + p["b_hvac"] * q_hvac
        + p["b_solar"] * Q_solar
        + p["b_int"] * Q_int
        + coupled
        + p["offset"]
    )


class ARXEnsembleModel(nn.Module):
    """Stacked first-order ROMs and their per-entry step (an env whose episodes carry their own ROM).

    The members' :meth:`ARXParams.first_order` arrays are stacked once (buffers of shape
    ``(M, 5)``, ``coupling (M, 5, 5)``, ``c_p (M, 1)``); :meth:`gather` picks the parameters of
    ``n`` entries once per episode set, and :meth:`step` is :meth:`ARXModel.forward` with
    per-entry ``(n, 5)`` coefficients — the same element-wise operations in the same order,
    with ``T @ coupling.T`` as a batched product over the entries' ``(5, 5)`` matrices — so
    an entry's result equals :class:`ARXModel` of its member to round-off.

    Args:
        members: ``M`` ROMs, each ``n_a = n_b = 1`` with the same number of zones.
        dtype: float dtype of the buffers.
    """

    KEYS: tuple[str, ...] = ("a", "b_out", "b_hvac", "b_solar", "b_int", "coupling", "offset", "c_p")

    def __init__(self, members: list[ARXParams] | tuple[ARXParams, ...], dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        if not members:
            raise ValueError("ARXEnsembleModel needs at least one member")
        check_members(members, order=(1, 1))
        orders = [m.first_order() for m in members]
        for k in self.KEYS[:-1]:
            self.register_buffer(k, torch.as_tensor(np.stack([o[k] for o in orders]), dtype=dtype))
        self.register_buffer("c_p", torch.tensor([[float(m.c_p)] for m in members], dtype=dtype))
        self.n_members = len(members)

    def gather(self, index: torch.Tensor) -> dict[str, torch.Tensor]:
        """Per-entry parameters of members ``index`` (``(n,)`` long, 0 … M-1): a dict of
        ``(n, 5)`` tensors (``coupling (n, 5, 5)``, ``c_p (n, 1)``), fresh and contiguous."""
        index = index.to(device=self.a.device, dtype=torch.long)
        return {k: getattr(self, k).index_select(0, index) for k in self.KEYS}

    @staticmethod
    def step(
        p: dict[str, torch.Tensor],
        T: torch.Tensor,
        m_dot: torch.Tensor,
        T_da: torch.Tensor,
        T_out: torch.Tensor,
        Q_solar: torch.Tensor,
        Q_int: torch.Tensor,
    ) -> torch.Tensor:
        """Zone temperatures ``(n, 5)`` [°C] at the end of the interval, entry ``i`` under the
        parameters ``p[·][i]`` (:meth:`gather`); arguments as :meth:`ARXModel.forward` with
        leading shape ``(n,)``. Pure (no in-place op): autograd passes through it."""
        coupled = torch.matmul(p["coupling"], T.unsqueeze(-1)).squeeze(-1)
        return first_order_step(p, p["c_p"], coupled, T, m_dot, T_da, T_out, Q_solar, Q_int)


# ---------------------------------------------------------------------------- ensemble file
#: ``"format"`` of a ROM ensemble file and the version this code writes and reads
ENSEMBLE_FORMAT: str = "torchrl_bldg.rom_ensemble"
ENSEMBLE_VERSION: int = 1


def check_members(
    members: list[ARXParams] | tuple[ARXParams, ...],
    what: str = "ROM ensemble",
    order: tuple[int, int] | None = None,
) -> None:
    """Refuse members that are not :class:`ARXParams` over the :data:`INPUT_NAMES` layout and
    ``C.N_ZONES`` zones, or not all of one order ``(n_a, n_b)``: ``order`` when given, else the
    first member's (``ValueError`` naming the member)."""
    for k, m in enumerate(members):
        if not isinstance(m, ARXParams):
            raise TypeError(f"{what}: member {k} is a {type(m).__name__}, not ARXParams")
        if m.n_zones != C.N_ZONES or m.b.shape[2] != N_INPUTS:
            raise ValueError(
                f"{what}: member {k} has {m.n_zones} zones and {m.b.shape[2]} inputs; "
                f"members must have {C.N_ZONES} zones and the inputs {list(INPUT_NAMES)}"
            )
        want = order if order is not None else (members[0].n_a, members[0].n_b)
        if (m.n_a, m.n_b) != tuple(want):
            raise ValueError(
                f"{what}: member {k} has order n_a={m.n_a}, n_b={m.n_b}; members must have n_a={want[0]}, n_b={want[1]}"
            )


def members_digest(member_dicts: list[dict[str, Any]]) -> str:
    """SHA-256 (hex) of the members' canonical JSON: ``json.dumps`` with sorted keys and no
    whitespace of the member records as they stand in the file (floats by ``repr``, exact)."""
    text = json.dumps(member_dicts, sort_keys=True, separators=(",", ":"), ensure_ascii=True)
    return hashlib.sha256(text.encode("ascii")).hexdigest()


def save_rom_ensemble(
    members: list[ARXParams] | tuple[ARXParams, ...], path: str | Path, meta: dict[str, Any] | None = None
) -> str:
    """Write a ROM ensemble file (one JSON; atomic replace) and return its members' SHA-256.

    Layout: ``{"format": ENSEMBLE_FORMAT, "version": 1, "n_members": M, "sha256": <hex of
    members_digest(members)>, "meta": meta, "members": [ARXParams.to_dict(), ...]}``.

    Args:
        members: ``M ≥ 1`` ROMs of one order (numbered 0 … M-1 in that order).
        path: the file (``rom_ensemble.json`` beside a dataset's ``rom.json`` by convention).
        meta: free-form JSON provenance (how the members were fitted, the dataset digests).
    Raises:
        ValueError/TypeError: no members, members of several orders / of another layout,
            ``meta`` not a dict or not JSON-serializable.
    """
    members = list(members)
    if not members:
        raise ValueError("save_rom_ensemble: no members")
    check_members(members)
    meta = {} if meta is None else meta
    if not isinstance(meta, dict):
        raise TypeError(f"save_rom_ensemble: meta must be a dict, got {type(meta).__name__}")
    records = json.loads(json.dumps([m.to_dict() for m in members]))  # as the file will hold them
    digest = members_digest(records)
    doc = {
        "format": ENSEMBLE_FORMAT,
        "version": ENSEMBLE_VERSION,
        "n_members": len(records),
        "sha256": digest,
        "meta": json.loads(json.dumps(meta)),
        "members": records,
    }
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(doc, indent=1))
    tmp.replace(path)
    return digest


def load_rom_ensemble(path: str | Path) -> tuple[list[ARXParams], dict[str, Any]]:
    """Read a file of :func:`save_rom_ensemble`: ``(members, meta)``.

    The members' SHA-256 is recomputed and must equal the recorded one. A missing file is a
    ``FileNotFoundError``; a truncated, edited or malformed file, another format version, or
    members of another input layout or of several orders is a one-line
    ``ValueError`` naming the path and what is wrong.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"no ROM ensemble file {path}")

    def bad(what: str) -> ValueError:
        return ValueError(f"ROM ensemble file {path}: {what}")

    try:
        doc = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise bad(f"not valid JSON (truncated or corrupted? line {e.lineno}, column {e.colno}: {e.msg})") from None
    except UnicodeDecodeError as e:
        raise bad(f"not a text file ({e.reason})") from None
    if not isinstance(doc, dict) or doc.get("format") != ENSEMBLE_FORMAT:
        got = doc.get("format") if isinstance(doc, dict) else type(doc).__name__
        raise bad(f"not a ROM ensemble (format {got!r}, expected {ENSEMBLE_FORMAT!r})")
    if doc.get("version") != ENSEMBLE_VERSION:
        raise bad(f"format version {doc.get('version')!r}; this code reads version {ENSEMBLE_VERSION}")
    records, meta = doc.get("members"), doc.get("meta", {})
    if not isinstance(records, list) or not records or not all(isinstance(r, dict) for r in records):
        raise bad("'members' must be a non-empty list of ARX parameter records")
    if doc.get("n_members") != len(records):
        raise bad(f"records n_members={doc.get('n_members')!r} but holds {len(records)} members (edited?)")
    if not isinstance(meta, dict):
        raise bad(f"'meta' must be an object, got {type(meta).__name__}")
    digest = members_digest(records)
    if doc.get("sha256") != digest:
        raise bad(
            f"the members' SHA-256 {digest[:12]}… differs from the recorded {str(doc.get('sha256'))[:12]}… "
            "(edited or corrupted; regenerate the file)"
        )
    members = []
    for k, r in enumerate(records):
        try:
            members.append(ARXParams.from_dict(r))
        except (KeyError, TypeError, ValueError, IndexError) as e:
            raise bad(f"member {k} is not a valid ARX model ({type(e).__name__}: {e})") from None
    try:
        check_members(members)
    except (TypeError, ValueError) as e:
        raise bad(str(e)) from None
    return members, meta
