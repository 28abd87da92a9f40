"""Recipe configs: a YAML file plus ``dotted.key=value`` command-line overrides.

Values of overrides are parsed as YAML (``es.lr=5e-6`` → float — also without the dot YAML 1.1 wants, ``backend.name=ray`` → str,
``validation.days=[[7,3],[7,8]]`` → list, ``init_policy=null`` → None). Unknown keys are
rejected so that a typo never silently does nothing.
"""

from __future__ import annotations

import copy
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml


def load_yaml(path: str | Path) -> dict[str, Any]:
    with open(path) as f:
        data = yaml.safe_load(f) or {}
    if not isinstance(data, dict):
        raise ValueError(f"{path}: top level must be a mapping")
    return data


def apply_overrides(config: Mapping[str, Any], overrides: Sequence[str], allow_new: bool = False) -> dict[str, Any]:
    """Return a copy of ``config`` with ``key.sub=value`` overrides applied."""
    out = copy.deepcopy(dict(config))
    for item in overrides:
        if "=" not in item:
            raise ValueError(f"override {item!r} is not of the form key=value")
        key, raw = item.split("=", 1)
        parts = key.strip().split(".")
        node: Any = out
        for p in parts[:-1]:
            if not isinstance(node, dict) or (p not in node and not allow_new):
                raise KeyError(f"unknown config key {key!r} (no section {p!r})")
            node = node.setdefault(p, {})
        leaf = parts[-1]
        if not isinstance(node, dict) or (leaf not in node and not allow_new):
            raise KeyError(f"unknown config key {key!r}")
        node[leaf] = parse_value(raw)
    return out


def parse_value(raw: str) -> Any:
    """YAML scalar/list parsing, plus the numbers YAML 1.1 leaves as strings (``5e-6``, ``1e3``)."""
    value = yaml.safe_load(raw)
    if isinstance(value, str):
        try:
            return float(value)
        except ValueError:
            return value
    return value


def load_config(path: str | Path, overrides: Sequence[str] = ()) -> dict[str, Any]:
    """YAML file + overrides → resolved config dict."""
    return apply_overrides(load_yaml(path), overrides)
