"""Demand-response events, power-limit series and the evaluation case list (PROBLEM.md §3, §7).

A DR event is fixed by its start step (0..287, 5-minute grid), its duration in steps and
its power limit ``P^DR`` [kW]. Training events follow the paper's distribution
(eq. 12): with probability 0.5 per episode, start uniform on the grid in [11:00, 18:00],
``χ ~ U(0, 1)``, ``d = 120 (χ + 1)`` minutes rounded to steps, ``P^DR = 30 + 20 χ`` kW.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from ..building import constants as C

DR_START_MIN_STEP: int = 11 * C.STEPS_PER_HOUR  # 11:00
DR_START_MAX_STEP: int = 18 * C.STEPS_PER_HOUR  # 18:00 (inclusive)
DR_PROBABILITY: float = 0.5
#: longest training/evaluation event: d = 120 (χ + 1) min with χ < 1 → at most 240 min = 48 steps;
#: from the latest start (18:00) it ends by 22:00, inside the day (tests/test_dr_events.py)
DR_MAX_DURATION_STEPS: int = 240 // 5


def _whole_steps(name: str, x) -> int:
    """``x`` as an int if it is a whole number (int, numpy integer or integral float), else ValueError."""
    if isinstance(x, (bool, np.bool_)):
        raise ValueError(f"DR event {name} must be a whole number of 5-minute steps, got {x!r}")
    if isinstance(x, (int, np.integer)):
        return int(x)
    try:
        f = float(x)
    except (TypeError, ValueError):
        f = math.nan
    if not (math.isfinite(f) and f.is_integer()):
        raise ValueError(f"DR event {name} must be a whole number of 5-minute steps, got {x!r}")
    return int(f)


def _clock(step: int) -> str:
    return f"{step // C.STEPS_PER_HOUR:02d}:{(step % C.STEPS_PER_HOUR) * 5:02d}"


@dataclass(frozen=True)
class DREvent:
    """One DR event: steps ``[start, start + duration)`` of the day have ``P̄ = p_limit``.

    The event lies inside its day: ``0 <= start``, ``duration >= 1``, ``start + duration <= 288``
    (a ValueError otherwise; the paper's distribution ends by 22:00, see :func:`sample_dr_event`).

    Attributes:
        start: first step of the event (0..287), 5-minute grid.
        duration: length in steps (``round(d / 5 min)``), 1..288 - start.
        p_limit: power limit during the event [kW].
        chi: the draw χ that produced it (NaN when specified by hand).
    """

    start: int
    duration: int
    p_limit: float
    chi: float = float("nan")

    def __post_init__(self) -> None:
        n = C.STEPS_PER_DAY
        start, duration = _whole_steps("start", self.start), _whole_steps("duration", self.duration)
        if not 0 <= start < n:
            raise ValueError(f"DR event start step {start} is outside 0..{n - 1} (5-minute steps of one day)")
        if duration < 1:
            raise ValueError(f"DR event duration must be at least 1 step, got {duration}")
        if start + duration > n:
            raise ValueError(
                f"DR event start={start} ({_clock(start)}) + duration={duration} ends at step {start + duration}, "
                f"past the end of its day: an event must lie inside the day (start + duration <= {n}, "
                f"i.e. duration <= {n - start} from {_clock(start)})"
            )
        try:
            p_ok = math.isfinite(float(self.p_limit)) and float(self.p_limit) > 0
        except (TypeError, ValueError):
            p_ok = False
        if not p_ok:
            raise ValueError(f"DR power limit must be a finite positive number of kW, got {self.p_limit!r}")
        object.__setattr__(self, "start", start)
        object.__setattr__(self, "duration", duration)

    @classmethod
    def from_chi(cls, start: int, chi: float) -> "DREvent":
        """Event with the paper's duration/limit relation ``d = 120(χ+1)`` min, ``P = 30+20χ`` kW."""
        duration = int(round(120.0 * (chi + 1.0) / 5.0))
        return cls(start=int(start), duration=duration, p_limit=30.0 + 20.0 * float(chi), chi=float(chi))

    def as_dict(self) -> dict:
        return asdict(self)


def sample_dr_event(rng: np.random.Generator, probability: float = DR_PROBABILITY) -> DREvent | None:
    """Draw one training episode's DR event (or None) from the paper's distribution."""
    if rng.random() >= probability:
        return None
    start = int(rng.integers(DR_START_MIN_STEP, DR_START_MAX_STEP + 1))
    return DREvent.from_chi(start, float(rng.random()))


def sample_dr_batch(
    generator: torch.Generator, batch: int, probability: float = DR_PROBABILITY, device: torch.device | str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
    """Vectorized draw of ``batch`` DR events (for the batched env).

    Returns:
        ``(has_dr (B,) bool, start (B,) long, duration (B,) long, p_limit (B,) float32 kW)``;
        entries without an event have start/duration 0 and p_limit = P̄ normal.
    """
    u = torch.rand(batch, generator=generator, device=device)
    has = u < probability
    start = torch.randint(DR_START_MIN_STEP, DR_START_MAX_STEP + 1, (batch,), generator=generator, device=device)
    chi = torch.rand(batch, generator=generator, device=device)
    duration = torch.round(120.0 * (chi + 1.0) / 5.0).long()
    p_limit = 30.0 + 20.0 * chi
    start = torch.where(has, start, torch.zeros_like(start))
    duration = torch.where(has, duration, torch.zeros_like(duration))
    p_limit = torch.where(has, p_limit, torch.full_like(p_limit, C.P_BAR_NORMAL))
    return has, start, duration, p_limit


def p_bar_series(event: DREvent | None, n_steps: int = C.STEPS_PER_DAY + C.DR_NOTICE_STEPS) -> np.ndarray:
    """Power limit P̄_t [kW] for steps 0..n_steps-1 of a day (steps ≥ 288 belong to the next day)."""
    p = np.full(n_steps, C.P_BAR_NORMAL)
    if event is not None:
        p[event.start : min(event.start + event.duration, n_steps)] = event.p_limit
    return p


def dr_mask_series(event: DREvent | None, n_steps: int = C.STEPS_PER_DAY) -> np.ndarray:
    """Boolean ``(n_steps,)``: step inside the DR event (weights switch to W_DR there)."""
    m = np.zeros(n_steps, dtype=bool)
    if event is not None:
        m[event.start : min(event.start + event.duration, n_steps)] = True
    return m


@dataclass(frozen=True)
class EpisodeSpec:
    """One evaluation/training case: a calendar day and its DR event (or None)."""

    month: int
    day: int
    dr: DREvent | None = None

    @property
    def label(self) -> str:
        tag = "noDR" if self.dr is None else f"DR@{self.dr.start}+{self.dr.duration}<{self.dr.p_limit:.1f}kW"
        return f"{self.month:02d}-{self.day:02d}_{tag}"


def evaluation_cases(days: list[tuple[int, int]] | None = None, seed: int = 2026) -> list[EpisodeSpec]:
    """PROBLEM.md §7 protocol: each test day twice, without DR and with one DR event from ``seed``.

    The DR events are always drawn (never None) from the training distribution of start,
    duration and limit, one per day in order, so every controller sees the same cases.
    """
    days = days if days is not None else [(8, d) for d in range(1, 11)]
    rng = np.random.default_rng(seed)
    cases: list[EpisodeSpec] = []
    for m, d in days:
        start = int(rng.integers(DR_START_MIN_STEP, DR_START_MAX_STEP + 1))
        event = DREvent.from_chi(start, float(rng.random()))
        cases.append(EpisodeSpec(m, d, None))
        cases.append(EpisodeSpec(m, d, event))
    return cases
