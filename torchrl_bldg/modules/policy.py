"""The shared policy network of both learning stages (PROBLEM.md §4, paper §V-A).

:class:`PolicyMLP` is the paper's MLP ``[108, 256, 128, 128, 64, 64, 32, 16, out]`` with
``tanh`` after the input layer and every hidden layer and no output activation:

* ``out = 6``: the deterministic ES policy — normalized action ``a ∈ [-1, 1]^6``
  (``[ṁ1..ṁ5, T_da]``, see :mod:`torchrl_bldg.building.actions`), clipped to the box;
* ``out = 12``: the loc/scale network of a PPO actor — ``[loc (6) | scale parameter (6)]``,
  to be split by ``tensordict.nn.NormalParamExtractor``;
* ``out = 1``: a value network built on the same hidden layers.

Every instance has the same parameter names (``layers.0 … layers.7``), so ES → PPO
transfer is a copy of ``layers.0..6`` plus rows ``0:6`` of ``layers.7`` (:func:`copy_es_weights`).

A policy knows the observation it reads: ``obs`` (an
:class:`~torchrl_bldg.envs.layout.ObservationSpec`, ``policy.obs_spec``; its ``dim`` is the input
size). Its config (a policy file's record) holds it only when it is not the paper's (``"obs"``,
absent = the default: every older file is a default-spec policy); :func:`check_obs_spec` is the
one check that a policy reads the observation of an env (an error naming both specs).

``obs_norm=True`` adds a running observation normalizer in front of the first layer (RLlib
ES's ``MeanStdFilter``): buffers ``obs_mean`` / ``obs_std`` (not parameters: ES does not perturb
them), ``x → clamp((x - obs_mean) / obs_std, ±OBS_NORM_CLIP)``; ES sets them from the running
statistics of every observation its population saw (:class:`torchrl_bldg.es.core.OpenAIES`).
They start at 0 / 1, so a fresh normalized policy is the plain one.

The class also carries the *fused low-rank perturbed* forward used by the ES population
(:meth:`PolicyMLP.perturbed_forward`): for a member with per-layer factors ``U, V, v`` the
layer computes ``h Wᵀ + b + (h V + v) Uᵀ`` with the *shared* center weights ``W, b``,
which under :func:`torch.vmap` becomes one shared matmul over the whole population plus
cheap per-member terms (see :mod:`torchrl_bldg.es.population`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn
from torch.nn import functional as F

from ..building import constants as C
from ..building.actions import to_physical
from ..envs.layout import DEFAULT_OBS, ObservationSpec

#: paper's hidden layer widths
HIDDEN_SIZES: tuple[int, ...] = (256, 128, 128, 64, 64, 32, 16)
#: observation size of the default spec (PROBLEM.md §3); a policy's own is ``obs_spec.dim``
OBS_DIM: int = DEFAULT_OBS.dim
#: normalized action size
ACTION_DIM: int = C.ACTION_DIM
#: bound of a running-normalized input (RLlib's MeanStdFilter clips at 10)
OBS_NORM_CLIP: float = 5.0


@dataclass
class PolicyConfig:
    """The ``policy:`` section of a recipe: the shared MLP (``PolicyMLP(out_dim=6, **fields)``)."""

    # hidden widths (paper: 256, 128, 128, 64, 64, 32, 16): the MLP [108, *hidden, 6], tanh
    hidden: list[int] = field(default_factory=lambda: list(HIDDEN_SIZES))
    init: str = "normc"  # normc (RLlib ES: unit-norm rows, output rows of norm output_std, zero biases) | torch
    output_std: float = 0.01  # row norm of the output layer (small: start near the middle of the action box)
    # a running observation normalizer (RLlib MeanStdFilter) before the first layer, set by ES from every observation
    # the population saw (kept fixed by ES fine-tuning, PPO and DPC); false: the paper's fixed affine one only
    obs_norm: bool = False
    # initial action (the output bias): center (of the action box, the paper's) | rule-based (the rule-based
    # controller's mean action on the validation days)
    init_action: str = "center"

    def __post_init__(self) -> None:
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"hidden={list(self.hidden)}: expected a non-empty list of positive widths")
        if self.init not in ("normc", "torch"):
            raise ValueError(f"init={self.init!r}: use 'normc' or 'torch'")
        if not self.output_std > 0:
            raise ValueError(f"output_std={self.output_std}: must be > 0")
        if self.init_action not in ("center", "rule-based"):
            raise ValueError(f"init_action={self.init_action!r}: use 'center' or 'rule-based'")


def normc_(weight: torch.Tensor, std: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """RLlib/OpenAI-ES ``normc`` initializer, in place: Gaussian rows of Euclidean norm ``std``.

    Args:
        weight: ``(out, in)`` weight of a linear layer (each row = one unit's incoming weights).
        std: norm of each row.
    """
    with torch.no_grad():
        w = torch.randn(weight.shape, generator=generator, dtype=weight.dtype, device=weight.device)
        w *= std / w.norm(dim=1, keepdim=True).clamp_min(1e-12)
        weight.copy_(w)
    return weight


class PolicyMLP(nn.Module):
    """MLP ``[obs_dim, *hidden, out_dim]``, tanh on input/hidden layers, linear output.

    Args:
        out_dim: 6 (ES policy), 12 (PPO loc/scale) or 1 (value).
        obs_dim: input size (default ``obs``'s ``dim``: 108 for the paper's observation; another
            size without ``obs``: a network of no building observation, e.g. the ES toy task).
        obs: the building observation it reads (:class:`~torchrl_bldg.envs.layout.ObservationSpec`
            or its fields; default the paper's); ``obs_dim`` must then be its ``dim``.
        hidden: hidden widths (paper: ``(256, 128, 128, 64, 64, 32, 16)``).
        init: ``"normc"`` (RLlib ES: rows of norm 1, output rows of norm ``output_std``,
            zero biases) or ``"torch"`` (PyTorch's default ``nn.Linear`` init).
        output_std: row norm of the output layer under ``"normc"`` (small: start near the
            middle of the action box).
        seed: if given, the initialization uses its own generator (reproducible without
            touching the global RNG).
        obs_norm: a running observation normalizer before the first layer (buffers
            ``obs_mean``, ``obs_std``; see the module docstring).

    Shapes: ``forward(x)``: ``(..., obs_dim) → (..., out_dim)``.
    """

    def __init__(
        self,
        out_dim: int = ACTION_DIM,
        obs_dim: int | None = None,
        hidden: Sequence[int] = HIDDEN_SIZES,
        init: str = "normc",
        output_std: float = 0.01,
        seed: int | None = None,
        obs_norm: bool = False,
        obs: ObservationSpec | Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.obs_spec, obs_dim = _obs_spec_and_dim(obs, obs_dim)
        if out_dim < 1 or obs_dim < 1 or any(h < 1 for h in hidden):
            raise ValueError(f"layer sizes must be positive: obs {obs_dim}, hidden {tuple(hidden)}, out {out_dim}")
        if init not in ("normc", "torch"):
            raise ValueError(f"init must be 'normc' or 'torch', got {init!r}")
        self.obs_dim = int(obs_dim)
        self.out_dim = int(out_dim)
        self.hidden = tuple(int(h) for h in hidden)
        self.init = init
        self.output_std = float(output_std)
        self.obs_norm = bool(obs_norm)
        if self.obs_norm:
            self.register_buffer("obs_mean", torch.zeros(self.obs_dim))
            self.register_buffer("obs_std", torch.ones(self.obs_dim))
        sizes = (self.obs_dim, *self.hidden, self.out_dim)
        if seed is None:
            self._build(sizes, None)
        else:  # reproducible and without consuming the global RNG
            with torch.random.fork_rng(devices=[]):
                torch.manual_seed(int(seed))
                self._build(sizes, torch.Generator().manual_seed(int(seed)))

    def _build(self, sizes: tuple[int, ...], gen: torch.Generator | None) -> None:
        self.layers = nn.ModuleList(nn.Linear(i, o) for i, o in zip(sizes[:-1], sizes[1:]))
        if self.init == "normc":
            for k, lin in enumerate(self.layers):
                normc_(lin.weight, self.output_std if k == len(self.layers) - 1 else 1.0, gen)
                nn.init.zeros_(lin.bias)

    # ------------------------------------------------------------------ plain forward
    def normalize_input(self, x: torch.Tensor) -> torch.Tensor:
        """The running normalizer (``obs_norm``) or ``x`` itself."""
        if not self.obs_norm:
            return x
        return ((x - self.obs_mean) / self.obs_std).clamp(-OBS_NORM_CLIP, OBS_NORM_CLIP)

    def hidden_features(self, x: torch.Tensor) -> torch.Tensor:
        """Output of the last hidden layer (after tanh): ``(..., obs_dim) → (..., hidden[-1])``."""
        x = self.normalize_input(x)
        last = len(self.layers) - 1  # iterated, not sliced: a slice of a ModuleList builds a new module per call
        for k, lin in enumerate(self.layers):
            if k == last:
                break
            x = torch.tanh(F.linear(x, lin.weight, lin.bias))
        return x

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """Raw network output ``(..., obs_dim) → (..., out_dim)`` (no output activation)."""
        last = self.layers[-1]
        return F.linear(self.hidden_features(x), last.weight, last.bias)

    # ------------------------------------------------------------------ action helpers
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic normalized action ``(..., obs_dim) → (..., 6)`` in ``[-1, 1]``.

        The first 6 outputs (the whole output for ES, the loc part for PPO), clipped to the
        box exactly as the env clips them.
        """
        return self.forward(obs)[..., :ACTION_DIM].clamp(-1.0, 1.0)

    def physical_action(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic physical action ``(..., 108) → (..., 6)``: ``[ṁ1..ṁ5 kg/s, T_da °C]``."""
        return to_physical(self.act(obs))

    # ------------------------------------------------------------------ perturbed forward
    def perturbed_forward(self, x: torch.Tensor, factors: Sequence[Sequence[torch.Tensor]]) -> torch.Tensor:
        """Forward pass of the center weights plus a low-rank perturbation of every layer.

        Layer ``k`` uses ``[W_k | b_k] + U_k [V_k; v_kᵀ]ᵀ`` (the augmented matrix plus a rank-r
        term), computed without forming it: ``h W_kᵀ + b_k + (h V_k + v_k) U_kᵀ`` — the
        shared center matmul plus ``O(r (in + out))`` work per observation.

        Args:
            x: ``(n, obs_dim)`` observations of one member (``torch.vmap`` adds the member dim).
            factors: per layer ``(U, V, v)``: rank 1 — ``U (out,)``, ``V (in,)``, ``v ()``;
                rank r — ``U (out, r)``, ``V (in, r)``, ``v (r,)``. ``U`` carries the scale
                ``σ/√r`` and the antithetic sign (see
                :func:`torchrl_bldg.es.population.lowrank_factors`).
        Returns:
            ``(n, out_dim)`` raw output.
        """
        h = self.normalize_input(x)
        last = len(self.layers) - 1
        for k, (lin, (u, v, vb)) in enumerate(zip(self.layers, factors)):
            base = torch.addmm(lin.bias, h, lin.weight.t())
            if u.dim() == 1:  # rank 1: one dot product and one fused multiply-add per row
                h = torch.addcmul(base, (h @ v + vb).unsqueeze(-1), u)
            else:
                h = torch.addmm(base, h @ v + vb, u.t())
            if k < last:
                h = torch.tanh(h)
        return h

    def layer_shapes(self) -> list[tuple[int, int]]:
        """``[(out_k, in_k)]`` of every linear layer, input to output."""
        return [(lin.out_features, lin.in_features) for lin in self.layers]

    # ------------------------------------------------------------------ (de)serialization
    def config(self) -> dict[str, Any]:
        """Constructor arguments (JSON-serializable) that rebuild this architecture."""
        cfg = {
            "out_dim": self.out_dim,
            "obs_dim": self.obs_dim,
            "hidden": list(self.hidden),
            "init": self.init,
            "output_std": self.output_std,
        }
        return cfg | ({"obs_norm": True} if self.obs_norm else {}) | obs_config(self.obs_spec)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> "PolicyMLP":
        """Rebuild from :meth:`config` (unknown keys are rejected)."""
        allowed = {"out_dim", "obs_dim", "hidden", "init", "output_std", "obs_norm", "obs"}
        extra = set(config) - allowed
        if extra:
            raise ValueError(f"unknown PolicyMLP config keys {sorted(extra)}")
        return cls(**dict(config))

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def _obs_spec_and_dim(obs: Any, obs_dim: int | None) -> tuple[ObservationSpec | None, int]:
    """``(spec, input size)`` of a network: ``obs`` given → its spec, whose ``dim`` ``obs_dim`` must be;
    else the default spec when the size is the default's (or not given), no spec for another size."""
    if obs is None:
        size = DEFAULT_OBS.dim if obs_dim is None else int(obs_dim)
        return (DEFAULT_OBS if size == DEFAULT_OBS.dim else None), size
    spec = ObservationSpec.coerce(obs)
    if obs_dim is not None and int(obs_dim) != spec.dim:
        raise ValueError(f"obs_dim={obs_dim} differs from the size {spec.dim} of its observation ({spec.describe()})")
    return spec, spec.dim


def obs_config(spec: ObservationSpec | None) -> dict[str, Any]:
    """The ``"obs"`` entry of a network's config: the spec's fields, or nothing for the default (or none)."""
    return {} if spec is None or spec.is_default else {"obs": spec.as_dict()}


def check_obs_spec(policy: Any, spec: ObservationSpec, source: str = "the policy", where: str = "this env") -> None:
    """``ValueError`` unless ``policy`` (a module with ``obs_spec``, e.g. :class:`PolicyMLP`; any other
    callable reads the default) reads the observation ``spec``, naming both specs: never a silent shape
    mismatch (two specs may even share a size: perfect and noisy forecasts)."""
    have = getattr(policy, "obs_spec", DEFAULT_OBS)
    if have is None or have != spec:
        mine = "none (not a building observation)" if have is None else f"({have.describe()})"
        raise ValueError(
            f"{source} reads the observation {mine} of size {getattr(policy, 'obs_dim', '?')}, but {where} "
            f"observes ({spec.describe()}, size {spec.dim}): build the env with the policy's spec "
            f"(EnvConfig(obs=...), a recipe's obs.* keys) or use a policy of this one"
        )


def copy_es_weights(es_policy: PolicyMLP, target: PolicyMLP) -> PolicyMLP:
    """Copy an ES policy (out 6) into ``target``: every hidden layer, and the output rows that exist.

    For a PPO loc/scale net (out 12) this fills ``layers.0..6`` and rows ``0:6`` (the loc part)
    of ``layers.7``, leaving the scale rows as they are, so ``target(x)[..., :6] == es_policy(x)``.
    For a value net (out 1) only the hidden layers are copied (its head stays fresh).
    Returns ``target``.
    """
    if es_policy.obs_dim != target.obs_dim or es_policy.hidden != target.hidden:
        raise ValueError("architectures differ in input or hidden sizes")
    if es_policy.obs_spec != target.obs_spec:
        check_obs_spec(es_policy, target.obs_spec, "the ES policy", "the target network")
    if es_policy.obs_norm and not getattr(target, "obs_norm", False):
        raise ValueError(
            "the ES policy has a running observation normalizer (policy.obs_norm=true); "
            "this target network has none, so its outputs would differ: warm-start it from a policy without obs_norm"
        )
    with torch.no_grad():
        for src, dst in zip(es_policy.layers[:-1], target.layers[:-1]):
            dst.weight.copy_(src.weight)
            dst.bias.copy_(src.bias)
        if es_policy.obs_norm:
            target.obs_mean.copy_(es_policy.obs_mean)
            target.obs_std.copy_(es_policy.obs_std)
        if target.out_dim >= es_policy.out_dim:
            target.layers[-1].weight[: es_policy.out_dim].copy_(es_policy.layers[-1].weight)
            target.layers[-1].bias[: es_policy.out_dim].copy_(es_policy.layers[-1].bias)
    return target


class DeterministicAct(nn.Module):
    """``obs → clamp(net(obs)[..., :6], -1, 1)`` of any module with an ``act`` method (module level: picklable)."""

    def __init__(self, net: nn.Module) -> None:
        super().__init__()
        self.net = net

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net.act(obs)


def deterministic_actor(policy: nn.Module, in_key: str = "observation", out_key: str = "action"):
    """TorchRL/tensordict module ``observation → action`` (normalized, clipped) for env rollouts.

    ``policy`` is a :class:`PolicyMLP` or any module with a deterministic ``act(obs)`` (e.g.
    :class:`torchrl_bldg.modules.ppo.PPOActorCritic`). The result pickles (multi-process collectors).
    """
    from tensordict.nn import TensorDictModule

    return TensorDictModule(DeterministicAct(policy), in_keys=[in_key], out_keys=[out_key])
