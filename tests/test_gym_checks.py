"""The Gymnasium face checks its inputs as BuildingEnv does (issue 33): no cast of bool/integer
actions (the env's own check and message), ``init_noise_std`` a finite number >= 0 at
construction, and ``reset(options=…)`` with known keys and a member of the env's ensemble."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_bldg.data.dr import EpisodeSpec
from torchrl_bldg.envs import EnvConfig, FiveZoneGymEnv

CASES = [EpisodeSpec(8, 3, None), EpisodeSpec(8, 4, None)]


@pytest.fixture
def kw(building_data):
    ds, rom = building_data
    return {"dataset": ds, "rom": rom}


def env_message(make_env, action: torch.Tensor) -> str:
    """The message BuildingEnv gives for this action."""
    env = make_env(1, mode="eval", cases=CASES[:1])
    td = env.reset()
    td["action"] = action.reshape(1, 6)
    with pytest.raises(ValueError) as e:
        env.step(td)
    return str(e.value)


@pytest.mark.parametrize(
    "action, dtype",
    [
        (np.ones(6, dtype=bool), torch.bool),
        ([True] * 6, torch.bool),
        (np.zeros(6, dtype=np.int64), torch.int64),
        ([0, 1, 0, 1, 0, 1], torch.int64),
    ],
)
def test_bool_and_integer_actions_are_refused_as_the_env_refuses_them(kw, make_env, action, dtype):
    env = FiveZoneGymEnv(mode="eval", cases=CASES, **kw)
    env.reset(seed=0)
    with pytest.raises(ValueError) as e:
        env.step(action)
    ref = env_message(make_env, torch.zeros(6, dtype=dtype))
    # the same check and message, under the face's name
    assert str(e.value).replace("FiveZoneGymEnv.step", "BuildingEnv") == ref.replace("torch.", ""), (e.value, ref)
    assert "bool/integer actions are not cast" in str(e.value)
    env.step(np.zeros(6, dtype=np.float32))  # a float action still steps


@pytest.mark.parametrize("value", [float("nan"), -0.5, float("inf"), "abc"])
def test_init_noise_std_must_be_finite_and_non_negative(kw, value):
    with pytest.raises(ValueError, match=r"^init_noise_std=.*: must be a finite number >= 0"):
        FiveZoneGymEnv(init_noise_std=value, **kw)


def test_reset_refuses_unknown_options_with_the_valid_keys(kw):
    ev = FiveZoneGymEnv(mode="eval", cases=CASES, **kw)
    with pytest.raises(ValueError, match=r"unknown option 'rom_membr'.*valid keys: 'case_index', 'rom_member'") as e:
        ev.reset(options={"rom_membr": 0})
    assert "\n" not in str(e.value)
    tr = FiveZoneGymEnv(**kw)
    with pytest.raises(ValueError, match=r"unknown option 'case_index' in mode='train'.*valid keys: 'rom_member'"):
        tr.reset(options={"case_index": 0})
    with pytest.raises(ValueError, match=r"case_index=2: .*0\.\.1"):
        ev.reset(options={"case_index": 2})


def test_reset_refuses_a_rom_member_outside_the_ensemble(kw, building_data):
    ds, rom = building_data
    for mode in ("train", "eval"):
        nominal = FiveZoneGymEnv(mode=mode, cases=CASES, **kw)
        with pytest.raises(ValueError, match=r"rom_member.*no ROM ensemble \(only -1, the nominal ROM\)"):
            nominal.reset(options={"rom_member": 0})
        ens = FiveZoneGymEnv(mode=mode, cases=CASES, config=EnvConfig(dataset=ds, rom=rom, rom_ensemble=[rom, rom]))
        for bad in (2, -2, True, 1.0):
            with pytest.raises(ValueError, match=r"rom_member.*-1 \(nominal\) or 0\.\.1"):
                ens.reset(options={"rom_member": bad})
        # a member in range is the episode's member, in train mode too (not a random draw)
        for k in (-1, 0, 1):
            assert ens.reset(seed=3, options={"rom_member": k})[1]["rom_member"] == k
