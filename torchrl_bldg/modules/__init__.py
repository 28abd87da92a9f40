"""Shared policy network of both stages, action scaling helpers, ES→PPO weight copy, PPO actor–critic."""

from .policy import ACTION_DIM, HIDDEN_SIZES, OBS_DIM, DeterministicAct, PolicyMLP, copy_es_weights, deterministic_actor, normc_
from .ppo import PPOActorCritic, make_ppo_actor_critic

__all__ = [
    "ACTION_DIM",
    "HIDDEN_SIZES",
    "OBS_DIM",
    "DeterministicAct",
    "PPOActorCritic",
    "PolicyMLP",
    "copy_es_weights",
    "deterministic_actor",
    "make_ppo_actor_critic",
    "normc_",
]
