"""Closed loop on the real EnergyPlus plant (torchrl_bldg.evaluation.energyplus).

* The rule-based controller's closed loop reproduces the data-generation baseline run
  (``assets/tampa/baseline.csv.gz``) on a test day. The baseline run is one continuous
  simulation from June 30; the closed loop starts ``lead_days`` before the test day
  (EnergyPlus warm-up on the first of them), so the only difference is the building's
  thermal history before that. Measured on Aug 2 (max |ΔT| over the day / relative
  daily-cost difference): 1 lead day 0.20 K / 0.9 %, 2 days 0.06 K / 0.2 %, 4 days (the
  default) 0.002 K / 0.01 %. The tolerances below are 10× the 4-day figures.
* A neural policy runs on the plant through the env's observation and gives a trace with
  the ROM traces' columns and the same KPI keys; the day is scored with the env's costs.
"""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.data.dataset import BuildingDataset
from torchrl_bldg.data.dr import evaluation_cases
from torchrl_bldg.evaluation.energyplus import PlantOptions, plant_run_period
from torchrl_bldg.evaluation.kpis import TRACE_COLUMNS, stage_terms
from torchrl_bldg.evaluation.protocol import ControllerSpec, run_protocol, standard_controller
from torchrl_bldg.modules import PolicyMLP

pytest.importorskip("pyenergyplus")

ZN = range(1, C.N_ZONES + 1)
CASES = [c for c in evaluation_cases() if (c.month, c.day) == (8, 2)]


def test_plant_run_period():
    assert plant_run_period(CASES[0], 4) == (7, 29, 8, 2)
    assert plant_run_period(CASES[0], 1) == (8, 1, 8, 2)
    with pytest.raises(ValueError, match="lead_days"):
        plant_run_period(CASES[0], 0)


def test_rule_based_on_energyplus_reproduces_the_baseline_run_and_policy_runs_on_the_plant():
    ds = BuildingDataset.default()
    spec = CASES[0]  # Aug 2, no DR
    policy = PolicyMLP(hidden=(16,), output_std=0.5, seed=0)
    res = run_protocol(
        [standard_controller("rule-based"), ControllerSpec("RL-test", "policy", policy=policy)],
        [spec],
        plants=("energyplus",),
        plant_options=PlantOptions(lead_days=4),
        n_workers=1,
        progress=False,
    )
    rb, rl = res.results
    assert (rb.plant, rb.controller, rl.controller) == ("energyplus", "rule-based", "RL-test")
    b = ds.baseline
    ref = b[(b["month"] == spec.month) & (b["day"] == spec.day)].reset_index(drop=True)
    assert len(ref) == C.STEPS_PER_DAY
    tr = rb.trace
    T_ref = ref[[f"T_{i}" for i in ZN]].to_numpy()
    dT = np.abs(tr[[f"T_next_{i}" for i in ZN]].to_numpy() - T_ref)
    assert dT.max() < 0.02, f"max |dT| {dT.max():.4f} K"
    dm = np.abs(tr[[f"m_dot_{i}" for i in ZN]].to_numpy() - ref[[f"m_dot_{i}" for i in ZN]].to_numpy())
    assert dm.max() < 0.02
    np.testing.assert_allclose(tr["T_out"], ref["T_out"], atol=1e-6)
    # the start state of the test day is the baseline's midnight state
    prev = b[(b["month"] == 8) & (b["day"] == 1)]
    np.testing.assert_allclose(
        tr.loc[0, [f"T_{i}" for i in ZN]].to_numpy(float), prev[[f"T_{i}" for i in ZN]].to_numpy()[-1], atol=0.02
    )
    # scored with the env's cost functions: the baseline trace scored the same way agrees
    hour = (ref["hour"] + ref["minute"] / 60.0).to_numpy()
    terms = stage_terms(
        T_ref,
        ref[[f"m_dot_{i}" for i in ZN]].to_numpy(),
        ref["T_da"].to_numpy(),
        ref["T_out"].to_numpy(),
        hour,
        ref["weekday"].to_numpy().astype(bool),
        np.zeros(C.STEPS_PER_DAY, bool),
        np.full(C.STEPS_PER_DAY, C.P_BAR_NORMAL),
    )
    assert rb.totals["cost"] == pytest.approx(terms["cost"].sum(), rel=2e-3)
    assert rb.totals["energy"] == pytest.approx(terms["energy"].sum(), rel=2e-3)
    # the policy on the plant: same trace columns and KPI keys; it acted (its own flows)
    assert list(rl.trace.columns) == list(rb.trace.columns) == list(TRACE_COLUMNS)
    assert set(rl.totals) - {"ctl_decisions"} >= set(k for k in rb.totals if not k.startswith("ctl_"))
    assert np.abs(rl.trace["m_dot_1"].to_numpy() - tr["m_dot_1"].to_numpy()).max() > 0.01
    assert rl.trace["decision_time"].sum() > 0 and np.isfinite(rl.totals["cost"])
    # both days start from the same plant state (same lead days under the rule-based controller)
    np.testing.assert_allclose(
        rl.trace.loc[0, [f"T_{i}" for i in ZN]].to_numpy(float),
        tr.loc[0, [f"T_{i}" for i in ZN]].to_numpy(float),
        atol=1e-9,
    )
    assert torch.isfinite(torch.tensor(rl.trace["cost"].to_numpy())).all()
