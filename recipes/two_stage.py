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
from pathlib import Path
from typing import Any

import dpc as dpc_recipe
import es as es_recipe
import ppo as ppo_recipe
import yaml
from configs.schema import TwoStageConfig, stage_configs  # types, ranges, defaults (configs/two_stage.yaml: changes)

from torchrl_bldg.harness import as_dict, run_cli
from torchrl_bldg.harness import load_config as _load_config
from torchrl_bldg.harness.stages import FINISHED, already_finished, done, local_init, plan, resumed_local_config
from torchrl_bldg.tracking import TrackingRun
from torchrl_bldg.tracking.run import previous_run_id

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "two_stage.yaml"
RECIPES = {"es": es_recipe, "ppo": ppo_recipe, "dpc": dpc_recipe}


def load_config(path: str | Path = DEFAULT_CONFIG, overrides=(), saved=None) -> TwoStageConfig:
    return _load_config(path, overrides, saved)


def train(cfg: TwoStageConfig, run_dir=None, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """ES then the local stage; returns the parent summary (also ``<run>/summary.json``)."""
    loc, t0 = cfg.local, time.time()
    cfg.run_name = cfg.run_name or (
        Path(run_dir).name if run_dir else time.strftime("two_stage-%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
    )
    out = Path(os.path.abspath(run_dir or Path(cfg.output_dir) / cfg.run_name))
    es_state, local_state = plan(cfg, out, resume, stage_configs, RECIPES)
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
    es_s = done(es_dir) or es_recipe.train(
        es_cfg, run_dir=es_dir, resume=es_state == "resume", progress=progress, parent_run_id=parent
    )
    summary["es"] = es_s
    # ------------------------------------------------------------ stage 2: PPO or DPC from the registered ES policy
    if es_s.get("stopped") in FINISHED:
        recipe = RECIPES[loc]
        local_s = done(local_dir)
        if local_s is None and local_state == "resume":  # a cut stage continues with its own config (init, offset)
            local_cfg = resumed_local_config(cfg, out, stage_configs, RECIPES)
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
    keys = ("run_dir", "stopped", "exit_code", "local", "es_wall_time_s", "local_wall_time_s")
    keys += ("improvement_pct_cost_dr", "improvement_pct_cost_nodr")
    print(json.dumps({k: s.get(k) for k in keys}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
