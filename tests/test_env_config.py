"""EnvConfig, ROM resolution, action errors, the observation writer, cheap Gymnasium registration.

Issue 11 items 2 (no silent ROM fallback, invalid rom.json names its path), 10 (clear
action errors) and 12 (``import torchrl_bldg`` registers the id without torch); issue 8
part 4 (EnvConfig, StepTerms, the observation layout named once).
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

from torchrl_bldg.building import constants as C
from torchrl_bldg.data.dataset import BuildingDataset
from torchrl_bldg.data.dr import DREvent, EpisodeSpec
from torchrl_bldg.envs import (
    OBS_DIM,
    OBS_SLICES,
    BuildingEnv,
    EnvConfig,
    FiveZoneGymEnv,
    StepTerms,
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
    np.testing.assert_array_equal(env.rom_params.first_order()["a"], ARXParams.load(folder / "rom.json").first_order()["a"])


# ----------------------------------------------------------------------------- EnvConfig
def test_env_config_equals_keyword_arguments(building_data):
    ds, rom = building_data
    cfg = EnvConfig(dataset=ds, rom=rom, dtype=torch.float64, occupied_hours=(8.0, 18.0))
    a = BuildingEnv(len(CASES), mode="eval", cases=CASES, config=cfg)
    b = BuildingEnv(len(CASES), mode="eval", cases=CASES, dataset=ds, rom=rom, dtype=torch.float64, occupied_hours=(8.0, 18.0))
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


# ----------------------------------------------------------------------------- step / observation
def test_advance_returns_named_step_terms(make_env):
    env = make_env(2, mode="eval", cases=CASES, dtype=torch.float64)
    env.reset()
    core, ep = env._core, env._ep
    s = core.advance(ep.T_init, core.to_physical_clipped(torch.zeros(2, 6, dtype=torch.float64)), 0, ep)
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
        ref = normalize_observation(core.pieces(T, torch.full((len(CASES),), t), ep))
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
