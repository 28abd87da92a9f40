"""The ROM of any order with its interval history: against the first-order step and the identification's free run."""

import numpy as np
import pytest

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.rom import RomNumpy
from torchrl_bldg.building.rom_lagged import IntervalHistory, LaggedRom, Stepper
from torchrl_bldg.building.sysid import Signals, fit_arx, simulate
from torchrl_bldg.data.dataset import BuildingDataset, site_dir


def _dataset() -> BuildingDataset:
    return BuildingDataset.load(site_dir())


def _history(sig: Signals, start: int, n: int) -> IntervalHistory:
    """The ``n`` measured intervals before row ``start`` (interval ``r`` starts at ``T[r-1]``)."""
    rows = np.arange(start - n, start)
    return IntervalHistory(
        sig.T[rows - 1],
        np.column_stack([sig.m_dot[rows], sig.T_da[rows]]),
        sig.T_out[rows],
        sig.Q_solar[rows],
        sig.Q_int[rows],
    )


def _drive(sig: Signals, start: int, n: int):
    rows = np.arange(start, start + n)
    return np.column_stack([sig.m_dot[rows], sig.T_da[rows]]), sig.T_out[rows], sig.Q_solar[rows], sig.Q_int[rows]


def test_first_order_rollout_is_rom_numpy(first_order_rom):
    rom = first_order_rom
    sig = Signals.from_trace(_dataset().excitation)
    acts, T_out, Qs, Qi = _drive(sig, 500, 96)
    ref = RomNumpy(rom).rollout(sig.T[499], acts, T_out, Qs, Qi)
    lag = LaggedRom(rom)
    assert lag.lags == 1 and lag.history_terms(None).shape == (0, 5)
    np.testing.assert_allclose(lag.rollout(sig.T[499], acts, T_out, Qs, Qi), ref, rtol=0, atol=1e-12)


@pytest.mark.parametrize("orders", [(2, 1), (2, 2), (3, 3), (1, 3)])
def test_rollout_with_history_is_the_free_run_of_the_identification(orders):
    """Two independent codings of eq. 6–7 of any order: sysid.simulate (lagged inputs) and the
    per-interval contributions with a history."""
    ds = _dataset()
    sig = Signals.from_trace(ds.excitation)
    rows = np.arange(300, 3000)
    params = fit_arx(sig, rows, *orders)
    lag = LaggedRom(params)
    L = max(orders)
    assert lag.lags == L
    start, n = 4000, 288
    ref = simulate(params, sig, start, n)
    acts, T_out, Qs, Qi = _drive(sig, start, n)
    out = lag.rollout(sig.T[start - 1], acts, T_out, Qs, Qi, _history(sig, start, L - 1))
    np.testing.assert_allclose(out[1:], ref, rtol=0, atol=1e-9)
    # a stepper driven one interval at a time is the rollout, and the history moves along with it
    st, past = Stepper(lag, sig.T[start - 1], _history(sig, start, L - 1)), _history(sig, start, L - 1)
    for k in range(5):
        T_next = st.advance(acts[k], T_out[k], Qs[k], Qi[k])
        past = past.then(out[k], acts[k], T_out[k], Qs[k], Qi[k])
        np.testing.assert_allclose(T_next, out[k + 1], rtol=0, atol=1e-12)
    rest = lag.rollout(out[5], acts[5:20], T_out[5:20], Qs[5:20], Qi[5:20], past)
    np.testing.assert_allclose(rest, out[5:21], rtol=0, atol=1e-9)


def test_history_is_checked():
    params = fit_arx(Signals.from_trace(_dataset().excitation), np.arange(300, 3000), 2, 2)
    lag = LaggedRom(params)
    T = np.full(C.N_ZONES, 24.0)
    with pytest.raises(ValueError, match="needs the 1 intervals"):
        lag.history_terms(None)
    with pytest.raises(ValueError, match="takes 1"):
        lag.history_terms(IntervalHistory.steady(2, T, np.ones(6), 30.0, np.zeros(5), np.zeros(5)))
    with pytest.raises(ValueError, match="NaN"):
        IntervalHistory.steady(1, T * np.nan, np.ones(6), 30.0, np.zeros(5), np.zeros(5))
