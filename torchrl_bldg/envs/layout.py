"""Observation layout and normalization of the building env (the one definition).

The slots come from :mod:`torchrl_bldg.building.constants` (``OBS_PIECES`` →
``OBS_SLICES``, ``OBS_DIM``, ``OBS_WEEKDAY``, …); this module adds the *fixed* affine
normalization ``x_n = (x - OBS_LOC) / OBS_SCALE`` (physical constants, never running
statistics) and the Box bounds of the Gymnasium face:

==================  =================================  ==================
piece               physical content                   normalization
==================  =================================  ==================
``T_zone``          zone temperatures T_t, °C           (T - 24) / 6
``T_out_hist``      T_out rows r0+t-48 … r0+t-1, °C     (T - 25) / 15
``time_features``   [f_t weekday 0/1, sin, cos]         [2f-1, sin, cos]
``p_bar``           P̄_t … P̄_{t+47}, kW                 (P - 55) / 25
``step_frac``       t / 288                             2x - 1
``weights``         w_t = [w_D, w_E, w_V] of step t     2w - 1
==================  =================================  ==================

so 18–30 °C zone temperatures, 10–40 °C outdoor temperatures and 30–80 kW limits map
to [-1, 1]. Everything that reads or writes the vector (``normalize_observation``,
``split_observation``, the env's observation writer, the controller adapter) uses the
names defined here.
"""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
import torch

from ..building import constants as C
from ..building.constants import OBS_COS_HOUR, OBS_DIM, OBS_SIN_HOUR, OBS_SLICES, OBS_STEP_FRAC, OBS_WEEKDAY

__all__ = [
    "HISTORY_STEPS",
    "T_STEPS",
    "WINDOW_STEPS",
    "OBS_DIM",
    "OBS_SLICES",
    "OBS_WEEKDAY",
    "OBS_SIN_HOUR",
    "OBS_COS_HOUR",
    "OBS_STEP_FRAC",
    "PIECE_KEYS",
    "OBS_LOC",
    "OBS_SCALE",
    "OBS_LOW",
    "OBS_HIGH",
    "INFO_KEYS",
    "CASE_KEYS",
    "DR_KEYS",
    "ROM_MEMBER_KEY",
    "normalize_observation",
    "split_observation",
]

HISTORY_STEPS: int = C.OBS_HISTORY  # 48: T_out history length = P̄ look-ahead = DR notice
T_STEPS: int = C.STEPS_PER_DAY  # 288
WINDOW_STEPS: int = T_STEPS + HISTORY_STEPS  # 336: per-episode window of T_out (rows r0-48 … r0+287), P̄ (steps 0 … 335)

PIECE_KEYS: tuple[str, ...] = tuple(OBS_SLICES)

#: fixed affine normalization constants (physical ranges, see the module docstring)
T_ZONE_LOC, T_ZONE_SCALE = 24.0, 6.0  # 18–30 °C → [-1, 1]
T_OUT_LOC, T_OUT_SCALE = 25.0, 15.0  # 10–40 °C → [-1, 1]
P_BAR_LOC, P_BAR_SCALE = 55.0, 25.0  # 30–80 kW → [-1, 1]
UNIT_LOC, UNIT_SCALE = 0.5, 0.5  # [0, 1] → [-1, 1]
#: Gymnasium Box half-widths (normalized) of the unbounded pieces; the rest is [-1, 1]
_BOX_LIMIT = {"T_zone": 10.0, "T_out_hist": 10.0, "p_bar": 3.0}


def _affine() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    loc, scale = np.zeros(OBS_DIM), np.ones(OBS_DIM)
    low, high = np.full(OBS_DIM, -1.0), np.full(OBS_DIM, 1.0)
    s = OBS_SLICES
    loc[s["T_zone"]], scale[s["T_zone"]] = T_ZONE_LOC, T_ZONE_SCALE
    loc[s["T_out_hist"]], scale[s["T_out_hist"]] = T_OUT_LOC, T_OUT_SCALE
    loc[OBS_WEEKDAY], scale[OBS_WEEKDAY] = UNIT_LOC, UNIT_SCALE  # sin/cos stay as they are
    loc[s["p_bar"]], scale[s["p_bar"]] = P_BAR_LOC, P_BAR_SCALE
    loc[s["step_frac"]], scale[s["step_frac"]] = UNIT_LOC, UNIT_SCALE
    loc[s["weights"]], scale[s["weights"]] = UNIT_LOC, UNIT_SCALE
    # Box bounds: generous physical envelopes for temperatures (-36 … 84 °C zone,
    # -125 … 175 °C outdoor) and limits (P̄ from -20 to 130 kW).
    for key, lim in _BOX_LIMIT.items():
        low[s[key]], high[s[key]] = -lim, lim
    return loc, scale, low, high


OBS_LOC, OBS_SCALE, OBS_LOW, OBS_HIGH = _affine()
for _a in (OBS_LOC, OBS_SCALE, OBS_LOW, OBS_HIGH):
    _a.flags.writeable = False
del _a

#: per-step info keys under "next" (all (B,) except action_physical (B, 6))
INFO_KEYS: tuple[str, ...] = (
    "discomfort",
    "energy",
    "dr_violation",
    "power",
    "cost",
    "comfort_low",
    "comfort_high",
    "p_bar_now",
    "action_physical",
)
#: keys of a cases TensorDict ("T_init" and ROM_MEMBER_KEY optional on input)
CASE_KEYS: tuple[str, ...] = ("day_row", "dr_start", "dr_duration", "dr_limit")
#: the episode's ROM ensemble member (B,) int64 in cases and in every env TensorDict: -1 = the nominal ROM
#: (the default where a cases TensorDict lacks it), 0 … M-1 = member of the env's ``rom_ensemble``
ROM_MEMBER_KEY: str = "rom_member"
#: the episode's DR event in every env TensorDict (B,): start step, duration in steps (0 = no event), limit kW
DR_KEYS: tuple[str, ...] = ("dr_start", "dr_duration", "dr_limit")


def normalize_observation(pieces: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """Physical pieces (keys :data:`PIECE_KEYS`, shapes ``(..., width)``) → normalized ``(..., 108)``."""
    x = torch.cat([pieces[k] for k in PIECE_KEYS], dim=-1)
    loc = torch.tensor(OBS_LOC, dtype=x.dtype, device=x.device)
    scale = torch.tensor(OBS_SCALE, dtype=x.dtype, device=x.device)
    return (x - loc) / scale


def split_observation(obs: torch.Tensor) -> dict[str, torch.Tensor]:
    """Normalized ``(..., 108)`` → physical pieces (inverse of :func:`normalize_observation`)."""
    if obs.shape[-1] != OBS_DIM:
        raise ValueError(f"observation must have {OBS_DIM} entries in its last dim, got shape {tuple(obs.shape)}")
    loc = torch.tensor(OBS_LOC, dtype=obs.dtype, device=obs.device)
    scale = torch.tensor(OBS_SCALE, dtype=obs.dtype, device=obs.device)
    x = obs * scale + loc
    return {k: x[..., s] for k, s in OBS_SLICES.items()}
