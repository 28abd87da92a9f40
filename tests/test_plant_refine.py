"""recipes/plant_refine.py: a round on the real EnergyPlus plant at toy size — the policy's July days
on the plant enter the refit (and only July days may), the round's ROM records its data and the
policy behind it, the fine-tuned policy starts from the round's policy on the new ROM, and a
resumed run keeps its finished rounds."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import yaml

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
import plant_refine  # noqa: E402

from torchrl_bldg.harness import ConfigError  # noqa: E402


def test_only_july_training_days_may_enter_a_refit():
    with pytest.raises(ConfigError, match=r"only July training days"):
        plant_refine.load_config(overrides=["days=[[8,2]]"])


@pytest.mark.slow
def test_one_round_on_the_plant(tmp_path):
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.data.dataset import BuildingDataset
    from torchrl_bldg.envs import default_rom
    from torchrl_bldg.generation.refine import read_round_days
    from torchrl_bldg.modules import PolicyMLP
    from torchrl_bldg.tracking import save_policy

    pol = save_policy(PolicyMLP(seed=0), tmp_path / "start", meta={"env_steps": 100})
    over = [
        f"init_policy={pol}",
        f"output_dir={tmp_path}",
        "run_name=r",
        "rounds=1",
        "days=[[7,11]]",
        "lead_days=1",
        "refit_max_iter=3",
        "num_workers=1",
        "tracking.enabled=false",
        "finetune=['dpc.steps=1','dpc.episodes_per_step=4','dpc.warmup_steps=0','validation.days=[[7,2]]']",
    ]
    s = plant_refine.train(plant_refine.load_config(overrides=over), progress=False)
    assert s["stopped"] == "completed" and len(s["rounds"]) == 1
    r1 = s["rounds"][0]
    data = Path(r1["dataset"])
    days = read_round_days(data)
    assert len(days) == 2 and all(
        int(d["month"].iat[1]) == 7 and int(d["day"].iat[1]) == 11 for d in days
    )  # no DR / DR
    rom = ARXParams.load(data / "rom.json")
    assert rom.meta["round"] == 1 and rom.meta["policy"] == str(pol) and len(rom.meta["closed_loop_values_sha256"]) == 2
    assert rom.meta["closed_loop_days"] == ["07-11", "07-11"] and not (rom.a == default_rom().a).all()
    assert BuildingDataset.load(data).meta["traces"] == BuildingDataset.default().meta["traces"]
    dpc = json.loads((tmp_path / "r" / "round1" / "dpc" / "summary.json").read_text())
    assert dpc["init_policy"] == str(pol) and dpc["env_steps"] == 100 + 4 * 288
    assert yaml.safe_load((tmp_path / "r" / "round1" / "dpc" / "config.yaml").read_text())["task"]["dataset"] == str(
        data
    )
    # a resumed run keeps round 1 (its ROM and data) and runs nothing again
    s2 = plant_refine.train(
        plant_refine.load_config(overrides=over), run_dir=tmp_path / "r", resume=True, progress=False
    )
    assert s2["rounds"][0] == r1
