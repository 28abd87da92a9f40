"""Batched TorchRL env of the five-zone building and its Gymnasium face.

* :class:`BuildingEnv` — TorchRL ``EnvBase`` simulating ``B`` one-day episodes per step
  (contract and keys: :mod:`.building_env`), with the lean and the differentiable
  whole-day rollout ``evaluate_policy`` (:mod:`.rollout`).
* :class:`EnvConfig` — the building settings (dataset, ROM, dtype, device, months,
  occupied hours) shared by every env face (:mod:`.config`).
* the observation layout and its normalization (:mod:`.layout`; slots in
  :mod:`torchrl_bldg.building.constants`); the step and observation maths (:mod:`.core`).
* :func:`controller_obs`, :class:`ControllerPolicy` — classical controllers inside the env
  (:mod:`.controllers`).
* :class:`FiveZoneGymEnv` — Gymnasium env (one episode), registered as
  ``"torchrl_bldg/FiveZone-v0"`` on ``import torchrl_bldg`` (:mod:`.gym_env`).
* :mod:`.synthetic` — a synthetic stand-in dataset + ROM (tests, benchmarks).
"""

from .building_env import BuildingEnv
from .config import EnvConfig, default_rom
from .controllers import ControllerPolicy, controller_obs
from .core import StepTerms, cases_to_td
from .gym_env import ENV_ID, FiveZoneGymEnv, register_gym_env
from .layout import (
    CASE_KEYS,
    INFO_KEYS,
    OBS_DIM,
    OBS_HIGH,
    OBS_LOC,
    OBS_LOW,
    OBS_SCALE,
    OBS_SLICES,
    PIECE_KEYS,
    normalize_observation,
    split_observation,
)

register_gym_env()

__all__ = [
    "BuildingEnv",
    "ControllerPolicy",
    "EnvConfig",
    "FiveZoneGymEnv",
    "StepTerms",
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
