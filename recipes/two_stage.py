"""Two-stage recipe: ES global search, then a local search from the ES policy (PROBLEM.md §4, paper §IV, Fig. 2).

The local stage is ``local=ppo`` (the paper's PPO fine-tuning) or ``local=dpc`` (gradient descent
through the differentiable ROM, the default: the better validation cost in the same budget, as
measured in the README's "Two-stage" section).

Usage (from the repository root)::

    python recipes/two_stage.py                                 # ES -> DPC, <= 30 min on 2 cores
    python recipes/two_stage.py local=ppo                       # the paper's ES -> PPO
    # any key of ppo.yaml / es.yaml
    python recipes/two_stage.py budget.es_wall_time_s=600 "ppo.overrides=['ppo.actor_lr=5e-6']"
    python recipes/two_stage.py --resume outputs/two_stage/<run>   # a finished stage is kept, a cut one resumes

Stage 1 runs ``recipes/es.py`` in ``<run>/es`` and registers ``bldg-es``. Stage 2 reads the ES
policy back from the registry (``<local>.init=run_best``: this run's registered best version;
``champion``: ``models:/bldg-es@champion``), the way a user hands a policy over, and runs
``recipes/ppo.py`` or ``recipes/dpc.py`` in ``<run>/<local>`` on the ES env-step axis. Both stages
validate on the same protocol, so the curves join. MLflow: one parent run with the stages as
children. ``summary.json`` holds both stages' validation costs and the local stage's improvement in %.

``--resume`` keeps a finished stage, continues a cut one from its checkpoints (the local stage with its
own config) and continues the parent MLflow run (a copied run folder: a new one tagged
``resumed_from_copy_of``). Only ``budget.*``, ``tracking.*``, ``threads``, the step budgets
(``es.generations``, ``ppo.total_env_steps``, ``dpc.steps``; they and the budgets reach the stage not
finished yet) and, until the local stage started, its section (``ppo.*`` / ``dpc.*``) may change.
Everything it reads is checked before anything is written: a refused resume (one line, exit 2)
changes nothing; a run whose stages all finished is left as it is.
"""

from __future__ import annotations

import json
import os
import sys
import time
import warnings
from pathlib import Path
from typing import Any

import dpc as dpc_recipe
import es as es_recipe
import ppo as ppo_recipe
import yaml
from configs.schema import TwoStageConfig, stage_configs  # types, ranges, defaults (configs/two_stage.yaml: changes)

from torchrl_bldg.harness import ConfigError, RecipeRun, as_dict, run_cli
from torchrl_bldg.harness import load_config as _load_config
from torchrl_bldg.tracking import TrackingRun, list_checkpoints
from torchrl_bldg.tracking.run import flatten_dict, previous_run_id

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "two_stage.yaml"
#: config keys a resumed two-stage run may change (prefixes): they change no finished stage's results
MUTABLE_ON_RESUME = ("budget.", "tracking.", "threads", "run_name", "output_dir")
MUTABLE_ON_RESUME += ("es.generations", "ppo.total_env_steps", "dpc.steps")
FINISHED = ("completed", "max_wall_time")
#: the keys besides RecipeRun's MUTABLE_ON_RESUME that each stage's recipe lets a resume change (its budget_keys)
STAGE_BUDGET_KEYS = {"es": (), "ppo": (), "dpc": ("dpc.steps",)}
RECIPES = {"es": es_recipe, "ppo": ppo_recipe, "dpc": dpc_recipe}


def load_config(path: str | Path = DEFAULT_CONFIG, overrides=(), saved=None) -> TwoStageConfig:
    return _load_config(path, overrides, saved)


def _done(stage_dir: Path) -> dict[str, Any] | None:
    """The summary of a stage (or of the run) that finished (completed or hit its wall-time budget), else None."""
    p = stage_dir / "summary.json"
    try:
        s = json.loads(p.read_text()) if p.is_file() else {}
    except ValueError as e:
        raise ValueError(f"{p}: not valid JSON ({e})") from None
    return s if s.get("stopped") in FINISHED else None


# ============================================================================ checks before anything is written
def check_frozen(cfg: TwoStageConfig, out: Path, local_started: bool) -> None:
    """``--resume``: only :data:`MUTABLE_ON_RESUME` keys, the section of the local stage not used and, until the
    local stage started, its own section may differ from the run's ``config.yaml``. Raises :class:`ConfigError`
    naming the key."""
    if not (out / "config.yaml").is_file():
        raise ConfigError(f"--resume {out}: no config.yaml there (not a run folder of a recipe?)")
    old = flatten_dict(yaml.safe_load((out / "config.yaml").read_text()) or {})
    new = flatten_dict(as_dict(cfg))
    unused = "dpc." if cfg.local == "ppo" else "ppo."
    for key in sorted(set(old) | set(new)):
        if old.get(key) == new.get(key) or key.startswith((*MUTABLE_ON_RESUME, unused)):
            continue
        if not key.startswith(f"{cfg.local}."):
            why = "in a resumed run"
        elif local_started:
            why = f"once the {cfg.local} stage started"
        else:
            continue
        raise ConfigError(
            f"--resume: {key} cannot change {why} (was {old.get(key)!r}, now {new.get(key)!r}): "
            "it fixes the stages' results; start a new run"
        )


def stage_state(stage_dir: Path, name: str) -> str:
    """``done`` (finished: kept), ``resume`` (cut: continues from its checkpoints) or ``new`` (not started)."""
    if _done(stage_dir) is not None:
        return "done"
    if list_checkpoints(stage_dir / "checkpoints"):
        return "resume"
    if stage_dir.is_dir() and any(stage_dir.iterdir()):
        raise ConfigError(
            f"{stage_dir}: the {name} stage was cut before its first checkpoint: remove {stage_dir} to redo it"
        )
    return "new"


def check_stage_resume(name: str, stage_cfg, stage_dir: Path) -> None:
    """What the stage's own resume checks (a checkpoint of its recipe that verifies, its frozen keys unchanged),
    now: :class:`RecipeRun` writes nothing before :meth:`~RecipeRun.start`."""
    with warnings.catch_warnings():  # the stage's resume warns about a skipped checkpoint itself
        warnings.simplefilter("ignore")
        RecipeRun(
            name,
            stage_cfg,
            stage_dir,
            resume=True,
            ckpt_format=RECIPES[name].CKPT_FORMAT,
            budget_keys=STAGE_BUDGET_KEYS[name],
            handle_signals=False,
        )


def resumed_local_config(cfg: TwoStageConfig, out: Path):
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
    return RECIPES[loc].load_config(overrides=[f"{k}={val(flat[k])}" for k in keep], saved=saved)


def local_init(cfg: TwoStageConfig, es_s: dict[str, Any], es_dir: Path) -> str:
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


def plan(cfg: TwoStageConfig, out: Path, resume: bool) -> tuple[str, str]:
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
        check_stage_resume("es", stage_configs(cfg, out)[0], es_dir)
    if (loc := stage_state(local_dir, cfg.local)) != "new" and es != "done":
        raise ConfigError(
            f"{local_dir}: the {cfg.local} stage started, yet the ES stage in {es_dir} did not finish: "
            f"remove {local_dir} to redo the {cfg.local} stage"
        )
    if loc == "resume":
        check_stage_resume(cfg.local, resumed_local_config(cfg, out), local_dir)
    elif loc == "new" and es == "done":
        local_init(cfg, _done(es_dir), es_dir)
    return es, loc


def already_finished(out: Path) -> dict[str, Any] | None:
    """The summary of a resumed run whose stages both finished before (and the comparison was written)."""
    if (old := _done(out)) is None:
        return None
    print(f"{out}: the run already finished (both stages); nothing to do (start a new run to train further)")
    return {**old, "already_finished": True, "exit_code": 0}


def train(cfg: TwoStageConfig, run_dir=None, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """ES then the local stage; returns the parent summary (also ``<run>/summary.json``)."""
    loc, t0 = cfg.local, time.time()
    cfg.run_name = cfg.run_name or (
        Path(run_dir).name if run_dir else time.strftime("two_stage-%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
    )
    out = Path(os.path.abspath(run_dir or Path(cfg.output_dir) / cfg.run_name))
    es_state, local_state = plan(cfg, out, resume)
    if resume and es_state == local_state == "done" and (s := already_finished(out)) is not None:
        return s
    es_cfg, local_cfg = stage_configs(cfg, out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(as_dict(cfg), sort_keys=False))
    t = cfg.tracking
    prev = previous_run_id(out / "tracking", t.tracking_uri) if resume else None
    tags = {"stage": "parent", "local": loc, "run_dir": str(out)}
    tracker = TrackingRun(
        t.experiment, out / "tracking", cfg.run_name, t.tracking_uri, prev, enabled=t.enabled, tags=tags
    )
    try:
        summary = run_stages(cfg, out, es_cfg, local_cfg, es_state, local_state, tracker, progress)
    except BaseException as e:
        tracker.finish("KILLED" if isinstance(e, KeyboardInterrupt) else "FAILED")
        raise
    summary["this_call_wall_time_s"] = time.time() - t0
    summary |= {"resumed_from_copy_of": tracker.copied_from} if tracker.copied_from else {}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    tracker.log_artifact(out / "summary.json")
    tracker.finish("FINISHED" if summary["stopped"] == "completed" else "KILLED")
    return summary


def run_stages(cfg, out: Path, es_cfg, local_cfg, es_state: str, local_state: str, tracker, progress: bool) -> dict:
    """The stages not finished yet (``*_state``: :func:`plan`'s) and the comparison; the parent summary."""
    loc = cfg.local
    parent = tracker.run_id if tracker.online else None
    summary: dict[str, Any] = {"run_dir": str(out), "local": loc, "mlflow_run_id": tracker.run_id}
    # ------------------------------------------------------------ stage 1: ES
    es_dir, local_dir = out / "es", out / loc
    es_s = _done(es_dir) or es_recipe.train(
        es_cfg, run_dir=es_dir, resume=es_state == "resume", progress=progress, parent_run_id=parent
    )
    summary["es"] = es_s
    # ------------------------------------------------------------ stage 2: PPO or DPC from the registered ES policy
    if es_s.get("stopped") in FINISHED:
        recipe = RECIPES[loc]
        local_s = _done(local_dir)
        if local_s is None and local_state == "resume":  # a cut stage continues with its own config (init, offset)
            local_cfg = resumed_local_config(cfg, out)
            local_s = recipe.train(local_cfg, run_dir=local_dir, resume=True, progress=progress, parent_run_id=parent)
        elif local_s is None:
            local_cfg.init_policy = local_init(cfg, es_s, es_dir)
            local_cfg.train.env_steps_offset = int(es_s["env_steps"])
            local_s = recipe.train(local_cfg, run_dir=local_dir, progress=progress, parent_run_id=parent)
        summary[loc] = local_s
    # ------------------------------------------------------------ the comparison
    stages = [s for s in (summary["es"], summary.get(loc)) if s is not None]
    failed = next((s for s in stages if s.get("stopped") not in FINISHED), None)
    if failed is None:
        es_v, loc_v = es_s["best"]["validation"], summary[loc]["best"]["validation"]
        summary.update(
            {f"improvement_pct_{k}": 100.0 * (es_v[k] - loc_v[k]) / es_v[k] for k in ("cost", "cost_dr", "cost_nodr")}
        )
        summary.update(
            es_validation=es_v,
            local_validation=loc_v,
            es_wall_time_s=es_s["wall_time_s"],
            local_wall_time_s=summary[loc]["wall_time_s"],
        )
        summary[f"{loc}_wall_time_s"] = summary[loc]["wall_time_s"]
        tracker.log_metrics(
            {
                **{f"es/{k}": es_v[k] for k in ("cost", "cost_dr", "cost_nodr")},
                **{f"{loc}/{k}": loc_v[k] for k in ("cost", "cost_dr", "cost_nodr")},
                **{f"{loc}/{k}": v for k, v in summary.items() if k.startswith("improvement_pct")},
            },
            step=int(summary[loc]["env_steps"]),
        )
    summary.update(
        stopped="completed" if failed is None else failed.get("stopped"),
        exit_code=0 if failed is None else failed.get("exit_code", 1),
        stopped_in=None if failed is None else ("es" if failed is es_s else loc),
    )
    return summary


def main(cfg: TwoStageConfig, args) -> dict[str, Any]:
    """One job of the command line (``args``: :class:`torchrl_bldg.harness.CliArgs`)."""
    s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
    keys = (
        "run_dir",
        "stopped",
        "exit_code",
        "local",
        "es_wall_time_s",
        "local_wall_time_s",
        "improvement_pct_cost_dr",
        "improvement_pct_cost_nodr",
    )
    print(json.dumps({k: s.get(k) for k in keys}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
