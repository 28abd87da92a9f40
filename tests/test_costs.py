"""Power, energy, discomfort, DR violation and stage cost against hand-computed values."""

import pytest
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.costs import comfort_band, discomfort, dr_violation, energy, hvac_power, stage_cost


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_power_hand_computed(dtype):
    m = torch.tensor([1.0, 0.5, 0.5, 1.0, 2.0], dtype=dtype)  # Σṁ = 5
    # a (T_out - T_da) Σṁ + b Σṁ³ + c = 1·(30-12)·5 + 0.0076·125 + 4.8865 = 90 + 0.95 + 4.8865
    p = hvac_power(m, torch.tensor(12.0, dtype=dtype), torch.tensor(30.0, dtype=dtype))
    assert p.item() == pytest.approx(95.8365, rel=1e-6)
    assert p.dtype == dtype
    assert energy(p).item() == pytest.approx(95.8365 / 12.0, rel=1e-6)


def test_power_batched_shapes():
    m = torch.full((4, 3, 5), 0.4)
    p = hvac_power(m, torch.full((4, 3), 13.0), torch.full((4, 3), 25.0))
    assert p.shape == (4, 3)
    assert torch.allclose(p, torch.full((4, 3), 12 * 2.0 + 0.0076 * 8 + 4.8865))


def test_discomfort_band_edges_and_linear_quadratic_switch():
    lo, hi = torch.tensor(23.0), torch.tensor(25.0)
    T = torch.tensor([23.0, 25.0, 24.0, 25.5, 26.0, 27.0, 22.5, 22.0, 20.0])
    expect = torch.tensor([0.0, 0.0, 0.0, 0.5, 1.0, 4.0, 0.5, 1.0, 9.0])
    assert torch.allclose(discomfort(T, lo, hi), expect)
    # just below 1 K the linear branch dominates (δ > δ²), just above the quadratic one
    d = discomfort(torch.tensor([25.9, 26.1]), lo, hi)
    assert d[0].item() == pytest.approx(0.9, abs=1e-5)
    assert d[1].item() == pytest.approx(1.21, abs=1e-5)


def test_dr_violation_threshold():
    P = torch.tensor([40.0, 50.0, 53.0, 80.0])
    Pbar = torch.tensor([50.0, 50.0, 50.0, 80.0])
    assert torch.allclose(dr_violation(P, Pbar), torch.tensor([0.0, 0.0, 9.0, 0.0]))


def test_stage_cost_weights():
    w = torch.tensor([[0.7, 0.2, 0.1], [0.5, 0.0, 0.5]])
    c = stage_cost(w, torch.tensor([2.0, 2.0]), torch.tensor([5.0, 5.0]), torch.tensor([10.0, 10.0]))
    assert torch.allclose(c, torch.tensor([0.7 * 2 + 0.2 * 5 + 0.1 * 10, 0.5 * 2 + 0.5 * 10]))


def test_comfort_band_schedule():
    hours = torch.tensor([6.9167, 7.0, 12.0, 18.9167, 19.0, 12.0])
    weekday = torch.tensor([True, True, True, True, True, False])
    lo, hi = comfort_band(hours, weekday)
    assert lo.tolist() == [22.0, 23.0, 23.0, 23.0, 22.0, 22.0]
    assert hi.tolist() == [28.0, 25.0, 25.0, 25.0, 28.0, 28.0]
    assert C.COMFORT_OCCUPIED == (23.0, 25.0)


# ---------------------------------------------------------------- numpy twins (one cost module)
def test_numpy_costs_match_torch_on_random_inputs():
    """Every ``*_np`` function of building.costs equals its torch version (float64) to 1e-9
    on random inputs that hit both discomfort branches, both band sides and DR excess."""
    import numpy as np

    from torchrl_bldg.building.costs import (
        comfort_band_np,
        cost_terms_np,
        discomfort_np,
        dr_violation_np,
        energy_np,
        hvac_power_np,
        stage_cost_np,
        stage_costs_np,
    )

    rng = np.random.default_rng(3)
    n = 500
    m = rng.uniform(0.22, 3.2, (n, 5))
    da = rng.uniform(10, 16, n)
    Tout = rng.uniform(-10, 40, n)
    T = rng.uniform(18, 31, (n, 5))
    hour = rng.uniform(0, 24, n)
    wd = rng.random(n) < 0.7
    pbar = rng.uniform(30, 80, n)
    w = rng.dirichlet(np.ones(3), n)
    t = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    tol = dict(rtol=1e-9, atol=1e-9)
    P_t = hvac_power(t(m), t(da), t(Tout))
    np.testing.assert_allclose(hvac_power_np(m, da, Tout), P_t.numpy(), **tol)
    np.testing.assert_allclose(energy_np(P_t.numpy()), energy(P_t).numpy(), **tol)
    lo_t, hi_t = comfort_band(t(hour), torch.as_tensor(wd))
    lo, hi = comfort_band_np(hour, wd)
    np.testing.assert_array_equal(lo, lo_t.numpy())
    np.testing.assert_array_equal(hi, hi_t.numpy())
    D_t = discomfort(t(T), lo_t[:, None], hi_t[:, None])
    D = discomfort_np(T, lo[:, None], hi[:, None])
    np.testing.assert_allclose(D, D_t.numpy(), **tol)
    assert (D > 1).any() and ((D > 0) & (D < 1)).any() and (D == 0).any()  # all branches
    V_t = dr_violation(P_t, t(pbar))
    np.testing.assert_allclose(dr_violation_np(P_t.numpy(), pbar), V_t.numpy(), **tol)
    assert (V_t > 0).any() and (V_t == 0).any()
    cost_t = stage_cost(t(w), D_t.sum(-1), energy(P_t), V_t)
    np.testing.assert_allclose(stage_cost_np(w, D.sum(-1), energy_np(P_t.numpy()), V_t.numpy()), cost_t.numpy(), **tol)
    # the trajectory helpers compose the same pieces
    a = np.concatenate([m, da[:, None]], axis=1)
    terms = cost_terms_np(T, a, Tout, lo, hi, w, pbar)
    for k, ref in (
        ("power", P_t),
        ("energy", energy(P_t)),
        ("discomfort", D_t.sum(-1)),
        ("dr_violation", V_t),
        ("cost", cost_t),
    ):
        np.testing.assert_allclose(terms[k], ref.numpy(), err_msg=k, **tol)
    np.testing.assert_allclose(stage_costs_np(T, a, Tout, lo, hi, w, pbar), cost_t.numpy(), **tol)
    # batched leading dims
    assert stage_costs_np(
        T.reshape(5, 100, 5),
        a.reshape(5, 100, 6),
        Tout.reshape(5, 100),
        lo.reshape(5, 100),
        hi.reshape(5, 100),
        w.reshape(5, 100, 3),
        pbar.reshape(5, 100),
    ).shape == (5, 100)
