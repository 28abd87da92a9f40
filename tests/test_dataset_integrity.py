"""A dataset folder's ROM files belong to its traces and are stable (issue 33 items 5, 11, 12).

* ``rom.json`` / ``rom_ensemble.json`` fitted on other traces (their recorded trace digests
  differ from ``dataset.json``'s) are refused wherever a ROM is loaded from a dataset folder —
  the env's default ROM (``env.dataset=`` / ``task.dataset=``: training, evaluation, MPC-ROM, the
  plant's env), the ensemble (``task.rom_ensemble=``) — with one line naming the file, the digest
  recorded and the dataset's, as ``mpc.rom=`` refuses the same file.
* A ROM whose state matrix has a spectral radius >= 1 (at a corner of the supply-flow box) is
  refused on load, the ensemble member named, before any rollout can turn it into NaN actions.
* ``generate --ensemble N`` is bounded (one line, exit 2, before any work) and shows progress
  over every stage of the ensemble fit.
"""

from __future__ import annotations

import re
import shutil
import sys
from pathlib import Path

import pytest

from torchrl_bldg.building.rom import ARXParams, save_rom_ensemble
from torchrl_bldg.building.rom_lagged import max_spectral_radius
from torchrl_bldg.cli import run_main
from torchrl_bldg.data.dataset import BuildingDataset, DatasetError, file_sha256
from torchrl_bldg.envs import BuildingSim, EnvConfig
from torchrl_bldg.generation import ensemble as ens
from torchrl_bldg.generation import generate as gen
from torchrl_bldg.generation.synthetic import synthetic_rom, write_synthetic_dataset

ROOT = Path(__file__).resolve().parents[1]


def _digests(ds: BuildingDataset) -> dict[str, str]:
    return {run: ds.meta["traces"][run]["values_sha256"] for run in ("excitation", "baseline")}


def _fitted_on(ds: BuildingDataset, rom: ARXParams | None = None) -> ARXParams:
    """A ROM whose meta records ``ds``'s excitation digest (as the generator's fits do)."""
    p = rom if rom is not None else synthetic_rom()
    p.meta = {"dataset_values_sha256": _digests(ds)["excitation"]}
    return p


@pytest.fixture(scope="module")
def sites(tmp_path_factory):
    """Two synthetic dataset folders (seeds 0 and 1: other traces), each with a rom.json fitted on it."""
    out = []
    for seed in (0, 1):
        folder = tmp_path_factory.mktemp(f"site{seed}")
        ds, _ = write_synthetic_dataset(folder, seed=seed)
        _fitted_on(ds).save(folder / "rom.json")
        out.append(BuildingDataset.load(folder))
    assert _digests(out[0]) != _digests(out[1])
    return out


def _copy(ds: BuildingDataset, tmp_path: Path, name: str = "copy") -> Path:
    folder = tmp_path / name
    shutil.copytree(ds.folder, folder)
    return folder


# ----------------------------------------------------------------------------- item 5: other traces
def test_a_rom_json_of_other_traces_is_refused_by_the_env(sites, tmp_path):
    a, b = sites
    folder = _copy(a, tmp_path)
    shutil.copy(b.folder / "rom.json", folder / "rom.json")  # fitted on b's traces
    ds = BuildingDataset.load(folder)
    with pytest.raises(DatasetError) as e:
        BuildingSim(2, dataset=ds)
    msg = str(e.value)
    assert "\n" not in msg and msg.startswith(f"{folder / 'rom.json'}: fitted on another dataset")
    want, got = _digests(a)["excitation"][:12], _digests(b)["excitation"][:12]
    assert f"records the excitation trace digest {got}…" in msg and f"the dataset's is {want}…" in msg
    assert BuildingSim(2, dataset=a).rom_params is not None  # its own rom.json is fine


def test_a_re_identified_rom_records_both_runs_and_is_checked_on_both(sites, tmp_path):
    a, b = sites
    folder = _copy(a, tmp_path)
    p = synthetic_rom()
    p.meta = {"dataset_values_sha256": _digests(a)}  # the layout of generation/refine.py
    p.save(folder / "rom.json")
    BuildingSim(2, dataset=BuildingDataset.load(folder))
    p.meta = {"dataset_values_sha256": {"excitation": _digests(a)["excitation"], "baseline": _digests(b)["baseline"]}}
    p.save(folder / "rom.json")
    with pytest.raises(DatasetError, match=r"records the baseline trace digest"):
        BuildingSim(2, dataset=BuildingDataset.load(folder))


def test_an_ensemble_of_other_traces_is_refused(sites, tmp_path):
    a, b = sites
    folder = _copy(a, tmp_path)
    path = folder / ens.ENSEMBLE_FILE
    save_rom_ensemble([synthetic_rom(), synthetic_rom()], path, {"dataset": ens.dataset_digests(b)})
    ds = BuildingDataset.load(folder)
    for spec in ("dataset", str(path)):  # task.rom_ensemble=dataset, or the file's path
        with pytest.raises(DatasetError) as e:
            EnvConfig(dataset=ds, rom_ensemble=spec).resolved_rom_ensemble()
        msg = str(e.value)
        assert msg.startswith(f"{path}: fitted on another dataset") and "\n" not in msg
        assert _digests(b)["excitation"][:12] in msg and _digests(a)["excitation"][:12] in msg
    save_rom_ensemble([synthetic_rom(), synthetic_rom()], path, {"dataset": ens.dataset_digests(a)})
    members, _ = EnvConfig(dataset=ds, rom_ensemble="dataset").resolved_rom_ensemble()
    assert len(members) == 2


def test_evaluate_refuses_the_dataset_as_mpc_rom_refuses_the_file(sites, tmp_path, capsys):
    """The same file: as the dataset folder's rom.json (env.dataset=) and as mpc.rom= — both one
    line, exit 2, nothing written."""
    sys.path.insert(0, str(ROOT / "recipes"))
    import evaluate

    from torchrl_bldg.harness import run_cli

    a, b = sites
    folder = _copy(a, tmp_path)
    shutil.copy(b.folder / "rom.json", folder / "rom.json")
    base = [
        "--no-progress",
        "controllers=[mpc-rom]",
        "cases.days=[[7,10]]",
        "plant=rom",
        f"output_dir={tmp_path / 'o'}",
    ]
    base += ["tracking.enabled=false", "mpc.horizon=4"]
    for extra in ([f"env.dataset={folder}"], [f"env.dataset={a.folder}", f"mpc.rom={b.folder / 'rom.json'}"]):
        assert run_cli(evaluate.main, evaluate.DEFAULT_CONFIG, evaluate.__doc__, argv=[*base, *extra]) == 2
        err = capsys.readouterr().err.strip()
        assert len(err.splitlines()) == 1 and "fitted on another dataset" in err, err
        assert _digests(b)["excitation"][:12] in err and _digests(a)["excitation"][:12] in err
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------------------------- item 12: stability on load
def _unstable() -> ARXParams:
    p = synthetic_rom()
    p.a = p.a * 1.2  # each zone's own coefficient past the stable region
    assert max_spectral_radius(p) > 1.0
    return p


def test_an_unstable_ensemble_member_is_refused_on_load_naming_it(sites, tmp_path):
    a = sites[0]
    folder = _copy(a, tmp_path)
    path = folder / ens.ENSEMBLE_FILE
    bad = _fitted_on(a, _unstable())
    save_rom_ensemble([_fitted_on(a), bad, _fitted_on(a)], path, {"dataset": ens.dataset_digests(a)})
    with pytest.raises(ValueError) as e:
        BuildingSim(2, dataset=BuildingDataset.load(folder), rom_ensemble="dataset")
    msg = str(e.value)
    rho = max_spectral_radius(bad)
    assert "\n" not in msg and msg.startswith(f"ROM ensemble file {path}: member 1 is unstable")
    assert f"spectral radius {rho:.4f} >= 1" in msg and "member 0" not in msg and "member 2" not in msg


def test_an_unstable_rom_json_is_refused_on_load(sites, tmp_path):
    a = sites[0]
    folder = _copy(a, tmp_path)
    bad = _fitted_on(a, _unstable())
    bad.save(folder / "rom.json")
    with pytest.raises(ValueError) as e:
        BuildingSim(2, dataset=BuildingDataset.load(folder))
    msg = str(e.value)
    assert msg.startswith(f"ROM file {folder / 'rom.json'} is unstable")
    assert f"spectral radius {max_spectral_radius(bad):.4f} >= 1" in msg


def test_the_shipped_roms_are_stable():
    from torchrl_bldg.building.rom import load_rom_ensemble
    from torchrl_bldg.data.dataset import load_rom, site_dir

    assert max_spectral_radius(load_rom()) < 1.0
    assert all(max_spectral_radius(m) < 1.0 for m in load_rom_ensemble(site_dir() / ens.ENSEMBLE_FILE)[0])
    members, _ = EnvConfig(rom_ensemble="dataset").resolved_rom_ensemble()  # the shipped ensemble loads
    assert len(members) >= 2


# ----------------------------------------------------------------------------- item 11: the ensemble's size
def test_an_ensemble_above_the_maximum_is_refused_before_any_work(sites, tmp_path, capsys, monkeypatch):
    folder = _copy(sites[0], tmp_path)
    before = {p.name: file_sha256(p) for p in folder.iterdir()}
    monkeypatch.setattr(gen, "fit_and_report", lambda *a, **k: pytest.fail("work started"))
    for n in (100000, ens.MAX_MEMBERS + 1):
        assert run_main(gen.main, ["--fit-only", "--out", str(folder), "--ensemble", str(n)]) == 2
        err = capsys.readouterr().err.strip()
        assert err == (
            f"error: python -m torchrl_bldg.generation.generate: --ensemble {n}: at most {ens.MAX_MEMBERS} "
            "members (see --help)"
        )
    assert {p.name: file_sha256(p) for p in folder.iterdir()} == before
    assert gen.parse_args(["--fit-only", "--out", str(folder), "--ensemble", str(ens.MAX_MEMBERS)])[0].ensemble
    with pytest.raises(ValueError, match=f"at most {ens.MAX_MEMBERS} members"):
        ens.fit_ensemble(sites[0], ens.MAX_MEMBERS + 1, progress=False)


def test_ensemble_fitting_shows_progress_over_fits_and_scoring(sites, capsys):
    e = ens.fit_ensemble(sites[0], 2, max_iter=2, progress=True)
    assert len(e.members) == 2
    err = capsys.readouterr().err
    assert re.search(r"ROM ensemble \(OE fits\).*2/2", err), err
    assert re.search(r"ROM ensemble \(checking and scoring\).*2/2", err), err
    ens.fit_ensemble(sites[0], 2, max_iter=2, progress=False)
    assert "ROM ensemble" not in capsys.readouterr().err


def test_a_member_left_out_for_instability_keeps_the_check_s_numbers(sites, monkeypatch):
    """The generator's own stability rule is the loader's (one implementation)."""
    from torchrl_bldg.building import rom_lagged
    from torchrl_bldg.generation import fitting

    assert fitting.max_spectral_radius is rom_lagged.max_spectral_radius
    assert ens.max_spectral_radius is rom_lagged.max_spectral_radius
    p = _unstable()
    with pytest.raises(ValueError, match=rf"spectral radius {max_spectral_radius(p):.4f} >= 1"):
        rom_lagged.check_stable(p, "ROM x")
    assert rom_lagged.check_stable(synthetic_rom(), "ROM x") == pytest.approx(max_spectral_radius(synthetic_rom()))
