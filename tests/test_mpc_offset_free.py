"""Offset-free MPC, MPC-ROM-OF (torchrl_bldg.control.disturbance + MPCController(offset_free=True)):
MPC-ROM exactly on the ROM, a per-zone disturbance estimate that converges to the plant's offset
error on a mismatched plant and enters every predicted step, reset each episode; the standard
controller keys of the evaluation protocol (forecast modes side by side, table names)."""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import numpy as np
import pytest
from test_mpc_common import exogenous_of, obs_at, rom_closed_loop

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.rom import RomNumpy
from torchrl_bldg.control.disturbance import DisturbanceEstimator
from torchrl_bldg.control.mpc import MPCController, build_mpc_model, solver_available
from torchrl_bldg.data.dr import evaluation_cases
from torchrl_bldg.evaluation.protocol import STANDARD_CONTROLLERS, build_controllers, standard_controller
from torchrl_bldg.evaluation.rollout import make_eval_env, rollout

ROOT = Path(__file__).resolve().parents[1]
#: Aug 2 without DR and with its DR event (steps 147..181)
CASES = [c for c in evaluation_cases() if (c.month, c.day) == (8, 2)]
CASE_DR = CASES[1]
SOLVER = "cyipopt" if solver_available("cyipopt") else "ripopt"
#: a plant offset error per zone [K per step]
DELTA = np.array([0.04, -0.03, 0.02, 0.05, -0.01])


@pytest.fixture(scope="module")
def exo(first_order_data):
    return exogenous_of(first_order_data[0])


def shifted(rom, delta=DELTA):
    """The ROM with its offsets shifted by ``delta``: a plant the MPC's model does not know."""
    return dataclasses.replace(rom, offset=rom.offset + delta)


# ------------------------------------------------------------------ the estimator
def test_estimator_filters_the_one_step_error_with_its_gain(first_order_data):
    """e = T_k - ROM(T_{k-1}, a_{k-1}, inputs of k-1); d <- (1 - L) d + L e; reset clears it."""
    rom = first_order_data[1]
    plant = RomNumpy(shifted(rom))
    est = DisturbanceEstimator(rom, gain=0.3)
    rng = np.random.default_rng(0)
    T = rng.uniform(22, 27, 5)
    d_ref, w = np.zeros(5), None
    for t in range(6):
        if t > 0:
            assert est.expects(t)
            e = est.update(T, *w)
            np.testing.assert_allclose(e, DELTA, atol=1e-12)  # the plant's offset error, exactly
            d_ref = 0.7 * d_ref + 0.3 * e
            np.testing.assert_allclose(est.d, d_ref, rtol=0, atol=1e-15)
        else:
            assert not est.expects(t)
        a = np.concatenate([rng.uniform(0.3, 2.0, 5), [rng.uniform(10, 16)]])
        w = (rng.uniform(25, 33), rng.uniform(0, 2, 5), rng.uniform(0, 3, 5))
        est.record(t, T, a)
        T = plant.step(T, a[:5], a[5], *w)
    # the prediction model is the ROM with the estimate added to its offsets
    np.testing.assert_allclose(
        est.prediction_rom().step(T, a[:5], a[5], *w) - RomNumpy(rom).step(T, a[:5], a[5], *w), est.d
    )
    s = est.stats()
    assert s["disturbance_updates"] == 5 and len(s["disturbance_mean_abs_K"]) == 5
    assert s["prediction_error_mean_abs_K"] == pytest.approx(np.abs(DELTA).mean(), rel=1e-9)
    assert s["prediction_error_of_mean_abs_K"] < s["prediction_error_mean_abs_K"]
    assert not est.expects(99)  # a gap: nothing to filter in
    est.reset()
    assert np.all(est.d == 0) and not est.expects(6)
    with pytest.raises(ValueError, match="disturbance_gain"):
        DisturbanceEstimator(rom, gain=0.0)
    with pytest.raises(ValueError, match="disturbance_gain"):
        DisturbanceEstimator(rom, gain=1.5)


def test_model_gets_the_disturbance_as_data_only_when_offset_free(first_order_data):
    rom = first_order_data[1]
    m = build_mpc_model(rom, 3, disturbance=True)
    assert m.d.is_indexed() and all(m.d[i].fixed for i in m.Z)
    assert not hasattr(build_mpc_model(rom, 3), "d")  # MPC-ROM's model is the one it always was


# ------------------------------------------------------------------ on the ROM: MPC-ROM exactly
def test_mpc_rom_of_equals_mpc_rom_on_the_rom(first_order_data, exo):
    """On the ROM (perfect forecasts) the prediction error is zero, so MPC-ROM-OF gives MPC-ROM's
    day costs and actions: Aug 2 without and with its DR event, the protocol's controller keys
    (cheap settings: 6-step horizon, re-solved every 3 steps), the ROM as the plant."""
    rom = first_order_data[1]
    opts = {"horizon": 6, "resolve_every": 3, "solver": SOLVER, "disturbance_gain": 0.5}
    for case in CASES:
        out = {}
        for key in ("mpc-rom", "mpc-rom-of"):
            ctl = MPCController(rom, exo, **standard_controller(key, opts).options)
            out[key] = rom_closed_loop(ctl, rom, exo, case)
            assert ctl.fallback_count == 0
        a, b = out["mpc-rom"], out["mpc-rom-of"]
        assert b["cost"].sum() == pytest.approx(a["cost"].sum(), rel=1e-6)
        np.testing.assert_allclose(b["actions"], a["actions"], rtol=1e-6, atol=1e-9)
        np.testing.assert_allclose(b["cost"], a["cost"], rtol=1e-6, atol=1e-12)
        s = ctl.stats()
        assert s["disturbance_updates"] == C.STEPS_PER_DAY - 1 and max(s["disturbance_mean_abs_K"]) == 0.0


def test_estimate_is_rounding_zero_in_the_evaluation_env(first_order_data):
    """The evaluation's env (the torch ROM, float64) through the protocol's ``mpc-rom-of`` key and
    the adapter's reset rule: the one-step error is the rounding of the env's step, so the
    estimate stays at ~1e-15 K, and its statistics reach the KPI rows (``ctl_…``)."""
    ds, rom = first_order_data
    env = make_eval_env([CASE_DR], {"dataset": ds, "rom": rom})
    spec = standard_controller("mpc-rom-of", {"horizon": 6, "resolve_every": 3, "solver": SOLVER})
    assert spec.name == "MPC-ROM-OF" and spec.options["offset_free"]
    for r in rollout(env, spec.actor(env, 1), [CASE_DR]):
        assert r.totals["ctl_disturbance_updates"] == C.STEPS_PER_DAY - 1 and r.totals["ctl_fallbacks"] == 0
        assert max(r.totals[f"ctl_disturbance_mean_abs_K_z{i}"] for i in range(1, 6)) < 1e-12
        assert r.totals["ctl_prediction_error_mean_abs_K"] < 1e-12


# ------------------------------------------------------------------ on a mismatched plant
def test_estimate_converges_to_the_plant_offset_and_enters_the_predictions(first_order_data, exo):
    """Plant = the ROM with shifted offsets: the estimate converges to the shift (L = 0.5: within
    2^-15 after 15 updates), the one-step prediction error with it is a fraction of the nominal
    ROM's, the NLP's first predicted state is ROM + d, and the next episode starts from d = 0."""
    rom = first_order_data[1]
    plant = shifted(rom)
    ctl = MPCController(rom, exo, horizon=4, solver=SOLVER, offset_free=True)
    n = 16
    out = rom_closed_loop(ctl, plant, exo, CASE_DR, n_steps=n)
    np.testing.assert_allclose(ctl.disturbance.d, DELTA, rtol=0, atol=np.abs(DELTA).max() * 2.0**-14)
    s = ctl.stats()
    assert s["fallbacks"] == 0 and s["disturbance_updates"] == n - 1 and s["forecast"] == "perfect"
    assert s["prediction_error_mean_abs_K"] == pytest.approx(np.abs(DELTA).mean(), rel=1e-9)
    assert s["prediction_error_of_mean_abs_K"] < 0.2 * s["prediction_error_mean_abs_K"]
    d_mean = np.array(s["disturbance_mean_abs_K"])
    assert np.all(d_mean > 0.5 * np.abs(DELTA)) and np.all(d_mean <= np.abs(DELTA) + 1e-12)
    assert [s[f"disturbance_mean_abs_K_z{i + 1}"] for i in range(5)] == d_mean.tolist()
    # the last solve predicts its first step with ROM + d (the NLP's data variable d) ...
    t, T, ep, nominal = n - 1, out["T"][n - 1], ctl.ep, RomNumpy(rom)
    sol = ctl.last_solution
    pred = nominal.step(T, sol["m_dot"][0], sol["T_da"][0], ep.T_out[t], ep.Q_solar[t], ep.Q_int[t])
    np.testing.assert_allclose(sol["T"][0], pred + ctl.disturbance.d, atol=1e-6)
    # ... which is what the plant did (up to the estimate's remaining 2^-15)
    a = out["actions"][t]
    T_nom = nominal.step(T, a[:5], a[5], ep.T_out[t], ep.Q_solar[t], ep.Q_int[t])
    np.testing.assert_allclose(out["T"][n], T_nom + DELTA, atol=1e-12)
    # MPC-ROM on the same plant keeps predicting with the nominal ROM
    plain = MPCController(rom, exo, horizon=4, solver=SOLVER)
    rom_closed_loop(plain, plant, exo, CASE_DR, n_steps=2)
    assert plain.disturbance is None and "disturbance_updates" not in plain.stats()
    # a new episode: the estimate restarts at zero
    ctl.reset(CASE_DR)
    assert np.all(ctl.disturbance.d == 0) and not ctl.disturbance.expects(1)
    ctl(obs_at(exo, CASE_DR, 0, out["T"][0]))
    assert np.all(ctl.disturbance.d == 0)


# ------------------------------------------------------------------ protocol keys and table names
def test_standard_keys_name_the_forecast_mode_and_keep_mpc_rom_options():
    o = {
        "horizon": 12,
        "solver": "auto",
        "resolve_every": 1,
        "oracle_resolve_every": 24,
        "disturbance_gain": 0.4,
        "forecast": "perfect",
        "forecast_noise": {"T_out_std": 1.0, "Q_rel_std": 0.2, "ar": 0.95},
        "forecast_seed": 3,
    }
    assert {"mpc-rom-of", "mpc-rom-of-persistence", "mpc-rom-of-noisy", "oracle-persistence"} <= set(
        STANDARD_CONTROLLERS
    )
    rom = standard_controller("mpc-rom", o)
    assert rom.name == "MPC-ROM" and rom.options == {
        "horizon": 12,
        "linearized": False,
        "solver": "auto",
        "resolve_every": 1,
    }
    of = standard_controller("mpc-rom-of", o)
    assert of.name == "MPC-ROM-OF" and of.options["offset_free"] and of.options["disturbance_gain"] == 0.4
    per = standard_controller("mpc-rom-of-persistence", o)
    assert per.name == "MPC-ROM-OF (persistence)" and per.options["forecast"] == "persistence"
    assert "forecast_seed" not in per.options and per.options["horizon"] == 12
    noisy = standard_controller("mpc-rom", {**o, "forecast": "noisy"})  # the global mode: named in the table
    assert noisy.name == "MPC-ROM (noisy)" and noisy.options["forecast_seed"] == 3
    assert (
        standard_controller("mpc-rom-of-persistence", {**o, "forecast": "noisy"}).options["forecast"] == "persistence"
    )
    orc = standard_controller("oracle-noisy", o)
    assert orc.name == "oracle (noisy)" and orc.options["horizon"] is None and orc.options["resolve_every"] == 24
    with pytest.raises(ValueError, match="forecast='psychic'"):
        standard_controller("mpc-rom", {"forecast": "psychic"})


def test_evaluate_config_expresses_forecast_modes_side_by_side():
    """recipes/configs/evaluate.yaml: mpc-rom-of with a persistence forecast next to the
    perfect-forecast rows of one run; the mpc: keys and their ranges."""
    sys.path.insert(0, str(ROOT / "recipes"))
    from configs.schema import EvaluateConfig  # noqa: F401  (registers evaluate_schema)

    from torchrl_bldg.harness import ConfigError, as_dict, load_config

    yaml = ROOT / "recipes" / "configs" / "evaluate.yaml"
    cfg = load_config(yaml, ["controllers=[mpc-rom,mpc-rom-of,mpc-rom-of-persistence]"])
    assert cfg.mpc.disturbance_gain == 0.5 and cfg.mpc.forecast == "perfect" and cfg.mpc.forecast_seed == 0
    assert (cfg.mpc.forecast_noise.T_out_std, cfg.mpc.forecast_noise.Q_rel_std, cfg.mpc.forecast_noise.ar) == (
        1.0,
        0.2,
        0.95,
    )
    opts = {k: v for k, v in as_dict(cfg.mpc).items() if v is not None}

    def no_policy(source):
        raise AssertionError(f"no policy to load here: {source}")

    specs, records = build_controllers(cfg.controllers, opts, no_policy)
    assert [s.name for s in specs] == ["MPC-ROM", "MPC-ROM-OF", "MPC-ROM-OF (persistence)"]
    assert records["MPC-ROM-OF (persistence)"]["options"]["forecast"] == "persistence"
    for bad, msg in (
        ("mpc.forecast=psychic", "mpc.forecast='psychic'"),
        ("mpc.disturbance_gain=0", "mpc.disturbance_gain=0.0: must be in (0, 1]"),
        ("mpc.forecast_noise.ar=1.0", "forecast_noise.ar=1.0: must be in [0, 1)"),
        ("mpc.forecast_noise.T_out_std=-1", "forecast_noise.T_out_std=-1.0"),
    ):
        with pytest.raises(ConfigError, match=re.escape(msg)):
            load_config(yaml, [bad])
