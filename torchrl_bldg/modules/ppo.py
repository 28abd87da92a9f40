"""PPO actor and critic on the shared :class:`~torchrl_bldg.modules.policy.PolicyMLP`
(PROBLEM.md §4, paper §IV-C, Fig. 4).

:class:`PPOActorCritic` holds

* ``actor`` — a TorchRL :class:`~torchrl.modules.ProbabilisticActor` reading ``"observation"``
  and writing ``"loc"``, ``"scale"``, ``"action"`` (and ``"action_log_prob"``). Its
  distribution is :class:`~torchrl.modules.IndependentNormal` with ``tanh_loc=False`` (the
  location is the raw network output, not squashed) and a *state-independent* scale
  ``σ = exp(log_std)`` (:class:`tensordict.nn.AddStateIndependentNormalScale`, initialized to
  ``init_std``). The deterministic action (``ExplorationType.DETERMINISTIC``: the mode) is
  ``loc``; the env clips every action to ``[-1, 1]``, so in the env the PPO policy acts
  exactly as the ES policy it was copied from, which acts with ``clamp(loc, -1, 1)``.
  Sampled actions are stored unclipped (their log-probability is that of the Gaussian);
  the env clips them when it applies them.

  Why not the obvious choices: ``TanhNormal``'s mode is ``tanh(loc) ≠ clamp(loc)`` (it
  would change a warm-started policy before any update), and ``NormalParamExtractor``'s
  default ``biased_softplus_1`` maps a near-zero scale output to ``σ ≈ 1`` — half the
  action box — which swamps the warm start.

* ``critic`` — a TorchRL :class:`~torchrl.modules.ValueOperator` (``"observation"`` →
  ``"state_value"``) on a ``PolicyMLP(out_dim=1)`` whose hidden layers are copied from the
  ES policy and whose scalar head is freshly initialized (paper Fig. 4).

Everything is a module-level class (the object pickles, so multi-process collectors work).
:meth:`PPOActorCritic.act` is the deterministic evaluation policy ``(n, 108) → (n, 6)``
(``clamp(loc, -1, 1)``), the same contract as :meth:`PolicyMLP.act`, so the registry,
validation and ``env.evaluate_policy`` treat both stages alike.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import torch
from torch import nn

from ..envs.layout import ObservationSpec
from .policy import (
    ACTION_DIM,
    HIDDEN_SIZES,
    PolicyMLP,
    _obs_spec_and_dim,
    check_obs_spec,
    copy_es_weights,
    obs_config,
)

__all__ = ["ModelConfig", "PPOActorCritic", "make_ppo_actor_critic"]

_CONFIG_KEYS = {"obs_dim", "hidden", "init_std", "value_output_std", "scale_lb", "obs_norm", "obs"}


@dataclass
class ModelConfig:
    """The ``model:`` section of the PPO recipe (:func:`make_ppo_actor_critic`)."""

    hidden: list[int] = field(
        default_factory=lambda: list(HIDDEN_SIZES)
    )  # from scratch only (a warm start takes the ES architecture)
    init_std: float = 0.1  # initial exploration sigma in normalized action units (the box is [-1, 1]; paper IV-C)
    value_output_std: float = 1.0  # normc row norm of the fresh value head

    def __post_init__(self) -> None:
        if not self.hidden or any(int(h) < 1 for h in self.hidden):
            raise ValueError(f"hidden={list(self.hidden)}: expected a non-empty list of positive widths")
        if not 1e-4 < self.init_std < math.inf:
            raise ValueError(f"init_std={self.init_std}: must be > 1e-4")
        if not self.value_output_std > 0:
            raise ValueError(f"value_output_std={self.value_output_std}: must be > 0")


class PPOActorCritic(nn.Module):
    """Gaussian PPO actor (ES-shaped loc network + state-independent log-std) and value critic.

    Args:
        obs_dim: observation size (default ``obs``'s ``dim``, 108 for the paper's observation).
        hidden: hidden widths of both networks (paper: ``(256, 128, 128, 64, 64, 32, 16)``).
        init_std: initial exploration σ of every action dimension, in normalized action units
            (the action box is ``[-1, 1]``); paper §IV-C initializes the scale to a chosen value.
        value_output_std: row norm (normc) of the fresh value head.
        scale_lb: lower bound of σ.
        seed: initialization seed (own generator: the global RNG is not consumed).
        obs: the observation it reads (:class:`~torchrl_bldg.envs.layout.ObservationSpec` or its
            fields; default the paper's): both networks take it.

    Attributes: ``actor`` (ProbabilisticActor), ``critic`` (ValueOperator), ``loc_net`` and
    ``value_net`` (the two :class:`PolicyMLP`), ``obs_dim``, ``obs_spec``.
    """

    def __init__(
        self,
        obs_dim: int | None = None,
        hidden: tuple[int, ...] | list[int] = HIDDEN_SIZES,
        init_std: float = 0.1,
        value_output_std: float = 1.0,
        scale_lb: float = 1e-4,
        seed: int | None = 0,
        obs_norm: bool = False,
        obs: Any = None,
    ) -> None:
        super().__init__()
        from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
        from torchrl.modules import IndependentNormal, ProbabilisticActor, ValueOperator

        if not (init_std > scale_lb > 0):
            raise ValueError(f"init_std must exceed scale_lb > 0, got init_std={init_std}, scale_lb={scale_lb}")
        self.obs_spec, obs_dim = _obs_spec_and_dim(obs, obs_dim)
        self.obs_dim = int(obs_dim)
        self.action_dim = ACTION_DIM
        self.hidden = tuple(int(h) for h in hidden)
        self.init_std = float(init_std)
        self.value_output_std = float(value_output_std)
        self.scale_lb = float(scale_lb)
        self.obs_norm = bool(obs_norm)  # both networks carry the ES policy's (frozen) observation normalizer
        s0 = None if seed is None else int(seed)
        spec = self.obs_spec
        self.loc_net = PolicyMLP(
            out_dim=ACTION_DIM, obs_dim=self.obs_dim, hidden=self.hidden, seed=s0, obs_norm=self.obs_norm, obs=spec
        )
        self.value_net = PolicyMLP(
            out_dim=1,
            obs_dim=self.obs_dim,
            hidden=self.hidden,
            output_std=self.value_output_std,
            seed=None if s0 is None else s0 + 1,
            obs_norm=self.obs_norm,
            obs=spec,
        )
        self.scale_module = AddStateIndependentNormalScale(
            ACTION_DIM, scale_mapping="exp", scale_lb=self.scale_lb, init_value=math.log(self.init_std)
        )
        module = TensorDictModule(
            nn.Sequential(self.loc_net, self.scale_module), in_keys=["observation"], out_keys=["loc", "scale"]
        )
        # actor/critic wrap the registered submodules above; they are kept out of the module
        # tree so that state_dict() names every parameter once (loc_net.*, value_net.*, scale_module.*)
        actor = ProbabilisticActor(
            module,
            in_keys=["loc", "scale"],
            distribution_class=IndependentNormal,
            distribution_kwargs={"tanh_loc": False, "validate_args": False},  # no argument checks in the hot loops
            return_log_prob=True,
        )
        object.__setattr__(self, "actor", actor)
        object.__setattr__(
            self, "critic", ValueOperator(self.value_net, in_keys=["observation"], out_keys=["state_value"])
        )

    # ------------------------------------------------------------------ evaluation policy
    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic normalized action ``(..., obs_dim) → (..., 6)`` = ``clamp(loc, -1, 1)``."""
        return self.loc_net.act(obs)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        """Same as :meth:`act` (without ``no_grad``)."""
        return self.loc_net(obs).clamp(-1.0, 1.0)

    @property
    def log_std(self) -> torch.Tensor:
        """The state-independent ``log σ`` parameter ``(6,)``."""
        return self.scale_module.state_independent_scale

    def std(self) -> torch.Tensor:
        """Current exploration σ ``(6,)`` (normalized action units)."""
        return self.log_std.detach().exp().clamp_min(self.scale_lb)

    def entropy(self) -> float:
        """Differential entropy of the Gaussian policy (nats, sum over the 6 dimensions); state-independent."""
        s = self.std()
        return float((0.5 * math.log(2 * math.pi * math.e) + s.log()).sum())

    # ------------------------------------------------------------------ warm start
    @torch.no_grad()
    def load_es_policy(self, es_policy: PolicyMLP) -> "PPOActorCritic":
        """Copy an ES policy into the actor's loc network and the critic's hidden layers (head stays fresh)."""
        if es_policy.out_dim != ACTION_DIM:
            raise ValueError(f"ES policy has out_dim {es_policy.out_dim}, expected {ACTION_DIM}")
        if es_policy.obs_dim != self.obs_dim or es_policy.hidden != self.hidden:
            raise ValueError(
                f"ES policy architecture (obs {es_policy.obs_dim}, hidden {es_policy.hidden}) differs from the PPO one "
                f"(obs {self.obs_dim}, hidden {self.hidden})"
            )
        copy_es_weights(es_policy, self.loc_net)
        copy_es_weights(es_policy, self.value_net)
        return self

    def es_policy(self) -> PolicyMLP:
        """A standalone copy of the actor's loc network as an ES-shaped ``PolicyMLP`` (out 6)."""
        p = PolicyMLP.from_config(self.loc_net.config())
        p.load_state_dict(self.loc_net.state_dict())
        return p

    # ------------------------------------------------------------------ (de)serialization
    def config(self) -> dict[str, Any]:
        """Constructor arguments (JSON-serializable) that rebuild this architecture."""
        cfg = {
            "obs_dim": self.obs_dim,
            "hidden": list(self.hidden),
            "init_std": self.init_std,
            "value_output_std": self.value_output_std,
            "scale_lb": self.scale_lb,
        }
        return cfg | ({"obs_norm": True} if self.obs_norm else {}) | obs_config(self.obs_spec)

    @classmethod
    def from_config(cls, config: Mapping[str, Any]) -> "PPOActorCritic":
        """Rebuild from :meth:`config` (unknown keys are rejected; weights are loaded separately)."""
        extra = set(config) - _CONFIG_KEYS
        if extra:
            raise ValueError(f"unknown PPOActorCritic config keys {sorted(extra)} (allowed: {sorted(_CONFIG_KEYS)})")
        return cls(**dict(config), seed=None)

    def num_parameters(self) -> int:
        return sum(p.numel() for p in self.parameters())


def make_ppo_actor_critic(
    es_policy: PolicyMLP | None = None,
    init_std: float = 0.1,
    obs_dim: int | None = None,
    hidden: tuple[int, ...] | list[int] | None = None,
    value_output_std: float = 1.0,
    seed: int | None = 0,
    obs: Any = None,
) -> PPOActorCritic:
    """PPO actor–critic, warm-started from ``es_policy`` when given, else freshly initialized.

    With an ES policy, the architecture (obs size and spec, hidden widths) is taken from it, the loc
    network is an exact copy (``act`` equals ``es_policy.act``), the value network gets its
    hidden layers and a fresh head; an ES policy's running observation normalizer
    (``obs_norm``) goes to both networks as it is and stays fixed (buffers, not parameters).
    Without one, both networks use the normc init of :class:`PolicyMLP` (PPO from scratch,
    paper Fig. 3).
    """
    if es_policy is not None:
        if hidden is not None and tuple(hidden) != es_policy.hidden:
            raise ValueError(f"hidden {tuple(hidden)} differs from the ES policy's {es_policy.hidden}")
        hidden, obs_dim = es_policy.hidden, es_policy.obs_dim
        if obs is not None:
            check_obs_spec(es_policy, ObservationSpec.coerce(obs), "the ES policy", "the PPO actor-critic asked for")
        obs = es_policy.obs_spec
    ac = PPOActorCritic(
        obs_dim=obs_dim,
        obs=obs,
        hidden=tuple(hidden or HIDDEN_SIZES),
        init_std=init_std,
        value_output_std=value_output_std,
        seed=seed,
        obs_norm=es_policy is not None and es_policy.obs_norm,
    )
    if es_policy is not None:
        ac.load_es_policy(es_policy)
    return ac
