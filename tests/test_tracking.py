"""Tracking layer (PROBLEM.md §8): MLflow runs vs env steps, offline fallback when the server is
unreachable, checkpoints, the registry and weights-only policy loading; the ES recipe's
tracking end to end (registered best policy, aliases)."""

from __future__ import annotations

import json
import socket
from pathlib import Path

import pytest
import torch

from torchrl_bldg.modules import PolicyMLP
from torchrl_bldg.tracking import (
    IntegrityError,
    TrackingRun,
    latest_checkpoint,
    list_checkpoints,
    load_checkpoint,
    load_policy,
    load_policy_dir,
    register_policy,
    resolve_tracking_uri,
    save_checkpoint,
    save_policy,
)

ROOT = Path(__file__).resolve().parents[1]


def es_recipe():
    import sys

    if str(ROOT / "recipes") not in sys.path:
        sys.path.insert(0, str(ROOT / "recipes"))
    import es

    return es


def dead_http_uri() -> str:
    """An http URI on a local port nobody listens on."""
    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return f"http://127.0.0.1:{port}"


def sqlite_uri(tmp_path: Path) -> str:
    return f"sqlite:///{tmp_path / 'mlruns' / 'mlflow.db'}"


def test_default_uri_and_env_override(monkeypatch):
    monkeypatch.delenv("MLFLOW_TRACKING_URI", raising=False)
    assert resolve_tracking_uri() == "sqlite:///mlruns/mlflow.db"
    monkeypatch.setenv("MLFLOW_TRACKING_URI", "http://example:5000")
    assert resolve_tracking_uri() == "http://example:5000"
    assert resolve_tracking_uri("sqlite:///x.db") == "sqlite:///x.db"


def test_run_logs_params_tags_and_metrics_against_env_steps(tmp_path):
    from mlflow.tracking import MlflowClient

    uri = sqlite_uri(tmp_path)
    with TrackingRun("t-exp", tmp_path / "local", run_name="r1", uri=uri) as run:
        assert run.online
        run.log_params({"es": {"lr": 0.01, "population_size": 8}, "validation": {"days": [[7, 2]]}})
        for g in range(3):
            run.log_metrics({"val/cost": 10.0 - g, "pop/fitness_mean": -float(g)}, step=1000 * (g + 1))
        run_id = run.run_id
    c = MlflowClient(tracking_uri=uri)
    r = c.get_run(run_id)
    assert r.info.status == "FINISHED"
    assert r.data.params["es.lr"] == "0.01" and r.data.params["validation.days"] == "[[7, 2]]"
    assert r.data.tags["git.commit"] and "mlflow.source.git.commit" in r.data.tags
    hist = c.get_metric_history(run_id, "val/cost")
    assert [(m.step, m.value) for m in hist] == [(1000, 10.0), (2000, 9.0), (3000, 8.0)]
    assert all(m.timestamp > 0 for m in hist)  # wall time of every point
    exp = c.get_experiment_by_name("t-exp")
    assert exp.artifact_location.startswith((tmp_path / "mlruns" / "artifacts").resolve().as_uri())
    lines = (tmp_path / "local" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 3 and json.loads(lines[-1])["step"] == 3000


def test_unreachable_server_never_crashes_and_keeps_metrics(tmp_path):
    uri = dead_http_uri()
    with pytest.warns(UserWarning, match="unavailable"):
        run = TrackingRun("t-exp", tmp_path / "local", uri=uri, retry_interval_s=3600)
    assert not run.online and run.offline_reason
    run.log_params({"a": 1})
    for g in range(5):
        run.log_metrics({"val/cost": float(g)}, step=g)
    run.log_artifact(tmp_path / "local" / "params.json")
    run.finish()
    status = json.loads((tmp_path / "local" / "tracking_status.json").read_text())
    assert status["online"] is False and status["offline_reason"] and status["tracking_uri"] == uri
    assert status["pending_metric_points"] == 5
    lines = [json.loads(line) for line in (tmp_path / "local" / "metrics.jsonl").read_text().splitlines()]
    assert [line["metrics"]["val/cost"] for line in lines] == [0.0, 1.0, 2.0, 3.0, 4.0]


def test_offline_run_replays_when_the_store_comes_back(tmp_path):
    from mlflow.tracking import MlflowClient

    blocker = tmp_path / "store"
    blocker.write_text("not a directory")  # the database folder cannot be created
    uri = f"sqlite:///{blocker / 'mlflow.db'}"
    with pytest.warns(UserWarning):
        run = TrackingRun("t-exp", tmp_path / "local", uri=uri, retry_interval_s=0.0)
    assert not run.online
    run.log_params({"x": 3})
    run.log_metrics({"m": 1.0}, step=10)
    blocker.unlink()  # the store becomes reachable
    with pytest.warns(UserWarning, match="reachable again"):
        run.log_metrics({"m": 2.0}, step=20)
    assert run.online
    run.finish()
    c = MlflowClient(tracking_uri=uri)
    assert [(m.step, m.value) for m in c.get_metric_history(run.run_id, "m")] == [(10, 1.0), (20, 2.0)]
    assert c.get_run(run.run_id).data.params["x"] == "3"


_KILLED_WRITER = """
import os, signal, sys
from torchrl_bldg.tracking import TrackingRun
run = TrackingRun("t-exp", sys.argv[2], run_name="r", uri=sys.argv[1])
for g in range(5):  # generations 0..4; the last checkpoint was after generation 2
    run.log_metrics({"val/cost": 10.0 - g, "pop/n": 1.0}, step=100 * g)
print(run.run_id, flush=True)
os.kill(os.getpid(), signal.SIGKILL)
"""


def test_resumed_run_logs_each_point_once(tmp_path):
    """SIGKILL after generation 4, resume from the generation-2 checkpoint: generations 3 and 4 run again, but
    the continued run (``run_id=``) logs each (key, step) once, on the server and in the mirror."""
    import os
    import subprocess
    import sys

    from mlflow.tracking import MlflowClient

    uri, local = sqlite_uri(tmp_path), tmp_path / "run" / "tracking"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run(
        [sys.executable, "-c", _KILLED_WRITER, uri, str(local)], capture_output=True, text=True, env=env, timeout=300
    )
    assert p.returncode == -9, p.stderr[-2000:]
    run_id = p.stdout.split()[-1]
    with TrackingRun("t-exp", local, run_name="r", uri=uri, run_id=run_id) as run:  # --resume
        for g in range(3, 7):
            run.log_metrics({"val/cost": 20.0 - g, "pop/n": 2.0}, step=100 * g)
    c = MlflowClient(tracking_uri=uri)
    assert [(m.step, m.value) for m in c.get_metric_history(run_id, "val/cost")] == [
        (0, 10.0),
        (100, 9.0),
        (200, 8.0),
        (300, 7.0),
        (400, 6.0),
        (500, 15.0),
        (600, 14.0),
    ]
    assert [m.step for m in c.get_metric_history(run_id, "pop/n")] == [0, 100, 200, 300, 400, 500, 600]
    rows = [json.loads(line) for line in (local / "metrics.jsonl").read_text().splitlines()]
    points = [(k, r["step"]) for r in rows for k in r["metrics"]]
    assert len(points) == len(set(points)) == 14 and c.get_run(run_id).info.status == "FINISHED"


def test_recipe_completes_with_unreachable_tracking(tmp_path, monkeypatch):
    recipe = es_recipe()
    monkeypatch.setenv("MLFLOW_TRACKING_URI", dead_http_uri())
    cfg = recipe.load_config(
        recipe.DEFAULT_CONFIG,
        [
            f"output_dir={tmp_path}",
            "run_name=offline",
            "task.name=tracking",
            "policy.init_action=center",
            "task.episode_steps=4",
            "policy.hidden=[8]",
            "es.population_size=6",
            "train.generations=4",
            "train.eval_every=2",
            "train.checkpoint_every=2",
            "validation.n_cases=4",
        ],
    )
    with pytest.warns(UserWarning, match="unavailable"):
        s = recipe.train(cfg, progress=False)
    assert s["generation"] == 4 and s["stopped"] == "completed"
    assert s["tracking_online"] is False and s["tracking_offline_reason"]
    run_dir = Path(s["run_dir"])
    rows = [json.loads(line) for line in (run_dir / "tracking" / "metrics.jsonl").read_text().splitlines()]
    assert sum("pop/fitness_mean" in r["metrics"] for r in rows) == 4
    assert (run_dir / "policy" / "policy.pt").exists() and latest_checkpoint(run_dir / "checkpoints") is not None


def test_recipe_logs_learning_curve_checkpoints_policy_and_registers(tmp_path, monkeypatch):
    from mlflow.tracking import MlflowClient

    recipe = es_recipe()
    uri = sqlite_uri(tmp_path)
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    cfg = recipe.load_config(
        recipe.DEFAULT_CONFIG,
        [
            f"output_dir={tmp_path}",
            "run_name=online",
            "task.name=tracking",
            "policy.init_action=center",
            "task.episode_steps=4",
            "policy.hidden=[8]",
            "es.population_size=6",
            "train.generations=4",
            "train.eval_every=2",
            "train.checkpoint_every=2",
            "validation.n_cases=4",
            "tracking.register_name=toy-es",
        ],
    )
    s = recipe.train(cfg, progress=False)
    c = MlflowClient(tracking_uri=uri)
    run = c.get_run(s["mlflow_run_id"])
    assert run.data.params["es.population_size"] == "6" and run.data.tags["git.commit"]
    steps_per_gen = 6 * 2 * 4  # members × episodes per member (default 2) × steps
    val = c.get_metric_history(run.info.run_id, "val/cost")
    assert [m.step for m in val] == [0, 2 * steps_per_gen, 4 * steps_per_gen]  # x-axis = env steps
    arts = {a.path for a in c.list_artifacts(run.info.run_id)}
    assert {"policy", "policy_best", "checkpoints", "config.yaml", "summary.json"} <= arts
    reg = s["registered"]
    assert reg["promoted"] and reg["champion"] == reg["best_version"]
    # champion = the run's BEST policy (policy_best/), last = its final policy
    x = torch.randn(3, 108)
    best = load_policy_dir(Path(s["run_dir"]) / "policy_best")
    final = load_policy_dir(Path(s["run_dir"]) / "policy")
    torch.testing.assert_close(load_policy("models:/toy-es@champion", tracking_uri=uri).act(x), best.act(x))
    torch.testing.assert_close(load_policy("models:/toy-es@last", tracking_uri=uri).act(x), final.act(x))
    # the champion's saved meta: where a run warm-started from it continues the env-step axis
    from torchrl_bldg.tracking import load_policy_meta

    assert load_policy_meta("models:/toy-es@champion", tracking_uri=uri)["env_steps"] == s["best"]["env_steps"] > 0
    mv = c.get_model_version_by_alias("toy-es", "champion")
    assert (
        float(mv.tags["val_cost"]) == pytest.approx(s["best"]["val_cost"])
        and mv.tags["val_protocol"] == s["val_protocol"]
    )


def test_register_and_load_by_alias_roundtrip(tmp_path):
    from mlflow.tracking import MlflowClient

    uri = sqlite_uri(tmp_path)
    policy = PolicyMLP(hidden=(16, 8), seed=5)
    pdir = save_policy(policy, tmp_path / "pol", meta={"note": "test"})
    with TrackingRun("reg", tmp_path / "local", uri=uri) as run:
        run.log_artifact(pdir, "policy")
        run_id = run.run_id
    v1 = register_policy(run_id, "bldg-test", alias="champion", uri=uri)
    v2 = register_policy(run_id, "bldg-test", alias=None, uri=uri)
    assert (v1, v2) == ("1", "2")
    assert (
        str(
            MlflowClient(tracking_uri=uri, registry_uri=uri).get_model_version_by_alias("bldg-test", "champion").version
        )
        == "1"
    )
    loaded = load_policy("models:/bldg-test@champion", tracking_uri=uri)
    for k, v in policy.state_dict().items():
        assert torch.equal(v, loaded.state_dict()[k])


class _Evil:
    def __reduce__(self):
        return (Path.touch, (Path(_Evil.target),))


def test_policy_loading_never_unpickles_code(tmp_path):
    policy = PolicyMLP(hidden=(4,), seed=0)
    pdir = save_policy(policy, tmp_path / "pol")
    _Evil.target = str(tmp_path / "pwned")
    with open(pdir / "policy.pt", "wb") as f:
        torch.save({"x": _Evil()}, f)
    with pytest.raises(IntegrityError, match="SHA-256 mismatch"):
        load_policy_dir(pdir)
    # even with the checksum updated to the malicious bytes, nothing is unpickled
    rec = json.loads((pdir / "policy.json").read_text())
    from torchrl_bldg.tracking import sha256_file

    rec["weights"]["sha256"] = sha256_file(pdir / "policy.pt")
    (pdir / "policy.json").write_text(json.dumps(rec))
    with pytest.raises(IntegrityError, match="objects other than tensors"):
        load_policy_dir(pdir)
    assert not (tmp_path / "pwned").exists()
    rec["class"] = "os.system"
    (pdir / "policy.json").write_text(json.dumps(rec))
    with pytest.raises(ValueError, match="unknown policy class"):
        load_policy_dir(pdir)


def test_checkpoints_are_atomic_and_rotated(tmp_path):
    for g in (2, 4, 6, 8):
        save_checkpoint(tmp_path, g, {"generation": g, "t": torch.arange(3)}, keep=2)
    assert [p.name for p in list_checkpoints(tmp_path)] == ["ckpt_000006.pt", "ckpt_000008.pt"]
    assert sorted(p.name for p in tmp_path.glob("*.sha256")) == ["ckpt_000006.pt.sha256", "ckpt_000008.pt.sha256"]
    assert load_checkpoint(latest_checkpoint(tmp_path))["generation"] == 8
    assert not list(tmp_path.glob(".*.tmp"))
