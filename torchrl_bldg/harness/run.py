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

import os
import signal
import threading
import time
import warnings
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
import yaml

from ..tracking.checkpoint import IntegrityError, latest_valid_checkpoint, list_checkpoints, save_checkpoint
from .config import ConfigError, as_dict
from .outcome import RunOutcome
from .resume import refuse_frozen

#: config keys a resumed run may change (prefixes); everything else fixes the model, the data or the algorithm
MUTABLE_ON_RESUME = ("train.", "tracking.", "backend.", "threads", "run_name", "output_dir")
#: test hook (not a config key): seconds to sleep after each iteration, so a test can kill a run mid-way
SLEEP_ENV = "TORCHRL_BLDG_SLEEP_PER_ITERATION_S"


class RecipeRun(RunOutcome):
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
        why = "it fixes the model, the data or the algorithm; start a new run (init_policy=… warm-starts one)"
        refuse_frozen(state.get("config") or {}, self.config, MUTABLE_ON_RESUME + tuple(budget_keys), why)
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
