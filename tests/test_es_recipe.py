"""recipes/es.py as a user runs it: checkpoint → kill / SIGTERM → resume equals an
uninterrupted run (exit 143 after SIGTERM), ES fine-tuning from an existing policy, the
fine-tuning ablation as a Hydra sweep, config errors before any run folder, the building
default config end to end."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from torchrl_bldg.harness import run_cli
from torchrl_bldg.tracking import latest_valid_checkpoint, load_checkpoint, load_policy

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "es.py"
sys.path.insert(0, str(RECIPE.parent))
import es as es_recipe  # noqa: E402  (recipes/es.py: config + wiring + the visible loop)

TOY = [
    "task.name=tracking",
    "policy.init_action=center",
    "task.episode_steps=8",
    "policy.hidden=[32,16]",
    "es.population_size=10",
    "train.generations=8",
    "train.eval_every=2",
    "train.checkpoint_every=2",
    "tracking.enabled=false",
    "validation.n_cases=8",
]
ENV = {
    **os.environ,
    "PYTHONPATH": str(ROOT),
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "TORCHRL_BLDG_SLEEP_PER_ITERATION_S": "1.0",
}


def toy_cfg(tmp_path, *extra):
    return es_recipe.load_config(es_recipe.DEFAULT_CONFIG, [*TOY, f"output_dir={tmp_path}", *extra])


def final_state(run_dir: Path) -> dict:
    path, ckpt, skipped = latest_valid_checkpoint(run_dir / "checkpoints")
    assert not skipped
    return ckpt


def assert_same_run(a: dict, b: dict) -> None:
    assert a["run"]["iteration"] == b["run"]["iteration"] == a["es"]["generation"]
    assert a["run"]["env_steps"] == b["run"]["env_steps"]
    for k, v in a["es"]["policy"].items():
        assert torch.equal(v, b["es"]["policy"][k]), k
    for name in ("m", "v") if a["es"]["optimizer"].get("kind", "adam") == "adam" else ("v",):
        for k, v in a["es"]["optimizer"][name].items():
            assert torch.equal(v, b["es"]["optimizer"][name][k]), (name, k)
    assert a["es"]["optimizer"]["t"] == b["es"]["optimizer"]["t"]


@pytest.mark.parametrize(
    "variant",
    [[], ["es.optimizer=sgd", "es.lr=0.5", "es.lr_schedule=cosine", "es.sigma_schedule=linear"]],
    ids=["adam", "sgd-schedules"],
)
def test_in_process_interrupt_and_resume_is_exact(tmp_path, variant):
    full = es_recipe.train(toy_cfg(tmp_path, "run_name=full", *variant), progress=False)
    part_cfg = toy_cfg(tmp_path, "run_name=part", *variant)
    s1 = es_recipe.train(part_cfg, stop_after=3, progress=False)
    assert s1["stopped"] == "stop_after" and s1["generation"] == 3
    # resumes from the generation-2 checkpoint (generation 3 was lost, as in a kill)
    s2 = es_recipe.train(part_cfg, run_dir=Path(s1["run_dir"]), resume=True, progress=False)
    assert s2["generation"] == 8 and s2["stopped"] == "completed" and s2["exit_code"] == 0
    assert_same_run(final_state(Path(full["run_dir"])), final_state(Path(s2["run_dir"])))
    assert s2["env_steps"] == full["env_steps"]
    assert s2["validation"]["cost"] == pytest.approx(full["validation"]["cost"], rel=1e-6)
    # the best policy of the run sits in policy_best/ and is what the summary calls best
    best = load_policy(Path(full["run_dir"]) / "policy_best", obs_dim=None)
    v = es_recipe.make_validation(toy_cfg(tmp_path).validation, es_recipe.make_env_factory(toy_cfg(tmp_path).task, 0)())
    assert v.evaluate(best)["cost"] == pytest.approx(full["best"]["val_cost"], rel=1e-6)
    assert full["best"]["val_cost"] <= full["validation"]["cost"]


def test_sigkill_and_sigterm_then_resume_equal_an_uninterrupted_run(tmp_path, capsys):
    """Two real recipe processes: one SIGKILLed after its generation-4 checkpoint, one sent
    SIGTERM (→ checkpoint, summary ``interrupted``, exit 143). ``--resume`` of each ends
    bit-identical to the uninterrupted run."""
    procs = {}
    for sig, name in ((signal.SIGKILL, "killed"), (signal.SIGTERM, "termed")):  # both at once: half the wall time
        cmd = [
            sys.executable,
            str(RECIPE),
            "--no-progress",
            *TOY,
            f"output_dir={tmp_path}",
            f"run_name={name}",
        ]  # ENV: 1 s per generation
        procs[name] = (
            sig,
            subprocess.Popen(cmd, cwd=tmp_path, env=ENV, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE),
        )
    ref = final_state(Path(es_recipe.train(toy_cfg(tmp_path, "run_name=ref"), progress=False)["run_dir"]))
    waiting, deadline = dict(procs), time.time() + 180
    while waiting and time.time() < deadline:  # signal each run as soon as its generation-4 checkpoint exists
        for name, (sig, proc) in list(waiting.items()):
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            if (tmp_path / name / "checkpoints" / "ckpt_000004.pt.sha256").exists():
                os.kill(proc.pid, sig)
                del waiting[name]
        time.sleep(0.05)
    assert not waiting, f"no checkpoint in time: {list(waiting)}"
    for name, (sig, proc) in procs.items():
        run_dir = tmp_path / name
        proc.wait(timeout=120)
        if sig == signal.SIGKILL:
            assert proc.returncode == -signal.SIGKILL
            assert not (run_dir / "summary.json").exists(), "the run finished before it was killed"
        else:
            assert proc.returncode == 143, proc.stderr.read().decode()[-2000:]
            s = json.loads((run_dir / "summary.json").read_text())
            assert s["stopped"] == "interrupted" and s["signal"] == "SIGTERM" and s["exit_code"] == 143
            assert 4 <= s["generation"] < 8 and final_state(run_dir)["run"]["iteration"] == s["generation"]
        argv = ["--no-progress", "--resume", str(run_dir)]
        assert run_cli(es_recipe.main, es_recipe.DEFAULT_CONFIG, es_recipe.__doc__, argv=argv) == 0
        assert_same_run(ref, final_state(run_dir))


def test_resume_falls_back_to_the_newest_valid_checkpoint(tmp_path):
    full = es_recipe.train(toy_cfg(tmp_path, "run_name=ref"), progress=False)
    cfg = toy_cfg(tmp_path, "run_name=part")
    s1 = es_recipe.train(cfg, stop_after=6, progress=False)
    newest = Path(s1["run_dir"]) / "checkpoints" / "ckpt_000006.pt"
    data = bytearray(newest.read_bytes())
    for i in range(200, 264):  # 64 flipped bytes
        data[i] ^= 0xFF
    newest.write_bytes(bytes(data))
    with pytest.warns(UserWarning, match=r"falling back to ckpt_000004.pt"):
        s2 = es_recipe.train(cfg, run_dir=Path(s1["run_dir"]), resume=True, progress=False)
    assert s2["resumed_from"].endswith("ckpt_000004.pt") and "SHA-256 mismatch" in s2["skipped_checkpoints"][0][1]
    assert_same_run(final_state(Path(full["run_dir"])), final_state(Path(s2["run_dir"])))


def test_es_fine_tuning_from_an_existing_policy(tmp_path):
    base = es_recipe.train(toy_cfg(tmp_path, "run_name=base"), progress=False)
    pol0 = load_policy(base["policy_dir"])
    ft = es_recipe.train(
        toy_cfg(tmp_path, "run_name=ft", f"init_policy={base['policy_dir']}", "es.lr=1e-6", "train.generations=4"),
        progress=False,
    )
    pol1 = load_policy(ft["policy_dir"])
    # the fine-tuning run starts at the loaded policy (same validation cost at generation 0)
    rows = [json.loads(r) for r in (Path(ft["run_dir"]) / "tracking" / "metrics.jsonl").read_text().splitlines()]
    first_val = next(r["metrics"]["val/cost"] for r in rows if "val/cost" in r["metrics"])
    assert first_val == pytest.approx(base["validation"]["cost"], rel=1e-6)
    # ... and a tiny learning rate keeps it close: every weight moves by at most ~4 lr; the loaded
    # policy's observation normalizer (policy.obs_norm, the default) is kept as it was trained
    assert pol0.obs_norm and (pol0.obs_std != 1).any()
    for (k, a), b in zip(pol0.state_dict().items(), pol1.state_dict().values()):
        if k.startswith("obs_"):
            assert torch.equal(a, b), k
            continue
        assert (a - b).abs().max() <= 4 * 1e-6 + 1e-7, k
        assert not torch.equal(a, b), k


def test_fine_tuning_ablation_is_a_hydra_sweep(tmp_path, capsys):
    """``-m es.lr=a,b,c``: one run folder per learning rate, each with its lr; exit 0."""
    argv = [
        "-m",
        "--no-progress",
        *TOY,
        f"output_dir={tmp_path}",
        "train.generations=2",
        "es.lr=1e-2,1e-3,1e-4",
        "run_name=ft-lr${es.lr}",
    ]
    assert run_cli(es_recipe.main, es_recipe.DEFAULT_CONFIG, es_recipe.__doc__, argv=argv) == 0
    dirs = sorted(p.name for p in tmp_path.iterdir() if p.is_dir() and p.name != "sweeps")
    assert dirs == ["ft-lr0.0001", "ft-lr0.001", "ft-lr0.01"]
    (record,) = tmp_path.glob("sweeps/*/multirun.yaml")  # Hydra's record of the sweep, beside the runs
    assert "es.lr=1e-2,1e-3,1e-4" in record.read_text()
    for d in dirs:
        s = json.loads((tmp_path / d / "summary.json").read_text())
        assert s["stopped"] == "completed" and s["generation"] == 2
        assert load_checkpoint(latest_valid_checkpoint(tmp_path / d / "checkpoints")[0])["config"]["es"]["lr"] == float(
            d[len("ft-lr") :]
        )
    assert not list(tmp_path.glob("**/.hydra")) and not list(tmp_path.glob("**/*.log"))
    # one run name for several jobs is refused before any job starts
    clash = ["-m", *TOY, f"output_dir={tmp_path / 'clash'}", "es.lr=1e-2,1e-3", "run_name=same"]
    assert run_cli(es_recipe.main, es_recipe.DEFAULT_CONFIG, es_recipe.__doc__, argv=clash) == 2
    assert "several jobs would share run_name=same" in capsys.readouterr().err and not (tmp_path / "clash").exists()


@pytest.mark.parametrize(
    "override, message",
    [
        ("es.lrr=1", "unknown config key 'es.lrr' — did you mean 'es.lr'?"),
        ("es.lr=abc", "es.lr='abc': expected a number"),
        ("es.population_size=1", "es.population_size=1: must be >= 2"),
        ("train.generations=0", "train.generations=0: must be a positive integer"),
        ("backend.name=slurm", "backend.name='slurm'"),
        ("train.snapshot_env_steps=[100,0]", "snapshot_env_steps=[100, 0]: expected positive env-step counts"),
    ],
)
def test_config_errors_are_one_line_and_leave_no_folder(tmp_path, capsys, override, message):
    argv = ["--no-progress", *TOY, f"output_dir={tmp_path / 'out'}", override]
    assert run_cli(es_recipe.main, es_recipe.DEFAULT_CONFIG, es_recipe.__doc__, argv=argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_help_lists_the_config_keys_and_cfg_job_prints_the_config(capsys):
    assert run_cli(es_recipe.main, es_recipe.DEFAULT_CONFIG, es_recipe.__doc__, argv=["--help"]) == 0
    out = capsys.readouterr().out
    for key in (
        "lr: 0.01",
        "# Adam step size",
        "population_size: 128",
        "generations: 300",
        "days: [[7, 2]",
        "--resume RUN_DIR",
    ):
        assert key in out
    assert "es_schema" not in out
    assert (
        run_cli(es_recipe.main, es_recipe.DEFAULT_CONFIG, es_recipe.__doc__, argv=["--cfg", "job", "es.lr=5e-6"]) == 0
    )
    out = capsys.readouterr().out
    assert "lr: 5.0e-06" in out and "population_size: 128" in out


def test_building_default_config_smoke(tmp_path):
    """The default config on the default building, 2 generations of a tiny population."""
    cfg = es_recipe.load_config(
        es_recipe.DEFAULT_CONFIG,
        [
            f"output_dir={tmp_path}",
            "run_name=bldg",
            "es.population_size=4",
            "es.episodes_per_member=1",
            "train.generations=2",
            "train.eval_every=1",
            "train.checkpoint_every=1",
            "tracking.enabled=false",
            "validation.days=[[7,2],[7,7]]",
        ],
    )
    s = es_recipe.train(cfg, progress=False)
    assert s["generation"] == 2 and s["env_steps"] == 2 * 4 * 288
    v, rb = s["validation"], s["rule_based_validation"]
    assert set(v) >= {"cost", "cost_dr", "cost_nodr", "energy_dr", "discomfort_nodr", "peak_power_dr"}
    assert rb["cost_dr"] > 0 and rb["cost_nodr"] > 0
    # the checkpoint holds a policy any evaluation can read back
    pol = load_policy(latest_valid_checkpoint(Path(s["run_dir"]) / "checkpoints")[0])
    torch.testing.assert_close(pol.act(torch.zeros(2, 108)), load_policy(s["policy_dir"]).act(torch.zeros(2, 108)))


@pytest.mark.slow
def test_ray_backend_recipe_equals_the_local_recipe(tmp_path):
    """``backend.name=ray`` (a local 2-actor Ray cluster) through the whole recipe ends at the
    same ES state as the local backend (the update depends only on seeds and scalar returns)."""
    pytest.importorskip("ray")
    local = es_recipe.train(toy_cfg(tmp_path, "run_name=local", "train.generations=4"), progress=False)
    ray_run = es_recipe.train(
        toy_cfg(tmp_path, "run_name=ray", "train.generations=4", "backend.name=ray", "backend.num_actors=2"),
        progress=False,
    )
    assert_same_run(final_state(Path(local["run_dir"])), final_state(Path(ray_run["run_dir"])))
    assert ray_run["validation"]["cost"] == pytest.approx(local["validation"]["cost"], rel=1e-6)


def _cli(argv):
    return run_cli(es_recipe.main, es_recipe.DEFAULT_CONFIG, es_recipe.__doc__, argv=argv)


def test_resume_with_a_changed_model_is_refused_and_the_run_still_resumes(tmp_path, capsys):
    """``--resume <run> 'policy.hidden=[32,32]'`` is refused (exit 2, one line naming the key)
    before config.yaml is written, so a later plain ``--resume`` of that run still works."""
    s = es_recipe.train(toy_cfg(tmp_path, "run_name=cut"), stop_after=2, progress=False)
    run_dir = Path(s["run_dir"])
    before = (run_dir / "config.yaml").read_text()
    for bad, key in (
        ("policy.hidden=[32,32]", "policy.hidden"),
        ("task.dataset=/elsewhere", "task.dataset"),
        ("es.lr=0.5", "es.lr"),
    ):
        assert _cli(["--no-progress", "--resume", str(run_dir), bad]) == 2
        err = capsys.readouterr().err.strip()
        assert f"--resume: {key} cannot change in a resumed run" in err and len(err.splitlines()) == 1, err
        assert (run_dir / "config.yaml").read_text() == before
    assert _cli(["--no-progress", "--resume", str(run_dir)]) == 0
    assert json.loads((run_dir / "summary.json").read_text())["generation"] == 8


def test_resuming_a_finished_run_registers_nothing_new(tmp_path, capsys):
    """A finished run resumed without a larger budget says so, exits 0 and registers no new model
    version (the aliases stay where they were); with a larger budget it continues."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    over = [
        *TOY,
        f"output_dir={tmp_path}",
        "run_name=done",
        "train.generations=2",
        f"tracking.tracking_uri={uri}",
        "tracking.enabled=true",
    ]
    assert _cli(["--no-progress", *over]) == 0
    c = MlflowClient(tracking_uri=uri)
    versions = lambda: sorted(int(v.version) for v in c.search_model_versions("name='bldg-es'"))  # noqa: E731
    before, last = versions(), c.get_model_version_by_alias("bldg-es", "last").version
    capsys.readouterr()
    assert _cli(["--no-progress", "--resume", str(tmp_path / "done")]) == 0
    assert "already finished" in capsys.readouterr().out
    assert versions() == before and c.get_model_version_by_alias("bldg-es", "last").version == last
    assert _cli(["--no-progress", "--resume", str(tmp_path / "done"), "train.generations=4"]) == 0
    assert json.loads((tmp_path / "done" / "summary.json").read_text())["generation"] == 4 and len(versions()) > len(
        before
    )


@pytest.mark.parametrize(
    "init, message",
    [
        ("init_policy=models:/bldg-nope@champion", "models:/bldg-nope@champion: cannot fetch the policy"),
        ("init_policy=ftp://x/y", "ftp://x/y: cannot fetch the policy"),
        ("init_policy=/nonexistent/policy", "/nonexistent/policy: no such policy folder or checkpoint file"),
    ],
)
def test_a_bad_init_policy_is_one_line_before_any_folder(tmp_path, capsys, init, message):
    from torchrl_bldg.tracking.store import ensure_store

    uri = ensure_store(f"sqlite:///{tmp_path / 'mlflow.db'}")
    capsys.readouterr()  # MLflow's own log lines of creating the store
    argv = ["--no-progress", *TOY, f"output_dir={tmp_path / 'out'}", f"tracking.tracking_uri={uri}", init]
    assert _cli(argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists()


def test_resuming_another_recipes_run_names_the_recipe(tmp_path, capsys):
    import ppo as ppo_recipe

    s = es_recipe.train(toy_cfg(tmp_path, "run_name=esrun"), stop_after=1, progress=False)
    argv = ["--no-progress", "--resume", s["run_dir"]]
    assert run_cli(ppo_recipe.main, ppo_recipe.DEFAULT_CONFIG, ppo_recipe.__doc__, argv=argv) == 2
    err = capsys.readouterr().err.strip()
    assert "a run folder of the es recipe" in err and "recipes/es.py" in err and len(err.splitlines()) == 1, err
