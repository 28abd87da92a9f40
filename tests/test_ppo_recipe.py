"""recipes/ppo.py as a user runs it: SIGTERM → checkpoint + exit 143 → --resume equals an
uninterrupted run; a warm start acts exactly like its ES policy; config errors before any
run folder; the parallelism ablation composes as a sweep."""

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
import yaml

from torchrl_bldg.harness import ConfigError, sweep_jobs
from torchrl_bldg.tracking import latest_valid_checkpoint, load_policy, save_policy

ROOT = Path(__file__).resolve().parents[1]
RECIPE = ROOT / "recipes" / "ppo.py"
sys.path.insert(0, str(RECIPE.parent))
import ppo as ppo_recipe  # noqa: E402

TINY = [
    "model.hidden=[16,8]",
    "ppo.num_envs=4",
    "ppo.steps_per_env=96",
    "ppo.epochs=1",
    "ppo.minibatch_size=128",
    "ppo.value_warmup_batches=1",
    "ppo.actor_lr=1e-3",
    "train.total_env_steps=2304",  # 6 batches of 4 x 96
    "train.eval_every=2",
    "train.checkpoint_every=1",
    "validation.days=[[7,2]]",
    "tracking.enabled=false",
]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def tiny_cfg(tmp_path, *extra):
    return ppo_recipe.load_config(ppo_recipe.DEFAULT_CONFIG, [*TINY, f"output_dir={tmp_path}", *extra])


def final_state(run_dir: Path) -> dict:
    _, ckpt, skipped = latest_valid_checkpoint(run_dir / "checkpoints")
    assert not skipped
    return ckpt


def test_sigterm_checkpoint_and_resume_equal_uninterrupted_run(tmp_path):
    ref = ppo_recipe.train(tiny_cfg(tmp_path, "run_name=ref"), progress=False)
    assert ref["stopped"] == "completed" and ref["batches"] == 6 and ref["exit_code"] == 0

    run_dir = tmp_path / "killed"
    proc = subprocess.Popen(
        [sys.executable, str(RECIPE), *TINY, f"output_dir={tmp_path}", "run_name=killed", "--no-progress"],
        env=ENV,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
    )
    t0 = time.time()
    while not list((run_dir / "checkpoints").glob("ckpt_*.pt")):
        assert proc.poll() is None, proc.stdout.read().decode()[-3000:]
        assert time.time() - t0 < 240, "no checkpoint appeared"
        time.sleep(0.05)
    proc.send_signal(signal.SIGTERM)
    out = proc.communicate(timeout=120)[0].decode()
    assert proc.returncode == 143, out[-3000:]
    s = json.loads((run_dir / "summary.json").read_text())
    assert s["stopped"] == "interrupted" and s["signal"] == "SIGTERM" and s["batches"] < 6

    saved = yaml.safe_load((run_dir / "config.yaml").read_text())
    resumed = ppo_recipe.train(ppo_recipe.load_config(saved=saved), run_dir=run_dir, resume=True, progress=False)
    assert resumed["stopped"] == "completed" and resumed["batches"] == 6
    a, b = final_state(tmp_path / "ref"), final_state(run_dir)
    assert a["run"]["iteration"] == b["run"]["iteration"] == 6 and a["run"]["env_steps"] == b["run"]["env_steps"]
    for k, v in a["actor_critic"].items():
        assert torch.equal(v, b["actor_critic"][k]), k
    for k in ("exp_avg", "exp_avg_sq"):
        for i, st in a["optimizer"]["state"].items():
            assert torch.equal(st[k], b["optimizer"]["state"][i][k])
        assert a["optimizer"]["state"][0]["step"] == b["optimizer"]["state"][0]["step"]
    assert resumed["validation"] == ref["validation"]
    # the saved policies are PPOActorCritic in the one registry format
    pol = load_policy(run_dir / "policy")
    assert type(pol).__name__ == "PPOActorCritic"


def test_warm_start_from_es_policy_folder_acts_like_it(tmp_path):
    from torchrl_bldg.modules import PolicyMLP

    es = PolicyMLP(out_dim=6, hidden=(16, 8), seed=5)
    save_policy(es, tmp_path / "es_policy", meta={"recipe": "es", "env_steps": 1234})
    s = ppo_recipe.train(
        tiny_cfg(
            tmp_path, "run_name=ws", f"init_policy={tmp_path / 'es_policy'}", "train.total_env_steps=384"
        ),  # offset: the policy's meta
        progress=False,
    )
    # batch 1 is value warm-up: the actor is still the ES policy, so validation costs agree exactly
    assert s["start_validation"] == s["validation"]
    assert s["env_steps"] == 1234 + 384 and s["init"].startswith("es:")
    pol = load_policy(tmp_path / "ws" / "policy")
    x = torch.randn(64, 108) * 2
    torch.testing.assert_close(pol.act(x), es.act(x), rtol=0, atol=0)
    rows = [json.loads(line) for line in (tmp_path / "ws" / "tracking" / "metrics.jsonl").read_text().splitlines()]
    steps = sorted({r["step"] for r in rows})
    assert steps[0] == 1234, "the PPO curve starts where ES ended"
    assert (
        yaml.safe_load((tmp_path / "ws" / "config.yaml").read_text())["train"]["env_steps_offset"] == 1234
    )  # a resume keeps it
    s0 = ppo_recipe.train(
        tiny_cfg(
            tmp_path,
            "run_name=ws0",
            f"init_policy={tmp_path / 'es_policy'}",
            "train.total_env_steps=384",
            "train.env_steps_offset=0",
        ),
        progress=False,
    )
    assert s0["env_steps"] == 384, "an explicit offset wins over the policy's meta"
    keys = set().union(*(r["metrics"] for r in rows))
    for k in (
        "val/cost_dr",
        "val/cost_nodr",
        "ppo/kl",
        "ppo/clip_fraction",
        "ppo/entropy",
        "ppo/value_loss",
        "ppo/explained_variance",
    ):
        assert k in keys, k


def val_steps_logged(run_dir: Path) -> list[int]:
    rows = [json.loads(line) for line in (run_dir / "tracking" / "metrics.jsonl").read_text().splitlines()]
    return sorted(r["step"] for r in rows if "val/cost" in r["metrics"])


def test_eval_every_env_steps_spaces_validations_by_frames(tmp_path):
    # 6 batches of 384 frames: a validation at start, at each crossing of 1000 frames, at the end
    s = ppo_recipe.train(tiny_cfg(tmp_path, "run_name=every", "train.eval_every_env_steps=1000"), progress=False)
    assert s["stopped"] == "completed" and s["batches"] == 6
    assert val_steps_logged(tmp_path / "every") == [0, 1152, 2304]
    ppo_recipe.train(tiny_cfg(tmp_path, "run_name=batches", "train.total_env_steps=1152"), progress=False)
    assert val_steps_logged(tmp_path / "batches") == [0, 768, 1152]  # eval_every=2 batches, then the end
    with pytest.raises(ConfigError, match="eval_every_env_steps"):
        ppo_recipe.train(tiny_cfg(tmp_path, "run_name=bad", "train.eval_every_env_steps=0"), progress=False)


def test_config_errors_before_any_run_folder(tmp_path):
    with pytest.raises(ConfigError, match="num_workers"):
        ppo_recipe.train(tiny_cfg(tmp_path, "run_name=bad", "ppo.num_workers=3"), progress=False)
    with pytest.raises(ConfigError, match="task.name"):
        ppo_recipe.train(tiny_cfg(tmp_path, "run_name=bad", "task.name=tracking"), progress=False)
    assert not (tmp_path / "bad").exists()
    # the parallelism ablation (paper Fig. 3) is a sweep over ppo.num_envs under one budget
    jobs = sweep_jobs(["ppo.num_envs=1,8,64,512", "train.total_env_steps=2000000"])
    assert [j[0] for j in jobs] == [f"ppo.num_envs={n}" for n in (1, 8, 64, 512)]


def test_lr_schedule_decays_both_learning_rates_batch_by_batch(tmp_path):
    s = ppo_recipe.train(
        tiny_cfg(tmp_path, "run_name=lin", "ppo.lr_schedule=linear", "ppo.lr_final=0.5", "ppo.critic_lr=2e-3"),
        progress=False,
    )
    assert s["stopped"] == "completed" and s["batches"] == 6
    rows = [json.loads(line)["metrics"] for line in (tmp_path / "lin" / "tracking" / "metrics.jsonl").open()]
    actor = [r["ppo/actor_lr"] for r in rows if "ppo/actor_lr" in r]
    critic = [r["ppo/critic_lr"] for r in rows if "ppo/critic_lr" in r]
    # from the configured rate at the first batch to half of it at the sixth, in five equal steps
    assert actor == pytest.approx([1e-3 * (1 - 0.1 * k) for k in range(6)])
    assert critic == pytest.approx([2e-3 * (1 - 0.1 * k) for k in range(6)])
    cos = ppo_recipe.load_config(ppo_recipe.DEFAULT_CONFIG, ["ppo.lr_schedule=cosine"]).ppo
    assert cos.lrs_at(0, 11)[0] == pytest.approx(5e-5) and cos.lrs_at(10, 11)[0] == pytest.approx(5e-6)
    assert cos.lrs_at(5, 11)[0] == pytest.approx(0.55 * 5e-5)  # the cosine's midpoint is the mean
    with pytest.raises(ConfigError, match="lr_schedule='exp'"):
        ppo_recipe.train(tiny_cfg(tmp_path, "run_name=bad", "ppo.lr_schedule=exp"), progress=False)
    with pytest.raises(ConfigError, match="lr_final=0"):
        ppo_recipe.train(tiny_cfg(tmp_path, "run_name=bad", "ppo.lr_final=0"), progress=False)
    assert not (tmp_path / "bad").exists()
