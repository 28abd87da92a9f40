"""Batched TorchRL env of the five-zone building and its Gymnasium face.

* :class:`BuildingEnv` — TorchRL ``EnvBase`` simulating ``B`` one-day episodes per step
  (contract, keys, observation layout and normalization: :mod:`.building_env`).
* :class:`FiveZoneGymEnv` — Gymnasium env (one episode), registered as
  ``"torchrl_bldg/FiveZone-v0"`` on import of this package (:mod:`.gym_env`).
* :mod:`.synthetic` — a synthetic stand-in dataset + ROM (tests, benchmarks).
"""

from .building_env import (
    CASE_KEYS,
    INFO_KEYS,
    OBS_DIM,
    OBS_HIGH,
    OBS_LOC,
    OBS_LOW,
    OBS_SCALE,
    OBS_SLICES,
    PIECE_KEYS,
    BuildingEnv,
    ControllerPolicy,
    cases_to_td,
    controller_obs,
    default_rom,
    normalize_observation,
    split_observation,
)
from .gym_env import ENV_ID, FiveZoneGymEnv, register_gym_env

register_gym_env()

__all__ = [
    "BuildingEnv",
    "ControllerPolicy",
    "FiveZoneGymEnv",
    "ENV_ID",
    "CASE_KEYS",
    "INFO_KEYS",
    "OBS_DIM",
    "OBS_HIGH",
    "OBS_LOC",
    "OBS_LOW",
    "OBS_SCALE",
    "OBS_SLICES",
    "PIECE_KEYS",
    "cases_to_td",
    "controller_obs",
    "default_rom",
    "normalize_observation",
    "split_observation",
    "register_gym_env",
]
