"""The quality-vs-compute curve end to end at tiny scale: ``train.snapshot_env_steps`` saves the
policy at the first iteration boundary past each budget, and
``analysis.compute_curve`` evaluates every snapshot on the reference evaluation's cases, with
ratios that equal the two evaluations' own Table III numbers and budget axes read from the
snapshots (a warm-started learner counting the ES stage it started from)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

ROOT = Path(__file__).resolve().parents[1]
PER_GEN = 8 * 2 * 288  # ES population 8 x 2 days x 288 steps
VAL = "validation.days=[[7,2]]"


def _run(args: list[str], env: dict) -> None:
    proc = subprocess.run([sys.executable, *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]


@pytest.fixture(scope="module")
def curve(tmp_path_factory):
    """A curve folder (ES 3 generations with 2 snapshots, DPC warm-started from the first) and a
    reference evaluation with MPC-ROM on one test day."""
    from torchrl_bldg.control.mpc import solver_available

    tmp = tmp_path_factory.mktemp("curve")
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MLFLOW_TRACKING_URI": f"sqlite:///{tmp / 'mlflow.db'}"}
    c = tmp / "curve"
    common = ["--no-progress", f"output_dir={c}", "tracking.register_name=null", VAL]
    snaps = f"train.snapshot_env_steps=[{PER_GEN},{2 * PER_GEN + 1}]"
    _run(["recipes/es.py", *common, "run_name=es-s0", "train.generations=3", "es.population_size=8", snaps], env)
    init = c / "es-s0" / "snapshots" / f"steps{PER_GEN}"
    dsnap = "train.snapshot_env_steps=[4608,9216]"  # DPC: 16 episodes x 288 per step
    dpc = ["recipes/dpc.py", *common, "run_name=dpc-s0", f"init_policy={init}", "dpc.steps=2"]
    _run([*dpc, "dpc.episodes_per_step=16", dsnap], env)
    solver = "cyipopt" if solver_available("cyipopt") else "ripopt"
    ref = ["recipes/evaluate.py", "--no-progress", "controllers=[mpc-rom]", "cases.days=[[8,2]]", "plant=rom"]
    _run(
        [*ref, f"output_dir={tmp}", "run_name=ref", "mpc.horizon=6", "mpc.resolve_every=48", f"mpc.solver={solver}"],
        env,
    )
    return c, tmp / "ref", tmp, env


def test_snapshots_at_the_first_boundary_past_each_budget(curve):
    c, *_ = curve
    got = {}
    for d in sorted((c / "es-s0" / "snapshots").iterdir()):
        meta = json.loads((d / "policy.json").read_text())["meta"]
        got[d.name] = (meta["snapshot_env_steps"], meta["run_env_steps"], meta["iteration"])
    # N = one generation: saved after generation 1; N = 2 generations + 1: after generation 3
    assert got == {
        f"steps{PER_GEN}": (PER_GEN, PER_GEN, 1),
        f"steps{2 * PER_GEN + 1}": (2 * PER_GEN + 1, 3 * PER_GEN, 3),
    }


def test_curve_points_agree_with_the_evaluations(curve, monkeypatch):
    from analysis import compute_curve as cc

    c, ref, tmp, env = curve
    monkeypatch.setenv("MLFLOW_TRACKING_URI", env["MLFLOW_TRACKING_URI"])
    data = cc.build(c, ref, tmp / "analysis", tmp / "evals")
    snaps = {(s["key"], s["fraction"]): s for s in cc.discover(c)}
    # fractions of the default budgets, env steps on the policy's axis, DPC's wall time includes ES's
    es1 = snaps[("es", PER_GEN / cc.LEARNERS["es"][1])]
    d1 = snaps[("dpc", 4608 / cc.LEARNERS["dpc"][1])]
    assert es1["env_steps"] == PER_GEN and d1["env_steps"] == PER_GEN + 4608
    assert d1["wall_time_s"] > es1["wall_time_s"]
    # every point's ratio is its Table III cost over the reference's MPC-ROM cost
    t3 = pd.read_csv(tmp / "evals" / "curve-eval" / "table_iii.csv").set_index("controller")
    mpc = pd.read_csv(ref / "table_iii.csv").set_index("controller").loc["MPC-ROM"]
    assert len(data["points"]) == 4
    for p in data["points"]:
        key = next(k for k, v in cc.LEARNERS.items() if v[0] == p["learner"])
        row = t3.loc[cc.entry_name({"key": key, "fraction": p["fraction"], "seed": 0})]
        for k in ("dr", "non_dr"):
            assert p[k] == pytest.approx(row[k], rel=1e-9)
            assert p["ratio_to_mpc_rom"][k] == pytest.approx(row[k] / mpc[k], rel=1e-9)
    assert (tmp / "analysis" / "figures" / "compute_curve.png").stat().st_size > 10_000
    assert any("ES→DPC" in line for line in data["findings"])
    assert "## Quality vs compute" in cc.md_section(data, "figures/compute_curve.png")


def test_reference_on_other_cases_is_refused(curve, monkeypatch, tmp_path):
    from analysis import compute_curve as cc

    c, ref, tmp, env = curve
    monkeypatch.setenv("MLFLOW_TRACKING_URI", env["MLFLOW_TRACKING_URI"])
    other = tmp_path / "other"
    other.mkdir()
    for f in ref.iterdir():
        if f.is_file():
            (other / f.name).write_bytes(f.read_bytes())
    cases = json.loads((other / "cases.json").read_text())
    (other / "cases.json").write_text(json.dumps(cases[:1]))
    with pytest.raises(ValueError, match="different cases"):
        cc.build(c, other, tmp_path / "a", tmp / "evals")


def _pt(learner, frac, dr, non_dr, half=0.01):
    r = {"dr": dr, "non_dr": non_dr, "ci95": {"dr": [dr - half, dr + half], "non_dr": [non_dr - half, non_dr + half]}}
    return {"learner": learner, "fraction": frac, "seeds": [0], "env_steps": 1e6 * frac, "wall_time_s": 60.0 * frac,
            "ratio_to_mpc_rom": r}  # fmt: skip


def test_findings_classify_the_gap_from_the_numbers():
    from analysis.compute_curve import findings

    # DR: 1.59 -> 1.39 (1x -> 2x), -0.2 per doubling, gap 0.2 left: the paper's 1.19 at 2 * 2**1 = 4x;
    # non-DR: 1.10 -> 1.099, not closing; ES->DPC meets 1.05 on DR days at 2x (interval 1.03-1.05)
    pts = [_pt("ES→PPO", 1.0, 1.59, 1.10), _pt("ES→PPO", 2.0, 1.39, 1.099)]
    pts += [_pt("ES→DPC", 1.0, 1.10, 1.0), _pt("ES→DPC", 2.0, 1.04, 1.0)]
    lines = findings(pts)
    ppo = next(line for line in lines if line.startswith("- ES→PPO"))
    assert "50 % of the 1× gap closed, -0.200 per doubling at the end: the paper's ratio at ≈ 4×" in ppo
    assert "non-DR" in ppo and "not closing" in ppo and "partly a compute gap (DR: closing, non-DR: not closing)" in ppo
    assert any("ES→DPC meets ≤ 1.05× MPC-ROM on DR days at **2×**" in line for line in lines)
    # the paper's ratios inside both intervals at 2x: a compute gap, closed
    closed = findings([_pt("ES→PPO", 1.0, 1.5, 1.2), _pt("ES→PPO", 2.0, 1.15, 1.05)])
    assert "**a compute gap (closed within the budgets measured)**" in closed[0] and "reached at 2×" in closed[0]
    # ES->DPC's best mean inside the goal, its interval across it: undecided, not met
    (dpc,) = findings([_pt("ES→DPC", 1.0, 1.10, 1.0), _pt("ES→DPC", 2.0, 1.045, 1.0, half=0.02)])
    assert "best 1.045× [1.025–1.065] at 2× (**undecided**: the mean is inside the goal" in dpc
    # a variant measured only to 1x states its points, no trend, and compares with ES->PPO where both measured
    lr = [_pt("ES→PPO (actor lr 5e-6)", f, 1.7, 1.21) for f in (0.5, 1.0)]
    ref = [_pt("ES→PPO", f, 1.6, r) for f, r in ((0.5, 1.25), (1.0, 1.20), (2.0, 1.1))]
    short = next(line for line in findings(lr + ref) if "lr 5e-6" in line)
    assert "measured to 1× only" in short and " → " not in short and "per doubling" not in short
    assert "DR 1.700× [1.690–1.710] at 1× (paper 1.19×: not met), above ES→PPO's mean at 2 of the 2 budgets" in short
    assert (
        "non-DR 1.210× [1.200–1.220] at 1× (paper 1.08×: not met), above ES→PPO's mean at 1 of the 2 budgets" in short
    )
    # a gap closed all but a sliver is not reported as 100 % closed
    near = findings([_pt("PPO from scratch", 1.0, 700.0, 40.0), _pt("PPO from scratch", 2.0, 1.5, 1.2)])[0]
    assert "99 % of the 1× gap closed" in near and "100 %" not in near


def test_the_section_says_which_rom_the_curve_was_measured_on(tmp_path):
    from analysis.compute_curve import SHIPPED_ROM, rom_record, rom_sentence

    here = rom_record()
    assert here["sha256"] == rom_record(SHIPPED_ROM)["sha256"] and here["n_a"] >= 1
    assert rom_sentence({"rom": here}).startswith("Measured on the shipped ROM")
    other = json.loads(SHIPPED_ROM.read_text())
    other["offset"] = [v + 0.1 for v in other["offset"]]  # another ROM: another digest
    (tmp_path / "rom.json").write_text(json.dumps(other))
    s = rom_sentence({"rom": rom_record(tmp_path / "rom.json")})
    assert "**not the shipped ROM**" in s and "rerun `make compute-curve`" in s
    assert rom_sentence({}) == "The curve does not record which ROM it was measured on."
