"""MLflow runs that never take training down (SPEC §8).

:class:`TrackingRun` wraps one MLflow run:

* tracking URI, resolved in one documented way (:func:`.store.resolve_store_uri`): the ``uri``
  argument, else ``$MLFLOW_TRACKING_URI``, else ``sqlite:///mlruns/mlflow.db`` **relative to the
  project root** — the nearest folder at or above the working directory holding
  ``mlruns/mlflow.db`` or ``pyproject.toml`` (outside any project: this package's source
  checkout, else the working directory). ``run.uri`` is the resolved (absolute) URI. New
  experiments of a SQLite store keep their artifacts beside the database,
  ``<db folder>/artifacts/<experiment>``, and carry ``mlflow.experimentKind =
  custom_model_development`` (the MLflow UI's "Model training" view);
* the store is created and migrated exactly once under a file lock before the run uses it
  (:func:`.store.ensure_store`: several recipes starting at once on a fresh clone are safe); a
  half-migrated store puts the run offline with the repair command in the warning;
* params (the resolved, flattened config), tags (git revision, dirty flag, host, command),
  metrics against ``step`` = env steps (MLflow stores each point's wall-clock timestamp,
  so the UI can also plot against wall / relative time), artifacts;
* a **local mirror** in ``local_dir``: ``metrics.jsonl`` (every logged point, always),
  ``params.json``, ``tags.json`` and ``tracking_status.json`` (online/offline, why, the run id,
  run name, parent run, every artifact logged) — everything
  ``python -m torchrl_bldg.tracking.sync <run_dir>`` needs to upload an offline run later;
* **failure tolerance**: if the tracking server cannot be reached at start, or a call fails
  later, the run switches to *offline*: it warns once, keeps logging to the mirror, retries
  the server every ``retry_interval_s`` and, once it answers, creates/continues the run and
  replays everything it missed. No logging call ever raises.

HTTP servers: unless set by the user, ``MLFLOW_HTTP_REQUEST_MAX_RETRIES=1`` and
``MLFLOW_HTTP_REQUEST_TIMEOUT=10`` are put in the environment so that a dead server costs
seconds, not MLflow's default minutes of back-off.
"""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .store import DEFAULT_TRACKING_URI, StoreError, ensure_store, experiment_ui_url, get_or_create_experiment, resolve_store_uri

_PARAM_MAX_LEN = 6000


def resolve_tracking_uri(uri: str | None = None) -> str:
    """The configured URI string: ``uri`` if given, else ``$MLFLOW_TRACKING_URI``, else
    :data:`DEFAULT_TRACKING_URI` (still relative; :func:`.store.resolve_store_uri` turns it into
    the absolute store path of the project root — use that one to open a client)."""
    return uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI


def git_info(path: str | Path | None = None) -> dict[str, str]:
    """``{"git.commit", "git.dirty", "git.branch"}`` of the repository containing ``path``
    (``git.dirty``: modified *or untracked* files — the code that ran is not exactly the commit)
    (default: this package's source tree); ``"unknown"`` outside a git checkout."""
    cwd = Path(path) if path is not None else Path(__file__).resolve().parents[2]

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    commit = git("rev-parse", "HEAD")
    if commit is None:
        return {"git.commit": "unknown", "git.dirty": "unknown", "git.branch": "unknown"}
    status = git("status", "--porcelain")  # untracked (non-ignored) source files count as dirty
    return {
        "git.commit": commit,
        "git.dirty": "unknown" if status is None else str(bool(status)).lower(),
        "git.branch": git("rev-parse", "--abbrev-ref", "HEAD") or "unknown",
    }


def flatten_dict(d: Mapping[str, Any], prefix: str = "", sep: str = ".") -> dict[str, Any]:
    """Nested mapping → ``{"a.b.c": value}`` (lists/tuples stay values)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{sep}{k}" if prefix else str(k)
        if isinstance(v, Mapping):
            out.update(flatten_dict(v, key, sep))
        else:
            out[key] = v
    return out


class TrackingRun:
    """One MLflow run with a local mirror and offline fallback.

    Args:
        experiment: MLflow experiment name (created if missing).
        local_dir: folder of the local mirror (created).
        run_name: MLflow run name.
        uri: tracking URI (resolved by :func:`.store.resolve_store_uri`; see the module docstring).
        run_id: continue this existing run (resume) instead of creating one.
        parent_run_id: make this a child run (``mlflow.parentRunId`` tag).
        tags: extra tags.
        enabled: False = local mirror only (no MLflow at all).
        retry_interval_s: while offline, how often to try the server again.
    """

    def __init__(
        self,
        experiment: str,
        local_dir: str | Path,
        run_name: str | None = None,
        uri: str | None = None,
        run_id: str | None = None,
        parent_run_id: str | None = None,
        tags: Mapping[str, str] | None = None,
        enabled: bool = True,
        retry_interval_s: float = 60.0,
    ) -> None:
        self.experiment = experiment
        self.local_dir = Path(local_dir)
        self.local_dir.mkdir(parents=True, exist_ok=True)
        self.run_name = run_name
        self.uri = resolve_store_uri(uri)
        self.run_id = run_id
        self.experiment_id: str | None = None
        self.parent_run_id = parent_run_id
        self.enabled = bool(enabled)
        self.retry_interval_s = float(retry_interval_s)
        self.online = False
        self.offline_reason: str | None = None if enabled else "tracking disabled"
        self.failures = 0
        self._client = None
        self._last_try = -1e18
        self._warned = False
        self._params: dict[str, str] = {}
        self._tags: dict[str, str] = dict(git_info())
        self._tags.update({"host": socket.gethostname(), "command": " ".join(sys.argv)})
        if tags:
            self._tags.update({k: str(v) for k, v in tags.items()})
        self._tags["mlflow.source.git.commit"] = self._tags["git.commit"]
        #: metric points not yet accepted by the server: (key, value, timestamp_ms, step)
        self._pending: list[tuple[str, float, int, int]] = []
        self._pending_artifacts: list[tuple[str, str | None]] = []
        #: every artifact logged (absolute path, artifact path) — recorded for a later sync
        self._artifacts: list[tuple[str, str | None]] = []
        self._params_synced = False
        self._tags_synced = False
        self._metrics_file = open(self.local_dir / "metrics.jsonl", "a", buffering=1)
        self._write_tags()
        if self.enabled:
            os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "1")
            os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
            self._connect()
        self._write_status()

    # ------------------------------------------------------------------ connection
    def _connect(self) -> bool:
        """Try to (re)open the run on the server; on success replay what is pending."""
        self._last_try = time.monotonic()
        try:
            from mlflow.tracking import MlflowClient

            ensure_store(self.uri)  # create + migrate once, under a file lock (concurrent first use)
            client = MlflowClient(tracking_uri=self.uri, registry_uri=self.uri)
            if self.run_id is None:
                exp_id = self.experiment_id = get_or_create_experiment(client, self.experiment, self.uri)
                tags = {}
                if self.run_name:
                    tags["mlflow.runName"] = self.run_name
                if self.parent_run_id:
                    tags["mlflow.parentRunId"] = self.parent_run_id
                run = client.create_run(exp_id, run_name=self.run_name, tags=tags)
                self.run_id = run.info.run_id
            else:
                info = client.get_run(self.run_id).info
                self.experiment_id = info.experiment_id
                if info.status != "RUNNING":
                    client.update_run(self.run_id, status="RUNNING")
            self._client = client
            self.online = True
            self.offline_reason = None
            self._flush()
            if self._warned:
                warnings.warn(f"MLflow tracking at {self.uri} is reachable again; replayed the buffered metrics (run {self.run_id})")
            return True
        except Exception as e:  # any failure: stay offline, never raise
            self._go_offline(e)
            return False

    def _go_offline(self, e: BaseException) -> None:
        self.online = False
        self.failures += 1
        if isinstance(e, StoreError):  # the whole message: it says how to repair the store
            self.offline_reason = f"{type(e).__name__}: {e}"
        else:
            self.offline_reason = f"{type(e).__name__}: {str(e).splitlines()[0][:300] if str(e) else ''}"
        if not self._warned:
            warnings.warn(
                f"MLflow tracking at {self.uri} unavailable ({self.offline_reason}); training continues, "
                f"metrics are kept in {self.local_dir / 'metrics.jsonl'} and will be replayed if the server comes back"
            )
            self._warned = True
        self._write_status()

    def _maybe_reconnect(self) -> None:
        if self.enabled and not self.online and time.monotonic() - self._last_try >= self.retry_interval_s:
            self._connect()
            self._write_status()

    def _flush(self) -> None:
        """Send pending params/tags/metrics/artifacts (raises on failure; callers catch)."""
        from mlflow.entities import Metric, Param, RunTag

        c, rid = self._client, self.run_id
        if not self._tags_synced and self._tags:
            items = [RunTag(k, v) for k, v in self._tags.items()]
            for i in range(0, len(items), 100):
                c.log_batch(rid, tags=items[i : i + 100])
            self._tags_synced = True
        if not self._params_synced and self._params:
            try:
                existing = c.get_run(rid).data.params
            except Exception:
                existing = {}
            items = [Param(k, v) for k, v in self._params.items() if k not in existing]
            for i in range(0, len(items), 100):
                c.log_batch(rid, params=items[i : i + 100])
            self._params_synced = True
        while self._pending:
            chunk = self._pending[:1000]
            c.log_batch(rid, metrics=[Metric(k, v, ts, st) for k, v, ts, st in chunk])
            del self._pending[: len(chunk)]
        while self._pending_artifacts:
            path, art = self._pending_artifacts[0]
            p = Path(path)
            if p.is_dir():
                c.log_artifacts(rid, str(p), art)
            elif p.exists():
                c.log_artifact(rid, str(p), art)
            self._pending_artifacts.pop(0)

    def _try(self) -> None:
        if not self.enabled:
            return
        if not self.online:
            self._maybe_reconnect()
            return
        try:
            self._flush()
        except Exception as e:
            self._go_offline(e)

    def _write_status(self) -> None:
        status = {
            "online": self.online,
            "enabled": self.enabled,
            "tracking_uri": self.uri,
            "experiment": self.experiment,
            "run_id": self.run_id,
            "experiment_id": self.experiment_id,
            "ui_url": experiment_ui_url(self.uri, self.experiment_id),
            "run_name": self.run_name,
            "parent_run_id": self.parent_run_id,
            "offline_reason": self.offline_reason,
            "failures": self.failures,
            "pending_metric_points": len(self._pending),
            "local_metrics": str(self.local_dir / "metrics.jsonl"),
            "local_dir": str(self.local_dir.resolve()),
            "pending_artifacts": len(self._pending_artifacts),
            "artifacts": [list(a) for a in self._artifacts],
        }
        tmp = self.local_dir / ".tracking_status.json.tmp"
        tmp.write_text(json.dumps(status, indent=1))
        tmp.replace(self.local_dir / "tracking_status.json")

    # ------------------------------------------------------------------ logging API
    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log (flattened) params; values are stringified and truncated to MLflow's limit."""
        flat = flatten_dict(params)
        for k, v in flat.items():
            s = json.dumps(v) if isinstance(v, (list, tuple, dict)) else str(v)
            self._params[k] = s[:_PARAM_MAX_LEN]
        (self.local_dir / "params.json").write_text(json.dumps(self._params, indent=1, sort_keys=True))
        self._params_synced = False
        self._try()

    def _write_tags(self) -> None:
        (self.local_dir / "tags.json").write_text(json.dumps(self._tags, indent=1, sort_keys=True))

    def set_tags(self, tags: Mapping[str, Any]) -> None:
        self._tags.update({k: str(v) for k, v in tags.items()})
        self._write_tags()
        self._tags_synced = False
        self._try()

    def log_metrics(self, metrics: Mapping[str, float], step: int, timestamp: float | None = None) -> None:
        """Log scalar metrics at ``step`` (env steps). ``timestamp`` in seconds since the epoch."""
        ts = int(1000 * (time.time() if timestamp is None else timestamp))
        clean = {k: float(v) for k, v in metrics.items() if v is not None}
        self._metrics_file.write(json.dumps({"step": int(step), "timestamp_ms": ts, "metrics": clean}) + "\n")
        self._pending.extend((k, v, ts, int(step)) for k, v in clean.items())
        self._try()

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        """Log a file or a directory (copied when the server is reachable; queued otherwise)."""
        self._pending_artifacts.append((str(path), artifact_path))
        rec = (str(Path(path).resolve()), artifact_path)
        if rec not in self._artifacts:
            self._artifacts.append(rec)
        self._try()

    def log_dict(self, obj: Any, name: str, artifact_path: str | None = None) -> Path:
        """Write ``obj`` as JSON into the local mirror and log it as an artifact."""
        p = self.local_dir / name
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_text(json.dumps(obj, indent=1, sort_keys=True, default=str))
        self.log_artifact(p, artifact_path)
        return p

    def flush(self) -> bool:
        """Send everything pending now (e.g. an artifact that must exist before registering).

        Returns True when the server has everything; never raises.
        """
        self._try()
        return self.enabled and self.online and not self._pending and not self._pending_artifacts

    def finish(self, status: str = "FINISHED") -> None:
        """Flush what is pending (one last attempt if offline) and close the run."""
        if self.enabled and not self.online:
            self._connect()
        if self.enabled and self.online:
            try:
                self._flush()
                self._client.set_terminated(self.run_id, status=status)
            except Exception as e:
                self._go_offline(e)
        self._write_status()
        try:
            self._metrics_file.close()
        except Exception:
            pass

    def __enter__(self) -> "TrackingRun":
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.finish("FINISHED" if exc_type is None else ("KILLED" if exc_type is KeyboardInterrupt else "FAILED"))

    @property
    def client(self):
        """The ``MlflowClient`` (None while offline)."""
        return self._client if self.online else None
