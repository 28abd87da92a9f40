"""Helpers of the PPO and two-stage recipes (TorchRL sota-implementations style ``make_*``).

* :func:`make_train_env_factories` — one picklable factory per collector process of the
  batched training env (``ppo.num_envs / ppo.num_workers`` episodes each, own seed, lean:
  no physical piece keys);
* :func:`make_actor_critic` — the :class:`~torchrl_bldg.modules.ppo.PPOActorCritic` from
  ``cfg["init_policy"]`` (an ES policy → warm start; a PPO policy → continue it) or fresh
  from ``cfg["model"]`` (PPO from scratch, paper Fig. 3);
* :func:`ppo_metrics` — MLflow names of the trainer diagnostics.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

from utils import make_env_factory  # recipes/utils.py (on sys.path like in the recipes)


def make_train_env_factories(task_cfg: Mapping[str, Any], seed: int, num_envs: int, num_workers: int = 1) -> list[Callable[[], Any]]:
    """``num_workers`` factories of train-mode ``BuildingEnv(num_envs // num_workers)``; worker ``w`` gets seed ``seed + 1000 w``."""
    if task_cfg.get("name", "building") != "building":
        raise ValueError(f"task.name={task_cfg.get('name')!r}: PPO trains on the building env only")
    per = int(num_envs) // int(num_workers)
    return [functools.partial(make_env_factory(task_cfg, int(seed) + 1000 * w, batch_size=per), physical_pieces=False) for w in range(int(num_workers))]


def make_actor_critic(cfg: Mapping[str, Any], seed: int):
    """Warm start from ``cfg["init_policy"]`` (any URI ``load_policy`` accepts) or a fresh net.

    * a ``PolicyMLP`` with 6 outputs (an ES or DPC policy): loc network = exact copy, critic =
      its hidden layers + a fresh head, σ = ``model.init_std``;
    * a ``PPOActorCritic``: used as it is (continue PPO, σ included);
    * ``null``: both networks fresh (``model.hidden``; normc init).
    Returns ``(actor_critic, source)`` with ``source`` a short description for the logs.
    """
    from torchrl_bldg.modules import PolicyMLP, PPOActorCritic, make_ppo_actor_critic
    from torchrl_bldg.tracking import load_policy

    m = cfg["model"]
    if cfg.get("init_policy"):
        pol = load_policy(cfg["init_policy"], tracking_uri=(cfg.get("tracking") or {}).get("tracking_uri"))
        if isinstance(pol, PPOActorCritic):
            return pol.train(), f"ppo:{cfg['init_policy']}"
        if not isinstance(pol, PolicyMLP) or pol.out_dim != 6:
            raise ValueError(f"init_policy={cfg['init_policy']}: a {type(pol).__name__}; PPO warm-starts from a 6-output PolicyMLP or a PPOActorCritic")
        ac = make_ppo_actor_critic(pol, init_std=float(m["init_std"]), value_output_std=float(m["value_output_std"]), seed=seed)
        return ac, f"es:{cfg['init_policy']}"
    ac = make_ppo_actor_critic(None, init_std=float(m["init_std"]), hidden=tuple(int(h) for h in m["hidden"]), value_output_std=float(m["value_output_std"]), seed=seed)
    return ac, "scratch"


#: trainer diagnostics → MLflow metric names
_NAMES = {
    "loss_objective": "ppo/loss_objective",
    "loss_critic": "ppo/value_loss",
    "kl_approx": "ppo/kl",
    "clip_fraction": "ppo/clip_fraction",
    "explained_variance": "ppo/explained_variance",
    "entropy": "ppo/entropy",
    "std_mean": "ppo/std_mean",
    "grad_norm_actor": "ppo/grad_norm_actor",
    "grad_norm_critic": "ppo/grad_norm_critic",
    "advantage_std": "ppo/advantage_std",
    "value_target_mean": "ppo/value_target_mean",
    "warmup": "ppo/value_warmup",
    "episodes": "train/episodes",
    "episode_cost": "train/episode_cost",
    "episode_discomfort": "train/episode_discomfort",
    "episode_energy": "train/episode_energy",
    "episode_dr_violation": "train/episode_dr_violation",
    **{f"batch_{k}": f"train/batch_{k}" for k in ("cost", "discomfort", "energy", "dr_violation")},
    "minibatches": "ppo/minibatches",
}


def ppo_metrics(m: Mapping[str, float]) -> dict[str, float]:
    """Trainer diagnostics (:func:`torchrl_bldg.ppo.ppo_update`) → ``ppo/…`` and ``train/…`` metrics (NaNs dropped)."""
    return {_NAMES.get(k, f"ppo/{k}"): float(v) for k, v in m.items() if v == v}
