"""Gymnasium face of the five-zone building env: one episode per env object.

Registered as ``"torchrl_bldg/FiveZone-v0"`` (``max_episode_steps=288``) when
:mod:`torchrl_bldg` is imported — cheaply, with a string entry point, without importing
torch. Without a prior import: ``gymnasium.make("torchrl_bldg:torchrl_bldg/FiveZone-v0")``.
It runs the very same
tensor code as :class:`~torchrl_bldg.envs.BuildingEnv` (shared per-dataset core, batch of
one), so dynamics, costs and observations are identical.

* ``observation_space``: ``Box(spec.low, spec.high, (spec.dim,), float32)`` of the env's
  observation spec (``obs=`` / ``EnvConfig.obs``; default ``Box(OBS_LOW, OBS_HIGH, (108,))``, the
  paper's 108-vector) — the normalized vector of :class:`BuildingEnv` (layout in
  :mod:`torchrl_bldg.envs.layout`).
* ``action_space``: ``Box(-1, 1, (6,), float32)`` normalized; mapped affinely to
  ``[ṁ1..ṁ5 kg/s, T_da °C]``; out-of-bound actions are clipped, NaN/inf raise ValueError;
  ``None``, scalars and other shapes raise ValueError saying shape ``(6,)`` is expected; bool and
  integer actions raise ValueError as in :class:`BuildingEnv` (never cast: ``True`` is no flow).
* ``reward`` = −stage cost; ``terminated`` after 288 steps (end of the day), never truncated.
* ``info`` (fresh objects every call): ``step_of_day``, ``month``, ``day``, ``T_zone``
  (5,) °C, ``rom_member`` (int, the episode's ROM ensemble member, -1 = nominal), and after
  a step ``discomfort``, ``energy`` kWh, ``dr_violation`` kW², ``power``
  kW, ``cost``, ``comfort_low``/``comfort_high`` °C, ``p_bar_now`` kW, ``action_physical`` (6,).
* ``mode="train"``: each reset draws a July day and a DR event (paper distribution) from a
  torch generator seeded from ``self.np_random`` (so ``reset(seed=s)`` is reproducible).
  ``mode="eval"``: ``cases`` (list[EpisodeSpec]) are run in order, cycling; a seeded reset
  restarts at the first case; ``reset(options={"case_index": i})`` picks one (``0 <= i < len(cases)``).
* ``rom_ensemble`` (or ``EnvConfig.rom_ensemble``): train resets also draw a member; eval
  cases run the nominal ROM (``options={"rom_member": k}`` on reset picks member ``k``, in
  either mode: ``-1`` nominal, ``0..M-1``).
* ``reset(options=…)`` keys: ``rom_member`` (train), ``case_index`` and ``rom_member`` (eval);
  another key, a case index or a member out of range raise ValueError (one line) before the
  reset changes anything. ``init_noise_std`` must be a finite number >= 0 (checked at construction).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import gymnasium as gym
import numpy as np
import torch

from .. import ENV_ID, register_gym_env
from ..building import constants as C
from ..building.rom import ARXParams
from ..data.dataset import BuildingDataset
from ..data.dr import EpisodeSpec
from .config import _UNSET, EnvConfig, RomEnsembleSpec, resolve_config
from .core import check_action_dtype, check_init_noise_std, get_core
from .layout import ROM_MEMBER_KEY, T_STEPS

__all__ = ["ENV_ID", "FiveZoneGymEnv", "register_gym_env"]
#: the keys ``reset(options=…)`` takes in each mode
RESET_OPTIONS = {"train": ("rom_member",), "eval": ("case_index", "rom_member")}
_STEP_INFO = ("discomfort", "energy", "dr_violation", "power", "cost", "comfort_low", "comfort_high", "p_bar_now")


class FiveZoneGymEnv(gym.Env):
    """Single-episode Gymnasium env; args as :class:`~torchrl_bldg.envs.BuildingEnv` (CPU only;
    ``config=EnvConfig(...)`` instead of ``dataset`` … ``occupied_hours``)."""

    metadata = {"render_modes": []}

    def __init__(
        self,
        mode: str = "train",
        cases: Sequence[EpisodeSpec] | None = None,
        dataset: BuildingDataset | None = _UNSET,
        rom: ARXParams | None = _UNSET,
        dtype: torch.dtype = _UNSET,
        train_months: tuple[int, ...] = _UNSET,
        occupied_hours: tuple[float, float] = _UNSET,
        init_noise_std: float = 0.0,
        render_mode: str | None = None,
        *,
        rom_ensemble: RomEnsembleSpec = _UNSET,
        obs: Any = _UNSET,
        config: EnvConfig | None = None,
    ) -> None:
        if mode not in ("train", "eval"):
            raise ValueError(f"mode must be 'train' or 'eval', got {mode!r}")
        if render_mode is not None:
            raise ValueError("FiveZoneGymEnv has no render modes")
        self.mode = mode
        self.init_noise_std = check_init_noise_std(init_noise_std)
        cfg = resolve_config(
            config,
            dataset=dataset,
            rom=rom,
            dtype=dtype,
            train_months=train_months,
            occupied_hours=occupied_hours,
            rom_ensemble=rom_ensemble,
            obs=obs,
        )
        if cfg.device.type != "cpu":
            raise ValueError(f"FiveZoneGymEnv runs on the CPU (numpy in, numpy out); got device {cfg.device}")
        self.config = cfg
        dtype = cfg.dtype
        self._core = get_core(cfg)
        self._cases = None
        if mode == "eval":
            if not cases:
                raise ValueError("mode='eval' needs a non-empty list of cases")
            self._cases = self._core.cases_to_td(list(cases))
            self._core.episodes(self._cases)
        self._next_case = 0
        self._gen = torch.Generator()
        self._gen.manual_seed(0)
        spec = cfg.obs
        self.observation_space = gym.spaces.Box(
            spec.low.astype(np.float32), spec.high.astype(np.float32), shape=(spec.dim,), dtype=np.float32
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(C.ACTION_DIM,), dtype=np.float32)
        self._ep = None
        self._T: torch.Tensor | None = None
        self._pending: torch.Tensor | None = None
        self._lags: torch.Tensor | None = None  # zone_history > 1: the previous zone temperatures
        self._t = 0
        self._buf = torch.empty(1, spec.dim, dtype=dtype)

    def _obs(self) -> np.ndarray:
        self._core.write_observation(self._buf, self._T, self._t, self._ep, self._lags)
        return self._buf[0].numpy().astype(np.float32)  # astype copies

    def _info(self) -> dict[str, Any]:
        return {
            "step_of_day": self._t,
            "month": self._month,
            "day": self._day,
            "T_zone": self._T[0].numpy().astype(np.float64),
            "rom_member": int(self._ep.rom_member[0]),
        }

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        options = self._checked_options(options)  # before the reset changes anything
        super().reset(seed=seed)
        self._gen.manual_seed(int(self.np_random.integers(0, 2**62)))
        if self.mode == "eval":
            if seed is not None:
                self._next_case = 0
            i = options.get("case_index", self._next_case % len(self._cases))
            self._next_case = i + 1
            cases = self._cases[i : i + 1]
        else:
            cases = self._core.sample_cases(1, self._gen, self.init_noise_std)
        if "rom_member" in options:
            cases = cases.clone().set(ROM_MEMBER_KEY, torch.tensor([options["rom_member"]]))
        self._ep = self._core.episodes(cases)
        self._T = self._ep.T_init.clone()
        self._pending = self._ep.pending0  # a ROM of L > 1 lags: its history terms (else None)
        self._lags = self._ep.T_lags0  # zone_history > 1: the previous zone temperatures (else None)
        self._t = 0
        r0 = int(self._ep.row0[0])
        self._month, self._day = int(self._core.row_month[r0]), int(self._core.row_day[r0])
        return self._obs(), self._info()

    def _checked_options(self, options: Any) -> dict[str, int]:
        """``reset(options=…)``: only this mode's keys (:data:`RESET_OPTIONS`), ``case_index`` one of the
        cases, ``rom_member`` a member of the env's ensemble (the core's check); ValueError otherwise."""
        if options is None:
            return {}
        if not isinstance(options, dict):
            raise ValueError(f"FiveZoneGymEnv.reset: options must be a dict, got {type(options).__name__}")
        valid = RESET_OPTIONS[self.mode]
        bad = [k for k in options if k not in valid]
        if bad:
            raise ValueError(
                f"FiveZoneGymEnv.reset: unknown option {bad[0]!r} in mode={self.mode!r}; "
                f"valid keys: {', '.join(map(repr, valid))}"
            )
        out = {}
        if "case_index" in options:
            i, n = options["case_index"], len(self._cases)
            if not _is_int(i) or not 0 <= i < n:
                raise ValueError(
                    f"FiveZoneGymEnv.reset: case_index={i!r}: expected an int in 0..{n - 1} (one of the cases)"
                )
            out["case_index"] = int(i)
        if "rom_member" in options:
            k = options["rom_member"]
            try:
                if not _is_int(k):
                    raise IndexError(f"ROM member {k!r} is not an int: {self._core.member_range()}")
                self._core.member_params(int(k))
            except IndexError as e:
                raise ValueError(f"FiveZoneGymEnv.reset: rom_member: {e}") from None
            out["rom_member"] = int(k)
        return out

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        if self._ep is None:
            raise RuntimeError("call reset() before step()")
        if self._t >= T_STEPS:
            raise RuntimeError("episode finished (288 steps); call reset()")
        a_phys = self._core.physical_action(_action_array(action))
        s = self._core.advance(self._T, a_phys, self._t, self._ep, self._pending)
        self._lags = self._core.next_lags(self._lags, self._T)
        self._T, self._pending = s.T_next, s.pending
        self._t += 1
        info = self._info()
        vals = torch.cat(
            [s.discomfort, s.energy, s.dr_violation, s.power, s.cost, s.comfort_low, s.comfort_high, s.p_bar_now]
        ).tolist()
        info.update(zip(_STEP_INFO, vals))
        info["action_physical"] = a_phys[0].numpy().astype(np.float64)
        terminated = self._t >= T_STEPS
        return self._obs(), -vals[4], terminated, False, info

    def episode_spec(self) -> EpisodeSpec:
        """Day and DR event of the current episode."""
        return self._core.spec(self._ep, 0)

    def episode_exogenous(self) -> dict[str, Any]:
        """Perfect forecast of the current episode (see ``BuildingEnv.episode_exogenous``)."""
        return self._core.exogenous(self._ep, 0)


def _is_int(x: Any) -> bool:
    return isinstance(x, (int, np.integer)) and not isinstance(x, (bool, np.bool_))


def _action_array(action: Any) -> torch.Tensor:
    """A Gymnasium action → ``(1, 6)`` float64 tensor; clear errors for None, scalars, wrong shapes,
    and bool/integer actions (BuildingEnv's check: never cast)."""
    want = f"an array of shape ({C.ACTION_DIM},) = [m_dot_1..m_dot_5, T_da] normalized in [-1, 1]"
    if action is None:
        raise ValueError(f"FiveZoneGymEnv.step: the action is None; expected {want}")
    try:
        arr = np.asarray(action)
    except (TypeError, ValueError) as e:
        raise ValueError(f"FiveZoneGymEnv.step: expected {want}, got {type(action).__name__} ({e})") from None
    if arr.shape != (C.ACTION_DIM,):
        raise ValueError(f"FiveZoneGymEnv.step: expected {want}, got shape {arr.shape}")
    check_action_dtype(arr, "FiveZoneGymEnv.step: the action")
    return torch.from_numpy(arr.astype(np.float64).reshape(1, C.ACTION_DIM))
