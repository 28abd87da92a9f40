"""The ES knobs of the ablation study: schedules of lr and σ, SGD with momentum, signed pair
ranks, and the gradient's signal-to-noise (known answers and agreement with a second path)."""

from __future__ import annotations

import io
import math
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch

from analysis.ablations import ES_VARIANTS, generations, train_command
from torchrl_bldg.es import ESConfig, OpenAIES
from torchrl_bldg.es.core import pair_spread, scheduled
from torchrl_bldg.es.optim import TensorDictAdam, TensorDictSGD
from torchrl_bldg.es.shaping import pair_ranks
from torchrl_bldg.es.tasks import TrackingTask, quadratic_fitness
from torchrl_bldg.modules import PolicyMLP

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "recipes"))
import es as es_recipe  # noqa: E402  (recipes/es.py)


def small_es(population=8, seed=0, **kw) -> OpenAIES:
    return OpenAIES(
        PolicyMLP(obs_dim=108, hidden=(16, 8), seed=seed), ESConfig(population_size=population, seed=seed, **kw)
    )


# ------------------------------------------------------------------------ schedules
def test_schedules_known_values():
    assert scheduled(1.0, "constant", 0.1, 50, 100) == 1.0
    assert scheduled(1.0, "linear", 0.1, 50, 100) == pytest.approx(0.55)
    assert scheduled(1.0, "cosine", 0.1, 0, 100) == pytest.approx(1.0)
    assert scheduled(1.0, "cosine", 0.1, 50, 100) == pytest.approx(0.55)  # cos midpoint = the mean
    assert scheduled(1.0, "cosine", 0.1, 25, 100) == pytest.approx(0.1 + 0.9 * 0.5 * (1 + math.cos(math.pi / 4)))
    assert scheduled(2.0, "cosine", 0.1, 100, 100) == pytest.approx(0.2)
    assert scheduled(2.0, "linear", 0.1, 500, 100) == pytest.approx(0.2)  # held at the end
    with pytest.raises(ValueError, match="schedule_generations"):
        scheduled(1.0, "cosine", 0.1, 1, 0)


def test_lr_schedule_drives_the_optimizer_and_sigma_the_members():
    es = small_es(lr_schedule="linear", lr_final=0.5, sigma_schedule="linear", sigma_final=0.5, schedule_generations=4)
    lrs, sigmas, steps = [], [], []
    for _ in range(5):
        stats = es.update(torch.randn(8))
        lrs.append(stats["lr"])
        sigmas.append(stats["sigma"])
        steps.append(stats["step_norm"])
    assert lrs == pytest.approx([1e-2, 0.875e-2, 0.75e-2, 0.625e-2, 0.5e-2])
    assert sigmas == pytest.approx([0.02, 0.0175, 0.015, 0.0125, 0.01])
    # Adam's first step is lr · sign(g) per entry: its norm is lr · sqrt(#parameters)
    n = sum(t.numel() for t in es.center.values(True, True))
    assert steps[0] == pytest.approx(1e-2 * math.sqrt(n), rel=1e-3)


def test_sigma_schedule_scales_the_perturbation():
    a = small_es(sigma_schedule="linear", sigma_final=0.5, schedule_generations=2)
    b = small_es()
    a.generation = b.generation = 2  # σ_a = 0.01, σ_b = 0.02 at generation 2, same noise
    da = a.member_params().apply(lambda p, c: p - c, a.center.expand(a.population_size))
    db = b.member_params().apply(lambda p, c: p - c, b.center.expand(b.population_size))
    for k in da.keys(True, True):
        torch.testing.assert_close(da.get(k) * 2, db.get(k))


def test_decaying_schedule_needs_a_span():
    with pytest.raises(ValueError, match="schedule_generations"):
        small_es(lr_schedule="cosine")
    with pytest.raises(ValueError, match="lr_final"):
        ESConfig(lr_final=0.0)
    with pytest.raises(ValueError, match="sigma_schedule"):
        ESConfig(sigma_schedule="exp")


# ------------------------------------------------------------------------ SGD with momentum
def test_sgd_state_roundtrip_continues_exactly_and_refuses_adam():
    task = TrackingTask(episode_steps=4)
    a = small_es(population=6, seed=7, optimizer="sgd", lr=0.5, lr_schedule="cosine", schedule_generations=6)
    for _ in range(2):
        a.step(task)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    with pytest.raises(ValueError, match="optimizer"):
        small_es(population=6, seed=7, lr_schedule="cosine", schedule_generations=6).load_state_dict(state)
    with pytest.raises(ValueError, match="schedule_generations"):
        small_es(population=6, seed=7, optimizer="sgd", lr_schedule="cosine", schedule_generations=9).load_state_dict(
            state
        )
    b = small_es(population=6, seed=7, optimizer="sgd", lr=0.5, lr_schedule="cosine", schedule_generations=6)
    b.load_state_dict(state)
    assert b.fingerprint() == a.fingerprint()
    for _ in range(2):
        a.step(task)
        b.step(task)
    assert b.fingerprint() == a.fingerprint()
    with pytest.raises(ValueError, match="'adam'"):
        TensorDictSGD(a.center, 0.1).load_state_dict(TensorDictAdam(a.center, 0.1).state_dict())


@pytest.mark.parametrize(
    "kw",
    [
        {"optimizer": "sgd", "lr": 1.0, "momentum": 0.9},
        {"fitness_shaping": "pair_rank", "lr": 0.05},
        {"lr": 0.05, "lr_schedule": "cosine", "sigma_schedule": "cosine", "schedule_generations": 150},
    ],
    ids=["sgd", "pair_rank", "schedules"],
)
def test_es_variants_converge_on_a_quadratic(kw):
    policy = PolicyMLP(obs_dim=4, hidden=(5,), out_dim=3, seed=0)
    es = OpenAIES(policy, ESConfig(population_size=64, l2_coeff=0.0, seed=3, **kw))
    target = es.center.detach().clone().apply(lambda t: t + torch.randn_like(t))
    f = quadratic_fitness(target)

    def dist():
        return float(sum(((es.center.get(k) - target.get(k)) ** 2).sum() for k in target.keys(True, True)) ** 0.5)

    d0 = dist()
    for _ in range(150):
        es.update(es.evaluate_params(f))
    assert dist() < 0.1 * d0


# ------------------------------------------------------------------------ signed pair ranks
def test_pair_ranks_known_answer_and_symmetry():
    d = torch.tensor([3.0, -0.5, 10.0, 0.0, -7.0])  # |d| ranks: [2, 1, 4, 0, 3]
    torch.testing.assert_close(pair_ranks(d), torch.tensor([3 / 10, -2 / 10, 5 / 10, 0.0, -4 / 10]))
    torch.testing.assert_close(pair_ranks(-d), -pair_ranks(d))
    torch.testing.assert_close(pair_ranks(4.0 * d), pair_ranks(d))  # a positive scale of the fitness
    with pytest.raises(ValueError, match="non-finite"):
        pair_ranks(torch.tensor([1.0, math.inf]))


@pytest.mark.parametrize("population", [8, 7])
def test_pair_rank_coefficients_ignore_day_effects(population):
    """Adding a per-pair offset (the days a pair ran) moves centered ranks but not pair ranks."""
    es = small_es(population=population, fitness_shaping="pair_rank")
    f = torch.randn(population)
    day = torch.repeat_interleave(torch.randn((population + 1) // 2) * 100, 2)[:population]
    c = es.pair_coefficients(f)
    torch.testing.assert_close(es.pair_coefficients(f + day), c)
    k = population // 2
    torch.testing.assert_close(c[:k], pair_ranks(f[0 : 2 * k : 2] - f[1 : 2 * k : 2]))
    if population % 2:
        assert c[-1] == 0  # a singleton member has no pair to compare with
    ranked = small_es(population=population)
    assert not torch.allclose(ranked.pair_coefficients(f + day), ranked.pair_coefficients(f))


# ------------------------------------------------------------------------ signal-to-noise
def test_pair_spread_known_answer():
    f = torch.tensor([1.0, -1.0, 13.0, 7.0, 5.0])  # pairs (1,-1), (13,7); the singleton 5 is left out
    s = pair_spread(f)
    assert s["member_spread"] == pytest.approx(math.sqrt((1**2 + 3**2) / 2))
    assert s["day_spread"] == pytest.approx(float(torch.tensor([0.0, 10.0]).std()))
    assert s["snr"] == pytest.approx(s["member_spread"] / s["day_spread"])
    stats = small_es(population=5).update(f)
    assert stats["snr"] == pytest.approx(s["snr"])


# ------------------------------------------------------------------------ the ablation table's runs
def test_ablation_variants_keep_env_steps_and_parse():
    steps = 150 * 128 * 2
    for v, (ov, _) in ES_VARIANTS.items():
        pop = next((int(o.split("=")[1]) for o in ov if o.startswith("es.population_size=")), 128)
        eps = next((int(o.split("=")[1]) for o in ov if o.startswith("es.episodes_per_member=")), 2)
        for budget in (1.0, 4.0):  # the nearest whole number of generations to the budget's env steps
            assert abs(generations(v, budget) * pop * eps - budget * steps) <= pop * eps / 2, (v, budget)
        # every override is a key of the ES recipe's config, with a valid value
        cfg = es_recipe.load_config(overrides=train_command(v, 1.0, 0, Path("x"))[2:])
        assert cfg.train.generations == generations(v, 1.0)
        OpenAIES(PolicyMLP(obs_dim=108, hidden=(4,), seed=0), replace(cfg.es, schedule_generations=10))


# ------------------------------------------------------------------------ running observation normalizer
def test_running_normalizer_follows_the_observations_and_is_not_searched():
    task = TrackingTask(episode_steps=6)
    es = OpenAIES(PolicyMLP(obs_dim=108, hidden=(16, 8), seed=0, obs_norm=True), ESConfig(population_size=6, seed=1))
    assert set(es.center.keys()) == {"layers"}  # the buffers are not perturbed nor updated by the optimizer
    x = torch.randn(4, 108)
    plain = PolicyMLP(obs_dim=108, hidden=(16, 8), seed=0)
    torch.testing.assert_close(es.policy(x), plain(x))  # starts as the identity
    seen = []

    # the second path: record the observations of one generation by hand and compare the statistics
    def spy(policy_fn, cases):
        def rec(obs):
            seen.append(obs.detach().double().clone())
            return policy_fn(obs)

        return TrackingTask.evaluate_policy(task, rec, cases)

    task.evaluate_policy = spy
    res = es.evaluate(task)
    with pytest.raises(ValueError, match="observation sums"):
        es.update(res.fitness)
    es.update(res.fitness, res.obs_sums)
    obs = torch.cat(seen)
    torch.testing.assert_close(es.policy.obs_mean.double(), obs.mean(0), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(
        es.policy.obs_std.double(), obs.std(0, correction=0).clamp_min(0.01), rtol=1e-4, atol=1e-6
    )
    # the normalized policy is the plain one on standardized inputs
    with torch.no_grad():
        for a, b in zip(es.policy.layers, plain.layers):
            b.weight.copy_(a.weight)
            b.bias.copy_(a.bias)
    z = ((x - es.policy.obs_mean) / es.policy.obs_std).clamp(-5, 5)
    torch.testing.assert_close(es.policy(x), plain(z))


def test_running_normalizer_state_roundtrip_and_refusals():
    task = TrackingTask(episode_steps=4)

    def make(norm=True):
        return OpenAIES(PolicyMLP(obs_dim=108, hidden=(8,), seed=2, obs_norm=norm), ESConfig(population_size=6, seed=2))

    a = make()
    for _ in range(2):
        a.step(task)
    state = a.state_dict()
    b = make()
    b.load_state_dict(state)
    assert b.fingerprint() == a.fingerprint()
    torch.testing.assert_close(b.policy.obs_std, a.policy.obs_std)
    a.step(task)
    b.step(task)
    assert b.fingerprint() == a.fingerprint()
    with pytest.raises(ValueError, match="obs_norm"):
        make(norm=False).load_state_dict(state)
    # a policy with a normalizer rebuilds from its config and refuses to warm-start a net without one
    from torchrl_bldg.modules.policy import copy_es_weights

    rebuilt = PolicyMLP.from_config(a.policy.config())
    rebuilt.load_state_dict(a.policy.state_dict())
    x = torch.randn(3, 108)
    torch.testing.assert_close(rebuilt(x), a.policy(x))
    with pytest.raises(ValueError, match="normalizer"):
        copy_es_weights(a.policy, PolicyMLP(out_dim=12, obs_dim=108, hidden=(8,)))
    assert "obs_norm" not in PolicyMLP(obs_dim=108, hidden=(8,)).config()  # plain policies' files are unchanged


# ------------------------------------------------------------------------ the initial action
def test_init_action_rule_based_starts_at_the_rule_based_mean_action():
    from torchrl_bldg.building.actions import to_normalized
    from torchrl_bldg.control.rule_based import RuleBasedController
    from torchrl_bldg.data.dr import evaluation_cases
    from torchrl_bldg.evaluation.rollout import ControllerActor, run_cases

    cfg = es_recipe.load_config(overrides=["policy.init_action=rule-based", "validation.days=[[7,2],[7,7]]"])
    policy = es_recipe.make_policy(cfg)
    # the second path: the rule-based controller's trace on the same cases, averaged by hand
    res = run_cases(
        ControllerActor(RuleBasedController()), evaluation_cases([(7, 2), (7, 7)], seed=cfg.validation.dr_seed)
    )
    cols = [f"m_dot_{i}" for i in range(1, 6)] + ["T_da"]
    ref = to_normalized(torch.tensor(sum((r.trace[cols].to_numpy().tolist() for r in res), []))).mean(0).float()
    torch.testing.assert_close(policy.layers[-1].bias.detach(), ref, rtol=1e-5, atol=1e-6)
    assert abs(float(ref[5])) < 1e-6  # T_da = 13 °C, the middle of [10, 16]
    assert (ref[:5] < -0.5).all()  # mostly minimum flow
    # the output rows are small (normc, output_std): the first actions sit at that operating point
    obs = torch.randn(32, 108)
    assert (policy.act(obs) - ref).abs().max() < 0.05
    centre = es_recipe.make_policy(es_recipe.load_config(overrides=["policy.init_action=center"]))
    assert centre.act(obs).abs().max() < 0.05
    with pytest.raises(ValueError, match="init_action"):
        es_recipe.load_config(overrides=["policy.init_action=mpc"])


def test_ppo_warm_start_carries_the_es_normalizer_frozen():
    from torchrl_bldg.modules import make_ppo_actor_critic

    es = OpenAIES(PolicyMLP(obs_dim=108, hidden=(8,), seed=2, obs_norm=True), ESConfig(population_size=6, seed=2))
    es.step(TrackingTask(episode_steps=4))
    assert (es.policy.obs_std != 1).any()
    ac = make_ppo_actor_critic(es.policy, init_std=0.1)
    x = torch.randn(5, 108)
    torch.testing.assert_close(ac.act(x), es.policy.act(x))  # the warm-started actor acts as its ES policy
    assert all("obs_" not in n for n, _ in ac.named_parameters())  # PPO's optimizers do not move the normalizer
    rebuilt = type(ac).from_config(ac.config())
    rebuilt.load_state_dict(ac.state_dict())
    torch.testing.assert_close(rebuilt.act(x), ac.act(x))
    torch.testing.assert_close(ac.es_policy().act(x), es.policy.act(x))
