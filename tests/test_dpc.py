"""DPC (torchrl_bldg.dpc + recipes/dpc.py): the gradient step lowers the training cost it
differentiates, the lr schedule is what it says, a killed and resumed run equals an
uninterrupted one bit for bit, and bad configs are refused before a run folder exists."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
import torch

from torchrl_bldg.dpc import DPC, DPCConfig
from torchrl_bldg.harness import ConfigError
from torchrl_bldg.modules import PolicyMLP
from torchrl_bldg.tracking import latest_valid_checkpoint, load_policy

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
import dpc as dpc_recipe  # noqa: E402

SMALL = [
    "policy.hidden=[32,16]",
    "dpc.episodes_per_step=4",
    "dpc.steps=4",
    "dpc.warmup_steps=0",
    "train.eval_every=2",
    "train.checkpoint_every=2",
    "validation.days=[[7,3]]",
    "tracking.enabled=false",
]


def test_schedule_shapes():
    d = DPC(PolicyMLP(hidden=(8,), seed=0), DPCConfig(lr=1e-3, lr_final=1e-4, steps=11, warmup_steps=0))
    assert d.lr_at(0) == pytest.approx(1e-3) and d.lr_at(10) == pytest.approx(1e-4)
    assert d.lr_at(5) == pytest.approx(0.5 * (1e-3 + 1e-4))  # cosine midpoint
    lin = DPC(
        PolicyMLP(hidden=(8,), seed=0), DPCConfig(lr=1e-3, lr_final=0.0, steps=5, schedule="linear", warmup_steps=2)
    )
    assert (
        lin.lr_at(0) == pytest.approx(1e-4)
        and lin.lr_at(2) == pytest.approx(1e-3)
        and lin.lr_at(4) == pytest.approx(0.0)
    )
    with pytest.raises(ValueError, match="schedule"):
        DPCConfig(schedule="step")
    with pytest.raises(ValueError, match="bptt_truncation"):
        DPCConfig(bptt_truncation=0)


def test_gradient_steps_lower_the_cost_of_fixed_days(make_env):
    """On a fixed batch of days, a few clipped Adam steps on the differentiated cost lower it."""
    torch.manual_seed(0)
    env = make_env(6, mode="train", seed=3)
    cases = env.sample_cases(6)
    policy = PolicyMLP(hidden=(32, 16), seed=1)
    dpc = DPC(
        policy, DPCConfig(lr=3e-3, lr_final=3e-3, schedule="constant", steps=8, episodes_per_step=6, grad_clip=1.0)
    )
    before = float(env.evaluate_policy(policy.act, cases).get("cost").mean())
    for _ in range(8):
        loss, _ = dpc.loss(env, cases)
        dpc.optimizer.zero_grad()
        loss.backward()
        torch.nn.utils.clip_grad_norm_(policy.parameters(), 1.0)
        dpc.optimizer.step()
    after = float(env.evaluate_policy(policy.act, cases).get("cost").mean())
    assert after < 0.9 * before, (before, after)


def test_step_draws_training_days_and_reports(make_env):
    env = make_env(4, mode="train", seed=0)
    dpc = DPC(PolicyMLP(hidden=(16,), seed=0), DPCConfig(steps=3, episodes_per_step=4, bptt_truncation=24))
    s = dpc.step(env)
    assert s["env_steps"] == 4 * 288 and dpc.iteration == 1
    assert math.isfinite(s["loss"]) and s["grad_norm"] > 0 and s["cost_mean"] > 0


def test_resume_equals_uninterrupted_run(tmp_path):
    full = dpc_recipe.train(
        dpc_recipe.load_config(dpc_recipe.DEFAULT_CONFIG, [*SMALL, f"output_dir={tmp_path}", "run_name=full"]),
        progress=False,
    )
    cfg = dpc_recipe.load_config(dpc_recipe.DEFAULT_CONFIG, [*SMALL, f"output_dir={tmp_path}", "run_name=cut"])
    part = dpc_recipe.train(cfg, stop_after=2, progress=False)
    assert part["stopped"] == "stop_after" and part["iteration"] == 2
    rest = dpc_recipe.train(cfg, run_dir=tmp_path / "cut", resume=True, progress=False)
    assert rest["iteration"] == 4 and rest["env_steps"] == full["env_steps"]
    _, a, _ = latest_valid_checkpoint(tmp_path / "full" / "checkpoints")
    _, b, _ = latest_valid_checkpoint(tmp_path / "cut" / "checkpoints")
    for k, v in a["dpc"]["policy"].items():
        assert torch.equal(v, b["dpc"]["policy"][k]), k
    assert rest["validation"]["cost"] == full["validation"]["cost"]
    # the saved best policy loads through the one registry format and acts like the run's
    pol = load_policy(tmp_path / "full" / "policy_best")
    assert isinstance(pol, PolicyMLP) and pol.hidden == (32, 16)


def test_bad_config_is_refused_before_any_folder(tmp_path):
    for bad in ("dpc.lr=0", "dpc.schedule=step", "dpc.bptt_truncation=0", "task.name=tracking"):
        with pytest.raises((ConfigError, ValueError)):
            dpc_recipe.train(
                dpc_recipe.load_config(dpc_recipe.DEFAULT_CONFIG, [*SMALL, f"output_dir={tmp_path}", bad]),
                progress=False,
            )
    assert not any(tmp_path.iterdir())


def test_training_over_a_rom_ensemble_validates_nominal_and_the_ensemble_mean(tmp_path):
    """``task.rom_ensemble=<file>``: every training episode runs one member; validation stays on the
    nominal ROM (``cost``: the same number a nominal-only run validates the same policy with) and
    adds the members' mean (``ensemble_cost``); the policy records the ensemble it trained on."""
    import json

    import numpy as np

    from torchrl_bldg.building.rom import ARXParams, save_rom_ensemble
    from torchrl_bldg.envs import default_rom

    nominal = default_rom()
    members = [ARXParams(nominal.a, nominal.b, nominal.offset + 0.02 * k, nominal.c_p) for k in (-1, 1, 2)]
    path = tmp_path / "rom_ensemble.json"
    save_rom_ensemble(members, path, {"why": "test"})
    over = [*SMALL, f"output_dir={tmp_path}", "dpc.steps=1", f"task.rom_ensemble={path}"]
    s = dpc_recipe.train(dpc_recipe.load_config(dpc_recipe.DEFAULT_CONFIG, [*over, "run_name=ens"]), progress=False)
    v0 = s["start_validation"]
    assert {"ensemble_cost", "ensemble_cost_dr", "ensemble_cost_nodr"} <= set(v0)
    assert v0["ensemble_cost"] != v0["cost"] and np.isfinite(v0["ensemble_cost"])
    ref = dpc_recipe.train(
        dpc_recipe.load_config(dpc_recipe.DEFAULT_CONFIG, [*over[:-1], "run_name=nominal"]), progress=False
    )
    assert ref["start_validation"]["cost"] == v0["cost"], "the nominal validation of the same initial policy"
    assert "ensemble_cost" not in ref["start_validation"]
    meta = json.loads((tmp_path / "ens" / "policy_best" / "policy.json").read_text())["meta"]
    assert meta["rom_ensemble"] == str(path)


def test_resume_from_a_normalized_es_parent_rebuilds_its_normalizer(tmp_path):
    """An ES policy with a running observation normalizer (policy.obs_norm, the ES default) warm-starts
    DPC; a cut run resumes with that architecture and the normalizer stays as the parent trained it."""
    from torchrl_bldg.tracking import save_policy

    parent = PolicyMLP(obs_dim=108, hidden=(32, 16), seed=3, obs_norm=True)
    with torch.no_grad():
        parent.obs_mean.copy_(torch.randn(108) * 0.1)
        parent.obs_std.copy_(torch.rand(108) + 0.5)
    save_policy(parent, tmp_path / "parent")
    over = [*SMALL, f"output_dir={tmp_path}", f"init_policy={tmp_path / 'parent'}"]
    full = dpc_recipe.train(dpc_recipe.load_config(dpc_recipe.DEFAULT_CONFIG, [*over, "run_name=full"]), progress=False)
    cfg = dpc_recipe.load_config(dpc_recipe.DEFAULT_CONFIG, [*over, "run_name=cut"])
    dpc_recipe.train(cfg, stop_after=2, progress=False)
    rest = dpc_recipe.train(cfg, run_dir=tmp_path / "cut", resume=True, progress=False)
    assert rest["iteration"] == 4 and rest["validation"]["cost"] == full["validation"]["cost"]
    pol = load_policy(tmp_path / "cut" / "policy")
    assert pol.obs_norm and torch.equal(pol.obs_std, parent.obs_std) and torch.equal(pol.obs_mean, parent.obs_mean)
