"""PPO from TorchRL components, for fine-tuning an ES policy or training from scratch (SPEC §4, paper §IV-B/C).

One :class:`PPOTrainer` iteration (:meth:`PPOTrainer.step`) is

1. **collect** — a TorchRL :class:`~torchrl.collectors.Collector` runs the stochastic actor
   for ``steps_per_env`` steps on a batched :class:`~torchrl_bldg.envs.BuildingEnv` of
   ``num_envs`` episodes in one process (``num_workers > 1``: a
   :class:`~torchrl.collectors.MultiSyncCollector` of that many processes, each with
   ``num_envs / num_workers`` episodes). With ``steps_per_env = 288`` every batch is exactly
   one day per env; ``reset_at_each_iter`` makes every batch start from fresh draws;
2. **reward scale** — ``("next", "reward") *= reward_scale`` (a fixed, recorded constant:
   DR-day costs reach ~1.5e4 per day, so the unscaled returns would dwarf the critic's init);
3. **update** (:func:`ppo_update`) — ``epochs`` times: :class:`~torchrl.objectives.value.GAE`
   (γ, λ) with the current critic, then the batch goes into a replay buffer whose
   :class:`~torchrl.data.replay_buffers.samplers.SamplerWithoutReplacement` yields
   ``minibatch_size`` minibatches; each minibatch is one :class:`~torchrl.objectives.ClipPPOLoss`
   step with separate Adam optimizers for the actor (``actor_lr``, the paper's α2) and the
   critic (``critic_lr``) and gradient-norm clipping. During the first
   ``value_warmup_batches`` batches only the critic is trained (a pretrained actor meeting
   a fresh critic would otherwise follow noise advantages).

Diagnostics returned per batch (means over minibatches): ``loss_objective``,
``loss_critic``, ``kl_approx``, ``clip_fraction``, ``explained_variance`` (of the value
targets by the critic), ``entropy`` (of the Gaussian, nats), ``std_mean`` (σ),
``grad_norm_actor``/``grad_norm_critic`` (before clipping), and training-episode statistics
(mean daily ``cost``, ``discomfort``, ``energy``, ``dr_violation`` of the *exploring* policy).

Exact resume: :meth:`PPOTrainer.state_dict` holds the actor–critic, both optimizers, the
counters, the torch global RNG (action sampling, minibatch permutations) and the env's
generator (episode draws). Loading it into a freshly built trainer and stepping gives the
same parameters as an uninterrupted run (single-process collector only; worker processes
of a ``MultiSyncCollector`` keep their own RNGs). This module does no I/O.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase

from ..modules.ppo import PPOActorCritic

__all__ = ["PPOConfig", "PPOTrainer", "make_ppo", "ppo_update"]


@dataclass
class PPOConfig:
    """PPO hyper-parameters (the recipe's ``ppo:`` section; units: steps, frames, nats)."""

    num_envs: int = 64  # episodes per batch (degree of parallelism, paper Fig. 3)
    steps_per_env: int = 288  # steps per env per batch (288 = one whole day)
    epochs: int = 4  # passes over each batch
    minibatch_size: int = 2048  # samples per gradient step
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_epsilon: float = 0.2
    actor_lr: float = 5e-5  # α2 (paper: 5e-6)
    critic_lr: float = 1e-3
    adam_eps: float = 1e-5
    max_grad_norm: float = 0.5  # per network; <= 0 disables clipping
    entropy_coeff: float = 0.0
    critic_coeff: float = 1.0
    loss_critic_type: str = "l2"
    normalize_advantage: bool = True
    reward_scale: float = 0.01  # reward = -cost * reward_scale inside PPO (fixed, recorded)
    value_warmup_batches: int = 5  # critic-only batches at the start
    num_workers: int = 1  # > 1: MultiSyncCollector over that many processes

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "PPOConfig":
        names = {f.name for f in dataclasses.fields(cls)}
        extra = set(d) - names
        if extra:
            raise ValueError(f"unknown ppo config keys {sorted(extra)} (allowed: {sorted(names)})")
        cfg = cls(**dict(d))
        cfg.validate()
        return cfg

    def validate(self) -> None:
        if self.num_envs < 1 or self.steps_per_env < 1 or self.epochs < 1 or self.minibatch_size < 1:
            raise ValueError(f"ppo sizes must be positive: {self}")
        if self.num_workers < 1 or self.num_envs % self.num_workers:
            raise ValueError(f"ppo.num_envs={self.num_envs} must be a multiple of ppo.num_workers={self.num_workers}")
        if not (0 < self.gamma <= 1 and 0 <= self.gae_lambda <= 1):
            raise ValueError(f"need 0 < gamma <= 1 and 0 <= gae_lambda <= 1, got {self.gamma}, {self.gae_lambda}")
        if self.reward_scale <= 0:
            raise ValueError(f"ppo.reward_scale must be > 0, got {self.reward_scale}")

    @property
    def frames_per_batch(self) -> int:
        return self.num_envs * self.steps_per_env

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _grad_norm(params: list[torch.nn.Parameter], max_norm: float) -> float:
    if max_norm and max_norm > 0:
        return float(torch.nn.utils.clip_grad_norm_(params, max_norm))
    grads = [p.grad.detach().norm() for p in params if p.grad is not None]
    return float(torch.stack(grads).norm()) if grads else 0.0


class PPOTrainer:
    """PPO state and loop pieces: collector, GAE, ClipPPOLoss, replay buffer, optimizers, counters.

    Args:
        actor_critic: the :class:`PPOActorCritic` to train (warm-started or fresh).
        env_factory: picklable zero-argument callable returning a batched train-mode
            ``BuildingEnv`` of ``num_envs / num_workers`` episodes (see
            ``recipes/ppo_utils.py``), or a list of ``num_workers`` such callables (one per
            collector process, e.g. with different seeds); any TorchRL env with
            ``"observation"`` (…, obs_dim) and a 6-dim action works.
        cfg: :class:`PPOConfig`.
    """

    def __init__(self, actor_critic: PPOActorCritic, env_factory: Callable[[], Any] | Sequence[Callable[[], Any]], cfg: PPOConfig) -> None:
        from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
        from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
        from torchrl.objectives import ClipPPOLoss
        from torchrl.objectives.value import GAE

        cfg.validate()
        self.cfg = cfg
        self.ac = actor_critic
        factories = list(env_factory) if isinstance(env_factory, Sequence) else [env_factory] * cfg.num_workers
        if len(factories) != cfg.num_workers:
            raise ValueError(f"{len(factories)} env factories for ppo.num_workers={cfg.num_workers}")
        if cfg.num_workers == 1:
            from torchrl.collectors import Collector

            self.env = factories[0]()
            self.collector = Collector(
                self.env,
                actor_critic.actor,
                frames_per_batch=cfg.frames_per_batch,
                total_frames=-1,
                reset_at_each_iter=True,
                auto_register_policy_transforms=False,
            )
        else:
            from torchrl.collectors import MultiSyncCollector

            self.env = None
            self.collector = MultiSyncCollector(
                factories,
                actor_critic.actor,
                frames_per_batch=cfg.frames_per_batch,
                total_frames=-1,
                reset_at_each_iter=True,
                cat_results="stack",
            )
        self._iter = iter(self.collector)
        self.advantage = GAE(gamma=cfg.gamma, lmbda=cfg.gae_lambda, value_network=actor_critic.critic, average_gae=False)
        self.loss = ClipPPOLoss(
            actor_critic.actor,
            actor_critic.critic,
            clip_epsilon=cfg.clip_epsilon,
            entropy_bonus=cfg.entropy_coeff > 0,
            entropy_coeff=cfg.entropy_coeff if cfg.entropy_coeff > 0 else None,
            critic_coeff=cfg.critic_coeff,
            loss_critic_type=cfg.loss_critic_type,
            normalize_advantage=cfg.normalize_advantage,
        )
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(cfg.frames_per_batch),
            sampler=SamplerWithoutReplacement(),
            batch_size=min(cfg.minibatch_size, cfg.frames_per_batch),
        )
        self.actor_params = list(actor_critic.loc_net.parameters()) + list(actor_critic.scale_module.parameters())
        self.critic_params = list(actor_critic.value_net.parameters())
        self.actor_optim = torch.optim.Adam(self.actor_params, lr=cfg.actor_lr, eps=cfg.adam_eps)
        self.critic_optim = torch.optim.Adam(self.critic_params, lr=cfg.critic_lr, eps=cfg.adam_eps)
        self.batches = 0  # collected + updated batches
        self.env_steps = 0  # frames collected by this trainer
        self.updates = 0  # gradient steps

    # ------------------------------------------------------------------ loop pieces
    def collect(self) -> TensorDictBase:
        """One batch ``[num_envs, steps_per_env]`` from the collector, rewards scaled."""
        data = next(self._iter)
        data.set(("next", "reward"), data.get(("next", "reward")) * self.cfg.reward_scale)
        return data

    def step(self) -> dict[str, float]:
        """Collect one batch and update on it; returns the diagnostics of :func:`ppo_update`."""
        data = self.collect()
        m = episode_stats(data)
        m.update(ppo_update(self, data))
        return m

    @property
    def in_warmup(self) -> bool:
        return self.batches < self.cfg.value_warmup_batches

    # ------------------------------------------------------------------ state (exact resume)
    def state_dict(self) -> dict[str, Any]:
        """Tensors and plain containers only (``torch.load(weights_only=True)``-safe)."""
        return {
            "actor_critic": {k: v.detach().clone() for k, v in self.ac.state_dict().items()},
            "actor_critic_config": self.ac.config(),
            "actor_optim": self.actor_optim.state_dict(),
            "critic_optim": self.critic_optim.state_dict(),
            "batches": self.batches,
            "env_steps": self.env_steps,
            "updates": self.updates,
            "torch_rng": torch.get_rng_state(),
            "env_rng": None if self.env is None else self.env.generator.get_state(),
            "ppo_config": self.cfg.to_dict(),
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        """Restore a :meth:`state_dict` into this (freshly built) trainer; the next batch continues exactly."""
        if state["actor_critic_config"] != self.ac.config():
            raise ValueError(f"checkpoint actor-critic config {state['actor_critic_config']} differs from {self.ac.config()}")
        self.ac.load_state_dict(state["actor_critic"], strict=True)
        self.actor_optim.load_state_dict(state["actor_optim"])
        self.critic_optim.load_state_dict(state["critic_optim"])
        self.batches, self.env_steps, self.updates = int(state["batches"]), int(state["env_steps"]), int(state["updates"])
        torch.set_rng_state(state["torch_rng"])
        if self.env is not None and state.get("env_rng") is not None:
            self.env.generator.set_state(state["env_rng"])

    def close(self) -> None:
        try:
            self.collector.shutdown()
        except Exception:  # already closed
            pass


def episode_stats(data: TensorDictBase) -> dict[str, float]:
    """Cost terms of a batch ``[num_envs, T]`` of the *exploring* policy.

    ``batch_<k>``: per-env sum over the batch's T steps (mean over envs) — always;
    ``episode_<k>``: the same when every env ends its day in the batch (``steps_per_env = 288``:
    one whole day per env), i.e. the mean daily cost of the training episodes.
    """
    nxt = data.get("next")
    done = nxt.get("done").squeeze(-1)
    m: dict[str, float] = {"episodes": float(done.sum())}
    whole_days = bool(done[..., -1].all()) and int(done.sum()) == done.shape[0]
    for k in ("cost", "discomfort", "energy", "dr_violation"):
        if k in nxt.keys():
            v = float(nxt.get(k).double().sum(-1).mean())
            m[f"batch_{k}"] = v
            if whole_days:
                m[f"episode_{k}"] = v
    return m


def ppo_update(trainer: PPOTrainer, data: TensorDictBase) -> dict[str, float]:
    """The PPO update on one collected batch (``[num_envs, T]``, rewards already scaled).

    Runs ``epochs`` × (GAE with the current critic → minibatches without replacement →
    ClipPPOLoss step on the critic, and on the actor once past the value warm-up).
    Advances the trainer's counters. Returns the mean diagnostics (see module docstring).
    """
    cfg, ac = trainer.cfg, trainer.ac
    warm = trainer.in_warmup
    sums: dict[str, float] = {}
    n = 0
    for _ in range(cfg.epochs):
        with torch.no_grad():
            data = trainer.advantage(data)
        trainer.buffer.empty()
        trainer.buffer.extend(data.reshape(-1))
        for batch in trainer.buffer:
            loss = trainer.loss(batch)
            trainer.critic_optim.zero_grad(set_to_none=True)
            trainer.actor_optim.zero_grad(set_to_none=True)
            if warm:
                total = loss["loss_critic"]
            else:
                total = loss["loss_critic"] + loss["loss_objective"]
                if "loss_entropy" in loss.keys():
                    total = total + loss["loss_entropy"]
            total.backward()
            gc = _grad_norm(trainer.critic_params, cfg.max_grad_norm)
            trainer.critic_optim.step()
            ga = float("nan")
            if not warm:
                ga = _grad_norm(trainer.actor_params, cfg.max_grad_norm)
                trainer.actor_optim.step()
            trainer.updates += 1
            rec = {k: float(loss[k].detach().mean()) for k in ("loss_objective", "loss_critic", "kl_approx", "clip_fraction", "explained_variance") if k in loss.keys()}
            rec["grad_norm_critic"] = gc
            rec["grad_norm_actor"] = ga
            for k, v in rec.items():
                sums[k] = sums.get(k, 0.0) + v
            n += 1
    out = {k: v / max(n, 1) for k, v in sums.items()}
    with torch.no_grad():
        adv = data.get("advantage")
        out["advantage_std"] = float(adv.std())
        out["value_target_mean"] = float(data.get("value_target").mean())
    out["entropy"] = ac.entropy()
    out["std_mean"] = float(ac.std().mean())
    out["warmup"] = float(warm)
    out["minibatches"] = float(n)
    trainer.batches += 1
    trainer.env_steps += int(data.numel())
    if trainer.env is None:  # multi-process collector: new weights to the workers
        trainer.collector.update_policy_weights_()
    return out


def make_ppo(actor_critic: PPOActorCritic, env_factory: Callable[[], Any], cfg: PPOConfig | Mapping[str, Any]) -> PPOTrainer:
    """Build a :class:`PPOTrainer` (``cfg`` as :class:`PPOConfig` or its dict)."""
    if not isinstance(cfg, PPOConfig):
        cfg = PPOConfig.from_dict(cfg)
    return PPOTrainer(actor_critic, env_factory, cfg)
