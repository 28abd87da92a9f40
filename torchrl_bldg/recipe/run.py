"""The skeleton every training recipe shares: :class:`RecipeRun` and the common config sections.

A recipe builds its algorithm, then shows its loop; everything around the loop is here::

    with RecipeRun("es", cfg, run_dir, resume, ckpt_format=FMT) as run:
        ...build the algorithm; on resume load run.state[...] into it...
        run.start(cfg.train.generations, validation, policy, state=lambda: {"es": es.state_dict()})
        for _ in run.iterations(unit="gen", progress=progress):
            ...one iteration of the algorithm...
            run.env_steps += n
            run.log({...})
        run.end(summary={"generation": es.generation})
    return run.summary

* **folder** ``<output_dir>/<run_name>/``: ``config.yaml``, ``checkpoints/`` (checksummed,
  rotated), ``policy/`` (final), ``policy_best/`` (best validation), ``summary.json``,
  ``tracking/`` (MLflow mirror). Nothing is written before :meth:`RecipeRun.start`, i.e. before
  the config is checked, the models are built and (on resume) the checkpoint is loaded; a fresh
  run refuses a folder that is not empty.
* **resume**: the newest checkpoint that verifies (newer broken ones are skipped with a warning);
  only ``train.*``, ``tracking.*``, ``backend.*``, ``threads`` and the recipe's budget keys may
  change; a run that finished and gets no larger budget is left as it is. A copied (or moved) run
  folder continues in a new MLflow run tagged ``resumed_from_copy_of=<the original's run id>``
  (its history included), never in the original's run; paths are recorded absolute.
* **stops**: ``total`` iterations, ``train.max_wall_time_s``, SIGTERM / Ctrl-C (checkpoint at the
  iteration boundary, exit 143 / 130; a second signal interrupts the iteration), ``stop_after``.
* **validation** at the start, every ``train.eval_every`` iterations (or each time the env steps
  cross a multiple of ``train.eval_every_env_steps``) and at the end; the best policy is kept in
  ``policy_best/`` and registered (``tracking.register_name``: alias ``champion`` when it is the
  best of the model's versions on the same validation protocol, ``last`` for the final policy).
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Optional

import torch
import yaml

from ..tracking.checkpoint import IntegrityError, latest_valid_checkpoint, list_checkpoints, save_checkpoint
from ..tracking.run import COPY_TAG
from .config import ConfigError, as_dict

EXIT_SIGNAL = {"SIGTERM": 143, "SIGINT": 130}
#: config keys a resumed run may change (prefixes); everything else fixes the model, the data or the algorithm
MUTABLE_ON_RESUME = ("train.", "tracking.", "backend.", "threads", "run_name", "output_dir")
#: test hook (not a config key): seconds to sleep after each iteration, so a test can kill a run mid-way
SLEEP_ENV = "TORCHRL_BLDG_SLEEP_PER_ITERATION_S"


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


class RecipeRun:
    """One run of a training recipe (see the module docstring).

    Args:
        recipe: ``es``, ``ppo``, ``dpc`` …: default run-name prefix, MLflow tag, progress label.
        cfg: the recipe's checked schema object (a :class:`RecipeConfig` with ``train`` and
            ``tracking`` sections).
        run_dir: the run folder (default ``<output_dir>/<run_name>``).
        resume: continue from the newest valid checkpoint in ``run_dir``.
        ckpt_format: format string stored in (and required of) every checkpoint.
        budget_keys: config keys besides :data:`MUTABLE_ON_RESUME` that a resume may change.
        handle_signals: install the SIGTERM/SIGINT handlers (main thread only).
    """

    def __init__(
        self,
        recipe: str,
        cfg: Any,
        run_dir: str | Path | None = None,
        resume: bool = False,
        ckpt_format: str | None = None,
        budget_keys: Sequence[str] = (),
        handle_signals: bool = True,
    ) -> None:
        self.recipe, self.cfg, self.ckpt_format = recipe, cfg, ckpt_format
        self.config = as_dict(cfg)
        self.run_name = cfg.run_name or time.strftime(f"{recipe}-%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
        if run_dir is None:
            base = Path(cfg.output_dir)
            if not cfg.run_name:  # a default name never reuses a folder (sweep jobs start within a second)
                stem, k = self.run_name, 2
                while (base / self.run_name).exists():
                    self.run_name, k = f"{stem}-{k}", k + 1
            run_dir = base / self.run_name
        elif not cfg.run_name:
            self.run_name = Path(run_dir).name
        self.dir = Path(os.path.abspath(run_dir))  # recorded paths (summary, tags, policy meta) hold from any cwd
        self.config["run_name"] = self.run_name
        self.ckpt_dir = self.dir / "checkpoints"
        self.state: dict[str, Any] | None = None
        self.resumed_from: Path | None = None
        self.skipped_checkpoints: list[tuple[Path, str]] = []
        if resume:
            self._load_checkpoint(tuple(budget_keys))
        elif self.dir.exists() and any(self.dir.iterdir()):
            what = "holds checkpoints" if list_checkpoints(self.ckpt_dir) else "is not empty"
            raise ConfigError(
                f"run folder {self.dir} already {what}: resume it with --resume {self.dir}, or choose another run_name"
            )
        if cfg.threads:
            torch.set_num_threads(int(cfg.threads))
        torch.manual_seed(int(cfg.seed))
        run = (self.state or {}).get("run", {})
        self.iteration = int(run.get("iteration", 0))
        self.offset = int(cfg.train.env_steps_offset or 0)
        self.env_steps = int(run.get("env_steps", self.offset))
        self.val_env_steps = int(run.get("val_env_steps", 0))
        self.best: dict[str, Any] = dict(run.get("best", {}))
        self.start_validation = run.get("start_validation")
        self.validation: dict[str, float] | None = None
        self._val_iteration = -1
        task = getattr(cfg, "task", None)
        # saved with the policies and tagged on the registered versions (e.g. trained over a ROM ensemble)
        self.meta: dict[str, Any] = {"rom_ensemble": task.rom_ensemble} if getattr(task, "rom_ensemble", None) else {}
        self.tracker = None
        self.baseline = None
        self.stop_requested: str | None = None
        self.stopped = "completed"
        self.summary: dict[str, Any] | None = None
        self._handle_signals = handle_signals
        self._old_handlers: dict[int, Any] = {}
        self._t0 = time.time()
        self._wall_offset = float((self.state or {}).get("wall_time_s", 0.0))
        self._last: dict[str, float] = {}
        self._pending_snapshots: list[int] = []  # train.snapshot_env_steps not saved yet (ascending; set by start)
        self.total: int | None = None
        self._validation = self._policy = self._state_fn = None

    def _load_checkpoint(self, budget_keys: tuple[str, ...]) -> None:
        path, state, skipped = latest_valid_checkpoint(self.ckpt_dir)
        self.skipped_checkpoints = skipped
        for p, why in skipped:
            warnings.warn(f"--resume: skipping unreadable checkpoint {p.name}: {why}")
        if state is None:
            found = list_checkpoints(self.ckpt_dir)
            raise FileNotFoundError(
                f"--resume: no valid checkpoint in {self.ckpt_dir}"
                + (f" ({len(found)} found, none verifies)" if found else "")
            )
        if skipped:
            warnings.warn(f"--resume: falling back to {path.name}, the newest valid checkpoint")
        if self.ckpt_format is not None and state.get("format") != self.ckpt_format:
            raise IntegrityError(
                f"checkpoint {path}: format {state.get('format')!r}, this recipe "
                f"writes {self.ckpt_format!r} (a run folder of another recipe?)"
            )
        old, new = _flat(state.get("config") or {}), _flat(self.config)
        for key in sorted(set(old) | set(new)):
            if old.get(key) != new.get(key) and not key.startswith(MUTABLE_ON_RESUME + budget_keys):
                raise ConfigError(
                    f"--resume: {key} cannot change in a resumed run (was {old.get(key)!r}, now {new.get(key)!r}): "
                    "it fixes the model, the data or the algorithm; start a new run (init_policy=… warm-starts one)"
                )
        self.state, self.resumed_from = state, path

    # ------------------------------------------------------------------ context / signals
    def __enter__(self) -> "RecipeRun":
        if self._handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, exc_type, exc, tb) -> bool:
        for sig, h in self._old_handlers.items():
            signal.signal(sig, h)
        self._old_handlers.clear()
        if (
            exc_type is not None
            and issubclass(exc_type, KeyboardInterrupt)
            and self.summary is None
            and self.tracker is not None
        ):
            self.stop_requested = self.stop_requested or "SIGINT"  # a second signal cut an iteration: no checkpoint
            self.finish({})
            return True
        if exc_type is not None and self.tracker is not None and self.summary is None:
            self.stopped = "failed"  # the summary says why; the exception goes on to the caller
            self.finish({"error": f"{exc_type.__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"})
        return False

    def _on_signal(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if self.stop_requested is not None:
            raise KeyboardInterrupt(f"second stop signal ({name})")
        self.stop_requested = name

    def should_stop(self) -> bool:
        """True once SIGTERM / SIGINT arrived."""
        return self.stop_requested is not None

    @property
    def resumed(self) -> bool:
        return self.state is not None

    def wall_time(self) -> float:
        """Seconds of training over all segments of the run (continues across resumes)."""
        return self._wall_offset + (time.time() - self._t0)

    # ------------------------------------------------------------------ the skeleton
    def start(
        self,
        total: int,
        validation=None,
        policy: torch.nn.Module | None = None,
        state: Callable[[], Mapping[str, Any]] | None = None,
        tags: Mapping[str, Any] | None = None,
        params: Mapping[str, Any] | None = None,
        parent_run_id: str | None = None,
    ):
        """Everything is built: create the folder, write ``config.yaml``, open the MLflow run, score
        the rule-based baseline, restore the RNG (resume) or validate ``policy`` (fresh run).

        ``total``: the run's budget in iterations; ``state()``: the algorithm's checkpoint payload;
        ``validation``: a :class:`~torchrl_bldg.evaluation.validation.Validation`. A resumed run that
        had completed and gets no larger budget is left untouched (``summary["already_finished"]``).
        """
        from ..tracking.run import TrackingRun

        self.total, self._validation, self._policy, self._state_fn = int(total), validation, policy, state
        if self._already_finished():
            return None
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "config.yaml").write_text(yaml.safe_dump(self.config, sort_keys=False))
        snaps = sorted(set(self.cfg.train.snapshot_env_steps or ()))
        self._pending_snapshots = [n for n in snaps if not (self.dir / f"snapshots/steps{n}").is_dir()]
        tc = self.cfg.tracking
        t = {
            "seed": str(self.cfg.seed),
            "recipe": self.recipe,
            "resumed": str(self.resumed).lower(),
            "run_dir": str(self.dir),
            **{k: str(v) for k, v in (tags or {}).items()},
        }
        self.tracker = TrackingRun(
            tc.experiment,
            self.dir / "tracking",
            run_name=self.run_name,
            uri=tc.tracking_uri,
            run_id=(self.state or {}).get("mlflow_run_id"),
            parent_run_id=parent_run_id,
            enabled=tc.enabled,
            tags=t,
        )
        if not self.resumed:
            derived = {
                "val_protocol": validation.protocol_id() if validation is not None else None,
                **dict(params or {}),
            }
            self.tracker.log_params({**self.config, "derived": derived})
        self.tracker.log_artifact(self.dir / "config.yaml")
        if validation is not None:
            self.baseline = validation.rule_based()
            if self.baseline is not None:
                self.tracker.log_dict(self.baseline, "rule_based_validation.json")
        if self.resumed:
            torch.set_rng_state(self.state["torch_rng"])
        elif validation is not None and self.iteration == 0:
            self.start_validation = self.validate()
        return self.tracker

    def log(self, metrics: Mapping[str, float], step: int | None = None) -> None:
        """Log metrics at ``step`` (default: the current env steps) to MLflow and the mirror."""
        m = {k: float(v) for k, v in metrics.items() if v is not None}
        self._last.update(m)
        self.tracker.log_metrics(
            {
                **m,
                "train/iteration": self.iteration,
                "train/env_steps": self.env_steps,
                "time/wall_s": self.wall_time(),
            },
            step=self.env_steps if step is None else step,
        )

    def validate(self) -> dict[str, float] | None:
        """Validate the policy now (a run without a validation protocol: nothing); ``policy_best/`` keeps
        the best so far."""
        t0, val = time.time(), self._validation
        if val is None:
            return None
        v = val.evaluate(self._policy)
        self.val_env_steps += val.env_steps
        m = {f"val/{k}": x for k, x in v.items()}
        m.update({f"baseline/rule_based_{k}": x for k, x in (self.baseline or {}).items() if k.startswith("cost")})
        self.log({**m, "time/validation_s": time.time() - t0})
        if not self.best or v["cost"] < self.best["val_cost"]:
            self.best = {
                "val_cost": v["cost"],
                "iteration": self.iteration,
                "env_steps": self.env_steps,
                "validation": v,
            }
            self.save_policy(
                self._policy, "policy_best", {"iteration": self.iteration, "env_steps": self.env_steps, "validation": v}
            )
        self.validation, self._val_iteration = v, self.iteration
        return v

    def iterations(
        self, unit: str = "it", progress: bool = True, stop_after: int | None = None, show: Sequence[str] = ()
    ) -> Iterator[int]:
        """Yield the iteration index until the budget is reached, a stop signal arrives,
        ``train.max_wall_time_s`` passes or ``stop_after`` iterations ran in this call (a test
        hook: as if killed). After each iteration: validation and checkpoint when due; the
        progress bar shows the validation cost and the last logged ``show`` metrics."""
        from tqdm.auto import tqdm

        if self.summary is not None:  # already finished
            return
        tr, ran = self.cfg.train, 0
        sleep = float(os.environ.get(SLEEP_ENV, 0) or 0)
        bar = tqdm(
            total=self.total,
            initial=min(self.iteration, self.total),
            disable=not progress,
            desc=self.recipe.upper(),
            unit=unit,
            dynamic_ncols=True,
        )
        try:
            while self.iteration < self.total:
                if self.stop_requested:
                    self.stopped = "interrupted"
                    return
                if tr.max_wall_time_s is not None and self.wall_time() >= tr.max_wall_time_s:
                    self.stopped = "max_wall_time"
                    return
                if stop_after is not None and ran >= stop_after:
                    self.stopped = "stop_after"
                    return
                before = self.env_steps - self.offset
                yield self.iteration
                self.iteration, ran = self.iteration + 1, ran + 1
                last = self.iteration == self.total
                k = tr.eval_every_env_steps
                if last or (
                    (self.env_steps - self.offset) // k > before // k if k else self.iteration % tr.eval_every == 0
                ):
                    self.validate()
                self._snapshots()
                if last or self.iteration % tr.checkpoint_every == 0:
                    self.checkpoint()
                bar.update(1)
                bar.set_postfix(
                    {
                        **{k.rpartition("/")[2]: f"{self._last[k]:.4g}" for k in show if k in self._last},
                        **({"val": f"{self.validation['cost']:.4g}"} if self.validation else {}),
                    }
                )
                if sleep:
                    time.sleep(sleep)
        finally:
            bar.close()

    def _snapshots(self) -> None:
        """``snapshots/steps<N>/``: the policy at the first iteration boundary where this run's env steps
        reach each pending ``train.snapshot_env_steps`` value N (:meth:`start` lists the ones not on disk,
        so a resumed run keeps those it has)."""
        done = self.env_steps - self.offset
        while self._pending_snapshots and self._pending_snapshots[0] <= done and self._policy is not None:
            n = self._pending_snapshots.pop(0)
            meta = {"iteration": self.iteration, "env_steps": self.env_steps, "run_env_steps": done}
            meta |= {"snapshot_env_steps": n, "wall_time_s": self.wall_time()}
            self.save_policy(self._policy, f"snapshots/steps{n}", meta)

    def checkpoint(self) -> Path:
        """Write ``checkpoints/ckpt_<iteration>.pt`` (+ checksum): the algorithm's ``state()`` plus
        the run's counters, RNG, config and policy spec; rotated; logged to MLflow if configured."""
        from ..tracking.registry import policy_spec

        tr = self.cfg.train
        run = {
            "iteration": self.iteration,
            "env_steps": self.env_steps,
            "val_env_steps": self.val_env_steps,
            "best": self.best,
            "start_validation": self.start_validation,
        }
        full = {
            **dict(self._state_fn() if self._state_fn else {}),
            "format": self.ckpt_format,
            "run": run,
            "wall_time_s": self.wall_time(),
            "torch_rng": torch.get_rng_state(),
            "mlflow_run_id": self.tracker.run_id if self.tracker else None,
            "config": self.config,
        }
        if self._policy is not None:
            full["policy_spec"] = policy_spec(self._policy)
        path = save_checkpoint(self.ckpt_dir, self.iteration, full, keep=tr.keep_checkpoints)
        if self.tracker is not None and tr.log_checkpoints:
            self.tracker.log_artifact(path, "checkpoints")
        return path

    def save_policy(self, module: torch.nn.Module, name: str = "policy", meta: Mapping[str, Any] | None = None) -> Path:
        """Save ``module`` as ``<run_dir>/<name>/`` (registry format, with the run's ``meta``)."""
        from ..tracking.registry import save_policy

        protocol = self._validation.protocol_id() if getattr(self, "_validation", None) is not None else None
        return save_policy(
            module,
            self.dir / name,
            meta={
                "recipe": self.recipe,
                "run_dir": str(self.dir),
                "val_protocol": protocol,
                **self.meta,
                **dict(meta or {}),
            },
        )

    def end(self, summary: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """After the loop: on a signal a checkpoint at this iteration boundary; when the run
        completed or hit its wall time, the final validation, ``policy/`` and the registration."""
        from ..tracking.run import git_info

        if self.summary is not None:  # already finished
            return self.summary
        out = {
            "env_steps": self.env_steps,
            "env_steps_offset": self.offset,
            "iterations": self.iteration,
            **dict(summary or {}),
        }
        if self.stop_requested:
            self.checkpoint()
        elif self.stopped in ("completed", "max_wall_time"):
            if self._validation is not None and self._val_iteration != self.iteration:
                self.validate()
            if self.stopped == "max_wall_time":
                self.checkpoint()
            if self._policy is not None:
                v = self.validation or {}
                pdir = self.save_policy(
                    self._policy,
                    "policy",
                    {
                        "iteration": self.iteration,
                        "env_steps": self.env_steps,
                        "validation": v,
                        "git": git_info()["git.commit"],
                    },
                )
                out.update(
                    policy_dir=str(pdir), policy_best_dir=str(self.dir / "policy_best"), registered=self.register(v)
                )
        return self.finish(out)

    def _already_finished(self) -> bool:
        """A resumed run that had completed and got no larger budget: say so, change nothing."""
        p = self.dir / "summary.json"
        if not (self.resumed and self.iteration >= self.total and p.is_file()):
            return False
        old = json.loads(p.read_text())
        if old.get("stopped") != "completed" or int(old.get("iterations", -1)) != self.iteration:
            return False
        print(
            f"{self.dir}: the run already finished ({self.iteration} "
            "iterations); nothing to do (give a larger budget to continue it)",
            flush=True,
        )
        self.summary = {**old, "already_finished": True, "exit_code": 0}
        return True

    def register(self, final_validation: Mapping[str, float]) -> dict[str, Any] | None:
        """Register ``policy_best/`` (and ``policy/``) under ``tracking.register_name``; never
        raises: a registry problem is returned as ``{"error": …}`` and the run is kept."""
        from ..tracking.registry import register_run

        tr, tc = self.tracker, self.cfg.tracking
        for art in ("policy_best", "policy"):
            if (self.dir / art).exists():
                tr.log_artifact(self.dir / art, art)
        if not tc.register_name or not tr.online or not tr.run_id:
            return None
        best = {
            "artifact_path": "policy_best",
            "val_cost": self.best.get("val_cost"),
            "step": self.best.get("env_steps"),
        }
        final = {"artifact_path": "policy", "val_cost": final_validation.get("cost"), "step": self.env_steps}
        try:
            if not tr.flush():  # the artifacts must be on the server before registering
                raise RuntimeError(f"tracking went offline before registering ({tr.offline_reason})")
            protocol = self._validation.protocol_id() if self._validation is not None else None
            tags = {"seed": self.cfg.seed, **{k: v for k, v in self.meta.items() if isinstance(v, (str, int, float))}}
            return register_run(
                tr.run_id,
                tc.register_name,
                best,
                final,
                uri=tr.uri,
                champion_alias=tc.register_alias,
                protocol=protocol,
                tags=tags,
            )
        except Exception as e:
            return {"error": f"{type(e).__name__}: {e}"}

    def finish(self, summary: Mapping[str, Any]) -> dict[str, Any]:
        """Write ``summary.json`` (``stopped``, ``signal``, ``exit_code`` 0 / 143 / 130, counters,
        validation, tracking state), log it and close the MLflow run."""
        out = {
            "run_dir": str(self.dir),
            "recipe": self.recipe,
            **dict(summary),
            "validation": self.validation,
            "best": self.best,
            "start_validation": self.start_validation,
            "rule_based_validation": self.baseline,
            "validation_env_steps": self.val_env_steps,
            "val_protocol": self._validation.protocol_id() if getattr(self, "_validation", None) is not None else None,
        }
        if self.stop_requested is not None:
            out.update(
                stopped="interrupted", signal=self.stop_requested, exit_code=EXIT_SIGNAL.get(self.stop_requested, 1)
            )
        else:
            out.update(stopped=self.stopped, exit_code=1 if self.stopped == "failed" else 0)
        out["wall_time_s"] = self.wall_time()
        if self.resumed_from is not None:
            out.update(
                resumed_from=str(self.resumed_from),
                skipped_checkpoints=[[str(p), why] for p, why in self.skipped_checkpoints],
            )
        tr = self.tracker
        if tr is not None:
            out["mlflow_run_id"] = tr.run_id
            if tr.copied_from:
                out[COPY_TAG] = tr.copied_from
            self._write_summary(out)
            tr.log_artifact(self.dir / "summary.json")
            tr.finish(
                {"completed": "FINISHED", "max_wall_time": "FINISHED", "failed": "FAILED"}.get(out["stopped"], "KILLED")
            )
            out.update(tracking_online=tr.online, tracking_offline_reason=tr.offline_reason)
            if tr.enabled and not tr.online:
                out["tracking_note"] = (
                    f"MLflow was unreachable: the run is in {tr.local_dir}; upload "
                    f"it with `python -m torchrl_bldg.tracking.sync {self.dir}`"
                )
        self._write_summary(out)
        self.summary = out
        return out

    def _write_summary(self, out: Mapping[str, Any]) -> None:
        tmp = self.dir / ".summary.json.tmp"
        tmp.write_text(json.dumps(out, indent=1, default=str))
        tmp.replace(self.dir / "summary.json")


def _flat(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{k}"
        out.update(_flat(v, key + ".") if isinstance(v, Mapping) else {key: v})
    return out
