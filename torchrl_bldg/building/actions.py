"""Affine map between the normalized action space [-1, 1]^6 and physical units (PROBLEM.md §3).

Physical action ``[ṁ1..ṁ5 (kg/s), T_da (°C)]``; ``-1`` maps to the lower bound, ``+1`` to the upper.
"""

from __future__ import annotations

import torch

from . import constants as C


def action_bounds(
    dtype: torch.dtype = torch.float32, device: torch.device | str = "cpu"
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(low, high)`` physical bounds, each ``(6,)``."""
    return (
        torch.tensor(C.ACTION_LOW, dtype=dtype, device=device),
        torch.tensor(C.ACTION_HIGH, dtype=dtype, device=device),
    )


def to_physical(a_norm: torch.Tensor) -> torch.Tensor:
    """Normalized ``(..., 6)`` in [-1, 1] → physical ``(..., 6)`` (no clipping)."""
    low, high = action_bounds(a_norm.dtype, a_norm.device)
    return low + (a_norm + 1.0) * 0.5 * (high - low)


def to_normalized(a_phys: torch.Tensor) -> torch.Tensor:
    """Physical ``(..., 6)`` → normalized ``(..., 6)`` (inverse of :func:`to_physical`)."""
    low, high = action_bounds(a_phys.dtype, a_phys.device)
    return 2.0 * (a_phys - low) / (high - low) - 1.0
