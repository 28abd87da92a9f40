"""The recipes' harness (PROBLEM.md §8): what every recipe (ES, PPO, DPC, two-stage, evaluate) builds on.

* :mod:`.config` — recipe configs on Hydra's schema: :func:`register_schema`, :func:`load_config`;
  :mod:`.cli` — :func:`run_cli` (the command line: one-line errors, ``--resume``, ``-m`` sweeps) and
  :mod:`.help` (``--help``: every key with its value and comment).
* :mod:`.run` — :class:`RecipeRun`, the skeleton around a recipe's visible loop (folder,
  checkpoints, resume, stops, validation and the best policy); :mod:`.outcome` — how it ends
  (final policy, registration, summary, exit status).
* :mod:`.sections` — the config sections every training recipe has (:class:`RecipeConfig`,
  :class:`TrainConfig`, :class:`TrackingConfig`, :class:`ObservationConfig`).
* :mod:`.policies` — the best policies of several runs as evaluation entries (command line);
  :mod:`.pretrained` — the shipped pretrained policies (list, register, refresh).
* the bookkeeping of the recipes that run other recipes or evaluations, so their scripts stay the
  visible loop: :mod:`.stages` (two-stage), :mod:`.refine_rounds` (plant re-identification),
  :mod:`.evaluation_run` (evaluate's run folder); :mod:`.resume` — what a ``--resume`` may change.
"""

from .cli import CliArgs, run_cli, training_main
from .config import ConfigError, as_dict, compose_config, load_config, register_schema, sweep_jobs
from .outcome import EXIT_SIGNAL
from .run import RecipeRun
from .sections import MlflowConfig, ObservationConfig, RecipeConfig, TrackingConfig, TrainConfig

__all__ = [
    "EXIT_SIGNAL",
    "CliArgs",
    "ConfigError",
    "RecipeConfig",
    "RecipeRun",
    "MlflowConfig",
    "ObservationConfig",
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
