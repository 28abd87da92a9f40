"""Step-size schedules shared by the learners (ES's lr and σ per generation, PPO's learning rates
per batch): constant, or a linear / cosine decay from a start value to a fraction of it."""

from __future__ import annotations

import math

SCHEDULES = ("constant", "linear", "cosine")


def scheduled(start: float, schedule: str, final: float, generation: int, span: int) -> float:
    """``start`` decayed to ``final · start`` over ``span`` steps (generations, batches), then held.

    ``generation``: the 0-based step; ``final``: the end value as a fraction of ``start``."""
    if schedule == "constant":
        return float(start)
    if schedule not in SCHEDULES:
        raise ValueError(f"schedule={schedule!r}: use one of {', '.join(SCHEDULES)}")
    if span < 1:
        raise ValueError(f"a {schedule!r} schedule needs schedule_generations >= 1 (the generations it spans)")
    frac = min(max(generation, 0) / span, 1.0)
    end = start * final
    if schedule == "linear":
        return float(start + (end - start) * frac)
    return float(end + (start - end) * 0.5 * (1.0 + math.cos(math.pi * frac)))
