"""Where the MLflow store is, and creating / checking / repairing it (SPEC §8).

**Resolution — one rule** (:func:`resolve_store_uri`, used by every run, loader and sync):

1. an explicit URI (function argument, ``tracking.tracking_uri`` in a recipe config,
   ``--tracking-uri``), else ``$MLFLOW_TRACKING_URI``;
2. else the default ``sqlite:///mlruns/mlflow.db`` **relative to the project root**: the
   nearest directory at or above the working directory that holds ``mlruns/mlflow.db`` or a
   ``pyproject.toml``; outside any project, the source checkout this package is installed from
   (editable install); else the working directory.

A relative SQLite path given explicitly (``sqlite:///my.db``) is relative to the working
directory, as in MLflow; the resolved URI is always absolute, so error messages name the file.

**Writers and readers.** Training runs are writers: :func:`ensure_store` creates and migrates a
SQLite store exactly once, under a file lock (``<db>.lock``), so that several processes starting
at once on a fresh store do not race in MLflow's schema migration. Readers (``load_policy``,
evaluation, :mod:`.sync`) call :func:`check_store_exists`, which raises :class:`StoreError`
naming the resolved path instead of creating an empty store.

**Half-migrated stores** (an interrupted or raced migration: leftover ``_alembic_tmp_*`` tables,
or a schema revision behind the installed MLflow's with tables missing) are detected and
reported with the repair command ``python -m torchrl_bldg.tracking.store_cli repair <uri>``
(:func:`repair_store`: backs the file up, drops leftover temporary tables whose original table
still exists, then finishes MLflow's migration under the lock).

**Experiment kind.** :func:`get_or_create_experiment` tags experiments with
``mlflow.experimentKind = custom_model_development`` (the kind of the MLflow UI's "Model
training" workflow). MLflow 3.18's UI itself chooses the layout from its GenAI / Model training
toggle, so :func:`experiment_ui_url` gives the link that opens the runs and learning curves
(``…/#/experiments/<id>/runs?workflowType=machine_learning``); see docs/MLFLOW_UI.md.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sqlite3
import sys
import time
from pathlib import Path

DEFAULT_TRACKING_URI = "sqlite:///mlruns/mlflow.db"
#: MLflow's experiment-kind tag and the value of the UI's "Model training" workflow
#: (``ExperimentKind.CUSTOM_MODEL_DEVELOPMENT`` in mlflow/server/js; 3.18)
EXPERIMENT_KIND_TAG = "mlflow.experimentKind"
EXPERIMENT_KIND_MODEL_TRAINING = "custom_model_development"
LOCK_TIMEOUT_S = 900.0
_PACKAGE_ROOT = Path(__file__).resolve().parents[2]
_READY: set[str] = set()  # store URIs verified/migrated by this process


class StoreError(RuntimeError):
    """The MLflow store is missing, empty, half-migrated or of another schema version."""


# ============================================================================ resolution
def project_root(start: str | Path | None = None) -> Path:
    """The folder the default store lives in (see the module docstring)."""
    here = Path(start or os.getcwd()).resolve()
    for d in (here, *here.parents):
        if (d / "mlruns" / "mlflow.db").is_file() or (d / "pyproject.toml").is_file():
            return d
    if (_PACKAGE_ROOT / "pyproject.toml").is_file() and (_PACKAGE_ROOT / "torchrl_bldg").is_dir():
        return _PACKAGE_ROOT
    return here


def resolve_store_uri(uri: str | None = None) -> str:
    """The effective tracking URI: explicit, else ``$MLFLOW_TRACKING_URI``, else the default
    store under :func:`project_root`. SQLite paths come back absolute."""
    u = uri or os.environ.get("MLFLOW_TRACKING_URI") or DEFAULT_TRACKING_URI
    if u == DEFAULT_TRACKING_URI:
        return f"sqlite:///{project_root() / 'mlruns' / 'mlflow.db'}"
    path = sqlite_path(u)
    if path is not None and not path.is_absolute():
        return f"sqlite:///{path.resolve()}"
    return u


def sqlite_path(uri: str) -> Path | None:
    """The database file of a ``sqlite:///`` URI (None for other schemes / in-memory)."""
    if not uri.startswith("sqlite:///"):
        return None
    p = uri[len("sqlite:///") :].split("?", 1)[0]
    return None if p in ("", ":memory:") else Path(p)


def default_artifact_location(uri: str, experiment: str) -> str | None:
    """New experiments of a SQLite store keep artifacts beside the database:
    ``<db folder>/artifacts/<experiment>`` (None: the server's default)."""
    db = sqlite_path(uri)
    return None if db is None else (db.parent / "artifacts" / experiment).resolve().as_uri()


# ============================================================================ inspection
def _head_revision() -> str:
    from mlflow.store.db.utils import _get_latest_schema_revision

    return _get_latest_schema_revision()


def inspect_store(path: str | Path) -> dict:
    """``{"exists", "tables", "tmp_tables", "revision", "head", "state"}`` of a SQLite store file;
    state is ``missing | empty | ok | half_migrated | old_schema | not_mlflow``."""
    path = Path(path)
    info: dict = {"path": str(path), "exists": path.is_file(), "tables": [], "tmp_tables": [], "revision": None, "head": None}
    if not info["exists"]:
        info["state"] = "missing"
        return info
    con = sqlite3.connect(f"file:{path}?mode=ro", uri=True, timeout=60)
    try:
        tables = sorted(r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'"))
        rev = None
        if "alembic_version" in tables:
            row = con.execute("SELECT version_num FROM alembic_version").fetchone()
            rev = row[0] if row else None
    except sqlite3.DatabaseError as e:
        raise StoreError(f"{path}: not a readable SQLite database ({e}); point the tracking URI at the right store") from e
    finally:
        con.close()
    info.update(tables=tables, tmp_tables=[t for t in tables if t.startswith("_alembic_tmp_")], revision=rev)
    if not tables:
        info["state"] = "empty"
        return info
    if "experiments" not in tables and rev is None:
        info["state"] = "not_mlflow"
        return info
    info["head"] = _head_revision()
    from mlflow.store.db import utils as db_utils  # importing it registers every ORM table in Base.metadata

    missing = sorted(set(db_utils.Base.metadata.tables) - set(tables))
    info["missing_tables"] = missing
    if info["tmp_tables"] or (rev != info["head"] and missing):
        info["state"] = "half_migrated"
    elif rev != info["head"]:
        info["state"] = "old_schema"
    else:
        info["state"] = "ok"
    return info


def _repair_hint(uri: str) -> str:
    return f"repair it with `python -m torchrl_bldg.tracking.store_cli repair {uri}` (backs the file up first)"


def _raise_for_state(info: dict, uri: str) -> None:
    state, path = info["state"], info["path"]
    if state == "half_migrated":
        what = f"leftover tables {info['tmp_tables']}" if info["tmp_tables"] else f"schema revision {info['revision']} (MLflow needs {info['head']}) with tables missing"
        raise StoreError(
            f"MLflow store {path} is half-migrated ({what}): an earlier schema migration was interrupted "
            f"or raced with another process; {_repair_hint(uri)}, or move the file aside to start a fresh store"
        )
    if state == "old_schema":
        raise StoreError(
            f"MLflow store {path} has schema revision {info['revision']}, the installed MLflow needs {info['head']}: "
            f"back the file up, then run `mlflow db upgrade {uri}`"
        )
    if state == "not_mlflow":
        raise StoreError(f"{path} is a SQLite database but not an MLflow store (tables {info['tables'][:5]}…); point the tracking URI at the right store")


# ============================================================================ writers / readers
def _lock(db: Path):
    from filelock import FileLock

    return FileLock(str(db) + ".lock", timeout=LOCK_TIMEOUT_S)


def _init_sqlite(uri: str) -> None:
    """Create the tables / run MLflow's migrations (caller holds the lock)."""
    from mlflow.store.model_registry.sqlalchemy_store import SqlAlchemyStore as RegistryStore
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore as TrackingStore

    db = sqlite_path(uri)
    TrackingStore(uri, (db.parent / "artifacts").resolve().as_uri())  # creates + migrates when empty
    RegistryStore(uri)


def ensure_store(uri: str | None = None) -> str:
    """Writers: make sure the store exists and is fully migrated; returns the resolved URI.

    SQLite: created and migrated exactly once, under ``<db>.lock`` (concurrent first use is
    safe); a half-migrated or outdated store raises :class:`StoreError` with the repair
    command. Other schemes (http(s) servers, databases) are passed through unchanged.
    """
    u = resolve_store_uri(uri)
    db = sqlite_path(u)
    if db is None or u in _READY:
        return u
    db.parent.mkdir(parents=True, exist_ok=True)
    with _lock(db):
        info = inspect_store(db)
        if info["state"] in ("missing", "empty"):
            try:
                _init_sqlite(u)
            except Exception as e:
                after = inspect_store(db)
                if after["state"] != "ok":
                    raise StoreError(f"creating the MLflow store {db} failed ({type(e).__name__}: {str(e).splitlines()[0][:200]}); state now {after['state']}; {_repair_hint(u)}") from e
                raise
            info = inspect_store(db)
        _raise_for_state(info, u)
    _READY.add(u)
    return u


def check_store_exists(uri: str | None = None) -> str:
    """Readers: the resolved URI of an existing, usable store; never creates one.

    Raises :class:`StoreError` naming the resolved path (and how to point at the right
    store) when a SQLite store is missing, empty, half-migrated or outdated. A ``file:`` or
    plain-path store must be an existing folder. Other schemes are passed through.
    """
    u = resolve_store_uri(uri)
    db = sqlite_path(u)
    how = ("pass tracking_uri=… / --tracking-uri, set MLFLOW_TRACKING_URI=sqlite:////abs/path/mlflow.db, "
           "or run from the project folder whose mlruns/mlflow.db holds your runs (a writer — a training run, "
           "`python -m torchrl_bldg.tracking.store_cli init`, sync --create-store — creates a new store)")
    if db is None:
        if u.startswith("file:") or "://" not in u:
            folder = Path(u[len("file://") :] if u.startswith("file://") else u)
            if not folder.is_dir():
                raise StoreError(f"MLflow store folder {folder} does not exist; {how}")
        return u
    if u in _READY:
        return u
    info = inspect_store(db)
    if info["state"] == "missing":
        src = "the default store of project root " + str(project_root()) if not (os.environ.get("MLFLOW_TRACKING_URI")) else "$MLFLOW_TRACKING_URI"
        raise StoreError(f"no MLflow store at {db} (resolved from {src if uri is None else 'the given URI'}); {how}")
    if info["state"] == "empty":
        raise StoreError(f"MLflow store {db} is an empty database (no MLflow tables; perhaps created by accident); delete it and {how}")
    _raise_for_state(info, u)
    _READY.add(u)
    return u


def repair_store(uri: str | None = None) -> dict:
    """Repair a half-migrated SQLite store under the lock: back the file up, drop leftover
    ``_alembic_tmp_<table>`` tables whose ``<table>`` still exists (the interrupted batch
    migration is then redone), and finish MLflow's migration. Returns what was done.

    Refuses (``StoreError``) when a temporary table's original is gone (its rows may exist only
    in the temporary table): restore the backup or finish that rename by hand.
    """
    u = resolve_store_uri(uri)
    db = sqlite_path(u)
    if db is None:
        raise StoreError(f"{u}: only SQLite stores can be repaired here (use `mlflow db upgrade` for a database server)")
    with _lock(db):
        info = inspect_store(db)
        if info["state"] in ("missing", "empty", "not_mlflow"):
            raise StoreError(f"{db}: nothing to repair (state {info['state']})")
        if info["state"] == "ok":
            _READY.add(u)
            return {"path": str(db), "state_before": "ok", "dropped": [], "backup": None, "revision": info["revision"]}
        orphans = [t for t in info["tmp_tables"] if t[len("_alembic_tmp_") :] not in info["tables"]]
        if orphans:
            raise StoreError(f"{db}: temporary tables {orphans} have no original table (their rows may exist only there); "
                             "restore a backup or rename them by hand — not dropping anything")
        backup = db.with_name(f"{db.name}.bak-{time.strftime('%Y%m%d-%H%M%S')}")
        shutil.copy2(db, backup)
        con = sqlite3.connect(db, timeout=60)
        try:
            for t in info["tmp_tables"]:
                con.execute(f'DROP TABLE "{t}"')
            con.commit()
        finally:
            con.close()
        from mlflow.store.db.utils import _initialize_tables, _upgrade_db, create_sqlalchemy_engine

        engine = create_sqlalchemy_engine(u)
        try:
            if info["missing_tables"]:
                _initialize_tables(engine)  # MLflow's own resume path: initial tables, then upgrade to head
            else:
                _upgrade_db(engine)
        except Exception as e:
            raise StoreError(f"{db}: finishing the migration failed ({type(e).__name__}: {str(e).splitlines()[0][:200]}); "
                             f"the file before repair is {backup}; move the store aside to start a fresh one") from e
        finally:
            engine.dispose()
        after = inspect_store(db)
        if after["state"] != "ok":
            raise StoreError(f"{db}: still {after['state']} after repair (backup: {backup})")
    _READY.add(u)
    return {"path": str(db), "state_before": info["state"], "dropped": info["tmp_tables"], "backup": str(backup), "revision": after["revision"]}


# ============================================================================ experiments
def get_or_create_experiment(client, name: str, uri: str | None = None) -> str:
    """Experiment id of ``name`` (created with artifacts beside a SQLite store), tagged
    ``mlflow.experimentKind = custom_model_development`` unless it already has a kind.
    Safe when several processes create the same experiment at once."""
    exp = client.get_experiment_by_name(name)
    if exp is None:
        art = default_artifact_location(uri, name) if uri else None
        try:
            return client.create_experiment(name, artifact_location=art, tags={EXPERIMENT_KIND_TAG: EXPERIMENT_KIND_MODEL_TRAINING})
        except Exception:
            exp = client.get_experiment_by_name(name)  # created by a concurrent process
            if exp is None:
                raise
    if EXPERIMENT_KIND_TAG not in (exp.tags or {}):
        client.set_experiment_tag(exp.experiment_id, EXPERIMENT_KIND_TAG, EXPERIMENT_KIND_MODEL_TRAINING)
    return exp.experiment_id


def experiment_ui_url(uri: str, experiment_id: str | None) -> str | None:
    """Link to an experiment's runs in the MLflow UI's "Model training" view.

    MLflow 3.18's UI picks its layout from the GenAI / Model training toggle (URL parameter
    ``workflowType``, else the browser's last choice, default GenAI), not from the experiment's
    kind tag, so the link carries ``workflowType=machine_learning``. For a SQLite store the
    server is the one ``mlflow ui --backend-store-uri <uri>`` starts (``http://127.0.0.1:5000``).
    """
    if experiment_id is None:
        return None
    base = uri.rstrip("/") if uri.startswith(("http://", "https://")) else "http://127.0.0.1:5000"
    return f"{base}/#/experiments/{experiment_id}/runs?workflowType=machine_learning"


# ============================================================================ CLI
def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m torchrl_bldg.tracking.store_cli",
        description="Resolve, check, create or repair the MLflow store (see the module docstring for the resolution rule).",
    )
    ap.add_argument("action", choices=["where", "check", "init", "repair"],
                    help="where: print the resolved URI; check: verify it exists and is usable (never creates); "
                         "init: create/migrate it under the lock; repair: fix a half-migrated SQLite store")
    ap.add_argument("uri", nargs="?", default=None, help="tracking URI (default: $MLFLOW_TRACKING_URI or the project's mlruns/mlflow.db)")
    a = ap.parse_args(argv)
    try:
        if a.action == "where":
            out = {"uri": resolve_store_uri(a.uri)}
        elif a.action == "check":
            out = {"uri": check_store_exists(a.uri), "state": "ok"}
        elif a.action == "init":
            out = {"uri": ensure_store(a.uri), "state": "ok"}
        else:
            out = repair_store(a.uri)
    except StoreError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(json.dumps(out))
    return 0

