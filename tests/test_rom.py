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


def test_rom_numpy_is_the_numpy_step_and_matches_torch(building_rom):
    """The one numpy ROM step (RomNumpy) — batched, rollout, Jacobian — against ARXModel."""
    from torchrl_bldg.building.rom import RomNumpy

    rom = RomNumpy(building_rom)
    rng = np.random.default_rng(5)
    x = random_inputs(rng, (4, 3))
    ref = ARXModel(building_rom, dtype=torch.float64)(**{k: torch.as_tensor(v) for k, v in x.items()}).numpy()
    np.testing.assert_allclose(rom.step(**x), ref, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(arx_step_numpy(building_rom, **x), rom.step(**x))
    # rollout = repeated steps
    n = 20
    seq = random_inputs(rng, (n,))
    acts = np.concatenate([seq["m_dot"], seq["T_da"][:, None]], axis=1)
    states = rom.rollout(seq["T"][0], acts, seq["T_out"], seq["Q_solar"], seq["Q_int"])
    T = seq["T"][0]
    for k in range(n):
        T = ARXModel(building_rom, dtype=torch.float64)(
            *(
                torch.as_tensor(v)
                for v in (T, acts[k, :5], acts[k, 5], seq["T_out"][k], seq["Q_solar"][k], seq["Q_int"][k])
            )
        ).numpy()
        np.testing.assert_allclose(states[k + 1], T, atol=1e-11)
    # analytic Jacobian vs autograd of the torch model
    T0 = torch.as_tensor(x["T"][0, 0]).requires_grad_()
    m0 = torch.as_tensor(x["m_dot"][0, 0]).requires_grad_()
    d0 = torch.as_tensor(x["T_da"][0, 0]).requires_grad_()
    args = [torch.as_tensor(x[k][0, 0]) for k in ("T_out", "Q_solar", "Q_int")]
    f = lambda T_, m_, d_: ARXModel(building_rom, dtype=torch.float64)(T_, m_, d_, *args)  # noqa: E731
    J = torch.autograd.functional.jacobian(f, (T0, m0, d0))
    dT, dm, dda = rom.jacobian(x["T"][0, 0], x["m_dot"][0, 0], x["T_da"][0, 0])
    np.testing.assert_allclose(dT, J[0].numpy(), atol=1e-12)
    np.testing.assert_allclose(dm, J[1].numpy(), atol=1e-12)
    np.testing.assert_allclose(dda, J[2].numpy(), atol=1e-12)
