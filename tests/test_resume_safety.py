"""Resuming runs safely (issue 33): a plant-refine run stopped by SIGTERM in a round's fine-tuning
continues that fine-tuning; a refine run folder resumes from any working directory and after it was
copied; a refused resume changes nothing on disk and opens no MLflow run; a resumed copy of a run
gets its own MLflow run (``resumed_from_copy_of``); the policies CLI names missing folders; a range
error of plant_refine names the one bad key."""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
import es as es_recipe  # noqa: E402
import plant_refine  # noqa: E402
import two_stage  # noqa: E402

from torchrl_bldg.cli import run_main  # noqa: E402
from torchrl_bldg.harness import policies, run_cli  # noqa: E402
from torchrl_bldg.harness.run import SLEEP_ENV  # noqa: E402

#: a refine at toy size: one July day (no DR / DR) on the plant after one lead day, a 3-iteration refit,
#: two DPC steps of two episodes validated on one day, a checkpoint after each step, no registration
REFINE = [
    "days=[[7,11]]",
    "lead_days=1",
    "refit_max_iter=3",
    "num_workers=1",
    "tracking.enabled=true",
    "tracking.register_name=null",
    "finetune=['dpc.steps=2','dpc.episodes_per_step=2','dpc.warmup_steps=0','validation.days=[[7,2]]',"
    "'train.checkpoint_every=1']",
]
ES_TOY = [
    "task.name=tracking",
    "policy.init_action=center",
    "task.episode_steps=8",
    "policy.hidden=[16]",
    "es.population_size=6",
    "train.eval_every=2",
    "train.checkpoint_every=2",
    "validation.n_cases=4",
    "tracking.enabled=true",
    "tracking.register_name=null",
]


def refine_cli(argv) -> int:
    return run_cli(plant_refine.main, plant_refine.DEFAULT_CONFIG, plant_refine.__doc__, argv=argv)


def es_cli(argv) -> int:
    return run_cli(es_recipe.main, es_recipe.DEFAULT_CONFIG, es_recipe.__doc__, argv=argv)


def snapshot(folder: Path) -> dict[str, tuple[str, int]]:
    """Every file under ``folder``: its SHA-256 and modification time (ns)."""
    return {
        str(p.relative_to(folder)): (hashlib.sha256(p.read_bytes()).hexdigest(), p.stat().st_mtime_ns)
        for p in sorted(folder.rglob("*"))
        if p.is_file()
    }


def all_runs(uri: str, under: Path | None = None) -> list:
    """The MLflow runs of the store ``uri`` (all experiments) whose ``run_dir`` tag lies ``under`` a folder
    (None: every run)."""
    from mlflow.tracking import MlflowClient

    c = MlflowClient(tracking_uri=uri)
    runs = c.search_runs([e.experiment_id for e in c.search_experiments()])
    return [r for r in runs if under is None or Path(r.data.tags.get("run_dir", "/")).is_relative_to(under)]


def sigterm_when(path: Path, timeout_s: float = 120.0) -> threading.Thread:
    """A thread that sends this process SIGTERM (as ``kill`` would) once ``path`` exists."""

    def watch() -> None:
        end = time.time() + timeout_s
        while time.time() < end:
            if path.exists():
                os.kill(os.getpid(), signal.SIGTERM)
                return
            time.sleep(0.01)

    t = threading.Thread(target=watch, daemon=True)
    t.start()
    return t


def one_line_error(capsys) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    return err


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> str:
    """One SQLite MLflow store for this module's tests (creating one takes seconds); a test tells its own
    runs by their ``run_dir`` tag (:func:`all_runs`)."""
    from torchrl_bldg.tracking.store import ensure_store

    return ensure_store(f"sqlite:///{tmp_path_factory.mktemp('store') / 'mlflow.db'}")


@pytest.fixture(scope="module")
def finished_refine(tmp_path_factory, store):
    """A finished one-round refine run, started with a relative output_dir and init_policy from its
    own working directory (``cwd``). ``(run folder, store uri)``."""
    from torchrl_bldg.modules import PolicyMLP
    from torchrl_bldg.tracking import save_policy

    base = tmp_path_factory.mktemp("refine")
    (cwd := base / "cwd").mkdir()
    save_policy(PolicyMLP(seed=0), cwd / "start", meta={"env_steps": 100})
    uri = store
    old = os.getcwd()
    os.chdir(cwd)
    try:
        over = ["init_policy=start", "output_dir=outputs", "run_name=r", "rounds=1", f"tracking.tracking_uri={uri}"]
        assert refine_cli(["--no-progress", *REFINE, *over]) == 0
    finally:
        os.chdir(old)
    return cwd / "outputs" / "r", uri


# ============================================================================ item 1: SIGTERM, then --resume
def test_a_refine_stopped_in_round_2s_fine_tuning_resumes_that_fine_tuning(tmp_path, store, monkeypatch, capsys):
    """SIGTERM while round 2 fine-tunes: exit 143; ``--resume`` of the refine run with the same arguments
    (as ``make reproduce RUN=…`` does: relative paths) continues round 2's DPC run from its checkpoint
    (the plant days and the refit are not run again, round 1 is kept) and ends with one parent and one
    child run per round in MLflow, none left RUNNING."""
    from torchrl_bldg.modules import PolicyMLP
    from torchrl_bldg.tracking import save_policy

    monkeypatch.chdir(tmp_path)
    save_policy(PolicyMLP(seed=0), tmp_path / "start", meta={"env_steps": 100})
    uri, run = store, tmp_path / "r"
    over = [*REFINE, "init_policy=start", "output_dir=.", "run_name=r", "rounds=2", f"tracking.tracking_uri={uri}"]
    monkeypatch.setenv(SLEEP_ENV, "0.3")  # each DPC step lasts >= 0.3 s: the signal lands inside round 2's run
    stray: list[int] = []
    old = signal.signal(signal.SIGTERM, lambda s, f: stray.append(s))  # outside a recipe run: recorded, not fatal
    try:
        watcher = sigterm_when(run / "round2" / "dpc" / "checkpoints" / "ckpt_000001.pt.sha256")
        assert refine_cli(["--no-progress", *over]) == 143
        watcher.join(timeout=5)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert not stray, "SIGTERM arrived outside round 2's fine-tuning"
    assert not (run / "round2" / "round.json").exists() and (run / "round1" / "round.json").is_file()
    kept = {k: v for k, v in snapshot(run).items() if k.startswith(("round1/", "round2/data/"))}
    monkeypatch.delenv(SLEEP_ENV)
    capsys.readouterr()
    assert refine_cli(["--no-progress", "--resume", "r", *over]) == 0, capsys.readouterr().err
    assert {k: v for k, v in snapshot(run).items() if k in kept} == kept  # round 1 and round 2's data untouched
    dpc = json.loads((run / "round2" / "dpc" / "summary.json").read_text())
    assert dpc["stopped"] == "completed" and dpc["iterations"] == 2 and dpc["resumed_from"].endswith("ckpt_000001.pt")
    s = json.loads((run / "summary.json").read_text())
    assert s["stopped"] == "completed" and [r["round"] for r in s["rounds"]] == [1, 2]
    runs = all_runs(uri, under=run)
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert [p.info.run_id for p in parents] == [s["mlflow_run_id"]]
    assert len(children) == 2 and {c.data.tags["mlflow.parentRunId"] for c in children} == {s["mlflow_run_id"]}
    assert {r.info.status for r in runs} == {"FINISHED"}


# ============================================================================ item 2: any cwd, a copied folder
def test_a_copied_refine_run_resumes_from_another_working_directory(finished_refine, tmp_path, monkeypatch):
    """A copy of a finished refine run, resumed from another working directory with one more round:
    round 1 is read from the copy, round 2 runs in the copy, the original folder and its MLflow run
    are untouched, and the copy's parent run is a new MLflow run that names the original."""
    from mlflow.tracking import MlflowClient

    orig, uri = finished_refine
    before = snapshot(orig)
    orig_id = json.loads((orig / "summary.json").read_text())["mlflow_run_id"]
    shutil.copytree(orig, copy := tmp_path / "copy")
    (elsewhere := tmp_path / "elsewhere").mkdir()
    monkeypatch.chdir(elsewhere)
    assert refine_cli(["--no-progress", "--resume", str(copy), "rounds=2"]) == 0
    s = json.loads((copy / "summary.json").read_text())
    assert [r["round"] for r in s["rounds"]] == [1, 2] and s["run_dir"] == str(copy)
    assert s["rounds"][0]["dataset"] == str(copy / "round1" / "data")
    assert (
        json.loads((copy / "round2" / "dpc" / "summary.json").read_text())["init_policy"]
        == s["rounds"][0]["policy_out"]
    )
    assert snapshot(orig) == before
    c = MlflowClient(tracking_uri=uri)
    assert c.get_run(orig_id).data.tags["run_dir"] == str(orig)
    assert s["mlflow_run_id"] != orig_id
    new = c.get_run(s["mlflow_run_id"])
    assert new.data.tags["resumed_from_copy_of"] == orig_id and new.data.tags["run_dir"] == str(copy)
    assert not list(elsewhere.iterdir())  # nothing written relative to the working directory


def test_a_refused_refine_resume_changes_nothing_and_opens_no_mlflow_run(
    finished_refine, tmp_path, monkeypatch, capsys
):
    """Refused resumes of a refine run (a frozen key changed, a finished round's data gone, a round's
    fine-tuning folder cut before its first checkpoint) are one line, exit 2, before anything is
    written: every file keeps its bytes and mtime, and MLflow gets no new run (none RUNNING)."""
    orig, uri = finished_refine
    shutil.copytree(orig, run := tmp_path / "run")
    monkeypatch.chdir(tmp_path)
    n_runs = len(all_runs(uri))
    cases = [
        ([], "lead_days=2", "--resume: lead_days cannot change in a resumed run"),
        ([run / "round1" / "data" / "rom.json"], "rounds=2", f"{run / 'round1' / 'data'}"),
        ([], "rounds=2", f"{run / 'round2' / 'dpc'}"),
    ]
    for remove, override, message in cases:
        for p in remove:
            p.unlink()
        if message.endswith("dpc"):  # round 2's fine-tuning started, killed before its first checkpoint
            shutil.copy2(orig / "round1" / "data" / "rom.json", run / "round1" / "data" / "rom.json")
            (run / "round2" / "dpc").mkdir(parents=True)
            (run / "round2" / "dpc" / "config.yaml").write_text("seed: 0\n")
        before = snapshot(run)
        capsys.readouterr()
        assert refine_cli(["--no-progress", "--resume", str(run), override]) == 2
        err = one_line_error(capsys)
        assert message in err and "Errno" not in err, err
        assert snapshot(run) == before, override
        runs = all_runs(uri)
        assert len(runs) == n_runs and "RUNNING" not in {r.info.status for r in runs}


def test_resuming_a_finished_refine_run_from_another_directory_changes_nothing(
    finished_refine, tmp_path, monkeypatch, capsys
):
    orig, uri = finished_refine
    shutil.copytree(orig, run := tmp_path / "run")
    monkeypatch.chdir(tmp_path)
    before, n_runs = snapshot(run), len(all_runs(uri))
    capsys.readouterr()
    assert refine_cli(["--no-progress", "--resume", str(run)]) == 0
    assert "already finished" in capsys.readouterr().out
    assert snapshot(run) == before and len(all_runs(uri)) == n_runs


# ============================================================================ item 3: a copy gets its own MLflow run
def test_a_resumed_copy_of_a_run_gets_its_own_mlflow_run(tmp_path, store):
    """``cp -r ref edit; --resume edit train.generations=4``: ``ref``'s MLflow run keeps generations
    1–2 and its ``run_dir``; ``edit`` continues in a new run tagged ``resumed_from_copy_of=<ref's id>``
    whose history starts with ``ref``'s; a second resume of ``edit`` continues that same new run."""
    from mlflow.tracking import MlflowClient

    uri = store
    over = [*ES_TOY, f"output_dir={tmp_path}", f"tracking.tracking_uri={uri}"]
    assert es_cli(["--no-progress", *over, "run_name=ref", "train.generations=2"]) == 0
    ref_id = json.loads((tmp_path / "ref" / "summary.json").read_text())["mlflow_run_id"]
    shutil.copytree(tmp_path / "ref", tmp_path / "edit")
    assert es_cli(["--no-progress", "--resume", str(tmp_path / "edit"), "train.generations=4"]) == 0
    edit_id = json.loads((tmp_path / "edit" / "summary.json").read_text())["mlflow_run_id"]
    c = MlflowClient(tracking_uri=uri)
    gens = lambda rid: sorted({int(m.value) for m in c.get_metric_history(rid, "train/iteration")})  # noqa: E731
    assert edit_id != ref_id
    ref = c.get_run(ref_id)
    assert gens(ref_id) == [0, 1, 2] and ref.data.tags["run_dir"] == str(tmp_path / "ref")
    assert ref.info.status == "FINISHED"
    edit = c.get_run(edit_id)
    assert edit.data.tags["resumed_from_copy_of"] == ref_id and edit.data.tags["run_dir"] == str(tmp_path / "edit")
    assert gens(edit_id) == [0, 1, 2, 3, 4] and edit.data.params["es.population_size"] == "6"
    assert es_cli(["--no-progress", "--resume", str(tmp_path / "edit"), "train.generations=6"]) == 0
    assert json.loads((tmp_path / "edit" / "summary.json").read_text())["mlflow_run_id"] == edit_id
    assert gens(edit_id) == [0, 1, 2, 3, 4, 5, 6] and gens(ref_id) == [0, 1, 2]
    assert len(all_runs(uri, under=tmp_path)) == 2


def test_a_copied_mirror_never_writes_into_the_original_run_even_after_a_kill(tmp_path, store):
    """The tracking layer under the recipes: a copy continued with the original's run id gets a new run;
    killed before its first checkpoint (which would name the new run), the next segment, again given
    the original's id, continues the copy's run, not the original's."""
    from mlflow.tracking import MlflowClient

    from torchrl_bldg.tracking import TrackingRun

    with TrackingRun("copy-exp", tmp_path / "a" / "tracking", run_name="a", uri=store) as run:
        run.log_metrics({"x": 1.0}, step=1)
        orig = run.run_id
    shutil.copytree(tmp_path / "a", tmp_path / "b")
    cut = TrackingRun("copy-exp", tmp_path / "b" / "tracking", run_name="a", uri=store, run_id=orig)
    assert cut.run_id != orig and cut.copied_from == orig
    cut.log_metrics({"x": 2.0}, step=2)  # then killed: never finished
    again = TrackingRun("copy-exp", tmp_path / "b" / "tracking", run_name="a", uri=store, run_id=orig)
    assert (again.run_id, again.copied_from) == (cut.run_id, orig)
    again.log_metrics({"x": 3.0}, step=3)
    again.finish()
    c = MlflowClient(tracking_uri=store)
    assert [m.step for m in c.get_metric_history(orig, "x")] == [1]
    assert sorted(m.step for m in c.get_metric_history(again.run_id, "x")) == [1, 2, 3]
    assert c.get_run(again.run_id).data.tags["resumed_from_copy_of"] == orig


# ============================================================================ items 9, 14c: the policies CLI
def _finished(d: Path, seed: int, online: bool) -> Path:
    d.mkdir(parents=True)
    (d / "config.yaml").write_text(f"seed: {seed}\nrun_name: {d.name}\n")
    (d / "summary.json").write_text(
        json.dumps({"stopped": "completed", "mlflow_run_id": "x", "tracking_online": online})
    )
    return d


def test_policies_cli_says_a_run_folder_does_not_exist(tmp_path, capsys):
    assert run_main(policies.main, [f"RL-ES={tmp_path}/gone-s{{seed}}", "--seeds", "0"]) == 2
    err = one_line_error(capsys)
    assert f"{tmp_path}/gone-s0: no such run folder" in err and "did not finish" not in err, err


def test_policies_cli_never_lists_a_policy_folder_that_is_gone(tmp_path, monkeypatch, capsys):
    """An offline run's entry is its ``policy_best/`` as an absolute path (any working directory
    reads it); a run whose ``policy_best/`` is gone is an error naming it, and nothing is printed."""
    monkeypatch.chdir(tmp_path)
    (_finished(tmp_path / "runs" / "ok-s0", 0, online=False) / "policy_best").mkdir()
    _finished(tmp_path / "runs" / "gone-s0", 0, online=False)
    assert run_main(policies.main, ["ES=runs/ok-s{seed}", "--seeds", "0"]) == 0
    assert json.loads(capsys.readouterr().out) == [f"ES#s0={tmp_path / 'runs' / 'ok-s0' / 'policy_best'}"]
    assert run_main(policies.main, ["ES=runs/ok-s{seed}", "DPC=runs/gone-s{seed}", "--seeds", "0"]) == 2
    out, err = capsys.readouterr()
    assert not out and len(err.strip().splitlines()) == 1, err
    assert f"{tmp_path / 'runs' / 'gone-s0' / 'policy_best'}: no such policy folder" in err, err


# ============================================================================ item 14b: one key per range error
@pytest.mark.parametrize(
    "override, key",
    [("rounds=-1", "rounds"), ("lead_days=-1", "lead_days"), ("refit_max_iter=0", "refit_max_iter")],
)
def test_a_refine_range_error_names_the_one_bad_key(tmp_path, capsys, override, key):
    assert refine_cli(["--no-progress", f"output_dir={tmp_path / 'out'}", override]) == 2
    err = one_line_error(capsys)
    assert f"{override}: must be >= 1" in err, err
    assert [k for k in ("rounds", "lead_days", "refit_max_iter") if k in err] == [key], err
    assert not (tmp_path / "out").exists()


# ============================================================================ recipes/two_stage.py --resume
#: a two-stage run at toy size: ES (2 generations of 4) then DPC (2 steps of 4 episodes), validated on one
#: day, a checkpoint after each generation / step
TWO_STAGE = [
    "local=dpc",
    "es.generations=2",
    "es.population_size=4",
    "es.overrides=['policy.hidden=[16,8]','es.episodes_per_member=1','train.eval_every=1','train.checkpoint_every=1']",
    "dpc.steps=2",
    "dpc.overrides=['dpc.episodes_per_step=4','dpc.warmup_steps=0','train.eval_every=1','train.checkpoint_every=1']",
    "validation.days=[[7,2]]",
]


def two_stage_cli(argv) -> int:
    return run_cli(two_stage.main, two_stage.DEFAULT_CONFIG, two_stage.__doc__, argv=argv)


@pytest.fixture(scope="module")
def finished_two_stage(tmp_path_factory, store):
    """A finished toy two-stage run (ES → DPC). ``(run folder, store uri)``."""
    out = tmp_path_factory.mktemp("two_stage")
    over = [*TWO_STAGE, f"output_dir={out}", "run_name=t", f"tracking.tracking_uri={store}"]
    assert two_stage_cli(["--no-progress", *over]) == 0
    return out / "t", store


def test_a_two_stage_run_stopped_in_its_local_stage_resumes_in_the_same_parent_run(
    tmp_path, store, monkeypatch, capsys
):
    """SIGTERM while the DPC stage runs: exit 143; ``--resume`` with the same (relative) arguments plus a
    larger DPC wall-time budget keeps the finished ES stage, continues DPC from its checkpoint with that
    budget and continues the same parent MLflow run: one parent, its two stages as children, none RUNNING."""
    monkeypatch.chdir(tmp_path)
    uri, run = store, tmp_path / "t"
    over = [*TWO_STAGE, "output_dir=.", "run_name=t", f"tracking.tracking_uri={uri}"]
    monkeypatch.setenv(SLEEP_ENV, "0.3")  # each step lasts >= 0.3 s: the signal lands inside the DPC stage
    stray: list[int] = []
    old = signal.signal(signal.SIGTERM, lambda s, f: stray.append(s))
    try:
        watcher = sigterm_when(run / "dpc" / "checkpoints" / "ckpt_000001.pt.sha256")
        assert two_stage_cli(["--no-progress", *over]) == 143
        watcher.join(timeout=5)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert not stray, "SIGTERM arrived outside the DPC stage"
    cut = json.loads((run / "summary.json").read_text())
    assert cut["stopped"] == "interrupted" and cut["stopped_in"] == "dpc"
    es_files = {k: v for k, v in snapshot(run).items() if k.startswith("es/")}
    monkeypatch.delenv(SLEEP_ENV)
    capsys.readouterr()
    assert two_stage_cli(["--no-progress", "--resume", "t", *over, "budget.dpc_wall_time_s=600"]) == 0
    assert {k: v for k, v in snapshot(run).items() if k.startswith("es/")} == es_files  # the ES stage is kept
    s = json.loads((run / "summary.json").read_text())
    assert s["stopped"] == "completed" and s["mlflow_run_id"] == cut["mlflow_run_id"]
    assert s["dpc"]["resumed_from"].endswith("ckpt_000001.pt") and s["dpc"]["iterations"] == 2
    assert yaml_load(run / "dpc" / "config.yaml")["train"]["max_wall_time_s"] == 600
    assert yaml_load(run / "config.yaml")["budget"]["dpc_wall_time_s"] == 600
    runs = all_runs(uri, under=run)
    parents = [r for r in runs if "mlflow.parentRunId" not in r.data.tags]
    children = [r for r in runs if "mlflow.parentRunId" in r.data.tags]
    assert [p.info.run_id for p in parents] == [s["mlflow_run_id"]]
    assert len(children) == 2 and {c.data.tags["mlflow.parentRunId"] for c in children} == {s["mlflow_run_id"]}
    assert {r.info.status for r in runs} == {"FINISHED"}


def yaml_load(path: Path):
    import yaml

    return yaml.safe_load(path.read_text())


def test_a_refused_two_stage_resume_changes_nothing_and_opens_no_mlflow_run(
    finished_two_stage, tmp_path, monkeypatch, capsys
):
    """Refused resumes of a two-stage run (a key that fixes the results changed; the local stage's key once
    it started; the DPC stage cut before its first checkpoint; the ES stage cut with no checkpoint that
    verifies) are one line, exit 2, before anything is written: every file keeps its bytes and mtime, and
    MLflow gets no new run (none RUNNING)."""
    orig, uri = finished_two_stage
    shutil.copytree(orig, run := tmp_path / "run")
    monkeypatch.chdir(tmp_path)
    n_runs = len(all_runs(uri))

    def cut_dpc() -> None:  # the DPC stage started, killed before its first checkpoint
        shutil.rmtree(run / "dpc")
        (run / "dpc").mkdir()
        (run / "dpc" / "config.yaml").write_text("seed: 0\n")

    def cut_es() -> None:  # the ES stage cut, its checkpoints all damaged
        (run / "es" / "summary.json").unlink()
        for p in (run / "es" / "checkpoints").glob("ckpt_*.pt"):
            p.write_bytes(b"not a checkpoint")

    cases = [
        (None, "seed=1", "--resume: seed cannot change in a resumed run"),
        (None, "es.population_size=6", "--resume: es.population_size cannot change in a resumed run"),
        (None, "dpc.init=champion", "--resume: dpc.init cannot change once the dpc stage started"),
        (cut_dpc, "budget.dpc_wall_time_s=60", f"{run / 'dpc'}: the dpc stage was cut before its first checkpoint"),
        (cut_es, "budget.es_wall_time_s=60", f"--resume: no valid checkpoint in {run / 'es' / 'checkpoints'}"),
    ]
    for change, override, message in cases:
        if change is not None:
            change()
        before = snapshot(run)
        capsys.readouterr()
        assert two_stage_cli(["--no-progress", "--resume", str(run), override]) == 2, override
        err = one_line_error(capsys)
        assert message in err and "Errno" not in err, err
        assert snapshot(run) == before, override
        runs = all_runs(uri)
        assert len(runs) == n_runs and "RUNNING" not in {r.info.status for r in runs}


def test_resuming_a_finished_two_stage_run_changes_nothing(finished_two_stage, tmp_path, monkeypatch, capsys):
    orig, uri = finished_two_stage
    shutil.copytree(orig, run := tmp_path / "run")
    monkeypatch.chdir(tmp_path)
    before, n_runs = snapshot(run), len(all_runs(uri))
    capsys.readouterr()
    assert two_stage_cli(["--no-progress", "--resume", str(run), "budget.es_wall_time_s=60"]) == 0
    assert "already finished" in capsys.readouterr().out
    assert snapshot(run) == before and len(all_runs(uri)) == n_runs
