"""Higher-order ROMs through the generator (issue "Controllers that hold on the real plant" §2-3, §6).

Least squares over several traces stacks their rows (and recovers a noise-free generating ROM);
the companion state matrix and the step responses of a lagged ROM have their closed forms; a
higher-order ROM ensemble is least squares of that order on each draw's days; the closed-loop
re-identification of a higher-order ROM is the least-squares optimum of the fit rows plus the
closed-loop days (and without closed-loop days the generator's own ``ls-N-N`` fit); the generator
ships ``ls-N-N`` by name and weighs the higher orders in ``auto`` with ``--higher-orders``.
"""

from __future__ import annotations

import dataclasses
import shutil

import numpy as np
import pytest

from torchrl_bldg.building.rom import ARXParams, load_rom_ensemble
from torchrl_bldg.building.sysid import Signals, fit_arx, fit_arx_runs, regression, simulate
from torchrl_bldg.building.sysid_oe import spectral_radius
from torchrl_bldg.data.dataset import day_index, load_rom
from torchrl_bldg.generation import ensemble as ens
from torchrl_bldg.generation import responses
from torchrl_bldg.generation.fitting import TRAIN_MONTH, max_spectral_radius
from torchrl_bldg.generation.generate import main
from torchrl_bldg.generation.identify import HIGHER_ORDER_METHODS, fit_rom, method_order
from torchrl_bldg.generation.refine import refit_rom
from torchrl_bldg.generation.synthetic import write_synthetic_dataset


@pytest.fixture(scope="module")
def noisy(tmp_path_factory):
    ds, _ = write_synthetic_dataset(tmp_path_factory.mktemp("noisy_synthetic_orders"), seed=1, noise_K=0.1)
    return ds


def _july_rows(df, lags: int) -> np.ndarray:
    rows = np.flatnonzero(df["month"].to_numpy() == TRAIN_MONTH)
    return rows[rows >= lags]


def _sse(params: ARXParams, runs) -> float:
    """Sum of squared one-step residuals of ``params`` over ``runs`` (all zones)."""
    total = 0.0
    for sig, rows in runs:
        for i in range(5):
            X, y = regression(sig, rows, i, params.n_a, params.n_b)
            theta = np.concatenate([params.a[i], params.b[i].ravel(), [params.offset[i]]])
            total += float(np.sum((X @ theta - y) ** 2))
    return total


def test_least_squares_over_runs_stacks_them_and_recovers_a_generating_rom(noisy):
    sig = Signals.from_trace(noisy.excitation)
    rows = _july_rows(noisy.excitation, 2)
    r1, r2 = rows[: len(rows) // 2], rows[len(rows) // 2 :]
    np.testing.assert_allclose(fit_arx_runs([(sig, r1), (sig, r2)], 2, 2).b, fit_arx(sig, rows, 2, 2).b, atol=1e-12)
    true = fit_arx(sig, rows, 2, 2)  # a (2,2) ROM; its own noise-free free run is data it fits exactly
    start, n = int(rows[0]), len(rows)
    T = sig.T.copy()
    T[start : start + n] = simulate(true, sig, start, n)
    clean = dataclasses.replace(sig, T=T)
    got = fit_arx_runs(
        [(clean, np.arange(start + 2, start + n // 2)), (clean, np.arange(start + n // 2, start + n))], 2, 2
    )
    for name in ("a", "b", "offset"):
        np.testing.assert_allclose(getattr(got, name), getattr(true, name), rtol=1e-6, atol=1e-8, err_msg=name)


def test_companion_spectral_radius_and_step_responses_of_a_lagged_decoupled_model():
    """Per zone ``T[k] = a1 T[k-1] + a2 T[k-2] + b_out T_out + b_h c_p ṁ (T[k-1] - T_da)``: the
    companion matrix's eigenvalues are the roots of ``z² - (a1 + b_h ṁ) z - a2``, the outdoor gain
    is ``b_out / (1 - a1 - a2 - b_h ṁ)``; the first order is ``∂T[k]/∂T[k-1]`` as before."""
    a1, a2, bo, bh, m = 0.7, 0.2, 0.05, -0.01, 1.0
    b = np.zeros((5, 1, 8))
    b[:, 0, 0], b[:, 0, 1] = bo, bh
    p = ARXParams(np.tile([a1, a2], (5, 1)), b, np.zeros(5))
    roots = np.roots([1.0, -(a1 + bh * m), -a2])
    assert spectral_radius(p, np.full(5, m)) == pytest.approx(np.abs(roots).max(), rel=1e-12)
    op = {"T_out": 30.0, "m_dot": np.full(5, m), "T_da": 13.0, "Q_solar": np.zeros(5), "Q_int": np.zeros(5)}
    r = responses.step_responses(p, op)
    np.testing.assert_allclose(r["gain_T_out"], bo / (1 - a1 - a2 - bh * m), rtol=1e-9)
    T = lambda mm: (bo * 30 - bh * mm * 13) / (1 - a1 - a2 - bh * mm)  # noqa: E731  (steady state)
    np.testing.assert_allclose(r["gain_m_dot"], (T(m + responses.STEP_M_DOT) - T(m)) / responses.STEP_M_DOT, rtol=1e-9)
    assert np.all(np.isfinite(r["tau_T_out_h"])) and np.all(r["tau_T_out_h"] > 0)
    first = ARXParams(np.full((5, 1), 0.9), b, np.zeros(5))
    fo = first.first_order()
    A = np.diag(fo["a"] + fo["b_hvac"] * first.c_p * 0.5) + fo["coupling"]
    assert spectral_radius(first, np.full(5, 0.5)) == np.abs(np.linalg.eigvals(A)).max()


def test_a_higher_order_ensemble_is_least_squares_of_that_order_on_each_draw(noisy):
    e = ens.fit_ensemble(noisy, 3, seed=2, progress=False, order=(2, 2))
    sig = Signals.from_trace(noisy.excitation)
    assert e.meta["method"] == ens.LS_ENSEMBLE_METHOD and e.meta["order"] == [2, 2]
    index = {f"{m:02d}-{d:02d}": r for (m, d), r in day_index(noisy.excitation).items()}
    for p in e.members:
        assert (p.n_a, p.n_b) == (2, 2) and max_spectral_radius(p) < 1.0
        rows = np.concatenate([np.arange(index[d], index[d] + 288) for d in p.meta["days"]["excitation"]])
        ref = fit_arx(sig, rows, 2, 2)
        for name in ("a", "b", "offset"):
            np.testing.assert_allclose(getattr(p, name), getattr(ref, name), rtol=0, atol=1e-12)
    assert not np.allclose(e.members[0].b, e.members[1].b)
    shipped = fit_rom(noisy, method="ls-2-2")[0]
    lines = "\n".join(ens.report_lines(e, shipped, responses.operating_point(noisy)))
    assert "least squares per zone" in lines and "capped at" not in lines
    for j in range(3):
        assert f"| {j} ({e.members[j].meta['draw']}) |" in lines


def test_a_higher_order_refit_is_the_least_squares_optimum_of_fit_rows_plus_closed_loop_days(building_data):
    ds = building_data[0]
    rom22 = fit_rom(ds, method="ls-2-2")[0]
    same = refit_rom(ds, [], rom22, {"round": 0})
    for name in ("a", "b", "offset"):  # no closed-loop day: the generator's own ls-2-2 fit, two code paths
        np.testing.assert_allclose(getattr(same, name), getattr(rom22, name), rtol=0, atol=1e-12)
    b = ds.baseline
    r0 = int(b.index[(b["month"] == 7) & (b["day"] == 11)][0])
    trace = b.iloc[r0 - 1 : r0 + 288].reset_index(drop=True)  # a closed-loop day (here: the rule-based one)
    new = refit_rom(ds, [trace], rom22, {"round": 1})
    assert new.meta["method"] == "ls-closed-loop" and (new.n_a, new.n_b) == (2, 2) and new.meta["round"] == 1
    ex = (Signals.from_trace(ds.excitation), _july_rows(ds.excitation, 2))
    cl = (Signals.from_trace(trace), np.arange(2, 289))
    assert new.meta["fit_info"]["rows"] == len(ex[1]) + 287
    # least squares: the refit is best on the data it saw, the ls-2-2 fit on its own
    assert _sse(new, [ex, cl]) < _sse(rom22, [ex, cl])
    assert _sse(rom22, [ex]) < _sse(new, [ex])
    assert len(new.meta["closed_loop_values_sha256"]) == 1 and np.all(np.isfinite(new.metrics["free_run_24h_rmse_K"]))


def test_an_unstable_higher_order_refit_is_refused(building_data, monkeypatch):
    import torchrl_bldg.generation.refine as refine

    ds = building_data[0]
    rom22 = fit_rom(ds, method="ls-2-2")[0]
    unstable = dataclasses.replace(rom22, a=rom22.a + np.array([0.2, 0.0]))  # a1 + a2 > 1: a root outside
    monkeypatch.setattr(refine, "fit_arx_runs", lambda runs, n_a, n_b: unstable)
    with pytest.raises(ValueError, match=r"refit \(n_a=2, n_b=2\) is unstable \(spectral radius 1\.\d+"):
        refine.refit_rom(ds, [], rom22, {"round": 1})


def test_the_generator_ships_a_higher_order_by_name_and_weighs_them_with_higher_orders(noisy, tmp_path):
    assert set(HIGHER_ORDER_METHODS) == {"ls-2-1", "ls-2-2", "ls-3-3"} and method_order("ls-3-3") == (3, 3)
    folder = tmp_path / "site"
    shutil.copytree(noisy.folder, folder)
    base = ["--fit-only", "--out", str(folder), "--no-progress"]
    assert main([*base, "--rom-method", "ls-2-2", "--ensemble", "2"]) == 0
    rom = load_rom(folder)
    assert (rom.n_a, rom.n_b) == (2, 2) and rom.metrics["method"] == "ls-2-2"
    assert np.isfinite(rom.metrics["stability"]["spectral_radius_max_flow"])
    members, meta = load_rom_ensemble(folder / ens.ENSEMBLE_FILE)
    assert [(m.n_a, m.n_b) for m in members] == [(2, 2)] * 2 and meta["method"] == ens.LS_ENSEMBLE_METHOD
    report = (folder / "fit_report.md").read_text()
    assert "the shipped ROM is `ls-2-2`" in report
    assert main([*base, "--select", "free-run", "--oe-max-iter", "2", "--higher-orders"]) == 0
    methods = load_rom(folder).metrics["methods"]
    assert set(HIGHER_ORDER_METHODS) <= set(methods) and {"ls", "oe", "oe-excitation"} <= set(methods)
    assert "were candidates for rom.json here" in (folder / "fit_report.md").read_text()
    assert main([*base, "--select", "free-run", "--oe-max-iter", "2"]) == 0
    assert not set(HIGHER_ORDER_METHODS) & set(load_rom(folder).metrics["methods"])
