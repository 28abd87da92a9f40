"""Observation layout and normalization of the building env (the one definition): :class:`ObservationSpec`.

An :class:`ObservationSpec` (``EnvConfig.obs``) says what the policy sees; everything about the
vector is computed from it — its pieces and their order (``spec.pieces``), slots
(``spec.slices``), size (``spec.dim``), the *fixed* affine normalization
``x_n = (x - spec.loc) / spec.scale`` (physical constants, never running statistics) and the Box
bounds of the Gymnasium face (``spec.low`` / ``spec.high``); :func:`normalize_observation` /
:func:`split_observation` map between the physical pieces and the vector of a spec. The pieces of
the paper's observation come from :mod:`torchrl_bldg.building.constants` (``OBS_PIECES``); the
optional ones are appended after ``weights``, only when enabled:

======================  =========================================  =====================
piece                   physical content                           normalization
======================  =========================================  =====================
``T_zone``              zone temperatures T_t, °C                  (T - 24) / 6
``T_out_hist``          T_out rows r0+t-48 … r0+t-1, °C            (T - 25) / 15
``time_features``       [f_t weekday 0/1, sin, cos]                [2f-1, sin, cos]
``p_bar``               P̄_t … P̄_{t+47}, kW                        (P - 55) / 25
``step_frac``           t / 288                                    2x - 1
``weights``             w_t = [w_D, w_E, w_V] of step t            2w - 1
``T_zone_lags``         T_{t-1} … T_{t-h+1} (5 zones each), °C      (T - 24) / 6
``T_out_forecast``      T_out rows r0+t … r0+t+47, °C              (T - 25) / 15
``Q_solar_forecast``    Σ_zones Q_solar rows r0+t … r0+t+47, kW    (Q - 6) / 6
======================  =========================================  =====================

so 18–30 °C zone temperatures, 10–40 °C outdoor temperatures, 30–80 kW limits and 0–12 kW of
window solar gain (the whole building; the shipped Tampa data peak at 11.0 kW) map to [-1, 1].

* ``zone_history = h`` (default 1): ``T_zone_lags`` holds the ``h - 1`` previous zone temperatures,
  newest first (``h = 1``: no piece). Before the episode they are the baseline run's, as the ROM's
  own history terms are (``EnvCore.history_at``: the day's start is the plant's own past); ``h`` may
  not exceed the ROM's lags ``L = max(n_a, n_b)`` (the zone temperatures its state depends on).
* ``forecast`` (default ``"none"``, the paper's: no forecast): ``"perfect"`` adds the next 48
  intervals' outdoor temperature and building solar gain as they happen (the rows MPC-ROM's
  perfect forecast plans with at the same step, DESIGN.md time conventions: the interval of step
  t is row r0+t); ``"noisy"`` adds them with the MPC's noisy-forecast error
  (:mod:`torchrl_bldg.data.forecast_noise`, the default :class:`~torchrl_bldg.data.forecast_noise.ForecastNoise`,
  drawn from ``[forecast_seed, month, day]``: the error MPC-ROM (noisy) sees with
  ``mpc.forecast_seed`` = ``forecast_seed``), the gain being the sum over the zones of each zone's
  noisy gain. Near midnight the window reaches into the next day's rows (up to r0+335 for the
  observation after the last step; MPC's horizon stops at midnight, and the noisy error continues
  the day's trajectory there): a day without the 48 rows after it is not a usable day of such an env.

The default spec is the paper's 108-vector, bit for bit; the module constants (``OBS_DIM``,
``OBS_SLICES``, ``OBS_LOC`` …) are its values. The default pieces are a prefix of every spec's
vector, so readers that need only ``T_zone`` / ``T_out_hist`` / ``time_features`` (the controller
adapter) read the first ``OBS_DIM`` entries of any observation.
"""

from __future__ import annotations

import functools
import types
from collections.abc import Mapping
from dataclasses import dataclass
from numbers import Integral
from typing import Any

import numpy as np
import torch

from ..building import constants as C
from ..building.constants import OBS_COS_HOUR, OBS_SIN_HOUR, OBS_STEP_FRAC, OBS_WEEKDAY

__all__ = [
    "DEFAULT_OBS",
    "FORECAST_KINDS",
    "FORECAST_STEPS",
    "FORECAST_WINDOW",
    "HISTORY_STEPS",
    "ObservationSpec",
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
#: the observation forecast's look-ahead: steps t … t+47 (= the P̄ look-ahead, MPC's default horizon)
FORECAST_STEPS: int = HISTORY_STEPS
#: per-episode window of a forecast: rows r0 … r0+335 (step t sees rows r0+t … r0+t+47; the observation
#: after the last step, t = 288, rows up to r0+335)
FORECAST_WINDOW: int = T_STEPS + FORECAST_STEPS
#: the observation's forecast kinds (``ObservationSpec.forecast``)
FORECAST_KINDS: tuple[str, ...] = ("none", "perfect", "noisy")

#: fixed affine normalization constants (physical ranges, see the module docstring)
T_ZONE_LOC, T_ZONE_SCALE = 24.0, 6.0  # 18–30 °C → [-1, 1]
T_OUT_LOC, T_OUT_SCALE = 25.0, 15.0  # 10–40 °C → [-1, 1]
P_BAR_LOC, P_BAR_SCALE = 55.0, 25.0  # 30–80 kW → [-1, 1]
UNIT_LOC, UNIT_SCALE = 0.5, 0.5  # [0, 1] → [-1, 1]
Q_SOLAR_LOC, Q_SOLAR_SCALE = 6.0, 6.0  # building window solar gain 0–12 kW → [-1, 1]
#: per piece: (loc, scale, Box half-width of the normalized value); time_features: see _affine
_NORM: dict[str, tuple[float, float, float]] = {
    "T_zone": (T_ZONE_LOC, T_ZONE_SCALE, 10.0),  # Box: -36 … 84 °C
    "T_out_hist": (T_OUT_LOC, T_OUT_SCALE, 10.0),  # -125 … 175 °C
    "p_bar": (P_BAR_LOC, P_BAR_SCALE, 3.0),  # -20 … 130 kW
    "step_frac": (UNIT_LOC, UNIT_SCALE, 1.0),
    "weights": (UNIT_LOC, UNIT_SCALE, 1.0),
    "T_zone_lags": (T_ZONE_LOC, T_ZONE_SCALE, 10.0),
    "T_out_forecast": (T_OUT_LOC, T_OUT_SCALE, 10.0),
    "Q_solar_forecast": (Q_SOLAR_LOC, Q_SOLAR_SCALE, 10.0),  # -54 … 66 kW
}


def _int(value: Any, what: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, Integral) or int(value) < low:
        raise ValueError(f"{what}={value!r}: must be an integer >= {low}")
    return int(value)


@dataclass(frozen=True)
class ObservationSpec:
    """What the policy observes (module docstring); frozen, hashable, compared by value.

    Args:
        zone_history: ``h`` ≥ 1: the zone temperatures T_t … T_{t-h+1} (1: T_t only, the paper's);
            an env accepts ``h`` up to its ROM's lags (the shipped ROM, n_a = n_b = 3: 3).
        forecast: ``"none"`` (the paper's), ``"perfect"`` or ``"noisy"``: the next 48 intervals'
            T_out and building solar gain.
        forecast_seed: the ``noisy`` forecast's seed (with the day's month and day); 0 unless noisy.
    """

    zone_history: int = 1
    forecast: str = "none"
    forecast_seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "zone_history", _int(self.zone_history, "zone_history", 1))
        if not isinstance(self.forecast, str) or self.forecast not in FORECAST_KINDS:
            raise ValueError(f"forecast={self.forecast!r}: use one of {', '.join(FORECAST_KINDS)}")
        object.__setattr__(self, "forecast_seed", _int(self.forecast_seed, "forecast_seed", 0))
        if self.forecast != "noisy" and self.forecast_seed != 0:
            raise ValueError(
                f"forecast_seed={self.forecast_seed}: only the noisy forecast has a seed "
                f"(forecast={self.forecast!r}); leave it 0"
            )

    def __getstate__(self) -> dict[str, Any]:  # the fields only (not the cached layout arrays)
        return self.as_dict()

    def __setstate__(self, state: Mapping[str, Any]) -> None:
        for k in _FIELDS:
            object.__setattr__(self, k, state[k])

    # ------------------------------------------------------------------ (de)serialization
    @classmethod
    def coerce(cls, value: Any) -> "ObservationSpec":
        """``value`` as a spec: a spec, ``None`` (the default), a mapping of its fields (a policy
        file's record) or an object with them (a recipe's ``obs:`` section)."""
        if value is None:
            return DEFAULT_OBS
        if isinstance(value, cls):
            return value
        if not isinstance(value, Mapping):
            if not all(hasattr(value, k) for k in _FIELDS):
                raise TypeError(f"an observation spec must be an ObservationSpec or a mapping, got {value!r}")
            value = {k: getattr(value, k) for k in _FIELDS}
        unknown = sorted(set(value) - set(_FIELDS))
        if unknown:
            raise ValueError(f"observation spec: unknown key(s) {unknown} (it has {', '.join(_FIELDS)})")
        return cls(**dict(value))

    def as_dict(self) -> dict[str, Any]:
        """The fields as plain data (a policy file's ``obs`` record)."""
        return {k: getattr(self, k) for k in _FIELDS}

    @property
    def is_default(self) -> bool:
        """The paper's observation (the 108-vector)."""
        return self == DEFAULT_OBS

    def describe(self) -> str:
        """``"zone_history=3, forecast=noisy, forecast_seed=1"`` (error messages)."""
        seed = f", forecast_seed={self.forecast_seed}" if self.forecast == "noisy" else ""
        return f"zone_history={self.zone_history}, forecast={self.forecast}{seed}"

    # ------------------------------------------------------------------ the layout
    @functools.cached_property
    def pieces(self) -> tuple[tuple[str, int], ...]:
        """``(name, width)`` of every piece, in order: the paper's, then the enabled ones."""
        extra: list[tuple[str, int]] = []
        if self.zone_history > 1:
            extra.append(("T_zone_lags", C.N_ZONES * (self.zone_history - 1)))
        if self.forecast != "none":
            extra += [("T_out_forecast", FORECAST_STEPS), ("Q_solar_forecast", FORECAST_STEPS)]
        return tuple(C.OBS_PIECES) + tuple(extra)

    @functools.cached_property
    def slices(self) -> Mapping[str, slice]:
        """Slot of each piece in the vector (read-only)."""
        out, start = {}, 0
        for name, width in self.pieces:
            out[name] = slice(start, start + width)
            start += width
        return types.MappingProxyType(out)

    @property
    def piece_keys(self) -> tuple[str, ...]:
        return tuple(name for name, _ in self.pieces)

    @property
    def dim(self) -> int:
        """Size of the vector (the input of every policy in an env of this spec)."""
        return sum(width for _, width in self.pieces)

    @property
    def rows_after_day(self) -> int:
        """Dataset rows a day needs after its own 288 (48 with a forecast, else 0)."""
        return FORECAST_WINDOW - T_STEPS if self.forecast != "none" else 0

    @functools.cached_property
    def _affine(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        n = self.dim
        loc, scale = np.zeros(n), np.ones(n)
        low, high = np.full(n, -1.0), np.full(n, 1.0)
        for key, s in self.slices.items():
            if key == "time_features":  # the weekday flag is [0, 1]; sin/cos stay as they are
                w = s.start + (OBS_WEEKDAY - C.OBS_SLICES["time_features"].start)
                loc[w], scale[w] = UNIT_LOC, UNIT_SCALE
                continue
            loc[s], scale[s], lim = _NORM[key]
            low[s], high[s] = -lim, lim
        for a in (loc, scale, low, high):
            a.flags.writeable = False
        return loc, scale, low, high

    @property
    def loc(self) -> np.ndarray:
        """``(dim,)`` location of the fixed affine normalization (read-only)."""
        return self._affine[0]

    @property
    def scale(self) -> np.ndarray:
        """``(dim,)`` scale of the fixed affine normalization (read-only)."""
        return self._affine[1]

    @property
    def low(self) -> np.ndarray:
        """``(dim,)`` lower Box bound of the normalized vector (read-only)."""
        return self._affine[2]

    @property
    def high(self) -> np.ndarray:
        """``(dim,)`` upper Box bound of the normalized vector (read-only)."""
        return self._affine[3]

    def check_lags(self, lags: int, what: str = "this env's ROM") -> None:
        """``ValueError`` unless ``zone_history`` ≤ ``max(1, lags)`` (the zone temperatures a ROM of
        ``lags`` lags depends on)."""
        if self.zone_history > max(1, int(lags)):
            raise ValueError(
                f"observation zone_history={self.zone_history}: at most the ROM's lags max(n_a, n_b) "
                f"(the zone temperatures its state holds); {what} has {int(lags)}"
            )


_FIELDS: tuple[str, ...] = ("zone_history", "forecast", "forecast_seed")
#: the paper's observation: the 108-vector
DEFAULT_OBS: ObservationSpec = ObservationSpec()

#: the default spec's layout (the constants old imports use; every env reads its own spec's)
OBS_DIM: int = DEFAULT_OBS.dim
OBS_SLICES: dict[str, slice] = C.OBS_SLICES
PIECE_KEYS: tuple[str, ...] = DEFAULT_OBS.piece_keys
OBS_LOC, OBS_SCALE, OBS_LOW, OBS_HIGH = DEFAULT_OBS.loc, DEFAULT_OBS.scale, DEFAULT_OBS.low, DEFAULT_OBS.high
assert OBS_DIM == C.OBS_DIM and dict(DEFAULT_OBS.slices) == OBS_SLICES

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


def normalize_observation(pieces: Mapping[str, torch.Tensor], spec: ObservationSpec = DEFAULT_OBS) -> torch.Tensor:
    """Physical pieces (keys ``spec.piece_keys``, shapes ``(..., width)``) → normalized ``(..., spec.dim)``."""
    x = torch.cat([pieces[k] for k in spec.piece_keys], dim=-1)
    loc = torch.tensor(spec.loc, dtype=x.dtype, device=x.device)
    scale = torch.tensor(spec.scale, dtype=x.dtype, device=x.device)
    return (x - loc) / scale


def split_observation(obs: torch.Tensor, spec: ObservationSpec = DEFAULT_OBS) -> dict[str, torch.Tensor]:
    """Normalized ``(..., spec.dim)`` → physical pieces (inverse of :func:`normalize_observation`)."""
    if obs.shape[-1] != spec.dim:
        raise ValueError(
            f"observation must have {spec.dim} entries in its last dim (spec {spec.describe()}), "
            f"got shape {tuple(obs.shape)}"
        )
    loc = torch.tensor(spec.loc, dtype=obs.dtype, device=obs.device)
    scale = torch.tensor(spec.scale, dtype=obs.dtype, device=obs.device)
    x = obs * scale + loc
    return {k: x[..., s] for k, s in spec.slices.items()}
