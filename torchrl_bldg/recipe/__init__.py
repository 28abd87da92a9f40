"""The recipe library (PROBLEM.md §8): what every recipe (ES, PPO, DPC, two-stage, evaluate) builds on.

* :mod:`.config` — recipe configs on Hydra's schema: :func:`register_schema`, :func:`load_config`,
  :func:`run_cli` (the command line: one-line errors, ``--help``, ``--resume``, ``-m`` sweeps).
* :mod:`.run` — :class:`RecipeRun`, the skeleton around a recipe's visible loop (folder,
  checkpoints, resume, stops, validation and the best policy, registration, summary), and the
  config sections every training recipe has (:class:`RecipeConfig`, :class:`TrainConfig`,
  :class:`TrackingConfig`).
"""

from .config import (
    CliArgs,
    ConfigError,
    as_dict,
    compose_config,
    load_config,
    register_schema,
    run_cli,
    sweep_jobs,
    training_main,
)
from .run import EXIT_SIGNAL, RecipeConfig, RecipeRun, TrackingConfig, TrainConfig

__all__ = [
    "EXIT_SIGNAL",
    "CliArgs",
    "ConfigError",
    "RecipeConfig",
    "RecipeRun",
    "TrackingConfig",
    "TrainConfig",
    "as_dict",
    "compose_config",
    "load_config",
    "register_schema",
    "run_cli",
    "sweep_jobs",
    "training_main",
]
