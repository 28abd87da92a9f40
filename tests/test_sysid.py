"""System identification recovers known ARX parameters from simulated data."""

import numpy as np
import pytest

from torchrl_bldg.building.rom import ARXParams
from torchrl_bldg.building.sysid import Signals, fit_arx, free_run_rmse, one_step_rmse, simulate


def known_params(n_a=1, n_b=1, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.uniform(0.3, 0.5, (5, n_a)) / n_a
    b = np.zeros((5, n_b, 8))
    b[:, :, 0] = 0.02
    b[:, :, 1] = -0.03
    b[:, :, 2] = 0.05
    b[:, :, 3] = 0.04
    b[:, :, 4:] = rng.uniform(0.05, 0.1, (5, n_b, 4)) / n_b
    off = rng.normal(0.5, 0.1, 5)
    return ARXParams(a, b, off)


def simulated_signals(params, n=4000, noise=0.0, seed=1):
    rng = np.random.default_rng(seed)
    sig = Signals(
        T=np.zeros((n, 5)),
        T_out=rng.uniform(22, 35, n),
        Q_solar=rng.uniform(0, 3, (n, 5)),
        Q_int=rng.uniform(0, 3, (n, 5)),
        m_dot=rng.uniform(0.22, 2.2, (n, 5)),
        T_da=rng.uniform(10, 16, n),
    )
    p = max(params.n_a, params.n_b)
    sig.T[:p] = 24.0
    for k in range(p, n):
        sig.T[k] = simulate(params, sig, k, 1)[0]
        if noise:
            sig.T[k] += rng.normal(0, noise, 5)
    return sig


@pytest.mark.parametrize("orders", [(1, 1), (2, 2)])
def test_exact_recovery_without_noise(orders):
    true = known_params(*orders)
    sig = simulated_signals(true)
    est = fit_arx(sig, np.arange(3, 3000), *orders)
    np.testing.assert_allclose(est.a, true.a, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(est.b, true.b, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(est.offset, true.offset, rtol=1e-7, atol=1e-8)
    assert one_step_rmse(est, sig, np.arange(3000, 3900)).max() < 1e-8
    rmse, _ = free_run_rmse(est, sig, [3000, 3300])
    assert rmse.max() < 1e-7


def test_recovery_with_noise_within_tolerance():
    true = known_params()
    sig = simulated_signals(true, n=20000, noise=0.01)
    est = fit_arx(sig, np.arange(1, 20000))
    np.testing.assert_allclose(est.a, true.a, atol=0.01)
    np.testing.assert_allclose(est.b[:, 0, :4], true.b[:, 0, :4], atol=0.005)
    # one-step error is the noise level (√2 · 0.01 from the noisy regressor and target)
    assert 0.008 < one_step_rmse(est, sig, np.arange(1, 5000)).mean() < 0.02


@pytest.mark.parametrize("orders", [(1, 1), (2, 2), (3, 3)])
def test_batched_free_run_is_simulate_day_by_day(orders):
    """free_run_rmse's batched free runs (all days at once) give simulate's numbers."""
    from torchrl_bldg.building.sysid import simulate_days

    true = known_params(*orders)
    sig = simulated_signals(true, n=1000, noise=0.05)
    wrong = ARXParams(true.a * 0.97, true.b * 1.1, true.offset + 0.2)
    starts = [3, 250, 600]
    batch = simulate_days(wrong, sig, starts, 300)
    for j, r in enumerate(starts):
        np.testing.assert_allclose(batch[j], simulate(wrong, sig, r, 300), rtol=1e-13, atol=1e-12)
    rmse, preds = free_run_rmse(wrong, sig, starts, 300)
    ref = np.sqrt(np.concatenate([(simulate(wrong, sig, r, 300) - sig.T[r : r + 300]) ** 2 for r in starts]).mean(0))
    np.testing.assert_allclose(rmse, ref, rtol=1e-12)
    assert sorted(preds) == starts
    with pytest.raises(ValueError, match="leave the"):
        simulate_days(wrong, sig, [900], 300)


def test_free_run_uses_predictions_not_measurements():
    """A wrong model must show a free-run error larger than its one-step error."""
    true = known_params()
    sig = simulated_signals(true)
    wrong = ARXParams(true.a * 1.05, true.b, true.offset)
    one = one_step_rmse(wrong, sig, np.arange(100, 388)).mean()
    free, _ = free_run_rmse(wrong, sig, [100])
    assert free.mean() > 2 * one


# ----------------------------------------------------------------- output-error fit (issue 8 §1)
import torch  # noqa: E402
from torch.func import jacfwd  # noqa: E402

from torchrl_bldg.building.sysid_oe import FreeRun, _pack, fit_arx_oe, spectral_radius  # noqa: E402


def output_noise_signals(params, n_days=12, steps=96, noise=0.3, seed=3):
    """Noise-free ARX trajectories with white *measurement* noise on T (output error):
    the regressors of least squares are noisy, so LS is biased; OE is not."""
    sig = simulated_signals(params, n=n_days * steps + 1, seed=seed)
    rng = np.random.default_rng(seed + 100)
    sig.T = sig.T + rng.normal(0, noise, sig.T.shape)
    return sig, [1 + d * steps for d in range(n_days)], steps


def test_oe_jacobian_matches_autodiff_through_arxmodel():
    true = known_params()
    sig, starts, _ = output_noise_signals(true, n_days=3, steps=20)
    fr = FreeRun([(sig, starts)], n_steps=20)
    theta = torch.as_tensor(_pack(true))
    r, J = fr.residuals_and_jacobian(theta)
    J_ad = jacfwd(fr.residuals)(theta)  # forward-mode autodiff through ARXModel.forward
    torch.testing.assert_close(r, fr.residuals(theta), rtol=0, atol=1e-12)
    torch.testing.assert_close(J, J_ad, rtol=1e-10, atol=1e-10)


def test_oe_recovers_parameters_where_ls_is_biased():
    true = known_params()
    sig, starts, steps = output_noise_signals(true)
    rows = np.arange(1, len(sig))
    ls = fit_arx(sig, rows)
    oe, info = fit_arx_oe([(sig, starts)], ls, n_steps=steps, max_iter=30)
    assert info.converged and info.cost_final < info.cost_initial
    err = lambda p: np.abs(p.a - true.a).max()  # noqa: E731
    # errors-in-variables: the noisy T[k-1] regressor shrinks LS's a (measured: 0.20 off);
    # OE is consistent (measured: 0.036 off, estimation variance of 12 short noisy days)
    assert err(ls) > 0.1
    assert err(oe) < 0.06 and err(oe) < err(ls) / 4
    assert np.abs(oe.offset - true.offset).max() < np.abs(ls.offset - true.offset).max() / 2
    # and it is the better simulator on fresh noise-free data
    clean = simulated_signals(true, n=600, seed=11)
    # (measured: 0.033 vs 0.045 K worst zone)
    assert (
        free_run_rmse(oe, clean, [100, 400], 150)[0].max() < 0.85 * free_run_rmse(ls, clean, [100, 400], 150)[0].max()
    )


def test_oe_keeps_every_zone_stable_on_integrating_data():
    """Data of a system with a > 1 per zone: least squares returns |a| > 1, the output-error
    fit (a = tanh α) stays inside |a| < 1 for every zone."""
    b = np.zeros((5, 1, 8))
    b[:, 0, 1] = -0.001
    unstable = ARXParams(np.full((5, 1), 1.02), b, np.zeros(5))
    sig = simulated_signals(unstable, n=8 * 30 + 1, seed=5)
    # separate 24-step segments, each re-anchored at 24 °C so the data stays bounded
    starts = [1 + d * 30 for d in range(8)]
    for s in starts:
        sig.T[s - 1] = 24.0
        for k in range(s, s + 24):
            sig.T[k] = simulate(unstable, sig, k, 1)[0]
    ls = fit_arx(sig, np.concatenate([np.arange(s, s + 24) for s in starts]))
    assert np.all(ls.a > 1.0)
    oe, _ = fit_arx_oe([(sig, starts)], ls, n_steps=24, max_iter=20)
    assert np.all(np.abs(oe.a) < 1.0)


def test_shipped_rom_meets_free_run_goal_and_is_no_worse_than_ls_on_rule_based_run():
    """Issue 8 §1 acceptance, recomputed from the shipped traces and the shipped ROM."""
    from torchrl_bldg.data.dataset import BuildingDataset, day_index, load_rom
    from torchrl_bldg.generation.identify import HIGHER_ORDER_METHODS

    ds = BuildingDataset.default()
    rom = load_rom()
    sig, bsig = Signals.from_trace(ds.excitation), Signals.from_trace(ds.baseline)
    di, bdi = day_index(ds.excitation), day_index(ds.baseline)
    val, bval = [di[(8, d)] for d in range(1, 11)], [bdi[(8, d)] for d in range(1, 11)]
    ls = fit_arx(sig, np.flatnonzero(ds.excitation["month"].to_numpy() == 7))
    fr, _ = free_run_rmse(rom, sig, val)
    fb, _ = free_run_rmse(rom, bsig, bval)
    fb_ls, _ = free_run_rmse(ls, bsig, bval)
    assert rom.metrics["method"] in ("ls", "oe", "oe-excitation", *HIGHER_ORDER_METHODS)
    np.testing.assert_allclose(fr, rom.metrics["free_run_24h_rmse_K"], rtol=1e-9)
    np.testing.assert_allclose(fb, rom.metrics["free_run_24h_rmse_baseline_run_K"], rtol=1e-9)
    assert fr.max() <= 0.5, fr
    assert np.all(fb <= fb_ls + 1e-12), (fb, fb_ls)
    assert rom.n_a > 1 or np.all(np.abs(rom.a) < 1.0)  # a higher order's lag coefficients may exceed 1
    assert spectral_radius(rom, np.full(5, 0.22)) < 1.0 and spectral_radius(rom, np.full(5, 2.2)) < 1.0


def test_oe_lowers_free_run_error_on_shipped_excitation_days():
    """A short OE fit on a few July excitation days lowers the free-run error of the LS start
    on those days, and on unseen August days too."""
    from torchrl_bldg.data.dataset import BuildingDataset, day_index

    ds = BuildingDataset.default()
    sig = Signals.from_trace(ds.excitation)
    di = day_index(ds.excitation)
    ls = fit_arx(sig, np.flatnonzero(ds.excitation["month"].to_numpy() == 7))
    train = [di[(7, d)] for d in range(1, 32, 3)]
    oe, info = fit_arx_oe([(sig, train)], ls, max_iter=8)
    assert info.cost_final < 0.9 * info.cost_initial
    val = [di[(8, d)] for d in range(1, 11)]
    assert free_run_rmse(oe, sig, val)[0].mean() < free_run_rmse(ls, sig, val)[0].mean()


def test_a_one_term_blend_is_fit_arx_oe_and_weights_move_the_optimum():
    """fit_arx_oe_blend: one term of weight 1 is fit_arx_oe's criterion (same iterates); a blend of
    1-step runs from every row (= the one-step error) and long free runs lands between the two."""
    from torchrl_bldg.building.sysid_oe import OETerm, fit_arx_oe_blend

    true = known_params()
    sig, starts, steps = output_noise_signals(true)
    ls = fit_arx(sig, np.arange(1, len(sig)))
    oe, _ = fit_arx_oe([(sig, starts)], ls, n_steps=steps, max_iter=15)
    one, info = fit_arx_oe_blend([OETerm([(sig, starts)], steps, 1.0)], ls, max_iter=15)
    np.testing.assert_allclose(one.a, oe.a, rtol=1e-12)
    np.testing.assert_allclose(one.b, oe.b, rtol=1e-12, atol=1e-15)
    rows = np.arange(1, len(sig) - 1)
    one_step = OETerm([(sig, rows.tolist())], 1, 1.0)
    free = OETerm([(sig, starts)], steps, 1.0)
    ls_like, _ = fit_arx_oe_blend([one_step], fit_arx(sig, rows), max_iter=30)
    # a free-run fit of 1-step runs from every row is least squares on those rows (measured: 3e-17)
    assert np.abs(ls_like.a - fit_arx(sig, rows).a).max() < 1e-9
    mixed, _ = fit_arx_oe_blend([one_step, free], ls, max_iter=30)
    d = lambda p, q: np.abs(p.a - q.a).max()  # noqa: E731
    assert d(mixed, ls) > 1e-3 and d(mixed, oe) > 1e-3 and d(mixed, ls) < d(oe, ls)
    with pytest.raises(ValueError, match="weights must be > 0"):
        fit_arx_oe_blend([OETerm([(sig, starts)], steps, 0.0)], ls)


def test_window_starts_stay_inside_their_block():
    from torchrl_bldg.building.sysid_oe import window_starts

    assert window_starts(np.arange(10, 30), 8, 5) == [10, 15, 20]  # 20 + 8 - 1 = 27 <= 29; 25 would end at 32
    assert window_starts(np.arange(0, 10), 4, 3) == [3, 6]  # row 0 has no state before it
    assert window_starts(np.arange(5, 8), 4, 1) == []
    with pytest.raises(ValueError, match="contiguous"):
        window_starts(np.array([1, 2, 4]), 2, 1)
