"""PPO's hyper-parameters and their defaults: the ``ppo:`` section of the PPO recipe."""

from __future__ import annotations

import math
from dataclasses import dataclass

from ..modules.schedules import SCHEDULES, scheduled


@dataclass
class PPOConfig:
    """PPO hyper-parameters (units: steps, frames, nats)."""

    num_envs: int = 64  # episodes per batch (degree of parallelism, paper Fig. 3)
    steps_per_env: int = 288  # steps per env per batch (288 = one whole day, every batch = num_envs days)
    epochs: int = 4  # passes over each batch
    minibatch_size: int = 2048  # samples per gradient step (a random permutation of the batch, without replacement)
    gamma: float = 0.99  # discount per 5-min step
    gae_lambda: float = 0.95  # GAE lambda
    # recompute GAE with the current critic before every epoch (false: once per batch, as SB3)
    gae_every_epoch: bool = False
    clip_epsilon: float = 0.2  # clip range of the probability ratio
    # actor Adam step size alpha_2 (paper: 5e-6); 5e-5 = the probe: measured here it improves the non-DR
    # days, 3e-4 diverged (KL 2.6)
    actor_lr: float = 5e-5
    critic_lr: float = 1e-3  # critic Adam step size
    # constant | linear | cosine: both learning rates decay from their value at the first batch to lr_final x it at
    # the last (CleanRL's anneal_lr is linear to 0); a function of the batch index only, so a resume keeps it
    lr_schedule: str = "constant"
    lr_final: float = 0.1  # the schedule's end lr as a fraction of actor_lr / critic_lr, in (0, 1]
    adam_eps: float = 1e-5  # Adam epsilon of both optimizers
    max_grad_norm: float = 0.5  # per network; 0 disables clipping
    entropy_coeff: float = 0.0  # weight of the entropy bonus in the loss
    critic_coeff: float = 1.0  # weight of the critic loss
    loss_critic_type: str = "l2"  # l2 | smooth_l1 | l1
    normalize_advantage: bool = True  # per minibatch
    reward_scale: float = 0.01  # PPO reward = -cost * reward_scale (fixed and recorded; DR-day costs reach ~1.5e4/day)
    value_warmup_batches: int = 5  # critic-only batches before the actor is updated
    num_workers: int = 1  # > 1: MultiSyncCollector with num_envs/num_workers envs per process (not exactly resumable)

    def __post_init__(self) -> None:
        """Range checks; messages name the field as ``field=value: why``."""
        for k in ("num_envs", "steps_per_env", "epochs", "minibatch_size", "num_workers"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k}={getattr(self, k)}: must be >= 1")
        if self.num_envs % self.num_workers:
            raise ValueError(f"num_envs={self.num_envs}: must be a multiple of ppo.num_workers={self.num_workers}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise ValueError(
                f"gamma={self.gamma}, gae_lambda={self.gae_lambda}: need 0 < gamma <= 1 and 0 <= gae_lambda <= 1"
            )
        for k in ("actor_lr", "critic_lr", "adam_eps", "reward_scale", "clip_epsilon"):
            if not 0 < getattr(self, k) < math.inf:
                raise ValueError(f"{k}={getattr(self, k)}: must be a finite number > 0")
        for k in ("max_grad_norm", "entropy_coeff", "critic_coeff", "value_warmup_batches"):
            if not 0 <= getattr(self, k) < math.inf:
                raise ValueError(f"{k}={getattr(self, k)}: must be a finite number >= 0")
        if self.lr_schedule not in SCHEDULES:
            raise ValueError(f"lr_schedule={self.lr_schedule!r}: use one of {', '.join(SCHEDULES)}")
        if not 0 < self.lr_final <= 1:
            raise ValueError(f"lr_final={self.lr_final}: must be in (0, 1] (a fraction of actor_lr / critic_lr)")
        if self.loss_critic_type not in ("l2", "smooth_l1", "l1"):
            raise ValueError(f"loss_critic_type={self.loss_critic_type!r}: use l2, smooth_l1 or l1")

    @property
    def frames_per_batch(self) -> int:
        return self.num_envs * self.steps_per_env

    def lrs_at(self, batch: int, n_batches: int) -> tuple[float, float]:
        """``(actor lr, critic lr)`` of the 0-based ``batch`` of a run of ``n_batches``."""
        span = max(1, n_batches - 1)
        return tuple(
            scheduled(lr, self.lr_schedule, self.lr_final, batch, span) for lr in (self.actor_lr, self.critic_lr)
        )
