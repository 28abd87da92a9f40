"""Recipe configs on Hydra's schema: one YAML per recipe, checked by a dataclass schema.

A recipe's YAML (``recipes/configs/<recipe>.yaml``) starts with ``defaults: [<recipe>_schema,
_self_]``; the schema is a dataclass registered in Hydra's ``ConfigStore``
(:func:`register_schema`). Hydra's compose API reads the YAML onto the schema, so the config is
in struct mode (an unknown key is an error) and typed (OmegaConf converts or refuses each
value); the value ranges are checked by the dataclasses' ``__post_init__`` when the config is
turned into the schema object (``OmegaConf.to_object``). Each key is checked in one place.
The schema dataclasses hold every default, each with its comment on the field's line(s); a
recipe's YAML sets only what the recipe changes. ``--help`` (:func:`help_text`) lists every key of
the composed config with its value and comment (the YAML's where it sets the key, else the field's).

Overrides use Hydra's grammar (``es.lr=5e-6``, ``validation.days=[[7,3],[7,8]]``, ``x=null``,
``'run_name=ft-lr${es.lr}'``); a key naming a config group (a folder beside the YAML, e.g.
``preset=paper`` → ``preset/paper.yaml``) is Hydra's group choice, composed before the other
overrides; ``-m`` sweeps ``key=a,b,c`` (one job per value, every job checked before the first
starts; a record goes to ``<output_dir>/sweeps/<time>/multirun.yaml``).
``--resume RUN_DIR`` composes the run's saved ``config.yaml`` plus the overrides. Errors are one
line naming the key (``unknown config key 'es.lrr' — did you mean 'es.lr'?``), exit status 2,
before any folder is written.
"""

from __future__ import annotations

import dataclasses
import difflib
import itertools
import re
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

_TYPE_WORDS = {"Float": "a number", "Integer": "an integer", "Boolean": "a boolean (true/false)", "String": "a string"}


class ConfigError(ValueError):
    """A bad config key or value; the message is one line that names the key."""


def register_schema(name: str, node: type) -> None:
    """Register a recipe's schema dataclass in Hydra's ``ConfigStore`` under ``name``."""
    from hydra.core.config_store import ConfigStore

    ConfigStore.instance().store(name=name, node=node)


# ============================================================================ composition
_BASE: dict[tuple[str, float, tuple[str, ...]], Any] = {}


def _base(path: Path, groups: Sequence[str] = ()):
    """The recipe YAML composed on its schema with the config-group choices ``groups`` (e.g.
    ``preset=paper``: ``<config dir>/preset/paper.yaml``), by Hydra's compose API; cached per file version."""
    from hydra import compose, initialize_config_dir

    if not path.is_file() or path.suffix not in (".yaml", ".yml"):
        raise ConfigError(f"config file {path}: no such .yaml file")
    key = (str(path), path.stat().st_mtime, tuple(groups))
    if key not in _BASE:
        try:
            with initialize_config_dir(config_dir=str(path.parent), version_base="1.3"):
                _BASE[key] = compose(config_name=path.stem, overrides=list(groups))
        except Exception as e:
            raise ConfigError(f"{path}: {_first_line(e)}") from None
    return _BASE[key].copy()


def _first_line(e: BaseException) -> str:
    return next((line.strip() for line in str(e).splitlines() if line.strip()), type(e).__name__)


def _parse(overrides: Sequence[str]):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        return OverridesParser.create().parse_overrides(list(overrides))
    except Exception as e:
        raise ConfigError(
            f"cannot parse the overrides {list(overrides)}: {_first_line(e)} (form: key=value, e.g. es.lr=5e-6)"
        ) from None


def keys_of(cfg, prefix: str = "") -> list[str]:
    """Every key of a nested config as ``a.b.c`` (sections and leaves)."""
    out: list[str] = []
    for k, v in cfg.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        out.append(key)
        if isinstance(v, Mapping) or hasattr(v, "items") and not isinstance(v, (str, bytes)):
            out.extend(keys_of(v, key))
    return out


def suggest(key: str, known: Sequence[str]) -> str | None:
    """Closest known key to a mistyped ``key`` (same section first, then by leaf name)."""
    section, _, leaf = key.rpartition(".")
    same = [k for k in known if k.rpartition(".")[0] == section]
    hit = difflib.get_close_matches(key, same, n=1, cutoff=0.6) or difflib.get_close_matches(
        key, known, n=1, cutoff=0.6
    )
    if hit:
        return hit[0]
    by_leaf = [k for k in known if k.rpartition(".")[2] == leaf]
    leaves = {k.rpartition(".")[2]: k for k in known}
    m = by_leaf or [leaves[x] for x in difflib.get_close_matches(leaf, list(leaves), n=1, cutoff=0.75)]
    return m[0] if m else None


def _omegaconf_error(e: Exception, cfg) -> ConfigError:
    """An OmegaConf key / type error → one line naming the key (with a suggestion)."""
    from omegaconf.errors import ConfigAttributeError, ConfigKeyError

    key = getattr(e, "full_key", None) or "?"
    if isinstance(e, (ConfigAttributeError, ConfigKeyError)):
        hint = suggest(key, keys_of(cfg))
        return ConfigError(
            f"unknown config key '{key}'" + (f" — did you mean '{hint}'?" if hint else "") + " (--help lists the keys)"
        )
    msg = _first_line(getattr(e, "msg", None) or e)
    m = re.match(r"Value '(.*)' of type '\w+' could not be converted to (\w+)", msg)
    if m:
        return ConfigError(f"{key}='{m.group(1)}': expected {_TYPE_WORDS.get(m.group(2), m.group(2))}")
    m = re.match(r"Value '(.*)' is not a valid bool", msg)
    if m:
        return ConfigError(f"{key}='{m.group(1)}': expected a boolean (true/false)")
    if "is not a ListConfig" in msg:
        return ConfigError(f"{key}: expected a list ({msg})")
    return ConfigError(f"{key}: {msg}")


def compose_config(path: str | Path, overrides: Sequence[str] = (), saved: Mapping[str, Any] | None = None):
    """The typed, struct ``DictConfig`` of a recipe: its YAML (+ a resumed run's ``saved``
    config) + Hydra overrides. Raises :class:`ConfigError` (one line)."""
    from hydra.core.override_parser.types import OverrideType
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    path, parsed = Path(path), _parse(overrides)
    groups = [o.input_line for o in parsed if (path.parent / o.key_or_group).is_dir()]  # e.g. preset=paper
    cfg = _base(path, groups)
    try:
        if saved is not None:
            cfg.merge_with(OmegaConf.create({k: v for k, v in dict(saved).items() if not (path.parent / k).is_dir()}))
        for o in parsed:
            if o.input_line in groups:
                continue
            if o.is_sweep_override():
                raise ConfigError(f"'{o.input_line}' sweeps several values: run with -m (multirun)")
            if o.type != OverrideType.CHANGE or o.key_or_group.startswith("hydra") or o.package:
                raise ConfigError(f"'{o.input_line}': only key=value overrides of the recipe's keys are accepted")
            OmegaConf.update(cfg, o.key_or_group, o.value(), merge=False)
    except OmegaConfBaseException as e:
        raise _omegaconf_error(e, cfg) from None
    return cfg


def to_schema(cfg) -> Any:
    """``DictConfig`` → the schema dataclass object; the ``__post_init__`` range checks run here
    (a section's message ``field=value: why`` gets the section's prefix)."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    try:
        for key in cfg:
            node = cfg[key]
            if OmegaConf.is_dict(node) and dataclasses.is_dataclass(OmegaConf.get_type(node)):
                try:
                    OmegaConf.to_object(node)
                except (ValueError, TypeError) as e:
                    msg = _first_line(e)
                    field = re.match(r"[A-Za-z_]\w*", msg)
                    named = field is not None and field.group(0) in node and msg[field.end() :][:1] in ("=", ":", ",")
                    raise ConfigError(f"{key}.{msg}" if named else f"{key}: {msg}") from None
        return OmegaConf.to_object(cfg)
    except OmegaConfBaseException as e:
        raise _omegaconf_error(e, cfg) from None
    except (ValueError, TypeError) as e:
        raise ConfigError(_first_line(e)) from None


def load_config(path: str | Path, overrides: Sequence[str] = (), saved: Mapping[str, Any] | None = None) -> Any:
    """The checked schema object of a recipe config (what ``train(cfg)`` takes): YAML + overrides."""
    return to_schema(compose_config(path, overrides, saved))


def as_dict(cfg: Any) -> dict[str, Any]:
    """A schema object as plain data (for ``config.yaml``, checkpoints and MLflow params)."""
    return dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else dict(cfg)


def sweep_jobs(overrides: Sequence[str]) -> list[list[str]]:
    """The override lists of the jobs of a ``-m`` sweep (the product of the swept values, in order)."""
    choices = [
        [f"{o.key_or_group}={v}" for v in o.sweep_string_iterator()] if o.is_sweep_override() else [o.input_line]
        for o in _parse(overrides)
    ]
    return [list(job) for job in itertools.product(*choices)]
