"""The recipe library every recipe builds on: RecipeRun (folder only after a valid config,
checkpoints with the policy, resume fallback, SIGTERM → 143 / Ctrl-C → 130), the Hydra
config layer (strict keys with suggestions, typed values, sweeps, --help), and the shared
validation protocol."""

from __future__ import annotations

import json
import os
import signal
from pathlib import Path

import pytest
import torch

from torchrl_bldg.modules import PolicyMLP
from torchrl_bldg.tracking import ConfigError, RecipeRun, load_config, load_policy, sweep_jobs
from torchrl_bldg.tracking.checkpoint import checksum_path
from torchrl_bldg.tracking.config import describe_keys, suggest

ROOT = Path(__file__).resolve().parents[1]
ES_YAML = ROOT / "recipes" / "configs" / "es.yaml"


def cfg_for(tmp_path, **kw):
    return {"seed": 0, "run_name": "r", "output_dir": str(tmp_path / "out"), "train": {"keep_checkpoints": 2}, "tracking": {"enabled": False}, **kw}


def must_be_positive(cfg):
    if cfg.get("lr", 1) <= 0:
        raise ValueError(f"lr={cfg['lr']}: must be > 0")


# ============================================================================ RecipeRun
def test_invalid_config_creates_no_run_folder(tmp_path):
    with pytest.raises(ConfigError, match=r"lr=-1: must be > 0"):
        RecipeRun("toy", cfg_for(tmp_path, lr=-1), validate=must_be_positive)
    assert not (tmp_path / "out").exists()


def test_run_folder_layout_checkpoint_policy_and_summary(tmp_path):
    pol = PolicyMLP(hidden=(8,), seed=0)
    with RecipeRun("toy", cfg_for(tmp_path, lr=1), validate=must_be_positive, ckpt_format="toy/1") as run:
        assert run.dir == tmp_path / "out" / "r" and (run.dir / "config.yaml").exists() and not run.resumed
        for step in (1, 2, 3):
            run.checkpoint(step, {"x": torch.tensor(step)}, policy=pol)
        run.save_policy(pol, "policy_best", meta={"step": 3})
        s = run.finish({"step": 3})
    assert sorted(p.name for p in (run.dir / "checkpoints").iterdir()) == ["ckpt_000002.pt", "ckpt_000002.pt.sha256", "ckpt_000003.pt", "ckpt_000003.pt.sha256"]
    assert s["stopped"] == "completed" and s["exit_code"] == 0
    assert json.loads((run.dir / "summary.json").read_text())["step"] == 3
    x = torch.randn(2, 108)
    assert torch.equal(load_policy(run.dir / "checkpoints" / "ckpt_000003.pt").act(x), pol.act(x))
    assert json.loads((run.dir / "policy_best" / "policy.json").read_text())["meta"]["recipe"] == "toy"
    with pytest.raises(ConfigError, match="already holds checkpoints"):  # a fresh run never mixes into an old folder
        RecipeRun("toy", cfg_for(tmp_path, lr=1))


def test_resume_uses_the_newest_valid_checkpoint_and_says_so(tmp_path):
    with RecipeRun("toy", cfg_for(tmp_path), ckpt_format="toy/1") as run:
        for step in (1, 2):
            run.checkpoint(step, {"x": torch.tensor(step)})
    newest = run.dir / "checkpoints" / "ckpt_000002.pt"
    newest.write_bytes(newest.read_bytes()[:-10])  # truncated
    with pytest.warns(UserWarning, match=r"skipping unreadable checkpoint ckpt_000002\.pt.*SHA-256 mismatch"):
        r2 = RecipeRun("toy", cfg_for(tmp_path), run_dir=run.dir, resume=True, ckpt_format="toy/1")
    assert r2.state["step"] == 1 and r2.resumed_from.name == "ckpt_000001.pt"
    with pytest.raises(Exception, match="format 'toy/1', this recipe writes 'other/1'"):
        RecipeRun("toy", cfg_for(tmp_path), run_dir=run.dir, resume=True, ckpt_format="other/1")
    checksum_path(run.dir / "checkpoints" / "ckpt_000001.pt").unlink()
    with pytest.warns(UserWarning), pytest.raises(FileNotFoundError, match=r"no valid checkpoint .*\(2 found, none verifies\)"):
        RecipeRun("toy", cfg_for(tmp_path), run_dir=run.dir, resume=True)


@pytest.mark.parametrize("sig, code", [(signal.SIGTERM, 143), (signal.SIGINT, 130)])
def test_signals_set_the_stop_flag_and_the_exit_code(tmp_path, sig, code):
    before = signal.getsignal(sig)
    with RecipeRun("toy", cfg_for(tmp_path)) as run:
        assert not run.should_stop()
        os.kill(os.getpid(), sig)
        assert run.should_stop() and run.stop_requested == signal.Signals(sig).name
        with pytest.raises(KeyboardInterrupt):  # a second signal does not wait for the loop
            os.kill(os.getpid(), sig)
        s = run.finish({"step": 1})
    assert s["stopped"] == "interrupted" and s["exit_code"] == code
    assert signal.getsignal(sig) is before


# ============================================================================ config
def test_config_strict_keys_types_and_suggestions():
    cfg = load_config(ES_YAML, ["es.lr=5e-6", "validation.days=[[7,3],[7,8]]", "init_policy=models:/x@champion", "train.max_wall_time_s=60"])
    assert cfg["es"]["lr"] == 5e-6 and cfg["validation"]["days"] == [[7, 3], [7, 8]] and cfg["init_policy"] == "models:/x@champion"
    assert load_config(ES_YAML, ["es.lr=1"])["es"]["lr"] == 1.0 and isinstance(load_config(ES_YAML, ["es.lr=1"])["es"]["lr"], float)
    for ov, msg in [
        ("es.lrr=1", "did you mean 'es.lr'"),
        ("lr=1", "did you mean 'es.lr'"),
        ("es.population_size=abc", "expected an integer"),
        ("es.population_size=2.5", "expected an integer"),
        ("policy.hidden=8", "expected a list"),
        ("tracking.enabled=yes", "expected a boolean"),
        ("es.lr=1e-5,1e-6", "run with -m"),
        ("es.lr=[1,", "cannot parse"),
    ]:
        with pytest.raises(ConfigError, match=msg) as e:
            load_config(ES_YAML, [ov])
        assert "\n" not in str(e.value)
    assert load_config(ES_YAML, ["+extra.key=3"])["extra"]["key"] == 3  # adding is explicit
    assert load_config(ES_YAML, ["tracking.register_name=null"])["tracking"]["register_name"] is None
    assert suggest("train.generation", ["train.generations", "es.lr"]) == "train.generations"


def test_sweeps_and_key_listing():
    assert sweep_jobs(["es.lr=1e-5,5e-6,1e-6", "seed=3"]) == [["es.lr=1e-05", "seed=3"], ["es.lr=5e-06", "seed=3"], ["es.lr=1e-06", "seed=3"]]
    keys = describe_keys(ES_YAML)
    assert "es.lr = 0.01  # Adam step size" in keys and "validation.days = " in keys


# ============================================================================ validation protocol
def test_validation_scores_any_observation_to_action_callable():
    from torchrl_bldg.envs import BuildingEnv
    from torchrl_bldg.evaluation.validation import Validation

    env = BuildingEnv(1, mode="train", seed=0)
    val = Validation(env, days=[(7, 2), (7, 7)], dr_seed=7)
    assert val.n_cases == 4 and int(val.is_dr.sum()) == 2 and val.env_steps == 4 * 288
    pol = PolicyMLP(seed=0)
    m = val.evaluate(pol)  # a module: its deterministic act is used, not forward
    assert m == val.evaluate(pol.act)
    assert set(m) >= {"cost", "cost_dr", "cost_nodr", "discomfort_dr", "energy_nodr", "peak_power", "dr_violation_dr"}
    assert m["cost"] == pytest.approx((m["cost_dr"] + m["cost_nodr"]) / 2)
    # full-off vs full-on airflow: the energy metric orders them as physics says
    off = val.evaluate(lambda obs: torch.full((obs.shape[0], 6), -1.0, dtype=obs.dtype))
    on = val.evaluate(lambda obs: torch.ones(obs.shape[0], 6, dtype=obs.dtype))
    assert on["energy"] > off["energy"]
    rb = val.rule_based()
    assert rb["cost_dr"] > rb["cost_nodr"] > 0  # DR penalties
    assert val.protocol_id() == Validation(env, days=[(7, 2), (7, 7)], dr_seed=7).protocol_id() != Validation(env, days=[(7, 2)], dr_seed=7).protocol_id()
