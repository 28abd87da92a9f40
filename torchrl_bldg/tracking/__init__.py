"""Experiment tracking and the recipe library (SPEC §8): what every recipe (ES, PPO, DPC,
two-stage, evaluate) builds on.

* :mod:`.config` — Hydra + OmegaConf configs: :func:`run_cli` (the command line: strict keys
  with "did you mean", typed values, the recipe's ``validate`` hook before anything is
  written, ``--help`` listing the keys, ``--cfg job``, ``-m`` sweeps, ``--resume RUN_DIR``),
  :func:`load_config` (the same in-process), :class:`ConfigError`.
* :mod:`.recipe` — :class:`RecipeRun`: run folder ``outputs/<recipe>/<run_name>/``
  (``config.yaml``, ``checkpoints/``, ``policy/``, ``policy_best/``, ``summary.json``,
  ``tracking/``), checkpoints with the policy spec, resume from the newest valid checkpoint,
  SIGTERM/Ctrl-C → checkpoint + ``interrupted`` + exit 143/130, registration.
* :mod:`.registry` — one policy format for every stage: :func:`save_policy` /
  :func:`load_policy` (``models:/name@alias``, ``models:/name/v``, ``runs:/id/path``, a folder
  or a checkpoint → a module with a deterministic ``act(obs) -> action``), whitelisted classes
  (:data:`POLICY_CLASSES`), SHA-256 verified, clear architecture / obs-size errors;
  :func:`register_run` (best + final policy, aliases ``champion`` and ``last``).
* :mod:`.checkpoint` — atomic checkpoints with SHA-256 sidecars; :class:`IntegrityError`.
* :mod:`.run` — :class:`TrackingRun` (params, tags, metrics vs env steps, artifacts, local
  mirror, offline fallback).

A recipe in five parts (see ``recipes/es.py``)::

    DEFAULT_CONFIG = Path(__file__).parent / "configs" / "myrecipe.yaml"

    def validate(cfg): ...                                   # raise ConfigError("key=value: why")

    def train(cfg, run_dir=None, resume=False, progress=True) -> dict:
        with RecipeRun("myrecipe", cfg, run_dir, resume, validate, ckpt_format="myrecipe/1") as run:
            tracker = run.start_tracking()
            validation = Validation.from_config(cfg["validation"], env)   # torchrl_bldg.evaluation.validation
            ...visible training loop: poll run.should_stop(), run.checkpoint(step, payload, policy=…),
               run.save_policy(policy, "policy_best", meta) when validation improves...
            run.save_policy(policy, "policy", meta)
            reg = run.register(best={"artifact_path": "policy_best", "val_cost": c, "step": s},
                               final={"artifact_path": "policy", "val_cost": c2, "step": s2},
                               protocol=validation.protocol_id())
            return run.finish({... counters, validation ..., "registered": reg})

    def main(cfg, args):
        return train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)

    if __name__ == "__main__":
        sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__, validate))
"""

from .checkpoint import (
    IntegrityError,
    latest_checkpoint,
    latest_valid_checkpoint,
    list_checkpoints,
    load_checkpoint,
    safe_torch_load,
    save_checkpoint,
    sha256_file,
)
from .config import CliArgs, ConfigError, compose_config, load_config, run_cli, sweep_jobs
from .recipe import EXIT_SIGNAL, RecipeRun
from .registry import (
    POLICY_CLASSES,
    build_policy,
    load_policy,
    load_policy_dir,
    load_policy_meta,
    policy_from_checkpoint,
    policy_spec,
    promote_champion,
    register_policy,
    register_run,
    save_policy,
)
from .run import DEFAULT_TRACKING_URI, TrackingRun, flatten_dict, git_info, resolve_tracking_uri

__all__ = [
    "DEFAULT_TRACKING_URI",
    "EXIT_SIGNAL",
    "POLICY_CLASSES",
    "CliArgs",
    "ConfigError",
    "IntegrityError",
    "RecipeRun",
    "TrackingRun",
    "build_policy",
    "compose_config",
    "flatten_dict",
    "git_info",
    "latest_checkpoint",
    "latest_valid_checkpoint",
    "list_checkpoints",
    "load_checkpoint",
    "load_config",
    "load_policy",
    "load_policy_dir",
    "load_policy_meta",
    "policy_from_checkpoint",
    "policy_spec",
    "promote_champion",
    "register_policy",
    "register_run",
    "resolve_tracking_uri",
    "run_cli",
    "safe_torch_load",
    "save_checkpoint",
    "save_policy",
    "sha256_file",
    "sweep_jobs",
]
