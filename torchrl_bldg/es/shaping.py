"""Fitness shaping (Salimans et al. 2017, §2.1; RLlib ``compute_centered_ranks``)."""

from __future__ import annotations

import torch


def centered_ranks(x: torch.Tensor) -> torch.Tensor:
    """Replace each value by its rank, scaled to ``[-0.5, 0.5]``.

    ``rank / (n - 1) - 0.5`` over all entries of ``x`` (any shape; ranks are over the
    flattened tensor). Ties are broken by position (stable sort), so the result is a
    deterministic function of ``x``. Invariant to any strictly increasing transform of
    ``x``; sums to zero. A single entry maps to 0.

    Args:
        x: fitness values, any shape (higher = better).
    Returns:
        float tensor of the same shape and dtype (float32 for integer input).
    """
    flat = x.reshape(-1)
    n = flat.numel()
    dtype = x.dtype if x.is_floating_point() else torch.float32
    if n == 0:
        return torch.empty_like(x, dtype=dtype)
    if n == 1:
        return torch.zeros_like(x, dtype=dtype)
    if x.is_floating_point() and not torch.isfinite(flat).all():
        bad = torch.nonzero(~torch.isfinite(flat)).flatten()[:8].tolist()
        raise ValueError(f"non-finite fitness at members {bad}: cannot rank")
    order = torch.argsort(flat, stable=True)
    ranks = torch.empty(n, dtype=torch.float64, device=x.device)
    ranks[order] = torch.arange(n, dtype=torch.float64, device=x.device)
    return (ranks / (n - 1) - 0.5).to(dtype).reshape(x.shape)


def shape_fitness(fitness: torch.Tensor, method: str = "centered_rank") -> torch.Tensor:
    """Apply the configured shaping: ``"centered_rank"`` or ``"none"`` (raw fitness)."""
    if method == "centered_rank":
        return centered_ranks(fitness)
    if method == "none":
        return fitness.clone()
    raise ValueError(f"unknown fitness shaping {method!r} (use 'centered_rank' or 'none')")
