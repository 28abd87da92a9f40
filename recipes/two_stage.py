"""Two-stage recipe: ES global search, then a local search from the ES champion (SPEC §4, paper §IV, Fig. 2).

The local stage is ``local=ppo`` (the paper's PPO fine-tuning) or ``local=dpc`` (gradient
descent through the differentiable ROM, ``recipes/dpc.py``). The default, ``dpc``, is the one
with the better validation cost within the same budget, as measured (README, "Two-stage").

Usage (from the repository root)::

    python recipes/two_stage.py                                   # default: ES -> DPC, <= 30 min on 2 cores
    python recipes/two_stage.py local=ppo                         # the paper's ES -> PPO
    python recipes/two_stage.py budget.es_wall_time_s=600 budget.ppo_wall_time_s=600
    python recipes/two_stage.py "ppo.overrides=['ppo.actor_lr=5e-6','model.init_std=0.05']"   # any key of ppo.yaml / es.yaml
    python recipes/two_stage.py --resume outputs/two_stage/<run>  # continue: a finished stage is kept, a cut one resumes
    python recipes/two_stage.py --help

Stage 1 runs ``recipes/es.py``'s training function (``recipes/configs/es.yaml`` + ``es.*`` +
``es.overrides``) in ``<run>/es``; it registers its best policy as ``bldg-es`` (alias
``champion`` = best validation cost so far, ``last`` = final). Stage 2 reads the ES policy
back **from the registry** (``ppo.init=run_best``: this run's registered best version,
``models:/bldg-es/<v>``; ``champion``: ``models:/bldg-es@champion``) — the way a user hands
a policy over — and runs ``recipes/ppo.py``'s training function in ``<run>/ppo`` with the
env-step axis continuing ES's (``train.env_steps_offset`` = ES env steps), registering
``bldg-ppo``. Both stages use the same validation protocol (``validation.*``), so the two
``val/cost`` curves join (paper Fig. 2). MLflow: one parent run (``tracking.experiment``)
with the ES and PPO runs as children. ``summary.json`` of the parent holds both stages'
validation costs (DR / non-DR), wall times and the improvement of PPO over ES in %.
Without a tracking store (``tracking.enabled=false``) PPO starts from ``<run>/es/policy_best``.
"""

from __future__ import annotations

import inspect
import sys
import time
from pathlib import Path
from typing import Any

if str(Path(__file__).resolve().parent) not in sys.path:  # recipes/utils.py, as in TorchRL's sota-implementations
    sys.path.insert(0, str(Path(__file__).resolve().parent))
import es as es_recipe  # noqa: E402  (recipes/es.py: the ES training function, reused as it is)
import dpc as dpc_recipe  # noqa: E402
import ppo as ppo_recipe  # noqa: E402

from torchrl_bldg.tracking import ConfigError, RecipeRun, load_config, run_cli  # noqa: E402

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "two_stage.yaml"

__all__ = ["DEFAULT_CONFIG", "load_config", "main", "stage_configs", "train", "validate"]


# ============================================================================ config
def stage_configs(cfg: dict[str, Any], run_dir: Path) -> tuple[dict[str, Any], dict[str, Any]]:
    """The resolved ES and PPO configs of the two stages (their recipes' YAML + this config).

    The PPO config's ``init_policy`` and ``train.env_steps_offset`` are filled in after ES.
    """
    seed, tcfg, v = int(cfg["seed"]), cfg["tracking"], cfg["validation"]
    common = [f"seed={seed}", f"threads={cfg['threads']}", f"validation.days={_yaml(v['days'])}", f"validation.dr_seed={int(v['dr_seed'])}"]
    track = [f"tracking.enabled={str(bool(tcfg['enabled'])).lower()}", f"tracking.experiment={tcfg['experiment']}"]
    if tcfg.get("tracking_uri"):
        track.append(f"tracking.tracking_uri={tcfg['tracking_uri']}")
    es_over = [
        *common, *track, f"run_name={cfg['run_name']}-es", f"output_dir={run_dir}",
        f"train.generations={int(cfg['es']['generations'])}", f"es.population_size={int(cfg['es']['population_size'])}",
        f"train.max_wall_time_s={float(cfg['budget']['es_wall_time_s'])}", f"tracking.register_name={tcfg['es_register_name']}",
        *cfg["es"]["overrides"],
    ]
    es_cfg = es_recipe.load_config(es_recipe.DEFAULT_CONFIG, es_over)
    if cfg["local"] == "dpc":
        dpc_over = [
            *common, *track, f"run_name={cfg['run_name']}-dpc", f"output_dir={run_dir}",
            f"dpc.steps={int(cfg['dpc']['steps'])}", f"train.max_wall_time_s={float(cfg['budget']['dpc_wall_time_s'])}",
            f"tracking.register_name={tcfg['dpc_register_name']}",
            *cfg["dpc"]["overrides"],
        ]
        return es_cfg, dpc_recipe.load_config(dpc_recipe.DEFAULT_CONFIG, dpc_over)
    ppo_over = [
        *common, *track, f"run_name={cfg['run_name']}-ppo", f"output_dir={run_dir}",
        f"train.total_env_steps={int(cfg['ppo']['total_env_steps'])}", f"train.max_wall_time_s={float(cfg['budget']['ppo_wall_time_s'])}",
        f"tracking.register_name={tcfg['ppo_register_name']}",
        *cfg["ppo"]["overrides"],
    ]
    return es_cfg, ppo_recipe.load_config(ppo_recipe.DEFAULT_CONFIG, ppo_over)


def _yaml(x: Any) -> str:
    import json

    return json.dumps(x).replace(" ", "")


def validate(cfg: dict[str, Any]) -> None:
    """Checks of this config and of both stage configs (before anything is written)."""
    b = cfg["budget"]
    if cfg["local"] not in ("ppo", "dpc"):
        raise ConfigError(f"local={cfg['local']!r}: use 'ppo' (the paper's PPO fine-tuning) or 'dpc' (gradient through the ROM)")
    for k in ("es_wall_time_s", "ppo_wall_time_s", "dpc_wall_time_s"):
        if b[k] is None or not float(b[k]) > 0:
            raise ConfigError(f"budget.{k}={b[k]}: must be > 0 seconds")
    for k in ("ppo", "dpc"):
        if cfg[k]["init"] not in ("run_best", "champion"):
            raise ConfigError(f"{k}.init={cfg[k]['init']!r}: use 'run_best' or 'champion'")
    for k in ("es", "ppo", "dpc"):
        if not isinstance(cfg[k]["overrides"], list):
            raise ConfigError(f"{k}.overrides={cfg[k]['overrides']!r}: expected a list of key=value strings")
    try:
        es_cfg, local_cfg = stage_configs({**cfg, "run_name": cfg.get("run_name") or "check"}, Path("."))
    except (KeyError, ValueError) as e:
        raise ConfigError(f"stage config: {e}") from None
    es_recipe.validate(es_cfg)
    (dpc_recipe if cfg["local"] == "dpc" else ppo_recipe).validate(local_cfg)


# ============================================================================ the two stages
def _done(stage_dir: Path) -> dict[str, Any] | None:
    """The summary of a stage that finished (completed or hit its wall-time budget), else None."""
    import json

    p = stage_dir / "summary.json"
    if not p.is_file():
        return None
    s = json.loads(p.read_text())
    return s if s.get("stopped") in ("completed", "max_wall_time") else None


def _local_init(cfg: dict[str, Any], es_summary: dict[str, Any], es_dir: Path) -> str:
    """Where the local stage reads the ES policy from: the registry (as a user would), else the ES run folder."""
    reg = es_summary.get("registered") or {}
    name = cfg["tracking"]["es_register_name"]
    if cfg[cfg["local"]]["init"] == "champion" and reg.get("champion"):
        return f"models:/{name}@champion"
    if reg.get("best_version"):
        return f"models:/{name}/{reg['best_version']}"
    return str(es_dir / "policy_best")


def _set_parent(child_run_id: str | None, parent_run_id: str | None, uri: str | None) -> None:
    """Tag a child run with its parent (for a stage function without a ``parent_run_id`` argument)."""
    if not child_run_id or not parent_run_id:
        return
    try:
        from mlflow.tracking import MlflowClient

        from torchrl_bldg.tracking import resolve_tracking_uri

        MlflowClient(tracking_uri=resolve_tracking_uri(uri)).set_tag(child_run_id, "mlflow.parentRunId", parent_run_id)
    except Exception:  # tracking trouble never loses the run
        pass


def _stage_metrics(s: dict[str, Any] | None, key: str) -> dict[str, float]:
    v = (s or {}).get("best", {}).get("validation") or {}
    return {f"{key}/{k}": float(v[k]) for k in ("cost", "cost_dr", "cost_nodr") if k in v}


def train(cfg: dict[str, Any], run_dir: str | Path | None = None, resume: bool = False, progress: bool = True) -> dict[str, Any]:
    """ES then the local stage (``cfg["local"]``: PPO or DPC); returns the parent summary (also ``<run>/summary.json``)."""
    local = cfg["local"]
    with RecipeRun("two_stage", cfg, run_dir=run_dir, resume=False, validate=validate, handle_signals=False) as run:
        cfg = run.cfg  # run_name filled in
        es_cfg, local_cfg = stage_configs(cfg, run.dir)
        es_dir, local_dir = run.dir / "es", run.dir / local  # MLflow run names: <run>-es, <run>-ppo | <run>-dpc
        tracker = run.start_tracking(experiment=cfg["tracking"]["experiment"], tags={"stage": "parent", "local": local})
        parent = tracker.run_id if tracker.online else None
        uri = cfg["tracking"].get("tracking_uri")
        t_start = time.time()

        # ------------------------------------------------------------ stage 1: ES
        es_summary = _done(es_dir)
        if es_summary is None:
            kw = {"parent_run_id": parent} if "parent_run_id" in inspect.signature(es_recipe.train).parameters else {}
            es_summary = es_recipe.train(es_cfg, run_dir=es_dir, resume=(es_dir / "checkpoints").is_dir(), progress=progress, **kw)
            if not kw:
                _set_parent(es_summary.get("mlflow_run_id"), parent, uri)
        if es_summary.get("stopped") not in ("completed", "max_wall_time"):
            return run.finish({"es": es_summary, "stopped_in": "es", "exit_code": es_summary.get("exit_code", 1)}, stopped=es_summary.get("stopped"))
        tracker.log_metrics({**_stage_metrics(es_summary, "es"), "es/wall_time_s": float(es_summary["wall_time_s"])}, step=int(es_summary["env_steps"]))

        # ------------------------------------------------------------ stage 2: PPO or DPC from the registered ES policy
        recipe = dpc_recipe if local == "dpc" else ppo_recipe
        local_summary = _done(local_dir)
        if local_summary is None:
            resume_local = (local_dir / "checkpoints").is_dir()
            if not resume_local:
                local_cfg["init_policy"] = _local_init(cfg, es_summary, es_dir)
                local_cfg["train"]["env_steps_offset"] = int(es_summary["env_steps"])
            else:  # the cut run's own config (init, offset) continues
                import yaml

                local_cfg = yaml.safe_load((local_dir / "config.yaml").read_text())
            kw = {"parent_run_id": parent} if "parent_run_id" in inspect.signature(recipe.train).parameters else {}
            local_summary = recipe.train(local_cfg, run_dir=local_dir, resume=resume_local, progress=progress, **kw)
            if not kw:
                _set_parent(local_summary.get("mlflow_run_id"), parent, uri)
        if local_summary.get("stopped") not in ("completed", "max_wall_time"):
            return run.finish({"es": es_summary, local: local_summary, "stopped_in": local, "exit_code": local_summary.get("exit_code", 1)}, stopped=local_summary.get("stopped"))

        # ------------------------------------------------------------ the comparison
        es_v = es_summary["best"]["validation"]
        loc_v = local_summary["best"]["validation"]
        improvement = {f"improvement_pct_{k}": 100.0 * (es_v[k] - loc_v[k]) / es_v[k] for k in ("cost", "cost_dr", "cost_nodr")}
        tracker.log_metrics({**_stage_metrics(local_summary, local), **{f"{local}/{k}": v for k, v in improvement.items()}, f"{local}/wall_time_s": float(local_summary["wall_time_s"])}, step=int(local_summary["env_steps"]))
        keys = ("run_dir", "stopped", "batches", "iteration", "env_steps", "ppo_env_steps", "wall_time_s", "best", "start_validation", "registered", "init", "init_policy", "mlflow_run_id")
        summary = {
            "local": local,
            "es": {k: es_summary.get(k) for k in ("run_dir", "stopped", "generation", "env_steps", "wall_time_s", "best", "registered", "mlflow_run_id")},
            local: {k: local_summary[k] for k in keys if k in local_summary},
            "es_validation": es_v,
            "local_validation": loc_v,
            **improvement,
            "es_wall_time_s": float(es_summary["wall_time_s"]),
            f"{local}_wall_time_s": float(local_summary["wall_time_s"]),
            "local_wall_time_s": float(local_summary["wall_time_s"]),
            "this_call_wall_time_s": time.time() - t_start,
        }
        return run.finish(summary)


# ============================================================================ CLI
def main(cfg: dict[str, Any], args) -> dict[str, Any]:
    """One job of the command line (``args``: :class:`torchrl_bldg.tracking.CliArgs`)."""
    s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
    import json

    keys = ("run_dir", "stopped", "exit_code", "local", "es_wall_time_s", "local_wall_time_s", "improvement_pct_cost_dr", "improvement_pct_cost_nodr")
    print(json.dumps({k: s.get(k) for k in keys}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__, validate))
