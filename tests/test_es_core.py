"""OpenAI-ES algorithm: fitness shaping, the antithetic estimator, noise from seeds, vmap
evaluation, common random numbers, Adam, state round-trip and determinism."""

from __future__ import annotations

import io

import pytest
import torch
from tensordict import TensorDict

from torchrl_bldg.es import ESConfig, OpenAIES, centered_ranks
from torchrl_bldg.es.optim import TensorDictAdam, TensorDictSGD
from torchrl_bldg.es.population import dense_forward, loop_forward, lowrank_forward, perturbed_params
from torchrl_bldg.es.tasks import TrackingTask, quadratic_fitness
from torchrl_bldg.modules import PolicyMLP

MODES = ["lowrank", "dense"]


def flat(td) -> torch.Tensor:
    return torch.cat([td.get(k).reshape(-1).double() for k in sorted(td.keys(True, True))])


def small_es(mode="lowrank", population=8, episodes=1, seed=0, **kw) -> OpenAIES:
    policy = PolicyMLP(obs_dim=108, hidden=(16, 8), seed=seed)
    return OpenAIES(
        policy, ESConfig(population_size=population, episodes_per_member=episodes, perturbation=mode, seed=seed, **kw)
    )


# ------------------------------------------------------------------------ fitness shaping
def test_centered_ranks_values_and_invariance():
    x = torch.tensor([3.0, 1.0, 2.0, 10.0])
    torch.testing.assert_close(centered_ranks(x), torch.tensor([1 / 6, -0.5, -1 / 6, 0.5]))
    y = torch.randn(101)
    r = centered_ranks(y)
    assert abs(float(r.sum())) < 1e-5
    assert r.min() == -0.5 and r.max() == 0.5
    torch.testing.assert_close(centered_ranks(torch.exp(3 * y) - 7), r)  # monotone transform
    ties = centered_ranks(torch.tensor([1.0, 1.0, 0.0]))
    torch.testing.assert_close(ties, torch.tensor([0.0, 0.5, -0.5]))  # ties broken by position
    assert centered_ranks(torch.tensor([[2.0, 1.0], [0.0, 3.0]])).shape == (2, 2)
    with pytest.raises(ValueError, match="non-finite"):
        centered_ranks(torch.tensor([1.0, float("nan")]))


# ------------------------------------------------------------------------ known answer: shaping in the update
# Distinct, unevenly spaced fitness whose ranks are not an affine function of the values; the
# centered-rank weights w_i = rank_i / (P - 1) - 1/2 and the pair coefficients c_k = w_{2k} - w_{2k+1}
# (w_{2k} alone for the singleton pair of an odd population) worked out by hand:
KNOWN = {
    # P = 8: ranks [4, 0, 3, 5, 6, 1, 2, 7] → c = [4 - 0, 3 - 5, 6 - 1, 2 - 7] / 7
    8: ([3.0, -100.0, 0.5, 7.25, 42.0, -1.0, 0.0, 1000.0], [4 / 7, -2 / 7, 5 / 7, -5 / 7]),
    # P = 7: ranks [3, 0, 2, 4, 5, 1, 6] → c = [3/6, (2 - 4)/6, (5 - 1)/6, 6/6 - 1/2 (singleton)]
    7: ([3.0, -100.0, 0.5, 7.25, 42.0, -1.0, 1000.0], [1 / 2, -1 / 3, 2 / 3, 1 / 2]),
}
KNOWN_WEIGHTS = {8: [4 / 7 - 0.5, -0.5, 3 / 7 - 0.5, 5 / 7 - 0.5, 6 / 7 - 0.5, 1 / 7 - 0.5, 2 / 7 - 0.5, 0.5]}


def _known_answer_mismatches(mode: str, population: int) -> list[str]:
    """What the ES code computes from the KNOWN fitness, compared with the hand-computed
    coefficients and ``ĝ = Σ_k c_k ε_k / P``: the coefficients, the noise sum, the search
    gradient, the gradient handed to Adam in ``update`` (before Adam: ``-ĝ + λθ``) and one
    update with Adam set up to be plain SGD with unit step (``Δθ = ĝ``). Returns the names of
    the quantities that differ (empty = all agree)."""
    fit_list, c_list = KNOWN[population]
    fit = torch.tensor(fit_list)
    c_hand = torch.tensor(c_list, dtype=torch.float64)
    sigma, l2, eps_adam, beta2 = 0.1, 0.005, 1e4, 0.999
    # Adam's first step is -a m / (√v + ε) with m = (1-β1) g, √v = √(1-β2)|g|, a = lr √(1-β2)/(1-β1):
    # with ε ≫ |g| and lr = ε / √(1-β2) it is -g (1 - O(√(1-β2)|g|/ε)): SGD, unit step, scale kept
    es = small_es(mode, population=population, sigma=sigma, l2_coeff=0.0, lr=eps_adam / (1 - beta2) ** 0.5,
                  adam_eps=eps_adam, adam_beta2=beta2, seed=11)  # fmt: skip
    assert es.config.fitness_shaping == "centered_rank"  # the default: shaping on unless asked off
    eps = dense_noise_flat(es)  # (K, n) ε_k in parameter order
    ghat = (c_hand[:, None] * eps).sum(0) / population  # ĝ by hand
    bad = []
    if not torch.allclose(es.pair_coefficients(fit).double(), c_hand, rtol=0, atol=1e-6):
        bad.append("pair_coefficients")
    if not torch.allclose(flat(es.noise_weighted_sum(fit)) / population, ghat, rtol=1e-5, atol=1e-6):
        bad.append("noise_weighted_sum")
    if not torch.allclose(flat(es.search_gradient(fit)) * sigma, ghat, rtol=1e-5, atol=1e-6):
        bad.append("search_gradient")
    # the gradient update() hands to Adam (read before Adam), without and with weight decay
    for lam in (0.0, l2):
        other = small_es(mode, population=population, sigma=sigma, l2_coeff=lam, seed=11)
        theta0 = flat(other.center).clone()
        seen: list[torch.Tensor] = []

        def spy(params, grad, seen=seen, step=other.optimizer.step):
            seen.append(flat(grad).clone())
            return step(params, grad)

        other.optimizer.step = spy
        other.update(fit)
        if len(seen) != 1 or not torch.allclose(seen[0], -ghat + lam * theta0, rtol=1e-5, atol=1e-6):
            bad.append(f"grad_before_adam(l2={lam})")
    # one update, Adam as unit-step SGD: the center moves by exactly ĝ (sign *and* scale)
    theta0 = flat(es.center).clone()
    stats = es.update(fit)
    if not torch.allclose(flat(es.center) - theta0, ghat, rtol=1e-4, atol=1e-6):
        bad.append("sgd_step")
    if abs(stats["grad_norm"] - float(ghat.norm())) > 1e-5 * float(ghat.norm()):
        bad.append("grad_norm")
    return bad


def dense_noise_flat(es) -> torch.Tensor:
    from torchrl_bldg.es.population import dense_noise

    eps = dense_noise(es.pair_noise(es.generation, 0, es.n_pairs), es.layout)
    return torch.stack([flat(eps[k]) for k in range(es.n_pairs)])


def test_centered_rank_weights_known_answer():
    fit = torch.tensor(KNOWN[8][0])
    torch.testing.assert_close(
        centered_ranks(fit).double(), torch.tensor(KNOWN_WEIGHTS[8], dtype=torch.float64), rtol=0, atol=1e-7
    )
    # the raw values are far from an affine function of the ranks: shaping changes the answer
    raw = fit.double()
    c_raw = raw[0::2] - raw[1::2]
    c_hand = torch.tensor(KNOWN[8][1], dtype=torch.float64)
    assert torch.nn.functional.cosine_similarity(c_raw, c_hand, 0) < 0.9


@pytest.mark.parametrize("population", [8, 7])
@pytest.mark.parametrize("mode", MODES)
def test_fitness_shaping_known_answer_through_the_update(mode, population):
    assert _known_answer_mismatches(mode, population) == []


@pytest.mark.parametrize(
    "broken",
    [
        lambda f, method="centered_rank": f.clone(),  # shaping bypassed: raw fitness
        lambda f, method="centered_rank": (
            centered_ranks(f) * 2.0
        ),  # right ranks, wrong scale (Adam's sign step hides it)
        lambda f, method="centered_rank": -centered_ranks(f),  # reversed
    ],
    ids=["bypassed", "scaled", "reversed"],
)
def test_known_answer_detects_broken_shaping(monkeypatch, broken):
    """The check above fails if update() stops applying the centered ranks (tried here by patching
    what es/core.py calls; the patch is undone after the test)."""
    from torchrl_bldg.es import core

    monkeypatch.setattr(core, "shape_fitness", broken)
    for mode in MODES:
        bad = _known_answer_mismatches(mode, 8)
        assert {"pair_coefficients", "noise_weighted_sum", "sgd_step"} <= set(bad), (mode, bad)
        assert any(b.startswith("grad_before_adam") for b in bad), (mode, bad)


# ------------------------------------------------------------------------ estimator
@pytest.mark.parametrize("mode", MODES)
def test_antithetic_estimator_is_exact_directional_sum_on_a_quadratic(mode):
    """For F quadratic, F(θ+σε) - F(θ-σε) = 2σ ∇F·ε exactly: the antithetic estimator is
    ĝ = (2/P) Σ_k (∇F·ε_k) ε_k with the *evaluated* noise — curvature cancels."""
    es = small_es(mode, population=10, fitness_shaping="none", sigma=0.1, seed=1)
    target = es.center.detach().clone().apply(lambda t: t + torch.randn_like(t))
    fit = es.evaluate_params(quadratic_fitness(target, curvature=2.0))
    ghat = flat(es.search_gradient(fit))
    grad = -2.0 * (flat(es.center) - flat(target))  # ∇F
    from torchrl_bldg.es.population import dense_noise

    eps = dense_noise(es.pair_noise(0, 0, es.n_pairs), es.layout)
    eps_flat = torch.stack([flat(eps[k]) for k in range(es.n_pairs)])  # (K, n)
    expected = (2.0 / es.population_size) * ((eps_flat @ grad)[:, None] * eps_flat).sum(0)
    torch.testing.assert_close(ghat, expected, rtol=2e-3, atol=2e-3 * float(expected.abs().max()))


@pytest.mark.parametrize("mode", MODES)
def test_estimator_is_unbiased_for_the_true_gradient(mode):
    """E[ĝ] = Cov(ε) ∇F = ∇F: both perturbation distributions have identity covariance."""
    policy = PolicyMLP(obs_dim=4, hidden=(5,), out_dim=3, seed=0)  # 43 parameters
    es = OpenAIES(policy, ESConfig(population_size=6000, perturbation=mode, fitness_shaping="none", sigma=0.05, seed=2))
    # the target comes from its own generator: the test must not depend on which tests ran before
    g = torch.Generator().manual_seed(5)
    target = es.center.detach().clone().apply(lambda t: t + torch.randn(t.shape, generator=g, dtype=t.dtype))
    fit = es.evaluate_params(quadratic_fitness(target))
    ghat, grad = flat(es.search_gradient(fit)), flat(target) - flat(es.center)
    cos = torch.nn.functional.cosine_similarity(ghat, grad, 0)
    assert cos > 0.97, cos
    assert abs(float(ghat.norm() / grad.norm()) - 1.0) < 0.1


@pytest.mark.parametrize("mode", MODES)
def test_es_converges_on_a_quadratic(mode):
    policy = PolicyMLP(obs_dim=4, hidden=(5,), out_dim=3, seed=0)
    es = OpenAIES(policy, ESConfig(population_size=64, perturbation=mode, lr=0.05, l2_coeff=0.0, seed=3))
    target = es.center.detach().clone().apply(lambda t: t + torch.randn_like(t))
    f = quadratic_fitness(target)
    d0 = float((flat(es.center) - flat(target)).norm())
    for _ in range(150):
        es.update(es.evaluate_params(f))
    assert float((flat(es.center) - flat(target)).norm()) < 0.05 * d0


def test_weight_decay_shrinks_parameters_under_flat_fitness():
    es = small_es(population=8, l2_coeff=0.5, lr=0.01)
    n0 = flat(es.center).norm()
    for _ in range(5):
        es.update(torch.zeros(8))  # ranks of ties still give Σc ε ≠ 0, but λθ dominates
    assert flat(es.center).norm() < n0


def test_update_direction_follows_the_shaped_fitness():
    """Fitness +1 for member 0 (θ+σε_0), 0 for its mirror: the center moves towards θ+σε_0
    (first Adam step = lr·sign(ĝ), so every coordinate moves by lr in the sign of ε_0)."""
    es = small_es("dense", population=2, l2_coeff=0.0, lr=1e-3)
    before = flat(es.center)
    eps0 = flat(es.pair_noise(0, 0, 1)[0])
    es.update(torch.tensor([1.0, 0.0]))
    step = flat(es.center) - before
    assert torch.equal(torch.sign(step), torch.sign(eps0))
    torch.testing.assert_close(step.abs(), torch.full_like(step, 1e-3), rtol=1e-3, atol=0)


# ------------------------------------------------------------------------ noise / population
@pytest.mark.parametrize("mode", MODES)
def test_noise_is_regenerated_from_seeds(mode):
    es = small_es(mode, population=16)
    full = es.pair_noise(4, 0, 8)
    part = es.pair_noise(4, 3, 6)
    for k in full.keys(True, True):
        assert torch.equal(full.get(k)[3:6], part.get(k))
    other = es.pair_noise(5, 0, 8)
    assert not torch.equal(flat(full[0]), flat(other[0]))
    again = small_es(mode, population=16).pair_noise(4, 0, 8)
    assert torch.equal(flat(full[2]), flat(again[2]))


def test_lowrank_entries_have_unit_variance_and_no_correlation():
    es = small_es("lowrank", population=4000, rank=2)
    from torchrl_bldg.es.population import dense_noise

    eps = dense_noise(es.pair_noise(0, 0, es.n_pairs), es.layout).get(("layers", "1", "weight"))  # (K, 8, 16)
    e = eps.reshape(eps.shape[0], -1)
    assert abs(float(e.mean())) < 0.02
    torch.testing.assert_close(e.var(0).mean(), torch.tensor(1.0), atol=0.05, rtol=0)
    corr = torch.corrcoef(e[:, :20].T)
    off = corr - torch.diag(torch.diag(corr))
    assert off.abs().max() < 0.12  # 5 standard errors of a sample correlation (n = 2000)


def test_members_are_antithetic_pairs_and_odd_population():
    es = small_es("dense", population=7)
    assert es.n_pairs == 4
    params = es.member_params()
    assert params.batch_size == torch.Size([7])
    c = flat(es.center)
    d0, d1 = flat(params[0]) - c, flat(params[1]) - c
    torch.testing.assert_close(d0, -d1)
    assert torch.allclose(flat(params[6]) - c, flat(es.pair_noise(0, 3, 4)[0]) * es.config.sigma, atol=1e-6)
    es.update(torch.arange(7.0))  # odd population updates fine


@pytest.mark.parametrize("mode", MODES)
def test_vmap_population_equals_member_by_member(mode):
    es = small_es(mode, population=9, episodes=3, seed=4)
    noise = es.member_noise(0, 0, es.n_pairs)
    obs = torch.randn(9, 3, 108)
    params = perturbed_params(es.center, noise, es.layout, es.config.sigma)
    assert params.batch_size == torch.Size([9])  # the population is one TensorDict
    ref = loop_forward(es.policy, params, obs)
    by_hand = torch.stack(
        [torch.func.functional_call(es.policy, dict(params[m].flatten_keys(".").items()), (obs[m],)) for m in range(9)]
    )
    torch.testing.assert_close(ref, by_hand)
    torch.testing.assert_close(dense_forward(es.policy, params, obs), ref, rtol=1e-5, atol=1e-6)
    if mode == "lowrank":
        torch.testing.assert_close(
            lowrank_forward(es.policy, noise, obs, es.config.sigma, es.layout), ref, rtol=1e-4, atol=1e-5
        )
    # whole evaluation through a task: all paths give the same fitness
    task = TrackingTask(episode_steps=6)
    paths = ["loop", "dense"] + (["lowrank"] if mode == "lowrank" else [])
    fits = [es.evaluate(task, path=p).fitness for p in paths]
    for f in fits[1:]:
        torch.testing.assert_close(f, fits[0], rtol=1e-4, atol=1e-4)
    # a slice of pairs gives the same members' fitness as the whole population
    part = es.evaluate(task, pair_range=(1, 3))
    torch.testing.assert_close(part.fitness, fits[-1][2:6], rtol=1e-4, atol=1e-4)
    assert part.members == range(2, 6)


def test_common_random_numbers_on_the_building(make_env):
    env = make_env(1, mode="train", seed=0, init_noise_std=0.3)
    es = small_es(population=6, episodes=2, seed=5)
    cases = es.member_cases(es.generation_cases(env, 0), range(0, 6))
    assert cases.batch_size == torch.Size([12])
    for pair in range(3):
        a, b = cases[4 * pair : 4 * pair + 2], cases[4 * pair + 2 : 4 * pair + 4]
        for k in ("day_row", "dr_start", "dr_duration", "dr_limit", "T_init"):
            assert torch.equal(a[k], b[k]), k
    assert not torch.equal(cases[0:2]["T_init"], cases[4:6]["T_init"])  # pairs differ
    res = es.evaluate(env)
    assert res.fitness.shape == (6,) and torch.isfinite(res.fitness).all()
    assert res.env_steps == 6 * 2 * 288
    # same generation → same cases and fitness (regenerated, not stored)
    torch.testing.assert_close(es.evaluate(env).fitness, res.fitness)


# ------------------------------------------------------------------------ Adam / state
@pytest.mark.parametrize(
    "make_mine, make_ref, first_scale",
    [
        (lambda p: TensorDictAdam(p, lr=1e-2), lambda ref: torch.optim.Adam(ref, lr=1e-2), 1.0),
        # SGD with momentum as OpenAI-ES has it: v ← μ v + (1-μ) g, θ ← θ - α v; torch's SGD with
        # dampening μ is the same except that it starts its buffer at g (OpenAI-ES at (1 - μ) g)
        (
            lambda p: TensorDictSGD(p, lr=0.3, momentum=0.9),
            lambda ref: torch.optim.SGD(ref, lr=0.3, momentum=0.9, dampening=0.9),
            0.1,
        ),
    ],
    ids=["adam", "sgd-momentum"],
)
def test_optimizer_matches_torch(make_mine, make_ref, first_scale):
    p = TensorDict({"w": torch.randn(5, 3), "b": torch.randn(3)})
    ref = [p.get("w").clone().requires_grad_(), p.get("b").clone().requires_grad_()]
    opt = make_ref(ref)
    mine = make_mine(p)
    for i in range(20):
        g = TensorDict({"w": torch.randn(5, 3), "b": torch.randn(3)})
        scale = first_scale if i == 0 else 1.0
        ref[0].grad, ref[1].grad = g.get("w").clone() * scale, g.get("b").clone() * scale
        opt.step()
        mine.step(p, g)
    torch.testing.assert_close(p.get("w"), ref[0].detach(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(p.get("b"), ref[1].detach(), rtol=1e-5, atol=1e-6)


def test_state_roundtrip_continues_exactly_and_loads_weights_only():
    task = TrackingTask(episode_steps=4)
    a = small_es(population=6, seed=7)
    for _ in range(2):
        a.step(task)
    buf = io.BytesIO()
    torch.save(a.state_dict(), buf)
    buf.seek(0)
    state = torch.load(buf, weights_only=True)
    b = small_es(population=6, seed=99)  # different init, same ES config except...
    with pytest.raises(ValueError, match="seed"):
        b.load_state_dict(state)
    b = small_es(population=6, seed=7)
    b.load_state_dict(state)
    assert b.fingerprint() == a.fingerprint()
    for _ in range(2):
        a.step(task)
        b.step(task)
    assert b.fingerprint() == a.fingerprint()
    assert torch.equal(flat(a.center), flat(b.center))


def test_update_is_bitwise_independent_of_thread_count():
    """Replicas on processes with different thread counts stay identical (Ray backend)."""
    fit = torch.randn(64)
    prints = []
    n0 = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            es = OpenAIES(PolicyMLP(seed=0), ESConfig(population_size=64, seed=1))
            es.update(fit)
            es.update(fit.flip(0))
            prints.append(es.fingerprint())
    finally:
        torch.set_num_threads(n0)
    assert prints[0] == prints[1]


def test_fingerprint_tracks_the_state():
    es = small_es()
    f0 = es.fingerprint()
    es.update(torch.randn(8))
    assert es.fingerprint() != f0
