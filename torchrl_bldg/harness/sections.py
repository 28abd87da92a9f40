"""The config sections every training recipe has: the top keys, ``train:``, ``tracking:`` and ``obs:``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

from ..envs.layout import DEFAULT_OBS, ObservationSpec


@dataclass
class RecipeConfig:
    """Keys at the top of every recipe config."""

    seed: int = 0  # seeds the torch RNG, the env's episode draws and the model init
    run_name: Optional[str] = None  # null: <recipe>-<date>-<time>-s<seed> (evaluate: eval-<date>-<time>)
    output_dir: str = "outputs"  # run folder: <output_dir>/<run_name>
    # torch intra-op threads of the recipe's process (1 is robust on a shared 2-core machine; null: torch default;
    # evaluate's workers always use 1)
    threads: Optional[int] = 1

    def __post_init__(self) -> None:
        if self.threads is not None and self.threads < 1:
            raise ValueError(f"threads={self.threads}: must be >= 1 or null")


@dataclass
class TrainConfig:
    """The loop's schedule (``train:``)."""

    max_wall_time_s: Optional[float] = None  # s; stop (with a checkpoint and the final policy) after this wall time
    eval_every: int = 5  # iterations (ES generations, PPO batches, DPC gradient steps) between validations
    # instead: validate each time the env steps cross a multiple of this (the same validation cost at any batch
    # size, e.g. ppo.num_envs: paper Fig. 3)
    eval_every_env_steps: Optional[int] = None
    # iterations between checkpoints (model, optimizer state, RNGs, counters: an exact resume)
    checkpoint_every: int = 10
    keep_checkpoints: int = 3  # the newest checkpoints kept on disk
    log_checkpoints: bool = True  # also log each checkpoint to MLflow
    # start the env-step axis here; null: where init_policy was saved (its meta env_steps; 0 from scratch), so
    # the curves join (paper Fig. 2)
    env_steps_offset: Optional[int] = None
    # [N, ...]: save the policy (with its env steps and wall time) to snapshots/steps<N>/ each time this run's own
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
class MlflowConfig:
    """MLflow (``tracking:``) of a run: whether, where, which experiment."""

    enabled: bool = True  # false: the run folder's mirror only
    tracking_uri: Optional[str] = None  # null: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db of the project
    experiment: str = "bldg"  # MLflow experiment of the run


@dataclass
class TrackingConfig(MlflowConfig):
    """MLflow (``tracking:``) of a training run, which registers its policies."""

    register_name: Optional[str] = None  # registered model name (null: do not register)
    # moved to this run's best version when its validation cost is the best of the model's versions so far
    # (on the same validation protocol)
    register_alias: str = "champion"


@dataclass
class ObservationConfig:
    """What the policy observes (``obs:``; torchrl_bldg/envs/layout.py ObservationSpec, docs/PROBLEM.md §3)."""

    # 1: the zone temperatures T_t (the paper's); h > 1: also T_(t-1) … T_(t-h+1), at most the ROM's lags (shipped: 3)
    zone_history: int = DEFAULT_OBS.zone_history
    # none (the paper's) | perfect | noisy: the next 48 steps' T_out and building solar gain, as MPC-ROM forecasts them
    forecast: str = DEFAULT_OBS.forecast
    # the noisy forecast's error is drawn from (forecast_seed, month, day), as MPC's (mpc.forecast_seed); 0 unless noisy
    forecast_seed: int = DEFAULT_OBS.forecast_seed

    def __post_init__(self) -> None:
        self.spec()  # checked by ObservationSpec (the one place)

    def spec(self) -> ObservationSpec:
        """The section as the env's :class:`~torchrl_bldg.envs.layout.ObservationSpec`."""
        return ObservationSpec(self.zone_history, self.forecast, self.forecast_seed)
