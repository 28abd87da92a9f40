"""The five-zone building simulation, its batched TorchRL env and its Gymnasium face.

* :class:`BuildingSim` — the simulation without TorchRL: core, cases (train draws / eval
  cases) and the lean and differentiable whole-day rollouts ``evaluate_policy``
  (:mod:`.sim`, :mod:`.rollout`); all that ES, DPC and the validation protocol use.
* :class:`BuildingEnv` — TorchRL ``EnvBase`` holding a :class:`BuildingSim` and adding the
  stepping face: ``B`` one-day episodes per step (contract and keys: :mod:`.building_env`).
* :class:`EnvConfig` — the building settings (dataset, ROM, dtype, device, months,
  occupied hours, optional per-episode ROM ensemble) shared by every face (:mod:`.config`).
* :class:`ObservationSpec` — what the policy observes (``EnvConfig.obs``: zone history,
  forecasts), the one definition of the observation's layout and normalization (:mod:`.layout`;
  the paper's slots in :mod:`torchrl_bldg.building.constants`); the step and observation maths (:mod:`.core`).
* :func:`controller_obs`, :func:`episode_specs` — what a classical controller reads from an
  env TensorDict (:mod:`.controllers`); the adapter that runs controllers is
  :class:`torchrl_bldg.evaluation.rollout.ControllerActor`.
* :class:`FiveZoneGymEnv` — Gymnasium env (one episode), registered as
  ``"torchrl_bldg/FiveZone-v0"`` on ``import torchrl_bldg`` (:mod:`.gym_env`).
"""

from .building_env import BuildingEnv
from .config import EnvConfig, default_rom
from .controllers import controller_obs, episode_specs
from .core import StepTerms, cases_to_td
from .gym_env import ENV_ID, FiveZoneGymEnv, register_gym_env
from .layout import (
    CASE_KEYS,
    DEFAULT_OBS,
    DR_KEYS,
    INFO_KEYS,
    OBS_DIM,
    OBS_HIGH,
    OBS_LOC,
    OBS_LOW,
    OBS_SCALE,
    OBS_SLICES,
    PIECE_KEYS,
    ROM_MEMBER_KEY,
    T_STEPS,
    ObservationSpec,
    normalize_observation,
    split_observation,
)
from .sim import BuildingSim

register_gym_env()

__all__ = [
    "BuildingEnv",
    "BuildingSim",
    "EnvConfig",
    "FiveZoneGymEnv",
    "ObservationSpec",
    "DEFAULT_OBS",
    "StepTerms",
    "ENV_ID",
    "CASE_KEYS",
    "DR_KEYS",
    "INFO_KEYS",
    "OBS_DIM",
    "OBS_HIGH",
    "OBS_LOC",
    "OBS_LOW",
    "OBS_SCALE",
    "OBS_SLICES",
    "PIECE_KEYS",
    "ROM_MEMBER_KEY",
    "T_STEPS",
    "cases_to_td",
    "controller_obs",
    "episode_specs",
    "default_rom",
    "normalize_observation",
    "split_observation",
    "register_gym_env",
]
