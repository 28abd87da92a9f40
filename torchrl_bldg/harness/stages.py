"""The bookkeeping of a recipe that runs other recipes as stages (``recipes/two_stage.py``: ES, then a
local stage): which stage finished, which resumes, what a ``--resume`` may change, where the local stage
starts. Everything here checks and reads; nothing writes. The recipe modules and their config builder
come in as arguments (``recipes``: stage name → module with ``CKPT_FORMAT`` and ``load_config``;
``stage_configs``: ``(cfg, run_dir) → (ES config, local config)``): the harness never imports ``recipes/``.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import yaml

from ..tracking import list_checkpoints
from ..tracking.run import flatten_dict
from .config import ConfigError, as_dict
from .resume import frozen_change, saved_config
from .run import RecipeRun

#: config keys a resumed two-stage run may change (prefixes): they change no finished stage's results
MUTABLE_ON_RESUME = ("budget.", "tracking.", "threads", "run_name", "output_dir")
MUTABLE_ON_RESUME += ("es.generations", "ppo.total_env_steps", "dpc.steps")
FINISHED = ("completed", "max_wall_time")
#: the keys besides RecipeRun's MUTABLE_ON_RESUME that each stage's recipe lets a resume change (its budget_keys)
STAGE_BUDGET_KEYS = {"es": (), "ppo": (), "dpc": ("dpc.steps",)}

StageConfigs = Callable[[Any, Path], tuple[Any, Any]]


def done(stage_dir: Path) -> dict[str, Any] | None:
    """The summary of a stage (or of the run) that finished (completed or hit its wall-time budget), else None."""
    p = stage_dir / "summary.json"
    try:
        s = json.loads(p.read_text()) if p.is_file() else {}
    except ValueError as e:
        raise ValueError(f"{p}: not valid JSON ({e})") from None
    return s if s.get("stopped") in FINISHED else None


# ============================================================================ checks before anything is written
def check_frozen(cfg, out: Path, local_started: bool) -> None:
    """``--resume``: only :data:`MUTABLE_ON_RESUME` keys, the section of the local stage not used and, until the
    local stage started, its own section may differ from the run's ``config.yaml``. Raises :class:`ConfigError`
    naming the key."""
    old = saved_config(out)
    mutable = (*MUTABLE_ON_RESUME, "dpc." if cfg.local == "ppo" else "ppo.")
    mutable += () if local_started else (f"{cfg.local}.",)
    if (change := frozen_change(old, as_dict(cfg), mutable)) is not None:
        key, was, now = change
        why = f"once the {cfg.local} stage started" if key.startswith(f"{cfg.local}.") else "in a resumed run"
        raise ConfigError(
            f"--resume: {key} cannot change {why} (was {was!r}, now {now!r}): it fixes the stages' results; "
            "start a new run"
        )


def stage_state(stage_dir: Path, name: str) -> str:
    """``done`` (finished: kept), ``resume`` (cut: continues from its checkpoints) or ``new`` (not started)."""
    if done(stage_dir) is not None:
        return "done"
    if list_checkpoints(stage_dir / "checkpoints"):
        return "resume"
    if stage_dir.is_dir() and any(stage_dir.iterdir()):
        raise ConfigError(
            f"{stage_dir}: the {name} stage was cut before its first checkpoint: remove {stage_dir} to redo it"
        )
    return "new"


def check_stage_resume(name: str, stage_cfg, stage_dir: Path, ckpt_format: str) -> None:
    """What the stage's own resume checks (a checkpoint of its recipe that verifies, its frozen keys unchanged),
    now: :class:`RecipeRun` writes nothing before :meth:`~RecipeRun.start`. ``ckpt_format``: the stage's
    recipe's ``CKPT_FORMAT``."""
    with warnings.catch_warnings():  # the stage's resume warns about a skipped checkpoint itself
        warnings.simplefilter("ignore")
        RecipeRun(
            name,
            stage_cfg,
            stage_dir,
            resume=True,
            ckpt_format=ckpt_format,
            budget_keys=STAGE_BUDGET_KEYS[name],
            handle_signals=False,
        )


def resumed_local_config(cfg, out: Path, stage_configs: StageConfigs, recipes: Mapping[str, Any]):
    """A cut local stage's config: its own (``config.yaml``: init policy, env-step offset …) with the two-stage
    run's threads, tracking and budgets (wall time, steps) as this call's stage config has them."""
    loc, local_dir = cfg.local, out / cfg.local
    if not (local_dir / "config.yaml").is_file():
        raise FileNotFoundError(
            f"{local_dir}: no config.yaml, yet checkpoints: remove {local_dir} to redo the {loc} stage"
        )
    now = stage_configs(cfg, out)[1]
    val = lambda v: "null" if v is None else str(v).lower() if isinstance(v, bool) else v  # noqa: E731
    keep = ["threads", "train.max_wall_time_s", "dpc.steps" if loc == "dpc" else "train.total_env_steps"]
    keep += [f"tracking.{k}" for k in ("enabled", "tracking_uri", "experiment", "register_name")]
    flat = flatten_dict(as_dict(now))
    saved = yaml.safe_load((local_dir / "config.yaml").read_text())
    return recipes[loc].load_config(overrides=[f"{k}={val(flat[k])}" for k in keep], saved=saved)


def local_init(cfg, es_s: dict[str, Any], es_dir: Path) -> str:
    """The policy the local stage starts from: the ES stage's as registered (``<local>.init``), else its
    ``policy_best/`` (ES did not register)."""
    reg, name = es_s.get("registered") or {}, cfg.tracking.es_register_name
    if getattr(cfg, cfg.local).init == "champion" and reg.get("champion"):
        return f"models:/{name}@champion"
    if reg.get("best_version"):
        return f"models:/{name}/{reg['best_version']}"
    if not (es_dir / "policy_best").is_dir():
        raise FileNotFoundError(f"{es_dir / 'policy_best'}: no such policy folder (where the {cfg.local} stage starts)")
    return str(es_dir / "policy_best")


def plan(cfg, out: Path, resume: bool, stage_configs: StageConfigs, recipes: Mapping[str, Any]) -> tuple[str, str]:
    """``(ES stage, local stage)`` states (:func:`stage_state`) after checking everything the run will read: the
    frozen keys, the stage folders, a cut stage's checkpoint and config, the policy a new local stage starts
    from. Writes nothing."""
    es_dir, local_dir = out / "es", out / cfg.local
    if not resume and out.exists() and any(out.iterdir()):
        raise ConfigError(f"run folder {out} is not empty: resume it with --resume {out}, or choose another run_name")
    if not resume:
        return "new", "new"
    check_frozen(cfg, out, local_dir.is_dir() and any(local_dir.iterdir()))
    if (es := stage_state(es_dir, "ES")) == "resume":  # the stages in their order: the first problem is named
        check_stage_resume("es", stage_configs(cfg, out)[0], es_dir, recipes["es"].CKPT_FORMAT)
    if (loc := stage_state(local_dir, cfg.local)) != "new" and es != "done":
        raise ConfigError(
            f"{local_dir}: the {cfg.local} stage started, yet the ES stage in {es_dir} did not finish: "
            f"remove {local_dir} to redo the {cfg.local} stage"
        )
    if loc == "resume":
        local_cfg = resumed_local_config(cfg, out, stage_configs, recipes)
        check_stage_resume(cfg.local, local_cfg, local_dir, recipes[cfg.local].CKPT_FORMAT)
    elif loc == "new" and es == "done":
        local_init(cfg, done(es_dir), es_dir)
    return es, loc


def already_finished(out: Path) -> dict[str, Any] | None:
    """The summary of a resumed run whose stages both finished before (and the comparison was written)."""
    if (old := done(out)) is None:
        return None
    print(f"{out}: the run already finished (both stages); nothing to do (start a new run to train further)")
    return {**old, "already_finished": True, "exit_code": 0}
