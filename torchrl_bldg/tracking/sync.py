"""``python -m torchrl_bldg.tracking.sync RUN_DIR``: upload a run folder that trained offline (PROBLEM.md §8).

Into --tracking-uri, else the store the run was configured with, else the default one (a missing SQLite store
only with --create-store), it continues the run's MLflow run (the one synced to before, or the run's own) or
creates it, then uploads with tracking.run.upload what the server lacks: tags, params, metric points (a second
sync adds nothing) and artifacts (what the run logged, config.yaml, summary.json, policy/, policy_best/,
checkpoints/ ...). A completed run that did not register does it now (best and final policy; alias last;
alias champion only when it beats the current one), the run is closed as summary.json says, and the report
goes to RUN_DIR/tracking/sync.json and stdout. An unreachable server or a missing store is one line, exit 2.

A copied (or moved) run folder never syncs into the run it was copied from: as tracking.run.continuation
decides for a resumed copy, it gets a new run tagged resumed_from_copy_of=<that run's id> (run_dir: the copy),
the mirror then names the copy's run (a later sync, or a resume of the copy, continues it) and a sync.json
written in another folder is the original's, not read.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import yaml

from ..cli import run_main
from .checkpoint import write_json
from .run import COPY_TAG, continuation, open_run, read_points, rebased_artifacts, upload
from .store import StoreError, check_store_exists, ensure_store, resolve_store_uri

#: what a recipe's run folder may hold besides what the run logged: (path in the run folder, artifact path)
KNOWN_ARTIFACTS = [(f, None) for f in ("config.yaml", "summary.json", "rule_based_validation.json")]
KNOWN_ARTIFACTS += [(d, d) for d in ("policy", "policy_best", "checkpoints", "figures")]


class SyncError(RuntimeError):
    """The folder is not a run folder, or its mirror cannot be read."""


def _json(path: Path, default: Any = None) -> Any:
    try:
        return json.loads(path.read_text()) if path.exists() else default
    except json.JSONDecodeError as e:
        raise SyncError(f"{path}: not valid JSON ({e})") from e


def read_mirror(run_dir: Path) -> dict[str, Any]:
    """A run folder's ``status``, ``params``, ``tags``, ``sync``, ``summary``, ``config``, ``points``, ``bad_lines``."""
    if not (t := run_dir / "tracking" / "metrics.jsonl").is_file():
        raise SyncError(f"{run_dir}: not a run folder (no tracking/metrics.jsonl), such as outputs/es/<run_name>")
    points, bad = read_points(t.read_text().splitlines())
    files = {"status": "tracking_status.json", "params": "params.json", "tags": "tags.json", "sync": "sync.json"}
    out = {k: _json(t.with_name(f), {}) for k, f in files.items()} | {"points": points, "bad_lines": bad}
    cfg = yaml.safe_load((run_dir / "config.yaml").read_text()) if (run_dir / "config.yaml").exists() else None
    return out | {"summary": _json(run_dir / "summary.json") or {}, "config": cfg or {}}


def _artifacts(run_dir: Path, status: dict) -> list[tuple[Path, str | None]]:
    """What the run logged (moved along with the folder) and :data:`KNOWN_ARTIFACTS`."""
    old = Path(status.get("local_dir") or run_dir / "tracking").parent
    logged = [(Path(p), a) for p, a in rebased_artifacts(status.get("artifacts"), old, run_dir)]
    return logged + [(run_dir / p, a) for p, a in KNOWN_ARTIFACTS]


def _exists(client, run_id: str | None) -> bool:
    try:
        return bool(run_id) and client.get_run(run_id) is not None
    except Exception:  # noqa: BLE001  (deleted, or of another store)
        return False


def _register(client, run_id: str, uri: str, m: dict, name: str | None, run_dir: Path) -> dict | None:
    """Register what a completed run that names a model (``--register`` or ``tracking.register_name``) did not."""
    from .registry import register_run

    s, tcfg = m["summary"], m["config"].get("tracking") or {}
    if not (name := name or tcfg.get("register_name")) or s.get("stopped") not in ("completed", "max_wall_time"):
        return None
    done, reg = m["sync"].get("registered", {}).get(uri), s.get("registered")
    if not done and isinstance(reg, dict) and "error" not in reg and m["status"].get("tracking_uri") == uri:
        done = reg  # the run registered itself while online
    if done and done.get("name") == name:
        return {**done, "already": True}
    b, v = s.get("best") or {}, s.get("validation") or {}
    best = {"artifact_path": "policy_best", "val_cost": b.get("val_cost"), "step": b.get("env_steps")}
    best = None if best["val_cost"] is None else best
    final = {"artifact_path": "policy", "val_cost": v.get("cost"), "step": s.get("env_steps")}
    for info in filter(None, (best, final)):
        if not (run_dir / info["artifact_path"]).is_dir():
            raise SyncError(f"{run_dir / info['artifact_path']}: policy folder missing; cannot register {name}")
    alias, protocol = tcfg.get("register_alias", "champion"), s.get("val_protocol")
    out = register_run(run_id, name, best, final, uri, alias, protocol=protocol)
    _record(run_dir, {"registered": {uri: out}})
    return out


def _written_elsewhere(record: dict[str, Any], run_dir: Path) -> bool:
    """``tracking/sync.json`` was written in another folder (``run_dir`` was copied, or moved, from there)."""
    where = record.get("run_dir") or (record.get("last") or {}).get("run_dir")  # older files: the last report's
    return where is not None and Path(where) != run_dir


def _record(run_dir: Path, update: dict[str, Any]) -> None:
    """Merge ``update`` into ``tracking/sync.json`` (``runs`` and ``registered`` are per store URI); a file written
    in another folder is replaced."""
    cur = _json(path := run_dir / "tracking" / "sync.json", {})
    cur = {} if _written_elsewhere(cur, run_dir) else cur
    merged = cur | {k: cur.get(k, {}) | v if k != "last" else v for k, v in update.items()}
    write_json(path, merged | {"run_dir": str(run_dir)})


def _claim(run_dir: Path, status: dict[str, Any], run_id: str, copied_from: str) -> None:
    """The mirror of a copied folder names the copy's own run (``tracking_status.json`` as :class:`.run.TrackingRun`
    leaves a resumed copy): a later sync, or a resume of the copy, continues that run."""
    local = run_dir / "tracking"
    old_root = Path(status.get("local_dir") or local).parent
    arts = [list(a) for a in rebased_artifacts(status.get("artifacts"), old_root, run_dir)]
    new = status | {"local_dir": str(local), "run_id": run_id, "copied_from": copied_from, "artifacts": arts}
    if new != status:
        write_json(local / "tracking_status.json", new)


def sync_run(run_dir, tracking_uri=None, register=None, create_store=False, artifacts=True, progress=False) -> dict:
    """Upload ``run_dir`` and register what it skipped (see the module docstring); returns the report."""
    from filelock import FileLock
    from mlflow.tracking import MlflowClient

    m = read_mirror(run_dir := Path(run_dir).resolve())
    status = m["status"]
    uri = resolve_store_uri(tracking_uri or status.get("tracking_uri"))
    uri = ensure_store(uri) if create_store else check_store_exists(uri)
    with FileLock(str(run_dir / "tracking" / ".sync.lock"), timeout=600):
        m["sync"] = _json(run_dir / "tracking" / "sync.json", {})  # again, under the lock
        client = MlflowClient(tracking_uri=uri, registry_uri=uri)
        same_store = status.get("tracking_uri") == uri
        # the mirror's run (a copied folder's: None, and the run it was copied from), as a resume decides
        own, copied_from = continuation(run_dir / "tracking", status.get("run_id")) if same_store else (None, None)
        if _written_elsewhere(m["sync"], run_dir):  # the original's sync.json: its runs and registrations
            copied_from = copied_from or m["sync"].get("runs", {}).get(uri)
            m["sync"] = {}
        report = {"run_dir": str(run_dir), "tracking_uri": uri, "bad_metric_lines": m["bad_lines"]}
        report |= {"copied_from": copied_from} if copied_from else {}
        candidates = (m["sync"].get("runs", {}).get(uri), own)
        if (run_id := next((r for r in candidates if _exists(client, r)), None)) is None:
            if not (exp := status.get("experiment") or (m["config"].get("tracking") or {}).get("experiment")):
                raise SyncError(f"{run_dir}: tracking_status.json names no experiment; cannot create the MLflow run")
            if (parent := status.get("parent_run_id")) and not _exists(client, parent):
                report["parent_run_missing"], parent = parent, None
            run_id = open_run(client, uri, exp, None, status.get("run_name") or run_dir.name, parent)[0]
        report |= {"run_id": run_id, "created_run": run_id not in candidates}
        _record(run_dir, {"runs": {uri: run_id}})  # a second sync continues this run, even after a failure below
        if copied_from and same_store:
            _claim(run_dir, status, run_id, copied_from)
        now = time.strftime("%Y-%m-%dT%H:%M:%S%z")
        tags = m["tags"] | {"torchrl_bldg.synced_from": str(run_dir), "torchrl_bldg.synced_at": now}
        if copied_from:  # the mirror's tags name the original's folder
            tags |= {COPY_TAG: copied_from} | ({"run_dir": str(run_dir)} if "run_dir" in tags else {})
        files = _artifacts(run_dir, status) if artifacts else []
        report["metric_points_local"] = len(m["points"])
        report |= upload(client, run_id, m["params"], tags, m["points"], files, progress)
        report["registered"] = _register(client, run_id, uri, m, register, run_dir)
        if (stopped := m["summary"].get("stopped")) is not None:
            client.set_terminated(run_id, "FINISHED" if stopped in ("completed", "max_wall_time") else "KILLED")
        report |= {"run_status": client.get_run(run_id).info.status, "synced_at": time.time()}
        _record(run_dir, {"last": report})
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser("python -m torchrl_bldg.tracking.sync", description=__doc__.split("\n\n")[1])
    ap.add_argument("run_dir", help="the run folder a recipe wrote (holds tracking/metrics.jsonl)")
    ap.add_argument("--tracking-uri", help="store to sync into (default: the run's, else the default store)")
    ap.add_argument("--register", metavar="NAME", help="registered model name (default: tracking.register_name)")
    ap.add_argument("--create-store", action="store_true", help="create the SQLite store if it does not exist")
    ap.add_argument("--no-artifacts", action="store_true", help="upload params, tags and metrics only")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    from mlflow.exceptions import MlflowException

    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "2")  # a server that dies half-way: an error in seconds
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "30")
    try:
        rep = sync_run(a.run_dir, a.tracking_uri, a.register, a.create_store, not a.no_artifacts, not a.no_progress)
    except (StoreError, SyncError, MlflowException) as e:
        print("error: " + " ".join(str(e).split()), file=sys.stderr)
        return 2
    print(json.dumps(rep, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
