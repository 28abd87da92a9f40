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


def test_free_run_uses_predictions_not_measurements():
    """A wrong model must show a free-run error larger than its one-step error."""
    true = known_params()
    sig = simulated_signals(true)
    wrong = ARXParams(true.a * 1.05, true.b, true.offset)
    one = one_step_rmse(wrong, sig, np.arange(100, 388)).mean()
    free, _ = free_run_rmse(wrong, sig, [100])
    assert free.mean() > 2 * one
