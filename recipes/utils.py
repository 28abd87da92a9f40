"""Helpers shared by the recipes (TorchRL sota-implementations style: ``make_env``, ``make_*``).

Every recipe builds its env, validation protocol and policy through these, so ES, PPO, DPC
and two-stage runs train and validate on the same building and the same cases:

* :func:`make_env_factory` / :func:`make_env` — the training task from ``cfg["task"]``:
  ``building`` (:class:`~torchrl_bldg.envs.BuildingEnv` on the shipped or a given dataset) or
  ``tracking`` (:class:`~torchrl_bldg.es.tasks.TrackingTask`, a millisecond toy for tests);
* :func:`make_validation` — :class:`~torchrl_bldg.evaluation.validation.Validation` from
  ``cfg["validation"]``;
* :func:`make_policy` — a fresh :class:`~torchrl_bldg.modules.PolicyMLP` from
  ``cfg["policy"]``, or ``cfg["init_policy"]`` loaded from the registry / a folder / a checkpoint;
* :func:`resolve_env_steps_offset` — where a warm-started run's env-step axis starts;
* :func:`validation_metrics`, :func:`progress_postfix` — what the loops log and show.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from typing import Any

TASKS = ("building", "tracking")


def make_env_factory(task_cfg: Mapping[str, Any], seed: int, batch_size: int = 1) -> Callable[[], Any]:
    """Picklable zero-argument factory of the training task (one per process / Ray actor)."""
    name = task_cfg.get("name", "building")
    if name == "building":
        from torchrl_bldg.envs import BuildingEnv

        kw: dict[str, Any] = {"mode": "train", "seed": int(seed), "init_noise_std": float(task_cfg.get("init_noise_std", 0.0) or 0.0)}
        if task_cfg.get("dataset"):
            from torchrl_bldg.data.dataset import BuildingDataset

            kw["dataset"] = BuildingDataset.load(task_cfg["dataset"])
        return functools.partial(BuildingEnv, int(batch_size), **kw)
    if name == "tracking":
        from torchrl_bldg.es.tasks import TrackingTask

        return functools.partial(TrackingTask, episode_steps=int(task_cfg.get("episode_steps", 16)), seed=int(seed))
    raise ValueError(f"task.name={name!r}: unknown task (use one of {list(TASKS)})")


def make_env(task_cfg: Mapping[str, Any], seed: int, batch_size: int = 1):
    """The training task itself (see :func:`make_env_factory`)."""
    return make_env_factory(task_cfg, seed, batch_size)()


def make_validation(vcfg: Mapping[str, Any], env):
    """The shared validation protocol on ``env`` (fixed days × {no DR, DR}, or toy cases)."""
    from torchrl_bldg.evaluation.validation import Validation

    return Validation.from_config(vcfg, env)


def make_policy(cfg: Mapping[str, Any], seed: int, out_dim: int = 6):
    """``cfg["init_policy"]`` (any URI :func:`~torchrl_bldg.tracking.load_policy` accepts) when
    set, else a fresh ``PolicyMLP(out_dim, **cfg["policy"])`` seeded with ``seed``."""
    from torchrl_bldg.modules import PolicyMLP
    from torchrl_bldg.tracking import load_policy

    if cfg.get("init_policy"):  # models:/ URIs resolve in this run's tracking store
        policy = load_policy(cfg["init_policy"], tracking_uri=(cfg.get("tracking") or {}).get("tracking_uri"))
        if not isinstance(policy, PolicyMLP) or policy.out_dim != out_dim:
            raise ValueError(f"init_policy={cfg['init_policy']}: a {type(policy).__name__} with out_dim {getattr(policy, 'out_dim', '?')}; this recipe needs a PolicyMLP with {out_dim} outputs")
        return policy
    return PolicyMLP(out_dim=out_dim, seed=int(seed), **dict(cfg["policy"]))


def resolve_env_steps_offset(cfg: dict[str, Any]) -> int:
    """In place: ``train.env_steps_offset: null`` becomes the env steps ``init_policy`` was saved
    at (its recipe's ``meta``), so a fine-tuning curve continues the run it starts from on one
    env-step axis (paper Fig. 2), or 0 without an init policy. An explicit number is kept."""
    from torchrl_bldg.tracking import load_policy_meta

    tr = cfg["train"]
    if tr.get("env_steps_offset") is None:
        meta = load_policy_meta(cfg["init_policy"], tracking_uri=(cfg.get("tracking") or {}).get("tracking_uri")) if cfg.get("init_policy") else {}
        tr["env_steps_offset"] = int(meta.get("env_steps") or 0)
    return int(tr["env_steps_offset"])


def validation_metrics(v: Mapping[str, float], baseline: Mapping[str, float] | None = None) -> dict[str, float]:
    """``val/<metric>`` (+ ``baseline/rule_based_cost*``) for MLflow."""
    m = {f"val/{k}": float(x) for k, x in v.items()}
    if baseline:
        m.update({f"baseline/rule_based_{k}": float(x) for k, x in baseline.items() if k.startswith("cost")})
    return m


def progress_postfix(val: Mapping[str, float] | None, **extra: float) -> dict[str, str]:
    """Short tqdm postfix: extra scalars plus validation cost (overall / DR / non-DR)."""
    d = {k: f"{v:.4g}" for k, v in extra.items()}
    if val:
        d["val"] = f"{val['cost']:.4g}"
        if "cost_dr" in val:
            d["dr"] = f"{val['cost_dr']:.4g}"
            d["nodr"] = f"{val['cost_nodr']:.4g}"
    return d
