"""Robust starts of the persistent IPOPT solves (torchrl_bldg.control.mpc_solver): a warm start
far from what the previous solve predicted starts cold with the adaptive barrier update instead,
a failed attempt gets one robust re-solve, and on the ROM itself nothing changes (MPC-ROM keeps
its warm starts); the C-interface backend runs the very IPOPT cyipopt runs (the same iterates).

The closed-loop test reproduces issue 34's iteration-cap fallbacks of MPC-ROM-OF without
EnergyPlus: the offset-free MPC on the (3,3) ROM against a plant that is another ROM of the
building (the first-order least-squares fit), through the DR hours of Aug 2, where its estimate
changes sign from step to step. With the warm start only, that window hit IPOPT's 500-iteration
cap at 4 of 12 steps (benchmarks/mpc_solve_time.py runs the same comparison on the EnergyPlus plant).
"""

from __future__ import annotations

import numpy as np
import pytest
from test_mpc_common import exogenous_of, obs_at, reference_stage_cost

from torchrl_bldg.building.rom import arx_step_numpy
from torchrl_bldg.control.mpc import MPCController, solver_available
from torchrl_bldg.data.dr import evaluation_cases

pytestmark = pytest.mark.skipif(not solver_available("cyipopt"), reason="the robust starts are cyipopt's")

CASE_DR = [c for c in evaluation_cases() if (c.month, c.day) == (8, 2) and c.dr is not None][0]


@pytest.fixture(scope="module")
def exo(building_data):
    return exogenous_of(building_data[0])


def _steps(ctl, exo, plant, t0: int, t1: int, T: np.ndarray) -> float:
    """Run ``ctl`` on the first-order ROM ``plant`` for steps ``t0..t1-1`` from ``T``; the cost."""
    r0 = exo.day_row(CASE_DR.month, CASE_DR.day)
    cost = 0.0
    for t in range(t0, t1):
        r = r0 + t
        a = ctl(obs_at(exo, CASE_DR, t, T))
        T_next = arx_step_numpy(
            plant, T, a[:5], a[5], exo.T_out[r].numpy(), exo.Q_solar[r].numpy(), exo.Q_int[r].numpy()
        )
        cost += reference_stage_cost(exo, CASE_DR, t, a, T_next)
        T = T_next
    return cost


def test_offset_free_mpc_on_a_mismatched_plant_never_hits_the_iteration_cap(building_data, first_order_data, exo):
    """MPC-ROM-OF (h = 48) through the DR hours on a plant that is not its ROM: no fallback, no
    solve near the cap; the solves whose warm start the new estimate moved far start robust."""
    rom, plant = building_data[1], first_order_data[1]
    if plant is rom:
        pytest.skip("the test building's ROM is first order: no second ROM to act as the plant")
    ctl = MPCController(rom, exo, horizon=48, solver="cyipopt", offset_free=True)
    ctl.reset(CASE_DR)
    r0 = exo.day_row(CASE_DR.month, CASE_DR.day)
    _steps(ctl, exo, plant, 140, 152, exo.T_init[r0 + 139].numpy().astype(np.float64))
    st = ctl.stats()
    assert ctl.fallback_count == 0 and st["iteration_cap"] == 0, [e.reason for e in ctl.fallback_log]
    assert st["starts"]["robust"] >= 3
    assert max(i.iterations for i in ctl.solve_infos) < 250


def test_mpc_rom_keeps_its_warm_starts_on_the_rom(building_data, exo):
    """On the ROM itself the warm start is the previous prediction (to the solver tolerance):
    every solve after the first starts warm, none robust (MPC-ROM and MPC-ROM-OF, d = 0)."""
    rom = building_data[1]
    r0 = exo.day_row(CASE_DR.month, CASE_DR.day)
    for of in (False, True):
        ctl = MPCController(rom, exo, horizon=24, solver="cyipopt", offset_free=of, safeguard=False)
        ctl.reset(CASE_DR)
        T = exo.T_init[r0 + 139].numpy().astype(np.float64)
        for t in range(140, 146):
            ctl(obs_at(exo, CASE_DR, t, T))
            T = ctl.last_solution["T"][0]  # the plant is the ROM: the prediction comes true
        assert ctl.stats()["starts"] == {"warm": 5, "cold": 1, "robust": 0, "retry": 0}


def test_a_far_warm_start_starts_robust_and_a_failed_attempt_is_resolved(building_data, exo):
    """A measured state far from the prediction (2 K warmer) makes the next solve robust, the
    predicted state keeps it warm. A warm attempt stopped by the iteration cap is solved again
    from the same start with the robust options (``retry``, not a fallback); without the
    re-solve it is a fallback."""
    rom = building_data[1]
    ctl = MPCController(rom, exo, horizon=12, solver="cyipopt", safeguard=False)
    ctl.reset(CASE_DR)
    r0 = exo.day_row(CASE_DR.month, CASE_DR.day)
    ctl(obs_at(exo, CASE_DR, 150, exo.T_init[r0 + 149].numpy().astype(np.float64)))
    assert ctl.solver.last_info.start == "cold"
    ctl(obs_at(exo, CASE_DR, 151, ctl.last_solution["T"][0]))
    assert ctl.solver.last_info.start == "warm"
    ctl(obs_at(exo, CASE_DR, 152, ctl.last_solution["T"][0] + 2.0))
    assert ctl.solver.last_info.start == "robust"
    ctl(obs_at(exo, CASE_DR, 153, ctl.last_solution["T"][0]))
    assert ctl.solver.last_info.start == "warm"
    ctl.solver.options["max_iter"] = 0  # the warm attempt stops at its start (robust_options keep 500)
    ctl(obs_at(exo, CASE_DR, 154, ctl.last_solution["T"][0] + 0.05))
    info = ctl.solver.last_info
    assert info.start == "retry" and "robust re-solve" in info.message and info.iterations > 0
    assert ctl.fallback_count == 0
    ctl.solver.retry = False
    ctl(obs_at(exo, CASE_DR, 155, ctl.last_solution["T"][0] + 0.05))
    assert ctl.fallback_count == 1 and "Maximum number of iterations" in ctl.fallback_log[0].reason
    assert ctl.stats()["iteration_cap"] == 1


def test_c_interface_and_cyipopt_give_the_same_iterates(building_data, exo):
    """The IPOPT C interface (default) and cyipopt.Problem run the same library: identical solutions,
    iteration counts and multipliers on the same problem."""
    from torchrl_bldg.control.mpc_ipopt import ipopt_c_library

    if ipopt_c_library() is None:
        pytest.skip("the IPOPT C interface is not available here (only cyipopt.Problem)")
    rom = building_data[1]
    out = []
    for backend in ("c", "cyipopt"):
        ctl = MPCController(rom, exo, horizon=12, solver="cyipopt")
        ctl.reset(CASE_DR)
        r0 = exo.day_row(CASE_DR.month, CASE_DR.day)
        T = exo.T_init[r0 + 149].numpy().astype(np.float64)
        ctl(obs_at(exo, CASE_DR, 150, T))  # builds the problem
        ctl.solver._nlp.backend = backend
        ctl(obs_at(exo, CASE_DR, 151, T + 0.3))
        out.append((ctl.last_solution, ctl.solver.last_info, ctl.solver._duals))
    (sa, ia, da), (sb, ib, db) = out
    assert ia.iterations == ib.iterations and ia.objective == ib.objective
    for k in sa:
        np.testing.assert_array_equal(sa[k], sb[k])
    for x, y in zip(da, db):
        np.testing.assert_array_equal(x, y)
