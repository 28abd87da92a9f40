"""Where the MLflow store is; creating, checking and repairing it (PROBLEM.md §8).

:func:`resolve_store_uri`: an explicit URI, else ``$MLFLOW_TRACKING_URI``, else ``mlruns/mlflow.db`` in the project
root (the nearest folder up with ``mlruns/mlflow.db`` or ``pyproject.toml``; else this checkout, else the working
directory), absolute. Writers (:func:`ensure_store`) create a SQLite store once, under ``<db>.lock``; readers
(:func:`check_store_exists`) never do. Half-migrated or outdated stores are refused with the command that repairs
them (:func:`repair_store`: backup, drop leftover ``_alembic_tmp_*`` tables, ``mlflow db upgrade``), a dead server
in one line. Experiments carry ``mlflow.experimentKind = custom_model_development`` ("Model training" in the UI).
"""

from __future__ import annotations

import argparse
import contextlib
import importlib.resources
import json
import os
import shutil
import sqlite3
import subprocess
import sys
import time
import urllib.error
import urllib.request
from pathlib import Path

from filelock import FileLock

DEFAULT_TRACKING_URI = "sqlite:///mlruns/mlflow.db"
EXPERIMENT_KIND_TAG, EXPERIMENT_KIND_MODEL_TRAINING = "mlflow.experimentKind", "custom_model_development"
LOCK_TIMEOUT_S = 900.0
_PACKAGE_ROOT = Path(__file__).resolve().parents[2]
_READY: set[str] = set()  # SQLite stores this process checked
_HOW = (
    "pass tracking_uri=… / --tracking-uri, set MLFLOW_TRACKING_URI=sqlite:////abs/path/mlflow.db, or run from the "
    "project whose mlruns/mlflow.db holds your runs (writers — training, `python -m torchrl_bldg.tracking.store_cli "
    "init`, sync --create-store — create a new store)"
)


class StoreError(RuntimeError, ValueError):
    """The MLflow store is missing, empty, half-migrated, of another schema version or unreachable."""


def resolve_tracking_uri(uri: str | None = None) -> str:
    """The configured URI: ``uri``, else ``$MLFLOW_TRACKING_URI``, else :data:`DEFAULT_TRACKING_URI` (relative)."""
    return uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI


def project_root(start: str | Path | None = None) -> Path:
    """The folder the default store lives in (see the module docstring)."""
    here = Path(start or os.getcwd()).resolve()
    for d in (here, *here.parents):
        if (d / "mlruns" / "mlflow.db").is_file() or (d / "pyproject.toml").is_file():
            return d
    return _PACKAGE_ROOT if (_PACKAGE_ROOT / "pyproject.toml").is_file() else here


def resolve_store_uri(uri: str | None = None) -> str:
    """The effective tracking URI (:func:`resolve_tracking_uri`; the default under :func:`project_root`), absolute."""
    if (u := resolve_tracking_uri(uri)) == DEFAULT_TRACKING_URI:
        return f"sqlite:///{project_root() / 'mlruns' / 'mlflow.db'}"
    path = sqlite_path(u)
    return f"sqlite:///{path.resolve()}" if path is not None and not path.is_absolute() else u


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (None for other schemes and in-memory databases)."""
    p = uri.removeprefix("sqlite:///").split("?")[0] if uri.startswith("sqlite:///") else ""
    return None if p in ("", ":memory:") else Path(p)


def inspect_store(path: str | Path) -> dict:
    """``path``, ``exists``, ``tables``, ``tmp_tables``, ``revision``, ``head``, ``missing_tables`` and ``state``
    (``missing | empty | not_mlflow | half_migrated | old_schema | ok``) of a SQLite store."""
    info: dict = {"path": str(path), "exists": Path(path).is_file(), "tables": [], "tmp_tables": [], "revision": None}
    if not info["exists"]:
        return {**info, "state": "missing"}
    try:
        with contextlib.closing(sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=60)) as con:
            tables = sorted(r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'"))
            sql = "SELECT max(version_num) FROM alembic_version"
            rev = con.execute(sql).fetchone()[0] if "alembic_version" in tables else None
    except sqlite3.DatabaseError as e:
        raise StoreError(f"{path}: not a readable SQLite database ({e}); point the tracking URI at a store") from e
    info.update(tables=tables, tmp_tables=[t for t in tables if t.startswith("_alembic_tmp_")], revision=rev)
    if not tables or ("experiments" not in tables and rev is None):
        return {**info, "state": "not_mlflow" if tables else "empty"}
    from alembic.script import ScriptDirectory
    from mlflow.store.db import utils  # defines every table of MLflow's ORM

    head = ScriptDirectory(str(importlib.resources.files("mlflow.store") / "db_migrations")).get_current_head()
    missing = sorted(set(utils.Base.metadata.tables) - set(tables))
    half = info["tmp_tables"] or (rev != head and missing)
    state = "half_migrated" if half else "old_schema" if rev != head else "ok"
    return {**info, "head": head, "missing_tables": missing, "state": state}


def _check(info: dict, uri: str) -> None:
    """Raise the :class:`StoreError` a store in ``info["state"]`` deserves (nothing when it is ok)."""
    state, path, rev = info["state"], info["path"], info["revision"]
    repair = f"repair it with `python -m torchrl_bldg.tracking.store_cli repair {uri}` (a backup, `mlflow db upgrade`)"
    if state == "half_migrated":
        what = f"leftover tables {info['tmp_tables']}" if info["tmp_tables"] else f"revision {rev} with tables missing"
        raise StoreError(f"MLflow store {path} is half-migrated ({what}, an interrupted or raced migration); {repair}")
    if state == "old_schema":
        raise StoreError(f"MLflow store {path} has schema revision {rev}, MLflow needs {info['head']}: {repair}")
    if state == "not_mlflow":
        raise StoreError(f"{path} is a SQLite database but not an MLflow store (tables {info['tables'][:5]}…)")
    if state == "empty":
        raise StoreError(f"MLflow store {path} is an empty database (created by accident?); delete it and {_HOW}")


def _open(uri: str | None, create: bool) -> str:
    u = resolve_store_uri(uri)
    if u.startswith(("http://", "https://")):
        try:
            urllib.request.urlopen(f"{u.rstrip('/')}/health", timeout=10).close()
        except urllib.error.HTTPError:
            pass  # it answers
        except (OSError, ValueError) as e:
            how = "start it, or pass --tracking-uri / set MLFLOW_TRACKING_URI to a reachable server or sqlite:/// store"
            raise StoreError(f"tracking server {u} unreachable ({getattr(e, 'reason', e)}); {how}") from None
    elif (u.startswith("file:") or "://" not in u) and not create and not Path(u.removeprefix("file://")).is_dir():
        raise StoreError(f"MLflow store folder {u.removeprefix('file://')} does not exist; {_HOW}")
    if (db := sqlite_path(u)) is None or u in _READY:
        return u
    if create:
        db.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(f"{db}.lock", timeout=LOCK_TIMEOUT_S) if create else contextlib.nullcontext():
        if create and (info := inspect_store(db))["state"] in ("missing", "empty"):
            from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

            try:
                SqlAlchemyStore(u, (db.parent / "artifacts").resolve().as_uri())  # creates and migrates the tables
            except Exception:
                _check(inspect_store(db), u)  # cut half-way: say how to repair
                raise
        if (info := inspect_store(db))["state"] == "missing":
            env = os.environ.get("MLFLOW_TRACKING_URI")
            src = "the given URI" if uri else "$MLFLOW_TRACKING_URI" if env else f"the default of {project_root()}"
            raise StoreError(f"no MLflow store at {db} (resolved from {src}); {_HOW}")
        _check(info, u)
    _READY.add(u)
    return u


def ensure_store(uri: str | None = None) -> str:
    """Writers: the resolved URI of a usable store, a SQLite one created once under ``<db>.lock`` if missing."""
    return _open(uri, create=True)


def check_store_exists(uri: str | None = None) -> str:
    """Readers: the resolved URI of an existing, usable store; never creates one (a :class:`StoreError` says why)."""
    return _open(uri, create=False)


def repair_store(uri: str | None = None) -> dict:
    """Under the lock, back a half-migrated or outdated SQLite store up, drop leftover ``_alembic_tmp_<table>`` tables
    whose ``<table>`` exists and run ``mlflow db upgrade``; refuses (nothing dropped) if an original is gone."""
    if (db := sqlite_path(u := resolve_store_uri(uri))) is None:
        raise StoreError(f"{u}: only SQLite stores are repaired here (run `mlflow db upgrade` for a database server)")
    with FileLock(f"{db}.lock", timeout=LOCK_TIMEOUT_S):
        info = inspect_store(db)
        out = {"path": str(db), "state_before": info["state"], "dropped": info["tmp_tables"], "backup": None}
        if info["state"] in ("missing", "empty", "not_mlflow"):
            raise StoreError(f"{db}: nothing to repair (state {info['state']})")
        if orphans := [t for t in info["tmp_tables"] if t.removeprefix("_alembic_tmp_") not in info["tables"]]:
            raise StoreError(f"{db}: temporary tables {orphans} have no original table; not dropping anything")
        if info["state"] != "ok":
            out["backup"] = f"{db}.bak-{time.strftime('%Y%m%d-%H%M%S')}"
            shutil.copy2(db, out["backup"])
            with contextlib.closing(sqlite3.connect(db, timeout=60)) as con, con:  # closed, and committed
                for t in info["tmp_tables"]:
                    con.execute(f'DROP TABLE "{t}"')
            r = subprocess.run([sys.executable, "-m", "mlflow", "db", "upgrade", u], capture_output=True, text=True)
            if r.returncode or (info := inspect_store(db))["state"] != "ok":
                err = (r.stderr.strip().splitlines() or ["?"])[-1][:300]
                raise StoreError(f"{db}: `mlflow db upgrade` failed ({err}); the file before repair is {out['backup']}")
    _READY.add(u)
    return {**out, "revision": info["revision"]}


def get_or_create_experiment(client, name: str, uri: str | None = None) -> str:
    """Experiment id of ``name`` (created with its artifacts beside a SQLite store, safe against a concurrent creator),
    tagged with the "Model training" kind unless it has a kind."""
    if (exp := client.get_experiment_by_name(name)) is None:
        art = None if (db := sqlite_path(uri or "")) is None else (db.parent / "artifacts" / name).resolve().as_uri()
        try:
            return client.create_experiment(name, art, tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND_MODEL_TRAINING})
        except Exception:
            if (exp := client.get_experiment_by_name(name)) is None:
                raise
    if EXPERIMENT_KIND_TAG not in exp.tags:
        client.set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND_MODEL_TRAINING)
    return exp.experiment_id


def experiment_ui_url(uri: str, experiment_id: str | None) -> str | None:
    """The experiment's runs in the MLflow UI's "Model training" view (MLflow 3.18 picks it from ``workflowType``,
    not from the kind tag); a SQLite store's server is the one ``mlflow ui`` starts."""
    base = uri.rstrip("/") if uri.startswith(("http://", "https://")) else "http://127.0.0.1:5000"
    return None if experiment_id is None else f"{base}/#/experiments/{experiment_id}/runs?workflowType=machine_learning"


def main(argv: list[str] | None = None) -> int:
    """``python -m torchrl_bldg.tracking.store_cli {where,check,init,repair} [URI]``; prints one JSON line."""
    ap = argparse.ArgumentParser(
        "python -m torchrl_bldg.tracking.store_cli", description="Resolve, check, create or repair the store."
    )
    what = "where: the resolved URI; check: it is usable (never creates); init: create it; repair: fix a SQLite store"
    ap.add_argument("action", choices=["where", "check", "init", "repair"], help=what)
    ap.add_argument("uri", nargs="?", help="tracking URI (default: $MLFLOW_TRACKING_URI, else the project's store)")
    a = ap.parse_args(argv)
    fns = {"where": resolve_store_uri, "check": check_store_exists, "init": ensure_store, "repair": repair_store}
    try:
        out = fns[a.action](a.uri)
    except StoreError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(out if isinstance(out, dict) else {"uri": out} | ({"state": "ok"} if a.action != "where" else {})))
    return 0
