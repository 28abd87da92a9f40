"""Weather files from outside the package (issue 33 items 6 and 15).

* The EPW header lines are checked like the records (item 6): the LOCATION line's latitude,
  longitude, time zone and elevation (numbers in range), the DATA PERIODS line (one period,
  records per hour, start weekday, dates) and the record count it implies (8760 hourly records
  a year, 8784 with a Feb 29). The generator refuses such a file with one line, exit 2, before
  any work.
* A dataset carries its weather file (item 15): generated from an EPW outside the package, the
  dataset folder holds a copy (``weather.epw``), recorded with its SHA-256 in ``dataset.json`` and
  verified on load; the closed-loop ROM selection of the generator, the plant evaluation
  (``PlantOptions.for_dataset``) and a re-identification round's folder find it with no option.
  A failed generation leaves no half-written dataset. The shipped dataset (a bundled EPW, found
  by name) is unchanged.
"""

from __future__ import annotations

import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from torchrl_bldg.cli import run_main
from torchrl_bldg.data.dataset import WEATHER_COPY, BuildingDataset, DatasetError, file_sha256, write_dataset
from torchrl_bldg.energyplus.cosim import EPWError, check_epw
from torchrl_bldg.energyplus.model import DEFAULT_EPW, weather_path
from torchrl_bldg.generation import generate as gen

pytest.importorskip("pyenergyplus")


def _tampa_lines() -> list[str]:
    return weather_path(DEFAULT_EPW).read_text().splitlines()


def _epw(tmp_path: Path, lines: list[str], name: str = "edited.epw") -> Path:
    p = tmp_path / name
    p.write_text("\n".join(lines) + "\n")
    return p


def _header_field(tmp_path: Path, line_no: int, k: int, text: str) -> Path:
    lines = _tampa_lines()
    f = lines[line_no - 1].split(",")
    f[k - 1] = text
    lines[line_no - 1] = ",".join(f)
    return _epw(tmp_path, lines)


# ----------------------------------------------------------------------------- item 6: header lines
@pytest.mark.parametrize(
    "k, name, text, why",
    [
        (7, "Latitude", "abc", "not a number"),  # was accepted: north-zone solar 0.80 -> 1.27 kW
        (7, "Latitude", "95", r"outside -90 <= value <= 90 deg"),
        (7, "Latitude", "nan", "not a finite number"),
        (8, "Longitude", "-181", r"outside -180 <= value <= 180 deg"),
        (8, "Longitude", "", "not a number"),
        (9, "Time Zone", "15", r"outside -12 <= value <= 14 h"),
        (10, "Elevation", "12000", r"outside -1000 <= value <= 9000 m"),
    ],
)
def test_location_header_is_checked(tmp_path, k, name, text, why):
    with pytest.raises(EPWError) as e:
        check_epw(_header_field(tmp_path, 1, k, text))
    msg = str(e.value)
    assert "\n" not in msg
    assert re.search(re.escape(f"line 1 field {k} ({name}) is {text!r}, ") + why + "; LOCATION header$", msg), msg


def test_location_with_missing_fields_is_refused(tmp_path):
    lines = _tampa_lines()
    lines[0] = ",".join(lines[0].split(",")[:8])
    with pytest.raises(EPWError, match=r"line 1 \(LOCATION\) has 8 fields, it needs 10: field 9 \(Time Zone\)"):
        check_epw(_epw(tmp_path, lines))


@pytest.mark.parametrize(
    "k, text, why",
    [
        (2, "2", r"field 2 \(Number of Data Periods\) is '2', .*one data period"),
        (3, "0", r"field 3 \(Number of Records per Hour\) is '0', .*divides 60"),
        (3, "7", r"field 3 \(Number of Records per Hour\) is '7', .*divides 60"),
        (3, "x", r"field 3 \(Number of Records per Hour\) is 'x', not a number"),
        (3, "1.5", r"field 3 \(Number of Records per Hour\) is '1.5', not an integer"),
        (5, "Funday", r"field 5 \(Start Day of Week\) is 'Funday', not a day of the week"),
        (6, "13/ 1", r"field 6 \(Start Day\) is '13/ 1', not a month/day date"),
        (7, "2/30", r"field 7 \(End Day\) is '2/30', not a month/day date"),
    ],
)
def test_data_periods_header_is_checked(tmp_path, k, text, why):
    with pytest.raises(EPWError) as e:
        check_epw(_header_field(tmp_path, 8, k, text))
    msg = str(e.value)
    assert "\n" not in msg and re.search(r"line 8 " + why, msg), msg
    assert msg.endswith("; DATA PERIODS header"), msg


def test_record_count_and_dates_must_match_the_data_period(tmp_path):
    lines = _tampa_lines()
    # one day too many (a whole day, so the hour sequence holds): 8784 records, no Feb 29 among them
    with pytest.raises(EPWError, match=r"8784 weather records, the DATA PERIODS header \(line 8\) needs 8760"):
        check_epw(_epw(tmp_path, lines + lines[-24:]))
    # the period starts on 1/2 and wraps to 1/1 (365 days): the count fits, the first record's date does not
    f = lines[7].split(",")
    f[5], f[6] = " 1/ 2", " 1/ 1"
    with pytest.raises(EPWError, match=r"line 9 \(01/01 hour 1\) is the first record; the DATA PERIODS header"):
        check_epw(_epw(tmp_path, [*lines[:7], ",".join(f), *lines[8:]]))
    # a leap-year file: 24 records of Feb 29 after Feb 28 (8784 records) is a year too
    feb28 = 8 + 24 * 58  # index of 03/01 hour 1
    leap = [",".join([r.split(",")[0], "2", "29", *r.split(",")[3:]]) for r in lines[feb28 - 24 : feb28]]
    check_epw(_epw(tmp_path, [*lines[:feb28], *leap, *lines[feb28:]]))
    for f in sorted(Path(weather_path(DEFAULT_EPW)).parent.glob("*.epw")):  # every bundled TMY3 file passes
        check_epw(f)


def test_generate_refuses_a_bad_header_before_any_work(tmp_path, monkeypatch, capsys):
    bad = _header_field(tmp_path, 1, 7, "abc")
    monkeypatch.setattr(gen, "generate", lambda *a, **k: pytest.fail("generation started"))
    out = tmp_path / "out"
    assert run_main(gen.main, ["--epw", str(bad), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err == f"error: {bad}: line 1 field 7 (Latitude) is 'abc', not a number; LOCATION header"
    assert not out.exists()


# ----------------------------------------------------------------------------- item 15: the dataset's weather
def _synthetic_with_weather(folder: Path, epw: Path) -> BuildingDataset:
    """A synthetic dataset folder that records and carries ``epw`` (no EnergyPlus run)."""
    from torchrl_bldg.generation.synthetic import synthetic_rom, synthetic_traces

    meta = {"weather_file": epw.name, "weather_sha256": file_sha256(epw), "zone_multiplier": 3}
    write_dataset(folder, synthetic_traces(0), meta, weather=epw)
    synthetic_rom().save(folder / "rom.json")
    return BuildingDataset.load(folder)


def test_a_dataset_carries_its_weather_file_verified_on_load(tmp_path):
    from torchrl_bldg.evaluation.energyplus import PlantOptions
    from torchrl_bldg.generation.refine import write_with_rom
    from torchrl_bldg.generation.synthetic import synthetic_rom

    src = tmp_path / "elsewhere" / "houston.epw"
    src.parent.mkdir()
    shutil.copy(weather_path(DEFAULT_EPW), src)
    ds = _synthetic_with_weather(tmp_path / "site", src)
    copy = tmp_path / "site" / WEATHER_COPY
    assert ds.meta["weather_copy"] == WEATHER_COPY and file_sha256(copy) == ds.meta["weather_sha256"]
    src.unlink()  # the original is gone: the dataset's own copy is the plant's weather
    assert Path(PlantOptions.for_dataset(ds).epw) == copy
    # a re-identification round's folder carries it too
    ds2 = BuildingDataset.load(write_with_rom(ds, synthetic_rom(), tmp_path / "round" / "data"))
    assert Path(PlantOptions.for_dataset(ds2).epw) == tmp_path / "round" / "data" / WEATHER_COPY
    # edited or missing: refused on load, naming the file and both digests
    text = copy.read_text()
    copy.write_text(text.replace("Tampa", "Tempe", 1))
    with pytest.raises(DatasetError, match=re.escape(str(copy)) + r": SHA-256 [0-9a-f]{12}… differs from dataset.json"):
        BuildingDataset.load(tmp_path / "site")
    copy.unlink()
    with pytest.raises(DatasetError, match=re.escape(str(copy)) + ": missing"):
        BuildingDataset.load(tmp_path / "site")


def test_the_shipped_dataset_finds_its_bundled_weather_by_name():
    from torchrl_bldg.evaluation.energyplus import PlantOptions

    ds = BuildingDataset.default()
    assert "weather_copy" not in ds.meta and not (ds.folder / WEATHER_COPY).exists()
    assert Path(PlantOptions.for_dataset(ds).epw) == weather_path(DEFAULT_EPW)


def _short_cosimulation(monkeypatch, period=(7, 1, 7, 2)):
    """Generation's EnergyPlus runs over ``period`` only (real EnergyPlus, a few seconds)."""
    real = gen.run_cosimulation
    monkeypatch.setattr(gen, "run_cosimulation", lambda ctl, epw, _rp, **kw: real(ctl, epw, period, **kw))


def test_a_failed_generate_leaves_no_half_written_dataset(tmp_path, monkeypatch, capsys):
    """The traces are written, then the ROM fit fails (two July days: no selection or validation
    days): nothing of the new dataset is left, and a folder that was there keeps its files."""
    src = tmp_path / "elsewhere" / "houston.epw"
    src.parent.mkdir()
    shutil.copy(weather_path(DEFAULT_EPW), src)
    _short_cosimulation(monkeypatch)
    out = tmp_path / "new"
    assert run_main(gen.main, ["--epw", str(src), "--out", str(out), "--no-progress"]) == 2
    assert "is not in the dataset" in capsys.readouterr().err
    assert not out.exists() and sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere"]
    kept = tmp_path / "kept"
    kept.mkdir()
    (kept / "notes.txt").write_text("mine")
    with pytest.raises(ValueError, match="is not in the dataset"):
        gen.generate(kept, str(src), progress=False)
    assert [p.name for p in kept.iterdir()] == ["notes.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere", "kept"]


def test_a_generation_into_an_existing_folder_replaces_its_dataset_and_keeps_other_files(tmp_path):
    out = tmp_path / "site"
    out.mkdir()
    for name in ("dataset.json", "rom.json", "rom_ensemble.json", WEATHER_COPY, "notes.txt"):
        (out / name).write_text(f"old {name}")
    with gen.staged(out) as tmp:
        for name in ("excitation.csv.gz", "dataset.json", "rom.json"):
            (tmp / name).write_text(f"new {name}")
    files = {p.name: p.read_text() for p in out.iterdir()}
    assert files == {
        "notes.txt": "old notes.txt",  # not the generator's: kept
        "excitation.csv.gz": "new excitation.csv.gz",
        "dataset.json": "new dataset.json",
        "rom.json": "new rom.json",
    }  # the earlier ensemble and weather copy are not the new dataset's: removed
    assert sorted(p.name for p in tmp_path.iterdir()) == ["site"]


@pytest.mark.slow
def test_generate_from_an_epw_outside_the_package_through_selection_and_the_plant(tmp_path, monkeypatch):
    """`generate --epw <path outside the package>` end to end: the EnergyPlus runs, the closed-loop
    ROM selection on the plant (one candidate, one July day without and with DR, one lead day, a
    short MPC horizon: the generator's own options), then one plant day of the dataset with
    nothing but the dataset folder — the original EPW deleted, another working directory."""
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.data.dr import EpisodeSpec
    from torchrl_bldg.evaluation.energyplus import PlantOptions
    from torchrl_bldg.evaluation.protocol import run_protocol, standard_controller
    from torchrl_bldg.generation import identify
    from torchrl_bldg.generation import selection as sel

    src = tmp_path / "elsewhere" / "houston.epw"
    src.parent.mkdir()
    shutil.copy(weather_path(DEFAULT_EPW), src)
    monkeypatch.setattr(identify, "ROM_METHODS", {"ls": identify.ROM_METHODS["ls"]})  # one plant candidate
    monkeypatch.setattr(identify, "HIGHER_ORDERS", [])
    monkeypatch.chdir(tmp_path)
    opts = sel.SelectOptions(days=[(7, 11)], lead_days=1, mpc_options={"horizon": 4, "resolve_every": 6})
    out = gen.generate(tmp_path / "houston", str(src), progress=False, select_options=opts)
    ds = BuildingDataset.load(out)
    assert ds.meta["weather_file"] == "houston.epw" and ds.meta["weather_copy"] == WEATHER_COPY
    assert file_sha256(out / WEATHER_COPY) == file_sha256(src) == ds.meta["weather_sha256"]
    rom = ARXParams.load(out / "rom.json")
    cl = rom.metrics["closed_loop"]
    assert cl["chosen"] == "ls" and cl["candidates"]["ls"]["errors"] == [] and len(cl["cases"]) == 2
    assert sorted(p.name for p in tmp_path.iterdir()) == ["elsewhere", "houston"]  # no temporary folder left
    src.unlink()
    monkeypatch.chdir(src.parent)
    plant = PlantOptions.for_dataset(BuildingDataset.load(out), lead_days=1)
    assert Path(plant.epw) == out / WEATHER_COPY
    res = run_protocol(
        [standard_controller("rule-based")],
        [EpisodeSpec(8, 2, None)],
        plants=("energyplus",),
        env_kwargs={"dataset": ds},
        plant_options=plant,
        n_workers=1,
        progress=False,
    )
    (r,) = res.results
    assert r.plant == "energyplus" and np.isfinite(r.totals["cost"]) and r.totals["energy"] > 0
