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
5. Adam step on ``-ĝ + λ θ`` (L2 weight decay ``λ = l2_coeff``), ``g ← g + 1``.

The algorithm state is ``(θ, Adam m, v, t, g)`` plus the fitness of the last update; every
random draw is a function of ``(seed, g, index)``, so a checkpoint of that state resumes a
run exactly, and any process can evaluate any slice of pairs (the Ray backend).
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass
from typing import Any, Protocol, runtime_checkable

import torch
from tensordict import TensorDict, TensorDictBase

from ..modules.policy import PolicyMLP
from .adam import TensorDictAdam
from .noise import NoiseLayout, cases_generator, pair_seeds
from .population import (
    member_noise,
    member_range,
    num_pairs,
    perturbed_params,
    population_policy,
    weighted_noise_sum,
)
from .shaping import shape_fitness

STATE_FORMAT = "torchrl_bldg.es/1"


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
    """Hyperparameters of OpenAI-ES.

    Attributes:
        population_size: members per generation ``P`` (paper: 683 workers); pairs = ``ceil(P/2)``.
        episodes_per_member: episodes ``E`` per member per generation (fitness = their mean return).
        sigma: perturbation scale σ (parameter units).
        lr: Adam step size α1 (paper 1e-2; fine-tuning ablation 5e-6, 1e-5, 1e-6).
        l2_coeff: L2 weight decay λ (RLlib default 0.005).
        adam_beta1, adam_beta2, adam_eps: Adam constants.
        perturbation: ``"lowrank"`` (default; see :mod:`.noise`) or ``"dense"`` (i.i.d. Gaussian).
        rank: rank ``r`` of the lowrank perturbation of each layer.
        fitness_shaping: ``"centered_rank"`` or ``"none"``.
        seed: run seed (noise and training cases derive from it).
    """

    population_size: int = 256
    episodes_per_member: int = 1
    sigma: float = 0.02
    lr: float = 1e-2
    l2_coeff: float = 0.005
    adam_beta1: float = 0.9
    adam_beta2: float = 0.999
    adam_eps: float = 1e-8
    perturbation: str = "lowrank"
    rank: int = 1
    fitness_shaping: str = "centered_rank"
    seed: int = 0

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
        if self.fitness_shaping not in ("centered_rank", "none"):
            raise ValueError(f"fitness_shaping={self.fitness_shaping!r}: use 'centered_rank' or 'none'")


@dataclass
class PopulationResult:
    """Evaluation of members ``members`` of one generation.

    Attributes:
        generation: the generation evaluated.
        members: member indices (a ``range``).
        fitness: ``(M,)`` mean episodic return per member.
        episodes: TensorDict, batch ``[M·E]`` (member-major) of the task's episode sums.
        env_steps: environment steps taken (``M · E · episode_steps``).
    """

    generation: int
    members: range
    fitness: torch.Tensor
    episodes: TensorDictBase
    env_steps: int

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
        self.policy = policy.requires_grad_(False)
        self.config = config
        self.layout = NoiseLayout(config.perturbation, int(config.rank), tuple(policy.layer_shapes()))
        self.center: TensorDictBase = TensorDict.from_module(policy)
        self.optimizer = TensorDictAdam(self.center, config.lr, config.adam_beta1, config.adam_beta2, config.adam_eps)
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
        return perturbed_params(self.center, self.member_noise(g, lo, hi), self.layout, self.config.sigma)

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
        g = self.generation if generation is None else int(generation)
        lo, hi = pair_range if pair_range is not None else (0, self.n_pairs)
        if not (0 <= lo < hi <= self.n_pairs):
            raise ValueError(f"pair range [{lo}, {hi}) outside [0, {self.n_pairs})")
        members = member_range(self.population_size, lo, hi)
        e = self.episodes_per_member
        noise = self.member_noise(g, lo, hi)
        cases = self.member_cases(self.generation_cases(task, g), members)
        act = population_policy(self.policy, noise, self.layout, self.config.sigma, e, path or self.default_path())
        with torch.no_grad():
            episodes = task.evaluate_policy(act, cases)
        ret = episodes.get("return").reshape(len(members), e).to(torch.float32)
        steps = int(getattr(task, "episode_steps", 288))
        return PopulationResult(g, members, ret.mean(1), episodes, len(members) * e * steps)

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
        w = shape_fitness(fitness.detach().to(torch.float32).cpu(), self.config.fitness_shaping)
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
        s = self.noise_weighted_sum(fitness, generation)
        return s * (1.0 / (self.population_size * self.config.sigma))

    @torch.no_grad()
    def update(self, fitness: torch.Tensor) -> dict[str, float]:
        """One ES step from the fitness ``(P,)`` of the current generation; advances ``generation``.

        Returns scalar statistics: fitness mean/std/min/max, ``grad_norm`` (of ``ĝ``),
        ``step_norm`` (‖Δθ‖), ``param_norm`` (‖θ‖) and ``update_ratio`` (‖Δθ‖/‖θ‖).
        """
        fitness = fitness.detach().to(torch.float32).cpu()
        g_sum = self.noise_weighted_sum(fitness)
        ghat = g_sum * (1.0 / self.population_size)
        grad = ghat * (-1.0)
        if self.config.l2_coeff > 0:
            grad = grad + self.center.detach() * self.config.l2_coeff
        step = self.optimizer.step(self.center, grad)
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
        }

    def step(self, task: EpisodicTask) -> tuple[PopulationResult, dict[str, float]]:
        """Evaluate the whole population locally and update (the local backend's generation)."""
        res = self.evaluate(task)
        return res, self.update(res.fitness)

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
        }

    def load_state_dict(self, state: dict[str, Any], lr: float | None = None) -> None:
        """Restore :meth:`state_dict`. The population layout must match (``lr`` may be overridden)."""
        if state.get("format") != STATE_FORMAT:
            raise ValueError(f"not an ES state (format {state.get('format')!r}, expected {STATE_FORMAT!r})")
        saved = state["config"]
        for key in ("population_size", "episodes_per_member", "perturbation", "rank", "seed", "sigma"):
            if saved.get(key) != getattr(self.config, key):
                raise ValueError(f"ES state has {key}={saved.get(key)!r}, this run has {getattr(self.config, key)!r}")
        self.policy.load_state_dict(state["policy"])
        self.optimizer.load_state_dict(state["optimizer"], lr=lr)
        self.generation = int(state["generation"])
        lf = state.get("last_fitness")
        self.last_fitness = None if lf is None else lf.clone()

    def fingerprint(self) -> str:
        """Hash of the exact bits of (θ, Adam m, v, t, generation): equal iff two replicas agree."""
        h = hashlib.blake2b(digest_size=16)
        h.update(f"{self.generation}/{self.optimizer.t}".encode())
        for td in (self.center, self.optimizer.m, self.optimizer.v):
            for key in sorted(td.keys(True, True)):
                t = td.get(key).detach().contiguous()
                h.update("/".join(key).encode())
                h.update(t.view(torch.uint8).numpy().tobytes() if t.numel() else b"")
        return h.hexdigest()


def _td_norm(td: TensorDictBase) -> float:
    tot = 0.0
    for t in td.values(include_nested=True, leaves_only=True):
        tot += float((t.double() ** 2).sum())
    return tot**0.5
