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

import argparse
import dataclasses
import difflib
import functools
import inspect
import io
import itertools
import json
import os
import re
import sys
import textwrap
import time
import tokenize
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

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


# ============================================================================ the command line
@dataclasses.dataclass
class CliArgs:
    """What a recipe's ``main(cfg, args)`` gets besides the config."""

    resume: Path | None = None
    progress: bool = True
    overrides: tuple[str, ...] = ()


def training_main(train: Callable[..., Mapping[str, Any]], *keys: str) -> Callable[[Any, CliArgs], Mapping[str, Any]]:
    """A training recipe's ``main(cfg, args)``: run (or ``--resume``) ``train`` and print the
    summary's ``keys`` as one JSON line."""

    def main(cfg: Any, args: CliArgs) -> Mapping[str, Any]:
        s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
        out = ("run_dir", *keys, "env_steps", "wall_time_s", "stopped", "exit_code", "tracking_online")
        print(json.dumps({k: s.get(k) for k in out}, default=str))
        return s

    return main


@functools.cache
def field_comments(cls: type) -> dict[str, str]:
    """The comment of each field of the dataclass ``cls`` (its bases' fields too) in its source: the
    comment lines just above the field and the comments on its own (possibly wrapped) lines, joined."""
    out: dict[str, str] = {}
    for klass in reversed(cls.__mro__):
        try:
            src = textwrap.dedent(inspect.getsource(klass))
        except (OSError, TypeError):  # object, a class without a source file
            continue
        above: list[str] = []
        own: list[str] = []
        level, body_col, first, name = 0, None, None, None
        for tok in tokenize.generate_tokens(io.StringIO(src).readline):
            kind = tok.type
            if kind == tokenize.INDENT:
                level += 1
                body_col = tok.end[1] if body_col is None else body_col
            elif kind == tokenize.DEDENT:
                level -= 1
            elif kind == tokenize.COMMENT:
                text = tok.string.lstrip("#").strip()
                if text.startswith(("noqa", "type:")):
                    continue
                if name is not None:
                    own.append(text)
                elif first is None and 0 < tok.start[1] == (body_col or tok.start[1]):  # at the body's indent
                    above.append(text)
            elif kind == tokenize.NL:
                if first is None and not tok.line.strip():
                    above = []  # a blank line ends a comment block
            elif kind == tokenize.NEWLINE:
                if name is not None:
                    out[name] = " ".join(above + own)
                above, own, first, name = [], [], None, None
            elif kind not in (tokenize.ENCODING, tokenize.ENDMARKER):
                if first is None:
                    first = tok
                elif name is None and level == 1 and first.type == tokenize.NAME and tok.string == ":":
                    name = first.string if tok.start == first.end else None
    return out


def _yaml_comments(text: str) -> dict[str, str]:
    """``{"section.key": comment}`` of each ``key: value  # comment`` line of a recipe YAML (a comment
    line indented past its key's continues the key's comment)."""
    out: dict[str, str] = {}
    stack: list[tuple[int, str]] = []
    last: tuple[int, str] | None = None
    for line in text.splitlines():
        m = re.match(r"( *)([A-Za-z_][\w-]*):(?:\s|$)(.*)", line)
        if m:
            indent = len(m.group(1))
            while stack and stack[-1][0] >= indent:
                stack.pop()
            stack.append((indent, m.group(2)))
            last = (indent, ".".join(k for _, k in stack))
            c = re.search(r"(?:^|\s)#\s?(.*)", m.group(3))
            if c:
                out[last[1]] = c.group(1).strip()
        elif line.lstrip().startswith("#") and last and last[1] in out and len(line) - len(line.lstrip()) > last[0] + 2:
            out[last[1]] += " " + line.strip().lstrip("#").strip()
        elif line.strip():
            last = None
    return out


def _flow(value: Any) -> str:
    """A value as one YAML flow-style line."""
    text = yaml.safe_dump(value, default_flow_style=True, width=1_000_000, sort_keys=False).strip()
    return text[: -len("...")].strip() if text.endswith("\n...") else text


def _summary(cls: type) -> str:
    """The first sentence of a dataclass's own docstring (not the signature ``dataclass`` writes), plain."""
    doc = cls.__dict__.get("__doc__") or ""
    if not doc or doc.startswith(f"{cls.__name__}("):
        return ""
    first = " ".join(inspect.cleandoc(doc).split("\n\n")[0].split())
    return re.sub(r":\w+:`([^`]*)`|``([^`]*)``", lambda m: m.group(1) or m.group(2), first).rstrip(".")


def _key_lines(node: Any, notes: Mapping[str, str], prefix: str = "", depth: int = 0) -> list[str]:
    """``key: value  # comment`` lines of a composed config, sections nested as in YAML; the comment is
    the YAML's where it sets the key (``notes``), else the schema field's (:func:`field_comments`)."""
    from omegaconf import OmegaConf

    cls = OmegaConf.get_type(node)
    comments = field_comments(cls) if dataclasses.is_dataclass(cls) else {}
    plain = OmegaConf.to_container(node, resolve=False)
    lines: list[str] = []
    for key, value in plain.items():
        full, sub = f"{prefix}{key}", OmegaConf.get_type(node, key)
        section = isinstance(value, dict) and dataclasses.is_dataclass(sub)
        note = notes.get(full) or comments.get(key) or (_summary(sub) if section else "")
        head = "  " * depth + f"{key}:" + ("" if section else f" {_flow(value)}")
        if section and depth == 0:
            lines.append("")
        lines.append(f"{head:<26}  # {note}" if note else head)
        if section:
            lines += _key_lines(node[key], notes, f"{full}.", depth + 1)
    return lines


def help_text(description: str, path: Path, prog: str) -> str:
    """``--help``: the recipe's docstring, the options, and every config key with its default (the
    composed config: schema + YAML) and comment (the YAML's where it sets the key, else the schema's)."""
    path = Path(path)
    text = path.read_text()
    header = "".join(itertools.takewhile(lambda line: line.startswith("#"), text.splitlines(keepends=True)))
    keys = "\n".join(_key_lines(compose_config(path), _yaml_comments(text)))
    return (
        f"{description.strip()}\n\n"
        f"usage: python {prog} [--resume RUN_DIR] [--no-progress] [-m] [--cfg job] [--debug] [key=value ...]\n\n"
        "options:\n  -h, --help        this help\n"
        "  --resume RUN_DIR  continue the run in RUN_DIR from its newest valid checkpoint\n"
        "  --no-progress     no progress bar\n"
        "  -m, --multirun    sweep: key=a,b,c runs one job per value (one run folder each)\n"
        "  --cfg job         print the resolved config and exit\n"
        "  --debug           tracebacks instead of one-line errors\n\n"
        f"config keys ({path}; override with section.key=value):\n{header}\n{keys}\n"
    )


def _recipe_of(run_dir: Path) -> str | None:
    """The recipe that wrote a run folder (its MLflow mirror's tags, else its summary), if known."""
    for p, key in ((run_dir / "tracking" / "tags.json", "recipe"), (run_dir / "summary.json", "recipe")):
        try:
            return json.loads(p.read_text())[key]
        except (OSError, ValueError, KeyError, TypeError):
            continue
    return None


def _report(e: BaseException, debug: bool) -> int:
    """One ``error: …`` line on stderr (the traceback too with ``--debug`` / ``TORCHRL_BLDG_DEBUG=1``);
    the exit status."""
    import traceback

    from ..cli import debug_enabled, exit_code_for, format_error

    full = debug or debug_enabled()
    if full:
        traceback.print_exception(e, file=sys.stderr)
    print(format_error(e, full=full), file=sys.stderr, flush=True)
    return exit_code_for(e)


def run_cli(
    main: Callable[[Any, CliArgs], Mapping[str, Any] | None],
    config: str | Path,
    description: str = "",
    argv: Sequence[str] | None = None,
) -> int:
    """Run a recipe from the command line; returns the exit status: 0, 130 (Ctrl-C), 143 (SIGTERM),
    1 (a job failed), 2 (bad input: config, run folder, checkpoint or policy file; one line on stderr)."""
    ap = argparse.ArgumentParser(add_help=False)
    for flag in ("-h", "--help", "--no-progress", "-m", "--multirun", "--debug"):
        ap.add_argument(flag, action="store_true")
    ap.add_argument("--resume", type=Path)
    ap.add_argument("--cfg", choices=["job"])
    prog = os.path.relpath(sys.argv[0]) if sys.argv and sys.argv[0] else "recipe.py"
    args, overrides = ap.parse_known_args(list(sys.argv[1:] if argv is None else argv))
    path, multirun = Path(config), args.m or args.multirun
    try:
        bad = [o for o in overrides if o.startswith("-")]
        if bad:
            raise ConfigError(f"unknown option {bad[0]} (--help lists the options and config keys)")
        if args.h or args.help:
            print(help_text(description, path, prog))
            return 0
        saved = None
        if args.resume is not None:
            if multirun:
                raise ConfigError("--resume continues one run; it cannot be combined with -m")
            cpath = args.resume / "config.yaml"
            if not cpath.is_file():
                raise ConfigError(f"--resume {args.resume}: no config.yaml there (not a run folder of a recipe?)")
            saved = yaml.safe_load(cpath.read_text())
        jobs = sweep_jobs(overrides) if multirun else [list(overrides)]
        try:
            cfgs = [load_config(path, job, saved) for job in jobs]
        except ConfigError:
            other = _recipe_of(args.resume) if args.resume is not None else None
            if other and other != path.stem:
                raise ConfigError(
                    f"--resume {args.resume}: a run folder of the {other} recipe, not {prog}'s; "
                    f"resume it with recipes/{other}.py"
                ) from None
            raise
        names = [(getattr(c, "output_dir", None), c.run_name) for c in cfgs if getattr(c, "run_name", None)]
        clash = next((rn for (od, rn) in names if names.count((od, rn)) > 1), None)
        if clash:
            raise ConfigError(
                f"-m: several jobs would share run_name={clash}; give each its "
                f"own, e.g. 'run_name=ft-lr${{es.lr}}', or leave run_name unset"
            )
        if args.cfg:
            for c in cfgs:
                print(yaml.safe_dump(as_dict(c), sort_keys=False))
            return 0
    except ConfigError as e:
        return _report(e, args.debug)
    if multirun:
        record = Path(getattr(cfgs[0], "output_dir", "outputs")) / "sweeps" / time.strftime("%Y%m%d-%H%M%S")
        record.mkdir(parents=True, exist_ok=True)
        (record / "multirun.yaml").write_text(
            yaml.safe_dump({"command": list(overrides), "jobs": jobs}, sort_keys=False)
        )
    codes: list[int] = []
    for i, (job, cfg) in enumerate(zip(jobs, cfgs)):
        if any(c in (130, 143) for c in codes):
            break  # a signal stopped an earlier job: start no more
        if multirun:
            print(f"[sweep] job {i}: {' '.join(job) or '(defaults)'}", file=sys.stderr, flush=True)
        try:
            summary = main(cfg, CliArgs(resume=args.resume, progress=not args.no_progress, overrides=tuple(job)))
            codes.append(int((summary or {}).get("exit_code", 0) or 0))
        except KeyboardInterrupt:
            codes.append(130)
        except Exception as e:  # one line (exit 2 for bad input, 1 for a runtime failure); --debug: the traceback
            codes.append(_report(e, args.debug))
    return next((c for c in (143, 130, 2, 1) if c in codes), max(codes, default=0))
