"""Experiment tracking (PROBLEM.md §8): MLflow runs, the store, the registry, checkpoints and policy files.

* :mod:`.run` — :class:`TrackingRun`: an MLflow run with a local mirror and an offline fallback;
  :mod:`.sync` uploads an offline run later; :mod:`.store` finds, creates and repairs the store.
* :mod:`.registry` — one checksummed policy format for every stage (:func:`save_policy`,
  :func:`load_policy`), the model registry and champion promotion (:func:`register_run`).
* :mod:`.checkpoint` — atomic, checksummed checkpoints (:class:`IntegrityError`).
"""

from .checkpoint import (
    IntegrityError,
    latest_checkpoint,
    latest_valid_checkpoint,
    list_checkpoints,
    load_checkpoint,
    safe_torch_load,
    save_checkpoint,
    sha256_file,
)
from .registry import (
    POLICY_CLASSES,
    load_policy,
    load_policy_dir,
    load_policy_meta,
    policy_spec,
    register_policy,
    register_run,
    save_policy,
)
from .run import TrackingRun, git_info, resolve_tracking_uri

__all__ = [
    "POLICY_CLASSES",
    "IntegrityError",
    "TrackingRun",
    "git_info",
    "latest_checkpoint",
    "latest_valid_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "load_policy",
    "load_policy_dir",
    "load_policy_meta",
    "policy_spec",
    "register_policy",
    "register_run",
    "resolve_tracking_uri",
    "safe_torch_load",
    "save_checkpoint",
    "save_policy",
    "sha256_file",
]
