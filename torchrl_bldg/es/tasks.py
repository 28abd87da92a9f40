"""Small synthetic tasks for ES (tests, smoke runs, the Ray backend on a laptop).

:class:`TrackingTask` implements the :class:`~torchrl_bldg.es.core.EpisodicTask` protocol of
``BuildingEnv`` (``sample_cases`` / ``evaluate_policy``) with a cheap batched linear
system, so the ES machinery (population vmap, CRN, Ray slicing, checkpoints) can be
exercised in milliseconds. :func:`quadratic_fitness` is a parameter-space objective with a
known gradient for testing the estimator.
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from tensordict import TensorDict, TensorDictBase

from ..building import constants as C


class TrackingTask:
    """Track a fixed nonlinear target action from a drifting observation.

    State ``x_t ∈ R^obs_dim``; observation ``tanh(x_t)``; target ``a*_t = tanh(obs K*ᵀ)``
    (``K*`` fixed by ``seed``); reward ``-‖a_t - a*_t‖²``; dynamics
    ``x_{t+1} = ρ x_t + (1-ρ) roll(x_t) + 0.1 a_t-driven term`` so actions matter for the
    future. Cases: initial states ``x_0 ~ N(0, 0.5²)`` from the caller's generator.

    Args:
        obs_dim: observation size (default ``OBS_DIM`` = 108, the building observation).
        act_dim: action size (default ``ACTION_DIM`` = 6).
        episode_steps: steps per episode.
        seed: fixes ``K*`` and the action-coupling matrix.
    """

    def __init__(
        self, obs_dim: int = C.OBS_DIM, act_dim: int = C.ACTION_DIM, episode_steps: int = 16, seed: int = 0
    ) -> None:
        g = torch.Generator().manual_seed(int(seed))
        self.obs_dim, self.act_dim, self.episode_steps = int(obs_dim), int(act_dim), int(episode_steps)
        self.K = torch.randn(act_dim, obs_dim, generator=g) * (1.5 / obs_dim**0.5)
        self.Bu = torch.randn(obs_dim, act_dim, generator=g) * 0.1
        self.rho = 0.9

    def sample_cases(self, n: int, generator: torch.Generator | None = None) -> TensorDict:
        """``n`` initial states: TensorDict(batch ``[n]``) with ``"x0"`` ``(n, obs_dim)``."""
        x0 = torch.randn(int(n), self.obs_dim, generator=generator) * 0.5
        return TensorDict({"x0": x0}, batch_size=[int(n)])

    @torch.no_grad()
    def evaluate_policy(
        self, policy: Callable[[torch.Tensor], torch.Tensor], cases: TensorDictBase | None = None
    ) -> TensorDict:
        """Run ``policy: (n, obs_dim) → (n, act_dim)`` on the cases; episode sums ``return``/``cost``."""
        if cases is None:
            raise ValueError("TrackingTask.evaluate_policy needs cases")
        x = cases.get("x0").clone()
        n = x.shape[0]
        cost = torch.zeros(n)
        obs = torch.empty(n, self.obs_dim)
        for _ in range(self.episode_steps):
            torch.tanh(x, out=obs)
            a = policy(obs)
            target = torch.tanh(obs @ self.K.t())
            cost += ((a - target) ** 2).sum(-1)
            x = self.rho * x + (1 - self.rho) * torch.roll(x, 1, dims=-1) + a @ self.Bu.t()
        return TensorDict({"return": -cost, "cost": cost}, batch_size=[n])


def quadratic_fitness(target: TensorDictBase, curvature: float = 1.0) -> Callable[[TensorDictBase], torch.Tensor]:
    """``F(θ) = -½ c ‖θ - θ*‖²`` over member parameters (batch ``[M]``) → ``(M,)``; ``∇F = -c (θ - θ*)``."""

    def fitness(params: TensorDictBase) -> torch.Tensor:
        tot = torch.zeros(params.batch_size[0], dtype=torch.float64)
        for key, p in params.items(include_nested=True, leaves_only=True):
            d = (p - target.get(key)).double()
            tot += (d * d).reshape(d.shape[0], -1).sum(-1)
        return -0.5 * curvature * tot

    return fitness
