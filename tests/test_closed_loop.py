"""Closed-loop evaluation through BuildingEnv (torchrl_bldg.evaluation.closed_loop/rollout/parallel):
traces and costs are consistent with the ROM and cost functions, the MPC's forecasts are the
env's, and the multi-process runner gives the serial results."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.costs import comfort_band, discomfort, dr_violation, energy, hvac_power, stage_cost
from torchrl_bldg.building.rom import arx_step_numpy
from torchrl_bldg.control.mpc import EpisodeArrays, MPCController
from torchrl_bldg.data.dataset import ExogenousSeries
from torchrl_bldg.data.dr import DREvent, EpisodeSpec, dr_mask_series, evaluation_cases
from torchrl_bldg.evaluation.closed_loop import (
    MPCFactory,
    RuleBasedFactory,
    env_exogenous,
    episode_kpis,
    run_episode,
    summarize,
)
from torchrl_bldg.evaluation.parallel import evaluate_parallel
from torchrl_bldg.evaluation.rollout import ControllerActor, make_eval_env, run_cases

#: the protocol's Aug 2 cases: without DR / with its DR event (steps 147..181, < 39.3 kW)
CASES = [c for c in evaluation_cases() if (c.month, c.day) == (8, 2)]


@pytest.fixture(scope="module")
def env_kwargs(first_order_data):
    ds, rom = first_order_data
    return {"dataset": ds, "rom": rom, "dtype": torch.float64}


def one_by_one(factory, cases, env_kwargs):
    """Each case in its own B = 1 eval env, with the controller ``factory`` builds for that env."""
    out = []
    for spec in cases:
        env = make_eval_env([spec], env_kwargs)
        out.append(run_episode(factory(env), spec, env=env))
    return out


def recompute(trace: pd.DataFrame, spec: EpisodeSpec, rom, exo: ExogenousSeries) -> dict[str, np.ndarray]:
    """Dynamics and stage costs recomputed from the trajectory with the ROM and building.costs."""
    r0 = exo.day_row(spec.month, spec.day)
    Z = range(1, 6)
    T = trace[[f"T_{i}" for i in Z]].to_numpy()
    Tn = trace[[f"T_next_{i}" for i in Z]].to_numpy()
    m = trace[[f"m_dot_{i}" for i in Z]].to_numpy()
    da = trace["T_da"].to_numpy()
    rows = r0 + trace["step"].to_numpy()
    T_out = exo.T_out[rows].numpy()
    T_pred = arx_step_numpy(rom, T, m, da, T_out, exo.Q_solar[rows].numpy(), exo.Q_int[rows].numpy())
    t64 = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float64)  # noqa: E731
    P = hvac_power(t64(m), t64(da), t64(T_out))
    lo, hi = comfort_band(t64(exo.hour[rows].numpy()), torch.as_tensor(exo.weekday[rows].numpy()))
    D = discomfort(t64(Tn), lo[:, None], hi[:, None]).sum(-1)
    E = energy(P)
    from torchrl_bldg.data.dr import p_bar_series

    p_bar = t64(p_bar_series(spec.dr)[trace["step"].to_numpy()])
    V = dr_violation(P, p_bar)
    w = t64(np.where(dr_mask_series(spec.dr)[:, None], np.asarray(C.W_DR), np.asarray(C.W_NORMAL)))
    cost = stage_cost(w, D, E, V)
    return {
        "T_next": T_pred,
        "T_start_next": T[1:],
        "power": P.numpy(),
        "energy": E.numpy(),
        "discomfort": D.numpy(),
        "dr_violation": V.numpy(),
        "cost": cost.numpy(),
        "T_out": T_out,
        "low": lo.numpy(),
        "high": hi.numpy(),
    }


def check_trace(trace: pd.DataFrame, spec: EpisodeSpec, rom, exo: ExogenousSeries) -> None:
    assert len(trace) == C.STEPS_PER_DAY
    ref = recompute(trace, spec, rom, exo)
    np.testing.assert_allclose(trace[[f"T_next_{i}" for i in range(1, 6)]].to_numpy(), ref["T_next"], atol=1e-9)
    np.testing.assert_allclose(
        trace[[f"T_{i}" for i in range(1, 6)]].to_numpy()[1:],
        trace[[f"T_next_{i}" for i in range(1, 6)]].to_numpy()[:-1],
        atol=0,
    )
    np.testing.assert_allclose(trace["T_out"].to_numpy(), ref["T_out"], atol=1e-12)
    np.testing.assert_allclose(trace["comfort_low"].to_numpy(), ref["low"])
    np.testing.assert_allclose(trace["comfort_high"].to_numpy(), ref["high"])
    for k in ("power", "energy", "discomfort", "dr_violation", "cost"):
        np.testing.assert_allclose(trace[k].to_numpy(), ref[k], rtol=1e-9, atol=1e-9, err_msg=k)
    np.testing.assert_allclose(trace["reward"].to_numpy(), -trace["cost"].to_numpy())
    tot = episode_kpis(trace)
    assert tot["cost"] == pytest.approx(ref["cost"].sum(), rel=1e-12)


def test_rule_based_closed_loop_batched_and_serial_agree(first_order_data, env_kwargs):
    ds, rom = first_order_data
    exo = ExogenousSeries.from_trace(ds.baseline, dtype=torch.float64)
    env = make_eval_env(CASES, env_kwargs)  # all cases in one env, one shared (stateless) controller
    batched = run_cases(ControllerActor(RuleBasedFactory()(env)), CASES, env=env)
    serial = one_by_one(RuleBasedFactory(), CASES, env_kwargs)
    for rb, rs, spec in zip(batched, serial, CASES):
        assert rb.spec == rs.spec == spec
        check_trace(rb.trace, spec, rom, exo)
        cols = [c for c in rb.trace.columns if c != "decision_time"]
        pd.testing.assert_frame_equal(rb.trace[cols], rs.trace[cols])
    # the DR day's event is visible in the trace: lower limit, DR flag, more violation
    tr = batched[1].trace
    dr = tr["dr"].to_numpy().astype(bool)
    assert dr.sum() == CASES[1].dr.duration and np.all(tr["p_bar"].to_numpy()[dr] == pytest.approx(CASES[1].dr.p_limit))
    assert batched[1].totals["dr_violation"] > batched[0].totals["dr_violation"]
    df = summarize(batched)
    assert list(df["has_dr"]) == [False, True] and np.all(df["cost"] > 0)


def test_env_forecast_is_the_mpc_forecast(first_order_data, env_kwargs):
    """What the MPC plans with (EpisodeArrays from the env's exogenous series) is exactly
    the env's perfect forecast of the episode."""
    from torchrl_bldg.evaluation.closed_loop import _make_env

    env = _make_env(CASES, env_kwargs)
    env.reset()
    exo = env_exogenous(env)
    for b, spec in enumerate(CASES):
        f = env.episode_exogenous(b)
        ep = EpisodeArrays.from_spec(exo, spec, env.occupied_hours)
        np.testing.assert_allclose(ep.T_out, f["T_out"], atol=1e-12)
        np.testing.assert_allclose(ep.Q_solar, f["Q_solar"], atol=1e-12)
        np.testing.assert_allclose(ep.Q_int, f["Q_int"], atol=1e-12)
        np.testing.assert_allclose(ep.P_bar, f["p_bar"][: C.STEPS_PER_DAY])
        np.testing.assert_allclose(ep.weights, f["weights"])
        np.testing.assert_allclose(ep.T_low, f["comfort_low"])
        np.testing.assert_allclose(ep.T_high, f["comfort_high"])
        np.testing.assert_allclose(ep.T0, f["T_init"], atol=1e-12)


def test_mpc_closed_loop_on_env_costs_recompute_from_trajectory(first_order_data, env_kwargs):
    """Closed-loop MPC-ROM (H = 12) on the env: the env's per-step costs equal the costs
    recomputed from the trajectory; with the exact model the last step's plan predicts the
    realized stage cost; MPC beats the rule-based controller on the DR day."""
    ds, rom = first_order_data
    exo = ExogenousSeries.from_trace(ds.baseline, dtype=torch.float64)
    spec = CASES[1]
    (res,) = one_by_one(MPCFactory({"horizon": 12}), [spec], env_kwargs)
    check_trace(res.trace, spec, rom, exo)
    assert res.controller == "MPC-ROM-H12"
    assert res.totals["ctl_fallbacks"] == 0 and res.totals["ctl_solves"] == C.STEPS_PER_DAY
    assert res.totals["decision_time_median_s"] > 0
    actions = res.trace[[f"m_dot_{i}" for i in range(1, 6)] + ["T_da"]].to_numpy()
    assert np.all(actions >= np.asarray(C.ACTION_LOW) - 1e-12) and np.all(actions <= np.asarray(C.ACTION_HIGH) + 1e-12)
    (rb,) = one_by_one(RuleBasedFactory(), [spec], env_kwargs)
    assert res.totals["cost"] < rb.totals["cost"]
    assert res.totals["dr_energy_above_limit_kwh"] <= rb.totals["dr_energy_above_limit_kwh"] + 1e-9


def test_mpc_prediction_equals_env_outcome_with_exact_model(first_order_data, env_kwargs):
    """Shrinking horizon from 23:00 (60 steps): the plan's predicted cost at 23:00 is what the
    env then charges for steps 276..287 when the plan is followed (exact model)."""
    ds, rom = first_order_data
    from torchrl_bldg.evaluation.closed_loop import _make_env

    spec = EpisodeSpec(8, 2, DREvent(start=278, duration=6, p_limit=30.0))
    env = _make_env([spec], env_kwargs)
    mpc = MPCController(rom, env_exogenous(env), horizon=None, resolve_every=C.STEPS_PER_DAY)

    class LateStart:
        """Rule-based until 23:00, then the MPC's single 12-step plan."""

        name = "late-mpc"

        def __init__(self) -> None:
            from torchrl_bldg.control.rule_based import RuleBasedController

            self.rb = RuleBasedController()

        def reset(self, s):
            mpc.reset(s)

        def __call__(self, obs):
            return self.rb(obs) if obs["step_of_day"] < 276 else mpc(obs)

    res = run_episode(LateStart(), spec, env=env)
    assert mpc.n_solves == 1 and mpc.fallback_count == 0
    ((t0, predicted),) = mpc.prediction_log
    assert t0 == 276
    realized = res.trace["cost"].to_numpy()[276:].sum()
    assert realized == pytest.approx(predicted, rel=1e-9)
    assert res.trace["dr_violation"].to_numpy()[278:284].sum() >= 0


def test_episode_kpis_by_hand():
    n = 4
    tr = pd.DataFrame(
        {
            "step": range(n),
            **{f"T_next_{i}": [24.0, 26.0, 21.0, 24.0] if i == 1 else [24.0] * n for i in range(1, 6)},
            "comfort_low": [23.0, 23.0, 22.0, 22.0],
            "comfort_high": [25.0, 25.0, 28.0, 28.0],
            "power": [50.0, 90.0, 45.0, 30.0],
            "p_bar": [80.0, 40.0, 40.0, 80.0],
            "dr": [False, True, True, False],
            "cost": [1.0, 2.0, 3.0, 4.0],
            "reward": [-1.0, -2.0, -3.0, -4.0],
            "discomfort": [0.0, 1.0, 1.0, 0.0],
            "energy": [4.0, 7.5, 3.75, 2.5],
            "dr_violation": [0.0, 2500.0, 25.0, 0.0],
            "decision_time": [0.1, 0.2, 0.3, 0.4],
            "occupied": [1, 1, 0, 0],
            "cost_discomfort": [1.0, 1.0, 1.0, 1.0],
            "cost_energy": [0.0, 1.0, 2.0, 3.0],
            "cost_dr": [0.0, 0.0, 0.0, 0.0],
        }
    )
    k = episode_kpis(tr)
    assert k["cost"] == 10.0 and k["return"] == -10.0 and k["energy"] == 17.75
    assert k["occupied_discomfort_Kh"] == pytest.approx(1.0 * C.DT_HOURS)  # only step 1 is occupied & out of band
    assert k["peak_power"] == 90.0
    assert k["dr_max_exceedance_kw"] == 50.0
    assert k["dr_energy_above_limit_kwh"] == pytest.approx((50.0 + 5.0) * C.DT_HOURS)
    assert k["decision_time_total_s"] == pytest.approx(1.0)


def test_parallel_matches_serial(env_kwargs):
    cases = [c for c in evaluation_cases() if (c.month, c.day) == (8, 5)]
    par = evaluate_parallel(RuleBasedFactory(), cases, n_workers=2, env_kwargs=env_kwargs, progress=False)
    ser = one_by_one(RuleBasedFactory(), cases, env_kwargs)
    assert [r.spec for r in par] == cases
    for a, b in zip(par, ser):
        assert a.totals["cost"] == pytest.approx(b.totals["cost"], rel=1e-12)
        np.testing.assert_allclose(a.trace["power"].to_numpy(), b.trace["power"].to_numpy(), rtol=1e-12)
