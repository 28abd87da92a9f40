"""MLflow runs that never take training down (PROBLEM.md §8).

:class:`TrackingRun` logs params, tags (git, host, command), metrics against env steps and artifacts to one run
through ``MlflowClient`` and mirrors them in ``local_dir`` (``metrics.jsonl``, ``params.json``, ``tags.json``,
``tracking_status.json``). Offline (server unreachable, a call failed) it warns once, never raises, retries every
``retry_interval_s`` and then :func:`upload` sends what the server lacks from the mirror, as ``tracking.sync`` does.
A run continued with ``run_id=`` skips each ``(key, step)`` its mirror holds: what a resume runs again is logged once,
and keeps the artifacts the mirror lists. A mirror written in another folder (the run folder was copied, or moved)
never writes into the run it was copied from: it gets a new run, tagged ``resumed_from_copy_of=<that run's id>``, that
starts with the mirror's params, metric history and artifacts (:func:`continuation`).
"""

from __future__ import annotations

import json
import math
import os
import re
import socket
import subprocess
import sys
import time
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from .checkpoint import write_json
from .store import (  # noqa: F401  (re-exported)
    DEFAULT_TRACKING_URI,
    StoreError,
    ensure_store,
    experiment_ui_url,
    get_or_create_experiment,
    resolve_store_uri,
    resolve_tracking_uri,
)

Point = tuple[str, float, int, int]  # (key, value, timestamp_ms, step): mlflow.entities.Metric's order
STATUS_FILE = "tracking_status.json"
#: the tag of a run that continues a copied run folder: the id of the run the folder was copied from
COPY_TAG = "resumed_from_copy_of"


def git_info(path: str | Path | None = None) -> dict[str, str]:
    """``git.commit``, ``git.dirty`` (modified or untracked files), ``git.branch`` of ``path``'s checkout."""
    cwd = path or Path(__file__).resolve().parents[2]

    def git(*args: str) -> str | None:
        try:
            out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, timeout=10)
        except (OSError, subprocess.SubprocessError):
            return None
        return out.stdout.strip() if out.returncode == 0 else None

    if (commit := git("rev-parse", "HEAD")) is None:
        return dict.fromkeys(("git.commit", "git.dirty", "git.branch"), "unknown")
    dirty = "unknown" if (status := git("status", "--porcelain")) is None else str(bool(status)).lower()
    branch = git("rev-parse", "--abbrev-ref", "HEAD") or "unknown"
    return {"git.commit": commit, "git.dirty": dirty, "git.branch": branch}


def flatten_dict(d: Mapping[str, Any], prefix: str = "", sep: str = ".") -> dict[str, Any]:
    """Nested mapping → ``{"a.b.c": value}`` (lists and tuples stay values)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        key = f"{prefix}{sep}{k}" if prefix else str(k)
        out.update(flatten_dict(v, key, sep) if isinstance(v, Mapping) else {key: v})
    return out


def mlflow_key(key: str) -> str:
    """``key`` with every character MLflow refuses in a param or metric name (it allows letters,
    digits, ``_ - . / :`` and spaces) replaced by ``_``: ``rom/ES→DPC/cost_dr`` → ``rom/ES_DPC/cost_dr``."""
    return re.sub(r"[^\w\-./: ]", "_", key, flags=re.ASCII)


def read_points(lines: list[str]) -> tuple[list[Point], int]:
    """The points of ``metrics.jsonl`` lines and how many lines are unreadable (a killed writer's last)."""
    points: list[Point] = []
    bad = 0
    for line in filter(str.strip, lines):
        try:
            row = json.loads(line)
            ts, step = int(row["timestamp_ms"]), int(row["step"])
            points += [(str(k), float(v), ts, step) for k, v in row["metrics"].items()]
        except (ValueError, KeyError, TypeError, AttributeError):
            bad += 1
    return points, bad


def _read_json(path: Path) -> dict[str, Any]:
    """A JSON object file (``{}``: none, unreadable, or not an object)."""
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return obj if isinstance(obj, dict) else {}


def mirror_status(local_dir: str | Path) -> dict[str, Any]:
    """What the mirror in ``local_dir`` recorded (its ``tracking_status.json``; ``{}``: none, or unreadable)."""
    return _read_json(Path(local_dir) / STATUS_FILE)


def previous_run_id(local_dir: str | Path, uri: str | None = None) -> str | None:
    """The MLflow run the mirror in ``local_dir`` logged to, when that was in the store ``uri`` (resolved as
    :func:`.store.resolve_store_uri` does); None otherwise (no run yet, or another store)."""
    status = mirror_status(local_dir)
    return status.get("run_id") if status.get("tracking_uri") == resolve_store_uri(uri) else None


def continuation(local_dir: Path, run_id: str | None) -> tuple[str | None, str | None]:
    """``(run to continue, run copied from)`` for continuing ``run_id`` with the mirror in ``local_dir`` (resolved).
    The mirror records the folder it was written in: another folder means a copy (or a moved folder), which gets a
    new run (None) naming the original; the copy's later segments continue that new run, named the same way."""
    status = mirror_status(local_dir)
    was = Path(status["local_dir"]) if status.get("local_dir") else local_dir
    if run_id and was != local_dir:
        return None, run_id
    if (orig := status.get("copied_from")) and was == local_dir and run_id in (None, orig, status.get("run_id")):
        return status.get("run_id"), orig
    return run_id, None


def rebased_artifacts(artifacts, old_root: Path, new_root: Path) -> list[tuple[str, str | None]]:
    """Logged artifacts ``[path, artifact path]`` of a mirror written under ``old_root``, with the paths under it
    moved under ``new_root`` (a copied or moved run folder)."""
    out = []
    for path, art in artifacts or []:
        p = Path(path)
        out.append((str(new_root / p.relative_to(old_root) if p.is_relative_to(old_root) else p), art))
    return out


def open_run(client, uri: str, experiment: str, run_id=None, run_name=None, parent_run_id=None) -> tuple[str, str]:
    """``(run_id, experiment_id)`` of the run ``run_id`` (marked RUNNING again), else of a new run."""
    if run_id is not None:
        if (info := client.get_run(run_id).info).status != "RUNNING":
            client.update_run(run_id, status="RUNNING")
        return run_id, info.experiment_id
    exp_id = get_or_create_experiment(client, experiment, uri)
    tags = {k: v for k, v in (("mlflow.runName", run_name), ("mlflow.parentRunId", parent_run_id)) if v}
    return client.create_run(exp_id, run_name=run_name, tags=tags).info.run_id, exp_id


def _files(artifacts) -> list[tuple[Path, str | None]]:
    """``(file, artifact folder)`` of every file in ``artifacts`` (``(path, artifact path)``; folders recursively)."""
    out: dict[tuple[Path, str | None], None] = {}
    for p, art in ((Path(p), a) for p, a in artifacts):
        for f in sorted(f for f in p.rglob("*") if not f.name.startswith(".")) if p.is_dir() else [p]:
            if f.is_file():
                out[f, "/".join(x for x in (art, *f.relative_to(p).parent.parts) if x) or None] = None
    return list(out)


def _remote_files(client, run_id: str, path: str | None = None) -> dict[str, int | None]:
    out: dict[str, int | None] = {}
    for fi in client.list_artifacts(run_id, path):
        out.update(_remote_files(client, run_id, fi.path) if fi.is_dir else {fi.path: fi.file_size})
    return out


def _point_key(key: str, value: float, ts: int, step: int) -> tuple:
    return key, int(step), int(ts), "nan" if math.isnan(value) else float(value)


def upload(client, run_id: str, params: Mapping, tags: Mapping, points=(), artifacts=(), progress=False) -> dict:
    """Send run ``run_id`` what it lacks: the tags, new params, points (same key, step, timestamp and value count
    as there) and artifact files (same path and size count as there). Returns how many of each were sent."""
    from mlflow.entities import Metric, Param, RunTag

    have = client.get_run(run_id).data.params
    new = [Param(k, str(v)) for k, v in params.items() if k not in have]
    history = [m for k in {p[0] for p in points} for m in client.get_metric_history(run_id, k)]
    there = {_point_key(m.key, m.value, m.timestamp, m.step) for m in history}
    todo = {_point_key(*p): Metric(*p) for p in points if _point_key(*p) not in there}
    client.log_batch(run_id, list(todo.values()), new, [RunTag(k, str(v)) for k, v in tags.items()])  # MLflow chunks
    remote = _remote_files(client, run_id) if artifacts else {}
    files = [(f, d) for f, d in _files(artifacts) if remote.get(f"{d}/{f.name}" if d else f.name) != f.stat().st_size]
    if progress and files:
        from tqdm import tqdm

        files = tqdm(files, desc="artifacts", unit="file")
    for f, dest in files:
        client.log_artifact(run_id, str(f), dest)
    return {"params_uploaded": len(new), "metric_points_uploaded": len(todo), "artifact_files_uploaded": len(files)}


class TrackingRun:
    """One MLflow run with a local mirror and offline fallback (see the module docstring). ``uri``: see
    :func:`.store.resolve_store_uri`; ``run_id``: continue that run (a copied mirror: a new run, see
    :func:`continuation`; ``copied_from`` is then the original's id); ``enabled=False``: the mirror only."""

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
        self.local_dir, self.experiment_id, self._client = Path(local_dir).resolve(), None, None
        prev = mirror_status(self.local_dir)
        run_id, self.copied_from = continuation(self.local_dir, run_id)
        history = run_id is not None or self.copied_from is not None  # the mirror's points belong to this run
        self.experiment, self.run_name, self.run_id, self.parent_run_id = experiment, run_name, run_id, parent_run_id
        self.uri, self.enabled, self.retry_interval_s = resolve_store_uri(uri), bool(enabled), float(retry_interval_s)
        self.online, self.failures, self.offline_reason = False, 0, None if enabled else "tracking disabled"
        self._last_try, self._warned, self._pending = -math.inf, False, 0
        self._params: dict[str, str] = {}
        self._tags = {**git_info(), "host": socket.gethostname(), "command": " ".join(sys.argv)}
        self._tags |= {k: str(v) for k, v in (tags or {}).items()}
        self._tags["mlflow.source.git.commit"] = self._tags["git.commit"]
        self._artifacts: list[tuple[str, str | None]] = []  # every artifact logged (absolute path, artifact path)
        if history:  # what the earlier segments logged (their folder's paths moved here)
            old_root = Path(prev.get("local_dir") or self.local_dir).parent
            self._artifacts = rebased_artifacts(prev.get("artifacts"), old_root, self.local_dir.parent)
        if self.copied_from:
            self._tags[COPY_TAG] = self.copied_from
            self._params = {str(k): str(v) for k, v in _read_json(self.local_dir / "params.json").items()}
        self.local_dir.mkdir(parents=True, exist_ok=True)
        mfile = self.local_dir / "metrics.jsonl"
        text = mfile.read_text() if mfile.exists() else ""
        self._first_line = 0 if history else len(text.splitlines())  # a new run does not upload older lines
        self._logged = {(k, s) for k, _, _, s in read_points(text.splitlines())[0]} if history else set()
        self._metrics_file = open(mfile, "a", buffering=1)  # noqa: SIM115  (closed by finish)
        self._metrics_file.write("\n" if text and not text.endswith("\n") else "")  # a killed writer's half line
        write_json(self.local_dir / "tags.json", self._tags)
        if self.enabled:
            os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "1")  # a dead server costs seconds, not minutes
            os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "10")
            self._connect()
        self._write_status()

    def _connect(self) -> None:
        """(Re)open the run and :func:`upload` what the server lacks from the mirror; offline on any failure."""
        from mlflow.tracking import MlflowClient

        self._last_try = time.monotonic()
        try:
            c = MlflowClient(tracking_uri=ensure_store(self.uri), registry_uri=self.uri)
            ids = open_run(c, self.uri, self.experiment, self.run_id, self.run_name, self.parent_run_id)
            self.run_id, self.experiment_id = ids
            lines = (self.local_dir / "metrics.jsonl").read_text().splitlines()[self._first_line :]
            upload(c, self.run_id, self._params, self._tags, read_points(lines)[0], self._artifacts)
            self._client, self.online, self.offline_reason, self._pending = c, True, None, 0
            if self._warned:
                warnings.warn(f"MLflow tracking at {self.uri} is reachable again (run {self.run_id} has the mirror)")
        except Exception as e:  # noqa: BLE001  (never raise: stay offline)
            self._go_offline(e)
        self._write_status()

    def _go_offline(self, e: BaseException) -> None:
        self.online, self.failures = False, self.failures + 1
        msg = str(e) if isinstance(e, StoreError) else (str(e).splitlines() or [""])[0][:300]  # StoreError: how to fix
        self.offline_reason = f"{type(e).__name__}: {msg}"
        if not self._warned:
            self._warned = True
            warnings.warn(f"MLflow tracking at {self.uri} unavailable ({self.offline_reason}); see {self.local_dir}")
        self._write_status()

    def _send(self, fn) -> bool:
        """``fn(client, run_id)`` while online, else a reconnection when it is due; True: the server has it all."""
        if self.online:
            try:
                fn(self._client, self.run_id)
            except Exception as e:  # noqa: BLE001
                self._go_offline(e)
        elif self.enabled and time.monotonic() - self._last_try >= self.retry_interval_s:
            self._connect()
        return self.online

    def _write_status(self) -> None:
        status = {k: v for k, v in vars(self).items() if not k.startswith("_")} | {"tracking_uri": self.uri}
        status |= {"pending_metric_points": self._pending, "ui_url": experiment_ui_url(self.uri, self.experiment_id)}
        write_json(self.local_dir / STATUS_FILE, status | {"artifacts": [list(a) for a in self._artifacts]})

    def log_params(self, params: Mapping[str, Any]) -> None:
        """Log flattened params, stringified (lists and dicts as JSON), cut to MLflow's 6000 characters."""
        for k, v in flatten_dict(params).items():
            self._params[mlflow_key(k)] = (json.dumps(v) if isinstance(v, (list, tuple, dict)) else str(v))[:6000]
        write_json(self.local_dir / "params.json", self._params)
        self._send(lambda c, r: upload(c, r, self._params, {}))

    def log_metrics(self, metrics: Mapping[str, float], step: int, timestamp: float | None = None) -> None:
        """Log scalars at ``step`` (env steps; ``timestamp``: seconds since the epoch, default now), except a
        ``(key, step)`` the continued run already logged."""
        from mlflow.entities import Metric

        ts, step = int(1000 * (time.time() if timestamp is None else timestamp)), int(step)
        named = {mlflow_key(k): v for k, v in metrics.items()}
        if clean := {k: float(v) for k, v in named.items() if v is not None and (k, step) not in self._logged}:
            self._metrics_file.write(json.dumps({"step": step, "timestamp_ms": ts, "metrics": clean}) + "\n")
            if not self._send(lambda c, r: c.log_batch(r, [Metric(k, v, ts, step) for k, v in clean.items()])):
                self._pending += len(clean)

    def log_artifact(self, path: str | Path, artifact_path: str | None = None) -> None:
        """Log a file or a folder (uploaded now, or by :func:`upload` when the server is back)."""
        if (rec := (str((p := Path(path)).resolve()), artifact_path)) not in self._artifacts:
            self._artifacts.append(rec)
            self._write_status()  # what a later sync uploads
        if p.exists():
            self._send(lambda c, r: (c.log_artifacts if p.is_dir() else c.log_artifact)(r, str(p), artifact_path))

    def log_dict(self, obj: Any, name: str, artifact_path: str | None = None) -> Path:
        """Write ``obj`` as JSON into the local mirror and log it as an artifact."""
        (p := self.local_dir / name).parent.mkdir(parents=True, exist_ok=True)
        write_json(p, obj)
        self.log_artifact(p, artifact_path)
        return p

    def flush(self) -> bool:
        """True when the server has everything (reconnects first when that is due); never raises."""
        return self._send(lambda c, r: None)

    def finish(self, status: str = "FINISHED") -> None:
        """Close the run (one last connection attempt while offline)."""
        if self.enabled and not self.online:
            self._connect()
        self._send(lambda c, r: c.set_terminated(r, status=status))
        self._write_status()
        self._metrics_file.close()

    def __enter__(self) -> TrackingRun:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        self.finish("FINISHED" if exc_type is None else "KILLED" if exc_type is KeyboardInterrupt else "FAILED")
