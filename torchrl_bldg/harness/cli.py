"""A recipe's command line: ``run_cli`` (one-line errors with exit 2, ``--help``, ``--resume``, ``-m``
sweeps, ``--cfg job``) and ``training_main`` (a training recipe's ``main``)."""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from .config import ConfigError, as_dict, load_config, sweep_jobs
from .help import help_text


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
