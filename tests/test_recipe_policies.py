"""python -m torchrl_bldg.harness.policies: each seed's best policy as an evaluation entry
(``<learner>#s<seed>=runs:/<id>/policy_best``), refused for unfinished runs and wrong seeds."""

import json

import pytest
import yaml

from torchrl_bldg.harness.policies import main, seed_entry


def run_folder(root, name, seed, stopped="completed", run_id="abc", online=True):
    d = root / name
    d.mkdir(parents=True)
    (d / "config.yaml").write_text(yaml.safe_dump({"seed": seed, "run_name": name}))
    (d / "summary.json").write_text(
        json.dumps({"stopped": stopped, "mlflow_run_id": run_id, "tracking_online": online})
    )
    (d / "policy_best").mkdir()
    return d


def test_entries_per_seed_with_extras(tmp_path, capsys):
    for s in (0, 1):
        run_folder(tmp_path, f"ppo-s{s}", s, run_id=f"id{s}")
    run_folder(tmp_path, "dpc-s0", 0, online=False)
    run_folder(tmp_path, "dpc-s1", 1, stopped="max_wall_time", run_id="d1")
    assert (
        main(
            [
                f"RL-PPO={tmp_path}/ppo-s{{seed}}",
                f"ES→DPC={tmp_path}/dpc-s{{seed}}",
                "--seeds",
                "0",
                "1",
                "--with",
                "mpc-rom",
                "rule-based",
            ]
        )
        == 0
    )
    out = json.loads(capsys.readouterr().out)
    assert out == [
        "RL-PPO#s0=runs:/id0/policy_best",
        "RL-PPO#s1=runs:/id1/policy_best",
        f"ES→DPC#s0={tmp_path}/dpc-s0/policy_best",  # trained offline: the folder's copy
        "ES→DPC#s1=runs:/d1/policy_best",
        "mpc-rom",
        "rule-based",
    ]


def test_unfinished_runs_wrong_seeds_and_bad_arguments_are_refused(tmp_path):
    run_folder(tmp_path, "a", 0, stopped="interrupted")
    b = run_folder(tmp_path, "b", 3)
    with pytest.raises(ValueError, match="interrupted"):
        seed_entry("RL-ES", tmp_path / "a", 0)
    with pytest.raises(ValueError, match="not a run of seed 1"):
        seed_entry("RL-ES", b, 1)
    with pytest.raises(FileNotFoundError, match="no such run folder"):
        seed_entry("RL-ES", tmp_path / "missing", 0)
    (tmp_path / "cut").mkdir()
    with pytest.raises(FileNotFoundError, match="did not finish"):
        seed_entry("RL-ES", tmp_path / "cut", 0)
    with pytest.raises(ValueError, match="with \\{seed\\}"):
        main([f"RL-ES={b}", "--seeds", "3"])
    with pytest.raises(ValueError, match="appears twice"):
        main([f"RL-ES={tmp_path}/{{seed}}", "--seeds", "3", "3"])
