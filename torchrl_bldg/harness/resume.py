"""What a ``--resume`` may change: the one comparison of a run's saved config with the resumed one,
shared by :class:`~.run.RecipeRun` and the recipes that orchestrate other recipes."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from ..envs.layout import DEFAULT_OBS
from ..tracking.run import flatten_dict
from .config import ConfigError


def saved_config(folder: str | Path) -> dict[str, Any]:
    """The ``config.yaml`` a run folder recorded (``ConfigError`` when there is none)."""
    path = Path(folder) / "config.yaml"
    if not path.is_file():
        raise ConfigError(f"--resume {folder}: no config.yaml there (not a run folder of a recipe?)")
    return yaml.safe_load(path.read_text()) or {}


#: sections added to the training configs after runs were started: a saved config without one ran with these values
ADDED_SECTIONS: dict[str, dict[str, Any]] = {"obs": DEFAULT_OBS.as_dict()}


def frozen_change(old: Mapping[str, Any], new: Mapping[str, Any], mutable: Sequence[str]) -> tuple | None:
    """``(key, was, now)`` of the first dotted key (sorted) whose value differs between the saved
    config ``old`` and the resumed ``new`` and that no prefix of ``mutable`` lets change; None if none.
    A section of :data:`ADDED_SECTIONS` the saved config lacks counts as its values there."""
    old = {**{k: v for k, v in ADDED_SECTIONS.items() if k in new}, **old}
    o, n = flatten_dict(old), flatten_dict(new)
    for key in sorted(set(o) | set(n)):
        if o.get(key) != n.get(key) and not key.startswith(tuple(mutable)):
            return key, o.get(key), n.get(key)
    return None


def refuse_frozen(old: Mapping[str, Any], new: Mapping[str, Any], mutable: Sequence[str], why: str) -> None:
    """``ConfigError`` ``--resume: <key> cannot change in a resumed run (was …, now …): <why>`` at the
    first :func:`frozen_change`."""
    if (change := frozen_change(old, new, mutable)) is not None:
        key, was, now = change
        raise ConfigError(f"--resume: {key} cannot change in a resumed run (was {was!r}, now {now!r}): {why}")
