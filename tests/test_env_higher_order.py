"""The env on a ROM of several lags (n_a, n_b > 1): its state carries the history terms, the
day starts after the baseline run's own last intervals, and a day under the baseline run's
actions is the identification's free run of that day (two independent codings); the TorchRL,
lean, differentiable and Gymnasium faces step the same way; the observation is unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_bldg.building import constants as C
from torchrl_bldg.building.actions import to_normalized
from torchrl_bldg.building.sysid import Signals, fit_arx, simulate
from torchrl_bldg.data.dataset import BuildingDataset
from torchrl_bldg.data.dr import EpisodeSpec
from torchrl_bldg.envs import BuildingEnv, BuildingSim
from torchrl_bldg.envs.gym_env import FiveZoneGymEnv
from torchrl_bldg.envs.layout import OBS_DIM
from torchrl_bldg.generation.fitting import day_rows, train_days
from torchrl_bldg.generation.refine import write_with_rom

DAYS = [EpisodeSpec(8, 2, None), EpisodeSpec(8, 5, None)]


@pytest.fixture(scope="module", params=[(2, 2), (3, 3)], ids=["2,2", "3,3"])
def lagged(request, building_data, tmp_path_factory):
    """``(dataset folder with a higher-order rom.json, the ROM)``."""
    ds = building_data[0]
    rows = np.concatenate([np.arange(r, r + 288) for r in day_rows(ds.excitation, train_days(ds.excitation))])
    rom = fit_arx(Signals.from_trace(ds.excitation), rows[rows >= 3], *request.param)
    folder = write_with_rom(ds, rom, tmp_path_factory.mktemp("lagged") / "data")
    return BuildingDataset.load(folder), rom


def _baseline_actions(ds, spec) -> torch.Tensor:
    """The rule-based baseline run's actions of the day, normalized ``(288, 6)``."""
    sig = Signals.from_trace(ds.baseline)
    r0 = ds.baseline.index[(ds.baseline["month"] == spec.month) & (ds.baseline["day"] == spec.day)][0]
    a = np.column_stack([sig.m_dot[r0 : r0 + 288], sig.T_da[r0 : r0 + 288]])
    return to_normalized(torch.as_tensor(a, dtype=torch.float64)), int(r0)


def test_a_day_under_the_baseline_actions_is_the_identification_free_run(lagged):
    ds, rom = lagged
    env = BuildingEnv(len(DAYS), mode="eval", cases=DAYS, dataset=ds, dtype=torch.float64)
    td = env.reset()
    assert td["observation"].shape == (len(DAYS), OBS_DIM)
    acts = [_baseline_actions(ds, s) for s in DAYS]
    sig = Signals.from_trace(ds.baseline)
    refs = [simulate(rom, sig, r0, 288) for _, r0 in acts]  # from the measured history before 00:00
    T = []
    for t in range(288):
        td["action"] = torch.stack([a[t] for a, _ in acts]).clamp(-1.0, 1.0)
        td = env.step(td)["next"]
        T.append(td["T_zone"].clone())
    T = torch.stack(T, 1).numpy()
    for i, ref in enumerate(refs):
        np.testing.assert_allclose(T[i], ref, rtol=0, atol=1e-8)  # (the baseline's actions lie in the bounds)


def test_lean_differentiable_and_gymnasium_faces_agree(lagged):
    ds, rom = lagged
    sim = BuildingSim(len(DAYS), mode="eval", cases=DAYS, dataset=ds, dtype=torch.float64)
    torch.manual_seed(0)
    W = torch.randn(OBS_DIM, C.ACTION_DIM, dtype=torch.float64) * 0.05

    def policy(obs):
        return torch.tanh(obs @ W)

    lean = sim.evaluate_policy(policy)
    W.requires_grad_(True)
    diff = sim.evaluate_policy(policy, differentiable=True)
    np.testing.assert_allclose(diff["cost"].detach().numpy(), lean["cost"].numpy(), rtol=1e-12)
    diff["cost"].sum().backward()
    assert W.grad is not None and torch.isfinite(W.grad).all() and W.grad.abs().sum() > 0
    env = BuildingEnv(len(DAYS), mode="eval", cases=DAYS, dataset=ds, dtype=torch.float64)
    td, cost = env.reset(), torch.zeros(len(DAYS), dtype=torch.float64)
    with torch.no_grad():
        for _ in range(288):
            td["action"] = policy(td["observation"])
            td = env.step(td)["next"]
            cost += td["cost"].reshape(-1)
    np.testing.assert_allclose(cost.numpy(), lean["cost"].numpy(), rtol=1e-9)
    # a sub-batch reset restarts the history terms of its entries only
    td = env.reset()
    for _ in range(5):
        td["action"] = policy(td["observation"]).detach()
        td = env.step(td)["next"]
    mask = torch.tensor([True, False])
    env.reset(td.set("_reset", mask.unsqueeze(-1)))
    np.testing.assert_array_equal(env._pending[0].numpy(), env._ep.pending0[0].numpy())
    assert not torch.equal(env._pending[1], env._ep.pending0[1])
    gym_env = FiveZoneGymEnv(mode="eval", cases=DAYS[:1], dataset=ds, dtype=torch.float64)
    obs, _ = gym_env.reset(seed=0)
    total = 0.0
    with torch.no_grad():
        for _ in range(288):
            obs, _, _, _, info = gym_env.step(policy(torch.as_tensor(obs, dtype=torch.float64)[None])[0].numpy())
            total += info["cost"]
    assert total == pytest.approx(float(lean["cost"][0]), rel=1e-6)


def test_a_higher_order_rom_refuses_an_ensemble(lagged, building_data):
    from torchrl_bldg.data.dataset import site_dir

    ds, _ = lagged
    with pytest.raises(ValueError, match="ensembles are first-order"):
        BuildingSim(2, dataset=ds, rom_ensemble=site_dir() / "rom_ensemble.json")


def test_re_identification_refuses_a_higher_order_rom(lagged):
    from torchrl_bldg.generation.refine import refit_rom

    ds, rom = lagged
    with pytest.raises(ValueError, match="refits the first-order ROM"):
        refit_rom(ds, [], init=rom, provenance={})
