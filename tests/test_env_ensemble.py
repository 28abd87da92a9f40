"""Per-episode ROM parameters in the batched env (issue "Controllers that hold on the real plant").

An env with a ROM ensemble runs each episode on its case's member (``rom_member``, -1 = the
nominal ROM) in one tensor program per step. Checked here against single-ROM envs whose
``rom`` is that member — lean, differentiable (values and gradients) and TorchRL stepping
(``env.rollout``, sub-batch resets) — plus the member draws of train mode, the member
validation, the env TensorDict key, ``EnvConfig.rom_ensemble`` resolution (list, file,
``"dataset"``) and the Gymnasium face. The ensemble here is first-order (the ``first_order_data``
building; a higher-order ensemble: ``tests/test_env_higher_order.py``). The ensemble step's products differ from the
single-ROM GEMM only in summation order, so results agree to round-off (a whole day's
sums: float64 to 1e-12 relative, ~3e-16 measured; float32 to 1e-4, ~2e-7 measured), not
bit for bit (a GEMM's bits even depend on the batch size).
"""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_bldg.building.rom import ARXParams, save_rom_ensemble
from torchrl_bldg.data.dataset import BuildingDataset
from torchrl_bldg.data.dr import DREvent, EpisodeSpec, sample_dr_batch
from torchrl_bldg.envs import OBS_DIM, ROM_MEMBER_KEY, BuildingEnv, BuildingSim, EnvConfig, FiveZoneGymEnv
from torchrl_bldg.envs.core import get_core

SPECS = [
    EpisodeSpec(8, 3, None),
    EpisodeSpec(8, 3, DREvent(start=150, duration=40, p_limit=35.0)),
    EpisodeSpec(7, 17, DREvent(start=0, duration=30, p_limit=42.0)),
    EpisodeSpec(8, 7, None),
    EpisodeSpec(7, 9, DREvent(start=140, duration=60, p_limit=30.0)),
    EpisodeSpec(8, 5, None),
    EpisodeSpec(7, 22, None),
    EpisodeSpec(8, 9, DREvent(start=170, duration=36, p_limit=45.0)),
]
#: member of each case: every member and the nominal ROM, several twice
MEMBERS = [0, 1, 2, 3, -1, 2, 0, 3]
TOL = {torch.float64: dict(rtol=1e-12, atol=1e-9), torch.float32: dict(rtol=1e-4, atol=1e-3)}


def perturbed(rom: ARXParams, k: int) -> ARXParams:
    """Member ``k``: the ROM with its a, HVAC gain, coupling and offset scaled slightly."""
    b = rom.b.copy()
    b[:, 0, 4:] *= 1.0 + 0.08 * (k + 1)  # zone coupling
    b[:, 0, 1] *= 1.0 - 0.05 * k  # HVAC gain
    return ARXParams(a=rom.a * (1.0 - 0.003 * (k + 1)), b=b, offset=rom.offset + 0.03 * (k + 1), c_p=rom.c_p)


@pytest.fixture(autouse=True)
def one_thread():
    """One intra-op thread: these small batches gain nothing from two, and on shared cores two collapse."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


@pytest.fixture(scope="module")
def ensemble(first_order_rom) -> list[ARXParams]:
    members = [perturbed(first_order_rom, k) for k in range(4)]
    for m in members:  # stable, and different from the nominal ROM
        fo = m.first_order()
        assert np.abs(np.linalg.eigvals(np.diag(fo["a"]) + fo["coupling"])).max() < 1.0
    return members


def make_policy(dtype: torch.dtype, seed: int = 0) -> torch.nn.Module:
    torch.manual_seed(seed)
    net = torch.nn.Sequential(torch.nn.Linear(OBS_DIM, 12), torch.nn.Tanh(), torch.nn.Linear(12, 6), torch.nn.Tanh())
    return net.to(dtype)


def single_sim(first_order_dataset, rom: ARXParams, dtype: torch.dtype) -> BuildingSim:
    return BuildingSim(1, dataset=first_order_dataset, rom=rom, dtype=dtype)


def by_member(ens_out: TensorDict, first_order_dataset, first_order_rom, ensemble, dtype, run) -> None:
    """Each member's cases run on a single-ROM sim of that member give the ensemble's sums."""
    members = torch.tensor(MEMBERS)
    for k in (-1, 0, 1, 2, 3):
        rom = first_order_rom if k == -1 else ensemble[k]
        idx = (members == k).nonzero().squeeze(-1).tolist()
        ref = run(single_sim(first_order_dataset, rom, dtype), [SPECS[i] for i in idx])
        for key in ("cost", "discomfort", "energy", "dr_violation", "peak_power"):
            torch.testing.assert_close(ens_out[key][idx], ref[key], **TOL[dtype], msg=f"member {k}, {key}")


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_lean_rollout_equals_each_member_alone(first_order_dataset, first_order_rom, ensemble, dtype):
    sim = BuildingSim(len(SPECS), dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble, dtype=dtype)
    policy = make_policy(dtype)
    cases = sim.cases_to_td(SPECS, rom_member=MEMBERS)
    assert cases[ROM_MEMBER_KEY].dtype == torch.int64 and cases[ROM_MEMBER_KEY].tolist() == MEMBERS
    with torch.no_grad():
        out = sim.evaluate_policy(policy, cases)
        by_member(out, first_order_dataset, first_order_rom, ensemble, dtype, lambda s, c: s.evaluate_policy(policy, c))
    # the members really differ (same day 08-03 without DR: case 0 on member 0, ...)
    same_case = [sim.evaluate_policy(policy, sim.cases_to_td(SPECS[:1], rom_member=k))["cost"] for k in (-1, 0, 3)]
    assert len({float(c) for c in same_case}) == 3


def test_member_minus_one_equals_the_nominal_env_and_missing_key_means_minus_one(
    first_order_dataset, first_order_rom, ensemble
):
    dt = torch.float64
    ens = BuildingSim(len(SPECS), dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble, dtype=dt)
    nominal = BuildingSim(len(SPECS), dataset=first_order_dataset, rom=first_order_rom, dtype=dt)
    policy = make_policy(dt, seed=1)
    with torch.no_grad():
        ref = nominal.evaluate_policy(policy, SPECS)
        cases = ens.cases_to_td(SPECS)
        assert cases[ROM_MEMBER_KEY].tolist() == [-1] * len(SPECS)
        for c in (cases, cases.exclude(ROM_MEMBER_KEY), SPECS):
            out = ens.evaluate_policy(policy, c)
            for key in ("cost", "energy", "peak_power"):
                torch.testing.assert_close(out[key], ref[key], **TOL[dt])
    assert ens.rom_params is first_order_rom and nominal.rom_params is first_order_rom
    assert ens.rom_member_params(-1) is first_order_rom and ens.rom_member_params(2) is ensemble[2]
    assert ens.rom_ensemble == tuple(ensemble) and nominal.rom_ensemble == ()
    with pytest.raises(IndexError, match="0..3"):
        ens.rom_member_params(4)
    with pytest.raises(IndexError, match="no ROM ensemble"):
        nominal.rom_member_params(0)


def test_differentiable_rollout_values_and_gradients_equal_each_member_alone(
    first_order_dataset, first_order_rom, ensemble
):
    dt = torch.float64
    sim = BuildingSim(len(SPECS), dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble, dtype=dt)
    policy = make_policy(dt, seed=2)
    out = sim.evaluate_policy(policy, sim.cases_to_td(SPECS, rom_member=MEMBERS), differentiable=True)
    grad = torch.autograd.grad(out["cost"].sum(), list(policy.parameters()))
    ref_grad = [torch.zeros_like(g) for g in grad]

    def run(s, c):
        r = s.evaluate_policy(policy, c, differentiable=True)
        for acc, g in zip(ref_grad, torch.autograd.grad(r["cost"].sum(), list(policy.parameters()))):
            acc += g
        return r.detach()

    by_member(out.detach(), first_order_dataset, first_order_rom, ensemble, dt, run)
    for g, r in zip(grad, ref_grad):
        torch.testing.assert_close(g, r, rtol=1e-8, atol=1e-8)
    lean = sim.evaluate_policy(policy, sim.cases_to_td(SPECS, rom_member=MEMBERS))
    torch.testing.assert_close(out["cost"].detach(), lean["cost"], rtol=1e-12, atol=1e-12)


def _policy_td(net):
    def act(td):
        return td.set("action", net(td["observation"]))

    return act


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_torchrl_rollout_equals_each_member_alone(first_order_dataset, first_order_rom, ensemble, dtype):
    net = make_policy(dtype, seed=3)
    env = BuildingEnv(
        len(SPECS),
        mode="eval",
        cases=BuildingSim(
            1, dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble, dtype=dtype
        ).cases_to_td(SPECS, rom_member=MEMBERS),
        dataset=first_order_dataset,
        rom=first_order_rom,
        rom_ensemble=ensemble,
        dtype=dtype,
        physical_pieces=False,
    )
    with torch.no_grad():
        ro = env.rollout(288, _policy_td(net), break_when_any_done=False)
    assert ro[ROM_MEMBER_KEY][:, 0].tolist() == MEMBERS and ro["next", ROM_MEMBER_KEY][:, -1].tolist() == MEMBERS
    assert env.episode_exogenous(4)["rom_member"] == -1 and env.episode_exogenous(2)["rom_member"] == 2
    ens = TensorDict(
        {
            "cost": ro["next", "cost"].sum(1),
            "energy": ro["next", "energy"].sum(1),
            "discomfort": ro["next", "discomfort"].sum(1),
            "dr_violation": ro["next", "dr_violation"].sum(1),
            "peak_power": ro["next", "power"].max(1).values,
        },
        [len(SPECS)],
    )

    def run(sim, specs):  # the single-ROM TorchRL env of the member on these cases
        e = BuildingEnv(len(specs), mode="eval", cases=specs, config=sim.config, physical_pieces=False)
        r = e.rollout(288, _policy_td(net), break_when_any_done=False)
        nxt = r["next"]
        return {
            "cost": nxt["cost"].sum(1),
            "energy": nxt["energy"].sum(1),
            "discomfort": nxt["discomfort"].sum(1),
            "dr_violation": nxt["dr_violation"].sum(1),
            "peak_power": nxt["power"].max(1).values,
        }

    with torch.no_grad():
        by_member(ens, first_order_dataset, first_order_rom, ensemble, dtype, run)
        lean = env.evaluate_policy(net)
    torch.testing.assert_close(lean["cost"], ens["cost"], **TOL[dtype])


def test_sub_batch_reset_switches_the_members_of_the_reset_entries(first_order_dataset, first_order_rom, ensemble):
    """Entries 0 and 2 are pinned to new cases (new members) after 10 steps; their 278 steps
    equal a fresh single-ROM env of the new member; entries 1 and 3 continue unchanged."""
    dt = torch.float64
    net = make_policy(dt, seed=4)
    env = BuildingEnv(4, dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble, dtype=dt, seed=1)
    first = env.cases_to_td(SPECS[:4], rom_member=[0, 1, 2, 3])
    td = env.reset(first.clone())  # (reset updates its input in place)
    with torch.no_grad():
        td = env.rollout(10, _policy_td(net), auto_reset=False, tensordict=td)[:, -1]["next"]
    new = first.clone()
    mask = torch.tensor([True, False, True, False])
    new[mask] = env.cases_to_td([SPECS[5], SPECS[6]], rom_member=[3, -1])
    td = env.reset(td.clone().update(new).set("_reset", mask.unsqueeze(-1)))
    assert td[ROM_MEMBER_KEY].tolist() == [3, 1, -1, 3] and td["step_of_day"].tolist() == [0, 10, 0, 10]
    with torch.no_grad():
        ro = env.rollout(278, _policy_td(net), auto_reset=False, tensordict=td)
    assert ro["next", ROM_MEMBER_KEY][:, -1].tolist() == [3, 1, -1, 3]
    cost = ro["next", "cost"].sum(1)
    for i, (spec, rom) in {0: (SPECS[5], ensemble[3]), 2: (SPECS[6], first_order_rom)}.items():
        single = BuildingEnv(1, mode="eval", cases=[spec], dataset=first_order_dataset, rom=rom, dtype=dt)
        with torch.no_grad():
            ref = single.rollout(278, _policy_td(net), break_when_any_done=False)["next", "cost"].sum()
        torch.testing.assert_close(cost[i], ref, **TOL[dt])
    # entry 1 went on: its steps 10 … 287 equal those of a single-ROM day of its member
    with torch.no_grad():
        ref_env = BuildingEnv(1, mode="eval", cases=[SPECS[1]], dataset=first_order_dataset, rom=ensemble[1], dtype=dt)
        ref = ref_env.rollout(288, _policy_td(net), break_when_any_done=False)["next", "cost"][0, 10:].sum()
    torch.testing.assert_close(cost[1], ref, **TOL[dt])


def test_train_draws_are_reproducible_cover_the_members_and_leave_single_rom_draws_unchanged(
    first_order_dataset, first_order_rom, ensemble
):
    kw = dict(dataset=first_order_dataset, rom=first_order_rom, init_noise_std=0.2)
    a = BuildingSim(8, rom_ensemble=ensemble, seed=11, **kw).sample_cases(400)
    b = BuildingSim(8, rom_ensemble=ensemble, seed=11, **kw).sample_cases(400)
    c = BuildingSim(8, rom_ensemble=ensemble, seed=12, **kw).sample_cases(400)
    assert torch.equal(a[ROM_MEMBER_KEY], b[ROM_MEMBER_KEY]) and not torch.equal(a[ROM_MEMBER_KEY], c[ROM_MEMBER_KEY])
    assert a[ROM_MEMBER_KEY].dtype == torch.int64
    counts = torch.bincount(a[ROM_MEMBER_KEY], minlength=4)
    assert counts.shape == (4,) and bool((counts > 60).all()), counts  # uniform over 0..3 (100 expected each)
    # the member is drawn last: day, event and noise equal a single-ROM env's with the same seed
    single = BuildingSim(8, seed=11, **kw)
    s = single.sample_cases(400)
    for key in ("day_row", "dr_start", "dr_duration", "dr_limit", "T_init"):
        assert torch.equal(a[key], s[key]), key
    assert s[ROM_MEMBER_KEY].tolist() == [-1] * 400
    # ... and without an ensemble nothing more is drawn from the generator (no noise: days, then events)
    g = torch.Generator().manual_seed(5)
    torch.randint(0, len(single._core.train_rows), (6,), generator=g)
    sample_dr_batch(g, 6)
    fresh = BuildingSim(8, seed=5, dataset=first_order_dataset, rom=first_order_rom)
    fresh.sample_cases(6)
    assert torch.equal(fresh.generator.get_state(), g.get_state())


def test_train_mode_resets_and_default_runs_draw_members(first_order_dataset, first_order_rom, ensemble):
    env = BuildingEnv(64, dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble, seed=3)
    td = env.reset()
    drawn = td[ROM_MEMBER_KEY]
    assert set(drawn.tolist()) == {0, 1, 2, 3}
    assert torch.equal(env._ep.rom["a"], env._core.rom_stack.a[drawn + 1])
    td = env.rollout(3, auto_reset=False, tensordict=td)
    assert torch.equal(td["next", ROM_MEMBER_KEY][:, -1], drawn)
    again = BuildingEnv(64, dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble, seed=3).reset()
    assert torch.equal(again[ROM_MEMBER_KEY], drawn)
    nominal = BuildingEnv(4, dataset=first_order_dataset, rom=first_order_rom)
    assert nominal.reset()[ROM_MEMBER_KEY].tolist() == [-1] * 4 and nominal._ep.rom is None
    assert nominal.observation_spec[ROM_MEMBER_KEY].dtype == torch.int64
    check_env_specs(env)
    check_env_specs(BuildingEnv(4, mode="eval", cases=SPECS[:4], config=env.config))


def test_member_values_are_checked(first_order_dataset, first_order_rom, ensemble):
    ens = BuildingSim(2, dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble)
    nominal = BuildingSim(2, dataset=first_order_dataset, rom=first_order_rom)
    with pytest.raises(ValueError, match=r"\[4\] are not members.*members 0..3"):
        ens.cases_to_td(SPECS[:2], rom_member=[0, 4])
    with pytest.raises(ValueError, match="no ROM ensemble"):
        nominal.cases_to_td(SPECS[:2], rom_member=0)
    cases = nominal.cases_to_td(SPECS[:2])
    with pytest.raises(ValueError, match="integer tensor"):
        ens.evaluate_policy(lambda o: torch.zeros(2, 6), cases.set(ROM_MEMBER_KEY, torch.tensor([0.0, 1.0])))
    with pytest.raises(ValueError, match=r"\[-2\] are not members"):
        BuildingEnv(2, mode="eval", cases=cases.set(ROM_MEMBER_KEY, torch.tensor([-2, 0])), config=ens.config)


def test_config_rom_ensemble_list_file_and_dataset(first_order_dataset, first_order_rom, ensemble, tmp_path):
    folder = tmp_path / "site"
    shutil.copytree(first_order_dataset.folder, folder)
    (folder / "rom_ensemble.json").unlink(missing_ok=True)  # the shipped folder has one
    ds = BuildingDataset.load(folder)
    with pytest.raises(FileNotFoundError) as err:
        BuildingSim(2, dataset=ds, rom_ensemble="dataset")
    msg = str(err.value)
    assert str(folder / "rom_ensemble.json") in msg
    assert f"python -m torchrl_bldg.generation.generate --fit-only --ensemble 16 --out {folder}" in msg
    save_rom_ensemble(ensemble, folder / "rom_ensemble.json", meta={"fit": "test"})
    by_name = BuildingSim(2, dataset=ds, rom_ensemble="dataset")
    by_path = BuildingSim(2, config=EnvConfig(dataset=ds, rom_ensemble=folder / "rom_ensemble.json"))
    assert len(by_name.rom_ensemble) == 4 and by_name.rom_ensemble_meta == {"fit": "test"}
    assert by_name._core is by_path._core  # one file read once: one shared core
    for k in range(4):
        assert np.array_equal(by_name.rom_member_params(k).b, ensemble[k].b)
    policy = make_policy(torch.float32)
    cases = by_name.cases_to_td(SPECS[:4], rom_member=[0, 1, 2, 3])
    listed = BuildingSim(2, dataset=ds, rom_ensemble=ensemble)
    with torch.no_grad():
        assert torch.equal(
            by_name.evaluate_policy(policy, cases)["cost"], listed.evaluate_policy(policy, cases)["cost"]
        )
    cfg = EnvConfig(dataset=ds, rom_ensemble=list(ensemble))
    assert isinstance(cfg.rom_ensemble, tuple) and get_core(cfg) is get_core(
        EnvConfig(dataset=ds, rom_ensemble=ensemble)
    )
    with pytest.raises(ValueError, match="empty"):
        EnvConfig(rom_ensemble=[])
    with pytest.raises(TypeError, match="sequence of ARXParams"):
        EnvConfig(rom_ensemble=first_order_rom)
    with pytest.raises(TypeError, match="member 1"):
        EnvConfig(rom_ensemble=[first_order_rom, "rom.json"])
    higher = ARXParams(a=np.zeros((5, 2)), b=np.zeros((5, 1, 8)), offset=np.zeros(5))
    with pytest.raises(ValueError, match="member 1 has order n_a=2, n_b=1; members must have n_a=1, n_b=1"):
        EnvConfig(rom_ensemble=[first_order_rom, higher])  # one order per ensemble
    with pytest.raises(ValueError, match="member 0 has order n_a=2, n_b=1; members must have n_a=1, n_b=1"):
        BuildingSim(2, dataset=ds, rom_ensemble=[higher])  # ... the nominal ROM's
    with pytest.raises(ValueError, match="pass either config"):
        BuildingSim(2, config=cfg, rom_ensemble=ensemble)
    (folder / "rom_ensemble.json").write_text((folder / "rom_ensemble.json").read_text()[:-200])
    with pytest.raises(ValueError, match=f"ROM ensemble file {folder / 'rom_ensemble.json'}: not valid JSON"):
        BuildingSim(2, dataset=ds, rom_ensemble="dataset")


def test_gym_face_with_an_ensemble(first_order_dataset, first_order_rom, ensemble):
    cfg = EnvConfig(dataset=first_order_dataset, rom=first_order_rom, rom_ensemble=ensemble)
    env = FiveZoneGymEnv(mode="eval", cases=SPECS[:1], config=cfg)
    _, info = env.reset(seed=0)
    assert info["rom_member"] == -1
    _, info = env.reset(options={"case_index": 0, "rom_member": 2})
    assert info["rom_member"] == 2 and env.episode_exogenous()["rom_member"] == 2
    train = FiveZoneGymEnv(config=cfg)
    drawn = {train.reset(seed=s)[1]["rom_member"] for s in range(40)}
    assert drawn == {0, 1, 2, 3}
