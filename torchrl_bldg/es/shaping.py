"""Fitness shaping (Salimans et al. 2017, §2.1; RLlib ``compute_centered_ranks``) and signed pair ranks."""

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


def pair_ranks(diff: torch.Tensor) -> torch.Tensor:
    """Signed ranks of antithetic pair differences ``d_k = F⁺_k - F⁻_k``, in ``[-0.5, 0.5]``.

    ``c_k = sign(d_k) · (r_k + 1) / (2K)`` with ``r_k`` the rank of ``|d_k|`` among the ``K``
    pairs (stable ties): odd (``d → -d`` gives ``c → -c``), zero for a tie within a pair, and
    invariant to a positive affine change of the fitness. Unlike centered ranks over the whole
    population, days that differ between pairs do not enter: each pair is compared on its own
    days only (a pair is scored on shared days, PROBLEM.md §4), and the pairs with the largest
    effect weigh most.
    """
    diff = diff.reshape(-1).double()
    n = diff.numel()
    if n == 0:
        return torch.zeros(0, dtype=torch.float32)
    if not torch.isfinite(diff).all():
        bad = torch.nonzero(~torch.isfinite(diff)).flatten()[:8].tolist()
        raise ValueError(f"non-finite fitness difference at pairs {bad}: cannot rank")
    order = torch.argsort(diff.abs(), stable=True)
    ranks = torch.empty(n, dtype=torch.float64)
    ranks[order] = torch.arange(n, dtype=torch.float64)
    return (torch.sign(diff) * (ranks + 1) / (2 * n)).to(torch.float32)


def shape_fitness(fitness: torch.Tensor, method: str = "centered_rank") -> torch.Tensor:
    """Apply the configured shaping: ``"centered_rank"`` or ``"none"`` (raw fitness)."""
    if method == "centered_rank":
        return centered_ranks(fitness)
    if method == "none":
        return fitness.clone()
    raise ValueError(f"unknown fitness shaping {method!r} (use 'centered_rank' or 'none')")
