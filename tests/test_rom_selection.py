"""Model selection for control (torchrl_bldg.generation.selection; issue "Controllers that hold on the real
plant" §2): the closed-loop rule on given numbers, its wiring into the generator (plant scoring
stubbed: no EnergyPlus), the selection days' checks, and one short end-to-end plant scoring
(slow: EnergyPlus + MPC)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from torchrl_bldg.building.rom import ARXParams
from torchrl_bldg.generation import generate as gen
from torchrl_bldg.generation import identify
from torchrl_bldg.generation import selection as sel
from torchrl_bldg.generation.synthetic import write_synthetic_dataset


def test_the_cheapest_on_the_plant_among_those_meeting_the_free_run_target_is_chosen():
    worst = {"ls": 0.592, "oe-excitation": 0.479, "oe": 0.493}
    cost = {"ls": 100.0, "oe-excitation": 120.0, "oe": 110.0}  # ls is cheapest but misses the target
    c = sel.choose_closed_loop(worst, cost)
    assert c.chosen == "oe" and c.warning is None
    assert c.why_not["ls"] == "misses the free-run target (0.592 K > 0.5 K)"
    assert c.why_not["oe-excitation"] == "costs more on the plant (120.000 vs 110.000)"
    assert sel.choose_closed_loop(worst, cost | {"oe-excitation": 105.0}).chosen == "oe-excitation"
    assert sel.choose_closed_loop(worst, cost, target=0.6).chosen == "ls"


def test_none_meeting_the_target_ships_the_best_on_the_plant_with_a_warning():
    c = sel.choose_closed_loop({"ls": 0.7, "oe": 0.6}, {"ls": 90.0, "oe": 95.0})
    assert c.chosen == "ls" and "no candidate meets the free-run target" in c.warning
    assert c.why_not == {"oe": "costs more on the plant (95.000 vs 90.000)"}


def test_failed_plant_runs_are_never_chosen_and_ties_go_to_the_better_free_run():
    c = sel.choose_closed_loop({"ls": 0.4, "oe": 0.45}, {"ls": math.nan, "oe": 200.0})
    assert c.chosen == "oe" and c.why_not == {"ls": "its plant runs failed"}
    assert sel.choose_closed_loop({"a": 0.45, "b": 0.40}, {"a": 10.0, "b": 10.0}).chosen == "b"
    with pytest.raises(RuntimeError, match="--select free-run"):
        sel.choose_closed_loop({"ls": 0.4}, {"ls": math.inf})


def test_selection_days_are_july_training_days_of_the_dataset(building_dataset):
    assert sel.parse_days("7/11, 7/19,7-27") == [(7, 11), (7, 19), (7, 27)]
    with pytest.raises(ValueError, match="MONTH/DAY"):
        sel.parse_days("7/11,tuesday")
    ds = building_dataset
    assert sel.check_days(ds, sel.DEFAULT_SELECT_DAYS) == list(sel.DEFAULT_SELECT_DAYS)
    for days, match in (
        ([(8, 2)], "test day"),
        ([(6, 30)], "training month"),
        ([(7, 32)], "not in the dataset"),
        ([(7, 11), (7, 11)], "twice"),
    ):
        with pytest.raises(ValueError, match=match):
            sel.check_days(ds, days)
    # the defaults are weekdays (the narrow occupied band applies)
    b = ds.baseline
    for m, d in sel.DEFAULT_SELECT_DAYS:
        assert b[(b["month"] == m) & (b["day"] == d)]["weekday"].iloc[0] == 1
    cases = sel.SelectOptions().cases()
    assert [c.dr is None for c in cases] == [True, False] * 3 and cases == sel.SelectOptions().cases()


@pytest.fixture(scope="module")
def synthetic_folder(tmp_path_factory):
    """A synthetic site (0.1 K measurement noise) without a weather file."""
    folder = tmp_path_factory.mktemp("synthetic_site")
    write_synthetic_dataset(folder, seed=0, noise_K=0.1)
    return folder


def test_closed_loop_choice_is_wired_into_the_generator(synthetic_folder, monkeypatch):
    """fit_all/--select closed-loop: the plant record goes into rom.json and the report, the
    choice follows the plant costs (stubbed) among the methods that meet the target."""
    folder = synthetic_folder
    monkeypatch.setattr(identify, "HIGHER_ORDERS", [])  # not what this test is about
    seen = {}

    def fake_costs(ds_, candidates, options, progress=True):
        seen["candidates"], seen["days"] = sorted(candidates), list(options.days)
        cost = {"ls": 10.0, "oe-excitation": 12.0, "oe": 11.0}
        return {
            "days": [f"{m:02d}-{d:02d}" for m, d in options.days],
            "dr_seed": options.dr_seed,
            "lead_days": options.lead_days,
            "cases": [c.label for c in options.cases()],
            "controller": "MPC-ROM (stub)",
            "solver": "stub",
            "target_K": 0.5,
            "candidates": {
                n: {
                    "cases": [
                        {
                            "case": c.label,
                            "cost": cost[n],
                            "energy_kwh": 1.0,
                            "occupied_discomfort_Kh": 0.0,
                            "dr_energy_above_limit_kwh": 0.0,
                        }
                        for c in options.cases()
                    ],
                    "mean_cost": cost[n],
                    "errors": [],
                    "mpc_fallbacks": 0,
                    "wall_s": 1.0,
                }
                for n in candidates
            },
            "wall_s": 3.0,
            "workers": 1,
        }

    monkeypatch.setattr(sel, "plant_options", lambda ds_, lead_days=4: None)  # the synthetic site has no EPW
    monkeypatch.setattr(sel, "plant_costs", fake_costs)
    opts = sel.SelectOptions(days=[(7, 10), (7, 17)])
    gen.fit_and_report(folder, progress=False, select_options=opts, max_iter=2)
    assert seen == {"candidates": ["ls", "oe", "oe-excitation"], "days": [(7, 10), (7, 17)]}
    rom = ARXParams.load(folder / "rom.json")
    cl = rom.metrics["closed_loop"]
    assert rom.metrics["method"] == cl["chosen"] == "ls"  # every method meets 0.5 K on the synthetic data
    assert rom.metrics["selection"] == sel.CLOSED_LOOP_RULE
    assert cl["why_not"]["oe"].startswith("costs more on the plant (11.000")
    assert cl["free_run_rule_choice"] in ("ls", "oe", "oe-excitation")
    report = (folder / "fit_report.md").read_text()
    assert "## Closed-loop selection" in report and "Shipped: `ls` (closed-loop:" in report
    assert "| `ls` (shipped) |" in report and "07-10_noDR" in report
    # --select free-run: no plant run, the free-run rule
    monkeypatch.setattr(sel, "plant_costs", lambda *a, **k: pytest.fail("no plant run with --select free-run"))
    gen.fit_and_report(folder, progress=False, select="free-run", max_iter=2)
    rom = ARXParams.load(folder / "rom.json")
    assert "closed_loop" not in rom.metrics and rom.metrics["selection"] == identify.SELECTION_RULE
    assert rom.metrics["method"] == cl["free_run_rule_choice"]


def test_closed_loop_needs_the_plant_s_weather_file(synthetic_folder):
    from torchrl_bldg.data.dataset import BuildingDataset

    ds = BuildingDataset.load(synthetic_folder)
    with pytest.raises(ValueError, match="--select free-run"):
        identify.fit_all(ds, select="closed-loop")  # fails before any fit: the synthetic dataset has no weather file
    with pytest.raises(ValueError, match="unknown selection"):
        identify.fit_all(ds, select="best")


@pytest.mark.slow
def test_closed_loop_scoring_of_a_rom_on_the_plant_one_day():
    """End to end on one July day (without and with its DR event), one candidate (the shipped
    ROM): about 20 s per plant day here."""
    pytest.importorskip("pyenergyplus")
    from torchrl_bldg.data.dataset import BuildingDataset, load_rom

    ds = BuildingDataset.default()
    rec = sel.plant_costs(ds, {"shipped": load_rom()}, sel.SelectOptions(days=[(7, 11)]), progress=False)
    assert rec["cases"] == [c.label for c in sel.SelectOptions(days=[(7, 11)]).cases()] and len(rec["cases"]) == 2
    cand = rec["candidates"]["shipped"]
    assert cand["errors"] == [] and np.isfinite(cand["mean_cost"])
    costs = [c["cost"] for c in cand["cases"]]
    assert all(c > 0 for c in costs) and cand["mean_cost"] == pytest.approx(np.mean(costs))
    assert sel.choose_closed_loop({"shipped": 0.49}, {"shipped": cand["mean_cost"]}).chosen == "shipped"


@pytest.mark.slow
def test_the_mpc_horizon_fit_is_named_explicitly_and_minimizes_its_own_criterion(synthetic_folder, tmp_path):
    """--rom-method oe-h48 (not an auto candidate): 48-step free runs every hour of July; its
    fit has the smallest mean squared 48-step error on those windows among ls, oe and itself."""
    import shutil

    from torchrl_bldg.building.sysid import Signals, simulate_days
    from torchrl_bldg.building.sysid_oe import window_starts
    from torchrl_bldg.data.dataset import BuildingDataset

    folder = tmp_path / "site"
    shutil.copytree(synthetic_folder, folder)
    gen.fit_and_report(folder, progress=False, rom_method="oe-h48", select="free-run", max_iter=12)
    rom = ARXParams.load(folder / "rom.json")
    assert rom.metrics["method"] == "oe-h48" and set(rom.metrics["methods"]) == {"ls", "oe-h48"}
    assert rom.metrics["selection"] == "--rom-method oe-h48" and "48-step free runs every 12" in rom.meta["train"]
    assert "`oe-h48`" in (folder / "fit_report.md").read_text()
    ds = BuildingDataset.load(folder)
    oe, _ = identify.fit_rom(ds, method="oe", max_iter=12)

    def h48_mse(p):
        sq = []
        for d in (ds.excitation, ds.baseline):
            sig = Signals.from_trace(d)
            st = window_starts(np.flatnonzero(d["month"].to_numpy() == 7), identify.H48_STEPS, identify.H48_EVERY)
            pred = simulate_days(p, sig, st, identify.H48_STEPS)
            sq.append((pred - sig.T[np.asarray(st)[:, None] + np.arange(identify.H48_STEPS)]) ** 2)
        return float(np.concatenate([s.reshape(-1) for s in sq]).mean())

    ls = identify.fit_rom(ds, method="ls")[0]
    assert h48_mse(rom) <= min(h48_mse(ls), h48_mse(oe)) + 1e-12
    with pytest.raises(SystemExit):
        gen.parse_args(["--rom-method", "oe-h96"])
