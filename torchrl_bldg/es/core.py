"""OpenAI-ES (Salimans et al. 2017) as RLlib ran it, on a population TensorDict (PROBLEM.md §4).

One generation ``g``:

1. pair ``k`` (``k < ceil(P/2)``) draws ``ε_k`` from ``derive_seed(seed, noise, g, k)``
   (:mod:`.noise`); member ``2k`` is ``θ + σ ε_k``, member ``2k+1`` is ``θ - σ ε_k``;
2. the generation's training cases (days, DR events, initial-state noise) are drawn from
   ``derive_seed(seed, cases, g)``; pair ``k`` gets cases ``[kE, (k+1)E)`` for *both* of its
   members (common random numbers: each antithetic pair is scored on the same days/events);
3. all members × E episodes run as one batched env rollout (``task.evaluate_policy``) with
   the vmapped population forward (:mod:`.population`); fitness = mean episodic return;
4. fitness shaping (centered ranks over the whole population), per-pair coefficients
   ``c_k = w_{2k} - w_{2k+1}``, ``ĝ = Σ_k c_k ε_k / P`` (RLlib/OpenAI convention: divided
   by the number of members, not by σ; the search-gradient estimate of ``∇J`` is ``ĝ/σ``);
   ``fitness_shaping="pair_rank"`` ranks the pair differences instead (see :func:`.shaping.pair_ranks`);
5. Adam (or SGD with momentum, ``optimizer="sgd"``) step on ``-ĝ + λ θ`` (L2 weight decay
   ``λ = l2_coeff``), ``g ← g + 1``.

The step size and σ may follow a schedule over ``schedule_generations`` (``lr_schedule``,
``sigma_schedule``: constant, linear or cosine decay to a fraction of the start value); both are
functions of ``g`` only. Each update also reports the gradient's signal-to-noise: the spread of
fitness between the two members of a pair (the perturbation's effect, on the same days) against
the spread of the pair means (the days' effect), ``es/snr``.

With a running observation normalizer in the policy (``PolicyMLP(obs_norm=True)``, RLlib's
MeanStdFilter) every observation a generation's population saw enters running sums
(:attr:`PopulationResult.obs_sums`, added over the Ray backend's slices), and after the update the
policy's ``obs_mean`` / ``obs_std`` become their mean and standard deviation (floored at
:data:`OBS_STD_FLOOR`); the sums are part of the state. A policy whose normalizer is already
trained (ES fine-tuning from a saved policy) keeps it fixed, as PPO and DPC do.

The algorithm state is ``(θ, optimizer moments, t, g)`` plus the fitness of the last update; every
random draw is a function of ``(seed, g, index)``, so a checkpoint of that state resumes a
run exactly, and any process can evaluate any slice of pairs (the Ray backend).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, replace
from typing import Any, Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase

from ..modules.policy import PolicyMLP, check_obs_spec
from ..modules.schedules import SCHEDULES, scheduled
from .noise import NoiseLayout, cases_generator, pair_seeds
from .optim import TensorDictAdam, TensorDictSGD
from .population import (
    member_noise,
    member_range,
    num_pairs,
    perturbed_params,
    population_policy,
    weighted_noise_sum,
)
from .shaping import pair_ranks, shape_fitness

STATE_FORMAT = "torchrl_bldg.es/1"
#: smallest standard deviation of the running observation normalizer (in the env's normalized units)
OBS_STD_FLOOR = 0.01


@runtime_checkable
class EpisodicTask(Protocol):
    """What ES needs from an environment (``BuildingEnv`` implements it).

    ``sample_cases(n, generator)`` → cases TensorDict, batch ``[n]``;
    ``evaluate_policy(policy, cases)`` runs ``policy: (n, obs_dim) → (n, 6)`` on those
    cases and returns a TensorDict, batch ``[n]``, with at least ``"return"`` (episode sum
    of rewards). ``episode_steps`` (optional attribute) = steps per episode (default 288).
    """

    def sample_cases(self, n: int, generator: torch.Generator | None = None) -> TensorDictBase: ...

    def evaluate_policy(
        self, policy: Callable[[torch.Tensor], torch.Tensor], cases: TensorDictBase | None = None
    ) -> TensorDictBase: ...


@dataclass
class ESConfig:
    """Hyperparameters of OpenAI-ES (each field's comment: its meaning and units)."""

    population_size: int = 256  # members per generation P (paper: 683 workers); ceil(P/2) antithetic pairs
    # training days per member (shared by both members of a pair: common random numbers); fitness = their mean return
    episodes_per_member: int = 1
    sigma: float = 0.02  # perturbation scale (parameter units)
    lr: float = 1e-2  # Adam step size alpha_1 (paper: 1e-2; sgd: its step size; fine-tuning ablation: 5e-6, 1e-5, 1e-6)
    l2_coeff: float = 0.005  # L2 weight decay (RLlib default)
    adam_beta1: float = 0.9  # Adam beta1
    adam_beta2: float = 0.999  # Adam beta2
    adam_eps: float = 1e-8  # Adam epsilon
    optimizer: str = "adam"  # adam (RLlib ES) | sgd (SGD with momentum, OpenAI-ES)
    momentum: float = 0.9  # sgd only (OpenAI-ES: 0.9)
    # constant | linear | cosine: decay from lr at generation 0 to lr_final x lr at schedule_generations (held after)
    lr_schedule: str = "constant"
    lr_final: float = 0.1  # the schedule's end lr as a fraction of lr, in (0, 1]
    sigma_schedule: str = "constant"  # constant | linear | cosine: as lr_schedule, for sigma
    sigma_final: float = 0.5  # the schedule's end sigma as a fraction of sigma, in (0, 1]
    # generations a decaying schedule spans; 0: no schedule (only with constant schedules; the recipes read 0 as
    # train.generations)
    schedule_generations: int = 0
    perturbation: str = "lowrank"  # lowrank (rank-r factors per layer, fused vmap path; .noise) | dense (iid Gaussian)
    rank: int = 1  # rank r of each layer's lowrank perturbation
    # centered_rank (ranks over the population) | pair_rank (signed ranks of the antithetic pair differences) | none
    fitness_shaping: str = "centered_rank"
    seed: int = 0  # run seed: the noise and the training cases derive from it

    def __post_init__(self) -> None:
        """Range checks; messages name the field as ``field=value: why``."""
        if self.population_size < 2:
            raise ValueError(f"population_size={self.population_size}: must be >= 2 (antithetic pairs)")
        if self.episodes_per_member < 1:
            raise ValueError(f"episodes_per_member={self.episodes_per_member}: must be >= 1")
        for k in ("sigma", "lr", "adam_eps"):
            if not 0 < getattr(self, k) < math.inf:
                raise ValueError(f"{k}={getattr(self, k)}: must be a finite number > 0")
        if not 0 <= self.l2_coeff < math.inf:
            raise ValueError(f"l2_coeff={self.l2_coeff}: must be a finite number >= 0")
        for k in ("adam_beta1", "adam_beta2"):
            if not 0 <= getattr(self, k) < 1:
                raise ValueError(f"{k}={getattr(self, k)}: must be in [0, 1)")
        if self.perturbation not in ("lowrank", "dense"):
            raise ValueError(f"perturbation={self.perturbation!r}: use 'lowrank' or 'dense'")
        if self.rank < 1:
            raise ValueError(f"rank={self.rank}: must be >= 1")
        if self.fitness_shaping not in SHAPINGS:
            raise ValueError(f"fitness_shaping={self.fitness_shaping!r}: use one of {', '.join(SHAPINGS)}")
        if self.optimizer not in ("adam", "sgd"):
            raise ValueError(f"optimizer={self.optimizer!r}: use 'adam' or 'sgd'")
        if not 0 <= self.momentum < 1:
            raise ValueError(f"momentum={self.momentum}: must be in [0, 1)")
        for k in ("lr", "sigma"):
            sched, final = getattr(self, f"{k}_schedule"), getattr(self, f"{k}_final")
            if sched not in SCHEDULES:
                raise ValueError(f"{k}_schedule={sched!r}: use one of {', '.join(SCHEDULES)}")
            if not 0 < final <= 1:
                raise ValueError(f"{k}_final={final}: must be in (0, 1] (a fraction of {k})")
        if self.schedule_generations < 0:
            raise ValueError(f"schedule_generations={self.schedule_generations}: must be >= 0")

    def lr_at(self, generation: int) -> float:
        """Step size of the update that ends ``generation``."""
        return scheduled(self.lr, self.lr_schedule, self.lr_final, generation, self.schedule_generations)

    def sigma_at(self, generation: int) -> float:
        """Perturbation scale of ``generation``'s members."""
        return scheduled(self.sigma, self.sigma_schedule, self.sigma_final, generation, self.schedule_generations)


SHAPINGS = ("centered_rank", "pair_rank", "none")


@dataclass
class PopulationResult:
    """Evaluation of members ``members`` of one generation.

    Attributes:
        generation: the generation evaluated.
        members: member indices (a ``range``).
        fitness: ``(M,)`` mean episodic return per member.
        episodes: TensorDict, batch ``[M·E]`` (member-major) of the task's episode sums.
        env_steps: environment steps taken (``M · E · episode_steps``).
        obs_sums: ``(3, obs_dim)`` float64 count, Σx, Σx² of every observation the members saw
            (a policy with a running observation normalizer only; else None).
    """

    generation: int
    members: range
    fitness: torch.Tensor
    episodes: TensorDictBase
    env_steps: int
    obs_sums: torch.Tensor | None = None

    @staticmethod
    def concat(parts: list["PopulationResult"]) -> "PopulationResult":
        """Join slices (in member order) into one result."""
        parts = sorted(parts, key=lambda r: r.members.start)
        for a, b in zip(parts[:-1], parts[1:]):
            if a.members.stop != b.members.start or a.generation != b.generation:
                raise ValueError("population slices are not contiguous or mix generations")
        return PopulationResult(
            generation=parts[0].generation,
            members=range(parts[0].members.start, parts[-1].members.stop),
            fitness=torch.cat([p.fitness for p in parts]),
            episodes=torch.cat([p.episodes for p in parts]),
            env_steps=sum(p.env_steps for p in parts),
            obs_sums=None if parts[0].obs_sums is None else sum(p.obs_sums for p in parts),
        )


class OpenAIES:
    """OpenAI-ES state and operations on a :class:`PolicyMLP` center.

    The policy module's own parameters *are* the center θ (``self.center`` is the live
    ``TensorDict.from_module(policy)``); ``policy`` is the deterministic center policy at
    any time.

    Args:
        policy: the network (its current weights are the initial center; fine-tuning
            starts from a loaded policy). ES owns it from here: ``requires_grad`` is turned
            off and updates write into its parameters in place.
        config: :class:`ESConfig`.
    """

    def __init__(self, policy: PolicyMLP, config: ESConfig) -> None:
        for k in ("lr", "sigma"):
            if getattr(config, f"{k}_schedule") != "constant" and config.schedule_generations < 1:
                raise ValueError(
                    f"es.{k}_schedule={getattr(config, f'{k}_schedule')!r} needs es.schedule_generations >= 1 "
                    "(the generations the schedule spans)"
                )
        self.policy = policy.requires_grad_(False)
        self.config = config
        self.layout = NoiseLayout(config.perturbation, int(config.rank), tuple(policy.layer_shapes()))
        # the centre θ: the policy's parameters (a live view); a normalizer's buffers are not searched
        self.center: TensorDictBase = TensorDict.from_module(policy)
        self.obs_stats: dict[str, torch.Tensor] | None = None
        if policy.obs_norm:
            self.center = self.center.exclude("obs_mean", "obs_std")
            fresh = bool((policy.obs_mean == 0).all() and (policy.obs_std == 1).all())
            if fresh:  # a loaded normalizer (fine-tuning) stays as it was trained: frozen, like PPO and DPC keep it
                zeros = torch.zeros(policy.obs_dim, dtype=torch.float64)
                #: running sums of the observations seen: count, Σx, Σx² (float64); None: no normalizer or frozen
                self.obs_stats = {"count": zeros[:1].clone(), "sum": zeros, "sumsq": zeros.clone()}
        else:
            self.obs_stats = None
        #: the observation sums used by the most recent update (what a replica needs to follow it)
        self.last_obs_sums: torch.Tensor | None = None
        if config.optimizer == "sgd":
            self.optimizer = TensorDictSGD(self.center, config.lr, config.momentum)
        else:
            self.optimizer = TensorDictAdam(
                self.center, config.lr, config.adam_beta1, config.adam_beta2, config.adam_eps
            )
        self.generation: int = 0
        self.n_pairs: int = num_pairs(config.population_size)
        #: fitness ``(P,)`` used by the most recent update (what a replica needs to follow it)
        self.last_fitness: torch.Tensor | None = None

    # ------------------------------------------------------------------ sizes
    @property
    def population_size(self) -> int:
        return self.config.population_size

    @property
    def episodes_per_member(self) -> int:
        return self.config.episodes_per_member

    def default_path(self) -> str:
        """Evaluation path used by :meth:`evaluate`: fused ``"lowrank"`` or ``"dense"`` vmap."""
        return "lowrank" if self.layout.mode == "lowrank" else "dense"

    # ------------------------------------------------------------------ noise / cases
    def pair_noise(self, generation: int, pair_lo: int, pair_hi: int) -> TensorDict:
        """Standard-normal noise of pairs ``[pair_lo, pair_hi)`` of ``generation`` (batch ``[K]``)."""
        return self.layout.generate(pair_seeds(self.config.seed, generation, range(pair_lo, pair_hi)))

    def member_noise(self, generation: int, pair_lo: int, pair_hi: int) -> TensorDict:
        """Signed member noise of those pairs (batch ``[M]``)."""
        members = member_range(self.population_size, pair_lo, pair_hi)
        return member_noise(self.pair_noise(generation, pair_lo, pair_hi), self.layout, members, pair_lo)

    def member_params(self, generation: int | None = None, pair_range: tuple[int, int] | None = None) -> TensorDict:
        """Explicit member parameters ``θ ± σ ε`` (batch ``[M]``, structure of ``self.center``)."""
        g = self.generation if generation is None else generation
        lo, hi = pair_range if pair_range is not None else (0, self.n_pairs)
        return perturbed_params(self.center, self.member_noise(g, lo, hi), self.layout, self.config.sigma_at(g))

    def generation_cases(self, task: EpisodicTask, generation: int) -> TensorDictBase:
        """All training cases of ``generation``: batch ``[n_pairs · E]``, pair-major."""
        return task.sample_cases(self.n_pairs * self.episodes_per_member, cases_generator(self.config.seed, generation))

    def member_cases(self, cases: TensorDictBase, members: range) -> TensorDictBase:
        """Cases of these members, batch ``[M · E]``: both members of a pair share the pair's E cases."""
        e = self.episodes_per_member
        pairs = torch.arange(members.start, members.stop) // 2
        return cases.reshape(self.n_pairs, e)[pairs].reshape(-1)

    # ------------------------------------------------------------------ evaluation
    def evaluate(
        self,
        task: EpisodicTask,
        pair_range: tuple[int, int] | None = None,
        generation: int | None = None,
        path: str | None = None,
    ) -> PopulationResult:
        """Evaluate pairs ``pair_range`` (default: all) of ``generation`` (default: current).

        One batched rollout of ``M · E`` episodes; ``path`` selects the population forward
        (``"lowrank"``, ``"dense"``, ``"loop"``; default :meth:`default_path`).
        """
        if (spec := getattr(task, "obs_spec", None)) is not None:  # a building task: the policy reads its observation
            check_obs_spec(self.policy, spec, "the ES policy", "the task")
        g = self.generation if generation is None else int(generation)
        lo, hi = pair_range if pair_range is not None else (0, self.n_pairs)
        if not (0 <= lo < hi <= self.n_pairs):
            raise ValueError(f"pair range [{lo}, {hi}) outside [0, {self.n_pairs})")
        members = member_range(self.population_size, lo, hi)
        e = self.episodes_per_member
        noise = self.member_noise(g, lo, hi)
        cases = self.member_cases(self.generation_cases(task, g), members)
        sigma = self.config.sigma_at(g)
        act = population_policy(self.policy, noise, self.layout, sigma, e, path or self.default_path())
        sums = None
        if self.obs_stats is not None:
            sums = torch.zeros(3, self.policy.obs_dim, dtype=torch.float64)
            act = _recording(act, sums)
        with torch.no_grad():
            episodes = task.evaluate_policy(act, cases)
        ret = episodes.get("return").reshape(len(members), e).to(torch.float32)
        steps = int(getattr(task, "episode_steps", 288))
        return PopulationResult(g, members, ret.mean(1), episodes, len(members) * e * steps, sums)

    def _fold_observations(self, sums: torch.Tensor) -> None:
        """Add a generation's observation sums to the running ones and set the policy's normalizer."""
        st = self.obs_stats
        st["count"] += sums[0, 0]
        st["sum"] += sums[1]
        st["sumsq"] += sums[2]
        n = float(st["count"][0])
        if n < 2:
            return
        mean = st["sum"] / n
        var = (st["sumsq"] / n - mean * mean).clamp_min(0.0)
        self.policy.obs_mean.copy_(mean.to(self.policy.obs_mean.dtype))
        self.policy.obs_std.copy_(var.sqrt().clamp_min(OBS_STD_FLOOR).to(self.policy.obs_std.dtype))

    def evaluate_params(
        self,
        fitness_fn: Callable[[TensorDictBase], torch.Tensor],
        pair_range: tuple[int, int] | None = None,
        generation: int | None = None,
    ) -> torch.Tensor:
        """Fitness of explicit member parameters for a generic objective (tests, toy problems).

        Args:
            fitness_fn: ``member params (batch [M]) → (M,)`` fitness (higher is better).
        """
        return fitness_fn(self.member_params(generation, pair_range)).to(torch.float32)

    # ------------------------------------------------------------------ update
    def pair_coefficients(self, fitness: torch.Tensor) -> torch.Tensor:
        """Shaped fitness → ``(n_pairs,)`` coefficients ``w_{2k} - w_{2k+1}`` (``w_{2k}`` for a singleton)."""
        p = self.population_size
        if fitness.shape != (p,):
            raise ValueError(f"fitness must have shape ({p},), got {tuple(fitness.shape)}")
        fitness = fitness.detach().to(torch.float32).cpu()
        if self.config.fitness_shaping == "pair_rank":
            c = torch.zeros(self.n_pairs)
            c[: p // 2] = pair_ranks(fitness[0 : p - p % 2 : 2] - fitness[1 : p - p % 2 : 2])
            return c
        w = shape_fitness(fitness, self.config.fitness_shaping)
        pos = w[0::2]
        neg = torch.zeros_like(pos)
        neg[: p // 2] = w[1::2]
        return pos - neg

    def noise_weighted_sum(self, fitness: torch.Tensor, generation: int | None = None) -> TensorDictBase:
        """``Σ_k c_k ε_k`` for the shaped fitness (structure of the center)."""
        g = self.generation if generation is None else generation
        coeffs = self.pair_coefficients(fitness)
        return weighted_noise_sum(self.pair_noise(g, 0, self.n_pairs), coeffs, self.layout, self.center)

    def search_gradient(self, fitness: torch.Tensor, generation: int | None = None) -> TensorDictBase:
        """Estimate of ``∇_θ E[F(θ + σε)]`` from member fitness: ``Σ_k c_k ε_k / (P σ)``.

        With ``fitness_shaping="none"`` this is the plain antithetic estimator
        ``(1/P) Σ_k (F_k⁺ - F_k⁻) ε_k / σ`` — unbiased for the smoothed objective.
        """
        g = self.generation if generation is None else generation
        s = self.noise_weighted_sum(fitness, g)
        return s * (1.0 / (self.population_size * self.config.sigma_at(g)))

    @torch.no_grad()
    def update(self, fitness: torch.Tensor, obs_sums: torch.Tensor | None = None) -> dict[str, float]:
        """One ES step from the fitness ``(P,)`` of the current generation; advances ``generation``.

        ``obs_sums``: the generation's :attr:`PopulationResult.obs_sums` (needed, and only used,
        with a running observation normalizer in the policy).

        Returns scalar statistics: fitness mean/std/min/max, ``grad_norm`` (of ``ĝ``),
        ``step_norm`` (‖Δθ‖), ``param_norm`` (‖θ‖), ``update_ratio`` (‖Δθ‖/‖θ‖), the
        generation's ``lr`` and ``sigma``, and the signal-to-noise of :func:`pair_spread`
        (``member_spread``, ``day_spread``, ``snr``).
        """
        fitness = fitness.detach().to(torch.float32).cpu()
        if self.obs_stats is not None and obs_sums is None:
            raise ValueError(
                "the policy has a running observation normalizer (policy.obs_norm): update(fitness, obs_sums) "
                "needs the generation's observation sums (PopulationResult.obs_sums)"
            )
        self.optimizer.lr = self.config.lr_at(self.generation)
        sigma = self.config.sigma_at(self.generation)
        g_sum = self.noise_weighted_sum(fitness)
        ghat = g_sum * (1.0 / self.population_size)
        grad = ghat * (-1.0)
        if self.config.l2_coeff > 0:
            grad = grad + self.center.detach() * self.config.l2_coeff
        step = self.optimizer.step(self.center, grad)
        if self.obs_stats is not None:
            obs_sums = obs_sums.detach().to(torch.float64).cpu()
            self._fold_observations(obs_sums)
            self.last_obs_sums = obs_sums.clone()
        self.generation += 1
        self.last_fitness = fitness.clone()
        p_norm = _td_norm(self.center)
        s_norm = _td_norm(step)
        return {
            "fitness_mean": float(fitness.mean()),
            "fitness_std": float(fitness.std()) if fitness.numel() > 1 else 0.0,
            "fitness_max": float(fitness.max()),
            "fitness_min": float(fitness.min()),
            "grad_norm": _td_norm(ghat),
            "step_norm": s_norm,
            "param_norm": p_norm,
            "update_ratio": s_norm / max(p_norm, 1e-12),
            "lr": self.optimizer.lr,
            "sigma": sigma,
            **pair_spread(fitness),
        }

    def step(self, task: EpisodicTask) -> tuple[PopulationResult, dict[str, float]]:
        """Evaluate the whole population locally and update (the local backend's generation)."""
        res = self.evaluate(task)
        return res, self.update(res.fitness, res.obs_sums)

    # ------------------------------------------------------------------ state
    def state_dict(self) -> dict[str, Any]:
        """Everything needed to continue exactly: center, Adam state, generation, config.

        Plain tensors / numbers / strings only (``torch.load(weights_only=True)`` loads it).
        """
        return {
            "format": STATE_FORMAT,
            "generation": self.generation,
            "policy": {k: v.detach().clone() for k, v in self.policy.state_dict().items()},
            "policy_config": self.policy.config(),
            "optimizer": self.optimizer.state_dict(),
            "config": asdict(self.config),
            "last_fitness": None if self.last_fitness is None else self.last_fitness.clone(),
            "obs_stats": None if self.obs_stats is None else {k: v.clone() for k, v in self.obs_stats.items()},
            "last_obs_sums": None if self.last_obs_sums is None else self.last_obs_sums.clone(),
        }

    def load_state_dict(self, state: dict[str, Any], lr: float | None = None) -> None:
        """Restore :meth:`state_dict`. The population layout must match (``lr`` may be overridden)."""
        if state.get("format") != STATE_FORMAT:
            raise ValueError(f"not an ES state (format {state.get('format')!r}, expected {STATE_FORMAT!r})")
        saved = state["config"]
        for key in (
            "population_size",
            "episodes_per_member",
            "perturbation",
            "rank",
            "seed",
            "sigma",
            "sigma_schedule",
            "sigma_final",
            "schedule_generations",
            "optimizer",
        ):
            # states written before schedules and SGD existed hold the defaults of those keys
            if saved.get(key, asdict(ESConfig())[key]) != getattr(self.config, key):
                hint = (
                    f" (a decaying schedule spans the run it was started with: pass es.schedule_generations="
                    f"{saved.get(key)} to continue it)"
                    if key == "schedule_generations"
                    else ""
                )
                raise ValueError(
                    f"ES state has {key}={saved.get(key)!r}, this run has {getattr(self.config, key)!r}{hint}"
                )
        saved_stats = state.get("obs_stats")
        if saved_stats is not None and not self.policy.obs_norm:
            raise ValueError(
                "ES state has running observation statistics, this run's policy has no normalizer (policy.obs_norm)"
            )
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"], lr=lr)
        if lr is not None:
            self.config = replace(self.config, lr=float(lr))
        self.generation = int(state["generation"])
        lf = state.get("last_fitness")
        self.last_fitness = None if lf is None else lf.clone()
        # the saved run's mode: statistics that follow the observations, or a frozen (loaded) normalizer
        self.obs_stats = None if saved_stats is None else {k: v.clone() for k, v in saved_stats.items()}
        ls = state.get("last_obs_sums")
        self.last_obs_sums = None if ls is None else ls.clone()

    def fingerprint(self) -> str:
        """Hash of the exact bits of (θ, Adam m, v, t, generation): equal iff two replicas agree."""
        h = hashlib.blake2b(digest_size=16)
        h.update(f"{self.generation}/{self.optimizer.t}".encode())
        tds = [self.center, *self.optimizer.moments()]
        if self.obs_stats is not None:
            tds.append(TensorDict(self.obs_stats, []))
        for td in tds:
            for key in sorted(td.keys(True, True)):
                t = td.get(key).detach().contiguous()
                h.update("/".join(key).encode())
                h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        return h.hexdigest()


def _recording(
    act: Callable[[torch.Tensor], torch.Tensor], sums: torch.Tensor
) -> Callable[[torch.Tensor], torch.Tensor]:
    """``act`` that also adds each observation batch's count, Σx, Σx² (float64) to ``sums`` ``(3, obs_dim)``."""

    def recording(obs: torch.Tensor) -> torch.Tensor:
        x = obs.detach().reshape(-1, obs.shape[-1]).double()
        sums[0] += x.shape[0]
        sums[1] += x.sum(0)
        sums[2] += (x * x).sum(0)
        return act(obs)

    return recording


def pair_spread(fitness: torch.Tensor) -> dict[str, float]:
    """The search gradient's signal-to-noise from one generation's fitness ``(P,)``.

    Over the complete antithetic pairs ``k``: ``member_spread`` = RMS of ``(F⁺_k - F⁻_k)/2``
    (the perturbation's effect: both members ran the same days), ``day_spread`` = std of the
    pair means ``(F⁺_k + F⁻_k)/2`` (mostly the effect of the pairs' different days), and
    ``snr = member_spread / day_spread``. A small ``snr`` means centered ranks over the whole
    population mostly rank days, not perturbations.
    """
    k = fitness.numel() // 2
    if k < 2:
        return {"member_spread": 0.0, "day_spread": 0.0, "snr": 0.0}
    f = fitness[: 2 * k].double()
    half_diff, mean = (f[0::2] - f[1::2]) / 2, (f[0::2] + f[1::2]) / 2
    member, day = float(half_diff.square().mean().sqrt()), float(mean.std())
    return {"member_spread": member, "day_spread": day, "snr": member / day if day > 0 else math.inf}


def _td_norm(td: TensorDictBase) -> float:
    tot = 0.0
    for t in td.values(include_nested=True, leaves_only=True):
        tot += float((t.double() ** 2).sum())
    return tot**0.5
