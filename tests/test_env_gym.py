"""Gymnasium face: registration, env_checker, equivalence with the batched env, vector env."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.utils.env_checker import check_env

import torchrl_bldg.envs  # noqa: F401  (registers the id)
from torchrl_bldg.building import constants as C
from torchrl_bldg.data.dr import DREvent, EpisodeSpec
from torchrl_bldg.envs import ENV_ID, FiveZoneGymEnv

CASES = [EpisodeSpec(8, 3, None), EpisodeSpec(8, 3, DREvent(start=150, duration=40, p_limit=35.0))]


@pytest.fixture
def gym_kwargs(building_data):
    ds, rom = building_data
    return {"dataset": ds, "rom": rom}


def test_registered_id_makes_env(gym_kwargs):
    assert ENV_ID in gym.envs.registry
    env = gym.make(ENV_ID, **gym_kwargs)
    assert isinstance(env.unwrapped, FiveZoneGymEnv)
    assert env.observation_space.shape == (108,) and env.action_space.shape == (6,)
    assert env.action_space.low.tolist() == [-1.0] * 6 and env.action_space.high.tolist() == [1.0] * 6
    obs, info = env.reset(seed=0)
    assert obs.dtype == np.float32 and obs in env.observation_space
    env.close()


@pytest.mark.parametrize("mode", ["train", "eval"])
def test_gymnasium_env_checker(gym_kwargs, mode):
    kw = dict(gym_kwargs, mode=mode, cases=CASES if mode == "eval" else None)
    env = gym.make(ENV_ID, **kw)
    check_env(env.unwrapped)
    env.close()


def test_gym_episode_equals_batched_env(make_env, gym_kwargs):
    """Same case, same actions: identical observations, rewards and info as BuildingEnv(B=1)."""
    g = gym.make(ENV_ID, mode="eval", cases=CASES[1:], **gym_kwargs)
    benv = make_env(1, mode="eval", cases=CASES[1:])
    obs, info = g.reset(seed=1)
    td = benv.reset()
    np.testing.assert_allclose(obs, td["observation"][0].numpy(), atol=1e-6)
    rng = np.random.default_rng(0)
    total_g, total_b, n = 0.0, 0.0, 0
    terminated = False
    while not terminated:
        a = rng.uniform(-1.2, 1.2, 6).astype(np.float32)
        obs, r, terminated, truncated, info = g.step(a)
        td["action"] = torch.as_tensor(a).unsqueeze(0)
        nxt = benv.step(td)["next"]
        td = nxt.clone()
        n += 1
        # the registration's TimeLimit(288) flags the last step as truncated too; the day's
        # end itself is a termination
        assert truncated == (n == C.STEPS_PER_DAY)
        np.testing.assert_allclose(obs, nxt["observation"][0].numpy(), atol=1e-5)
        assert r == pytest.approx(nxt["reward"].item(), rel=1e-5, abs=1e-5)
        assert info["cost"] == pytest.approx(nxt["cost"].item(), rel=1e-5, abs=1e-5)
        np.testing.assert_allclose(info["action_physical"], nxt["action_physical"][0].numpy(), atol=1e-6)
        total_g += r
        total_b += nxt["reward"].item()
    assert n == C.STEPS_PER_DAY and terminated
    assert total_g == pytest.approx(total_b, rel=1e-5)
    with pytest.raises(RuntimeError, match="finished"):
        g.unwrapped.step(np.zeros(6, np.float32))
    assert g.unwrapped.episode_spec() == CASES[1]
    assert g.unwrapped.episode_exogenous()["dr_mask"].sum() == 40


def test_gym_eval_cycles_cases_and_seeded_train(gym_kwargs):
    env = FiveZoneGymEnv(mode="eval", cases=CASES, **gym_kwargs)
    env.reset(seed=0)
    assert env.episode_spec() == CASES[0]
    env.reset()
    assert env.episode_spec() == CASES[1]
    env.reset()
    assert env.episode_spec() == CASES[0]
    env.reset(options={"case_index": 1})
    assert env.episode_spec() == CASES[1]
    tr = FiveZoneGymEnv(**gym_kwargs)
    specs = []
    for _ in range(2):
        tr.reset(seed=42)
        specs.append([tr.episode_spec()] + [tr.reset()[1] and tr.episode_spec() for _ in range(5)])
    assert specs[0] == specs[1]
    assert len({(s.month, s.day) for s in specs[0]}) > 1 and all(s.month == 7 for s in specs[0])


def test_gym_nan_action_raises_and_clipping(gym_kwargs):
    env = FiveZoneGymEnv(mode="eval", cases=CASES, **gym_kwargs)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="NaN/inf"):
        env.step(np.array([0, 0, np.nan, 0, 0, 0], dtype=np.float32))
    _, _, _, _, info = env.step(np.full(6, 7.0, dtype=np.float32))
    np.testing.assert_allclose(info["action_physical"], C.ACTION_HIGH, rtol=1e-6)


def test_sync_vector_env_runs(gym_kwargs):
    venv = gym.vector.SyncVectorEnv([lambda: FiveZoneGymEnv(**gym_kwargs) for _ in range(4)])
    obs, _ = venv.reset(seed=3)
    assert obs.shape == (4, 108)
    for _ in range(3):
        obs, r, term, trunc, info = venv.step(venv.action_space.sample())
    assert r.shape == (4,) and not term.any()
    venv.close()
