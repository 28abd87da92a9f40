"""analysis/: figures, report and README tables from a real evaluation run folder
(recipes/evaluate.py on Aug 2 with and without DR: two tiny policies, cheap MPC-ROM / MPC-LIN,
rule-based) and a real MLflow store. Checks: figures written and non-empty; results.json equal to
an independent recomputation from traces.csv.gz; the report's stated ratios equal those of the
tables; readme_tables fills the markers and --check detects staleness."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.costs import comfort_band, discomfort, dr_violation, energy, hvac_power, stage_cost

ROOT = Path(__file__).resolve().parents[1]
ZN = range(1, C.N_ZONES + 1)


@pytest.fixture(scope="module")
def eval_run(tmp_path_factory):
    """``(eval_dir, tracking_uri)`` of a real evaluation (ROM plant, one day × {no DR, DR})."""
    from torchrl_bldg.control.mpc import solver_available
    from torchrl_bldg.modules import PolicyMLP
    from torchrl_bldg.tracking import save_policy

    tmp = tmp_path_factory.mktemp("analysis_eval")
    p1 = save_policy(PolicyMLP(hidden=(16,), output_std=0.5, seed=0), tmp / "pol_ppo")
    p2 = save_policy(PolicyMLP(hidden=(16,), output_std=0.5, seed=1), tmp / "pol_es")
    uri = f"sqlite:///{tmp / 'mlflow.db'}"
    env = {**os.environ, "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1", "MLFLOW_TRACKING_URI": uri}
    solver = "cyipopt" if solver_available("cyipopt") else "ripopt"
    cmd = [
        sys.executable, str(ROOT / "recipes" / "evaluate.py"),
        f'controllers=["RL-PPO={p1}","RL-ES={p2}",mpc-rom,mpc-lin,rule-based]',
        "cases.days=[[8,2]]", "plant=rom", f"output_dir={tmp / 'out'}", "run_name=t",
        "mpc.horizon=6", "mpc.resolve_every=48", f"mpc.solver={solver}", "backend.num_workers=1",
    ]  # fmt: skip
    proc = subprocess.run(cmd, cwd=tmp, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return tmp / "out" / "t", uri


@pytest.fixture(scope="module")
def training_runs(eval_run):
    """A two-stage parent with ES and PPO child runs and two PPO-from-scratch runs, logged in the
    layout the recipes use (experiments, tags, params, val/* metrics against env steps)."""
    from mlflow.tracking import MlflowClient

    c = MlflowClient(tracking_uri=eval_run[1])
    exp = {n: c.create_experiment(n) for n in ("bldg-two-stage", "bldg-es", "bldg-ppo")}
    parent = c.create_run(exp["bldg-two-stage"], tags={"stage": "parent"}).info.run_id
    es = c.create_run(exp["bldg-es"], tags={"stage": "es", "mlflow.parentRunId": parent}).info.run_id
    ppo = c.create_run(
        exp["bldg-ppo"], tags={"stage": "ppo", "init": "es:models:/bldg-es/1", "mlflow.parentRunId": parent}
    ).info.run_id
    for k, step in enumerate(range(0, 50_000, 10_000)):
        for rid, base in ((es, 400.0), (ppo, 180.0)):
            s = step if rid == es else 50_000 + step
            c.log_metric(rid, "val/cost_dr", base / (1 + k), step=s)
            c.log_metric(rid, "val/cost_nodr", base / (2 + k), step=s)
    c.log_metric(ppo, "val/cost", 150.0, step=90_000)
    # an older sweep's 8-env run (superseded by the newer one below) and one unfinished run
    t0 = 1_700_000_000_000
    old = c.create_run(exp["bldg-ppo"], start_time=t0, tags={"stage": "ppo", "init": "scratch"}).info.run_id
    c.log_param(old, "ppo.num_envs", "8")
    c.log_metric(old, "val/cost", 5000.0, step=288)
    c.set_terminated(old)
    running = c.create_run(exp["bldg-ppo"], start_time=t0 + 3, tags={"stage": "ppo", "init": "scratch"}).info.run_id
    c.log_param(running, "ppo.num_envs", "512")
    scratch = {}
    for j, n in enumerate((8, 64)):
        rid = c.create_run(exp["bldg-ppo"], start_time=t0 + 1 + j, tags={"stage": "ppo", "init": "scratch"}).info.run_id
        c.log_param(rid, "ppo.num_envs", str(n))
        for k in range(4):
            c.log_metric(rid, "val/cost", 1000.0 / (1 + k) + n, step=(k + 1) * 288 * n)
            c.log_metric(rid, "time/wall_s", 10.0 * (k + 1), step=(k + 1) * 288 * n)
        scratch[n] = rid
    for rid in (parent, es, ppo, *scratch.values()):
        c.set_terminated(rid)
    return {"parent": parent, "es": es, "ppo": ppo, "scratch": scratch}


def recomputed_table(traces: pd.DataFrame) -> dict:
    """Mean daily cost per controller recomputed from the physical trace columns with
    building.costs (not the trace's own ``cost`` column)."""
    t = lambda c: torch.tensor(traces[c].to_numpy(dtype=np.float64))  # noqa: E731
    m = torch.stack([t(f"m_dot_{i}") for i in ZN], -1)
    P = hvac_power(m, t("T_da"), t("T_out"))
    lo, hi = comfort_band(t("hour"), torch.as_tensor(traces["weekday"].to_numpy().astype(bool)))
    D = discomfort(torch.stack([t(f"T_next_{i}") for i in ZN], -1), lo[:, None], hi[:, None]).sum(-1)
    w = torch.as_tensor(
        np.where(traces["dr"].to_numpy().astype(bool)[:, None], np.asarray(C.W_DR), np.asarray(C.W_NORMAL))
    )
    tr = traces.assign(c=stage_cost(w, D, energy(P), dr_violation(P, t("p_bar"))).numpy())
    daily = tr.groupby(["plant", "controller", "case", "has_dr"], as_index=False)["c"].sum()
    out: dict = {}
    for (plant, ctl), g in daily.groupby(["plant", "controller"]):
        out.setdefault(plant, {})[ctl] = {
            "non_dr": g[g["has_dr"] == 0]["c"].mean(),
            "dr": g[g["has_dr"] == 1]["c"].mean(),
        }
    return out


def test_figures_written_from_eval_and_mlflow(eval_run, training_runs, tmp_path):
    import matplotlib.image as mpimg

    from analysis.figures import make_figures

    done = make_figures(eval_run[0], tmp_path / "figs", tracking_uri=eval_run[1])
    for name in ("fig5_day_profile", "fig6_controllers", "fig2_two_stage", "fig3_ppo_scratch"):
        p = Path(done[name]["path"])
        assert p.is_file() and p.stat().st_size > 10_000, name
        img = mpimg.imread(p)
        assert img.shape[0] > 300 and img.shape[1] > 300 and img[..., :3].std() > 0.05, name  # not blank
    # the runs behind the MLflow figures were found by experiment / tags / parent id
    runs2 = done["fig2_two_stage"]["runs"]
    assert (runs2["two_stage_parent"], runs2["two_stage_es"], runs2["two_stage_ppo"]) == (
        training_runs["parent"],
        training_runs["es"],
        training_runs["ppo"],
    )
    assert sorted(done["fig3_ppo_scratch"]["runs"]["ppo_scratch"]) == sorted(training_runs["scratch"].values())
    assert done["fig3_ppo_scratch"]["num_envs"] == [8, 64]  # newest finished run per num_envs
    assert done["fig3_ppo_scratch"]["best_val_cost"] == {"8": pytest.approx(258.0), "64": pytest.approx(314.0)}
    assert done["fig3_ppo_scratch"]["two_stage_ppo_best"] == pytest.approx(150.0)
    from analysis.report import figure_findings

    line = figure_findings("fig3_ppo_scratch", done["fig3_ppo_scratch"])[0]
    assert (
        "8 envs per batch 258.0 (9,216 env steps)" in line
        and "64 envs per batch 314.0 (73,728 env steps)" in line
        and "lr" not in line
    )
    assert "reached 150.0" in line and "1.72×" in line
    assert done["fig5_day_profile"]["controller"] == "RL-PPO" and done["fig5_day_profile"]["day"] == "8-2"
    assert done["rom_vs_energyplus"]["path"] is None and "plant=both" in done["rom_vs_energyplus"]["skipped"]
    # explicit run ids override the search (only the given PPO-from-scratch run)
    from analysis.figures import fig3_ppo_scratch
    from analysis.sources import Runs

    path, info = fig3_ppo_scratch(Runs(eval_run[1]), tmp_path / "figs1", run_ids=[training_runs["scratch"][8]])
    assert path.is_file() and info["num_envs"] == [8]


def test_results_json_equals_recomputation_from_traces(eval_run, tmp_path):
    from analysis.report import build

    res = build(eval_run[0], tmp_path, tracking_uri=eval_run[1], figures=False)
    on_disk = json.loads((tmp_path / "results.json").read_text())
    ref = recomputed_table(pd.read_csv(eval_run[0] / "traces.csv.gz"))
    assert (
        set(on_disk["rom"]) == {"RL-PPO", "RL-ES", "MPC-ROM", "MPC-LIN", "rule-based"} and "energyplus" not in on_disk
    )
    for ctl, v in ref["rom"].items():
        assert on_disk["rom"][ctl]["dr"] == pytest.approx(v["dr"], rel=1e-6)
        assert on_disk["rom"][ctl]["non_dr"] == pytest.approx(v["non_dr"], rel=1e-6)
    assert on_disk["runs"]["evaluate"] == json.loads((eval_run[0] / "results.json").read_text())["runs"]["evaluate"]
    assert res["rom"] == on_disk["rom"]
    # a table that disagrees with the traces is refused, naming the file and value
    bad = tmp_path / "bad"
    shutil.copytree(eval_run[0], bad)
    t3 = pd.read_csv(bad / "table_iii.csv")
    t3.loc[t3["controller"] == "MPC-ROM", "dr"] *= 1.01
    t3.to_csv(bad / "table_iii.csv", index=False)
    with pytest.raises(ValueError, match=r"table_iii.csv rom/MPC-ROM/dr"):
        build(bad, tmp_path / "bad_out", figures=False)


def test_report_states_the_ratios_of_the_tables(eval_run, tmp_path):
    from analysis.report import build

    res = build(eval_run[0], tmp_path, tracking_uri=eval_run[1], figures=True)
    md = (tmp_path / "report.md").read_text()
    r = res["rom"]
    for key, label in (("dr", "DR"), ("non_dr", "non-DR")):
        g = r["RL-PPO"][key] / r["MPC-ROM"][key]
        verdict = "met" if g <= 1.05 else "not met"
        assert f"ROM, {label} days: RL-PPO within 5 % of MPC-ROM — **{verdict}: {g:.3f}× vs ≤ 1.05×**" in md
        lin = r["RL-PPO"][key] / r["MPC-LIN"][key]
        assert f"RL-PPO ahead of MPC-LIN — **{'met' if lin < 1 else 'not met'}: {lin:.3f}× vs < 1×**" in md
        imp = 100 * (1 - r["RL-PPO"][key] / r["RL-ES"][key])
        assert (
            f"ROM, {label}: PPO fine-tuning {'reduces' if imp > 0 else 'does not reduce'} RL-ES's cost: {imp:+.1f} %"
            in md
        )
        e = r["RL-ES"][key] / r["MPC-ROM"][key]
        assert re.search(
            rf"ROM, {label}: RL-ES/MPC-ROM = {e:.3f}× vs the paper's {(1.37 if key == 'dr' else 1.13):.2f}×", md
        )
    assert "**EnergyPlus: not measured**" in md
    assert "- **MPC-LIN**: `mpc-lin` (horizon=6" in md and "MPC ran at horizon 6, **not the paper's 48**" in md
    assert (
        "![fig5_day_profile](figures/fig5_day_profile.png)" in md
        and (tmp_path / "figures" / "fig6_controllers.png").is_file()
    )
    assert res["runs"]["evaluate"] in md
    # the report's Table III rows are the results.json numbers
    row = next(line for line in md.splitlines() if line.startswith("| MPC-LIN |"))
    assert row.split("|")[2].strip() == f"{r['MPC-LIN']['dr']:.2f}"


def test_report_cli_bad_folder(tmp_path):
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "analysis.report",
            "--eval",
            str(tmp_path),
            "--no-figures",
            "--out",
            str(tmp_path / "o"),
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "not an evaluation run folder" in proc.stderr and "table_iii.csv" in proc.stderr


def test_readme_tables_fill_markers_and_check_detects_staleness(eval_run, tmp_path):
    from analysis.readme_tables import main
    from analysis.report import build

    res = build(eval_run[0], tmp_path / "an", figures=False)
    bench = tmp_path / "bench"
    bench.mkdir()
    env_json = {  # the layout benchmarks/env_throughput.py writes
        "benchmark": "env_throughput", "data": "shipped:tampa", "dtype": "float32", "torch_threads": 1, "cpu_count": 2,
        "load_avg_1min_at_start": 1.0,
        "results": [{"B": 64, "lean_sps": 260818.2, "lean_sps_cpu_time": 270000.0, "stored_sps": 81644.0,
                     "gym_sps": 3273.0, "lean_over_gym": 79.69}],
        "targets": {"lean_sps_target": 1_000_000, "lean_target_met": False, "ratio_target": 100,
                    "ratio_target_met": None},
    }  # fmt: skip
    (bench / "env_throughput.json").write_text(json.dumps(env_json))
    readme = tmp_path / "README.md"
    names = ("env_throughput", "ppo_throughput", "table_iii_rom", "table_iii_energyplus", "goals")
    readme.write_text(
        "# t\n\nkept text\n"
        + "".join(f"<!-- BEGIN generated:{n} -->\nold\n<!-- END generated:{n} -->\nbetween\n" for n in names)
    )
    args = ["--readme", str(readme), "--results", str(bench), "--analysis", str(tmp_path / "an" / "results.json")]
    assert main(args + ["--check"]) == 1
    assert main(args) == 0
    text = readme.read_text()
    assert "kept text" in text and text.count("between") == 5 and "\nold\n" not in text
    assert "| 64 | 260,818 | 270,000 | 81,644 | 3,273 | 79.7× |" in text
    assert "Not measured yet: run `python benchmarks/ppo_throughput.py`" in text
    assert "no `energyplus` results" in text
    assert (
        f"| MPC-ROM | {res['rom']['MPC-ROM']['dr']:.2f} | {res['rom']['MPC-ROM']['non_dr']:.2f} | 1.000× | 1.000× |"
        in text
    )
    gap = res["rom"]["RL-PPO"]["dr"] / res["rom"]["MPC-ROM"]["dr"]  # the goal sentence, from the same numbers
    assert (
        "- ROM, DR days: RL-PPO within 5 % of MPC-ROM — "
        f"**{'met' if gap <= 1.05 else 'not met'}: {gap:.3f}× vs ≤ 1.05×**"
    ) in text
    assert "EnergyPlus: not measured" in text
    assert main(args + ["--check"]) == 0
    # a new measurement makes the README stale; --check reports it and writes nothing
    env_json["results"][0]["lean_sps"] = 300000.0
    (bench / "env_throughput.json").write_text(json.dumps(env_json))
    assert main(args + ["--check"]) == 1 and readme.read_text() == text
    # unbalanced markers are an error
    readme.write_text(text.replace("<!-- END generated:ppo_throughput -->", ""))
    assert main(args + ["--check"]) == 2


def _split_eval(src: Path, dst: Path, controllers: set[str], run_id: str) -> Path:
    """A copy of evaluation folder ``src`` restricted to ``controllers`` (as if evaluated alone)."""
    dst.mkdir(parents=True)
    for name in ("table_iii.csv", "kpis.csv", "traces.csv.gz", "episodes.csv"):
        df = pd.read_csv(src / name)
        df[df["controller"].isin(controllers)].to_csv(dst / name, index=False)
    shutil.copy(src / "cases.json", dst / "cases.json")
    res = json.loads((src / "results.json").read_text())
    res["rom"] = {k: v for k, v in res["rom"].items() if k in controllers}
    res["runs"] = {**res["runs"], "evaluate": run_id}
    (dst / "results.json").write_text(json.dumps(res))
    ctl = json.loads((src / "controllers.json").read_text())
    (dst / "controllers.json").write_text(json.dumps({k: v for k, v in ctl.items() if k in controllers}))
    return dst


def test_merged_evaluation_folders_report_as_one_run(eval_run, tmp_path):
    """Controllers evaluated in two runs on the same cases merge into one folder whose report
    equals the report of the single run holding them all; mismatched cases or a controller in
    both inputs are refused."""
    from analysis.merge_eval import merge
    from analysis.report import build

    a = _split_eval(eval_run[0], tmp_path / "a", {"RL-PPO", "RL-ES", "rule-based"}, "run-a")
    b = _split_eval(eval_run[0], tmp_path / "b", {"MPC-ROM", "MPC-LIN"}, "run-b")
    merged = merge([a, b], tmp_path / "merged")
    res = build(merged, tmp_path / "rep_merged", figures=False)
    ref = build(eval_run[0], tmp_path / "rep_ref", figures=False)
    assert set(res["rom"]) == set(ref["rom"])
    for ctl, v in ref["rom"].items():
        assert res["rom"][ctl] == pytest.approx(v, rel=1e-12)
    assert res["runs"]["evaluate"] == ["run-a", "run-b"]
    assert "run-a, run-b" in (tmp_path / "rep_merged" / "report.md").read_text()
    with pytest.raises(ValueError, match="in both"):
        merge([a, _split_eval(eval_run[0], tmp_path / "c", {"RL-ES"}, "run-c")], tmp_path / "m2")
    cases = json.loads((b / "cases.json").read_text())
    cases[1]["dr"]["start_step"] += 1
    (b / "cases.json").write_text(json.dumps(cases))
    with pytest.raises(ValueError, match="cases differ"):
        merge([a, b], tmp_path / "m3")


def test_the_report_header_names_the_run_selection_it_was_built_with():
    """The command in the report's first line regenerates it: the run ids given to the figures are
    in it as the options that select them (parsed back to the same ids), the defaults are not."""
    import argparse
    import shlex

    from analysis.figures import add_common_args
    from analysis.report import _command

    kw = {"two_stage_run": ["p0", "p1"], "dpc_runs": ["d0"], "es_finetune_runs": None, "controller": "RL-ES"}
    cmd = _command("outputs/evaluate/x", kw)
    assert cmd == "python -m analysis.report --eval outputs/evaluate/x --two-stage-run p0 p1 --dpc-runs d0"
    ap = argparse.ArgumentParser()
    add_common_args(ap)
    a = ap.parse_args(shlex.split(cmd)[3:])
    assert (a.eval, a.two_stage_run, a.dpc_runs, a.es_finetune_runs) == (
        "outputs/evaluate/x",
        ["p0", "p1"],
        ["d0"],
        None,
    )
    assert _command("e", None) == "python -m analysis.report --eval e"
