"""The env on a ROM of several lags (n_a, n_b > 1): its state carries the history terms, the
day starts after the baseline run's own last intervals, and a day under the baseline run's
actions is the identification's free run of that day (two independent codings); the TorchRL,
lean, differentiable and Gymnasium faces step the same way; the observation is unchanged; a ROM
ensemble of that order runs each entry on its member."""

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


def _torchrl_day(env, td, policy):
    """A day of ``env.step`` from the reset ``td`` under ``policy``: ``(last td, summed cost (n,))``."""
    cost = torch.zeros(td.shape[0], dtype=torch.float64)
    with torch.no_grad():
        for _ in range(288):
            td["action"] = policy(td["observation"])
            td = env.step(td)["next"]
            cost += td["cost"].reshape(-1)
    return td, cost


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
    td, cost = _torchrl_day(env, env.reset(), policy)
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


def _perturbed(rom, k: int):
    """Member ``k`` of a test ensemble of ``rom``'s order: its a, HVAC gains and offset moved slightly."""
    import dataclasses

    b = rom.b.copy()
    b[:, :, 1] *= 1.0 - 0.05 * (k + 1)
    return dataclasses.replace(rom, a=rom.a * (1.0 - 0.002 * (k + 1)), b=b, offset=rom.offset + 0.02 * (k + 1))


def test_an_ensemble_of_the_same_order_equals_each_member_alone(lagged):
    """A ROM ensemble of a higher order: each entry steps its own member (history terms at 00:00 under
    that member too), so the lean, differentiable and TorchRL runs of a batch equal each member's
    single-ROM run; a sub-batch reset restarts an entry's history under its own member."""
    ds, rom = lagged
    members = [_perturbed(rom, k) for k in range(3)]
    specs = [DAYS[0], DAYS[1], DAYS[0], DAYS[1], DAYS[0]]
    which = [0, 1, 2, -1, 1]
    sim = BuildingSim(len(specs), dataset=ds, rom_ensemble=members, dtype=torch.float64)
    torch.manual_seed(1)
    W = torch.randn(OBS_DIM, C.ACTION_DIM, dtype=torch.float64) * 0.05

    def policy(obs):
        return torch.tanh(obs @ W)

    cases = sim.cases_to_td(specs, rom_member=which)
    lean = sim.evaluate_policy(policy, cases)
    for i, k in enumerate(which):
        one = BuildingSim(1, dataset=ds, rom=rom if k == -1 else members[k], dtype=torch.float64)
        ref = one.evaluate_policy(policy, one.cases_to_td(specs[i : i + 1]))
        for key in ("cost", "discomfort", "energy"):
            np.testing.assert_allclose(lean[key][i].numpy(), ref[key][0].numpy(), rtol=1e-12, err_msg=f"entry {i}")
    assert len({round(float(c), 9) for c in lean["cost"][[0, 2]]}) == 2  # the members really differ
    W.requires_grad_(True)
    diff = sim.evaluate_policy(policy, cases, differentiable=True)
    np.testing.assert_allclose(diff["cost"].detach().numpy(), lean["cost"].numpy(), rtol=1e-12)
    diff["cost"].sum().backward()
    assert torch.isfinite(W.grad).all() and W.grad.abs().sum() > 0
    env = BuildingEnv(len(specs), dataset=ds, rom_ensemble=members, dtype=torch.float64)
    td, cost = _torchrl_day(env, env.reset(cases.clone()), policy)
    np.testing.assert_allclose(cost.numpy(), lean["cost"].numpy(), rtol=1e-9)
    with torch.no_grad():
        mask = torch.tensor([True, False, True, False, False])
        env.reset(td.set("_reset", mask.unsqueeze(-1)))
    ep = env._ep  # the reset entries drew a day and a member (train mode)
    np.testing.assert_array_equal(env._pending[mask].numpy(), ep.pending0[mask].numpy())
    for i in mask.nonzero().squeeze(-1).tolist():
        k = int(ep.rom_member[i])
        one = BuildingSim(1, dataset=ds, rom=rom if k == -1 else members[k], dtype=torch.float64)
        np.testing.assert_allclose(ep.pending0[i], one._core.history_at(ep.row0[i : i + 1])[0], rtol=1e-12, atol=1e-12)
    core = sim._core  # same day, another member: another history
    h1, h2 = (core.history_at(ep.row0[:1], core.rom_stack.gather(torch.tensor([k]))) for k in (1, 2))
    assert not torch.equal(h1, h2)


def test_an_ensemble_of_another_order_is_refused(lagged, first_order_rom):
    ds, _ = lagged
    with pytest.raises(ValueError, match="members must have n_a=[23], n_b=[23]"):
        BuildingSim(2, dataset=ds, rom_ensemble=[first_order_rom, first_order_rom])
