"""ARX ROM: torch vs numpy agreement, dtypes, batching, JSON round trip, validation."""

import numpy as np
import pytest
import torch

from torchrl_bldg.building.rom import ARXModel, ARXParams, arx_step_numpy
from torchrl_bldg.data.dataset import load_rom


def random_inputs(rng, shape):
    return dict(
        T=rng.uniform(20, 28, shape + (5,)),
        m_dot=rng.uniform(0.22, 2.2, shape + (5,)),
        T_da=rng.uniform(10, 16, shape),
        T_out=rng.uniform(22, 35, shape),
        Q_solar=rng.uniform(0, 3, shape + (5,)),
        Q_int=rng.uniform(0, 3, shape + (5,)),
    )


@pytest.mark.parametrize("shape", [(), (7,), (3, 4)])
def test_torch_matches_numpy_shipped_rom(shape):
    params = load_rom()
    rng = np.random.default_rng(0)
    x = random_inputs(rng, shape)
    ref = arx_step_numpy(params, **x)
    m64 = ARXModel(params, dtype=torch.float64)
    out64 = m64(**{k: torch.as_tensor(v) for k, v in x.items()})
    assert out64.shape == shape + (5,)
    np.testing.assert_allclose(out64.numpy(), ref, rtol=0, atol=1e-12)
    m32 = ARXModel(params, dtype=torch.float32)
    out32 = m32(**{k: torch.as_tensor(v, dtype=torch.float32) for k, v in x.items()})
    assert out32.dtype == torch.float32
    np.testing.assert_allclose(out32.numpy(), ref, atol=2e-4)


def test_numpy_step_is_the_documented_equation():
    """One zone by hand: T1' = a T1 + b·[T_out, ṁ(T1-T_da), Qs, Qi, T2..T5] + offset."""
    rng = np.random.default_rng(1)
    a = rng.uniform(0.5, 0.9, (5, 1))
    b = rng.normal(0, 0.05, (5, 1, 8))
    off = rng.normal(0, 0.1, 5)
    p = ARXParams(a, b, off)
    x = random_inputs(rng, ())
    out = arx_step_numpy(p, **x)
    T = x["T"]
    u0 = [x["T_out"], x["m_dot"][0] * (T[0] - x["T_da"]), x["Q_solar"][0], x["Q_int"][0], *T[1:]]
    assert out[0] == pytest.approx(a[0, 0] * T[0] + float(np.dot(b[0, 0], u0)) + off[0], abs=1e-12)
    u4 = [x["T_out"], x["m_dot"][4] * (T[4] - x["T_da"]), x["Q_solar"][4], x["Q_int"][4], *T[:4]]
    assert out[4] == pytest.approx(a[4, 0] * T[4] + float(np.dot(b[4, 0], u4)) + off[4], abs=1e-12)


def test_json_round_trip_exact(tmp_path):
    p = load_rom()
    p.save(tmp_path / "rom.json")
    q = ARXParams.load(tmp_path / "rom.json")
    assert np.array_equal(p.a, q.a) and np.array_equal(p.b, q.b) and np.array_equal(p.offset, q.offset)
    assert q.metrics["free_run_24h_rmse_K"] == p.metrics["free_run_24h_rmse_K"]


def test_bad_parameters_rejected():
    with pytest.raises(ValueError, match="shapes"):
        ARXParams(np.ones((5, 1)), np.ones((5, 1, 7)), np.zeros(5))
    with pytest.raises(ValueError, match="NaN"):
        ARXParams(np.full((5, 1), np.nan), np.ones((5, 1, 8)), np.zeros(5))
    with pytest.raises(ValueError, match="n_a = n_b = 1"):
        ARXParams(np.ones((5, 2)), np.ones((5, 1, 8)), np.zeros(5)).first_order()


def test_shipped_rom_is_stable_and_physical():
    """Zone self-dynamics contract (0 < a < 1), more cooling (Q_hvac) lowers the temperature."""
    p = load_rom().first_order()
    assert np.all((p["a"] > 0) & (p["a"] < 1))
    assert np.all(p["b_hvac"] < 0)
    assert np.all(p["b_out"] > 0)
