"""EnvConfig, ROM resolution, input errors, the observation writer, the sim / TorchRL-face split,
the DR keys of the env's TensorDicts, cheap Gymnasium registration.

Issue 11 items 2 (no silent ROM fallback, invalid rom.json names its path), 10 (clear
action errors) and 12 (``import torchrl_bldg`` registers the id without torch); issue 8
part 4 (EnvConfig, StepTerms, the observation layout named once); one env, one controller
adapter (BuildingSim holds the simulation, BuildingEnv only adds the TorchRL face; int
batch sizes, floating-point actions; the DR event in every env TensorDict).
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import textwrap

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import EnvBase

from torchrl_bldg.building import constants as C
from torchrl_bldg.data.dataset import BuildingDataset
from torchrl_bldg.data.dr import DREvent, EpisodeSpec
from torchrl_bldg.envs import (
    DR_KEYS,
    OBS_DIM,
    OBS_SLICES,
    BuildingEnv,
    BuildingSim,
    EnvConfig,
    FiveZoneGymEnv,
    StepTerms,
    episode_specs,
    normalize_observation,
)

CASES = [EpisodeSpec(8, 3, None), EpisodeSpec(8, 3, DREvent(start=150, duration=40, p_limit=35.0))]


@pytest.fixture(scope="module")
def synthetic_folder(building_dataset):
    """The test building's dataset folder (shipped or synthetic), with its rom.json."""
    assert building_dataset.folder is not None and (building_dataset.folder / "rom.json").is_file()
    return building_dataset.folder


# ----------------------------------------------------------------------------- ROM resolution
def test_dataset_folder_without_rom_fails_with_the_fit_command(synthetic_folder, tmp_path):
    folder = tmp_path / "no_rom"
    shutil.copytree(synthetic_folder, folder)
    (folder / "rom.json").unlink()
    ds = BuildingDataset.load(folder)
    with pytest.raises(FileNotFoundError, match="python -m torchrl_bldg.generation.generate") as err:
        BuildingEnv(2, dataset=ds)
    assert str(folder / "rom.json") in str(err.value)
    with pytest.raises(FileNotFoundError, match="rom.json"):
        FiveZoneGymEnv(dataset=ds)
    # an explicit ROM is fine
    from torchrl_bldg.generation.synthetic import synthetic_rom

    assert BuildingEnv(2, dataset=ds, rom=synthetic_rom()).rom_params is not None


@pytest.mark.parametrize("damage", ["truncated", "not_a_rom"])
def test_invalid_rom_json_names_the_path(synthetic_folder, tmp_path, damage):
    folder = tmp_path / damage
    shutil.copytree(synthetic_folder, folder)
    path = folder / "rom.json"
    text = path.read_text()
    path.write_text(text[: len(text) // 2] if damage == "truncated" else json.dumps({"hello": 1}))
    ds = BuildingDataset.load(folder)
    with pytest.raises(ValueError, match="ROM file") as err:
        BuildingEnv(2, dataset=ds)
    assert str(path) in str(err.value)
    assert not isinstance(err.value, json.JSONDecodeError)


def test_the_dataset_folder_rom_is_used(synthetic_folder, tmp_path):
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.generation.synthetic import synthetic_rom

    folder = tmp_path / "own_rom"
    shutil.copytree(synthetic_folder, folder)
    synthetic_rom().save(folder / "rom.json")  # a ROM that differs from whatever ships
    env = BuildingEnv(2, dataset=BuildingDataset.load(folder))
    np.testing.assert_array_equal(
        env.rom_params.first_order()["a"], ARXParams.load(folder / "rom.json").first_order()["a"]
    )


# ----------------------------------------------------------------------------- EnvConfig
def test_env_config_equals_keyword_arguments(building_data):
    ds, rom = building_data
    cfg = EnvConfig(dataset=ds, rom=rom, dtype=torch.float64, occupied_hours=(8.0, 18.0))
    a = BuildingEnv(len(CASES), mode="eval", cases=CASES, config=cfg)
    b = BuildingEnv(
        len(CASES), mode="eval", cases=CASES, dataset=ds, rom=rom, dtype=torch.float64, occupied_hours=(8.0, 18.0)
    )
    assert a._core is b._core  # equal configs share one cached core
    assert a.config == b.config and a.dtype == torch.float64 and a.occupied_hours == (8.0, 18.0)
    pol = lambda obs: torch.tanh(obs[:, :6])  # noqa: E731
    torch.testing.assert_close(a.evaluate_policy(pol)["cost"], b.evaluate_policy(pol)["cost"], rtol=0, atol=0)
    g = FiveZoneGymEnv(mode="eval", cases=CASES, config=EnvConfig(dataset=ds, rom=rom))
    assert g._core is BuildingEnv(1, dataset=ds, rom=rom)._core
    with pytest.raises(ValueError, match="not both"):
        BuildingEnv(2, config=cfg, dtype=torch.float32)
    with pytest.raises(ValueError, match="not both"):
        FiveZoneGymEnv(config=cfg, rom=rom)


@pytest.mark.parametrize(
    "kw, match",
    [
        ({"dtype": torch.float16}, "dtype"),
        ({"train_months": ()}, "train_months"),
        ({"train_months": (13,)}, "train_months"),
        ({"occupied_hours": (19.0, 7.0)}, "occupied_hours"),
    ],
)
def test_env_config_validates(kw, match):
    with pytest.raises(ValueError, match=match):
        EnvConfig(**kw)


# ----------------------------------------------------------------------------- action errors
def test_native_step_without_action_key_says_what_is_expected(make_env):
    env = make_env(3)
    td = env.reset()
    with pytest.raises(KeyError, match=r'"action".*\(…, 6\)'):
        env.step(td.select("observation"))
    td["action"] = torch.zeros(3, 5)
    with pytest.raises(ValueError, match=r'"action".*\(…, 6\).*got \(3, 5\)'):
        env.step(td)


@pytest.mark.parametrize("bad", [None, 0.5, np.zeros(5), np.zeros((2, 6)), "abcdef"])
def test_gym_step_rejects_malformed_actions(building_data, bad):
    ds, rom = building_data
    env = FiveZoneGymEnv(dataset=ds, rom=rom)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(6,\)"):
        env.step(bad)
    env.step(np.zeros(6, np.float32))  # still usable afterwards


@pytest.mark.parametrize("bad", [2.5, 2.0, True, False, "2", None, torch.tensor(2), np.float64(2.0)])
@pytest.mark.parametrize("cls", [BuildingEnv, BuildingSim])
def test_batch_size_must_be_an_int(building_data, cls, bad):
    ds, rom = building_data
    with pytest.raises(ValueError, match=r"batch_size must be an int") as err:
        cls(bad, dataset=ds, rom=rom)
    assert "\n" not in str(err.value) and type(bad).__name__ in str(err.value)
    assert str(err.value).startswith(cls.__name__)
    with pytest.raises(ValueError, match=">= 1"):
        cls(0, dataset=ds, rom=rom)
    assert cls(np.int64(2), dataset=ds, rom=rom).batch_size == torch.Size([2])  # a numpy integer is an int


@pytest.mark.parametrize("dtype", [torch.bool, torch.int64, torch.int32, torch.uint8])
def test_bool_and_integer_actions_are_refused_naming_the_dtype(make_env, dtype):
    env = make_env(2, mode="eval", cases=CASES)
    td = env.reset()
    td["action"] = torch.zeros(2, 6, dtype=dtype)
    with pytest.raises(ValueError, match=rf"floating-point.*got dtype {dtype}"):
        env.step(td)
    td["action"] = torch.zeros(2, 6, dtype=torch.float64)  # floating point: any float dtype is fine
    assert env.step(td)["next", "step_of_day"].tolist() == [1, 1]
    # the whole-day rollouts refuse such a policy the same way (lean, unchecked, differentiable)
    pol = lambda obs: torch.zeros(obs.shape[0], 6, dtype=dtype)  # noqa: E731
    for kw in ({}, {"check_finite": False}, {"differentiable": True}):
        with pytest.raises(
            ValueError, match=rf"evaluate_policy: the policy's action must be a floating-point.*got dtype {dtype}"
        ):
            env.evaluate_policy(pol, **kw)
        with pytest.raises(ValueError, match=rf"got dtype {dtype}"):
            env.sim.evaluate_policy(pol, **kw)


# ----------------------------------------------------------------------------- the sim and the TorchRL face
def test_sim_gives_the_env_evaluate_policy_sums(building_data):
    """BuildingSim is the simulation without EnvBase; BuildingEnv holds one and gives the same sums."""
    ds, rom = building_data
    kw = {"dataset": ds, "rom": rom, "dtype": torch.float64}
    pol = lambda obs: torch.tanh(obs[:, 10:16] * 2.0)  # noqa: E731
    sim = BuildingSim(len(CASES), mode="eval", cases=CASES, **kw)
    env = BuildingEnv(len(CASES), mode="eval", cases=CASES, **kw)
    assert not isinstance(sim, EnvBase) and isinstance(env.sim, BuildingSim) and env.sim._core is sim._core
    assert sim.episode_steps == env.episode_steps == C.STEPS_PER_DAY
    for a, b in (
        (sim.evaluate_policy(pol), env.evaluate_policy(pol)),
        (sim.evaluate_policy(pol, CASES[::-1]), env.evaluate_policy(pol, CASES[::-1])),
    ):
        assert (
            set(a.keys()) == set(b.keys()) == {"return", "cost", "discomfort", "energy", "dr_violation", "peak_power"}
        )
        for k in a.keys():
            assert torch.equal(a[k], b[k]), k
    d_sim, d_env = sim.evaluate_policy(pol, differentiable=True), env.evaluate_policy(pol, differentiable=True)
    assert torch.equal(d_sim["cost"].detach(), d_env["cost"].detach())
    # train mode, same seed and arguments: the same draws, the same sums, call after call
    tr_sim = BuildingSim(8, seed=5, init_noise_std=0.3, **kw)
    tr_env = BuildingEnv(8, "train", None, seed=5, init_noise_std=0.3, **kw)
    for _ in range(2):
        assert torch.equal(tr_sim.evaluate_policy(pol)["cost"], tr_env.evaluate_policy(pol)["cost"])
    assert torch.equal(tr_sim.generator.get_state(), tr_env.generator.get_state())
    tr_sim.set_seed(3)
    tr_env.set_seed(3)
    assert all(
        torch.equal(tr_sim.sample_cases(4)[k], tr_env.sample_cases(4)[k]) for k in ("day_row", "dr_start", "T_init")
    )
    # the forecasts of the eval cases, the building, the validation protocol
    env.reset()
    for i in range(len(CASES)):
        a, b = sim.episode_exogenous(i), env.episode_exogenous(i)
        assert a["spec"] == b["spec"] == CASES[i]
        np.testing.assert_array_equal(a["p_bar"], b["p_bar"])
    with pytest.raises(ValueError, match="pass cases"):
        tr_sim.episode_exogenous(0)
    assert (sim.rom_params, sim.dataset, sim.occupied_hours) == (env.rom_params, env.dataset, env.occupied_hours)
    from torchrl_bldg.evaluation.validation import Validation

    v_sim, v_env = Validation(tr_sim, days=[(7, 2), (7, 9)]), Validation(tr_env, days=[(7, 2), (7, 9)])
    assert v_sim.evaluate(pol) == v_env.evaluate(pol) and v_sim.protocol_id() == v_env.protocol_id()
    with pytest.raises(ValueError, match="multiple"):
        BuildingSim(3, mode="eval", cases=CASES, **kw)


def test_batch_locked_is_torchrl_s_own_property(make_env):
    """No class attribute shadows EnvBase's read-only ``batch_locked``; TorchRL's ``__new__`` sets it."""
    assert all("batch_locked" not in vars(k) for k in BuildingEnv.__mro__ if k is not EnvBase)
    env = make_env(2)
    assert env.batch_locked is True
    with pytest.raises(RuntimeError, match="read-only"):
        env.batch_locked = False


def test_dr_keys_in_the_tensordict_equal_the_case(make_env):
    """Every env TensorDict carries its entries' DR event (dr_start, dr_duration (0 = none), dr_limit)."""
    specs = [*CASES, EpisodeSpec(7, 17, DREvent(start=0, duration=30, p_limit=42.0))]
    env = make_env(len(specs), mode="eval", cases=specs, dtype=torch.float64, physical_pieces=False)
    spec = env.observation_spec
    assert [spec[k].dtype for k in DR_KEYS] == [torch.int64, torch.int64, torch.float64]
    assert all(spec[k].shape == (len(specs),) for k in DR_KEYS)
    td = env.reset()
    ro = env.rollout(
        3, lambda td: td.set("action", torch.zeros(len(specs), 6, dtype=torch.float64)), auto_reset=False, tensordict=td
    )
    for out in (td, ro[:, 0], ro[:, -1]["next"]):
        assert out["dr_start"].tolist() == [0 if s.dr is None else s.dr.start for s in specs]
        assert out["dr_duration"].tolist() == [0 if s.dr is None else s.dr.duration for s in specs]
        assert out["dr_limit"].tolist() == [C.P_BAR_NORMAL if s.dr is None else s.dr.p_limit for s in specs]
        assert episode_specs(out) == specs
    # train mode: the drawn events; a pinned sub-batch reset changes its entries only (earlier outputs untouched)
    env = make_env(4, seed=2)
    cases = env.sample_cases(4)
    td = env.reset(cases)
    for k in DR_KEYS:
        assert torch.equal(td[k], cases[k]), k
    assert [env.episode_spec(i) for i in range(4)] == episode_specs(td)
    before = td.clone()
    mask = torch.tensor([True, False, True, False])
    new = cases.clone()
    new[mask] = env.sample_cases(2)
    # (TorchRL convention: the input is the latest TensorDict; its entries not reset are kept as given)
    again = env.reset(td.clone().update(new).set("_reset", mask.unsqueeze(-1)))
    assert [env.episode_spec(i) for i in range(4)] == episode_specs(again)
    assert not torch.equal(again["dr_start"], td["dr_start"]) or not torch.equal(again["dr_limit"], td["dr_limit"])
    for k in DR_KEYS:
        assert torch.equal(again[k], new[k]) and torch.equal(td[k], before[k]), k
    # the env's own outputs (DR keys, no day_row) handed back to reset are no pin: a fresh draw
    out = env.reset(TensorDict({k: td[k] for k in DR_KEYS}, [4]))
    assert not all(torch.equal(out[k], td[k]) for k in DR_KEYS)
    with pytest.raises(KeyError, match="episode_specs"):
        episode_specs(out.exclude("dr_limit"))


# ----------------------------------------------------------------------------- step / observation
def test_advance_returns_named_step_terms(make_env):
    env = make_env(2, mode="eval", cases=CASES, dtype=torch.float64)
    env.reset()
    core, ep = env._core, env._ep
    s = core.advance(ep.T_init, core.to_physical_clipped(torch.zeros(2, 6, dtype=torch.float64)), 0, ep, ep.pending0)
    assert isinstance(s, StepTerms) and s.T_next.shape == (2, C.N_ZONES)
    torch.testing.assert_close(s.energy, s.power * C.DT_HOURS)
    torch.testing.assert_close(s.p_bar_now, torch.full((2,), C.P_BAR_NORMAL, dtype=torch.float64))


def test_observation_writer_equals_normalized_pieces(make_env):
    """The rollout/Gymnasium writer and the TorchRL pieces path give the same vector."""
    env = make_env(len(CASES), mode="eval", cases=CASES, dtype=torch.float64)
    env.reset()
    core, ep = env._core, env._ep
    T = 20.0 + 8.0 * torch.rand(len(CASES), C.N_ZONES, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    buf = torch.full((len(CASES), OBS_DIM), float("nan"), dtype=torch.float64)
    for t in (0, 1, 150, 170, 287, 288):
        ref = normalize_observation(core.physical_observation(T, torch.full((len(CASES),), t), ep))
        torch.testing.assert_close(core.write_observation(buf, T, t, ep), ref, rtol=0, atol=1e-12)
        torch.testing.assert_close(core.observation(T, t, ep), ref, rtol=0, atol=1e-12)
    # slots tile the vector exactly
    covered = sorted(i for s in OBS_SLICES.values() for i in range(OBS_DIM)[s])
    assert covered == list(range(OBS_DIM)) and OBS_DIM == C.OBS_DIM == 108


def test_es_tracking_task_uses_the_layout_dimension():
    from torchrl_bldg.es.tasks import TrackingTask

    assert TrackingTask().obs_dim == C.OBS_DIM


# ----------------------------------------------------------------------------- Gymnasium registration
def _run(code: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", textwrap.dedent(code)], capture_output=True, text=True, timeout=300)


def test_import_torchrl_bldg_registers_cheaply():
    r = _run(
        """
        import sys
        import gymnasium
        import torchrl_bldg
        spec = gymnasium.spec("torchrl_bldg/FiveZone-v0")
        heavy = sorted(m for m in ("torch", "torchrl", "tensordict") if m in sys.modules)
        print(spec.entry_point, spec.max_episode_steps, heavy)
        """
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["torchrl_bldg.envs.gym_env:FiveZoneGymEnv", "288", "[]"], r.stdout


def test_gymnasium_make_with_module_prefix_in_a_fresh_process():
    r = _run(
        """
        import gymnasium
        env = gymnasium.make("torchrl_bldg:torchrl_bldg/FiveZone-v0")
        obs, info = env.reset(seed=0)
        for _ in range(3):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        print(type(env.unwrapped).__name__, obs.shape[0], info["step_of_day"], env.spec.max_episode_steps)
        """
    )
    assert r.returncode == 0, r.stderr
    assert r.stdout.split() == ["FiveZoneGymEnv", "108", "3", "288"], r.stdout


def test_a_dr_event_past_midnight_is_refused_in_a_cases_tensordict(make_env):
    """A cases TensorDict built by hand (not through DREvent) with an event that would run past
    the end of the day is refused with one line, in the env and in the whole-day rollout."""
    env = make_env(2, mode="train", seed=0)
    cases = env.sample_cases(2)
    cases["dr_start"] = torch.tensor([100, 280])
    cases["dr_duration"] = torch.tensor([30, 100])
    cases["dr_limit"] = torch.tensor([40.0, 40.0], dtype=cases["dr_limit"].dtype)
    with pytest.raises(ValueError, match=r"case 1: a DR event from step 280 for 100 steps ends past midnight"):
        env.evaluate_policy(lambda obs: torch.zeros(obs.shape[0], 6, dtype=obs.dtype), cases)
    with pytest.raises(ValueError, match="ends past midnight"):
        env.reset(cases)
