"""Recipe configs with Hydra + OmegaConf: strict keys, checked values, sweeps, ``--resume``.

A recipe's config is one YAML file (``recipes/configs/<recipe>.yaml``); Hydra's override
grammar changes it from the command line (``es.lr=5e-6``, ``validation.days=[[7,3],[7,8]]``,
``init_policy=null``, ``+new.key=1`` to add a key) and ``-m`` sweeps it
(``-m es.lr=1e-5,5e-6,1e-6`` runs three jobs one after the other, each in its own run folder).

What this module adds to Hydra, for every recipe:

* **strict keys, one line**: an unknown key is ``error: unknown config key 'es.lrr' — did you
  mean 'es.lr'? (--help lists the keys)``, not a traceback;
* **checked values before anything is written**: every override must have the type of the
  YAML default (``es.lr=abc`` → ``es.lr='abc': expected a number``; ``null`` is always
  allowed), then the recipe's own ``validate(cfg)`` hook runs (ranges, names, e.g.
  ``es.population_size=1``) — for every job of a sweep — before a run folder exists;
* ``--help`` prints the recipe's docstring and every config key with its default and the YAML
  comment; ``--cfg job`` prints the resolved config (Hydra), ``--resolve`` resolves interpolations;
* ``--resume <run_dir>`` composes the run's saved ``config.yaml`` (+ overrides) instead of the
  recipe default, and the recipe continues from the run's newest valid checkpoint;
* Hydra writes nothing itself: no ``outputs/<date>``, no ``.hydra/``, no log files
  (``hydra.run.dir=.``, ``hydra.output_subdir=null``, logging untouched); the run folder
  ``outputs/<recipe>/<run_name>/`` is :class:`~.recipe.RecipeRun`'s. A sweep's record
  (Hydra's ``multirun.yaml``) goes to ``<output_dir>/sweeps/<date-time>/``; give each job its
  own run name with an interpolation, e.g. ``-m es.lr=1e-5,5e-6 'run_name=ft-lr${es.lr}'``
  (without one, default names get a ``-2``, ``-3`` … suffix).

A recipe's ``main``::

    from torchrl_bldg.tracking import ConfigError, run_cli

    def validate(cfg):            # raise ConfigError / ValueError naming the key
        if cfg["es"]["population_size"] < 2:
            raise ConfigError(f"es.population_size={cfg['es']['population_size']}: must be >= 2")

    def main(cfg: dict, args) -> dict:   # args.resume: Path | None, args.progress: bool
        return train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)

    if __name__ == "__main__":
        sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__, validate))

``run_cli`` returns the exit status: the largest ``summary["exit_code"]`` of the jobs (0 done,
130 Ctrl-C, 143 SIGTERM; see :mod:`.recipe`), 2 for a config error. In-process (tests,
notebooks): ``cfg = load_config(path, overrides)`` does the same composition and checks.
"""

from __future__ import annotations

import difflib
import os
import re
import sys
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .checkpoint import IntegrityError

#: Hydra settings of every recipe job: Hydra itself creates no folders and no log files
HYDRA_FIXED = (
    "hydra.run.dir=.",
    "hydra.sweep.subdir=.",
    "hydra.output_subdir=null",
    "hydra/job_logging=none",
    "hydra/hydra_logging=none",
)


class ConfigError(ValueError):
    """A bad config key or value; the message is one line that names the key."""


# ============================================================================ composition
def _split(path: str | Path) -> tuple[str, str]:
    p = Path(path).resolve()
    if not p.is_file():
        raise ConfigError(f"config file {path} does not exist")
    if p.suffix not in (".yaml", ".yml"):
        raise ConfigError(f"config file {path}: expected a .yaml file")
    return str(p.parent), p.stem


_BASE_CACHE: dict[tuple[str, str, float], dict[str, Any]] = {}


def _compose(config_dir: str, name: str, overrides: Sequence[str]) -> dict[str, Any]:
    import copy

    if not overrides:  # the defaults of a file: composed once per file version
        key = (config_dir, name, os.path.getmtime(os.path.join(config_dir, name + ".yaml")))
        if key not in _BASE_CACHE:
            _BASE_CACHE[key] = _compose_hydra(config_dir, name, ())
        return copy.deepcopy(_BASE_CACHE[key])
    return _compose_hydra(config_dir, name, overrides)


def _compose_hydra(config_dir: str, name: str, overrides: Sequence[str]) -> dict[str, Any]:
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.utils import create_config_search_path
    from hydra.types import RunMode
    from omegaconf import OmegaConf, open_dict

    loader = ConfigLoaderImpl(config_search_path=create_config_search_path(config_dir))
    try:
        cfg = loader.load_configuration(name, list(overrides), run_mode=RunMode.RUN, from_shell=False)
    except Exception as e:  # Hydra / OmegaConf composition and grammar errors → one line
        first = next((l.strip() for l in str(e).splitlines() if l.strip()), type(e).__name__)
        raise ConfigError(f"{Path(config_dir) / name}.yaml with overrides {list(overrides)}: {first}") from None
    with open_dict(cfg):
        cfg.pop("hydra", None)
    try:
        out = OmegaConf.to_container(cfg, resolve=True)
    except Exception as e:
        raise ConfigError(f"{Path(config_dir) / name}.yaml: cannot resolve the config: {str(e).splitlines()[0]}") from None
    return out  # type: ignore[return-value]


def dotted_keys(cfg: Mapping[str, Any], prefix: str = "") -> list[str]:
    """Every key of a nested config as ``a.b.c`` (sections and leaves)."""
    out: list[str] = []
    for k, v in cfg.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        out.append(key)
        if isinstance(v, Mapping):
            out.extend(dotted_keys(v, key))
    return out


def suggest(key: str, known: Sequence[str]) -> str | None:
    """Closest known key to a mistyped ``key`` (same section first, then by leaf name)."""
    section, _, leaf = key.rpartition(".")
    same = [k for k in known if k.rpartition(".")[0] == section]
    hit = difflib.get_close_matches(key, same, n=1, cutoff=0.6) or difflib.get_close_matches(key, known, n=1, cutoff=0.6)
    if hit:
        return hit[0]
    by_leaf = [k for k in known if k.rpartition(".")[2] == leaf]
    if by_leaf:
        return by_leaf[0]
    leaves = {k.rpartition(".")[2]: k for k in known}
    m = difflib.get_close_matches(leaf, list(leaves), n=1, cutoff=0.75)
    return leaves[m[0]] if m else None


def _parse_overrides(overrides: Sequence[str]):
    from hydra.core.override_parser.overrides_parser import OverridesParser

    try:
        return OverridesParser.create().parse_overrides(list(overrides))
    except Exception as e:
        first = next((l.strip() for l in str(e).splitlines() if l.strip()), type(e).__name__)
        raise ConfigError(f"cannot parse the overrides {list(overrides)}: {first} (form: key=value, e.g. es.lr=5e-6)") from None


def check_override_keys(overrides: Sequence[str], known: Sequence[str], allow_sweeps: bool = False) -> None:
    """Every ``key=value`` must name a known key (``+key=`` adds, ``hydra.*`` passes)."""
    from hydra.core.override_parser.types import OverrideType

    known_set = set(known)
    for o in _parse_overrides(overrides):
        key = o.key_or_group
        if key.startswith("hydra") or o.type in (OverrideType.ADD, OverrideType.FORCE_ADD):
            continue
        if key not in known_set:
            hint = suggest(key, known)
            did = f" — did you mean '{hint}'?" if hint else ""
            raise ConfigError(f"unknown config key '{key}'{did} (--help lists the keys; +{key}=… adds a new one)")
        if o.is_sweep_override() and not allow_sweeps:
            raise ConfigError(f"'{o.input_line}' sweeps several values: run with -m (multirun)")


def _kind(v: Any) -> str:
    if isinstance(v, bool):
        return "a boolean (true/false)"
    if isinstance(v, int):
        return "an integer"
    if isinstance(v, float):
        return "a number"
    if isinstance(v, str):
        return "a string"
    if isinstance(v, (list, tuple)):
        return "a list"
    if isinstance(v, Mapping):
        return "a mapping"
    return type(v).__name__


def check_types(cfg: dict[str, Any], defaults: Mapping[str, Any], prefix: str = "") -> None:
    """In place: every value must have its default's type (``null`` always allowed; ints are
    accepted, and stored as floats, where the default is a float)."""
    for k, v in list(cfg.items()):
        key = f"{prefix}.{k}" if prefix else str(k)
        if k not in defaults:
            continue  # added with +key=…
        d = defaults[k]
        if v is None or d is None:
            continue
        ok = True
        if isinstance(d, bool):
            ok = isinstance(v, bool)
        elif isinstance(d, int):
            ok = isinstance(v, int) and not isinstance(v, bool)
        elif isinstance(d, float):
            ok = isinstance(v, (int, float)) and not isinstance(v, bool)
            if ok:
                cfg[k] = float(v)
        elif isinstance(d, str):
            ok = isinstance(v, str)
        elif isinstance(d, (list, tuple)):
            ok = isinstance(v, (list, tuple))
        elif isinstance(d, Mapping):
            ok = isinstance(v, Mapping)
            if ok:
                extra = sorted(set(v) - set(d))
                if extra:
                    hint = suggest(f"{key}.{extra[0]}", dotted_keys(d, key))
                    raise ConfigError(f"unknown config key '{key}.{extra[0]}'" + (f" — did you mean '{hint}'?" if hint else ""))
                check_types(v, d, key)  # type: ignore[arg-type]
        if not ok:
            raise ConfigError(f"{key}={v!r}: expected {_kind(d)} (default {d!r})")


def compose_config(path: str | Path, overrides: Sequence[str] = (), validate: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """YAML file + Hydra overrides → checked plain config dict.

    Raises :class:`ConfigError` (one line) for unknown keys (with a suggestion), parse
    errors, values of the wrong type and whatever ``validate`` rejects.
    """
    config_dir, name = _split(path)
    base = _compose(config_dir, name, [])
    check_override_keys(overrides, dotted_keys(base))
    cfg = _compose(config_dir, name, overrides) if overrides else base
    check_types(cfg, base)
    if validate is not None:
        run_validate(validate, cfg)
    return cfg


def run_validate(validate: Callable[[dict], None], cfg: dict[str, Any]) -> None:
    """Call a recipe's ``validate(cfg)``; its ``ValueError``/``TypeError``/``KeyError`` become :class:`ConfigError`."""
    try:
        validate(cfg)
    except ConfigError:
        raise
    except (ValueError, TypeError, KeyError) as e:
        raise ConfigError(str(e).splitlines()[0] if str(e) else type(e).__name__) from None


def load_config(path: str | Path, overrides: Sequence[str] = (), validate: Callable[[dict], None] | None = None) -> dict[str, Any]:
    """In-process twin of the command line: :func:`compose_config`."""
    return compose_config(path, overrides, validate)


def sweep_jobs(overrides: Sequence[str]) -> list[list[str]]:
    """The override lists of the jobs of a ``-m`` sweep (Hydra's basic sweeper order)."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

    batches = BasicSweeper.split_arguments(_parse_overrides(overrides), None)
    return [job for batch in batches for job in batch]


# ============================================================================ --help
_LINE = re.compile(r"^(\s*)([A-Za-z_][\w-]*):\s*(.*?)\s*$")


def describe_keys(path: str | Path) -> str:
    """``key = default  # comment`` for every key of a YAML config (from its text, comments kept)."""
    lines_out: list[str] = []
    stack: list[tuple[int, str]] = []
    for raw in Path(path).read_text().splitlines():
        if not raw.strip() or raw.lstrip().startswith("#"):
            continue
        m = _LINE.match(raw)
        if not m:
            continue
        indent, key, rest = len(m.group(1)), m.group(2), m.group(3)
        value, _, comment = rest.partition("#") if not rest.startswith(("'", '"')) else (rest, "", "")
        while stack and stack[-1][0] >= indent:
            stack.pop()
        dotted = ".".join([s for _, s in stack] + [key])
        value = value.strip()
        if not value:
            stack.append((indent, key))
            lines_out.append(f"\n  {dotted}:" + (f"  # {comment.strip()}" if comment.strip() else ""))
        else:
            lines_out.append(f"  {dotted} = {value}" + (f"  # {comment.strip()}" if comment.strip() else ""))
    return "\n".join(lines_out)


def help_text(description: str, path: str | Path, prog: str) -> str:
    return (
        f"{description.strip()}\n\n"
        f"usage: python {prog} [--resume RUN_DIR] [--no-progress] [-m] [--cfg job] [key=value ...]\n\n"
        "options:\n"
        "  -h, --help        this help (the config keys below)\n"
        "  --resume RUN_DIR  continue the run in RUN_DIR (outputs/<recipe>/<run_name>) from its newest valid checkpoint\n"
        "  --no-progress     no progress bar\n"
        "  -m, --multirun    sweep: key=a,b,c runs one job per value (one run folder each)\n"
        "  --cfg job         print the resolved config and exit (Hydra); --resolve resolves interpolations\n"
        "  --hydra-help      Hydra's own help\n\n"
        f"config keys ({path}; override with key=value, add with +key=value):\n{describe_keys(path)}\n"
    )


# ============================================================================ the CLI
@dataclass
class CliArgs:
    """What a recipe's ``main(cfg, args)`` gets besides the config."""

    resume: Path | None = None
    progress: bool = True
    overrides: tuple[str, ...] = ()


def _parse_argv(argv: Sequence[str]) -> tuple[dict[str, Any], list[str]]:
    flags: dict[str, Any] = {"resume": None, "progress": True, "help": False, "hydra_help": False, "multirun": False, "cfg": None, "resolve": False, "package": None, "info": None}
    overrides: list[str] = []
    it = iter(argv)
    for a in it:
        if a in ("-h", "--help"):
            flags["help"] = True
        elif a == "--hydra-help":
            flags["hydra_help"] = True
        elif a in ("-m", "--multirun"):
            flags["multirun"] = True
        elif a == "--no-progress":
            flags["progress"] = False
        elif a == "--resolve":
            flags["resolve"] = True
        elif a in ("--resume", "--cfg", "-c", "--package", "-p", "--info"):
            v = next(it, None)
            if v is None or v.startswith("-"):
                raise ConfigError(f"{a} needs a value")
            flags[{"-c": "cfg", "-p": "package"}.get(a, a.lstrip("-"))] = v
        elif a.startswith(("--resume=", "--cfg=", "--package=", "--info=")):
            k, _, v = a.partition("=")
            flags[k.lstrip("-")] = v
        elif a.startswith("-") and "=" not in a:
            raise ConfigError(f"unknown option {a} (--help lists the options and config keys)")
        else:
            overrides.append(a)
    return flags, overrides


def run_cli(
    main: Callable[[dict[str, Any], CliArgs], Mapping[str, Any] | None],
    config: str | Path,
    description: str = "",
    validate: Callable[[dict], None] | None = None,
    argv: Sequence[str] | None = None,
) -> int:
    """Run a recipe from the command line with Hydra (see the module docstring).

    Args:
        main: called once per job with the checked plain config dict and :class:`CliArgs`;
            returns the run summary (``exit_code`` in it sets the exit status).
        config: the recipe's default YAML.
        description: ``--help`` text (the recipe's docstring).
        validate: the recipe's value checks (run for every job before anything is written).
        argv: arguments (default ``sys.argv[1:]``).
    Returns:
        exit status: 0, 130 (Ctrl-C), 143 (SIGTERM), 1 (a job failed), 2 (config error,
        or a run folder / checkpoint that cannot be used — one line on stderr).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    prog = os.path.relpath(sys.argv[0]) if sys.argv and sys.argv[0] else "recipe.py"
    try:
        flags, overrides = _parse_argv(argv)
        if flags["help"]:
            print(help_text(description, config, prog))
            return 0
        resume = None
        path = Path(config)
        if flags["resume"]:
            resume = Path(flags["resume"])
            path = resume / "config.yaml"
            if not path.is_file():
                raise ConfigError(f"--resume {resume}: no config.yaml there (not a run folder of a recipe?)")
            if flags["multirun"]:
                raise ConfigError("--resume continues one run; it cannot be combined with -m")
        config_dir, name = _split(path)
        base = _compose(config_dir, name, [])
        known = dotted_keys(base)
        check_override_keys(overrides, known, allow_sweeps=flags["multirun"])
        if not flags["hydra_help"]:
            folders: dict[tuple[Any, Any], int] = {}
            for job in sweep_jobs(overrides) if flags["multirun"] else [overrides]:
                cfg = _compose(config_dir, name, job) if job else dict(base)
                check_types(cfg, base)
                if validate is not None:
                    run_validate(validate, cfg)
                if cfg.get("run_name"):
                    folders[(cfg.get("output_dir"), cfg["run_name"])] = folders.get((cfg.get("output_dir"), cfg["run_name"]), 0) + 1
            clash = [rn for (_, rn), n in folders.items() if n > 1]
            if clash:
                raise ConfigError(f"-m: several jobs would share run_name={clash[0]}; give each its own, e.g. 'run_name=ft-lr${{es.lr}}', or leave run_name unset")
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    import hydra
    from omegaconf import DictConfig, OmegaConf

    results: list[Mapping[str, Any] | None] = []

    def task(dcfg: DictConfig) -> None:
        if any(r and int(r.get("exit_code", 0) or 0) in (130, 143) for r in results):
            return  # a signal stopped an earlier job of the sweep: start no more
        cfg = OmegaConf.to_container(dcfg, resolve=True)
        check_types(cfg, base)
        if flags["multirun"]:
            from hydra.core.hydra_config import HydraConfig

            print(f"[sweep] job {len(results)}: {' '.join(HydraConfig.get().overrides.task) or '(defaults)'}", file=sys.stderr, flush=True)
        try:
            results.append(main(cfg, CliArgs(resume=resume, progress=flags["progress"], overrides=tuple(overrides))))
        except (ConfigError, IntegrityError) as e:  # a clear one-line cause (bad folder, corrupted file): no traceback
            print(f"error: {e}", file=sys.stderr)
            results.append({"exit_code": 2})
        except FileNotFoundError as e:
            if not str(e).startswith("--resume"):
                raise
            print(f"error: {e}", file=sys.stderr)
            results.append({"exit_code": 2})

    hargv = [*overrides, *HYDRA_FIXED]
    if flags["multirun"]:  # Hydra's multirun.yaml goes beside the runs: <output_dir>/sweeps/<time>/
        hargv += ["hydra.sweep.dir=" + ("${output_dir}" if "output_dir" in base else "outputs") + "/sweeps/${now:%Y%m%d-%H%M%S}", "--multirun"]
    if flags["hydra_help"]:
        hargv.append("--hydra-help")
    if flags["cfg"]:
        hargv += ["--cfg", flags["cfg"]]
    if flags["resolve"]:
        hargv.append("--resolve")
    if flags["package"]:
        hargv += ["--package", flags["package"]]
    if flags["info"]:
        hargv += ["--info", flags["info"]]
    entry = hydra.main(config_path=config_dir, config_name=name, version_base="1.3")(task)
    old = sys.argv
    sys.argv = [old[0] if old else prog, *hargv]
    try:
        entry()
    except SystemExit as e:  # Hydra reports job errors itself and exits 1
        code = e.code if isinstance(e.code, int) else 1
        if code:
            return code
    except KeyboardInterrupt:  # a second signal outside a recipe's loop
        return 130
    finally:
        sys.argv = old
    codes = [int((r or {}).get("exit_code", 0) or 0) for r in results]
    for special in (143, 130, 2, 1):
        if special in codes:
            return special
    return max(codes, default=0)
