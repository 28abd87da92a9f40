"""Smoke test of benchmarks/env_throughput.py at toy sizes (the real run is manual)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "env_throughput.py"


def _module():
    spec = importlib.util.spec_from_file_location("env_throughput", SCRIPT)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_benchmark_script_prints_table_and_json(capsys, tmp_path):
    mod = _module()
    mod.main(
        [
            "--sizes",
            "1,8",
            "--repeats",
            "1",
            "--stored-max-frames",
            "64",
            "--gym-max-frames",
            "40",
            "--gym-max-b",
            "4",
            "--out",
            str(tmp_path / "r.json"),
        ]
    )
    lines = capsys.readouterr().out.strip().splitlines()
    result = json.loads(lines[-1])
    assert [r["B"] for r in result["results"]] == [1, 8]
    r1, r8 = result["results"]
    assert r1["lean_sps"] > 0 and r1["stored_sps"] > 0 and r1["gym_sps"] > 0 and r1["lean_steps"] == 288
    assert r8["gym_sps"] is None and r8["stored_steps"] == 8  # gym capped at B <= 4; stored steps clipped to >= 8
    assert r1["lean_over_gym"] == r1["lean_sps"] / r1["gym_sps"]
    # the 16-member ROM ensemble column (default --ensemble 16) and its ratios to the single-ROM lean path
    assert r8["lean_ens_sps"] > 0 and r8["ens_over_single"] > 0 and r8["ens_over_single_cpu_time"] > 0
    assert result["targets"]["ensemble_members"] == 16 and "ens_target_met" in result["targets"]
    assert any("lean/gym" in line for line in lines[:-1])
    assert set(result["targets"]) >= {"lean_target_met", "ratio_target_met"}
    assert json.loads((tmp_path / "r.json").read_text()) == result
    # no --rom-order: the dataset's own rom.json, whatever its order, named in the JSON
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.data.dataset import ASSETS_DIR, DEFAULT_SITE

    if result["data"].startswith("shipped"):
        rom = ARXParams.load(ASSETS_DIR / DEFAULT_SITE / "rom.json")
        assert result["rom_order"] == [rom.n_a, rom.n_b] and f"n_a = {rom.n_a}" in result["data"]


def test_benchmark_on_a_rom_of_another_order(capsys, tmp_path):
    """``--rom-order N,M`` runs the columns on the (N,M) least-squares ROM, first order included, and
    says so in the JSON."""
    import pytest

    mod = _module()
    for na, nb in ((2, 2), (1, 1)):
        out = tmp_path / f"r{na}{nb}.json"
        argv = ["--sizes", "4", "--repeats", "1", "--gym-max-b", "0", "--ensemble", "2", "--rom-order", f"{na},{nb}"]
        result = mod.main([*argv, "--out", str(out)])
        assert result["rom_order"] == [na, nb] and f"ls {na},{nb} ROM" in result["data"]
        assert result["results"][0]["lean_ens_sps"] > 0 and json.loads(out.read_text()) == result
    with pytest.raises(SystemExit):
        mod.main(["--rom-order", "3"])
