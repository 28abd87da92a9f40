"""The ablation table end to end at tiny scale: train two ES variants, evaluate them with MPC-ROM
on one test day, and check each ratio against the evaluation's own Table III (a second path)."""

from __future__ import annotations

import json

import pandas as pd
import pytest

from analysis import ablations, ablations_report


def test_ablation_pipeline_trains_evaluates_and_tables(tmp_path, monkeypatch, capsys):
    monkeypatch.setenv("MLFLOW_TRACKING_URI", f"sqlite:///{tmp_path}/mlflow.db")
    out = tmp_path / "abl"
    train = ["train", "--variants", "paper,pair-rank", "--seeds", "0", "--budget", "0.01", "--out", str(out)]
    assert ablations.main(train) == 0
    assert (out / "es" / "pair-rank-b0.01-s0" / "policy_best" / "policy.pt").is_file()
    assert ablations.main(train) == 0  # a finished run is kept, not retrained
    assert capsys.readouterr().out.count("finished, kept") == 2
    # a PPO variant needs its ES parent (the PPO_PARENT row, budget 1, same seed)
    with pytest.raises(FileNotFoundError, match="ES parent"):
        ablations.main(["train", "--stage", "ppo", "--variants", "default", "--seeds", "0", "--out", str(out)])
    # an observation variant's DPC row starts from the ES row of the same observation
    with pytest.raises(FileNotFoundError, match="--variants forecast-perfect"):
        ablations.main(["train", "--stage", "dpc", "--variants", "forecast-perfect", "--out", str(out)])

    ev = ["evaluate", "--days", "[[8,1]]", "--out", str(out), "--planners", "mpc-rom"]
    assert ablations.main(ev) == 0
    js = tmp_path / "abl.json"
    assert ablations.main(["table", "--out", str(out), "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    rows = {r["variant"]: r for r in res["stages"]["es"]}
    assert set(rows) == {"paper", "pair-rank"} and res["stages"]["ppo"] == res["stages"]["dpc"] == []
    assert res["kept"] == [] and res["reference_cost"]["dr"] > 0
    # the second path: each controller's cost on the one DR and one non-DR case, from Table III files
    t3 = pd.concat([pd.read_csv(out / name / "table_iii.csv") for name in ("eval", "reference")])
    t3 = t3[t3["plant"] == "rom"].set_index("controller")
    for variant, row in rows.items():
        assert row["screen"] and row["seeds"] == [0] and row["generations"] == 2
        assert row["snr"] is not None and row["snr"] > 0
        name = f"ES {variant}@0.01x#s0"
        for key, col in (("dr", "dr"), ("non_dr", "non_dr")):
            want = t3.loc[name, col] / t3.loc["MPC-ROM", col]
            assert row["ratio_to_mpc_rom"][key] == pytest.approx(want, rel=1e-9)
        assert row["command"].startswith("python recipes/es.py") and "train.generations=2" in row["command"]
    md = (tmp_path / "abl.md").read_text()
    assert "## What moves ES" in md and "0 (screen)" in md and "`pair-rank`" in md

    # a table written again from fewer runs keeps the committed rows it does not recompute
    paper = out / "es" / "paper-b0.01-s0"
    paper.rename(out / "es" / "moved")
    assert ablations.main(["table", "--out", str(out), "--json", str(js)]) == 0
    res2 = json.loads(js.read_text())
    assert res2["kept"] == ["es paper 0.01x"] and {r["variant"] for r in res2["stages"]["es"]} == set(rows)
    assert next(r for r in res2["stages"]["es"] if r["variant"] == "paper") == rows["paper"]
    assert ablations.main(["table", "--out", str(out), "--json", str(js), "--fresh"]) == 0
    assert {r["variant"] for r in json.loads(js.read_text())["stages"]["es"]} == {"pair-rank"}


def test_merge_refuses_another_denominator_or_protocol():
    base = {"protocol": {"days": [[8, 1]]}, "rom": {"sha256": "a"}, "reference_cost": {"dr": 100.0, "non_dr": 80.0}}
    row = {"variant": "paper", "budget": 1.0, "seeds": [0, 1, 2]}
    prev = {**base, "stages": {"es": [row]}}
    mine = {**base, "stages": {"es": [{**row, "seeds": [0]}]}}
    got = ablations.merge(json.loads(json.dumps(mine)), prev)
    assert got["stages"]["es"] == [row] and got["kept"] == ["es paper 1x"]  # three seeds beat a one-seed rerun
    with pytest.raises(ValueError, match="cost moved"):
        ablations.merge({**mine, "reference_cost": {"dr": 100.5, "non_dr": 80.0}}, prev)
    with pytest.raises(ValueError, match="protocol"):
        ablations.merge({**mine, "protocol": {"days": [[8, 2]]}}, prev)


def test_ablation_cli_refuses_unknown_variants_and_bad_seeds(tmp_path):
    with pytest.raises(ValueError, match="unknown es variants"):
        ablations.main(["train", "--variants", "adamw", "--out", str(tmp_path)])
    with pytest.raises(ValueError, match="--seeds"):
        ablations.main(["train", "--seeds", "a", "--out", str(tmp_path)])
    assert not any(tmp_path.iterdir())


def _row(variant, ratios, cis, screen=False):
    return {"variant": variant, "budget": 1.0, "screen": screen, "ratio_to_mpc_rom": ratios, "ci95": cis}


def test_findings_judge_the_whole_interval_against_the_paper_and_the_parent():
    es = [
        _row("paper", {"dr": 2.1, "non_dr": 1.36}, {"dr": [1.9, 2.4], "non_dr": [1.33, 1.40]}),
        _row("good", {"dr": 1.3, "non_dr": 1.12}, {"dr": [1.2, 1.36], "non_dr": [1.10, 1.15]}),
        _row("screen", {"dr": 1.0, "non_dr": 1.0}, {"dr": [0.9, 1.1], "non_dr": [0.9, 1.1]}, screen=True),
    ]
    ppo = [_row("default", {"dr": 1.25, "non_dr": 1.05}, {"dr": [1.21, 1.30], "non_dr": [1.03, 1.07]})]
    res = {"stages": {"es": es, "ppo": ppo}, "base": {"ppo": {"parent": "good"}}}
    f = "\n".join(ablations_report.findings(res, "es"))
    assert "`good`" in f and "`screen`" not in f  # screens are never the verdict
    assert "DR: 1.300× [1.200–1.360] against the paper's 1.37×: **met**" in f
    assert "non-DR: 1.120× [1.100–1.150] against the paper's 1.13×: **undecided**" in f
    f = "\n".join(ablations_report.findings(res, "ppo"))
    assert "**not met**: even the interval's lower end is 0.020 above it" in f
    assert "DR: `default` 1.250× against its ES parent's 1.300×: not shown ahead" in f
    assert "non-DR: `default` 1.050× against its ES parent's 1.120×: ahead" in f
    assert ablations_report.findings({"stages": {"es": es[2:]}}, "es") == [
        "- No ES row has three seeds yet: the screens decide nothing."
    ]


def test_value_of_information_says_what_share_of_the_gap_the_forecast_closes():
    def r(variant, dr, non_dr, screen=False):
        return {
            **_row(
                variant,
                {"dr": dr, "non_dr": non_dr},
                {"dr": [dr - 0.01, dr + 0.01], "non_dr": [non_dr - 0.01, non_dr + 0.01]},
                screen,
            ),
            "seeds": [0] if screen else [0, 1, 2],
        }

    voi = {
        "protocol": {"days": [[8, 1], [8, 9]], "dr_seed": 2026},
        "stages": {"dpc": [r("default", 1.08, 1.04), r("forecast-perfect", 1.02, 1.03, screen=True)]},
        "planners": {"MPC-ROM (noisy)": r("x", 1.05, 1.01)},
    }
    res = {"voi": voi}
    md = "\n".join(ablations_report.voi_section(res))
    assert "| ES→DPC | none | `dpc` `default` | 0,1,2 | 1.080× [1.070–1.090]" in md
    assert "| ES→DPC | perfect | `dpc` `forecast-perfect` | 0 (screen) |" in md
    assert "| MPC-ROM (noisy) | noisy | – | – | 1.050×" in md
    # (0.08 - 0.02) / 0.08 = 75 % of the DR gap, (0.04 - 0.03) / 0.04 = 25 % of the non-DR one
    assert (
        "ES→DPC, DR (one-seed screen): 1.080× without a forecast, 1.020× with the perfect one: the forecast closes 75 %"
        in md
    )
    assert "ES→DPC, non-DR (one-seed screen): 1.040× without a forecast, 1.030× with the perfect one: " in md
    assert "the forecast closes 25 %" in md
    assert "2 of the test days (8-01 to 8-09" in md and "validation days" not in md  # no validation costs given
    voi["stages"]["dpc"][1].update(ratio_to_mpc_rom={"dr": 1.1, "non_dr": 1.05}, val_cost=99.0)
    voi["stages"]["dpc"][0]["val_cost"] = 100.0
    md = "\n".join(ablations_report.voi_section(res))
    assert "1.080× without a forecast, 1.100× with the perfect one: the forecast does not close the gap" in md
    assert "the perfect-forecast policy costs 99.00 a day against 100.00 without the forecast (-1.0 %)" in md
    assert ablations_report.voi_section({"stages": {}}) == []
