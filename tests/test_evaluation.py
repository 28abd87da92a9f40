"""The evaluation protocol (torchrl_bldg.evaluation.rollout/protocol/outputs, recipes/evaluate.py):
one loop for policies and controllers (same trace columns and KPIs), identical cases for every
controller, tables that equal a recomputation from the logged traces, the Ray backend, and the
policy observation built from plant data equal to the env's own observation."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.actions import to_normalized
from torchrl_bldg.building.costs import comfort_band, discomfort, dr_violation, energy, hvac_power, stage_cost
from torchrl_bldg.control import RuleBasedController

try:
    from torchrl_bldg.control import solver_available
except ImportError:  # before the control package re-exports it
    from torchrl_bldg.control.mpc import solver_available
from torchrl_bldg.data.dr import evaluation_cases, p_bar_series
from torchrl_bldg.evaluation.energyplus import plant_observation
from torchrl_bldg.evaluation.kpis import ID_COLUMNS, KPI_KEYS, TRACE_COLUMNS, episode_kpis
from torchrl_bldg.evaluation.parallel import map_tasks
from torchrl_bldg.evaluation.protocol import ControllerSpec, WorkItem, run_item, run_protocol, standard_controller
from torchrl_bldg.evaluation.rollout import ControllerActor, PolicyActor, make_eval_env, rollout, run_cases
from torchrl_bldg.modules import PolicyMLP

ROOT = Path(__file__).resolve().parents[1]
#: Aug 2 without DR and with its DR event (steps 147..181, < 39.3 kW)
CASES = [c for c in evaluation_cases() if (c.month, c.day) == (8, 2)]
ZN = range(1, C.N_ZONES + 1)
#: a cheap but real MPC-ROM: 6-step horizon, re-solved when its 6-step plan runs out (48 IPOPT solves a day)
CHEAP_MPC = {"horizon": 6, "resolve_every": 6, "solver": "cyipopt" if solver_available("cyipopt") else "ripopt"}


def small_policy() -> PolicyMLP:
    return PolicyMLP(hidden=(16,), output_std=0.5, seed=0)


@pytest.fixture(scope="module")
def env_kwargs(building_data):
    ds, rom = building_data
    return {"dataset": ds, "rom": rom}


def recompute_costs(traces: pd.DataFrame, occupied_hours=C.OCCUPIED_HOURS) -> np.ndarray:
    """Stage costs recomputed from a trace's physical columns with building.costs only
    (band from hour + weekday, P̄ and weights from the case's DR event)."""
    t = lambda c: torch.tensor(traces[c].to_numpy(dtype=np.float64))  # noqa: E731
    m = torch.stack([t(f"m_dot_{i}") for i in ZN], -1)
    Tn = torch.stack([t(f"T_next_{i}") for i in ZN], -1)
    P = hvac_power(m, t("T_da"), t("T_out"))
    lo, hi = comfort_band(t("hour"), torch.as_tensor(traces["weekday"].to_numpy().astype(bool)), occupied_hours)
    D = discomfort(Tn, lo[:, None], hi[:, None]).sum(-1)
    V = dr_violation(P, t("p_bar"))
    dr = traces["dr"].to_numpy().astype(bool)
    w = torch.as_tensor(np.where(dr[:, None], np.asarray(C.W_DR), np.asarray(C.W_NORMAL)))
    return stage_cost(w, D, energy(P), V).numpy()


def test_policy_and_controller_share_trace_columns_and_kpis(env_kwargs):
    """One loop: a neural policy and the rule-based controller give traces with identical
    columns and KPI keys; the policy's daily costs equal the env's lean ES rollout, and every
    stored cost equals the cost functions applied to the trace."""
    pol = small_policy()
    env32 = make_eval_env(CASES, {**env_kwargs, "dtype": torch.float32})
    res_p = rollout(env32, PolicyActor(pol, "RL-test"), CASES)
    res_c = run_cases(ControllerActor(RuleBasedController(), "rule-based"), CASES, env_kwargs)
    lean = env32.evaluate_policy(pol.act, CASES)
    for rp, rc, spec, lean_cost in zip(res_p, res_c, CASES, lean.get("cost").tolist()):
        assert rp.spec == rc.spec == spec
        assert list(rp.trace.columns) == list(rc.trace.columns) == list(TRACE_COLUMNS)
        assert len(rp.trace) == len(rc.trace) == C.STEPS_PER_DAY
        assert set(KPI_KEYS) <= set(rp.totals) and set(rp.totals) == set(rc.totals)
        assert rp.totals["cost"] == pytest.approx(lean_cost, rel=1e-5)
        for r in (rp, rc):
            tr = r.trace
            np.testing.assert_allclose(tr["cost"], recompute_costs(tr), rtol=1e-5, atol=1e-6)
            np.testing.assert_allclose(
                tr["cost_discomfort"] + tr["cost_energy"] + tr["cost_dr"], tr["cost"], rtol=1e-5, atol=1e-6
            )
            np.testing.assert_array_equal(
                tr[[f"T_{i}" for i in ZN]].to_numpy()[1:], tr[[f"T_next_{i}" for i in ZN]].to_numpy()[:-1]
            )
            assert episode_kpis(tr) == {k: v for k, v in r.totals.items() if not k.startswith("ctl_")}
            assert tr["decision_time"].min() >= 0 and tr["decision_time"].sum() > 0
        assert rp.totals["cost"] != pytest.approx(rc.totals["cost"])  # different actors, same cases
    # the DR event only enters the DR case, identically for both
    for r in (res_p[1], res_c[1]):
        assert r.trace["dr"].sum() == CASES[1].dr.duration
        np.testing.assert_allclose(r.trace["p_bar"], p_bar_series(CASES[1].dr)[: C.STEPS_PER_DAY])


class RecordingController:
    """A stateful controller: records every reset (spec) and acts like the rule-based one."""

    name = "recorder"

    def __init__(self) -> None:
        self.rb, self.specs, self.stats_resets = RuleBasedController(), [], 0

    def reset(self, spec) -> None:
        self.specs.append(spec)

    def reset_stats(self) -> None:
        self.stats_resets += 1

    def __call__(self, obs: dict) -> np.ndarray:
        return self.rb(obs)


def _event(spec):
    return None if spec.dr is None else (spec.dr.start, spec.dr.duration, spec.dr.p_limit)


def test_controller_actor_resets_stateful_controllers_from_the_tensordict(env_kwargs, monkeypatch):
    """The one adapter hands each per-entry controller its case (day + DR event) built from
    the env's TensorDict — in the evaluation loop and as a TorchRL policy — and never asks the env."""

    def ask(*args, **kwargs):
        raise AssertionError("the controller adapter asked the env for the episode spec")

    env = make_eval_env(CASES, env_kwargs)
    monkeypatch.setattr(env, "episode_spec", ask)
    recs = [RecordingController() for _ in CASES]
    res = rollout(env, ControllerActor(recs), CASES)
    ref = run_cases(ControllerActor(RuleBasedController()), CASES, env_kwargs)
    for r, rec, spec, rr in zip(res, recs, CASES, ref):
        assert rec.stats_resets == 1 and len(rec.specs) == 1
        got = rec.specs[0]
        assert (got.month, got.day, _event(got)) == (spec.month, spec.day, _event(spec))  # the exact float64 limit
        assert r.spec == spec and r.totals["cost"] == rr.totals["cost"]
    # as a TensorDict policy (env.rollout): every entry reset at step 0 with its own case
    ro = env.rollout(C.STEPS_PER_DAY, ControllerActor(recs))
    assert ro.shape == (len(CASES), C.STEPS_PER_DAY)
    for rec, spec in zip(recs, CASES):
        assert len(rec.specs) == 2 and rec.specs[1] == rec.specs[0]
    # train mode: random days and DR events; the spec from the TensorDict is the env's episode
    monkeypatch.undo()
    from torchrl_bldg.envs import BuildingEnv

    env = BuildingEnv(4, seed=3, dataset=env_kwargs["dataset"], rom=env_kwargs["rom"])
    recs = [RecordingController() for _ in range(4)]
    monkeypatch.setattr(env, "episode_spec", ask)
    env.rollout(5, ControllerActor(recs))
    monkeypatch.undo()
    assert [rec.specs for rec in recs] == [[env.episode_spec(b)] for b in range(4)]
    assert any(rec.specs[0].dr is not None for rec in recs) and any(rec.specs[0].dr is None for rec in recs)
    # a shared (stateless) controller is reset once with None
    shared = RecordingController()
    env.rollout(2, ControllerActor(shared))
    assert shared.specs == [None] and shared.stats_resets == 0


def test_plant_observation_is_the_env_observation(env_kwargs):
    """The 108-observation a policy gets on EnergyPlus, rebuilt from plant-style data
    (zone temperatures, the recorded T_out history, the step), equals the env's own."""
    spec = CASES[1]
    env = make_eval_env([spec], env_kwargs)
    td = env.reset()
    exo = env.episode_exogenous(0)
    T_out_all = np.concatenate([exo["T_out_hist"], exo["T_out"]])  # rows r0-48 … r0+287
    rb = RuleBasedController()
    from torchrl_bldg.envs import controller_obs

    for t in range(C.STEPS_PER_DAY):
        obs = controller_obs(td)[0]
        x = plant_observation(obs["T"], T_out_all[t : t + 48], obs["weekday"], t, exo)
        torch.testing.assert_close(x, td.get("observation").to(torch.float64), atol=1e-9, rtol=0)
        td.set("action", to_normalized(torch.as_tensor(rb(obs))).reshape(1, C.ACTION_DIM).to(env.dtype))
        td = env.step(td).get("next")


@pytest.mark.skipif(not (solver_available("cyipopt") or solver_available("ripopt")), reason="no NLP solver")
def test_evaluate_recipe_identical_cases_and_tables_from_traces(tmp_path, building_data):
    """recipes/evaluate.py end to end through its command line (real MLflow store):
    every controller sees the same cases; Table III, results.json and the KPI table equal a
    recomputation from the logged traces."""
    from torchrl_bldg.tracking import save_policy

    pol_dir = save_policy(small_policy(), tmp_path / "policy")
    store = tmp_path / "mlruns" / "mlflow.db"
    uri = f"sqlite:///{store}"
    argv = [
        f'controllers=["RL-test={pol_dir}",mpc-rom,rule-based]',
        "cases.days=[[8,2]]",
        "plant=rom",
        f"output_dir={tmp_path / 'out'}",
        "run_name=t",
        f"mpc.horizon={CHEAP_MPC['horizon']}",
        f"mpc.resolve_every={CHEAP_MPC['resolve_every']}",
        f"mpc.solver={CHEAP_MPC['solver']}",
        "backend.num_workers=1",
        f"tracking.tracking_uri={uri}",
        "--no-progress",
    ]
    import importlib.util

    from torchrl_bldg.harness import run_cli

    spec = importlib.util.spec_from_file_location("evaluate_recipe", ROOT / "recipes" / "evaluate.py")
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    assert run_cli(recipe.main, recipe.DEFAULT_CONFIG, recipe.__doc__, argv=argv) == 0
    out = tmp_path / "out" / "t"
    from torchrl_bldg.evaluation.outputs import read_traces

    traces = read_traces(out)
    assert list(traces.columns) == list(ID_COLUMNS) + list(TRACE_COLUMNS)
    # identical cases: same labels, exogenous inputs, limits, DR flags and initial state
    ref = None
    for ctl, g in traces.groupby("controller"):
        view = g.sort_values(["case", "step"])[
            ["case", "step", "T_out", "p_bar", "dr", "weekday", "comfort_low", "comfort_high"]
        ].reset_index(drop=True)
        T0 = g[g["step"] == 0].sort_values("case")[[f"T_{i}" for i in ZN]].to_numpy()
        if ref is None:
            ref = (view, T0)
        else:
            pd.testing.assert_frame_equal(view, ref[0])
            np.testing.assert_allclose(T0, ref[1], atol=1e-9)
    assert sorted(traces["controller"].unique()) == ["MPC-ROM", "RL-test", "rule-based"]
    # (evaluation_cases draws one DR event per listed day in order: one day gets the first draw)
    assert sorted(traces["case"].unique()) == sorted(c.label for c in evaluation_cases(days=[(8, 2)]))
    # tables = recomputation from the logged traces (independent cost evaluation)
    traces["cost_re"] = recompute_costs(traces)
    np.testing.assert_allclose(traces["cost_re"], traces["cost"], rtol=1e-6, atol=1e-6)
    daily = traces.groupby(["controller", "case", "has_dr"], as_index=False)["cost_re"].sum()
    t3 = pd.read_csv(out / "table_iii.csv")
    results = json.loads((out / "results.json").read_text())
    assert set(results) >= {"rom", "runs"} and "energyplus" not in results
    for _, row in t3.iterrows():
        g = daily[daily["controller"] == row["controller"]]
        nd, d = g[g["has_dr"] == 0]["cost_re"].mean(), g[g["has_dr"] == 1]["cost_re"].mean()
        assert row["non_dr"] == pytest.approx(nd, rel=1e-7) and row["dr"] == pytest.approx(d, rel=1e-7)
        assert results["rom"][row["controller"]] == {
            "non_dr": pytest.approx(nd, rel=1e-7),
            "dr": pytest.approx(d, rel=1e-7),
        }
    kt = pd.read_csv(out / "kpis.csv")
    e = traces.groupby(["controller", "has_dr"])["energy"].sum()
    for _, row in kt.iterrows():
        assert row["energy"] == pytest.approx(e[(row["controller"], int(row["day_type"] == "dr"))], rel=1e-7)
    assert (out / "table_iii.md").read_text().startswith("| plant | controller | non_dr | dr |")
    # the MLflow evaluation run: metrics, params with the policy source, artifacts
    from mlflow.tracking import MlflowClient

    client = MlflowClient(tracking_uri=uri)
    run = client.get_run(results["runs"]["evaluate"])
    assert run.info.status == "FINISHED"
    assert run.data.metrics["rom/MPC-ROM/cost_dr"] == pytest.approx(results["rom"]["MPC-ROM"]["dr"], rel=1e-9)
    assert run.data.params["controller.RL-test.uri"] == str(pol_dir)
    arts = {a.path for a in client.list_artifacts(run.info.run_id)}
    assert {"table_iii.csv", "traces.csv.gz", "results.json", "kpis.md"} <= arts


@pytest.mark.skipif(not (solver_available("cyipopt") or solver_available("ripopt")), reason="no NLP solver")
def test_ray_backend_gives_the_local_results(env_kwargs):
    """MPC cases on a local 2-CPU Ray cluster equal the in-process results."""
    ray = pytest.importorskip("ray")
    spec = standard_controller("mpc-rom", CHEAP_MPC)
    items = [WorkItem(spec, [c], "rom", env_kwargs) for c in CASES]
    local = map_tasks(run_item, items, backend="local", n_workers=1, progress=False)
    if ray.is_initialized():
        ray.shutdown()
    try:
        remote = map_tasks(run_item, items, backend="ray", n_workers=2, progress=False)
    finally:
        ray.shutdown()
    for a, b in zip(local, remote):
        assert a[0].spec == b[0].spec
        assert a[0].totals["ctl_solves"] == b[0].totals["ctl_solves"] > 0
        assert a[0].totals["cost"] == pytest.approx(b[0].totals["cost"], rel=1e-9)


def test_protocol_rejects_bad_input():
    with pytest.raises(ValueError, match="unique"):
        run_protocol([standard_controller("rule-based"), standard_controller("rule-based")], CASES[:1], progress=False)
    with pytest.raises(ValueError, match="plant"):
        run_protocol([standard_controller("rule-based")], CASES[:1], plants=("mars",), progress=False)
    with pytest.raises(KeyError, match="unknown controller"):
        standard_controller("mpc-foo")
    with pytest.raises(ValueError, match="needs its policy"):
        ControllerSpec("RL-x", "policy")


def test_oracle_has_its_own_replanning_interval():
    """mpc.oracle_resolve_every sets only the oracle's resolve_every; mpc.horizon only the MPCs'."""
    from torchrl_bldg.evaluation.protocol import standard_controller

    opts = {"horizon": 48, "resolve_every": 1, "oracle_resolve_every": 12, "solver": "auto"}
    o = standard_controller("oracle", opts).options
    m = standard_controller("mpc-rom", opts).options
    assert o["horizon"] is None and o["resolve_every"] == 12 and "oracle_resolve_every" not in o
    assert m["horizon"] == 48 and m["resolve_every"] == 1 and "oracle_resolve_every" not in m


def _evaluate_recipe():
    import importlib.util

    spec = importlib.util.spec_from_file_location("evaluate_recipe", ROOT / "recipes" / "evaluate.py")
    recipe = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(recipe)
    return recipe


@pytest.mark.parametrize(
    "override, message",
    [
        ("controllers=[mpc-romm]", "unknown controller 'mpc-romm' — did you mean 'mpc-rom'?"),
        ("controllers=[rule-based,rule-based]", "'rule-based' appears twice"),
        ("controllers=[models:/bldg-nope@champion]", "cannot load policy 'models:/bldg-nope@champion'"),
        ("controllers=[/nonexistent/policy]", "cannot load policy '/nonexistent/policy'"),
        ("controllers=[]", "controllers=[]: name at least one"),
        ("cases.days=[[8,32]]", "cases.days: [8, 32] is not a calendar day"),
        ("cases.days=[[12,24]]", "day"),  # a calendar day the dataset does not have
        ("mpc.horizon=0", "mpc.horizon=0: must be >= 1 steps"),
        ("plant=plant", "plant='plant': must be one of"),
        ("energyplus.epw=USA_AZ_Phoenix-Sky.Harbor.Intl.AP.722780_TMY3.epw", "is not the weather file of dataset"),
    ],
)
def test_evaluate_refuses_bad_input_before_any_folder_or_mlflow_run(tmp_path, capsys, override, message):
    """Every input — controller names, policy URIs, days, MPC options, the plant's weather file —
    is checked before the run folder or an MLflow run exists: one line, exit 2."""
    from torchrl_bldg.harness import run_cli

    recipe = _evaluate_recipe()
    uri = f"sqlite:///{tmp_path / 'mlflow.db'}"
    argv = [
        "plant=energyplus",
        "controllers=[rule-based]",
        f"output_dir={tmp_path / 'out'}",
        "run_name=bad",
        f"tracking.tracking_uri={uri}",
        "--no-progress",
        override,
    ]
    assert run_cli(recipe.main, recipe.DEFAULT_CONFIG, recipe.__doc__, argv=argv) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1, err
    assert not (tmp_path / "out").exists() and not (tmp_path / "mlflow.db").exists()


def test_the_plant_runs_the_datasets_own_weather_file(tmp_path):
    """PlantOptions.for_dataset: the weather file and zone multiplier that dataset.json records, its
    SHA-256 verified; another site's file, or one that cannot be found, is refused in one line."""
    from types import SimpleNamespace

    from torchrl_bldg.data.dataset import BuildingDataset
    from torchrl_bldg.evaluation.energyplus import PlantOptions

    ds = BuildingDataset.default()
    opt = PlantOptions.for_dataset(ds, lead_days=2)
    assert (
        Path(opt.epw).name == ds.meta["weather_file"]
        and opt.zone_multiplier == ds.meta["zone_multiplier"]
        and opt.lead_days == 2
    )
    other = SimpleNamespace(
        meta={**ds.meta, "weather_file": "USA_AZ_Phoenix-Sky.Harbor.Intl.AP.722780_TMY3.epw", "zone_multiplier": 2},
        folder=tmp_path,
    )
    with pytest.raises(ValueError, match=r"is not the weather file of dataset"):
        PlantOptions.for_dataset(other)  # Phoenix by name, but the recorded SHA-256 is Tampa's
    gone = SimpleNamespace(meta={**ds.meta, "weather_file": "Nowhere_TMY3.epw"}, folder=tmp_path)
    with pytest.raises(FileNotFoundError, match=r"weather file Nowhere_TMY3.epw cannot be found.*energyplus.epw="):
        PlantOptions.for_dataset(gone)
    copy = tmp_path / "Nowhere_TMY3.epw"
    copy.write_bytes(Path(opt.epw).read_bytes())
    assert PlantOptions.for_dataset(gone).epw == str(copy), "a dataset's own file beside it is found"
