"""The MLflow store (PROBLEM.md §8, issue 11 items 7, 8, 16): created and migrated exactly once under
a file lock (concurrent first use), half-migrated stores detected and repaired, one rule for
where the default store is (readers never create one), and the experiment-kind tag."""

from __future__ import annotations

import json
import os
import shutil
import sqlite3
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from torchrl_bldg.tracking import TrackingRun
from torchrl_bldg.tracking import store as st

ROOT = Path(__file__).resolve().parents[1]
#: the last schema revision before a migration that rebuilds ``model_versions`` in SQLite batch
#: mode (1b5f0d9ad7c1, add workspace columns): an interruption there leaves ``_alembic_tmp_model_versions``
REV_BEFORE_BATCH = "c8d9e0f1a2b3"


def sqlite_uri(folder: Path) -> str:
    return f"sqlite:///{folder / 'mlruns' / 'mlflow.db'}"


@pytest.fixture(scope="session")
def template_store(tmp_path_factory) -> Path:
    """A fully migrated store file, created once (tests copy it: migrating costs seconds)."""
    d = tmp_path_factory.mktemp("template")
    st.ensure_store(sqlite_uri(d))
    return d / "mlruns" / "mlflow.db"


def copy_store(template: Path, folder: Path) -> str:
    (folder / "mlruns").mkdir(parents=True, exist_ok=True)
    shutil.copy2(template, folder / "mlruns" / "mlflow.db")
    return sqlite_uri(folder)


# ============================================================================ item 7: concurrent first use
_WORKER = textwrap.dedent(
    """
    import json, sys, warnings
    from torchrl_bldg.tracking import TrackingRun
    uri, local, i = sys.argv[1], sys.argv[2], int(sys.argv[3])
    with warnings.catch_warnings(record=True) as w:
        warnings.simplefilter("always")
        run = TrackingRun("concurrent", local, run_name=f"w{i}", uri=uri, retry_interval_s=3600)
        online_at_start = run.online
        for s in range(3):
            run.log_metrics({"val/cost": 10.0 * i + s}, step=100 * s)
        run.finish()
    print(json.dumps({"i": i, "online_at_start": online_at_start, "online": run.online, "run_id": run.run_id,
                      "reason": run.offline_reason,
                      "warnings": [str(x.message) for x in w if "MLflow tracking" in str(x.message)]}))
    """
)


def test_concurrent_first_runs_on_a_fresh_store_all_stay_online(tmp_path):
    """N processes start at once on a store that does not exist yet (MLflow alone races in its
    schema migration: `_alembic_tmp_… already exists` / `duplicate column`, runs go offline)."""
    from mlflow.tracking import MlflowClient

    n, uri = 4, sqlite_uri(tmp_path)
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    env.pop("MLFLOW_TRACKING_URI", None)
    procs = [
        subprocess.Popen(
            [sys.executable, "-c", _WORKER, uri, str(tmp_path / f"local{i}"), str(i)],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
            env=env,
        )
        for i in range(n)
    ]
    outs = []
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-2000:]
        outs.append(json.loads(out.strip().splitlines()[-1]))
    for o in outs:
        assert o["online_at_start"] and o["online"], (o["reason"], o["warnings"])
        assert not o["warnings"], o["warnings"]
    c = MlflowClient(tracking_uri=uri)
    exp = c.get_experiment_by_name("concurrent")
    runs = c.search_runs([exp.experiment_id])
    assert sorted(r.info.run_name for r in runs) == [f"w{i}" for i in range(n)]
    for o in outs:
        hist = c.get_metric_history(o["run_id"], "val/cost")
        assert [(m.step, m.value) for m in hist] == [(100 * s, 10.0 * o["i"] + s) for s in range(3)]
    assert st.inspect_store(tmp_path / "mlruns" / "mlflow.db")["state"] == "ok"
    assert exp.tags[st.EXPERIMENT_KIND_TAG] == st.EXPERIMENT_KIND_MODEL_TRAINING


# ============================================================================ item 7: half-migrated stores
def _half_migrated_store(folder: Path) -> str:
    """A store whose migration stopped inside a SQLite batch rebuild of ``model_versions``
    (MLflow's real migrations up to REV_BEFORE_BATCH, then the batch's temporary copy)."""
    from alembic import command
    from mlflow.store.db.utils import _get_alembic_config, create_sqlalchemy_engine
    from mlflow.store.tracking.dbmodels.initial_models import Base as InitialBase

    uri = sqlite_uri(folder)
    (folder / "mlruns").mkdir(parents=True)
    engine = create_sqlalchemy_engine(uri)
    InitialBase.metadata.create_all(engine)
    cfg = _get_alembic_config(uri)
    with engine.begin() as conn:
        cfg.attributes["connection"] = conn
        command.upgrade(cfg, REV_BEFORE_BATCH)
    engine.dispose()
    _add_leftover(folder / "mlruns" / "mlflow.db")
    return uri


def _add_leftover(db: Path, table: str = "model_versions") -> None:
    con = sqlite3.connect(db)
    con.execute(f"CREATE TABLE _alembic_tmp_{table} AS SELECT * FROM {table} WHERE 0")
    con.commit()
    con.close()


def test_half_migrated_store_is_detected_and_repaired(tmp_path, template_store, capsys):
    """A racing process's batch migration left its temporary table behind (store at head)."""
    uri = copy_store(template_store, tmp_path)
    db = tmp_path / "mlruns" / "mlflow.db"
    _add_leftover(db)
    info = st.inspect_store(db)
    assert info["state"] == "half_migrated" and info["tmp_tables"] == ["_alembic_tmp_model_versions"]
    for fn in (st.ensure_store, st.check_store_exists):
        with pytest.raises(
            st.StoreError, match=r"half-migrated.*_alembic_tmp_model_versions.*tracking\.store_cli repair"
        ):
            fn(uri)
    # a run never raises: it goes offline and the warning says how to repair
    with pytest.warns(UserWarning, match=r"half-migrated.*python -m torchrl_bldg\.tracking\.store_cli repair"):
        run = TrackingRun("t-exp", tmp_path / "local", uri=uri, retry_interval_s=3600)
    assert not run.online
    run.finish()
    assert json.loads((tmp_path / "local" / "tracking_status.json").read_text())["offline_reason"].startswith(
        "StoreError"
    )

    assert st.main(["repair", uri]) == 0
    rep = json.loads(capsys.readouterr().out)
    assert rep["state_before"] == "half_migrated" and rep["dropped"] == ["_alembic_tmp_model_versions"]
    assert Path(rep["backup"]).is_file() and st.inspect_store(rep["backup"])["state"] == "half_migrated"
    after = st.inspect_store(db)
    assert after["state"] == "ok" and not after["tmp_tables"]
    with TrackingRun("t-exp", tmp_path / "local2", uri=uri) as run:
        assert run.online
        run.log_metrics({"m": 1.0}, step=1)


@pytest.mark.slow
def test_interrupted_migration_is_finished_by_repair(tmp_path):
    """MLflow's real migrations stopped inside the SQLite batch rebuild of ``model_versions``
    (revision behind head, tables missing, the batch's temporary copy left): repair drops the
    copy and finishes the migration."""
    uri = _half_migrated_store(tmp_path)
    db = tmp_path / "mlruns" / "mlflow.db"
    info = st.inspect_store(db)
    assert info["state"] == "half_migrated" and info["revision"] == REV_BEFORE_BATCH and info["missing_tables"]
    with pytest.raises(st.StoreError, match=r"half-migrated.*repair"):
        st.ensure_store(uri)
    rep = st.repair_store(uri)
    assert rep["dropped"] == ["_alembic_tmp_model_versions"]
    after = st.inspect_store(db)
    assert after["state"] == "ok" and after["revision"] == after["head"]
    with TrackingRun("t-exp", tmp_path / "local", uri=uri) as run:
        assert run.online


def test_repair_refuses_when_a_temporary_table_has_no_original(tmp_path, template_store):
    uri = copy_store(template_store, tmp_path)
    db = tmp_path / "mlruns" / "mlflow.db"
    con = sqlite3.connect(db)
    con.execute("CREATE TABLE _alembic_tmp_webhooks AS SELECT * FROM webhooks WHERE 0")
    con.execute("DROP TABLE webhooks")  # the batch dropped the original, the rename never happened
    con.commit()
    con.close()
    with pytest.raises(st.StoreError, match="half-migrated"):
        st.check_store_exists(uri)
    before = db.read_bytes()
    with pytest.raises(st.StoreError, match=r"_alembic_tmp_webhooks.*no original table.*not dropping"):
        st.repair_store(uri)
    assert db.read_bytes() == before


def test_outdated_and_foreign_databases_get_clear_errors(tmp_path, template_store):
    uri = copy_store(template_store, tmp_path / "old")
    con = sqlite3.connect(tmp_path / "old" / "mlruns" / "mlflow.db")
    con.execute("UPDATE alembic_version SET version_num = ?", (REV_BEFORE_BATCH,))
    con.commit()
    con.close()
    with pytest.raises(st.StoreError, match=r"schema revision c8d9e0f1a2b3.*mlflow db upgrade"):
        st.check_store_exists(uri)
    other = tmp_path / "other.db"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE t (x)")
    con.commit()
    con.close()
    with pytest.raises(st.StoreError, match="not an MLflow store"):
        st.ensure_store(f"sqlite:///{other}")


# ============================================================================ item 8: where the store is
def test_default_store_resolves_to_the_project_root_and_readers_never_create_it(tmp_path, monkeypatch, template_store):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    proj = tmp_path / "proj"
    deeper = proj / "analysis" / "notebooks"
    deeper.mkdir(parents=True)
    (proj / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    db = proj / "mlruns" / "mlflow.db"
    monkeypatch.chdir(deeper)
    assert st.resolve_store_uri() == f"sqlite:///{db}"
    with pytest.raises(st.StoreError, match=rf"no MLflow store at {db}.*MLFLOW_TRACKING_URI"):
        st.check_store_exists()
    assert not db.exists() and not (deeper / "mlruns").exists()
    assert st.main(["check"]) == 2

    copy_store(template_store, proj)  # the project's store (as a training run would have made it)
    assert st.check_store_exists() == f"sqlite:///{db}"
    with TrackingRun("t-exp", deeper / "local") as run:  # a writer started from a sub-folder
        assert run.uri == f"sqlite:///{db}" and run.online
        run.log_metrics({"m": 1.0}, step=1)
    assert not (deeper / "mlruns").exists()
    # an explicit relative SQLite path keeps MLflow's meaning (the working directory), made absolute
    assert st.resolve_store_uri("sqlite:///x/m.db") == f"sqlite:///{deeper / 'x' / 'm.db'}"
    # outside any project: this package's checkout (editable install), else the working directory
    outside = tmp_path / "outside"
    outside.mkdir()
    monkeypatch.chdir(outside)
    expect = ROOT if (ROOT / "pyproject.toml").is_file() else outside
    assert st.project_root() == expect


def test_load_policy_from_another_directory_finds_the_project_store(tmp_path, monkeypatch, template_store):
    from torchrl_bldg.modules import PolicyMLP
    from torchrl_bldg.tracking import load_policy, register_policy, save_policy

    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    proj = tmp_path / "proj"
    deeper = proj / "analysis"
    deeper.mkdir(parents=True)
    (proj / "pyproject.toml").write_text("[project]\nname = 'x'\n")
    uri = copy_store(template_store, proj)
    pol = PolicyMLP(hidden=(8,), seed=3)
    with TrackingRun("t-exp", tmp_path / "local", uri=uri) as run:
        run.log_artifact(save_policy(pol, tmp_path / "pol"), "policy")
    register_policy(run.run_id, "where-test", alias="champion", uri=uri)
    monkeypatch.chdir(deeper)
    loaded = load_policy("models:/where-test@champion")
    assert all((a == b).all() for a, b in zip(pol.state_dict().values(), loaded.state_dict().values()))
    assert not (deeper / "mlruns").exists()
    monkeypatch.chdir(tmp_path)  # no project here, and the checkout's store has no such model
    (tmp_path / "pyproject.toml").write_text("[project]\nname = 'y'\n")
    with pytest.raises(st.StoreError, match=rf"no MLflow store at {tmp_path / 'mlruns' / 'mlflow.db'}"):
        load_policy("models:/where-test@champion")
    assert not (tmp_path / "mlruns").exists()


# ============================================================================ item 16: experiment kind
def test_experiments_carry_the_model_training_kind(tmp_path, template_store):
    from mlflow.tracking import MlflowClient

    uri = copy_store(template_store, tmp_path)
    with TrackingRun("kind-new", tmp_path / "a", uri=uri):
        pass
    c = MlflowClient(tracking_uri=uri)
    assert c.get_experiment_by_name("kind-new").tags[st.EXPERIMENT_KIND_TAG] == "custom_model_development"
    old = c.create_experiment("kind-old")  # made before this change: tagged when next used
    assert st.EXPERIMENT_KIND_TAG not in c.get_experiment(old).tags
    with TrackingRun("kind-old", tmp_path / "b", uri=uri):
        pass
    assert c.get_experiment(old).tags[st.EXPERIMENT_KIND_TAG] == "custom_model_development"
    mine = c.create_experiment("kind-user", tags={st.EXPERIMENT_KIND_TAG: "genai_development"})
    with TrackingRun("kind-user", tmp_path / "c", uri=uri):
        pass
    assert c.get_experiment(mine).tags[st.EXPERIMENT_KIND_TAG] == "genai_development"  # a user's choice stays


def test_experiment_kind_value_is_the_installed_uis_model_training_kind():
    """The UI maps its "Model training" workflow to ExperimentKind.CUSTOM_MODEL_DEVELOPMENT;
    check the value against the installed MLflow's UI bundle (fails if MLflow renames it)."""
    import mlflow

    js = Path(mlflow.__file__).parent / "server" / "js" / "build" / "static" / "js"
    bundles = sorted(js.glob("main.*.js"))
    assert bundles, f"no MLflow UI bundle under {js}"
    text = bundles[0].read_text(errors="replace")
    assert f'CUSTOM_MODEL_DEVELOPMENT="{st.EXPERIMENT_KIND_MODEL_TRAINING}"' in text
    assert 'defaultMessage:"Model training"' in text


@pytest.mark.slow
@pytest.mark.skipif(
    shutil.which("chromium") is None,
    reason="headless Chromium not installed (apt-get install chromium); see docs/MLFLOW_UI.md",
)
def test_mlflow_ui_link_opens_the_runs_in_the_model_training_view(tmp_path, template_store):
    """What a user sees: a real `mlflow server` on loopback, the page rendered by headless
    Chromium. The run's ``ui_url`` (tracking_status.json) must show the runs table with the
    run, not the GenAI layout ("Evaluation runs", "Send your first trace")."""
    import socket
    import time
    import urllib.request

    uri = copy_store(template_store, tmp_path)
    with TrackingRun("bldg-ui", tmp_path / "local", run_name="ui-run-7", uri=uri) as run:
        for g in range(3):
            run.log_metrics({"val/cost": 10.0 - g}, step=1000 * g)
    status = json.loads((tmp_path / "local" / "tracking_status.json").read_text())
    assert status["ui_url"].endswith(f"/#/experiments/{run.experiment_id}/runs?workflowType=machine_learning")
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    server = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "mlflow",
            "server",
            "--backend-store-uri",
            uri,
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--workers",
            "1",
        ],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        base = f"http://127.0.0.1:{port}"
        deadline = time.time() + 300
        while True:
            try:
                if urllib.request.urlopen(f"{base}/health", timeout=10).status == 200:
                    break
            except OSError:
                pass
            assert time.time() < deadline and server.poll() is None, "mlflow server did not come up"
            time.sleep(2)
        url = status["ui_url"].replace("http://127.0.0.1:5000", base)
        dom = subprocess.run(
            [
                "chromium",
                "--headless",
                "--no-sandbox",
                "--disable-gpu",
                "--virtual-time-budget=20000",
                "--window-size=1400,900",
                "--dump-dom",
                url,
            ],
            capture_output=True,
            text=True,
            timeout=300,
        ).stdout
        assert "ui-run-7" in dom and "matching run" in dom, dom[-2000:]
        assert "Evaluation runs" not in dom and "Send your first trace" not in dom
    finally:
        server.terminate()
        server.wait(timeout=60)
