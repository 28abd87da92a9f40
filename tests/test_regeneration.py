"""Regenerating the default dataset + ROM reproduces the shipped files; another EPW works the same way."""

import numpy as np
import pytest

from torchrl_bldg.data.dataset import BuildingDataset, load_rom
from torchrl_bldg.data.generate import generate, main, site_name

TEMPS = [f"T_{i}" for i in range(1, 6)]


@pytest.mark.slow
def test_regeneration_reproduces_shipped_assets(tmp_path):
    out = generate(tmp_path / "tampa", progress=False)
    new, old = BuildingDataset.load(out), BuildingDataset.default()
    for run in ("excitation", "baseline"):
        a, b = getattr(new, run), getattr(old, run)
        assert list(a.columns) == list(b.columns)
        assert np.abs(a[TEMPS].to_numpy() - b[TEMPS].to_numpy()).max() <= 1e-6
        assert np.allclose(a.to_numpy(), b.to_numpy(), rtol=0, atol=1e-6)
    p, q = load_rom(out), load_rom()
    for name in ("a", "b", "offset"):
        x, y = getattr(p, name), getattr(q, name)
        assert np.all(np.abs(x - y) <= 1e-9 * np.abs(y) + 1e-15), name
    assert new.meta["weather_sha256"] == old.meta["weather_sha256"]
    assert new.meta["model_sha256"] == old.meta["model_sha256"]


@pytest.mark.slow
def test_second_weather_file_one_option(tmp_path, capsys):
    epw = "USA_AZ_Phoenix-Sky.Harbor.Intl.AP.722780_TMY3.epw"
    assert site_name(epw) == "phoenix"
    main(["--epw", epw, "--out", str(tmp_path / "phx"), "--no-progress"])
    ds = BuildingDataset.load(tmp_path / "phx")
    assert ds.meta["weather_file"] == epw
    tampa = BuildingDataset.default()
    assert ds.excitation["T_out"].mean() > tampa.excitation["T_out"].mean() + 2  # Phoenix is hotter
    rom = load_rom(tmp_path / "phx")
    assert max(rom.metrics["free_run_24h_rmse_K"]) < 1.0
    assert "Phoenix" in capsys.readouterr().out or "phx" in str(tmp_path)
