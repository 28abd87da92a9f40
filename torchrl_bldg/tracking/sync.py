"""Upload a run folder that trained offline, and do the registration it skipped (SPEC §8).

Usage::

    python -m torchrl_bldg.tracking.sync outputs/es/<run_name>                  # into the run's own store
    python -m torchrl_bldg.tracking.sync outputs/es/<run_name> --tracking-uri sqlite:////abs/mlruns/mlflow.db
    python -m torchrl_bldg.tracking.sync outputs/es/<run_name> --register bldg-es    # register under this name

When the tracking server could not be reached, :class:`~.run.TrackingRun` keeps everything in
the run folder's local mirror ``<run_dir>/tracking/`` (``metrics.jsonl``, ``params.json``,
``tags.json``, ``tracking_status.json``) and the recipe skips registering its policy. This
command, run any time later:

1. opens the store — ``--tracking-uri``, else the URI the run was configured with
   (``tracking_status.json``), else the default store (:func:`.store.resolve_store_uri`) — and
   refuses to create a missing SQLite store unless ``--create-store``;
2. continues the run's MLflow run (the one it synced to before, or the run id the run had
   before it went offline) or creates it (same experiment, run name, parent run);
3. uploads tags, the params the run does not have yet, every metric point not already there
   (matched on key, step, timestamp and value: running it twice adds nothing), and the
   artifacts — ``config.yaml``, ``summary.json``, ``policy/``, ``policy_best/``,
   ``checkpoints/`` and every other artifact the run logged — skipping files already uploaded
   with the same size;
4. registers what the run did not (``summary.json``: ``registered`` empty or an error, and
   the run completed): the best policy (``policy_best/``, tag ``val_cost``) and the final one,
   alias ``last`` → final, alias ``champion`` moved only when a version's ``val_cost`` beats
   the current champion (:func:`~.registry.register_run`);
5. closes the run (FINISHED / KILLED from the summary's ``stopped``) and records what it did
   in ``<run_dir>/tracking/sync.json`` (one JSON line on stdout too).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Any

import yaml

from .store import StoreError, check_store_exists, ensure_store, get_or_create_experiment, resolve_store_uri

SYNC_FILE = "sync.json"
#: artifacts every recipe run folder may hold: (path in the run folder, artifact path)
KNOWN_ARTIFACTS: tuple[tuple[str, str | None], ...] = (
    ("config.yaml", None),
    ("summary.json", None),
    ("rule_based_validation.json", None),
    ("policy", "policy"),
    ("policy_best", "policy_best"),
    ("checkpoints", "checkpoints"),
    ("figures", "figures"),
)


class SyncError(RuntimeError):
    """The folder is not a run folder, or its mirror cannot be read."""


# ============================================================================ reading the run folder
def _read_json(path: Path, default: Any = None) -> Any:
    if not path.exists():
        return default
    try:
        return json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise SyncError(f"{path}: not valid JSON ({e})") from e


def read_mirror(run_dir: str | Path) -> dict[str, Any]:
    """The local mirror of a run folder: ``status``, ``params``, ``tags``, ``points`` (list of
    ``(key, value, timestamp_ms, step)``), ``bad_lines``, ``summary``, ``config``."""
    run_dir = Path(run_dir)
    tdir = run_dir / "tracking"
    mfile = tdir / "metrics.jsonl"
    if not tdir.is_dir() or not mfile.exists():
        raise SyncError(f"{run_dir}: not a run folder (no tracking/metrics.jsonl); give the folder a recipe wrote, e.g. outputs/es/<run_name>")
    points, bad = [], 0
    for n, line in enumerate(mfile.read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
            st, ts = int(row["step"]), int(row["timestamp_ms"])
            points.extend((str(k), float(v), ts, st) for k, v in row["metrics"].items())
        except (ValueError, KeyError, TypeError):
            bad += 1  # e.g. a half-written last line of a killed process
    cfg_path = run_dir / "config.yaml"
    cfg = yaml.safe_load(cfg_path.read_text()) if cfg_path.exists() else {}
    return {
        "status": _read_json(tdir / "tracking_status.json", {}),
        "params": _read_json(tdir / "params.json", {}),
        "tags": _read_json(tdir / "tags.json", {}),
        "points": points,
        "bad_lines": bad,
        "summary": _read_json(run_dir / "summary.json"),
        "config": cfg or {},
        "sync": _read_json(tdir / SYNC_FILE, {}),
    }


def _point_key(key: str, value: float, ts: int, step: int) -> tuple:
    return (key, int(step), int(ts), "nan" if math.isnan(value) else float(value))


def _artifact_files(run_dir: Path, mirror: dict[str, Any]) -> list[tuple[Path, str | None]]:
    """Every (local file, artifact folder) to upload: what the run logged (remapped when the
    folder moved) plus :data:`KNOWN_ARTIFACTS`."""
    entries: list[tuple[Path, str | None]] = []
    old_root = Path(mirror["status"].get("local_dir") or run_dir / "tracking").parent
    for path, art in mirror["status"].get("artifacts") or []:
        p = Path(path)
        if not p.exists():
            try:
                p = run_dir / p.relative_to(old_root)
            except ValueError:
                continue
        entries.append((p, art))
    entries.extend((run_dir / rel, art) for rel, art in KNOWN_ARTIFACTS)
    out, seen = [], set()
    for p, art in entries:
        if not p.exists():
            continue
        files = [(f, "/".join(x for x in (art, *f.relative_to(p).parent.parts) if x) or None) for f in sorted(p.rglob("*")) if f.is_file() and not f.name.startswith(".")] if p.is_dir() else [(p, art)]
        for f, dest in files:
            k = (str(f.resolve()), dest)
            if k not in seen:
                seen.add(k)
                out.append((f, dest))
    return out


def _remote_files(client, run_id: str, path: str | None = None) -> dict[str, int | None]:
    out: dict[str, int | None] = {}
    for fi in client.list_artifacts(run_id, path):
        if fi.is_dir:
            out.update(_remote_files(client, run_id, fi.path))
        else:
            out[fi.path] = fi.file_size
    return out


# ============================================================================ registration
def registration_request(mirror: dict[str, Any], name: str | None = None) -> dict[str, Any] | None:
    """What the run would have registered, or None when it has nothing (left) to register.

    ``summary.json`` may carry ``registration_request`` (``{"name", "best", "final",
    "protocol", "champion_alias"}``, best/final as for :func:`~.registry.register_run`);
    otherwise it is derived from the summary (``best.val_cost``/``best.env_steps``,
    ``validation.cost``/``env_steps``, ``val_protocol``) and ``config.yaml``'s ``tracking``.
    """
    s = mirror["summary"] or {}
    tcfg = (mirror["config"] or {}).get("tracking") or {}
    req = dict(s.get("registration_request") or {})
    req["name"] = name or req.get("name") or tcfg.get("register_name")
    req.setdefault("champion_alias", tcfg.get("register_alias", "champion"))
    req.setdefault("protocol", s.get("val_protocol"))
    if not req["name"] or s.get("stopped") not in ("completed", "max_wall_time"):
        return None
    if "best" not in req and "final" not in req:
        best, val = s.get("best") or {}, s.get("validation") or {}
        req["best"] = {"artifact_path": "policy_best", "val_cost": best["val_cost"], "step": best.get("env_steps")} if best.get("val_cost") is not None else None
        req["final"] = {"artifact_path": "policy", "val_cost": val.get("cost"), "step": s.get("env_steps")}
    return req


def _already_registered(mirror: dict[str, Any], uri: str) -> dict[str, Any] | None:
    done = (mirror["sync"].get("registered") or {}).get(uri)
    if done:
        return done
    reg = (mirror["summary"] or {}).get("registered")
    online_uri = mirror["status"].get("tracking_uri")
    if isinstance(reg, dict) and "error" not in reg and online_uri == uri:
        return reg  # the run registered itself while online
    return None


# ============================================================================ sync
def sync_run(
    run_dir: str | Path,
    tracking_uri: str | None = None,
    register: str | None = None,
    create_store: bool = False,
    artifacts: bool = True,
    progress: bool = False,
) -> dict[str, Any]:
    """Upload ``run_dir``'s mirror and artifacts, register what was skipped; returns the report
    (also written to ``<run_dir>/tracking/sync.json``). See the module docstring."""
    from filelock import FileLock
    from mlflow.entities import Metric, Param, RunTag
    from mlflow.tracking import MlflowClient

    run_dir = Path(run_dir).resolve()
    mirror = read_mirror(run_dir)
    status = mirror["status"]
    uri = resolve_store_uri(tracking_uri or status.get("tracking_uri"))
    uri = ensure_store(uri) if create_store else check_store_exists(uri)
    with FileLock(str(run_dir / "tracking" / ".sync.lock"), timeout=600):
        mirror["sync"] = _read_json(run_dir / "tracking" / SYNC_FILE, {})  # re-read under the lock
        client = MlflowClient(tracking_uri=uri, registry_uri=uri)
        report: dict[str, Any] = {"run_dir": str(run_dir), "tracking_uri": uri, "bad_metric_lines": mirror["bad_lines"]}

        # ------------------------------------------------------------ the run
        run_id, created = None, False
        for cand in ((mirror["sync"].get("runs") or {}).get(uri), status.get("run_id") if status.get("tracking_uri") == uri else None):
            if cand:
                try:
                    client.get_run(cand)
                    run_id = cand
                    break
                except Exception:
                    continue
        if run_id is None:
            exp_name = status.get("experiment") or (mirror["config"].get("tracking") or {}).get("experiment")
            if not exp_name:
                raise SyncError(f"{run_dir}: tracking_status.json names no experiment; cannot create the MLflow run")
            exp_id = get_or_create_experiment(client, exp_name, uri)
            run_name = status.get("run_name") or run_dir.name
            tags = {"mlflow.runName": run_name}
            parent = status.get("parent_run_id")
            if parent:
                try:
                    client.get_run(parent)
                    tags["mlflow.parentRunId"] = parent
                except Exception:
                    report["parent_run_missing"] = parent
            run_id = client.create_run(exp_id, run_name=run_name, tags=tags).info.run_id
            created = True
        report.update(run_id=run_id, created_run=created)
        _record(run_dir, {"runs": {uri: run_id}})  # a second sync continues this run, even after a failure below

        # ------------------------------------------------------------ tags, params
        tags = {k: str(v) for k, v in mirror["tags"].items()}
        tags.update({"torchrl_bldg.synced_from": str(run_dir), "torchrl_bldg.synced_at": time.strftime("%Y-%m-%dT%H:%M:%S%z")})
        items = [RunTag(k, v) for k, v in tags.items()]
        for i in range(0, len(items), 100):
            client.log_batch(run_id, tags=items[i : i + 100])
        existing = client.get_run(run_id).data.params
        new = {k: str(v) for k, v in mirror["params"].items() if k not in existing}
        report["param_conflicts"] = sorted(k for k, v in mirror["params"].items() if k in existing and existing[k] != str(v))
        items = [Param(k, v) for k, v in new.items()]
        for i in range(0, len(items), 100):
            client.log_batch(run_id, params=items[i : i + 100])
        report["params_uploaded"] = len(items)

        # ------------------------------------------------------------ metrics (idempotent)
        have: set[tuple] = set()
        for key in sorted({p[0] for p in mirror["points"]}):
            have.update(_point_key(m.key, m.value, m.timestamp, m.step) for m in client.get_metric_history(run_id, key))
        todo, seen = [], set()
        for p in mirror["points"]:
            k = _point_key(*p)
            if k not in have and k not in seen:
                seen.add(k)
                todo.append(p)
        for i in range(0, len(todo), 1000):
            client.log_batch(run_id, metrics=[Metric(k, v, ts, st) for k, v, ts, st in todo[i : i + 1000]])
        report.update(metric_points_local=len(mirror["points"]), metric_points_uploaded=len(todo))

        # ------------------------------------------------------------ artifacts (skip same-size files)
        uploaded = 0
        if artifacts:
            remote = _remote_files(client, run_id)
            files = _artifact_files(run_dir, mirror)
            for f, dest in _progress(files, progress, "artifacts"):
                rpath = f"{dest}/{f.name}" if dest else f.name
                if remote.get(rpath) == f.stat().st_size:
                    continue
                client.log_artifact(run_id, str(f), dest)
                uploaded += 1
        report["artifact_files_uploaded"] = uploaded

        # ------------------------------------------------------------ registration
        report["registered"] = _register(client, run_id, uri, mirror, register, run_dir)

        # ------------------------------------------------------------ close
        stopped = (mirror["summary"] or {}).get("stopped")
        if stopped is not None:
            client.set_terminated(run_id, "FINISHED" if stopped in ("completed", "max_wall_time") else "KILLED")
        report["run_status"] = client.get_run(run_id).info.status
        report["synced_at"] = time.time()
        _record(run_dir, {"last": report})
    return report


def _register(client, run_id: str, uri: str, mirror: dict[str, Any], name: str | None, run_dir: Path) -> dict[str, Any] | None:
    from .registry import register_run

    req = registration_request(mirror, name)
    if req is None:
        return None
    done = _already_registered(mirror, uri)
    if done is not None and (name is None or done.get("name") == req["name"]):
        return {**done, "already": True}
    for info in (req.get("best"), req.get("final")):
        if info and not (run_dir / info["artifact_path"]).is_dir():
            raise SyncError(f"{run_dir / info['artifact_path']}: policy folder missing; cannot register {req['name']}")
    out = register_run(run_id, req["name"], req.get("best"), req.get("final"), uri=uri,
                       champion_alias=req.get("champion_alias"), protocol=req.get("protocol"))
    _record(run_dir, {"registered": {uri: out}})
    return out


def _record(run_dir: Path, update: dict[str, Any]) -> None:
    path = run_dir / "tracking" / SYNC_FILE
    cur = _read_json(path, {})
    for k, v in update.items():
        if isinstance(v, dict) and isinstance(cur.get(k), dict) and k != "last":
            cur[k].update(v)
        else:
            cur[k] = v
    tmp = path.with_name(f".{SYNC_FILE}.tmp")
    tmp.write_text(json.dumps(cur, indent=1, default=str))
    tmp.replace(path)


def _progress(items: list, on: bool, desc: str) -> Iterable:
    if not on or not items:
        return items
    from tqdm import tqdm

    return tqdm(items, desc=desc, unit="file")


# ============================================================================ CLI
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m torchrl_bldg.tracking.sync", description=__doc__.split("\n\n")[0],
                                 epilog=__doc__.split("\n\n", 2)[2], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run_dir", help="the run folder a recipe wrote (holds tracking/metrics.jsonl)")
    ap.add_argument("--tracking-uri", default=None, help="store to sync into (default: the URI the run used, else $MLFLOW_TRACKING_URI / the project's mlruns/mlflow.db)")
    ap.add_argument("--register", default=None, metavar="NAME", help="registered model name (default: the run's tracking.register_name)")
    ap.add_argument("--create-store", action="store_true", help="create the SQLite store if it does not exist (default: refuse)")
    ap.add_argument("--no-artifacts", action="store_true", help="upload params/tags/metrics only")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    a = ap.parse_args(argv)
    import os

    os.environ.setdefault("MLFLOW_HTTP_REQUEST_MAX_RETRIES", "2")  # a dead server: an error in seconds, not minutes
    os.environ.setdefault("MLFLOW_HTTP_REQUEST_TIMEOUT", "30")
    try:
        rep = sync_run(a.run_dir, a.tracking_uri, a.register, a.create_store, not a.no_artifacts, progress=not a.no_progress)
    except (StoreError, SyncError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(rep, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
