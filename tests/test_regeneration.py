"""Regenerating the default dataset + ROM reproduces the shipped files; another EPW works the same way;
generation without options never touches the shipped assets (issue 11 item 15)."""

from pathlib import Path

import numpy as np
import pytest

from torchrl_bldg.building.rom import load_rom_ensemble
from torchrl_bldg.data.dataset import ASSETS_DIR, DEFAULT_SITE, BuildingDataset, file_sha256, load_rom
from torchrl_bldg.energyplus.model import DEFAULT_EPW
from torchrl_bldg.generation.generate import main, output_folder, parse_args, site_name
from torchrl_bldg.generation.identify import HIGHER_ORDER_METHODS

TEMPS = [f"T_{i}" for i in range(1, 6)]
SHIPPED = ASSETS_DIR / DEFAULT_SITE


def shipped_digests() -> dict[str, str]:
    return {p.name: file_sha256(p) for p in sorted(SHIPPED.iterdir()) if p.is_file()}


def test_site_folders_from_full_station_names_do_not_collide():
    names = [
        "USA_TX_San.Antonio.Intl.AP.722530_TMY3.epw",
        "USA_CA_San.Francisco.Intl.AP.724940_TMY3.epw",
        "USA_CA_San.Diego-Lindbergh.Field.722900_TMY3.epw",
        "USA_TX_San.Antonio-Kelly.AFB.722535_TMY3.epw",
        "USA_TX_San.Antonio.Intl.AP.722530_TMY2.epw",
        DEFAULT_EPW,
    ]
    sites = [site_name(n) for n in names]
    assert len(set(sites)) == len(sites), sites
    assert site_name(names[0]) == "usa_tx_san.antonio.intl.ap.722530_tmy3"
    assert site_name("/some/dir/" + names[0]) == site_name(names[0])
    assert all("/" not in s and s == s.lower() for s in sites)
    assert site_name("my weather (2024).epw") == "my-weather-2024"
    with pytest.raises(ValueError, match="site folder"):
        site_name("...epw")


def test_no_options_writes_to_data_site_not_the_shipped_assets():
    args, out = parse_args([])
    assert out == Path("data") / site_name(DEFAULT_EPW)
    assert not out.resolve().is_relative_to(ASSETS_DIR)
    assert parse_args(["--shipped"])[1] == SHIPPED  # explicit: `make data`
    assert parse_args(["--out", "elsewhere"])[1] == Path("elsewhere")
    phx = "USA_AZ_Phoenix-Sky.Harbor.Intl.AP.722780_TMY3.epw"
    assert parse_args(["--epw", phx])[1] == Path("data") / "usa_az_phoenix-sky.harbor.intl.ap.722780_tmy3"
    with pytest.raises(ValueError, match="exist only for"):
        output_folder(phx, shipped=True)
    for bad in (["--shipped", "--epw", phx], ["--shipped", "--out", "x"]):
        with pytest.raises(SystemExit):
            parse_args(bad)


@pytest.mark.slow
def test_regeneration_reproduces_shipped_assets(tmp_path, monkeypatch):
    """The plain command (run in an empty folder) writes ./data/<site>, leaves the shipped assets
    untouched, and reproduces their traces and ROM. ``--select free-run`` keeps the suite's time:
    the default closed-loop choice runs 18 plant days (~10 min; its wiring and one plant day are
    tested in test_rom_selection.py); here it picks the same method, which the shipped record says."""
    before = shipped_digests()
    monkeypatch.chdir(tmp_path)
    # the shipped ROM's candidates: the higher orders too when the shipped record weighed them (--higher-orders)
    higher = [] if set(HIGHER_ORDER_METHODS).isdisjoint(load_rom().metrics["methods"]) else ["--higher-orders"]
    main(["--no-progress", "--select", "free-run", *higher])
    out = tmp_path / "data" / site_name(DEFAULT_EPW)
    assert shipped_digests() == before
    new, old = BuildingDataset.load(out), BuildingDataset.default()
    for run in ("excitation", "baseline"):
        a, b = getattr(new, run), getattr(old, run)
        assert list(a.columns) == list(b.columns)
        assert np.abs(a[TEMPS].to_numpy() - b[TEMPS].to_numpy()).max() <= 1e-6
        assert np.allclose(a.to_numpy(), b.to_numpy(), rtol=0, atol=1e-6)
    p, q = load_rom(out), load_rom()
    assert p.metrics["method"] == q.metrics["method"]
    for name in ("a", "b", "offset"):
        x, y = getattr(p, name), getattr(q, name)
        assert np.all(np.abs(x - y) <= 1e-9 * np.abs(y) + 1e-15), name
    assert new.meta["weather_sha256"] == old.meta["weather_sha256"]
    assert new.meta["model_sha256"] == old.meta["model_sha256"]
    report = (out / "fit_report.md").read_text()
    for m in ("`ls`", "`oe`", "`oe-excitation`"):
        assert m in report
    # the shipped ROM was chosen closed-loop (every method's MPC-ROM on the plant, in rom.json and the report)
    assert q.metrics["closed_loop"]["chosen"] == q.metrics["method"] == p.metrics["method"]
    assert "## Closed-loop selection" in (SHIPPED / "fit_report.md").read_text()
    ens_data = load_rom_ensemble(SHIPPED / "rom_ensemble.json")[1]["dataset"]["traces_values_sha256"]
    assert ens_data == {r: old.meta["traces"][r]["values_sha256"] for r in ("excitation", "baseline")}


@pytest.mark.slow
def test_second_weather_file_one_option(tmp_path, capsys):
    epw = "USA_AZ_Phoenix-Sky.Harbor.Intl.AP.722780_TMY3.epw"
    main(["--epw", epw, "--out", str(tmp_path / "phx"), "--no-progress", "--rom-method", "ls"])
    ds = BuildingDataset.load(tmp_path / "phx")
    assert ds.meta["weather_file"] == epw
    tampa = BuildingDataset.default()
    assert ds.excitation["T_out"].mean() > tampa.excitation["T_out"].mean() + 2  # Phoenix is hotter
    rom = load_rom(tmp_path / "phx")
    assert rom.metrics["method"] == "ls" and set(rom.metrics["methods"]) == {"ls"}
    assert max(rom.metrics["free_run_24h_rmse_K"]) < 1.0
    assert "Phoenix" in capsys.readouterr().out
