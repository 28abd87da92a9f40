"""Differentiable predictive control (DPC): policy gradients through the ROM rollout.

The env's ROM, power and cost are torch code, so the mean daily cost of a batch of training
episodes is a differentiable function of the policy weights. :class:`DPC` minimizes it by
backpropagation through time over the whole day (or truncated BPTT), with Adam, gradient-norm
clipping and a learning-rate schedule. Every step draws a fresh batch of training episodes
exactly as the env's train mode draws them (July days, the paper's DR distribution, the env's
``init_noise_std``) from the env's own generator, so a run is reproducible from its seed and a
checkpoint (``state_dict`` holds the generator state) resumes it exactly.

The rollout is the env's own (:meth:`torchrl_bldg.envs.BuildingEnv.evaluate_policy` with
``differentiable=True``): the same step and observation code as the lean ES path and the
TorchRL path — DPC adds no dynamics, costs or observation of its own. The observation is the
env's spec (``env.obs_spec``: zone history, forecasts) written by the env's one writer
(:meth:`~torchrl_bldg.envs.core.EnvCore.write_observation`), so the gradient also flows through
the zone-history pieces (the previous temperatures); the policy must read that spec.

The policy acts with :meth:`~torchrl_bldg.modules.PolicyMLP.act` (clamp to [-1, 1], as ES
acts and as the env clips), so the gradient is the exact gradient of the evaluated cost;
saturated action components contribute no gradient.

Algorithm code only: no files, no tracking (the recipe ``recipes/dpc.py`` does that).
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from typing import Any

import torch

from ..envs.layout import T_STEPS
from ..modules.policy import check_obs_spec

__all__ = ["DPC", "DPCConfig"]

SCHEDULES = ("cosine", "constant", "linear")


@dataclass
class DPCConfig:
    """Hyper-parameters of :class:`DPC` (each field's comment: its meaning and units)."""

    lr: float = 1e-3  # Adam step size at the start (after warm-up)
    lr_final: float = 1e-4  # step size at the last step (cosine / linear schedules)
    schedule: str = "cosine"  # cosine | linear | constant
    warmup_steps: int = 0  # linear lr warm-up from lr/10 over this many steps
    # planned gradient steps (the schedule's length), each on episodes_per_step fresh days (BPTT over 288 steps)
    steps: int = 400
    # training episodes per gradient step (the batch; train-mode draws: July days, the paper's DR distribution)
    episodes_per_step: int = 128
    grad_clip: float | None = 1.0  # max global gradient norm (null / 0: no clipping)
    bptt_truncation: int | None = None  # detach the zone temperatures every this many steps (null: full 288-step BPTT)
    # loss = cost_scale x the mean daily cost (keeps the gradient norm where grad_clip means something; Adam itself is
    # scale-free)
    cost_scale: float = 0.01
    weight_decay: float = 0.0  # decoupled weight decay (AdamW); 0: plain Adam
    adam_beta1: float = 0.9  # Adam beta1
    adam_beta2: float = 0.999  # Adam beta2
    adam_eps: float = 1e-8  # Adam epsilon

    def __post_init__(self) -> None:
        if not self.lr > 0 or not self.lr_final >= 0:
            raise ValueError(f"lr={self.lr}, lr_final={self.lr_final}: need lr > 0 and lr_final >= 0")
        if self.schedule not in SCHEDULES:
            raise ValueError(f"schedule={self.schedule!r}: use one of {list(SCHEDULES)}")
        if int(self.steps) < 1 or int(self.episodes_per_step) < 1 or int(self.warmup_steps) < 0:
            raise ValueError(
                f"steps={self.steps}, episodes_per_step={self.episodes_per_step}, "
                f"warmup_steps={self.warmup_steps}: need steps >= 1, episodes >= 1, warmup >= 0"
            )
        if self.bptt_truncation is not None and not 1 <= int(self.bptt_truncation) <= T_STEPS:
            raise ValueError(f"bptt_truncation={self.bptt_truncation}: a number of steps in 1..{T_STEPS}, or null")
        if self.grad_clip is not None and self.grad_clip < 0:
            raise ValueError(f"grad_clip={self.grad_clip}: must be >= 0 or null")
        if not self.cost_scale > 0:
            raise ValueError(f"cost_scale={self.cost_scale}: must be > 0")

    def as_dict(self) -> dict[str, Any]:
        return asdict(self)


class DPC:
    """Gradient descent on the mean daily cost through the differentiable ROM rollout.

    Args:
        policy: the policy module (``act(obs) → action`` in [-1, 1]); its parameters are
            optimized in place.
        cfg: :class:`DPCConfig`.

    ``step(env)`` does one gradient step on ``cfg.episodes_per_step`` fresh training episodes
    of ``env`` (a :class:`~torchrl_bldg.envs.BuildingEnv` in train mode) and returns its
    statistics; ``state_dict()`` / ``load_state_dict()`` hold everything for an exact resume
    (policy, optimizer, schedule position, the env generator's state is the caller's — see
    :meth:`state_dict`'s ``env`` argument).
    """

    def __init__(self, policy: torch.nn.Module, cfg: DPCConfig) -> None:
        self.policy = policy
        self.cfg = cfg
        params = [p for p in policy.parameters() if p.requires_grad]
        kw = dict(lr=cfg.lr, betas=(cfg.adam_beta1, cfg.adam_beta2), eps=cfg.adam_eps)
        self.optimizer = (
            torch.optim.AdamW(params, weight_decay=cfg.weight_decay, **kw)
            if cfg.weight_decay
            else torch.optim.Adam(params, **kw)
        )
        self.iteration = 0
        self._set_lr()

    # ------------------------------------------------------------------ schedule
    def lr_at(self, k: int) -> float:
        """Step size of gradient step ``k`` (0-based)."""
        c = self.cfg
        if c.warmup_steps and k < c.warmup_steps:
            return c.lr * (0.1 + 0.9 * k / c.warmup_steps)
        if c.schedule == "constant":
            return c.lr
        span = max(1, int(c.steps) - int(c.warmup_steps) - 1)
        x = min(1.0, max(0.0, (k - c.warmup_steps) / span))
        if c.schedule == "linear":
            return c.lr + (c.lr_final - c.lr) * x
        return c.lr_final + 0.5 * (c.lr - c.lr_final) * (1.0 + math.cos(math.pi * x))

    def _set_lr(self) -> None:
        lr = self.lr_at(self.iteration)
        for g in self.optimizer.param_groups:
            g["lr"] = lr

    # ------------------------------------------------------------------ one step
    def loss(self, env, cases) -> tuple[torch.Tensor, Any]:
        """Scaled mean daily cost of ``cases`` (with grad) and the episode sums."""
        if (spec := getattr(env, "obs_spec", None)) is not None:
            check_obs_spec(self.policy, spec, "the DPC policy", "the env")
        out = env.evaluate_policy(self.policy.act, cases, differentiable=True, bptt_truncation=self.cfg.bptt_truncation)
        return out.get("cost").mean() * self.cfg.cost_scale, out

    def update(self, loss: torch.Tensor, out: Any = None) -> dict[str, float]:
        """Backpropagate ``loss`` (from :meth:`loss`), clip the gradient norm, take the Adam step at
        the schedule's lr; returns ``loss``, ``grad_norm``, ``lr`` and the episodes' mean terms."""
        if not bool(torch.isfinite(loss)):
            raise FloatingPointError(
                f"DPC step {self.iteration}: the training cost is "
                f"{float(loss)} (diverged); lower dpc.lr or set dpc.grad_clip"
            )
        self._set_lr()
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        params = [p for g in self.optimizer.param_groups for p in g["params"]]
        if self.cfg.grad_clip:
            gnorm = torch.nn.utils.clip_grad_norm_(params, float(self.cfg.grad_clip))
        else:
            gnorm = torch.linalg.vector_norm(
                torch.stack([p.grad.detach().norm() for p in params if p.grad is not None])
            )
        if not bool(torch.isfinite(gnorm)):
            self.optimizer.zero_grad(set_to_none=True)
            raise FloatingPointError(f"DPC step {self.iteration}: non-finite gradient norm {float(gnorm)}")
        self.optimizer.step()
        self.iteration += 1
        stats = {
            "loss": float(loss.detach()),
            "grad_norm": float(gnorm),
            "lr": float(self.optimizer.param_groups[0]["lr"]),
        }
        if out is not None:
            with torch.no_grad():
                stats.update(
                    {
                        f"{k}_mean": float(out.get(k).double().mean())
                        for k in ("cost", "discomfort", "energy", "dr_violation", "peak_power")
                    }
                )
        return stats

    def step(self, env) -> dict[str, float]:
        """One gradient step on ``cfg.episodes_per_step`` fresh training episodes drawn by ``env``
        (train mode): :meth:`loss` then :meth:`update`, plus ``env_steps`` and timings."""
        t0 = time.perf_counter()
        loss, out = self.loss(env, env.sample_cases(int(self.cfg.episodes_per_step)))
        t_fwd = time.perf_counter() - t0
        stats = self.update(loss, out)
        return {
            **stats,
            "env_steps": int(self.cfg.episodes_per_step) * T_STEPS,
            "time_forward_s": t_fwd,
            "time_step_s": time.perf_counter() - t0,
        }

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Policy weights, optimizer state, iteration and config (tensors / plain data only)."""
        return {
            "policy": {k: v.detach().clone() for k, v in self.policy.state_dict().items()},
            "policy_config": self.policy.config(),  # the architecture a resume rebuilds (e.g. an ES normalizer)
            "optimizer": self.optimizer.state_dict(),
            "iteration": int(self.iteration),
            "config": self.cfg.as_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.policy.load_state_dict(state["policy"], strict=True)
        self.optimizer.load_state_dict(state["optimizer"])
        self.iteration = int(state["iteration"])
        self._set_lr()
