"""The shipped pretrained policies (``pretrained:es-dpc``, ``pretrained:es-ppo``): each loads verified, reproduces
the reference cost its manifest records on one test day, registers in MLflow and loads back identical, and is
refused when edited or evaluated on another building."""

from __future__ import annotations

import json
import shutil

import pytest
import torch
from conftest import shipped_assets_complete

from torchrl_bldg.data import pretrained as pt
from torchrl_bldg.data.dataset import DatasetError

pytestmark = pytest.mark.skipif(
    not shipped_assets_complete() or not pt.read_manifest().get("policies"),
    reason="the pretrained policies belong to the shipped dataset (absent, or the synthetic building is forced)",
)
NAMES = sorted(pt.PRETRAINED)


def test_every_pretrained_policy_is_shipped_with_its_provenance():
    manifest = pt.read_manifest()
    assert sorted(manifest["policies"]) == NAMES
    for name, e in manifest["policies"].items():
        assert e["size_bytes"] < 2_000_000, name  # small enough to ship in the package
        assert e["trained_on"] == pt.training_digests(pt.BuildingDataset.default()), name
        assert e["trained_by"]["command"].startswith("python recipes/"), name
        assert set(e["reference"]["cost"]) and all(v > 0 for v in e["reference"]["cost"].values()), name


@pytest.mark.parametrize("name", NAMES)
def test_pretrained_policy_reproduces_its_reference_cost_on_one_test_day(name):
    """The known answer: the cost on the ROM the manifest recorded when the policy was packaged."""
    from torchrl_bldg.harness.pretrained import reference_cost
    from torchrl_bldg.tracking import load_policy

    policy = load_policy(f"pretrained:{name}", action_dim=6)
    got, want = reference_cost(policy), pt.read_manifest()["policies"][name]["reference"]["cost"]
    assert sorted(got) == sorted(want)
    for label in want:
        assert got[label] == pytest.approx(want[label], rel=1e-5), (name, label)


def _tmp_root(tmp_path, monkeypatch):
    root = tmp_path / "pretrained"
    shutil.copytree(pt.pretrained_dir(), root)
    monkeypatch.setattr(pt, "pretrained_dir", lambda site=pt.DEFAULT_SITE: root)
    return root


def test_an_edited_pretrained_policy_is_refused(tmp_path, monkeypatch):
    root = _tmp_root(tmp_path, monkeypatch)
    rec = root / "es-dpc" / "policy.json"
    d = json.loads(rec.read_text())
    d["meta"]["note"] = "edited"
    rec.write_text(json.dumps(d))
    with pytest.raises(DatasetError, match="differs from the manifest"):
        pt.pretrained_folder("es-dpc")
    (root / "es-ppo" / "policy.json").unlink()
    with pytest.raises(FileNotFoundError, match="is missing"):
        pt.pretrained_folder("es-ppo")
    with pytest.raises(KeyError, match="shipped: es-dpc, es-ppo"):
        pt.pretrained_folder("es-sac")


def test_a_pretrained_policy_is_refused_on_another_building(building_dataset):
    import copy

    other = copy.copy(building_dataset)
    other.meta = json.loads(json.dumps(building_dataset.meta))
    other.meta["traces"]["excitation"]["values_sha256"] = "0" * 64
    with pytest.raises(DatasetError, match="retrain it on this building"):
        pt.pretrained_folder("es-dpc", other)


def test_register_then_load_back_from_the_registry(tmp_path):
    from torchrl_bldg.harness.pretrained import register
    from torchrl_bldg.tracking import load_policy

    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    uris = register(uri)
    assert uris == {"es-dpc": "models:/bldg-dpc@pretrained", "es-ppo": "models:/bldg-ppo@pretrained"}
    for name, model_uri in uris.items():
        a = load_policy(f"pretrained:{name}", action_dim=6).state_dict()
        b = load_policy(model_uri, tracking_uri=uri, action_dim=6).state_dict()
        assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def test_evaluate_recipe_takes_a_pretrained_entry(tmp_path, capsys):
    """The README's command: ``controllers=[pretrained:es-dpc]`` on one test day; the table names it and the
    cost is the manifest's."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
    import evaluate as recipe

    from torchrl_bldg.harness import run_cli

    argv = [
        "--no-progress",
        "controllers=[pretrained:es-dpc]",
        "cases.days=[[8,1]]",
        "plant=rom",
        f"output_dir={tmp_path}",
        "run_name=pre",
        "tracking.enabled=false",
    ]
    assert run_cli(recipe.main, recipe.DEFAULT_CONFIG, recipe.__doc__, argv=argv) == 0
    res = json.loads((tmp_path / "pre" / "results.json").read_text())
    assert "RL-DPC (pretrained)" in json.dumps(res)
    rec = json.loads((tmp_path / "pre" / "controllers.json").read_text())["RL-DPC (pretrained)"]
    assert rec["pretrained"]["policy_json_sha256"] == pt.read_manifest()["policies"]["es-dpc"]["policy_json_sha256"]


def test_evaluate_refuses_a_pretrained_entry_on_another_rom(tmp_path, capsys):
    """The same building with another rom.json (a slightly different fit): refused before anything runs."""
    import sys
    from pathlib import Path

    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.data.dataset import site_dir

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))
    import evaluate as recipe

    from torchrl_bldg.harness import run_cli

    data = tmp_path / "data"
    shutil.copytree(site_dir(), data, ignore=shutil.ignore_patterns("pretrained", "rom_ensemble.json"))
    rom = ARXParams.load(data / "rom.json")
    rom.b = rom.b * 1.001
    rom.save(data / "rom.json")
    argv = ["controllers=[pretrained:es-dpc]", "cases.days=[[8,1]]", f"env.dataset={data}", f"output_dir={tmp_path}/o"]
    assert run_cli(recipe.main, recipe.DEFAULT_CONFIG, recipe.__doc__, argv=["--no-progress", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "retrain it on this building" in err and "rom" in err, err
    assert not (tmp_path / "o").exists()
