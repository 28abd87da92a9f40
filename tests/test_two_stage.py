"""recipes/two_stage.py end to end at toy size with a real MLflow store: ES → registry → PPO
(parent run with two child runs, bldg-es / bldg-ppo with champion and last), and
``load_policy("models:/bldg-ppo@champion")`` in a fresh process gives the same test-day costs
as the in-process policy; ``local=dpc``: ES → registry → DPC the same way."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
import two_stage  # noqa: E402

EVAL = """
import json, sys, torch
from torchrl_bldg.data.dr import evaluation_cases
from torchrl_bldg.envs import BuildingEnv
from torchrl_bldg.tracking import load_policy
pol = load_policy(sys.argv[1], tracking_uri=sys.argv[2])
env = BuildingEnv(1, mode="train", seed=0)
out = env.evaluate_policy(pol.act, env.cases_to_td(evaluation_cases(days=[(8, 1), (8, 2)])))
print(json.dumps({"class": type(pol).__name__, "cost": out["cost"].tolist()}))
"""


def test_two_stage_registry_handover_and_fresh_process_load(tmp_path):
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = two_stage.load_config(
        two_stage.DEFAULT_CONFIG,
        [
            f"output_dir={tmp_path}",
            "run_name=toy",
            "local=ppo",
            f"tracking.tracking_uri={uri}",
            "es.generations=2",
            "es.population_size=4",
            "es.overrides=['policy.hidden=[16,8]','es.episodes_per_member=1','train.eval_every=1','train.checkpoint_every=1']",
            "ppo.total_env_steps=768",
            "ppo.overrides=['ppo.num_envs=4','ppo.steps_per_env=96','ppo.epochs=1','ppo.minibatch_size=128','ppo.value_warmup_batches=1','ppo.actor_lr=1e-3','train.eval_every=1']",
            "validation.days=[[7,2]]",
        ],
    )
    s = two_stage.train(cfg, progress=False)
    assert s["stopped"] == "completed" and s["exit_code"] == 0, s
    es_s, ppo_s = s["es"], s["ppo"]
    # PPO started from the ES policy read back from the registry, on the ES env-step axis
    assert ppo_s["init"] == f"es:models:/bldg-es/{es_s['registered']['best_version']}"
    assert ppo_s["env_steps"] == es_s["env_steps"] + 768
    for k in ("improvement_pct_cost_dr", "improvement_pct_cost_nodr", "es_wall_time_s", "ppo_wall_time_s"):
        assert k in s
    # the start of PPO is exactly the ES champion (the warm start changes nothing before updates)
    assert ppo_s["start_validation"]["cost"] == es_s["best"]["validation"]["cost"]

    from mlflow.tracking import MlflowClient

    c = MlflowClient(tracking_uri=uri)
    parent = c.get_run(s["mlflow_run_id"])
    children = {
        c.get_run(r).data.tags.get("mlflow.parentRunId") for r in (es_s["mlflow_run_id"], ppo_s["mlflow_run_id"])
    }
    assert children == {parent.info.run_id}
    # the analysis finds both stages of the parent by their stage tags (Fig. 2's curves)
    from analysis.sources import Runs

    found = Runs(uri).two_stage()
    assert found["parent"].info.run_id == parent.info.run_id
    assert found["es"].info.run_id == es_s["mlflow_run_id"] and found["ppo"].info.run_id == ppo_s["mlflow_run_id"]
    for name in ("bldg-es", "bldg-ppo"):
        assert c.get_model_version_by_alias(name, "champion") and c.get_model_version_by_alias(name, "last")

    # in-process policy vs models:/bldg-ppo@champion loaded in a fresh process
    from torchrl_bldg.data.dr import evaluation_cases
    from torchrl_bldg.envs import BuildingEnv
    from torchrl_bldg.tracking import load_policy

    champ = c.get_model_version_by_alias("bldg-ppo", "champion")
    local = load_policy(Path(ppo_s["run_dir"]) / ("policy_best" if champ.tags.get("role") == "best" else "policy"))
    env = BuildingEnv(1, mode="train", seed=0)
    ref = env.evaluate_policy(local.act, env.cases_to_td(evaluation_cases(days=[(8, 1), (8, 2)])))["cost"]
    env_vars = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1"}
    out = subprocess.run(
        [sys.executable, "-c", EVAL, "models:/bldg-ppo@champion", uri],
        env=env_vars,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    got = json.loads(out.stdout.strip().splitlines()[-1])
    assert got["class"] == "PPOActorCritic"
    torch.testing.assert_close(torch.tensor(got["cost"]), ref, rtol=0, atol=0)


def test_two_stage_local_dpc_starts_from_the_registered_es_policy(tmp_path):
    """local=dpc: the DPC stage reads the ES policy from the registry, continues ES's env-step
    axis, starts exactly at the ES champion's validation cost and registers bldg-dpc."""
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = two_stage.load_config(
        two_stage.DEFAULT_CONFIG,
        [
            f"output_dir={tmp_path}",
            "run_name=toy",
            "local=dpc",
            f"tracking.tracking_uri={uri}",
            "es.generations=2",
            "es.population_size=4",
            "es.overrides=['policy.hidden=[16,8]','es.episodes_per_member=1','train.eval_every=1','train.checkpoint_every=1']",
            "dpc.steps=2",
            "dpc.overrides=['dpc.episodes_per_step=4','dpc.warmup_steps=0','train.eval_every=1']",
            "validation.days=[[7,2]]",
        ],
    )
    s = two_stage.train(cfg, progress=False)
    assert s["stopped"] == "completed" and s["exit_code"] == 0, s
    assert s["local"] == "dpc" and "ppo" not in s
    es_s, dpc_s = s["es"], s["dpc"]
    assert dpc_s["init_policy"] == f"models:/bldg-es/{es_s['registered']['best_version']}"
    assert dpc_s["env_steps"] == es_s["env_steps"] + 2 * 4 * 288
    assert s["local_validation"] == dpc_s["best"]["validation"]
    from mlflow.tracking import MlflowClient

    c = MlflowClient(tracking_uri=uri)
    assert c.get_run(dpc_s["mlflow_run_id"]).data.tags.get("mlflow.parentRunId") == s["mlflow_run_id"]
    hist = sorted(c.get_metric_history(dpc_s["mlflow_run_id"], "val/cost"), key=lambda m: m.step)
    assert hist[0].step == es_s["env_steps"]
    assert abs(hist[0].value - es_s["best"]["validation"]["cost"]) < 1e-9  # the warm start is exact
    assert c.get_model_version_by_alias("bldg-dpc", "champion") and c.get_model_version_by_alias("bldg-dpc", "last")


@pytest.mark.slow
def test_the_paper_preset_runs_at_tiny_scale_on_a_local_ray_cluster(tmp_path):
    """``preset=paper`` (ES on the Ray backend, PPO with several collector processes and the
    paper's lr) composes and runs end to end, shrunk to toy sizes by explicit overrides."""
    pytest.importorskip("ray")
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    cfg = two_stage.load_config(
        two_stage.DEFAULT_CONFIG,
        [
            "preset=paper",
            f"output_dir={tmp_path}",
            "run_name=paper",
            f"tracking.tracking_uri={uri}",
            "es.generations=2",
            "es.population_size=4",
            "budget.es_wall_time_s=120",
            "budget.ppo_wall_time_s=120",
            "es.overrides=['backend.name=ray','backend.num_actors=2','es.episodes_per_member=1','policy.hidden=[16,8]','train.eval_every=1']",
            "ppo.total_env_steps=384",
            "ppo.overrides=['ppo.actor_lr=5e-6','ppo.num_workers=2','ppo.num_envs=4','ppo.steps_per_env=96','ppo.epochs=1','ppo.minibatch_size=128','ppo.value_warmup_batches=0']",
            "validation.days=[[7,2]]",
        ],
    )
    assert cfg.preset == "paper" and cfg.local == "ppo" and cfg.budget.es_wall_time_s == 120
    s = two_stage.train(cfg, progress=False)
    assert s["stopped"] == "completed" and s["exit_code"] == 0, s
    es_cfg = yaml.safe_load((tmp_path / "paper" / "es" / "config.yaml").read_text())
    ppo_cfg = yaml.safe_load((tmp_path / "paper" / "ppo" / "config.yaml").read_text())
    assert es_cfg["backend"]["name"] == "ray" and es_cfg["backend"]["num_actors"] == 2
    assert ppo_cfg["ppo"]["actor_lr"] == 5e-6 and ppo_cfg["ppo"]["num_workers"] == 2
    assert s["ppo"]["env_steps"] == s["es"]["env_steps"] + 384
    # the preset as shipped: the paper's sizes
    paper = two_stage.load_config(two_stage.DEFAULT_CONFIG, ["preset=paper"])
    assert paper.es.population_size == 683 and "backend.name=ray" in paper.es.overrides
    assert "ppo.actor_lr=5e-6" in paper.ppo.overrides and paper.budget.ppo_wall_time_s == 4 * 3600
