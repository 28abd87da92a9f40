"""The batched grid-interactive five-zone building environment (SPEC §3, DESIGN.md).

One :class:`BuildingEnv` object simulates ``B`` independent one-day episodes (288 steps of
5 minutes, 00:00–24:00) of the ARX reduced-order model with one tensor program per step —
there is no Python loop over episodes. ``B`` may be anything from 1 to tens of thousands.

Construction
------------
``BuildingEnv(batch_size, mode="train", cases=None, dataset=None, rom=None, seed=0,
dtype=torch.float32, device="cpu", train_months=(7,), occupied_hours=(7.0, 19.0),
init_noise_std=0.0, physical_pieces=True)``

* ``dataset`` defaults to ``BuildingDataset.default()`` (the shipped Tampa data); the
  exogenous series and the initial states are read from its *baseline* trace.
* ``rom`` defaults to ``rom.json`` beside the dataset (``dataset.folder / "rom.json"``),
  else the shipped ``assets/tampa/rom.json``.
* ``mode="train"``: every reset draws, per reset entry, a day uniformly from the days of
  ``train_months`` present in the dataset (default July) and a DR event from the paper's
  distribution (:func:`torchrl_bldg.data.dr.sample_dr_batch`: probability 0.5, start on the
  5-minute grid in [11:00, 18:00], ``χ ~ U(0,1)``, ``d = 120(χ+1)`` min, ``P^DR = 30+20χ`` kW);
  the initial zone temperatures are the baseline run's midnight values plus
  ``N(0, init_noise_std²)`` °C. Draws come from the env's own ``torch.Generator``
  (seeded by ``seed`` / :meth:`set_seed`): same seed, same sequence of episodes.
* ``mode="eval"``: ``cases`` (a ``list[EpisodeSpec]`` or a cases TensorDict) fixes day and
  DR event of every batch entry. ``batch_size`` must be a multiple of ``len(cases)``;
  entry ``b`` gets ``cases[b % len(cases)]`` (so ``batch_size == len(cases)`` is one
  controller pass over the protocol, and a ``(k, n)`` reshape of the batch gives ``k``
  copies). Every reset of entry ``b`` restarts that same case, with no noise.

Time convention (DESIGN.md): the episode of the day starting at dataset row ``r0`` starts
from ``T_0 = T_init[r0-1]``; at step ``t`` the action is applied with exogenous row
``r0+t`` giving ``T_{t+1}``. The T_out history observed at step ``t`` is rows
``r0+t-48 … r0+t-1`` (previous day's data for early steps), the P̄ look-ahead is
``P̄_t … P̄_{t+47}`` (steps ≥ 288 belong to the next day and are ``P̄ = 80`` kW).

Observation (keys at the root after reset, under ``"next"`` after a step)
--------------------------------------------------------------------------
``"observation"`` ``(B, 108)`` = ``(x - OBS_LOC) / OBS_SCALE`` with *fixed* physical
constants (never running statistics), slots (:data:`OBS_SLICES`):

========  =================  ==================================  ==================
slot      key (physical)     physical content                    normalization
========  =================  ==================================  ==================
0:5       ``T_zone``         zone temperatures T_t, °C           (T - 24) / 6
5:53      ``T_out_hist``     T_out rows r0+t-48 … r0+t-1, °C     (T - 25) / 15
53:56     ``time_features``  [f_t weekday 0/1, sin, cos]          [2f-1, sin, cos]
56:104    ``p_bar``          P̄_t … P̄_{t+47}, kW                 (P - 55) / 25
104       ``step_frac``      t / 288                             2x - 1
105:108   ``weights``        w_t = [w_D, w_E, w_V] of step t     2w - 1
========  =================  ==================================  ==================

``sin, cos = sin(2π h/24), cos(2π h/24)`` with ``h = t/12`` the hour at the start of
step ``t``. Thus 18–30 °C zone temperatures, 10–40 °C outdoor temperatures and
30–80 kW limits map to [-1, 1]. Other keys: ``"step_of_day"`` ``(B,)`` int64 (t, 0…288),
``"month"``, ``"day"`` ``(B,)`` int64 (calendar day of the episode). With
``physical_pieces=False`` the six physical piece keys are omitted (smaller rollouts).

Step output (under ``"next"``): the observation keys of ``t+1`` and, describing step
``t`` (all ``(B,)`` unless noted, float): ``"discomfort"`` ΣD over the zones evaluated on
``T_{t+1}`` (K or K², cost units), ``"energy"`` E_t [kWh], ``"dr_violation"`` V_t [kW²],
``"power"`` P_t [kW], ``"cost"`` w_t·[ΣD, E, V], ``"comfort_low"``/``"comfort_high"`` band
of step t [°C], ``"p_bar_now"`` P̄_t [kW], ``"action_physical"`` ``(B, 6)`` the clipped
action in physical units [kg/s ×5, °C]; ``"reward"`` ``(B, 1)`` = −cost;
``"done"``/``"terminated"`` ``(B, 1)`` True after step 287 (the day is a finite horizon,
the step index is observed, so the end of the day is a true termination);
``"truncated"`` always False. After a reset the info keys are zeros.

Actions: ``"action"`` ``(B, 6)`` normalized in [-1, 1] (``actions.to_physical``);
out-of-bound values are clipped to [-1, 1] (= the physical bounds); NaN/inf raise
``ValueError`` naming the batch entries and values.

Explicit cases (common random numbers, the evaluation protocol)
----------------------------------------------------------------
A *cases TensorDict* (batch ``[n]``) has ``"day_row"`` int64 (dataset row of the day's
00:00 interval), ``"dr_start"`` int64 step, ``"dr_duration"`` int64 steps (0 = no
event), ``"dr_limit"`` float kW (80 when no event) and optionally ``"T_init"`` ``(n, 5)``
°C (default: the baseline midnight value). ``env.sample_cases(n, generator=None)`` draws
training cases (noise included in ``T_init``); :func:`cases_to_td` /
:meth:`BuildingEnv.cases_to_td` convert ``list[EpisodeSpec]``. ``env.reset(cases_td)``
(batch ``[B]``) pins the episodes of every entry — or of the ``"_reset"`` entries only.
TorchRL's auto-reset path (rollout, collectors) strips these keys, so training resets are
always fresh draws. For a manual partial reset pass the env's latest TensorDict with the
``"_reset"`` mask ``(B, 1)`` (and optionally the case keys): TorchRL keeps the input's
values for the entries not reset and pads keys missing from the input with zeros.

Lean rollout (ES)
-----------------
``env.evaluate_policy(policy, cases=None)`` runs ``policy: Tensor (n, 108) → Tensor (n, 6)``
(normalized obs → normalized action) for 288 steps on ``n`` episodes (``cases``, or
``batch_size`` fresh draws in train mode / the fixed cases in eval mode) under
``torch.no_grad`` without TensorDicts inside the loop and without storing the trajectory.
Returns ``TensorDict(batch [n])`` with episode sums ``"return"``, ``"cost"``,
``"discomfort"``, ``"energy"`` [kWh], ``"dr_violation"`` [kW²] and the episode maximum
``"peak_power"`` [kW]. It does not touch the env's stepping state. The observation tensor
handed to the policy is a buffer reused every step: a policy must not keep a reference
to it. Throughput (``benchmarks/env_throughput.py``): > 1e6 env steps/s from B ≈ 1024 on
2 CPU cores; when the cores are shared with other jobs, ``torch.set_num_threads(1)`` is
much faster than two intra-op threads.

State and stepping
------------------
The env is stateful (like a simulator): zone temperatures, step counters and the
per-episode exogenous windows (built once per reset) live in the env object; ``step``
reads only ``"action"`` from its input. Stepping an entry whose day is over raises
``RuntimeError`` (reset it first). All entries of a fresh reset share the step index, but
after sub-batch resets they may differ — every entry has its own ``step_of_day``.

Module constants: :data:`OBS_DIM` (108), :data:`OBS_SLICES`, :data:`OBS_LOC` /
:data:`OBS_SCALE` (the affine constants, numpy (108,)), :data:`OBS_LOW` /
:data:`OBS_HIGH` (bounds of the Gymnasium Box: ±10 for temperatures, ±3 for P̄, ±1 for
the rest), :data:`PIECE_KEYS`, :data:`INFO_KEYS`, :data:`CASE_KEYS`.

Classical controllers
---------------------
:func:`controller_obs` turns a TensorDict of the env into DESIGN.md obs dicts (one per
batch entry); :class:`ControllerPolicy` wraps one controller per entry (or one stateless
controller for all) into a TensorDict policy (calling ``reset(spec)`` at step 0), e.g.
``env.rollout(288, ControllerPolicy(env, RuleBasedController()))``; ``env.episode_spec(i)`` and
``env.episode_exogenous(i)`` give the case and the perfect forecast (T_out, Q_solar, Q_int
of the day's 288 rows, P̄, weights, comfort band, initial state) of batch entry ``i``
(MPC with perfect forecasts on exactly the env's cases).

The Gymnasium face (one episode per object, registered as ``"torchrl_bldg/FiveZone-v0"``)
is :class:`torchrl_bldg.envs.gym_env.FiveZoneGymEnv`; it runs this module's tensor code.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..building import constants as C
from ..building.actions import to_normalized, to_physical
from ..building.costs import comfort_band, discomfort, dr_violation, energy, hvac_power, stage_cost
from ..building.rom import ARXModel, ARXParams
from ..data.dataset import ASSETS_DIR, DEFAULT_SITE, BuildingDataset, ExogenousSeries
from ..data.dr import DREvent, EpisodeSpec, sample_dr_batch

__all__ = [
    "BuildingEnv",
    "ControllerPolicy",
    "OBS_DIM",
    "OBS_SLICES",
    "OBS_LOC",
    "OBS_SCALE",
    "OBS_LOW",
    "OBS_HIGH",
    "INFO_KEYS",
    "PIECE_KEYS",
    "CASE_KEYS",
    "cases_to_td",
    "controller_obs",
    "normalize_observation",
    "split_observation",
    "default_rom",
]

# ----------------------------------------------------------------------------- layout
K: int = C.DR_NOTICE_STEPS  # 48: T_out history length = P̄ look-ahead = DR notice
T_STEPS: int = C.STEPS_PER_DAY  # 288
WIN: int = T_STEPS + K  # 336: per-episode window length of T_out (r0-48 … r0+287) and P̄ (steps 0 … 335)
OBS_DIM: int = C.N_ZONES + K + 3 + K + 1 + 3  # 108

#: slot of each physical piece in the 108-vector
OBS_SLICES: dict[str, slice] = {
    "T_zone": slice(0, 5),
    "T_out_hist": slice(5, 53),
    "time_features": slice(53, 56),
    "p_bar": slice(56, 104),
    "step_frac": slice(104, 105),
    "weights": slice(105, 108),
}
PIECE_KEYS: tuple[str, ...] = tuple(OBS_SLICES)
#: fixed affine normalization constants (physical ranges, see module docstring)
T_ZONE_LOC, T_ZONE_SCALE = 24.0, 6.0  # 18–30 °C → [-1, 1]
T_OUT_LOC, T_OUT_SCALE = 25.0, 15.0  # 10–40 °C → [-1, 1]
P_BAR_LOC, P_BAR_SCALE = 55.0, 25.0  # 30–80 kW → [-1, 1]
UNIT_LOC, UNIT_SCALE = 0.5, 0.5  # [0, 1] → [-1, 1]


def _affine() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    loc, scale = np.zeros(OBS_DIM), np.ones(OBS_DIM)
    low, high = np.full(OBS_DIM, -1.0), np.full(OBS_DIM, 1.0)
    s = OBS_SLICES
    loc[s["T_zone"]], scale[s["T_zone"]] = T_ZONE_LOC, T_ZONE_SCALE
    loc[s["T_out_hist"]], scale[s["T_out_hist"]] = T_OUT_LOC, T_OUT_SCALE
    loc[53], scale[53] = UNIT_LOC, UNIT_SCALE  # weekday flag; sin/cos stay as they are
    loc[s["p_bar"]], scale[s["p_bar"]] = P_BAR_LOC, P_BAR_SCALE
    loc[s["step_frac"]], scale[s["step_frac"]] = UNIT_LOC, UNIT_SCALE
    loc[s["weights"]], scale[s["weights"]] = UNIT_LOC, UNIT_SCALE
    # Box bounds of the Gymnasium face: generous physical envelopes for temperatures
    # (-36 … 84 °C zone, -125 … 175 °C outdoor) and limits (P̄ from -20 to 130 kW).
    for key, lim in (("T_zone", 10.0), ("T_out_hist", 10.0), ("p_bar", 3.0)):
        low[s[key]], high[s[key]] = -lim, lim
    return loc, scale, low, high


OBS_LOC, OBS_SCALE, OBS_LOW, OBS_HIGH = _affine()
OBS_LOC.flags.writeable = OBS_SCALE.flags.writeable = OBS_LOW.flags.writeable = OBS_HIGH.flags.writeable = False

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
#: keys of a cases TensorDict ("T_init" optional on input)
CASE_KEYS: tuple[str, ...] = ("day_row", "dr_start", "dr_duration", "dr_limit")


def normalize_observation(pieces: Mapping[str, torch.Tensor]) -> torch.Tensor:
    """Physical pieces (keys :data:`PIECE_KEYS`, shapes ``(..., n)``) → normalized ``(..., 108)``."""
    x = torch.cat([pieces[k] for k in PIECE_KEYS], dim=-1)
    loc = torch.tensor(OBS_LOC, dtype=x.dtype, device=x.device)
    scale = torch.tensor(OBS_SCALE, dtype=x.dtype, device=x.device)
    return (x - loc) / scale


def split_observation(obs: torch.Tensor) -> dict[str, torch.Tensor]:
    """Normalized ``(..., 108)`` → physical pieces (inverse of :func:`normalize_observation`)."""
    loc = torch.tensor(OBS_LOC, dtype=obs.dtype, device=obs.device)
    scale = torch.tensor(OBS_SCALE, dtype=obs.dtype, device=obs.device)
    x = obs * scale + loc
    return {k: x[..., s] for k, s in OBS_SLICES.items()}


# ----------------------------------------------------------------------------- data
def default_rom(dataset: BuildingDataset | None = None) -> ARXParams:
    """The ROM that goes with ``dataset``: ``dataset.folder / "rom.json"`` when present,
    else the shipped ``assets/<DEFAULT_SITE>/rom.json``."""
    candidates = []
    if dataset is not None and dataset.folder is not None:
        candidates.append(Path(dataset.folder) / "rom.json")
    candidates.append(ASSETS_DIR / DEFAULT_SITE / "rom.json")
    for path in candidates:
        if path.exists():
            return ARXParams.load(path)
    raise FileNotFoundError(
        f"no ROM found (looked for {[str(p) for p in candidates]}); pass rom=ARXParams(...) explicitly"
    )


_DEFAULT_DATASET: BuildingDataset | None = None


def _default_dataset() -> BuildingDataset:
    global _DEFAULT_DATASET
    if _DEFAULT_DATASET is None:
        _DEFAULT_DATASET = BuildingDataset.default()
    return _DEFAULT_DATASET


@dataclass
class _Episodes:
    """Per-episode tensors built once at reset (n episodes)."""

    row0: torch.Tensor  # (n,) long, dataset row of 00:00
    weekday: torch.Tensor  # (n,) bool
    weekday_idx: torch.Tensor  # (n,) long 0/1
    weekday_n: torch.Tensor  # (n,) float, normalized weekday flag (observation slot)
    dr_start: torch.Tensor  # (n,) long
    dr_end: torch.Tensor  # (n,) long, start + duration (== start when no event)
    dr_limit: torch.Tensor  # (n,) float kW
    T_init: torch.Tensor  # (n, 5) °C
    T_out_win: torch.Tensor  # (n, 336) T_out rows r0-48 … r0+287 °C
    T_out_win_n: torch.Tensor  # normalized
    p_bar: torch.Tensor  # (n, 336) P̄ steps 0 … 335 kW
    p_bar_n: torch.Tensor  # normalized

    def assign(self, mask: torch.Tensor, other: "_Episodes") -> None:
        """Overwrite the entries ``mask`` (bool (n,)) with ``other`` (``mask.sum()`` episodes)."""
        idx = mask.nonzero().squeeze(-1)
        for name in self.__dataclass_fields__:
            getattr(self, name).index_copy_(0, idx, getattr(other, name))


class _Core:
    """Everything that does not depend on the batch: exogenous series, ROM, tables.

    Shared (cached) between env objects built from the same dataset/ROM/dtype/device —
    important for the Gymnasium face, where a vector env holds one object per episode.
    """

    def __init__(
        self,
        dataset: BuildingDataset,
        rom: ARXParams,
        dtype: torch.dtype,
        device: torch.device,
        train_months: tuple[int, ...],
        occupied_hours: tuple[float, float],
    ) -> None:
        self.dataset, self.rom_params = dataset, rom
        self.dtype, self.device = dtype, device
        self.occupied_hours = (float(occupied_hours[0]), float(occupied_hours[1]))
        self.train_months = tuple(int(m) for m in train_months)
        s = ExogenousSeries.from_trace(dataset.baseline, dtype=dtype)
        self.series = s
        dev = device
        self.T_out = s.T_out.to(dev)
        self.T_out_n = (self.T_out - T_OUT_LOC) / T_OUT_SCALE
        self.Q_solar = s.Q_solar.to(dev).contiguous()
        self.Q_int = s.Q_int.to(dev).contiguous()
        self.weekday_row = s.weekday.to(dev)
        self.T_init_row = s.T_init.to(dev)
        self.n_rows = int(self.T_out.shape[0])
        b = dataset.baseline
        self.row_month = torch.as_tensor(b["month"].to_numpy(copy=True), dtype=torch.long, device=dev)
        self.row_day = torch.as_tensor(b["day"].to_numpy(copy=True), dtype=torch.long, device=dev)
        # a day is usable when it has a previous-day history and a complete day of rows
        self.valid_days = _usable_days(s)
        valid = torch.zeros(self.n_rows, dtype=torch.bool)
        for r in self.valid_days.values():
            valid[r] = True
        self.valid_row = valid.to(dev)
        train = sorted(r for (m, d), r in self.valid_days.items() if m in self.train_months)
        if not train:
            raise ValueError(
                f"no usable days of months {self.train_months} in the dataset "
                f"(has {min(s.days)}..{max(s.days)})"
            )
        self.train_rows = torch.tensor(train, dtype=torch.long, device=dev)
        self.rom = ARXModel(rom, dtype=dtype).to(dev)
        # per-step tables, index t = 0 … 288
        t = torch.arange(T_STEPS + 1, dtype=torch.float64)
        ang = 2.0 * math.pi * t / T_STEPS
        self.hour_tab = (t / C.STEPS_PER_HOUR).to(dtype=dtype, device=dev)
        self.sin_tab = torch.sin(ang).to(dtype=dtype, device=dev)
        self.cos_tab = torch.cos(ang).to(dtype=dtype, device=dev)
        self.frac_tab = (t / T_STEPS).to(dtype=dtype, device=dev)
        self.w_tab = torch.tensor([C.W_NORMAL, C.W_DR], dtype=dtype, device=dev)  # (2, 3)
        self.w_tab_n = (self.w_tab - UNIT_LOC) / UNIT_SCALE
        # comfort band of step t for [non-weekday, weekday]: (289, 2) each, from costs.comfort_band
        lo, hi = comfort_band(self.hour_tab.unsqueeze(-1), torch.tensor([False, True], device=dev), self.occupied_hours)
        self.band_low_tab, self.band_high_tab = lo.contiguous(), hi.contiguous()
        # the affine map of actions.to_physical as (offset, scale): phys = offset + scale * a_norm
        ends = to_physical(torch.tensor([[-1.0] * C.ACTION_DIM, [1.0] * C.ACTION_DIM], dtype=torch.float64))
        self.act_offset = ((ends[1] + ends[0]) / 2).to(dtype=dtype, device=dev)
        self.act_scale = ((ends[1] - ends[0]) / 2).to(dtype=dtype, device=dev)
        self.steps_win = torch.arange(WIN, device=dev)
        self.hist_idx = torch.arange(K, device=dev)

    # ------------------------------------------------------------------ cases
    def sample_cases(self, n: int, generator: torch.Generator, init_noise_std: float) -> TensorDict:
        dev = self.device
        pick = torch.randint(0, len(self.train_rows), (n,), generator=generator, device=dev)
        rows = self.train_rows[pick]
        has, start, dur, limit = sample_dr_batch(generator, n, device=dev)
        T0 = self.T_init_row[rows - 1]
        if init_noise_std > 0:
            T0 = T0 + init_noise_std * torch.randn(n, C.N_ZONES, generator=generator, device=dev, dtype=self.dtype)
        return TensorDict(
            {
                "day_row": rows,
                "dr_start": start,
                "dr_duration": dur,
                "dr_limit": limit.to(self.dtype),
                "T_init": T0,
            },
            batch_size=[n],
            device=dev,
        )

    def cases_to_td(self, cases: Sequence[EpisodeSpec]) -> TensorDict:
        return _cases_td(cases, self.valid_days, self.T_init_row, self.dtype, self.device)

    def episodes(self, cases: TensorDictBase) -> _Episodes:
        """Validate a cases TensorDict and build its per-episode tensors."""
        missing = [k for k in CASE_KEYS if k not in cases.keys()]
        if missing:
            raise KeyError(f"cases TensorDict lacks keys {missing} (needs {list(CASE_KEYS)}, optional 'T_init')")
        dev = self.device
        # clones: the episode tensors are updated in place by sub-batch resets
        row0 = cases.get("day_row").to(dev).long().reshape(-1).clone()
        n = row0.shape[0]
        start = cases.get("dr_start").to(dev).long().reshape(n).clone()
        dur = cases.get("dr_duration").to(dev).long().reshape(n).clone()
        limit = cases.get("dr_limit").to(device=dev, dtype=self.dtype).reshape(n).clone()
        if ((row0 < 0) | (row0 >= self.n_rows)).any() or not bool(self.valid_row[row0.clamp(0, self.n_rows - 1)].all()):
            bad = row0[~self.valid_row[row0.clamp(0, self.n_rows - 1)] | (row0 < 0) | (row0 >= self.n_rows)]
            raise ValueError(f"day_row values {bad[:8].tolist()} are not 00:00 rows of usable days")
        if ((start < 0) | (start >= T_STEPS) | (dur < 0)).any():
            raise ValueError("dr_start must be in 0..287 and dr_duration >= 0")
        has = dur > 0
        if (has & ~(torch.isfinite(limit) & (limit > 0))).any():
            raise ValueError("dr_limit must be a positive finite number of kW where dr_duration > 0")
        if "T_init" in cases.keys():
            T0 = cases.get("T_init").to(device=dev, dtype=self.dtype).reshape(n, C.N_ZONES)
            if not bool(torch.isfinite(T0).all()):
                raise ValueError("T_init contains NaN/inf")
        else:
            T0 = self.T_init_row[row0 - 1]
        limit = torch.where(has, limit, torch.full_like(limit, C.P_BAR_NORMAL))
        start = torch.where(has, start, torch.zeros_like(start))
        end = start + dur
        rows_win = row0.unsqueeze(-1) - K + self.steps_win  # (n, 336)
        T_out_win = self.T_out[rows_win]
        steps = self.steps_win.unsqueeze(0)
        in_dr = (steps >= start.unsqueeze(-1)) & (steps < end.unsqueeze(-1))
        p_bar = torch.where(in_dr, limit.unsqueeze(-1), torch.full_like(T_out_win, C.P_BAR_NORMAL))
        return _Episodes(
            row0=row0,
            weekday=self.weekday_row[row0],
            weekday_idx=self.weekday_row[row0].long(),
            weekday_n=(self.weekday_row[row0].to(self.dtype) - UNIT_LOC) / UNIT_SCALE,
            dr_start=start,
            dr_end=end,
            dr_limit=limit,
            T_init=T0.clone(),
            T_out_win=T_out_win,
            T_out_win_n=(T_out_win - T_OUT_LOC) / T_OUT_SCALE,
            p_bar=p_bar,
            p_bar_n=(p_bar - P_BAR_LOC) / P_BAR_SCALE,
        )

    # ------------------------------------------------------------------ dynamics
    def physical_action(self, a_norm: torch.Tensor) -> torch.Tensor:
        """Check, clip to [-1, 1] and map a normalized ``(n, 6)`` action to physical units."""
        if a_norm.shape[-1] != C.ACTION_DIM:
            raise ValueError(f"action must have {C.ACTION_DIM} entries in its last dim, got shape {tuple(a_norm.shape)}")
        finite = torch.isfinite(a_norm).all(-1)
        if not bool(finite.all()):
            bad = (~finite).nonzero().squeeze(-1)
            more = f" (+{len(bad) - 8} more)" if len(bad) > 8 else ""
            raise ValueError(
                f"BuildingEnv: NaN/inf in the action of batch entries {bad[:8].tolist()}{more} "
                f"({len(bad)} of {a_norm.shape[0]}); their actions: {a_norm[bad[:4]].tolist()}"
            )
        return self.to_physical_clipped(a_norm)

    def to_physical_clipped(self, a_norm: torch.Tensor) -> torch.Tensor:
        """Clip to [-1, 1] and apply the ``actions.to_physical`` affine map (no checks)."""
        return torch.addcmul(self.act_offset, a_norm.to(self.dtype).clamp(-1.0, 1.0), self.act_scale)

    def advance(self, T: torch.Tensor, a_phys: torch.Tensor, t: int | torch.Tensor, ep: _Episodes):
        """One step of all episodes: ``T_{t+1}`` and the step-``t`` terms (DESIGN.md stage cost).

        ``t`` is a Python int (all episodes at the same step: lean path) or a ``(n,)`` long tensor.
        Returns ``(T_next, power, E, ΣD, V, cost, low, high, p_bar_now)``.
        """
        wd = ep.weekday_idx
        if isinstance(t, int):
            T_out = ep.T_out_win[:, K + t]
            p_now = ep.p_bar[:, t]
            low = self.band_low_tab[t].index_select(0, wd)
            high = self.band_high_tab[t].index_select(0, wd)
        else:
            T_out = ep.T_out_win.gather(1, (t + K).unsqueeze(-1)).squeeze(-1)
            p_now = ep.p_bar.gather(1, t.unsqueeze(-1)).squeeze(-1)
            low = self.band_low_tab[t, wd]
            high = self.band_high_tab[t, wd]
        rows = ep.row0 + t
        Q_solar = self.Q_solar.index_select(0, rows)
        Q_int = self.Q_int.index_select(0, rows)
        in_dr = (ep.dr_start <= t) & (ep.dr_end > t)
        m_dot, T_da = a_phys[:, : C.N_ZONES], a_phys[:, C.N_ZONES]
        power = hvac_power(m_dot, T_da, T_out)
        e = energy(power)
        T_next = self.rom(T, m_dot, T_da, T_out, Q_solar, Q_int)
        d = discomfort(T_next, low.unsqueeze(-1), high.unsqueeze(-1)).sum(-1)
        v = dr_violation(power, p_now)
        w = self.w_tab.index_select(0, in_dr.long())
        cost = stage_cost(w, d, e, v)
        return T_next, power, e, d, v, cost, low, high, p_now

    def pieces(self, T: torch.Tensor, t: torch.Tensor, ep: _Episodes) -> dict[str, torch.Tensor]:
        """Physical observation pieces at per-episode steps ``t`` ((n,) long)."""
        idx = t.unsqueeze(-1) + self.hist_idx  # (n, 48)
        in_dr = (ep.dr_start <= t) & (ep.dr_end > t)
        f = ep.weekday.to(self.dtype)
        return {
            "T_zone": T,
            "T_out_hist": ep.T_out_win.gather(1, idx),
            "time_features": torch.stack([f, self.sin_tab[t], self.cos_tab[t]], dim=-1),
            "p_bar": ep.p_bar.gather(1, idx),
            "step_frac": self.frac_tab[t].unsqueeze(-1),
            "weights": self.w_tab.index_select(0, in_dr.long()),
        }

    def obs_lean(self, out: torch.Tensor, T: torch.Tensor, t: int, ep: _Episodes) -> torch.Tensor:
        """Write the normalized observation at the common step ``t`` into ``out`` (n, 108).

        The one writer of the normalized vector: the lean rollout reuses ``out`` every step,
        the differentiable rollout passes a fresh tensor each step (autograd records the
        slice copies, so gradients flow from the observation back into ``T``).
        """
        out[:, 0:5].copy_(T).sub_(T_ZONE_LOC).div_(T_ZONE_SCALE)
        out[:, 5:53] = ep.T_out_win_n[:, t : t + K]
        out[:, 53] = ep.weekday_n
        out[:, 54] = self.sin_tab[t]
        out[:, 55] = self.cos_tab[t]
        out[:, 56:104] = ep.p_bar_n[:, t : t + K]
        out[:, 104] = (self.frac_tab[t] - UNIT_LOC) / UNIT_SCALE
        in_dr = (ep.dr_start <= t) & (ep.dr_end > t)
        out[:, 105:108] = self.w_tab_n.index_select(0, in_dr.long())
        return out

    # ------------------------------------------------------------------ forecasts
    def exogenous(self, ep: _Episodes, i: int) -> dict[str, Any]:
        r0 = int(ep.row0[i])
        rows = slice(r0, r0 + T_STEPS)
        start, end = int(ep.dr_start[i]), int(ep.dr_end[i])
        dr_mask = np.zeros(T_STEPS, dtype=bool)
        dr_mask[start:end] = True
        weekday = bool(ep.weekday[i])
        hour = self.hour_tab[:T_STEPS]
        low, high = comfort_band(hour, torch.tensor(weekday), self.occupied_hours)
        w = np.where(dr_mask[:, None], np.asarray(C.W_DR), np.asarray(C.W_NORMAL))
        f64 = lambda x: x.detach().to("cpu", torch.float64).numpy().copy()  # noqa: E731
        return {
            "spec": self.spec(ep, i),
            "month": int(self.row_month[r0]),
            "day": int(self.row_day[r0]),
            "weekday": weekday,
            "row": r0,
            "hour": f64(hour),
            "T_out": f64(self.T_out[rows]),
            "Q_solar": f64(self.Q_solar[rows]),
            "Q_int": f64(self.Q_int[rows]),
            "T_out_hist": f64(self.T_out[r0 - K : r0]),
            "p_bar": f64(ep.p_bar[i]),
            "dr_mask": dr_mask,
            "weights": w,
            "comfort_low": f64(low),
            "comfort_high": f64(high),
            "T_init": f64(ep.T_init[i]),
        }

    def spec(self, ep: _Episodes, i: int) -> EpisodeSpec:
        r0 = int(ep.row0[i])
        dur = int(ep.dr_end[i] - ep.dr_start[i])
        ev = None if dur == 0 else DREvent(int(ep.dr_start[i]), dur, float(ep.dr_limit[i]))
        return EpisodeSpec(int(self.row_month[r0]), int(self.row_day[r0]), ev)


_CORES: dict[tuple, tuple[_Core, Any, Any]] = {}


def _get_core(
    dataset: BuildingDataset | None,
    rom: ARXParams | None,
    dtype: torch.dtype,
    device: torch.device,
    train_months: tuple[int, ...],
    occupied_hours: tuple[float, float],
) -> _Core:
    dataset = dataset if dataset is not None else _default_dataset()
    key = (id(dataset), id(rom), dtype, str(device), tuple(train_months), tuple(occupied_hours))
    hit = _CORES.get(key)
    if hit is not None and hit[1] is dataset and hit[2] is rom:
        return hit[0]
    params = rom if rom is not None else default_rom(dataset)
    core = _Core(dataset, params, dtype, device, tuple(train_months), tuple(occupied_hours))
    _CORES[key] = (core, dataset, rom)  # keep refs so the ids stay valid
    return core


def _usable_days(series: ExogenousSeries) -> dict[tuple[int, int], int]:
    """Days with a previous-day history (48 rows) and a complete day of rows."""
    n_rows = int(series.T_out.shape[0])
    return {k: r for k, r in series.days.items() if r >= K and r + T_STEPS <= n_rows}


def _cases_td(
    cases: Sequence[EpisodeSpec],
    valid_days: Mapping[tuple[int, int], int],
    T_init_row: torch.Tensor,
    dtype: torch.dtype,
    device: torch.device | str,
) -> TensorDict:
    rows, start, dur, limit = [], [], [], []
    for c in cases:
        key = (int(c.month), int(c.day))
        if key not in valid_days:
            raise KeyError(
                f"day {key[0]:02d}-{key[1]:02d} is not a usable day of the dataset (it needs the previous "
                f"day for history and a full day of rows; usable: {min(valid_days)}..{max(valid_days)})"
            )
        rows.append(valid_days[key])
        ev = c.dr
        start.append(0 if ev is None else int(ev.start))
        dur.append(0 if ev is None else int(ev.duration))
        limit.append(C.P_BAR_NORMAL if ev is None else float(ev.p_limit))
    rows_t = torch.tensor(rows, dtype=torch.long, device=T_init_row.device)
    return TensorDict(
        {
            "day_row": rows_t,
            "dr_start": torch.tensor(start, dtype=torch.long),
            "dr_duration": torch.tensor(dur, dtype=torch.long),
            "dr_limit": torch.tensor(limit, dtype=dtype),
            "T_init": T_init_row[rows_t - 1].to(dtype),
        },
        batch_size=[len(rows)],
    ).to(device)


def cases_to_td(
    cases: Sequence[EpisodeSpec],
    dataset: BuildingDataset | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
) -> TensorDict:
    """``list[EpisodeSpec]`` → cases TensorDict (batch ``[len(cases)]``) for ``dataset``
    (default: the shipped dataset): ``day_row``, ``dr_start``, ``dr_duration`` (0 = no
    event), ``dr_limit`` [kW] (80 = no event), ``T_init`` (n, 5) = baseline midnight [°C]."""
    dataset = dataset if dataset is not None else _default_dataset()
    s = ExogenousSeries.from_trace(dataset.baseline, dtype=dtype)
    return _cases_td(cases, _usable_days(s), s.T_init, dtype, device)


# ----------------------------------------------------------------------------- rollout
def _rollout(
    core: _Core,
    policy: Callable[[torch.Tensor], torch.Tensor],
    ep: _Episodes,
    check_finite: bool,
    differentiable: bool,
    bptt_truncation: int | None,
) -> TensorDict:
    """The 288-step rollout behind :meth:`BuildingEnv.evaluate_policy` (grad mode set by the caller)."""
    n = ep.row0.shape[0]
    dt, dev = core.dtype, core.device
    obs = torch.empty(n, OBS_DIM, dtype=dt, device=dev)
    T = ep.T_init.clone()
    acc = torch.zeros(4, n, dtype=dt, device=dev)  # cost, ΣD, E, V
    peak = torch.full((n,), -math.inf, dtype=dt, device=dev)
    k = int(bptt_truncation) if bptt_truncation is not None else 0
    for t in range(T_STEPS):
        if differentiable:
            obs = torch.empty(n, OBS_DIM, dtype=dt, device=dev)  # fresh: the graph keeps the old one
        core.obs_lean(obs, T, t, ep)
        a = policy(obs)
        a_phys = core.physical_action(a) if check_finite else core.to_physical_clipped(a)
        T, power, e, d, v, cost, _, _, _ = core.advance(T, a_phys, t, ep)
        if differentiable:
            acc = acc + torch.stack((cost, d, e, v))
            peak = torch.maximum(peak, power)
            if k and (t + 1) % k == 0:
                T = T.detach()
        else:
            acc[0] += cost
            acc[1] += d
            acc[2] += e
            acc[3] += v
            torch.maximum(peak, power, out=peak)
    return TensorDict(
        {
            "return": -acc[0],
            "cost": acc[0],
            "discomfort": acc[1],
            "energy": acc[2],
            "dr_violation": acc[3],
            "peak_power": peak,
        },
        batch_size=[n],
        device=dev,
    )


# ----------------------------------------------------------------------------- env
class BuildingEnv(EnvBase):
    """Batched five-zone ROM environment; see the module docstring for the full contract.

    Args:
        batch_size: number ``B`` of parallel, independent episodes.
        mode: ``"train"`` (random July days and DR events) or ``"eval"`` (fixed ``cases``).
        cases: eval mode: ``list[EpisodeSpec]`` or cases TensorDict; ``B`` must be a
            multiple of its length (entry ``b`` runs case ``b % len(cases)``).
        dataset: building dataset (default: the shipped one).
        rom: ARX parameters (default: ``rom.json`` beside the dataset, else the shipped ROM).
        seed: seed of the env's ``torch.Generator`` (episode draws).
        dtype: float dtype of all tensors (``torch.float32`` or ``torch.float64``).
        device: torch device.
        train_months: months whose days are drawn in train mode.
        occupied_hours: ``[start, end)`` hours of the narrow comfort band on weekdays.
        init_noise_std: std [K] of Gaussian noise on the initial zone temperatures (train draws).
        physical_pieces: also output the physical observation pieces (default True).
    """

    batch_locked = True

    def __init__(
        self,
        batch_size: int,
        mode: str = "train",
        cases: Sequence[EpisodeSpec] | TensorDictBase | None = None,
        dataset: BuildingDataset | None = None,
        rom: ARXParams | None = None,
        seed: int = 0,
        dtype: torch.dtype = torch.float32,
        device: torch.device | str = "cpu",
        train_months: tuple[int, ...] = (7,),
        occupied_hours: tuple[float, float] = C.OCCUPIED_HOURS,
        init_noise_std: float = 0.0,
        physical_pieces: bool = True,
    ) -> None:
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if mode not in ("train", "eval"):
            raise ValueError(f"mode must be 'train' or 'eval', got {mode!r}")
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {dtype}")
        if init_noise_std < 0:
            raise ValueError("init_noise_std must be >= 0")
        device = torch.device(device)
        super().__init__(device=device, batch_size=torch.Size([int(batch_size)]))
        self.mode = mode
        self.dtype = dtype
        self.init_noise_std = float(init_noise_std)
        self.physical_pieces = bool(physical_pieces)
        self._core = _get_core(dataset, rom, dtype, device, tuple(train_months), tuple(occupied_hours))
        self._gen = torch.Generator(device=device)
        self._gen.manual_seed(int(seed))
        B = int(batch_size)
        self._eval_cases: TensorDict | None = None
        if mode == "eval":
            if cases is None:
                raise ValueError("mode='eval' needs cases (list[EpisodeSpec] or a cases TensorDict)")
            td = cases if isinstance(cases, TensorDictBase) else self._core.cases_to_td(list(cases))
            n = td.batch_size[0]
            if n == 0 or B % n != 0:
                raise ValueError(f"eval mode: batch_size {B} must be a positive multiple of len(cases) = {n}")
            idx = torch.arange(B, device=device) % n
            self._eval_cases = td.to(device)[idx]
            self._core.episodes(self._eval_cases)  # validate now
        elif cases is not None:
            raise ValueError("cases are only used with mode='eval' (pass them to reset()/evaluate_policy() in train mode)")
        self._ep: _Episodes | None = None
        self._T: torch.Tensor | None = None
        self._t: torch.Tensor | None = None
        self._make_specs()

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        B = self.batch_size
        f, dev = self.dtype, self.device

        def box(*shape: int) -> Unbounded:
            return Unbounded(shape=(*B, *shape), dtype=f, device=dev)

        obs = {"observation": box(OBS_DIM)}
        if self.physical_pieces:
            obs.update(
                T_zone=box(5), T_out_hist=box(K), time_features=box(3), p_bar=box(K), step_frac=box(1), weights=box(3)
            )
        obs.update(
            step_of_day=Bounded(low=0, high=T_STEPS, shape=B, dtype=torch.int64, device=dev),
            month=Unbounded(shape=B, dtype=torch.int64, device=dev),
            day=Unbounded(shape=B, dtype=torch.int64, device=dev),
        )
        for k in INFO_KEYS:
            obs[k] = box(C.ACTION_DIM) if k == "action_physical" else box()
        self.observation_spec = Composite(obs, shape=B, device=dev)
        self.action_spec = Bounded(low=-1.0, high=1.0, shape=(*B, C.ACTION_DIM), dtype=f, device=dev)
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=f, device=dev)
        self.done_spec = Composite(
            done=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            terminated=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            truncated=Categorical(2, shape=(*B, 1), dtype=torch.bool, device=dev),
            shape=B,
            device=dev,
        )

    # ------------------------------------------------------------------ seeding / cases
    def _set_seed(self, seed: int | None) -> None:
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._gen.manual_seed(int(seed))

    @property
    def generator(self) -> torch.Generator:
        """The env's generator (episode draws in train mode)."""
        return self._gen

    def sample_cases(self, n: int, generator: torch.Generator | None = None) -> TensorDict:
        """Draw ``n`` training cases (July days, paper DR distribution, noisy ``T_init``).

        Args:
            n: number of cases.
            generator: torch generator (default: the env's own, which advances).
        Returns:
            TensorDict(batch ``[n]``) with ``day_row``, ``dr_start``, ``dr_duration``,
            ``dr_limit`` [kW] and ``T_init`` ``(n, 5)`` [°C].
        """
        return self._core.sample_cases(int(n), generator if generator is not None else self._gen, self.init_noise_std)

    def cases_to_td(self, cases: Sequence[EpisodeSpec]) -> TensorDict:
        """``list[EpisodeSpec]`` → cases TensorDict of this env's dataset/dtype/device."""
        return self._core.cases_to_td(list(cases))

    @property
    def eval_cases(self) -> TensorDict | None:
        """Eval mode: the cases TensorDict of the ``B`` entries (tiled), else None."""
        return self._eval_cases

    def _default_cases(self, n: int, mask: torch.Tensor | None = None) -> TensorDict:
        if self.mode == "eval":
            return self._eval_cases if mask is None else self._eval_cases[mask]
        return self.sample_cases(n)

    # ------------------------------------------------------------------ TorchRL API
    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        B = self.batch_size[0]
        mask = None
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset").reshape(B).to(torch.bool)
            if bool(mask.all()):
                mask = None
        if self._ep is None and mask is not None:
            mask = None  # first reset: everything
        pinned = tensordict is not None and any(k in tensordict.keys() for k in CASE_KEYS)
        n = B if mask is None else int(mask.sum())
        if n > 0:
            if pinned:
                cases = tensordict.select(*CASE_KEYS, "T_init", strict=False)
                cases = cases if mask is None else cases[mask]
            else:
                cases = self._default_cases(n, mask)
            ep = self._core.episodes(cases)
            if mask is None:
                self._ep = ep
                self._T = ep.T_init.clone()
                self._t = torch.zeros(B, dtype=torch.long, device=self.device)
            else:
                self._ep.assign(mask, ep)
                self._T = torch.where(mask.unsqueeze(-1), self._ep.T_init, self._T)
                self._t = torch.where(mask, torch.zeros_like(self._t), self._t)
        out = self._observation_td()
        zeros = torch.zeros(B, dtype=self.dtype, device=self.device)
        for k in INFO_KEYS:
            out.set(k, torch.zeros(B, C.ACTION_DIM, dtype=self.dtype, device=self.device) if k == "action_physical" else zeros.clone())
        done = (self._t >= T_STEPS).unsqueeze(-1)
        out.set("done", done)
        out.set("terminated", done.clone())
        out.set("truncated", torch.zeros_like(done))
        return out

    def _observation_td(self) -> TensorDict:
        core, ep, t = self._core, self._ep, self._t
        pieces = core.pieces(self._T, t, ep)
        data: dict[str, torch.Tensor] = {"observation": normalize_observation(pieces)}
        if self.physical_pieces:
            data.update(pieces)
        data["step_of_day"] = t.clone()
        data["month"] = core.row_month[ep.row0]
        data["day"] = core.row_day[ep.row0]
        return TensorDict(data, batch_size=self.batch_size, device=self.device)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._ep is None:
            raise RuntimeError("BuildingEnv: call reset() before step()")
        finished = self._t >= T_STEPS
        if bool(finished.any()):
            raise RuntimeError(
                f"BuildingEnv: step() on finished episodes (batch entries {finished.nonzero().squeeze(-1)[:8].tolist()}); "
                "reset them first (a '_reset' mask resets a sub-batch)"
            )
        a_phys = self._core.physical_action(tensordict.get("action"))
        T_next, power, e, d, v, cost, low, high, p_now = self._core.advance(self._T, a_phys, self._t, self._ep)
        self._T = T_next
        self._t = self._t + 1
        out = self._observation_td()
        out.update(
            {
                "discomfort": d,
                "energy": e,
                "dr_violation": v,
                "power": power,
                "cost": cost,
                "comfort_low": low,
                "comfort_high": high,
                "p_bar_now": p_now,
                "action_physical": a_phys,
                "reward": (-cost).unsqueeze(-1),
            }
        )
        done = (self._t >= T_STEPS).unsqueeze(-1)
        out.set("done", done)
        out.set("terminated", done.clone())
        out.set("truncated", torch.zeros_like(done))
        return out

    # ------------------------------------------------------------------ lean / differentiable rollout
    def evaluate_policy(
        self,
        policy: Callable[[torch.Tensor], torch.Tensor],
        cases: TensorDictBase | Sequence[EpisodeSpec] | None = None,
        *,
        check_finite: bool = True,
        differentiable: bool = False,
        bptt_truncation: int | None = None,
    ) -> TensorDict:
        """Run ``policy`` for one full day on each case and return episode sums.

        One implementation of the step (``_Core.advance``) and of the observation
        (``_Core.obs_lean``) serves both modes; they differ only in how tensors are held:

        * ``differentiable=False`` (lean, ES): under ``torch.no_grad``; the observation is
          one buffer rewritten in place every step (a policy must not keep a reference to
          it) and the sums are accumulated in place.
        * ``differentiable=True`` (DPC): with grad enabled; every step writes a fresh
          observation tensor and the sums are built out of place, so the returned sums
          carry the graph back to the policy's parameters (and to ``T_init`` if it requires
          grad). ``bptt_truncation=k`` detaches the zone-temperature state after every
          ``k`` steps (truncated BPTT; the per-step cost terms keep their gradient through
          the actions of the step).

        Args:
            policy: ``obs (n, 108) normalized → action (n, 6) normalized``.
            cases: cases TensorDict or ``list[EpisodeSpec]`` (any ``n``); default: ``B``
                fresh training draws (train mode, advancing the env generator) or the
                fixed cases (eval mode).
            check_finite: raise ``ValueError`` on NaN/inf actions (one reduction per step).
            differentiable: keep the autograd graph (see above).
            bptt_truncation: only with ``differentiable``: detach ``T`` every this many steps.
        Returns:
            TensorDict(batch ``[n]``): ``"return"`` (Σ reward), ``"cost"``, ``"discomfort"``,
            ``"energy"`` [kWh], ``"dr_violation"`` [kW²], ``"peak_power"`` [kW].
        """
        if bptt_truncation is not None:
            if not differentiable:
                raise ValueError("bptt_truncation needs differentiable=True")
            if int(bptt_truncation) < 1:
                raise ValueError(f"bptt_truncation must be a positive number of steps, got {bptt_truncation}")
        core = self._core
        if cases is None:
            cases = self._default_cases(self.batch_size[0])
        elif not isinstance(cases, TensorDictBase):
            cases = core.cases_to_td(list(cases))
        with torch.set_grad_enabled(bool(differentiable)):
            return _rollout(core, policy, core.episodes(cases), check_finite, bool(differentiable), bptt_truncation)

    # ------------------------------------------------------------------ introspection
    def _check_reset(self) -> _Episodes:
        if self._ep is None:
            raise RuntimeError("BuildingEnv: call reset() first")
        return self._ep

    def episode_spec(self, i: int) -> EpisodeSpec:
        """Day and DR event of batch entry ``i``'s current episode."""
        return self._core.spec(self._check_reset(), int(i))

    def episode_exogenous(self, i: int, cases: TensorDictBase | None = None) -> dict[str, Any]:
        """Perfect forecast of batch entry ``i``'s current episode (or of ``cases[i]``).

        Returns a dict of numpy float64 arrays / Python scalars: ``spec`` (EpisodeSpec),
        ``month``, ``day``, ``weekday``, ``row`` (dataset row of 00:00), ``hour`` (288,) h,
        ``T_out`` (288,) °C, ``Q_solar`` (288, 5) kW, ``Q_int`` (288, 5) kW for steps
        0…287 (rows r0 … r0+287), ``T_out_hist`` (48,) °C (rows r0-48 … r0-1), ``p_bar``
        (336,) kW (P̄ of steps 0…335), ``dr_mask`` (288,) bool, ``weights`` (288, 3),
        ``comfort_low``/``comfort_high`` (288,) °C and ``T_init`` (5,) °C.
        """
        if cases is not None:
            ep = self._core.episodes(cases[int(i) : int(i) + 1])
            return self._core.exogenous(ep, 0)
        return self._core.exogenous(self._check_reset(), int(i))

    @property
    def rom_params(self) -> ARXParams:
        """The ARX parameters the env simulates."""
        return self._core.rom_params

    @property
    def dataset(self) -> BuildingDataset:
        return self._core.dataset

    @property
    def occupied_hours(self) -> tuple[float, float]:
        return self._core.occupied_hours

    def controller_obs(self, td: TensorDictBase) -> list[dict[str, Any]]:
        """Same as :func:`controller_obs`."""
        return controller_obs(td)


# ----------------------------------------------------------------------------- controllers
def controller_obs(td: TensorDictBase) -> list[dict[str, Any]]:
    """DESIGN.md controller observations, one dict per batch entry of an env TensorDict.

    Reads ``step_of_day``, ``month``, ``day`` and the physical pieces (``T_zone``,
    ``T_out_hist``, ``time_features``; recovered from ``"observation"`` when the env was
    built with ``physical_pieces=False``). Keys: ``step_of_day`` (int), ``hour`` (float,
    interval start), ``weekday`` (bool), ``month``, ``day`` (int), ``T`` (np (5,) °C),
    ``T_out`` (float °C, last completed interval).
    """
    if "T_zone" in td.keys():
        T, T_hist, tf = td.get("T_zone"), td.get("T_out_hist"), td.get("time_features")
    else:
        p = split_observation(td.get("observation"))
        T, T_hist, tf = p["T_zone"], p["T_out_hist"], p["time_features"]
    T = T.detach().to("cpu", torch.float64).numpy().reshape(-1, C.N_ZONES)
    T_last = T_hist[..., -1].detach().to("cpu", torch.float64).numpy().reshape(-1)
    wd = (tf[..., 0] > 0.5).cpu().numpy().reshape(-1)
    step = td.get("step_of_day").cpu().numpy().reshape(-1)
    month = td.get("month").cpu().numpy().reshape(-1)
    day = td.get("day").cpu().numpy().reshape(-1)
    return [
        {
            "step_of_day": int(step[b]),
            "hour": float(step[b]) / C.STEPS_PER_HOUR,
            "weekday": bool(wd[b]),
            "month": int(month[b]),
            "day": int(day[b]),
            "T": T[b].copy(),
            "T_out": float(T_last[b]),
        }
        for b in range(T.shape[0])
    ]


class ControllerPolicy:
    """TensorDict policy running classical controllers (DESIGN.md interface) in a BuildingEnv.

    Args:
        env: the env (used for batch size, dtype and ``episode_spec`` at step 0).
        controllers: one controller for all entries (it must then be stateless) or a
            sequence of ``B`` controllers, one per batch entry.

    ``policy(td)`` writes ``td["action"]`` (normalized ``(B, 6)``) from the physical
    actions; at ``step_of_day == 0`` it calls ``controller.reset(env.episode_spec(b))``
    where the controller has a ``reset``.
    """

    def __init__(self, env: BuildingEnv, controllers: Callable | Sequence[Callable]) -> None:
        B = env.batch_size[0]
        if isinstance(controllers, Sequence):
            if len(controllers) != B:
                raise ValueError(f"need {B} controllers (one per batch entry), got {len(controllers)}")
            self.controllers = list(controllers)
            self._shared = False
        else:
            self.controllers = [controllers] * B
            self._shared = True
        self.env = env

    def __call__(self, td: TensorDictBase) -> TensorDictBase:
        obs = controller_obs(td)
        acts = np.empty((len(obs), C.ACTION_DIM))
        for b, o in enumerate(obs):
            ctrl = self.controllers[b]
            if o["step_of_day"] == 0 and hasattr(ctrl, "reset") and not (self._shared and b > 0):
                ctrl.reset(None if self._shared else self.env.episode_spec(b))
            acts[b] = np.asarray(ctrl(o), dtype=np.float64)
        a = torch.as_tensor(acts, dtype=torch.float64)
        td.set("action", to_normalized(a).to(device=self.env.device, dtype=self.env.dtype))
        return td
