"""Experiment tracking (SPEC §8): MLflow runs with offline fallback, checkpoints, policy registry.

* :mod:`.run` — :class:`TrackingRun` (params, tags, metrics vs env steps, artifacts, local mirror).
* :mod:`.registry` — save/load policies (state_dict + JSON config), register with an alias,
  load ``models:/<name>@<alias>`` with ``torch.load(weights_only=True)``.
* :mod:`.checkpoint` — atomic checkpoints.
* :mod:`.config` — YAML configs with ``key=value`` overrides.
"""

from .checkpoint import latest_checkpoint, list_checkpoints, load_checkpoint, save_checkpoint
from .config import apply_overrides, load_config
from .registry import load_policy, load_policy_dir, policy_from_checkpoint, register_policy, save_policy
from .run import DEFAULT_TRACKING_URI, TrackingRun, flatten_dict, git_info, resolve_tracking_uri

__all__ = [
    "DEFAULT_TRACKING_URI",
    "TrackingRun",
    "apply_overrides",
    "flatten_dict",
    "git_info",
    "latest_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "load_config",
    "load_policy",
    "load_policy_dir",
    "policy_from_checkpoint",
    "register_policy",
    "resolve_tracking_uri",
    "save_checkpoint",
    "save_policy",
]
