"""recipes/es.py: checkpoint → kill → resume equals an uninterrupted run; ES fine-tuning
from an existing policy; the building default config runs end to end."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "es.py"


def load_recipe():
    spec = importlib.util.spec_from_file_location("es_recipe", RECIPE)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


es_recipe = load_recipe()

TOY = [
    "task.name=tracking",
    "task.episode_steps=8",
    "policy.hidden=[32,16]",
    "es.population_size=10",
    "train.generations=8",
    "train.eval_every=2",
    "train.checkpoint_every=2",
    "tracking.enabled=false",
    "validation.n_cases=8",
]


def toy_cfg(tmp_path, *extra):
    return es_recipe.load_config(es_recipe.DEFAULT_CONFIG, [*TOY, f"output_dir={tmp_path}", *extra])


def final_state(run_dir: Path) -> dict:
    ckpt = torch.load(sorted((run_dir / "checkpoints").glob("ckpt_*.pt"))[-1], weights_only=True)
    return ckpt


def assert_same_run(a: dict, b: dict) -> None:
    assert a["generation"] == b["generation"]
    assert a["env_steps"] == b["env_steps"]
    for k, v in a["es"]["policy"].items():
        assert torch.equal(v, b["es"]["policy"][k]), k
    for name in ("m", "v"):
        for k, v in a["es"]["optimizer"][name].items():
            assert torch.equal(v, b["es"]["optimizer"][name][k]), (name, k)
    assert a["es"]["optimizer"]["t"] == b["es"]["optimizer"]["t"]


def test_in_process_interrupt_and_resume_is_exact(tmp_path):
    full = es_recipe.train(toy_cfg(tmp_path, "run_name=full"), progress=False)
    part_cfg = toy_cfg(tmp_path, "run_name=part")
    s1 = es_recipe.train(part_cfg, stop_after_generations=3, progress=False)
    assert s1["stopped"] == "stop_after_generations" and s1["generation"] == 3
    # resumes from the generation-2 checkpoint (generation 3 was lost, as in a kill)
    s2 = es_recipe.train(part_cfg, run_dir=Path(s1["run_dir"]), resume=True, progress=False)
    assert s2["generation"] == 8 and s2["stopped"] == "completed"
    assert_same_run(final_state(Path(full["run_dir"])), final_state(Path(s2["run_dir"])))
    assert s2["env_steps"] == full["env_steps"]
    assert s2["validation"]["cost"] == pytest.approx(full["validation"]["cost"], rel=1e-6)


def test_checkpoint_kill_resume_subprocess(tmp_path):
    """SIGKILL the recipe after its generation-4 checkpoint, resume: same result as uninterrupted."""
    full = es_recipe.train(toy_cfg(tmp_path, "run_name=ref"), progress=False)
    run_dir = tmp_path / "killed"
    cmd = [sys.executable, str(RECIPE), "--no-progress", *TOY, f"output_dir={tmp_path}", "run_name=killed", "train.sleep_per_generation_s=0.5"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen(cmd, cwd=tmp_path, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    target = run_dir / "checkpoints" / "ckpt_000004.pt"
    deadline = time.time() + 120
    while not target.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert target.exists(), proc.stderr.read().decode()[-2000:] if proc.poll() is not None else "no checkpoint in time"
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    assert not (run_dir / "summary.json").exists(), "the run finished before it was killed"
    out = subprocess.run(
        [sys.executable, str(RECIPE), "--no-progress", "--resume", str(run_dir), "train.sleep_per_generation_s=0"],
        cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert_same_run(final_state(Path(full["run_dir"])), final_state(run_dir))


def test_es_fine_tuning_from_an_existing_policy(tmp_path):
    from torchrl_bldg.tracking import load_policy

    base = es_recipe.train(toy_cfg(tmp_path, "run_name=base"), progress=False)
    pol0 = load_policy(base["policy_dir"])
    ft = es_recipe.train(
        toy_cfg(tmp_path, "run_name=ft", f"init_policy={base['policy_dir']}", "es.lr=1e-6", "train.generations=4"),
        progress=False,
    )
    pol1 = load_policy(ft["policy_dir"])
    # the fine-tuning run starts at the loaded policy (same validation cost at generation 0)
    rows = [l for l in (Path(ft["run_dir"]) / "tracking" / "metrics.jsonl").read_text().splitlines()]
    import json

    first_val = next(json.loads(r)["metrics"]["val/cost"] for r in rows if "val/cost" in json.loads(r)["metrics"])
    assert first_val == pytest.approx(base["validation"]["cost"], rel=1e-6)
    # ... and a tiny learning rate keeps it close: every weight moves by at most ~4 lr
    for (k, a), b in zip(pol0.state_dict().items(), pol1.state_dict().values()):
        assert (a - b).abs().max() <= 4 * 1e-6 + 1e-7, k
        assert not torch.equal(a, b), k


def test_building_default_config_smoke(tmp_path):
    """The default config on the default building, 2 generations of a tiny population."""
    cfg = es_recipe.load_config(
        es_recipe.DEFAULT_CONFIG,
        [f"output_dir={tmp_path}", "run_name=bldg", "es.population_size=4", "es.episodes_per_member=1",
         "train.generations=2", "train.eval_every=1", "train.checkpoint_every=1", "tracking.enabled=false",
         "validation.days=[[7,2],[7,7]]"],
    )
    s = es_recipe.train(cfg, progress=False)
    assert s["generation"] == 2 and s["env_steps"] == 2 * 4 * 288
    v, rb = s["validation"], s["rule_based_validation"]
    assert set(v) >= {"cost", "cost_dr", "cost_nodr", "energy_dr", "discomfort_nodr"}
    assert rb["cost_dr"] > 0 and rb["cost_nodr"] > 0
