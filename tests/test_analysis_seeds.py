"""analysis/ over several training seeds: the ``<learner>#s<seed>`` naming convention, the
stratified two-level bootstrap (seeds, then each seed's test cases), the goal rule on intervals
(met / not met / undecided), ``results.json``'s seed rows next to the old single rows, the report,
the README blocks, and the figures' seed bands — on small hand-made evaluation folders and MLflow
runs (no EnergyPlus, no training)."""

from __future__ import annotations

import json
import math
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from torchrl_bldg.evaluation.kpis import ID_COLUMNS, TRACE_COLUMNS

DAYS = [(8, d) for d in range(1, 7)]  # 6 test days, each with and without DR: 6 cases per day type
STEPS = 4  # steps per synthetic episode (the cost of a day is spread over them)


# ============================================================================ hand-made evaluation folders
def _episode(plant: str, ctl: str, month: int, day: int, has_dr: int, cost: float) -> pd.DataFrame:
    step = np.arange(STEPS)
    cols = {c: np.zeros(STEPS) for c in TRACE_COLUMNS}
    cols |= {
        "step": step,
        "hour": step * 24 // STEPS,
        "cost": np.full(STEPS, cost / STEPS),
        "comfort_low": np.full(STEPS, 20.0),
        "comfort_high": np.full(STEPS, 24.0),
        "T_da": np.full(STEPS, 13.0),
        "power": 10.0 + step,
        "p_bar": np.full(STEPS, 30.0),
        "dr": (has_dr * ((step == 1) | (step == 2))).astype(int),
        "weekday": np.ones(STEPS, dtype=int),
    }
    for i in range(1, 6):
        cols[f"T_next_{i}"] = np.full(STEPS, 22.0)
        cols[f"m_dot_{i}"] = np.full(STEPS, 0.5)
    cols["reward"] = -cols["cost"]
    ids = {"plant": plant, "controller": ctl, "case": _label(month, day, has_dr), "month": month, "day": day}
    return pd.DataFrame({**ids, "has_dr": has_dr, **cols})[list(ID_COLUMNS) + list(TRACE_COLUMNS)]


def _label(month: int, day: int, has_dr: int) -> str:
    return f"{month}-{day}" + ("-dr" if has_dr else "")


def write_eval(folder: Path, costs: dict[tuple[str, str], dict[str, list[float]]], run_id: str = "eval-run") -> Path:
    """An evaluation folder in the layout of ``recipes/evaluate.py`` whose daily costs are
    ``costs[(plant, controller)][day type]`` (one per day of :data:`DAYS`)."""
    from analysis.sources import table_from_traces

    folder.mkdir(parents=True)
    frames = [
        _episode(plant, ctl, m, d, has_dr, c[k][i])
        for (plant, ctl), c in costs.items()
        for k, has_dr in (("non_dr", 0), ("dr", 1))
        for i, (m, d) in enumerate(DAYS)
    ]
    tr = pd.concat(frames, ignore_index=True)
    tr.to_csv(folder / "traces.csv.gz", index=False, float_format="%.10g")
    table = table_from_traces(pd.read_csv(folder / "traces.csv.gz"))
    rows = [
        {"plant": p, "controller": c, "non_dr": v["non_dr"], "dr": v["dr"], "n_non_dr": len(DAYS), "n_dr": len(DAYS)}
        for p, t in table.items()
        for c, v in t.items()
    ]
    pd.DataFrame(rows).to_csv(folder / "table_iii.csv", index=False)
    kp = [
        {"plant": r["plant"], "controller": r["controller"], "day_type": k, "n_days": len(DAYS), "cost": r[k]}
        for r in rows
        for k in ("non_dr", "dr")
    ]
    pd.DataFrame(kp).to_csv(folder / "kpis.csv", index=False)
    cases = [
        {
            "case": _label(m, d, h),
            "month": m,
            "day": d,
            "dr": None if not h else {"start_step": 1, "duration_steps": 2, "p_limit_kw": 30.0, "chi": None},
        }
        for m, d in DAYS
        for h in (0, 1)
    ]
    (folder / "cases.json").write_text(json.dumps(cases))
    (folder / "results.json").write_text(json.dumps({**table, "runs": {"evaluate": run_id}}))
    ctl = {c: {"kind": "mpc" if c.startswith("MPC") else "policy", "source": c} for _, c in costs}
    (folder / "controllers.json").write_text(json.dumps(ctl))
    return folder


SEED_EFFECT = (-0.04, 0.0, 0.05)  # RL-PPO's DR ratio to MPC-ROM per seed: 1.05 + this (mean ≈ 1.053)


def synthetic_costs(plants=("rom",), seeds=(0, 1, 2)) -> dict:
    """MPC-ROM, MPC-LIN (1.2 × MPC-ROM), RL-PPO over ``seeds`` (non-DR 1.3 × MPC-ROM: not within
    5 %; DR (1.05 + seed effect) × MPC-ROM: straddles 1.05), RL-ES without seeds (1.5 ×), ES→DPC
    with one seed (1.02 ×: within 5 %), rule-based — with small per-case noise."""
    rng = np.random.default_rng(123)
    out = {}
    for plant in plants:
        grow = 1.0 if plant == "rom" else 1.3
        mpc = {
            "non_dr": [grow * (100.0 + 10 * i) for i in range(len(DAYS))],
            "dr": [grow * (90.0 + 10 * i) for i in range(len(DAYS))],
        }
        out[(plant, "MPC-ROM")] = mpc
        out[(plant, "MPC-LIN")] = {k: [1.2 * v for v in mpc[k]] for k in mpc}
        for s in seeds:
            eps = rng.normal(0.0, 0.01, (2, len(DAYS)))
            out[(plant, f"RL-PPO#s{s}")] = {
                "non_dr": [v * (1.3 + e) for v, e in zip(mpc["non_dr"], eps[0])],
                "dr": [v * (1.05 + SEED_EFFECT[s % 3] + e) for v, e in zip(mpc["dr"], eps[1])],
            }
        out[(plant, "RL-ES")] = {k: [1.5 * v for v in mpc[k]] for k in mpc}
        eps = rng.normal(0.0, 0.003, (2, len(DAYS)))
        out[(plant, "ES→DPC#s4")] = {k: [v * (1.02 + e) for v, e in zip(mpc[k], eps[j])] for j, k in enumerate(mpc)}
        out[(plant, "rule-based")] = {k: [3.0 * v for v in mpc[k]] for k in mpc}
    return out


@pytest.fixture(scope="module")
def seeds_eval(tmp_path_factory) -> Path:
    return write_eval(tmp_path_factory.mktemp("seeds") / "eval", synthetic_costs(("rom", "energyplus")))


@pytest.fixture(scope="module")
def seeds_report(seeds_eval, tmp_path_factory) -> tuple[dict, Path]:
    from analysis.report import build

    out = tmp_path_factory.mktemp("seeds_report")
    return build(seeds_eval, out, figures=False), out


# ============================================================================ the naming convention
def test_split_seed_and_the_order_of_seeds():
    from analysis.sources import order_controllers, seed_name, split_seed
    from analysis.stats import seed_groups

    assert split_seed("RL-PPO#s0") == ("RL-PPO", 0)
    assert split_seed("RL-PPO#s12") == ("RL-PPO", 12)
    assert split_seed("ES→DPC#s3") == ("ES→DPC", 3)
    assert split_seed("a#s1#s2") == ("a#s1", 2)
    for single in ("MPC-ROM", "rule-based", "RL-PPO", "RL#sx", "RL#s", "#s1x"):
        assert split_seed(single) == (single, None)
    assert split_seed(seed_name("ES→DPC+300", 7)) == ("ES→DPC+300", 7)
    names = ["MPC-ROM", "RL-PPO#s10", "zz#s1", "RL-PPO#s2", "RL-ES", "zz", "RL-PPO#s0", "aa"]
    assert order_controllers(names) == ["RL-PPO#s0", "RL-PPO#s2", "RL-PPO#s10", "RL-ES", "MPC-ROM", "aa", "zz", "zz#s1"]
    g = seed_groups(["RL-PPO#s2", "MPC-ROM", "RL-PPO#s0"])
    assert g == {"RL-PPO": [(0, "RL-PPO#s0"), (2, "RL-PPO#s2")], "MPC-ROM": [(None, "MPC-ROM")]}
    with pytest.raises(ValueError, match="with and without a seed"):
        seed_groups(["RL-PPO", "RL-PPO#s1"])


# ============================================================================ the bootstrap
def test_bootstrap_interval_contains_the_mean_is_reproducible_and_shrinks_with_more_cases():
    from analysis.stats import stratified_bootstrap_ci

    rng = np.random.default_rng(0)
    few = 100.0 + rng.normal(0.0, 10.0, (3, 8))  # 3 seeds × 8 cases
    many = 100.0 + rng.normal(0.0, 10.0, (3, 200))
    m, (lo, hi) = stratified_bootstrap_ci(few)
    assert m == pytest.approx(few.mean()) and lo < m < hi
    assert stratified_bootstrap_ci(few) == (m, (lo, hi))  # a fixed seed: the same interval
    other = stratified_bootstrap_ci(few, seed=1)[1]
    assert other != (lo, hi) and other == pytest.approx((lo, hi), rel=0.05)
    m2, (lo2, hi2) = stratified_bootstrap_ci(many)
    assert lo2 < m2 < hi2 and (hi2 - lo2) < 0.5 * (hi - lo)
    # seeds that differ widen the interval: it is over seeds, not only over cases
    spread = few + np.array([[-20.0], [0.0], [20.0]])
    _, (a, b) = stratified_bootstrap_ci(spread)
    assert b - a > 2 * (hi - lo)
    # the 3 seeds' known costs (per-seed means 100, 110, 120): the mean, inside the seeds' range
    known = np.repeat([[100.0], [110.0], [120.0]], 4, axis=1)
    m3, (lo3, hi3) = stratified_bootstrap_ci(known)
    assert m3 == pytest.approx(110.0) and 100.0 <= lo3 < 110.0 < hi3 <= 120.0


def test_bootstrap_outer_level_is_scipys_and_ratios_are_paired():
    from scipy.stats import bootstrap

    from analysis.stats import stratified_bootstrap_ci

    rng = np.random.default_rng(5)
    one_case = rng.normal(100.0, 10.0, (6, 1))  # one case per seed: a plain bootstrap over seeds
    ref = bootstrap(
        (one_case[:, 0],), np.mean, method="percentile", n_resamples=9999, batch=1000, rng=np.random.default_rng(0)
    )
    _, ci = stratified_bootstrap_ci(one_case)
    assert ci == pytest.approx((ref.confidence_interval.low, ref.confidence_interval.high), rel=1e-12)
    # one seed: the cases are resampled; one seed and one case: the point
    x = rng.normal(100.0, 10.0, (1, 12))
    m, (lo, hi) = stratified_bootstrap_ci(x)
    assert lo < m < hi
    assert stratified_bootstrap_ci([[5.0]]) == (5.0, (5.0, 5.0))
    assert all(math.isnan(v) for v in (stratified_bootstrap_ci(np.zeros((3, 0)))[0], *stratified_bootstrap_ci([[]])[1]))
    # the ratio to a deterministic reference is paired by case: a learner at exactly 1.1 × the
    # reference on every case has the interval (1.1, 1.1) however different the cases are
    mpc = np.linspace(50.0, 300.0, 10)
    r, (rlo, rhi) = stratified_bootstrap_ci(np.stack([1.1 * mpc] * 3), mpc)
    assert (r, rlo, rhi) == pytest.approx((1.1, 1.1, 1.1), rel=1e-12)
    noisy = np.stack([mpc * (1.1 + rng.normal(0, 0.01, 10)) for _ in range(3)])
    r, (rlo, rhi) = stratified_bootstrap_ci(noisy, mpc)
    assert r == pytest.approx(noisy.mean() / mpc.mean()) and rlo < r < rhi and rhi - rlo < 0.03
    with pytest.raises(ValueError, match="reference"):
        stratified_bootstrap_ci(noisy, mpc[:3])
    # a reference paired by seed and case (the same policies on the other plant): each seed at
    # exactly 1.3 × its own reference, however the seeds differ, gives (1.3, 1.3)
    other = np.stack([mpc * f for f in (0.8, 1.0, 1.4)])
    r, (rlo, rhi) = stratified_bootstrap_ci(1.3 * other, other)
    assert (r, rlo, rhi) == pytest.approx((1.3, 1.3, 1.3), rel=1e-12)
    # against a per-case reference the same costs vary with the seeds
    assert np.diff(stratified_bootstrap_ci(1.3 * other, mpc)[1])[0] > 0.1
    with pytest.raises(ValueError, match="reference"):
        stratified_bootstrap_ci(noisy, other[:2])


# ============================================================================ the goal rule
@pytest.mark.parametrize(
    ("ci", "kw", "verdict"),
    [
        ((1.00, 1.04), {"upper": 1.05}, "met"),  # inside
        ((1.00, 1.05), {"upper": 1.05}, "met"),  # at the goal (≤)
        (1.05, {"upper": 1.05}, "met"),  # a single value at the goal
        ((1.06, 1.20), {"upper": 1.05}, "not met"),  # wholly outside
        ((1.05 + 1e-9, 1.2), {"upper": 1.05}, "not met"),
        ((1.01, 1.09), {"upper": 1.05}, "undecided"),  # straddling
        ((0.90, 0.99), {"upper": 1.0, "strict": True}, "met"),  # ahead of MPC-LIN (< 1)
        ((0.90, 1.00), {"upper": 1.0, "strict": True}, "undecided"),  # at a strict goal: touches it
        ((1.00, 1.10), {"upper": 1.0, "strict": True}, "not met"),
        (1.0, {"upper": 1.0, "strict": True}, "not met"),
        ((1.10, 1.20), {"lower": 1.0}, "met"),  # a lower bound
        ((0.80, 0.90), {"lower": 1.0}, "not met"),
        ((1.18, 1.19), {"lower": 1.185, "upper": 1.195}, "undecided"),  # a two-sided goal
        ((1.186, 1.194), {"lower": 1.185, "upper": 1.195}, "met"),
        ((1.17, 1.21), {"lower": 1.185, "upper": 1.195}, "undecided"),  # covers the goal: straddles both
        ((1.20, 1.30), {"lower": 1.185, "upper": 1.195}, "not met"),
        ((math.nan, 1.0), {"upper": 1.05}, "undecided"),
    ],
)
def test_goal_verdict(ci, kw, verdict):
    from analysis.stats import goal_verdict

    assert goal_verdict(ci, **kw) == verdict
    assert goal_verdict(list(ci) if isinstance(ci, tuple) else ci, **kw) == verdict  # from results.json


def test_goal_verdict_refuses_nonsense():
    from analysis.stats import goal_verdict

    with pytest.raises(ValueError, match="bound"):
        goal_verdict((1.0, 1.1))
    with pytest.raises(ValueError, match="low > high"):
        goal_verdict((1.1, 1.0), upper=1.05)


def test_paper_word_follows_the_goal_rule():
    from analysis.report import paper_word

    assert paper_word(1.10, None, 1.19) == "better than" and paper_word(1.30, None, 1.19) == "worse than"
    assert paper_word(1.192, None, 1.19) == "equal to"
    assert paper_word(1.10, (1.05, 1.15), 1.19) == "better than"
    assert paper_word(1.20, (1.15, 1.25), 1.19) == "**undecided** against"


# ============================================================================ results.json
def test_results_json_seed_rows_and_single_rows(seeds_eval, seeds_report):
    from analysis.stats import stratified_bootstrap_ci

    res, out = seeds_report
    on_disk = json.loads((out / "results.json").read_text())
    costs = synthetic_costs(("rom", "energyplus"))
    for plant in ("rom", "energyplus"):
        rows = on_disk[plant]
        assert set(rows) == {"RL-PPO", "RL-ES", "ES→DPC", "MPC-ROM", "MPC-LIN", "rule-based"}  # no "#s" rows
        for single in ("RL-ES", "MPC-ROM", "MPC-LIN", "rule-based"):  # today's shape
            assert set(rows[single]) == {"non_dr", "dr"}
            assert rows[single]["dr"] == pytest.approx(np.mean(costs[(plant, single)]["dr"]), rel=1e-9)
        ppo = rows["RL-PPO"]
        over_rom = ["ratio_energyplus_to_rom"] if plant == "energyplus" else []  # the same seeds on the ROM
        assert list(ppo) == [
            "non_dr",
            "dr",
            "seeds",
            "per_seed",
            "ci95",
            "ratio_to_mpc_rom",
            "ratio_to_mpc_lin",
            *over_rom,
        ]
        assert ppo["seeds"] == [0, 1, 2]
        mpc = np.array(costs[(plant, "MPC-ROM")]["dr"])
        for k in ("non_dr", "dr"):
            per = [np.mean(costs[(plant, f"RL-PPO#s{s}")][k]) for s in (0, 1, 2)]
            assert ppo["per_seed"][k] == pytest.approx(per, rel=1e-9)
            assert ppo[k] == pytest.approx(np.mean(per), rel=1e-9)
            lo, hi = ppo["ci95"][k]
            assert lo < ppo[k] < hi
            r = ppo["ratio_to_mpc_rom"]
            assert r[k] == pytest.approx(ppo[k] / rows["MPC-ROM"][k], rel=1e-9)
            assert r["ci95"][k][0] < r[k] < r["ci95"][k][1]
            lin = ppo["ratio_to_mpc_lin"]
            assert lin[k] == pytest.approx(r[k] / 1.2, rel=1e-9)
            assert lin["ci95"][k] == pytest.approx([v / 1.2 for v in r["ci95"][k]], rel=1e-6)  # paired: exact
        if over_rom:
            rom_x = np.array([costs[("rom", f"RL-PPO#s{s}")]["dr"] for s in (0, 1, 2)])
            ep_x = np.array([costs[(plant, f"RL-PPO#s{s}")]["dr"] for s in (0, 1, 2)])
            o = ppo["ratio_energyplus_to_rom"]
            assert o["dr"] == pytest.approx(ep_x.mean() / rom_x.mean(), rel=1e-9)
            assert o["ci95"]["dr"] == pytest.approx(list(stratified_bootstrap_ci(ep_x, rom_x)[1]))
        x = np.array([costs[(plant, f"RL-PPO#s{s}")]["dr"] for s in (0, 1, 2)])  # cases in label order = DAYS order
        assert ppo["ratio_to_mpc_rom"]["ci95"]["dr"] == pytest.approx(list(stratified_bootstrap_ci(x, mpc)[1]))
        dpc = rows["ES→DPC"]  # one seed named with #s: a seed row, its interval over the cases
        assert dpc["seeds"] == [4] and len(dpc["per_seed"]["dr"]) == 1
        assert dpc["ci95"]["dr"][0] < dpc["dr"] < dpc["ci95"]["dr"][1]
    assert on_disk["statistics"]["n_resamples"] == 9999 and on_disk["statistics"]["seed"] == 0
    assert on_disk["ratios"]["rom"]["dr"]["RL-PPO/MPC-ROM"] == pytest.approx(
        on_disk["rom"]["RL-PPO"]["dr"] / on_disk["rom"]["MPC-ROM"]["dr"]
    )
    assert json.loads(json.dumps(res, ensure_ascii=False)) == on_disk


def test_single_seed_evaluation_keeps_the_old_shape(tmp_path):
    from analysis.report import build

    costs = {k: v for k, v in synthetic_costs(seeds=()).items() if "#s" not in k[1]}
    costs[("rom", "RL-PPO")] = {k: [1.3 * v for v in costs[("rom", "MPC-ROM")][k]] for k in ("non_dr", "dr")}
    ev = write_eval(tmp_path / "single", costs)
    res = build(ev, tmp_path / "out", figures=False)
    on_disk = json.loads((tmp_path / "out" / "results.json").read_text())
    assert "statistics" not in on_disk and set(on_disk) == {"rom", "runs", "source", "ratios"}
    assert all(set(v) == {"non_dr", "dr"} for v in on_disk["rom"].values()) and res["rom"] == on_disk["rom"]
    md = (tmp_path / "out" / "report.md").read_text()
    assert "| controller | DR | non-DR | DR / MPC-ROM | non-DR / MPC-ROM |" in md and "seeds" not in md
    assert "- ROM, DR days: RL-PPO within 5 % of MPC-ROM — **not met: 1.300× vs ≤ 1.05×** (gap +30.0 %)." in md


def test_mismatched_cases_of_the_seeds_are_refused(tmp_path):
    from analysis.report import build

    ev = write_eval(tmp_path / "ev", {k: v for k, v in synthetic_costs().items()})
    tr = pd.read_csv(ev / "traces.csv.gz")
    tr = tr[~((tr["controller"] == "RL-PPO#s1") & (tr["case"] == "8-3-dr"))]
    tr.to_csv(ev / "traces.csv.gz", index=False, float_format="%.10g")
    t3 = pd.read_csv(ev / "table_iii.csv")
    t3.loc[t3["controller"] == "RL-PPO#s1", "dr"] = (
        tr[(tr["controller"] == "RL-PPO#s1") & (tr["has_dr"] == 1)].groupby("case")["cost"].sum().mean()
    )
    t3.to_csv(ev / "table_iii.csv", index=False)
    with pytest.raises(ValueError, match=r"rom/RL-PPO/dr: not every controller ran the same test cases.*8-3-dr"):
        build(ev, tmp_path / "out", figures=False)


# ============================================================================ the report and the README
def test_report_renders_intervals_seed_counts_and_verdicts(seeds_report):
    from analysis.report import fmt_ci
    from analysis.stats import goal_verdict

    res, out = seeds_report
    md = (out / "report.md").read_text()
    assert "RL-PPO (seeds 0, 1, 2), ES→DPC (seeds 4)" in md and "stratified bootstrap" in md
    assert "| controller | seeds | DR | non-DR | DR / MPC-ROM | non-DR / MPC-ROM |" in md
    for plant, P in (("rom", "ROM"), ("energyplus", "EnergyPlus")):
        p = res[plant]
        ppo = p["RL-PPO"]
        r = ppo["ratio_to_mpc_rom"]
        row = (
            f"| RL-PPO | 3 | {fmt_ci(ppo['dr'], ppo['ci95']['dr'], '{:.2f}')} | "
            f"{fmt_ci(ppo['non_dr'], ppo['ci95']['non_dr'], '{:.2f}')} | "
            f"{fmt_ci(r['dr'], r['ci95']['dr'])} | {fmt_ci(r['non_dr'], r['ci95']['non_dr'])} |"
        )
        assert row in md and re.search(r"\| RL-PPO \| 3 \| \d+\.\d\d \[\d+\.\d\d–\d+\.\d\d\] \|", row)
        assert f"| MPC-ROM | – | {p['MPC-ROM']['dr']:.2f} |" in md and f"| RL-ES | 1 | {p['RL-ES']['dr']:.2f} |" in md
        # the verdicts: the goal rule on the intervals (DR straddles 1.05, non-DR wholly above it)
        assert goal_verdict(r["ci95"]["dr"], upper=1.05) == "undecided"
        assert goal_verdict(r["ci95"]["non_dr"], upper=1.05) == "not met"
        for k, label, verdict in (("dr", "DR", "undecided"), ("non_dr", "non-DR", "not met")):
            assert (
                f"- {P}, {label} days: RL-PPO within 5 % of MPC-ROM — **{verdict}: {fmt_ci(r[k], r['ci95'][k])} "
                f"vs ≤ 1.05×** (gap {100 * (r[k] - 1):+.1f} %; mean of 3 seeds, 95 % interval)." in md
            )
        lin = ppo["ratio_to_mpc_lin"]
        assert f"RL-PPO ahead of MPC-LIN — **met: {fmt_ci(lin['dr'], lin['ci95']['dr'])} vs < 1×**" in md
        assert f"RL-PPO ahead of MPC-LIN — **not met: {fmt_ci(lin['non_dr'], lin['ci95']['non_dr'])} vs < 1×**" in md
        d = p["ES→DPC"]["ratio_to_mpc_rom"]
        assert f"best DPC pipeline (ES→DPC) within 5 % of MPC-ROM — **met: {fmt_ci(d['dr'], d['ci95']['dr'])}**" in md
        assert f"- {P}, DR: RL-ES vs MPC-LIN 1.250× — behind MPC-LIN by 25.0 %." in md  # a single row: as before
        assert f"- {P}, DR: PPO fine-tuning reduces RL-ES's cost" in md and "from the seed means, no interval" in md
    assert "## Per-seed mean daily cost" in md
    for s, v in zip(res["rom"]["RL-PPO"]["seeds"], res["rom"]["RL-PPO"]["per_seed"]["dr"]):
        assert f"| ROM | RL-PPO | {s} | {v:.2f} |" in md
    assert re.search(r"RL-PPO/MPC-ROM = \d\.\d{3}× \[\d\.\d{3}–\d\.\d{3}\] vs the paper's 1\.19× — ", md)


def test_readme_blocks_from_a_multi_seed_results_json(seeds_report, tmp_path):
    from analysis.readme_tables import main

    res, out = seeds_report
    readme = tmp_path / "README.md"
    names = ("table_iii_rom", "table_iii_energyplus", "goals")
    readme.write_text("".join(f"<!-- BEGIN generated:{n} -->\nold\n<!-- END generated:{n} -->\n" for n in names))
    args = ["--readme", str(readme), "--analysis", str(out / "results.json"), "--results", str(tmp_path)]
    assert main(args) == 0 and main(args + ["--check"]) == 0
    text, md = readme.read_text(), (out / "report.md").read_text()
    goal_lines = [
        line
        for line in md.splitlines()
        if line.startswith("- ") and ("within 5 % of MPC-ROM" in line or "ahead of MPC-LIN —" in line)
    ]
    assert goal_lines and all(line in text for line in goal_lines)  # the report's sentences, from the JSON
    table = next(line for line in md.splitlines() if line.startswith("| RL-PPO | 3 |"))
    assert table in text and "**undecided:" in text


# ============================================================================ figures
def test_figures_draw_seed_means_with_bands(seeds_eval, tmp_path):
    from analysis.figures import fig5_day_profile, fig6_controllers, fig_rom_vs_energyplus
    from analysis.sources import EvalRun

    ev = EvalRun.load(seeds_eval)
    p6, i6 = fig6_controllers(ev, tmp_path)
    assert p6.is_file() and i6["controllers"] == ["RL-PPO", "RL-ES", "ES→DPC", "MPC-ROM", "MPC-LIN", "rule-based"]
    assert i6["seeds"] == {"RL-PPO": ["RL-PPO#s0", "RL-PPO#s1", "RL-PPO#s2"]}
    pr, ir = fig_rom_vs_energyplus(ev, tmp_path)
    assert pr.is_file() and ir["controllers"][0] == "RL-PPO" and "RL-PPO#s0" not in ir["controllers"]
    p5, i5 = fig5_day_profile(ev, tmp_path, controller="RL-PPO")  # a learner with seeds: its lowest seed
    assert p5.is_file() and i5["controller"] == "RL-PPO#s0"
    with pytest.raises(ValueError, match="not in the evaluation"):
        fig5_day_profile(ev, tmp_path, controller="RL-XYZ")


def test_seed_curve_mean_and_band_on_the_common_steps():
    from analysis.figures import seed_curve

    a = pd.DataFrame({"step": [0, 10, 20], "value": [10.0, 20.0, 30.0]})
    b = pd.DataFrame({"step": [5, 15, 30], "value": [0.0, 10.0, 40.0]})
    x, m, lo, hi = seed_curve([a, b])
    assert x.tolist() == [5, 10, 15, 20]
    ya, yb = np.array([15.0, 20.0, 25.0, 30.0]), np.array([0.0, 5.0, 10.0, 20.0])
    assert m == pytest.approx((ya + yb) / 2) and lo == pytest.approx(yb) and hi == pytest.approx(ya)
    assert seed_curve([a, pd.DataFrame({"step": [40, 50], "value": [1.0, 2.0]})]) is None  # no common range


@pytest.fixture(scope="module")
def seed_runs(tmp_path_factory):
    """Three two-stage runs of one configuration (seeds 0, 1, 2), one of another configuration
    (another ES learning rate), and two ES fine-tuning runs of one configuration (seeds 0, 1)."""
    from mlflow.tracking import MlflowClient

    uri = f"sqlite:///{tmp_path_factory.mktemp('seed_runs') / 'mlflow.db'}"
    c = MlflowClient(tracking_uri=uri)
    exp = {n: c.create_experiment(n) for n in ("bldg-two-stage", "bldg-es", "bldg-ppo")}
    t0 = 1_700_000_000_000
    ids: dict = {"parents": {}, "es": {}, "ppo": {}, "ft": []}

    def run(e, t, tags, params, curve):
        rid = c.create_run(exp[e], start_time=t, tags=tags).info.run_id
        for k, v in params.items():
            c.log_param(rid, k, v)
        for step, v in curve:
            c.log_metric(rid, "val/cost_dr", v, step=step)
            c.log_metric(rid, "val/cost_nodr", v / 2, step=step)
        c.set_terminated(rid)
        return rid

    for j, (seed, lr) in enumerate(((9, "0.5"), (0, "0.1"), (1, "0.1"), (2, "0.1"))):  # the other config oldest
        p = c.create_run(exp["bldg-two-stage"], start_time=t0 + 10 * j, tags={"stage": "parent", "local": "ppo"})
        pid = p.info.run_id
        common = {"seed": str(seed), "run_name": f"ts-s{seed}-{j}", "output_dir": f"/o/{j}", "es.lr": lr}
        es_end = 50_000 - 5_000 * seed  # the seeds' ES runs end at different env steps
        es_curve = [(s, 400.0 / (1 + k) + 30 * seed) for k, s in enumerate(range(0, es_end, 10_000))]
        es = run("bldg-es", t0 + 10 * j + 1, {"stage": "es", "mlflow.parentRunId": pid}, common, es_curve)
        ppo_params = {**common, "init_policy": f"models:/bldg-es/{j}", "train.env_steps_offset": str(es_end)}
        ppo_curve = [(50_000 + s, 180.0 / (1 + k) + 20 * seed) for k, s in enumerate(range(0, 40_000, 10_000))]
        ppo = run("bldg-ppo", t0 + 10 * j + 2, {"stage": "ppo", "mlflow.parentRunId": pid}, ppo_params, ppo_curve)
        c.set_terminated(pid)
        if lr == "0.1":
            ids["parents"][seed], ids["es"][seed], ids["ppo"][seed] = pid, es, ppo
        else:
            ids["other"] = pid
    for seed in (0, 1):
        params = {"seed": str(seed), "es.lr": "0.001", "init_policy": f"models:/bldg-ppo/{seed}"}
        ids["ft"].append(run("bldg-es", t0 + 100 + seed, {"stage": "es"}, params, [(0, 100.0 + seed), (10_000, 90.0)]))
    return uri, ids


def test_fig2_groups_the_seeds_of_one_configuration(seed_runs, tmp_path):
    from analysis.figures import fig2_two_stage
    from analysis.sources import Runs, group_seeds

    uri, ids = seed_runs
    runs = Runs(uri)
    path, info = fig2_two_stage(runs, tmp_path)
    assert path.is_file() and path.stat().st_size > 10_000
    r = info["runs"]
    assert (
        sorted(r["two_stage_parent"]) == sorted(ids["parents"].values()) and ids["other"] not in r["two_stage_parent"]
    )
    assert sorted(r["two_stage_es"]) == sorted(ids["es"].values())
    assert sorted(r["two_stage_ppo"]) == sorted(ids["ppo"].values())
    assert sorted(r["es_finetune"]) == sorted(ids["ft"])
    labels = {k: v for k, v in info["seeds"].items()}
    assert any(k.startswith("stage 1: ES mean of 3 seeds (0, 1, 2)") and v == [0, 1, 2] for k, v in labels.items())
    assert any(k.startswith("stage 2: PPO mean of 3 seeds") for k in labels)
    assert any(k.startswith("ES fine-tuning lr 0.001 mean of 2 seeds (0, 1)") for k in labels)
    # exactly the given parents: one parent is one curve (today's), a string run id
    _, one = fig2_two_stage(runs, tmp_path / "one", parent_id=[ids["parents"][1]])
    assert one["runs"]["two_stage_es"] == ids["es"][1] and not any("stage" in k for k in one["seeds"])
    # group_seeds: equal configs over seeds together (one run per seed), other configs apart
    es_runs = runs.experiment_runs("bldg-es")
    groups = [sorted(r.info.run_id for r in g) for g in group_seeds(es_runs)]
    assert sorted(ids["es"].values()) in groups and sorted(ids["ft"]) in groups and len(groups) == 3


def test_own_rom_runs_replace_the_rom_reference_of_their_learners(seeds_eval, tmp_path):
    """``--own-rom``: a learner evaluated on the ROM it was trained on (a run on the same cases)
    divides its plant cost by that cost, paired by seed and case; the others keep the ROM plant."""
    from analysis.plant import md_rom_to_plant, plant_goal_sentences
    from analysis.report import build
    from analysis.stats import stratified_bootstrap_ci

    costs = synthetic_costs(("rom", "energyplus"))  # the fixture's costs
    own = {
        k: {d: [0.5 * v for v in vals] for d, vals in c.items()}
        for k, c in costs.items()
        if k[0] == "rom" and "RL-PPO" in k[1]
    }
    own_dir = write_eval(tmp_path / "own", own)
    (own_dir / "config.yaml").write_text("env:\n  dataset: some/other/rom\n")
    res = build(seeds_eval, tmp_path / "out", figures=False, own_rom=[own_dir])
    ppo, es = res["energyplus"]["RL-PPO"], res["energyplus"]["RL-ES"]
    ep_x = np.array([costs[("energyplus", f"RL-PPO#s{s}")]["dr"] for s in (0, 1, 2)])
    own_x = np.array([own[("rom", f"RL-PPO#s{s}")]["dr"] for s in (0, 1, 2)])
    assert ppo["ratio_energyplus_to_rom"]["reference"] == "own ROM"
    assert ppo["ratio_energyplus_to_rom"]["dr"] == pytest.approx(ep_x.mean() / own_x.mean(), rel=1e-9)
    assert ppo["ratio_energyplus_to_rom"]["ci95"]["dr"] == pytest.approx(list(stratified_bootstrap_ci(ep_x, own_x)[1]))
    assert res["own_rom"]["RL-PPO"]["dataset"] == ["some/other/rom"] and res["own_rom"]["RL-PPO"]["seeds"] == [0, 1, 2]
    assert "ratio_energyplus_to_rom" not in es  # one row without seeds: as before
    table = md_rom_to_plant(res)
    assert f"| RL-PPO (own ROM) | {own_x.mean():.2f} |" in table and "(own ROM): the ROM columns" in table
    assert any("(on the ROM it was trained on)" in s for s in plant_goal_sentences(res, ("RL-PPO",)))
    report = (tmp_path / "out" / "report.md").read_text()
    assert f"--own-rom {own_dir}" in report.splitlines()[2]
    bad = write_eval(tmp_path / "bad", own)
    (bad / "cases.json").write_text(json.dumps(json.loads((bad / "cases.json").read_text())[:-1]))
    with pytest.raises(ValueError, match="cases differ"):
        build(seeds_eval, tmp_path / "out2", figures=False, own_rom=[bad])
