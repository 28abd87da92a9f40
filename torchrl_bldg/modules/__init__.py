"""Shared policy network of both stages, action scaling helpers and ES→PPO weight copy."""

from .policy import ACTION_DIM, HIDDEN_SIZES, OBS_DIM, PolicyMLP, copy_es_weights, deterministic_actor, normc_

__all__ = ["ACTION_DIM", "HIDDEN_SIZES", "OBS_DIM", "PolicyMLP", "copy_es_weights", "deterministic_actor", "normc_"]
