"""PPO trainer (torchrl_bldg.ppo): exact resume from a state_dict, the value warm-up, config
checks, and PPO measurably improving a small building instance."""

from __future__ import annotations

import functools
import io

import pytest
import torch

from torchrl_bldg.envs import BuildingEnv
from torchrl_bldg.modules import make_ppo_actor_critic
from torchrl_bldg.ppo import PPOConfig, make_ppo

SMALL = dict(num_envs=4, steps_per_env=96, epochs=2, minibatch_size=128, actor_lr=1e-3, critic_lr=1e-3, value_warmup_batches=1)


def _trainer(seed: int = 0, **over):
    cfg = {**SMALL, **over}
    ac = make_ppo_actor_critic(None, init_std=0.3, hidden=(16, 8), seed=seed)
    fac = functools.partial(BuildingEnv, cfg["num_envs"], mode="train", seed=seed, physical_pieces=False)
    return make_ppo(ac, fac, cfg)


def _roundtrip(state: dict) -> dict:
    buf = io.BytesIO()
    torch.save(state, buf)
    buf.seek(0)
    return torch.load(buf, weights_only=True)  # what a checkpoint file holds


def test_resume_from_state_dict_equals_uninterrupted_run():
    torch.manual_seed(0)
    a = _trainer()
    ref = [a.step() for _ in range(3)]
    final_a = {k: v.clone() for k, v in a.ac.state_dict().items()}
    a.close()

    torch.manual_seed(0)
    b = _trainer()
    first = b.step()
    state = _roundtrip(b.state_dict())
    b.close()
    torch.manual_seed(123)  # whatever happens in between must not matter
    c = _trainer(seed=0)
    c.load_state_dict(state)
    rest = [c.step() for _ in range(2)]
    assert first["loss_critic"] == ref[0]["loss_critic"]
    for r, x in zip(ref[1:], rest):
        assert x["batch_cost"] == r["batch_cost"], "same episodes and actions after resume"
        assert x["loss_objective"] == r["loss_objective"]
    for k, v in c.ac.state_dict().items():
        assert torch.equal(v, final_a[k]), k
    assert (c.batches, c.env_steps, c.updates) == (a.batches, a.env_steps, a.updates)
    c.close()


def test_value_warmup_trains_only_the_critic():
    torch.manual_seed(0)
    t = _trainer(value_warmup_batches=2)
    actor0 = {k: v.clone() for k, v in t.ac.loc_net.state_dict().items()}
    critic0 = {k: v.clone() for k, v in t.ac.value_net.state_dict().items()}
    m = t.step()
    assert m["warmup"] == 1.0 and m["minibatches"] == 2 * (4 * 96 // 128)
    assert all(torch.equal(v, t.ac.loc_net.state_dict()[k]) for k, v in actor0.items()), "actor moved during warm-up"
    assert not all(torch.equal(v, t.ac.value_net.state_dict()[k]) for k, v in critic0.items()), "critic did not train"
    t.step()
    m = t.step()  # past the warm-up: the actor moves, diagnostics are finite
    assert m["warmup"] == 0.0
    assert not all(torch.equal(v, t.ac.loc_net.state_dict()[k]) for k, v in actor0.items())
    for k in ("kl_approx", "clip_fraction", "explained_variance", "loss_critic", "entropy", "grad_norm_actor"):
        assert torch.isfinite(torch.tensor(m[k])), k
    assert t.env_steps == 3 * 4 * 96
    t.close()


def test_config_errors_name_the_key():
    with pytest.raises(ValueError, match="unknown ppo config keys"):
        PPOConfig.from_dict({"num_env": 4})
    with pytest.raises(ValueError, match="num_workers"):
        PPOConfig.from_dict({"num_envs": 6, "num_workers": 4})
    with pytest.raises(ValueError, match="reward_scale"):
        PPOConfig.from_dict({"reward_scale": 0.0})


def test_ppo_measurably_improves_a_small_building_instance():
    """PPO from scratch (small net) lowers the validation cost of the deterministic policy by > 5 % in 6 batches."""
    from torchrl_bldg.data.dr import evaluation_cases

    torch.manual_seed(0)
    venv = BuildingEnv(1, mode="train", seed=0)
    cases = venv.cases_to_td(evaluation_cases(days=[(7, 2), (7, 10), (7, 17), (7, 24)], seed=7))
    ac = make_ppo_actor_critic(None, init_std=0.3, hidden=(32, 16), seed=0)
    fac = functools.partial(BuildingEnv, 16, mode="train", seed=0, physical_pieces=False)
    cfg = dict(num_envs=16, steps_per_env=288, epochs=4, minibatch_size=512, actor_lr=3e-3, critic_lr=3e-3, value_warmup_batches=1, reward_scale=1e-4)
    t = make_ppo(ac, fac, cfg)
    before = float(venv.evaluate_policy(ac.act, cases)["cost"].mean())
    hist = [t.step() for _ in range(6)]
    after = float(venv.evaluate_policy(ac.act, cases)["cost"].mean())
    t.close()
    assert after < 0.95 * before, (before, after)
    assert hist[-1]["explained_variance"] > 0.5, "the critic explains the returns"
