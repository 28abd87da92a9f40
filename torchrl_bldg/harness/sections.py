"""The config sections every training recipe has: the top keys, ``train:`` and ``tracking:``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional


@dataclass
class RecipeConfig:
    """Keys at the top of every recipe config."""

    seed: int = 0  # seeds the torch RNG, the env's episode draws and the model init
    run_name: Optional[str] = None  # default: <recipe>-<date>-<time>-s<seed>
    output_dir: str = "outputs"  # run folder: <output_dir>/<run_name>
    threads: Optional[int] = 1  # torch intra-op threads (1 is robust on a shared machine; null = torch default)

    def __post_init__(self) -> None:
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads={self.threads}: must be >= 1 or null")


@dataclass
class TrainConfig:
    """The loop's schedule (``train:``)."""

    max_wall_time_s: Optional[float] = None  # stop (checkpoint + final policy) after this much wall time
    eval_every: int = 5  # iterations between validations
    eval_every_env_steps: Optional[int] = None  # instead: validate each time the env steps cross a multiple of this
    checkpoint_every: int = 10  # iterations between checkpoints
    keep_checkpoints: int = 3
    log_checkpoints: bool = True  # also log each checkpoint to MLflow
    env_steps_offset: Optional[int] = None  # start the env-step axis here; null: where init_policy was saved
    # save the current policy to snapshots/steps<N>/ (with its env steps and wall time) each time this run's own
    # env steps (after env_steps_offset) reach N: the quality-vs-compute curve (analysis.compute_curve)
    snapshot_env_steps: Optional[list[int]] = None

    def __post_init__(self) -> None:
        for k in ("eval_every", "checkpoint_every", "keep_checkpoints"):
            if getattr(self, k) < 1:
                raise ValueError(f"{k}={getattr(self, k)}: must be a positive integer")
        if self.eval_every_env_steps is not None and self.eval_every_env_steps < 1:
            raise ValueError(f"eval_every_env_steps={self.eval_every_env_steps}: must be a positive integer or null")
        if self.max_wall_time_s is not None and not self.max_wall_time_s > 0:
            raise ValueError(f"max_wall_time_s={self.max_wall_time_s}: expected a positive number of seconds or null")
        if self.env_steps_offset is not None and self.env_steps_offset < 0:
            raise ValueError(f"env_steps_offset={self.env_steps_offset}: must be >= 0 or null")
        if self.snapshot_env_steps is not None and not all(n > 0 for n in self.snapshot_env_steps):
            raise ValueError(f"snapshot_env_steps={self.snapshot_env_steps}: expected positive env-step counts")


@dataclass
class TrackingConfig:
    """MLflow (``tracking:``)."""

    enabled: bool = True  # false: the run folder's mirror only
    tracking_uri: Optional[str] = None  # null: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db of the project
    experiment: str = "bldg"
    register_name: Optional[str] = None  # registered model name (null: do not register)
    register_alias: str = "champion"  # moved to this run's version when its validation cost is the best so far
