"""Offline runs sync later (PROBLEM.md §8, issue 11 item 6): a run that trained with the tracking
server unreachable is uploaded afterwards — params, tags, every metric point (idempotently),
artifacts — and registered as the run would have done (best policy, ``champion`` only when
it beats the current one, ``last``)."""

from __future__ import annotations

import json
import shutil
import socket
from pathlib import Path

import pytest
import torch
import yaml

from torchrl_bldg.modules import PolicyMLP
from torchrl_bldg.tracking import TrackingRun, load_policy, save_policy, sync
from torchrl_bldg.tracking import store as st
from torchrl_bldg.tracking.run import _remote_files


def dead_http_uri() -> str:
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"http://127.0.0.1:{port}"


@pytest.fixture(scope="session")
def template_store(tmp_path_factory) -> Path:
    d = tmp_path_factory.mktemp("template_sync")
    st.ensure_store(f"sqlite:///{d / 'mlflow.db'}")
    return d / "mlflow.db"


@pytest.fixture
def store_uri(tmp_path, template_store) -> str:
    (tmp_path / "mlruns").mkdir()
    shutil.copy2(template_store, tmp_path / "mlruns" / "mlflow.db")
    return f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"


def offline_run(run_dir: Path, costs: list[float], seed: int, register_name: str = "toy-sync") -> dict:
    """A run folder as a recipe leaves it when the server is unreachable the whole time:
    validation cost ``costs[g]`` at env step ``1000 g``, best and final policy, summary."""
    run_dir.mkdir(parents=True)
    cfg = {
        "seed": seed,
        "es": {"lr": 0.01},
        "tracking": {"experiment": "bldg-sync", "register_name": register_name, "register_alias": "champion"},
    }
    (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.warns(UserWarning, match="unavailable"):
        tr = TrackingRun(
            "bldg-sync",
            run_dir / "tracking",
            run_name=run_dir.name,
            uri=dead_http_uri(),
            retry_interval_s=3600,
            tags={"recipe": "es"},
        )
    tr.log_params(cfg)
    tr.log_artifact(run_dir / "config.yaml")
    best = {}
    policies = {}
    for g, c in enumerate(costs):
        tr.log_metrics({"val/cost": c, "pop/fitness_mean": -c}, step=1000 * g)
        policies[g] = PolicyMLP(hidden=(8,), seed=seed * 100 + g)
        if not best or c < best["val_cost"]:
            best = {"val_cost": c, "env_steps": 1000 * g, "generation": g}
            save_policy(policies[g], run_dir / "policy_best", meta={"generation": g})
    last = len(costs) - 1
    save_policy(policies[last], run_dir / "policy", meta={"generation": last})
    (run_dir / "checkpoints").mkdir()
    torch.save({"generation": last}, run_dir / "checkpoints" / f"ckpt_{last:06d}.pt")
    tr.log_artifact(run_dir / "checkpoints" / f"ckpt_{last:06d}.pt", "checkpoints")
    summary = {
        "run_dir": str(run_dir),
        "stopped": "completed",
        "env_steps": 1000 * last,
        "validation": {"cost": costs[-1]},
        "best": best,
        "val_protocol": "toy/1",
        "registered": None,
        "tracking_online": False,
    }
    (run_dir / "summary.json").write_text(json.dumps(summary))
    tr.log_artifact(run_dir / "summary.json")
    tr.finish()
    assert not tr.online
    return {"best": policies[best["generation"]], "final": policies[last], "best_cost": best["val_cost"]}


def same(a, b) -> bool:
    return all(torch.equal(x, y) for x, y in zip(a.state_dict().values(), b.state_dict().values()))


def test_offline_run_syncs_metrics_artifacts_and_registration_once(tmp_path, store_uri, capsys):
    from mlflow.tracking import MlflowClient

    run_dir = tmp_path / "outputs" / "es" / "offline-a"
    pols = offline_run(run_dir, [9.0, 7.0, 8.0], seed=1)
    assert sync.main([str(run_dir), "--tracking-uri", store_uri, "--no-progress"]) == 0
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["created_run"] and rep["metric_points_uploaded"] == 6 and rep["run_status"] == "FINISHED"

    c = MlflowClient(tracking_uri=store_uri, registry_uri=store_uri)
    run = c.get_run(rep["run_id"])
    exp = c.get_experiment(run.info.experiment_id)
    assert exp.name == "bldg-sync" and exp.tags[st.EXPERIMENT_KIND_TAG] == st.EXPERIMENT_KIND_MODEL_TRAINING
    assert run.info.run_name == "offline-a" and run.data.params["es.lr"] == "0.01" and run.data.tags["recipe"] == "es"
    assert run.data.tags["git.commit"]
    hist = c.get_metric_history(rep["run_id"], "val/cost")
    assert [(m.step, m.value) for m in hist] == [(0, 9.0), (1000, 7.0), (2000, 8.0)]
    files = set(_remote_files(c, rep["run_id"]))
    assert {
        "config.yaml",
        "summary.json",
        "policy/policy.pt",
        "policy/policy.json",
        "policy_best/policy.pt",
        "checkpoints/ckpt_000002.pt",
    } <= files

    reg = rep["registered"]
    assert reg["best_version"] != reg["final_version"]  # best (step 1000) differs from final (step 2000)
    assert same(load_policy("models:/toy-sync@champion", tracking_uri=store_uri), pols["best"])
    assert same(load_policy("models:/toy-sync@last", tracking_uri=store_uri), pols["final"])
    assert c.get_model_version_by_alias("toy-sync", "champion").tags["val_cost"] == "7"

    # twice: nothing is duplicated, nothing registered again
    assert sync.main([str(run_dir), "--tracking-uri", store_uri, "--no-progress"]) == 0
    rep2 = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep2["run_id"] == rep["run_id"] and not rep2["created_run"]
    assert rep2["metric_points_uploaded"] == 0 and rep2["artifact_files_uploaded"] == 0 and rep2["params_uploaded"] == 0
    assert rep2["registered"]["already"]
    assert len(c.get_metric_history(rep["run_id"], "val/cost")) == 3
    assert len(c.search_model_versions("name='toy-sync'")) == 2
    assert len(c.search_runs([exp.experiment_id])) == 1


def test_champion_moves_only_for_a_better_run(tmp_path, store_uri):
    from mlflow.tracking import MlflowClient

    a = offline_run(tmp_path / "a", [5.0, 6.0], seed=2)
    sync.sync_run(tmp_path / "a", store_uri)
    b = offline_run(tmp_path / "b", [8.0, 9.0], seed=3)  # worse: champion stays with run a
    rb = sync.sync_run(tmp_path / "b", store_uri)
    assert same(load_policy("models:/toy-sync@champion", tracking_uri=store_uri), a["best"])
    assert same(load_policy("models:/toy-sync@last", tracking_uri=store_uri), b["final"])
    assert rb["registered"]["promoted"] is False
    c3 = offline_run(tmp_path / "c", [4.0], seed=4)  # better: best == final, one version
    rc = sync.sync_run(tmp_path / "c", store_uri)
    assert rc["registered"]["best_version"] == rc["registered"]["final_version"] and rc["registered"]["promoted"]
    assert same(load_policy("models:/toy-sync@champion", tracking_uri=store_uri), c3["best"])
    assert (
        len(MlflowClient(tracking_uri=store_uri, registry_uri=store_uri).search_model_versions("name='toy-sync'")) == 5
    )


def test_partly_online_run_continues_its_run_without_duplicates(tmp_path, store_uri):
    """Online at first, then the store went away: sync continues the same MLflow run and adds
    only the points the server never got."""
    from mlflow.tracking import MlflowClient

    run_dir = tmp_path / "r"
    tr = TrackingRun("bldg-sync", run_dir / "tracking", run_name="r", uri=store_uri, retry_interval_s=3600)
    tr.log_metrics({"m": 1.0}, step=1)
    tr.log_metrics({"m": 2.0}, step=2)
    with pytest.warns(UserWarning, match="store went away"):
        tr._go_offline(RuntimeError("store went away"))  # what a failed call does (warns once)
    tr.log_metrics({"m": 3.0}, step=3)
    tr._write_status()
    rep = sync.sync_run(run_dir, store_uri)
    assert rep["run_id"] == tr.run_id and not rep["created_run"] and rep["metric_points_uploaded"] == 1
    hist = MlflowClient(tracking_uri=store_uri).get_metric_history(tr.run_id, "m")
    assert [(m.step, m.value) for m in hist] == [(1, 1.0), (2, 2.0), (3, 3.0)]
    assert rep["registered"] is None  # no summary: nothing to register, run left as it is


def test_sync_errors_are_clear(tmp_path, capsys):
    assert sync.main([str(tmp_path), "--no-progress"]) == 2
    assert "not a run folder" in capsys.readouterr().err
    run_dir = tmp_path / "x"
    offline_run(run_dir, [1.0], seed=5)
    missing = tmp_path / "nowhere" / "mlflow.db"
    assert sync.main([str(run_dir), "--tracking-uri", f"sqlite:///{missing}", "--no-progress"]) == 2
    err = capsys.readouterr().err
    assert f"no MLflow store at {missing}" in err and "--create-store" in err and not missing.exists()


def test_sync_to_an_unreachable_server_is_one_line(tmp_path):
    """The real command against a dead server: one ``error:`` line naming the server and what to pass, exit 2,
    no traceback (MLflow alone ends in a urllib3 traceback after its retries)."""
    import os
    import subprocess
    import sys

    run_dir = tmp_path / "x"
    offline_run(run_dir, [1.0], seed=6)
    dead = dead_http_uri()
    env = {**os.environ, "PYTHONPATH": str(Path(__file__).resolve().parents[1])}
    p = subprocess.run(
        [sys.executable, "-m", "torchrl_bldg.tracking.sync", str(run_dir), "--tracking-uri", dead, "--no-progress"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    lines = p.stderr.strip().splitlines()
    assert p.returncode == 2 and len(lines) == 1 and "Traceback" not in p.stderr, p.stderr[-2000:]
    assert lines[0].startswith(f"error: tracking server {dead} unreachable (") and "pass --tracking-uri" in lines[0]


def run_state(client, run_id: str) -> tuple:
    """What a run holds: params, tags, status, every metric point, artifact files (path, size)."""
    r = client.get_run(run_id)
    points = sorted(
        (m.key, m.step, m.timestamp, m.value) for k in r.data.metrics for m in client.get_metric_history(run_id, k)
    )
    return r.data.params, r.data.tags, r.info.status, points, _remote_files(client, run_id)


def test_a_copied_run_folder_syncs_into_its_own_run_never_the_originals(tmp_path, store_uri, capsys):
    """Issue 33: ``cp -r a b`` then ``sync b`` (b never resumed) goes into a new MLflow run tagged
    ``resumed_from_copy_of=<a's run id>`` with b's params, tags (``run_dir``: b), metric history and
    artifacts (b's files); a's run keeps its params, tags, status, metrics and artifacts. A second sync
    of b and a resumed segment of b (a recipe passes a's id from the checkpoint) continue b's new run."""
    from mlflow.tracking import MlflowClient

    from torchrl_bldg.tracking.run import COPY_TAG

    a = tmp_path / "runs" / "a"
    with TrackingRun("bldg-sync", a / "tracking", run_name="a", uri=store_uri, tags={"run_dir": str(a)}) as tr:
        tr.log_params({"es": {"lr": 0.01}})
        tr.log_metrics({"m": 1.0}, step=1)
        tr.log_metrics({"m": 2.0}, step=2)
        (a / "summary.json").write_text(json.dumps({"stopped": "completed", "who": "a"}))
        tr.log_artifact(a / "summary.json")
        orig = tr.run_id
    c = MlflowClient(tracking_uri=store_uri)
    before = run_state(c, orig)
    shutil.copytree(a, b := tmp_path / "runs" / "b")
    (b / "summary.json").write_text(json.dumps({"stopped": "completed", "who": "b, a copy"}))
    assert sync.main([str(b), "--no-progress"]) == 0  # the store the run was configured with
    rep = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
    assert rep["run_id"] != orig and rep["created_run"] and rep["copied_from"] == orig
    assert run_state(c, orig) == before
    new = c.get_run(rep["run_id"])
    assert new.data.tags[COPY_TAG] == orig and new.data.tags["run_dir"] == str(b)
    assert new.data.params == {"es.lr": "0.01"} and new.info.status == "FINISHED"
    assert [(m.step, m.value) for m in c.get_metric_history(rep["run_id"], "m")] == [(1, 1.0), (2, 2.0)]
    got = c.download_artifacts(rep["run_id"], "summary.json", str(tmp_path / "dl"))
    assert json.loads(Path(got).read_text())["who"] == "b, a copy"  # the copy's file, not the original's

    rep2 = sync.sync_run(b, store_uri)  # again: the same new run, nothing sent twice
    assert rep2["run_id"] == rep["run_id"] and not rep2["created_run"] and rep2["metric_points_uploaded"] == 0
    seg = TrackingRun("bldg-sync", b / "tracking", run_name="a", uri=store_uri, run_id=orig)  # a resumed segment
    assert (seg.run_id, seg.copied_from) == (rep["run_id"], orig)
    seg.log_metrics({"m": 3.0}, step=3)
    seg.finish()
    assert [m.step for m in c.get_metric_history(rep["run_id"], "m")] == [1, 2, 3]
    assert run_state(c, orig) == before
    rep_a = sync.sync_run(a, store_uri)  # the original folder still syncs into its own run
    assert rep_a["run_id"] == orig and not rep_a["created_run"] and "copied_from" not in rep_a
    assert [m.step for m in c.get_metric_history(orig, "m")] == [1, 2]


def test_a_copy_of_an_offline_run_synced_before_syncs_into_its_own_run(tmp_path, store_uri):
    """The original trained offline and was synced (its ``tracking/sync.json`` names its run), then copied:
    the copy's sync neither continues nor touches that run; the copy's new run names it."""
    from mlflow.tracking import MlflowClient

    from torchrl_bldg.tracking.run import COPY_TAG

    offline_run(x := tmp_path / "x", [3.0, 2.0], seed=7, register_name=None)
    orig = sync.sync_run(x, store_uri)["run_id"]
    c = MlflowClient(tracking_uri=store_uri)
    before = run_state(c, orig)
    shutil.copytree(x, y := tmp_path / "y")
    rep = sync.sync_run(y, store_uri)
    assert rep["run_id"] != orig and rep["created_run"] and rep["metric_points_uploaded"] == 4
    assert c.get_run(rep["run_id"]).data.tags[COPY_TAG] == orig
    assert run_state(c, orig) == before
    assert json.loads((y / "tracking" / "sync.json").read_text())["runs"] == {store_uri: rep["run_id"]}
    assert json.loads((x / "tracking" / "sync.json").read_text())["runs"] == {store_uri: orig}
    assert sync.sync_run(y, store_uri)["run_id"] == rep["run_id"]
