"""The run folder, checkpoints, resume, signals and summary every recipe shares.

Run folder ``outputs/<recipe>/<run_name>/`` (``<output_dir>/<run_name>``)::

    config.yaml        resolved config (what --resume composes again)
    checkpoints/       ckpt_<step>.pt + .sha256 (tracking/checkpoint.py)
    policy/            final policy (tracking/registry.py format, any stage)
    policy_best/       policy with the best validation cost of the run
    summary.json       stopped / exit_code / counters / validation / registry result
    tracking/          MLflow local mirror (metrics.jsonl, params, tags, status)

A recipe's training function::

    with RecipeRun("es", cfg, run_dir=run_dir, resume=resume, validate=validate, ckpt_format=FMT) as run:
        state = run.state                        # checkpoint payload when resuming, else None
        tracker = run.start_tracking(tags={"stage": "es"})   # cfg["tracking"]; continues the run's MLflow run
        ...
        while step < total:
            if run.should_stop():                # SIGTERM / Ctrl-C arrived: stop at a consistent point
                break
            ...one iteration...
            if it % every == 0:
                run.checkpoint(step, {"es": es.state_dict(), ...}, policy=es.policy)
            if improved:
                run.save_policy(es.policy, "policy_best", meta={...})
        if run.stop_requested:
            run.checkpoint(step, payload, policy=...)
        summary = run.finish({...})              # writes summary.json, closes MLflow, sets exit_code

:class:`RecipeRun`:

* validates the config (the recipe's ``validate`` hook) **before** creating anything, and
  refuses to start a fresh run in a folder that already holds checkpoints;
* on ``resume=True`` loads the newest checkpoint that verifies (SHA-256), warning about every
  newer one it skipped and why; ``state`` is its payload (``None`` for a fresh run);
* ``checkpoint(step, payload, policy=…)`` adds ``format``, ``step``, ``wall_time_s``,
  ``mlflow_run_id``, the torch RNG state and the policy's :func:`~.registry.policy_spec`
  (so :func:`~.registry.load_policy` reads any recipe's checkpoint), writes it atomically with
  its checksum, rotates old ones and logs it to MLflow (``train.log_checkpoints``);
* signals: the first SIGTERM or SIGINT (Ctrl-C) sets ``stop_requested`` (``"SIGTERM"`` /
  ``"SIGINT"``) for the loop to poll; a second one raises ``KeyboardInterrupt``;
* ``finish(summary)`` records ``stopped`` (``completed``, ``max_wall_time``, ``interrupted``,
  ``stop_after``…) and ``exit_code`` — 0, **143** after SIGTERM, **130** after Ctrl-C — which
  :func:`~.config.run_cli` returns as the process status, so a scheduler sees the stop.
"""

from __future__ import annotations

import json
import signal
import threading
import time
import warnings
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import torch
import yaml

from .checkpoint import IntegrityError, latest_valid_checkpoint, list_checkpoints, save_checkpoint
from .config import ConfigError, run_validate

EXIT_SIGNAL = {"SIGTERM": 143, "SIGINT": 130}


class RecipeRun:
    """One run of a recipe: folder, checkpoints, resume, signals, summary (see module docstring).

    Args:
        recipe: recipe name (``es``, ``ppo``, …): default run name prefix, MLflow tag.
        cfg: the resolved plain config (``seed``, ``run_name``, ``output_dir``, ``train``,
            ``tracking`` sections are read when present).
        run_dir: the run folder (default ``<cfg.output_dir>/<run_name>``).
        resume: continue from the newest valid checkpoint in ``run_dir``.
        validate: the recipe's config check, run before anything is written.
        ckpt_format: format string stored in (and required of) every checkpoint.
        handle_signals: install the SIGTERM/SIGINT handlers (main thread only).
    """

    def __init__(
        self,
        recipe: str,
        cfg: Mapping[str, Any],
        run_dir: str | Path | None = None,
        resume: bool = False,
        validate: Callable[[dict], None] | None = None,
        ckpt_format: str | None = None,
        handle_signals: bool = True,
    ) -> None:
        self.recipe = recipe
        self.cfg = json.loads(json.dumps(dict(cfg)))
        if validate is not None:
            run_validate(validate, self.cfg)
        seed = self.cfg.get("seed", 0)
        self.run_name = self.cfg.get("run_name") or time.strftime(f"{recipe}-%Y%m%d-%H%M%S") + f"-s{seed}"
        if run_dir is None:
            base = Path(self.cfg.get("output_dir") or f"outputs/{recipe}")
            if not self.cfg.get("run_name"):  # a default name never reuses a folder (sweep jobs start within a second)
                stem, k = self.run_name, 2
                while (base / self.run_name).exists():
                    self.run_name, k = f"{stem}-{k}", k + 1
            run_dir = base / self.run_name
        elif not self.cfg.get("run_name"):
            self.run_name = Path(run_dir).name
        self.dir = Path(run_dir)
        self.cfg["run_name"] = self.run_name  # the saved config names its run
        self.ckpt_dir = self.dir / "checkpoints"
        self.ckpt_format = ckpt_format
        self.state: dict[str, Any] | None = None
        self.resumed_from: Path | None = None
        self.skipped_checkpoints: list[tuple[Path, str]] = []
        if resume:
            path, state, skipped = latest_valid_checkpoint(self.ckpt_dir)
            self.skipped_checkpoints = skipped
            for p, why in skipped:
                warnings.warn(f"--resume: skipping unreadable checkpoint {p.name}: {why}")
            if state is None:
                found = list_checkpoints(self.ckpt_dir)
                raise FileNotFoundError(f"--resume: no valid checkpoint in {self.ckpt_dir}" + (f" ({len(found)} found, none verifies)" if found else ""))
            if skipped:
                warnings.warn(f"--resume: falling back to {path.name}, the newest valid checkpoint")
            if ckpt_format is not None and state.get("format") != ckpt_format:
                raise IntegrityError(f"checkpoint {path}: format {state.get('format')!r}, this recipe writes {ckpt_format!r}")
            self.state, self.resumed_from = state, path
        elif list_checkpoints(self.ckpt_dir):
            raise ConfigError(f"run folder {self.dir} already holds checkpoints: resume it with --resume {self.dir}, or choose another run_name")
        self.dir.mkdir(parents=True, exist_ok=True)
        (self.dir / "config.yaml").write_text(yaml.safe_dump(self.cfg, sort_keys=False))
        self.tracker = None
        self.stop_requested: str | None = None
        self._handle_signals = handle_signals
        self._old_handlers: dict[int, Any] = {}
        self._t0 = time.time()
        self._wall_offset = float(self.state.get("wall_time_s", 0.0)) if self.state else 0.0
        self.summary: dict[str, Any] | None = None

    # ------------------------------------------------------------------ context / signals
    def __enter__(self) -> "RecipeRun":
        if self._handle_signals and threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGTERM, signal.SIGINT):
                self._old_handlers[sig] = signal.signal(sig, self._on_signal)
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        for sig, h in self._old_handlers.items():
            signal.signal(sig, h)
        self._old_handlers.clear()
        if exc_type is not None and self.tracker is not None and self.summary is None:
            self.tracker.finish("KILLED" if issubclass(exc_type, KeyboardInterrupt) else "FAILED")

    def _on_signal(self, signum, frame) -> None:
        name = signal.Signals(signum).name
        if self.stop_requested is not None:
            raise KeyboardInterrupt(f"second stop signal ({name})")
        self.stop_requested = name

    def should_stop(self) -> bool:
        """True once SIGTERM / SIGINT arrived (poll it between iterations)."""
        return self.stop_requested is not None

    def note_interrupt(self) -> None:
        """Record a ``KeyboardInterrupt`` that escaped the loop (Ctrl-C without our handler)."""
        if self.stop_requested is None:
            self.stop_requested = "SIGINT"

    # ------------------------------------------------------------------ state
    @property
    def resumed(self) -> bool:
        return self.state is not None

    def wall_time(self) -> float:
        """Seconds of training over all segments of the run (continues across resumes)."""
        return self._wall_offset + (time.time() - self._t0)

    def start_tracking(self, experiment: str | None = None, tags: Mapping[str, Any] | None = None, log_config: bool = True, **kwargs):
        """Open the MLflow run (``cfg["tracking"]``; on resume the checkpoint's run continues).

        Logs the resolved config as params (fresh runs) and ``config.yaml`` as an artifact.
        Extra ``kwargs`` go to :class:`~.run.TrackingRun` (e.g. ``parent_run_id``).
        """
        from .run import TrackingRun

        tcfg = dict(self.cfg.get("tracking") or {})
        t = {"recipe": self.recipe, "resumed": str(self.resumed).lower(), "run_dir": str(self.dir)}
        t.update({k: str(v) for k, v in (tags or {}).items()})
        self.tracker = TrackingRun(
            experiment=experiment or tcfg.get("experiment") or f"bldg-{self.recipe}",
            local_dir=self.dir / "tracking",
            run_name=self.run_name,
            uri=tcfg.get("tracking_uri"),
            run_id=(self.state or {}).get("mlflow_run_id"),
            enabled=bool(tcfg.get("enabled", True)),
            tags=t,
            **kwargs,
        )
        if log_config and not self.resumed:
            self.tracker.log_params(self.cfg)
        self.tracker.log_artifact(self.dir / "config.yaml")
        return self.tracker

    def checkpoint(self, step: int, payload: Mapping[str, Any], policy: torch.nn.Module | None = None, keep: int | None = None) -> Path:
        """Write ``checkpoints/ckpt_<step>.pt`` (+ checksum); see the module docstring for what is added."""
        from .registry import policy_spec

        tr = self.cfg.get("train") or {}
        full = dict(payload)
        full.setdefault("format", self.ckpt_format)
        full.setdefault("step", int(step))
        full.setdefault("wall_time_s", self.wall_time())
        full.setdefault("torch_rng", torch.get_rng_state())
        full.setdefault("mlflow_run_id", None if self.tracker is None else self.tracker.run_id)
        full.setdefault("config", self.cfg)
        if policy is not None:
            full["policy_spec"] = policy_spec(policy)
        keep = int(tr.get("keep_checkpoints", 3)) if keep is None else keep
        path = save_checkpoint(self.ckpt_dir, step, full, keep=keep)
        if self.tracker is not None and tr.get("log_checkpoints", True):
            self.tracker.log_artifact(path, "checkpoints")
        return path

    def save_policy(self, module: torch.nn.Module, name: str = "policy", meta: Mapping[str, Any] | None = None) -> Path:
        """Save ``module`` as ``<run_dir>/<name>/`` (registry format; ``recipe`` added to ``meta``)."""
        from .registry import save_policy

        return save_policy(module, self.dir / name, meta={"recipe": self.recipe, "run_dir": str(self.dir), **dict(meta or {})})

    def register(self, best: Mapping[str, Any] | None, final: Mapping[str, Any] | None, protocol: str | None = None) -> dict[str, Any] | None:
        """Register the run's best (and final) policy under ``tracking.register_name`` (see
        :func:`~.registry.register_run`); logs ``policy``/``policy_best`` first. Never raises:
        a registry problem is returned as ``{"error": …}`` and the run is kept."""
        from .registry import register_run

        tcfg = self.cfg.get("tracking") or {}
        name = tcfg.get("register_name")
        tr = self.tracker
        for info in (best, final):
            if info and (self.dir / info["artifact_path"]).exists() and tr is not None:
                tr.log_artifact(self.dir / info["artifact_path"], info["artifact_path"])
        if not name or tr is None or not tr.online or not tr.run_id:
            return None
        try:
            if not tr.flush():  # the artifacts must be on the server before registering
                raise RuntimeError(f"tracking went offline before registering ({tr.offline_reason})")
            return register_run(tr.run_id, name, best, final, uri=tr.uri, champion_alias=tcfg.get("register_alias", "champion"), protocol=protocol)
        except Exception as e:  # registry trouble never loses the run
            return {"error": f"{type(e).__name__}: {e}"}

    def save_final_and_register(self, policy: torch.nn.Module, validation: Mapping[str, Any], best: Mapping[str, Any], step: int, protocol: str | None = None, meta: Mapping[str, Any] | None = None) -> dict[str, Any]:
        """End of a completed run: save ``policy`` as ``policy/`` and register the run's best
        (``policy_best/``, ``best["val_cost"]`` at ``best["env_steps"]``) and final policy.

        Returns the summary entries ``policy_dir``, ``policy_best_dir`` and ``registered``.
        """
        from .run import git_info

        m = {"env_steps": int(step), "validation": dict(validation), "git": git_info()["git.commit"], "val_protocol": protocol, **dict(meta or {})}
        pdir = self.save_policy(policy, "policy", meta=m)
        registered = self.register(
            best={"artifact_path": "policy_best", "val_cost": best["val_cost"], "step": best["env_steps"]},
            final={"artifact_path": "policy", "val_cost": validation["cost"], "step": int(step)},
            protocol=protocol,
        )
        return {"policy_dir": str(pdir), "policy_best_dir": str(self.dir / "policy_best"), "registered": registered}

    # ------------------------------------------------------------------ end
    def finish(self, summary: Mapping[str, Any], stopped: str | None = None) -> dict[str, Any]:
        """Write ``summary.json`` (+ ``stopped``, ``signal``, ``exit_code``), log it, close MLflow.

        ``stopped`` defaults to ``"interrupted"`` after a signal, else ``summary["stopped"]``
        or ``"completed"``.
        """
        out = {"run_dir": str(self.dir), "recipe": self.recipe, **dict(summary)}
        if self.stop_requested is not None:
            out["stopped"] = stopped or "interrupted"
            out["signal"] = self.stop_requested
            out["exit_code"] = EXIT_SIGNAL.get(self.stop_requested, 1)
        else:
            out["stopped"] = stopped or out.get("stopped") or "completed"
            out.setdefault("exit_code", 0)
        out.setdefault("wall_time_s", self.wall_time())
        if self.resumed_from is not None:
            out["resumed_from"] = str(self.resumed_from)
            out["skipped_checkpoints"] = [[str(p), why] for p, why in self.skipped_checkpoints]
        if self.tracker is not None:
            out["mlflow_run_id"] = self.tracker.run_id
        tmp = self.dir / ".summary.json.tmp"
        tmp.write_text(json.dumps(out, indent=1, default=str))
        tmp.replace(self.dir / "summary.json")
        if self.tracker is not None:
            self.tracker.log_artifact(self.dir / "summary.json")
            status = "FINISHED" if out["stopped"] in ("completed", "max_wall_time") else "KILLED"
            self.tracker.finish(status)
            out["tracking_online"] = self.tracker.online
            out["tracking_offline_reason"] = self.tracker.offline_reason
        self.summary = out
        return out
