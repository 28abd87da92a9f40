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
