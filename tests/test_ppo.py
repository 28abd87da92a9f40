"""The PPO recipe's algorithm pieces (recipes/ppo.py, recipes/ppo_utils.py): GAE and the advantage
normalization against hand-computed values, the value warm-up, config checks naming the key, and
PPO measurably improving a small building instance."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from torchrl_bldg.harness import ConfigError
from torchrl_bldg.modules import make_ppo_actor_critic
from torchrl_bldg.ppo import PPOConfig
from torchrl_bldg.tracking import latest_valid_checkpoint, load_policy

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "recipes"))
import ppo as ppo_recipe  # noqa: E402
from ppo_utils import make_loss  # noqa: E402

SMALL = [
    "model.hidden=[16,8]",
    "model.init_std=0.3",
    "ppo.num_envs=4",
    "ppo.steps_per_env=96",
    "ppo.epochs=2",
    "ppo.minibatch_size=128",
    "ppo.actor_lr=1e-3",
    "ppo.critic_lr=1e-3",
    "validation.days=[[7,2]]",
    "tracking.enabled=false",
    "train.checkpoint_every=1",
]


class _ObsValue(torch.nn.Module):
    """A critic whose value is the first observation entry (known values for the GAE check)."""

    def forward(self, obs):
        return obs[..., :1]


def _hand_batch(T: int = 7, done_at_end: bool = True):
    g = torch.Generator().manual_seed(3)
    obs = torch.randn(1, T + 1, 108, generator=g)
    done = torch.zeros(1, T, 1, dtype=torch.bool)
    done[0, -1] = done_at_end
    reward = torch.randn(1, T, 1, generator=g)
    nxt = TensorDict(
        {"observation": obs[:, 1:], "reward": reward, "done": done, "terminated": done.clone()}, batch_size=[1, T]
    )
    return TensorDict({"observation": obs[:, :-1], "next": nxt}, batch_size=[1, T]), obs[0, :, 0], reward[0, :, 0]


@pytest.mark.parametrize("done_at_end", [True, False])
def test_gae_equals_the_hand_computed_recursion(done_at_end):
    """A_k = δ_k + γλ A_{k+1}, δ_k = r_k + γ V(s_{k+1}) (1 - done_k) − V(s_k); value_target = A + V,
    with the critic's values of the batch's T+1 observations (one shifted call)."""
    from torchrl.modules import ValueOperator

    p = PPOConfig(gamma=0.9, gae_lambda=0.7)
    ac = make_ppo_actor_critic(None, hidden=(8,), seed=0)
    object.__setattr__(ac, "critic", ValueOperator(_ObsValue(), in_keys=["observation"]))
    advantage, _, _ = make_loss(ac, p)
    data, v, r = _hand_batch(done_at_end=done_at_end)  # not done at the end: the batch cut a day (bootstrap V(s_T))
    T = r.numel()
    with torch.no_grad():
        out = advantage(data)
    want, a = torch.zeros(T), 0.0
    for k in reversed(range(T)):
        nonterminal = 0.0 if k == T - 1 and done_at_end else 1.0
        delta = r[k] + p.gamma * v[k + 1] * nonterminal - v[k]
        a = delta + (p.gamma * p.gae_lambda * nonterminal * a if k < T - 1 else 0.0)
        want[k] = a
    torch.testing.assert_close(out["advantage"][0, :, 0], want, rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(out["value_target"][0, :, 0], want + v[:-1], rtol=1e-5, atol=1e-6)
    # another λ gives other advantages: the check sees the λ the recipe passes
    other, _, _ = make_loss(ac, PPOConfig(gamma=0.9, gae_lambda=0.95))
    with torch.no_grad():
        assert not torch.allclose(other(data.clone())["advantage"], out["advantage"])


@pytest.mark.parametrize("reset_inside", [False, True])
def test_the_one_call_gae_equals_torchrls_shifted_gae(reset_inside):
    """The recipe's GAE (one critic call over each row's T+1 observations) gives TorchRL's
    shifted-GAE values to the bit; a batch with an episode cut inside a row (a time-limit
    truncation, where the T+1 trick would bootstrap from the wrong state) goes through
    TorchRL's own path and still agrees."""
    from torchrl.objectives.value import GAE

    ac = make_ppo_actor_critic(None, hidden=(8,), seed=0)
    p = PPOConfig(gamma=0.9, gae_lambda=0.7)
    advantage, _, _ = make_loss(ac, p)
    g = torch.Generator().manual_seed(5)
    n, T = 3, 11
    obs = torch.randn(n, T + 1, 108, generator=g)
    nxt_obs = obs[:, 1:].clone()
    done = torch.zeros(n, T, 1, dtype=torch.bool)
    done[:, -1] = True
    terminated = done.clone()
    if reset_inside:  # row 1's episode is cut (not terminated) at step 4; step 5 starts a fresh one
        done[1, 4] = True
        nxt_obs[1, 4] = torch.randn(108, generator=g)
    nxt = {"observation": nxt_obs, "reward": torch.randn(n, T, 1, generator=g), "done": done}
    nxt["terminated"] = terminated
    data = TensorDict({"observation": obs[:, :-1], "next": TensorDict(nxt, [n, T])}, [n, T])
    ref = GAE(gamma=p.gamma, lmbda=p.gae_lambda, value_network=ac.critic, average_gae=False, shifted=True)
    with torch.no_grad():
        want, got = ref(data.clone()), advantage(data.clone())
        for k in ("advantage", "value_target", "state_value", ("next", "state_value")):
            assert torch.equal(got[k], want[k]), k
        if reset_inside:  # the check can fail: the T+1 trick on this batch gives other advantages
            d = data.clone()
            v = ac.critic(TensorDict({"observation": obs}, [n, T + 1]))["state_value"]
            d["state_value"], d["next", "state_value"] = v[:, :-1], v[:, 1:]
            assert not torch.equal(advantage.gae(d)["advantage"], want["advantage"])


@pytest.mark.parametrize("normalize", [True, False])
def test_the_clip_objective_normalizes_the_advantage_per_minibatch(normalize):
    """At ratio 1 (the data's log-probabilities are the policy's) the clipped objective is
    −mean(Â): 0 with the per-minibatch normalization, −mean(A) without it."""
    p = PPOConfig(normalize_advantage=normalize)
    ac = make_ppo_actor_critic(None, hidden=(8,), seed=0)
    _, loss_fn, _ = make_loss(ac, p)
    td = TensorDict({"observation": torch.randn(64, 108)}, batch_size=[64])
    with torch.no_grad():
        ac.actor(td)
    A = torch.linspace(0.5, 3.0, 64).unsqueeze(-1)
    td.update({"advantage": A, "value_target": torch.zeros(64, 1)})
    out = loss_fn(td)
    want = 0.0 if normalize else -float(A.mean())
    assert float(out["loss_objective"].detach()) == pytest.approx(want, abs=1e-5)


def test_value_warmup_trains_only_the_critic(tmp_path):
    """Two warm-up batches: the actor (loc network, σ) is the initial one, the critic moved; the
    third batch moves the actor and its diagnostics are finite."""
    cfg = ppo_recipe.load_config(
        overrides=[
            *SMALL,
            f"output_dir={tmp_path}",
            "run_name=w",
            "ppo.value_warmup_batches=2",
            "train.total_env_steps=1152",
        ]
    )
    s = ppo_recipe.train(cfg, progress=False, stop_after=2)
    ac0 = make_ppo_actor_critic(None, init_std=0.3, hidden=(16, 8), seed=0).state_dict()
    _, ckpt, _ = latest_valid_checkpoint(tmp_path / "w" / "checkpoints")
    ac2 = ckpt["actor_critic"]
    assert ckpt["run"]["iteration"] == 2 and s["stopped"] == "stop_after"
    assert all(torch.equal(ac2[k], v) for k, v in ac0.items() if not k.startswith("value_net")), (
        "actor moved during warm-up"
    )
    assert not all(torch.equal(ac2[k], v) for k, v in ac0.items() if k.startswith("value_net")), "critic did not train"
    s = ppo_recipe.train(cfg, run_dir=tmp_path / "w", resume=True, progress=False)
    assert s["batches"] == 3 and s["env_steps"] == 3 * 4 * 96
    pol = load_policy(tmp_path / "w" / "policy")
    assert not all(torch.equal(pol.state_dict()[k], v) for k, v in ac0.items() if k.startswith("loc_net"))
    last = [
        json.loads(line)
        for line in (tmp_path / "w" / "tracking" / "metrics.jsonl").read_text().splitlines()
        if "ppo/kl" in line
    ][-1]["metrics"]
    assert last["ppo/value_warmup"] == 0.0
    for k in (
        "ppo/kl",
        "ppo/clip_fraction",
        "ppo/explained_variance",
        "ppo/value_loss",
        "ppo/entropy",
        "ppo/grad_norm_actor",
    ):
        assert torch.isfinite(torch.tensor(last[k])), k


def test_config_errors_name_the_key():
    for override, msg in [
        ("ppo.num_env=4", "did you mean 'ppo.num_envs'"),
        ("ppo.num_workers=3", "ppo.num_envs=64: must be a multiple of ppo.num_workers=3"),
        ("ppo.num_workers=5", "ppo.num_envs=64"),
        ("ppo.reward_scale=0", "ppo.reward_scale=0.0: must be a finite number > 0"),
        ("ppo.gae_lambda=1.5", "ppo.gamma=0.99, gae_lambda=1.5"),
        ("model.init_std=0", "model.init_std=0.0"),
    ]:
        with pytest.raises(ConfigError, match=msg.replace("(", r"\(").replace(")", r"\)")):
            ppo_recipe.load_config(overrides=[override])


def test_ppo_measurably_improves_a_small_building_instance(tmp_path):
    """PPO from scratch (small net) lowers the validation cost of the deterministic policy by > 5 % in 6 batches."""
    over = [
        "model.hidden=[32,16]",
        "model.init_std=0.3",
        "ppo.num_envs=16",
        "ppo.minibatch_size=512",
        "ppo.actor_lr=3e-3",
        "ppo.critic_lr=3e-3",
        "ppo.value_warmup_batches=1",
        "ppo.reward_scale=1e-4",
        "train.total_env_steps=27648",
        "train.eval_every=6",
        "validation.days=[[7,2],[7,10],[7,17],[7,24]]",
        "tracking.enabled=false",
        f"output_dir={tmp_path}",
        "run_name=learn",
    ]
    s = ppo_recipe.train(ppo_recipe.load_config(overrides=over), progress=False)
    assert s["batches"] == 6
    assert s["validation"]["cost"] < 0.95 * s["start_validation"]["cost"], (
        s["start_validation"]["cost"],
        s["validation"]["cost"],
    )
    last = [
        json.loads(line)
        for line in (tmp_path / "learn" / "tracking" / "metrics.jsonl").read_text().splitlines()
        if "ppo/kl" in line
    ][-1]["metrics"]
    assert last["ppo/explained_variance"] > 0.5, "the critic explains the returns"
