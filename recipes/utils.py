"""What the recipes share (TorchRL sota-implementations style): ``make_env_factory`` /
``make_env``, ``make_validation``, ``make_policy`` and where a warm-started run's env-step axis
starts. ES, PPO and DPC train and validate through these, so they use the same building and the
same validation cases (their curves join, paper Fig. 2). The config sections: ``configs/schema.py``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any


def make_env_factory(
    task: Any, seed: int, batch_size: int = 1, stepping: bool = False, obs: Any = None, **kwargs: Any
) -> Callable[[], Any]:
    """Picklable zero-argument factory of the training task ``task`` (``TaskConfig``), one per
    process / Ray actor: the building simulation (``BuildingSim``: whole-day rollouts, what ES, DPC
    and validation use), or with ``stepping`` the TorchRL env (``BuildingEnv``: PPO's collector),
    observing ``obs`` (the recipe's ``obs:`` section; None: the paper's); ``kwargs`` go to it (e.g.
    ``physical_pieces=False``)."""
    if task.name == "tracking":
        from torchrl_bldg.es.tasks import TrackingTask

        return functools.partial(TrackingTask, episode_steps=task.episode_steps, seed=int(seed))
    from torchrl_bldg.envs import BuildingEnv, BuildingSim

    kw: dict[str, Any] = {"mode": "train", "seed": int(seed), "init_noise_std": task.init_noise_std, **kwargs}
    kw["obs"] = obs.spec() if hasattr(obs, "spec") else obs
    if task.rom_ensemble:  # one member per training episode ("dataset": the dataset's rom_ensemble.json)
        kw["rom_ensemble"] = task.rom_ensemble
    if task.dataset:
        from torchrl_bldg.data.dataset import BuildingDataset

        kw["dataset"] = BuildingDataset.load(task.dataset)
    return functools.partial(BuildingEnv if stepping else BuildingSim, int(batch_size), **kw)


def make_env(task: Any, seed: int, batch_size: int = 1, **kwargs: Any):
    """The training task itself (see :func:`make_env_factory`)."""
    return make_env_factory(task, seed, batch_size, **kwargs)()


def obs_spec(cfg: Any):
    """The recipe's ``obs:`` section as the env's ``ObservationSpec``."""
    return cfg.obs.spec()


def make_backend(b: Any, es, task_factory):
    """The ES population's backend (``backend:``): ``None`` for the local vmapped rollout, else a
    :class:`~torchrl_bldg.es.ray_backend.RayBackend` over ``b.num_actors`` actors."""
    if b.name != "ray":
        return None
    from torchrl_bldg.es.ray_backend import RayBackend

    kw = {"runtime_env": b.runtime_env} if b.runtime_env else None
    return RayBackend(
        es,
        task_factory,
        num_actors=b.num_actors,
        address=b.address,
        num_cpus_per_actor=b.num_cpus_per_actor,
        init_kwargs=kw,
    )


def make_validation(v: Any, env):
    """The shared validation protocol on ``env``'s building (fixed days × {no DR, DR}) or toy task."""
    from torchrl_bldg.evaluation.validation import Validation

    return Validation(env, days=v.days, dr_seed=v.dr_seed, n_cases=v.n_cases)


def load_init_policy(cfg: Any):
    """``cfg.init_policy`` (any URI ``load_policy`` accepts; ``models:/`` in the run's store), which must read
    the run's observation (``obs:``; an error naming both specs otherwise)."""
    from torchrl_bldg.tracking import load_policy

    return load_policy(cfg.init_policy, tracking_uri=cfg.tracking.tracking_uri, obs_dim=obs_spec(cfg))


def make_policy(cfg: Any, fresh: bool = False):
    """``cfg.init_policy`` when set (and not ``fresh``: a resume loads its checkpoint's weights),
    else a new ``PolicyMLP(6, **cfg.policy)`` seeded with ``cfg.seed`` whose output bias is the
    initial action (``policy.init_action``: the box centre, or the rule-based controller's mean
    normalized action on the validation days)."""
    from torchrl_bldg.modules import PolicyMLP

    if cfg.init_policy and not fresh:
        policy = load_init_policy(cfg)
        if not isinstance(policy, PolicyMLP) or policy.out_dim != 6:
            raise ValueError(
                f"init_policy={cfg.init_policy}: a {type(policy).__name__} with "
                f"{getattr(policy, 'out_dim', '?')} outputs; this recipe needs a PolicyMLP with 6"
            )
        return policy
    p = cfg.policy
    policy = PolicyMLP(
        out_dim=6,
        seed=int(cfg.seed),
        hidden=tuple(p.hidden),
        init=p.init,
        output_std=p.output_std,
        obs_norm=p.obs_norm,
        obs=obs_spec(cfg) if cfg.task.name == "building" else None,
    )
    if p.init_action == "rule-based":  # start at the rule-based controller's mean action on the validation days
        import torch

        if cfg.task.name != "building":
            raise ValueError(
                f"policy.init_action=rule-based needs task.name=building (the rule-based controller), "
                f"not {cfg.task.name!r}: use policy.init_action=center"
            )

        mean = make_validation(cfg.validation, make_env(cfg.task, cfg.seed)).rule_based_mean_action()
        with torch.no_grad():
            policy.layers[-1].bias.copy_(mean.clamp(-0.99, 0.99))
    return policy


def es_config(cfg: Any):
    """``cfg.es`` with ``schedule_generations: 0`` read as the run's ``train.generations`` (the span
    of a decaying lr / σ schedule; constant schedules keep 0, so a finished run can be extended)."""
    from dataclasses import replace

    if cfg.es.schedule_generations or (cfg.es.lr_schedule == cfg.es.sigma_schedule == "constant"):
        return cfg.es
    return replace(cfg.es, schedule_generations=int(cfg.train.generations))


def resolve_env_steps_offset(cfg: Any) -> int:
    """In place: ``train.env_steps_offset: null`` becomes the env steps ``init_policy`` was saved at
    (its recipe's ``meta``), so a fine-tuning curve continues the run it starts from (paper
    Fig. 2); 0 without an init policy. An explicit number is kept. Called before the run folder
    exists, so a bad ``init_policy`` is refused before anything is written."""
    from torchrl_bldg.tracking import load_policy_meta

    if cfg.train.env_steps_offset is None:
        meta = load_policy_meta(cfg.init_policy, tracking_uri=cfg.tracking.tracking_uri) if cfg.init_policy else {}
        cfg.train.env_steps_offset = int(meta.get("env_steps") or 0)
    return int(cfg.train.env_steps_offset)
