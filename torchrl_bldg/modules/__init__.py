"""Shared policy network of both stages, action scaling helpers, ES→PPO weight copy, PPO actor–critic."""

from .policy import (
    ACTION_DIM,
    HIDDEN_SIZES,
    OBS_DIM,
    DeterministicAct,
    PolicyConfig,
    PolicyMLP,
    check_obs_spec,
    copy_es_weights,
    deterministic_actor,
    normc_,
)
from .ppo import ModelConfig, PPOActorCritic, make_ppo_actor_critic

__all__ = [
    "ACTION_DIM",
    "HIDDEN_SIZES",
    "OBS_DIM",
    "DeterministicAct",
    "ModelConfig",
    "PPOActorCritic",
    "PolicyConfig",
    "PolicyMLP",
    "check_obs_spec",
    "copy_es_weights",
    "deterministic_actor",
    "make_ppo_actor_critic",
    "normc_",
]
