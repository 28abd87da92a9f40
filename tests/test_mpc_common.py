"""Shared helpers for the MPC tests (+ sanity tests of the helpers themselves).

The building is the session fixture ``building_data`` of ``conftest.py`` (the shipped
Tampa dataset + ROM when complete, else the synthetic stand-in). ``rom_closed_loop`` runs
any DESIGN.md controller on the ROM directly (``arx_step_numpy`` + the torch cost
functions of ``building.costs``): the independent reference the MPC is checked against.
"""

from __future__ import annotations

import numpy as np
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.costs import comfort_band, discomfort, dr_violation, energy, hvac_power, stage_cost
from torchrl_bldg.building.rom import ARXParams, arx_step_numpy
from torchrl_bldg.data.dataset import BuildingDataset, ExogenousSeries
from torchrl_bldg.data.dr import EpisodeSpec, dr_mask_series, p_bar_series


def exogenous_of(ds: BuildingDataset) -> ExogenousSeries:
    """The env's exogenous series (baseline trace) in float64."""
    return ExogenousSeries.from_trace(ds.baseline, dtype=torch.float64)


def obs_at(exo: ExogenousSeries, spec: EpisodeSpec, t: int, T: np.ndarray) -> dict:
    """DESIGN.md controller observation at step ``t`` of ``spec``'s day with zone temps ``T``."""
    r = exo.day_row(spec.month, spec.day) + t
    return {
        "step_of_day": t,
        "hour": float(exo.hour[r]),
        "weekday": bool(exo.weekday[r]),
        "month": spec.month,
        "day": spec.day,
        "T": np.asarray(T, dtype=np.float64).copy(),
        "T_out": float(exo.T_out[r - 1]),
    }


def reference_stage_cost(exo: ExogenousSeries, spec: EpisodeSpec, t: int, a: np.ndarray, T_next: np.ndarray) -> float:
    """Stage cost of step ``t`` (DESIGN.md) with the canonical torch cost functions."""
    r = exo.day_row(spec.month, spec.day) + t
    t64 = lambda x: torch.as_tensor(np.asarray(x), dtype=torch.float64)  # noqa: E731
    P = hvac_power(t64(a[:5]), t64(a[5]), t64(exo.T_out[r].item()))
    lo, hi = comfort_band(t64(exo.hour[r].item()), torch.tensor(bool(exo.weekday[r])))
    D = discomfort(t64(T_next), lo, hi).sum()
    w = t64(C.W_DR if dr_mask_series(spec.dr)[t] else C.W_NORMAL)
    return float(stage_cost(w, D, energy(P), dr_violation(P, t64(p_bar_series(spec.dr)[t]))))


def rom_open_loop_cost(
    params: ARXParams, exo: ExogenousSeries, spec: EpisodeSpec, t0: int, T0: np.ndarray, actions: np.ndarray
) -> tuple[float, np.ndarray]:
    """Cost of applying ``actions (n, 6)`` from ``T0`` at step ``t0`` on the ROM → (total, states (n+1, 5))."""
    r0 = exo.day_row(spec.month, spec.day)
    T = np.asarray(T0, dtype=np.float64)
    states, total = [T], 0.0
    for k, a in enumerate(actions):
        r = r0 + t0 + k
        T = arx_step_numpy(params, T, a[:5], a[5], exo.T_out[r].numpy(), exo.Q_solar[r].numpy(), exo.Q_int[r].numpy())
        total += reference_stage_cost(exo, spec, t0 + k, a, T)
        states.append(T)
    return total, np.array(states)


def rom_closed_loop(
    controller, params: ARXParams, exo: ExogenousSeries, spec: EpisodeSpec, n_steps: int = C.STEPS_PER_DAY
) -> dict:
    """Run ``controller`` on the ROM for ``n_steps`` of ``spec``'s day (the test reference loop).

    Returns dict with ``actions (n, 6)``, ``T (n+1, 5)``, ``cost (n,)``.
    """
    r0 = exo.day_row(spec.month, spec.day)
    T = exo.T_init[r0 - 1].numpy().astype(np.float64)
    if hasattr(controller, "reset"):
        controller.reset(spec)
    acts, Ts, costs = [], [T], []
    for t in range(n_steps):
        r = r0 + t
        a = np.clip(np.asarray(controller(obs_at(exo, spec, t, T)), dtype=np.float64), C.ACTION_LOW, C.ACTION_HIGH)
        T_next = arx_step_numpy(
            params, T, a[:5], a[5], exo.T_out[r].numpy(), exo.Q_solar[r].numpy(), exo.Q_int[r].numpy()
        )
        costs.append(reference_stage_cost(exo, spec, t, a, T_next))
        acts.append(a)
        T = T_next
        Ts.append(T)
    return {"actions": np.array(acts), "T": np.array(Ts), "cost": np.array(costs)}


# ---------------------------------------------------------------- sanity of the helpers
def test_reference_loop_rule_based_is_sane(first_order_data):
    from torchrl_bldg.control import RuleBasedController

    ds, rom = first_order_data
    exo = exogenous_of(ds)
    out = rom_closed_loop(RuleBasedController(), rom, exo, EpisodeSpec(8, 1, None), n_steps=96)
    assert out["T"].shape == (97, 5) and np.all(np.isfinite(out["T"]))
    assert np.all(out["T"] > 15) and np.all(out["T"] < 35)
    assert np.all(out["cost"] > 0)  # energy is never free
