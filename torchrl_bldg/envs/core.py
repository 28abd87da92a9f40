"""The batch-independent simulation core of the building env: episodes, one step, one observation.

* :class:`EpisodeTables` — the per-episode tensors built once at reset (day row, DR event,
  initial state, the 336-step windows of T_out and P̄, the ROM member and — with an
  ensemble — its parameters gathered per entry; what the config's
  :class:`~.layout.ObservationSpec` adds: the zone temperatures before the day, the forecast windows).
* :class:`StepTerms` — what one step returns (next state and the step's cost terms).
* :class:`EnvCore` — everything that does not depend on the batch (exogenous series, ROM,
  per-step tables), with *the* step (:meth:`EnvCore.advance`) and *the* observation writer
  (:meth:`EnvCore.write_observation`) that the TorchRL env, the lean and differentiable
  rollouts and the Gymnasium face all run, for the config's observation spec (``core.obs``).
  Cached per :class:`~.config.EnvConfig` (:func:`get_core`).

Stepping state of a ``zone_history = h > 1`` observation: ``lags (n, h - 1, 5)``, the previous zone
temperatures newest first (``ep.T_lags0`` at 00:00, then :meth:`EnvCore.next_lags` after each step);
``None`` for ``h = 1``. Every face carries it beside ``T`` and hands it to the writer.

ROM ensemble: without one, the step runs :class:`~torchrl_bldg.building.rom.ARXModel` of
the nominal ROM (the single-ROM code path, unchanged; a ROM of ``L > 1`` lags:
:class:`~torchrl_bldg.building.rom_lagged.LaggedARXModel`). With ``M`` members (of the nominal
ROM's order), every episode has a member (cases key ``"rom_member"``, -1 = nominal), its
parameters are gathered once when the episodes are built (row ``member + 1`` of an
:class:`~torchrl_bldg.building.rom.ARXEnsembleModel`, or for ``L > 1`` a
:class:`~torchrl_bldg.building.rom_lagged.LaggedEnsembleModel`, of ``[nominal, *members]``; the
history terms at 00:00 under each entry's member) and the step is one batched program over the
per-entry parameters.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase

from ..building import constants as C
from ..building.actions import to_physical
from ..building.costs import comfort_band, discomfort, dr_violation, energy, hvac_power, stage_cost
from ..building.rom import ARXEnsembleModel, ARXModel, ARXParams, check_members
from ..building.rom_lagged import LaggedARXModel, LaggedEnsembleModel, lagged_history_terms, lagged_step
from ..data.dataset import BuildingDataset, DayError, ExogenousSeries
from ..data.dr import DREvent, EpisodeSpec, sample_dr_batch
from ..data.forecast_noise import ForecastNoise, apply_errors, forecast_errors
from .config import EnvConfig, default_dataset
from .layout import (
    CASE_KEYS,
    FORECAST_STEPS,
    FORECAST_WINDOW,
    HISTORY_STEPS,
    OBS_COS_HOUR,
    OBS_SIN_HOUR,
    OBS_SLICES,
    OBS_STEP_FRAC,
    OBS_WEEKDAY,
    P_BAR_LOC,
    P_BAR_SCALE,
    Q_SOLAR_LOC,
    Q_SOLAR_SCALE,
    ROM_MEMBER_KEY,
    T_OUT_LOC,
    T_OUT_SCALE,
    T_STEPS,
    T_ZONE_LOC,
    T_ZONE_SCALE,
    UNIT_LOC,
    UNIT_SCALE,
    WINDOW_STEPS,
)

__all__ = ["StepTerms", "cases_to_td", "check_action_dtype", "get_core"]

_S_T_ZONE = OBS_SLICES["T_zone"]
_S_T_OUT = OBS_SLICES["T_out_hist"]
_S_P_BAR = OBS_SLICES["p_bar"]
_S_WEIGHTS = OBS_SLICES["weights"]


class StepTerms(NamedTuple):
    """One step of all episodes (``EnvCore.advance``); all ``(n,)`` except ``T_next`` ``(n, 5)``."""

    T_next: torch.Tensor  #: zone temperatures T_{t+1} [°C]
    power: torch.Tensor  #: HVAC power P_t [kW]
    energy: torch.Tensor  #: E_t = P_t Δt [kWh]
    discomfort: torch.Tensor  #: ΣD over the zones on T_{t+1} [K or K²]
    dr_violation: torch.Tensor  #: V_t [kW²]
    cost: torch.Tensor  #: w_t · [ΣD, E, V]
    comfort_low: torch.Tensor  #: band of step t [°C]
    comfort_high: torch.Tensor  #: band of step t [°C]
    p_bar_now: torch.Tensor  #: P̄_t [kW]
    #: a ROM of L > 1 lags: the last L - 1 intervals' part of the next predictions (n, L - 1, 5); else None
    pending: torch.Tensor | None = None


@dataclass
class EpisodeTables:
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
    rom_member: torch.Tensor  # (n,) long, ROM ensemble member (-1 = nominal)
    rom: dict[str, torch.Tensor] | None = None  # with an ensemble: per-entry ARX parameters (ARXEnsembleModel.gather)
    # a ROM of L > 1 lags: the history terms at 00:00 (n, L - 1, 5), from the baseline run's last intervals
    pending0: torch.Tensor | None = None
    # zone_history h > 1: the zone temperatures T_{-1} … T_{-(h-1)} before 00:00 (n, h - 1, 5), the baseline run's
    T_lags0: torch.Tensor | None = None
    # a forecast: the windows of rows r0 … r0+335 (n, 336): T_out °C and the building's Q_solar kW (+ normalized)
    fc_T_out: torch.Tensor | None = None
    fc_T_out_n: torch.Tensor | None = None
    fc_Q_solar: torch.Tensor | None = None
    fc_Q_solar_n: torch.Tensor | None = None

    def assign(self, mask: torch.Tensor, other: "EpisodeTables") -> None:
        """Overwrite the entries ``mask`` (bool (n,)) with ``other`` (``mask.sum()`` episodes)."""
        idx = mask.nonzero().squeeze(-1)
        for name in self.__dataclass_fields__:
            mine, theirs = getattr(self, name), getattr(other, name)
            if isinstance(mine, dict):
                for k, v in mine.items():
                    v.index_copy_(0, idx, theirs[k])
            elif mine is not None:
                mine.index_copy_(0, idx, theirs)


class EnvCore:
    """Everything that does not depend on the batch: exogenous series, ROM, tables.

    Shared (cached) between env objects built from the same dataset/ROM/dtype/device —
    important for the Gymnasium face, where a vector env holds one object per episode.
    """

    def __init__(
        self,
        config: EnvConfig,
        dataset: BuildingDataset,
        rom: ARXParams,
        ensemble: Sequence[ARXParams] = (),
        ensemble_meta: dict[str, Any] | None = None,
    ) -> None:
        self.config = config
        self.dataset, self.rom_params = dataset, rom
        #: the ROM ensemble members 0 … M-1 (empty: every episode runs ``rom``) and their file's meta
        self.rom_members: tuple[ARXParams, ...] = tuple(ensemble)
        self.rom_ensemble_meta: dict[str, Any] = dict(ensemble_meta or {})
        dtype, device = config.dtype, config.device
        self.dtype, self.device = dtype, device
        self.occupied_hours = config.occupied_hours
        self.train_months = config.train_months
        #: the observation (its layout, and what the tables below add for it)
        self.obs = spec = config.obs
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
        # a day is usable when it has a previous-day history and a complete day of rows (and, with a
        # forecast in the observation, the 48 rows after it)
        self.valid_days = _usable_days(s, spec.rows_after_day)
        valid = torch.zeros(self.n_rows, dtype=torch.bool)
        for r in self.valid_days.values():
            valid[r] = True
        self.valid_row = valid.to(dev)
        train = sorted(r for (m, d), r in self.valid_days.items() if m in self.train_months)
        if not train:
            after = spec.rows_after_day
            fc = f"; a forecast in the observation needs {after} rows after a day" if after else ""
            raise ValueError(
                f"no usable days of months {self.train_months} in the dataset (has {min(s.days)}..{max(s.days)}{fc})"
            )
        self.train_rows = torch.tensor(train, dtype=torch.long, device=dev)
        #: L = max(n_a, n_b): a ROM of L > 1 lags carries the history terms as state (LaggedARXModel)
        self.lags = max(rom.n_a, rom.n_b)
        spec.check_lags(self.lags, f"the env's ROM (n_a={rom.n_a}, n_b={rom.n_b})")
        check_members(self.rom_members, "rom_ensemble", order=(rom.n_a, rom.n_b))  # the nominal ROM's order
        if self.lags > 1:
            self.rom = LaggedARXModel(rom, dtype=dtype).to(dev)
            self.m_dot_row = torch.as_tensor(
                b[[f"m_dot_{i + 1}" for i in range(C.N_ZONES)]].to_numpy(copy=True), dtype=dtype, device=dev
            )
            self.T_da_row = torch.as_tensor(b["T_da"].to_numpy(copy=True), dtype=dtype, device=dev)
        else:
            self.rom = ARXModel(rom, dtype=dtype).to(dev)
        # row 0: the nominal ROM, row k + 1: member k (None: the single-ROM path)
        stack = ARXEnsembleModel if self.lags == 1 else LaggedEnsembleModel
        self.rom_stack = stack([rom, *self.rom_members], dtype=dtype).to(dev) if self.rom_members else None
        # per-step tables, index t = 0 … 288
        t = torch.arange(T_STEPS + 1, dtype=torch.float64)
        ang = 2.0 * math.pi * t / T_STEPS
        self.hour_tab = (t / C.STEPS_PER_HOUR).to(dtype=dtype, device=dev)
        self.sin_tab = torch.sin(ang).to(dtype=dtype, device=dev)
        self.cos_tab = torch.cos(ang).to(dtype=dtype, device=dev)
        self.frac_tab = (t / T_STEPS).to(dtype=dtype, device=dev)
        self.frac_tab_n = (self.frac_tab - UNIT_LOC) / UNIT_SCALE
        self.weight_table = torch.tensor([C.W_NORMAL, C.W_DR], dtype=dtype, device=dev)  # (2, 3)
        self.weight_table_normalized = (self.weight_table - UNIT_LOC) / UNIT_SCALE
        # comfort band of step t for [non-weekday, weekday]: (289, 2) each, from costs.comfort_band
        lo, hi = comfort_band(self.hour_tab.unsqueeze(-1), torch.tensor([False, True], device=dev), self.occupied_hours)
        self.band_loweight_table, self.band_high_tab = lo.contiguous(), hi.contiguous()
        # the affine map of actions.to_physical as (offset, scale): phys = offset + scale * a_norm
        ends = to_physical(torch.tensor([[-1.0] * C.ACTION_DIM, [1.0] * C.ACTION_DIM], dtype=torch.float64))
        self.act_offset = ((ends[1] + ends[0]) / 2).to(dtype=dtype, device=dev)
        self.act_scale = ((ends[1] - ends[0]) / 2).to(dtype=dtype, device=dev)
        self.steps_win = torch.arange(WINDOW_STEPS, device=dev)
        self.hist_idx = torch.arange(HISTORY_STEPS, device=dev)
        self.lag_offsets = torch.arange(1, spec.zone_history, device=dev)  # T_{-1} … T_{-(h-1)}
        self._extra_pieces = not spec.is_default  # pieces after "weights" (the writer's only branch)
        if spec.forecast != "none":
            self.fc_day, self.fc_T_out_tab, self.fc_Q_solar_tab = self._forecast_tables(dataset)

    def _forecast_tables(self, dataset: BuildingDataset) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """The observation forecast of every usable day: ``(row → day index (n_rows,) long, -1 elsewhere,
        T_out (days, 336) °C, Q_solar summed over the zones (days, 336) kW)`` of rows r0 … r0+335 — from the
        float64 series (the MPC's), with the noisy mode's error (:mod:`torchrl_bldg.data.forecast_noise`,
        the default ``ForecastNoise``, ``[forecast_seed, month, day]``) — then in the env's dtype."""
        s64 = ExogenousSeries.from_trace(dataset.baseline, dtype=torch.float64)
        T_all, Q_all, Qi_all = (x.numpy() for x in (s64.T_out, s64.Q_solar, s64.Q_int))
        days = sorted(self.valid_days.items(), key=lambda kv: kv[1])
        index = torch.full((self.n_rows,), -1, dtype=torch.long)
        T_tab, Q_tab = np.empty((len(days), FORECAST_WINDOW)), np.empty((len(days), FORECAST_WINDOW))
        noise = ForecastNoise()
        for k, ((month, day), r0) in enumerate(days):
            rows = slice(r0, r0 + FORECAST_WINDOW)
            T, Q = T_all[rows], Q_all[rows]
            if self.obs.forecast == "noisy":
                e = forecast_errors(noise, self.obs.forecast_seed, month, day, FORECAST_WINDOW)
                T, Q, _ = apply_errors(T, Q, Qi_all[rows], e)
            T_tab[k], Q_tab[k] = T, Q.sum(-1)
            index[r0] = k
        as_t = lambda x: torch.as_tensor(x, dtype=self.dtype, device=self.device)  # noqa: E731
        return index.to(self.device), as_t(T_tab), as_t(Q_tab)

    # ------------------------------------------------------------------ cases
    def sample_cases(self, n: int, generator: torch.Generator, init_noise_std: float) -> TensorDict:
        dev = self.device
        pick = torch.randint(0, len(self.train_rows), (n,), generator=generator, device=dev)
        rows = self.train_rows[pick]
        has, start, dur, limit = sample_dr_batch(generator, n, device=dev)
        T0 = self.T_init_row[rows - 1]
        if init_noise_std > 0:
            T0 = T0 + init_noise_std * torch.randn(n, C.N_ZONES, generator=generator, device=dev, dtype=self.dtype)
        if self.rom_members:  # drawn last, and only with an ensemble (the other draws stay as without one)
            member = torch.randint(0, len(self.rom_members), (n,), generator=generator, device=dev)
        else:
            member = torch.full((n,), -1, dtype=torch.long, device=dev)
        return TensorDict(
            {
                "day_row": rows,
                "dr_start": start,
                "dr_duration": dur,
                "dr_limit": limit.to(self.dtype),
                "T_init": T0,
                ROM_MEMBER_KEY: member,
            },
            batch_size=[n],
            device=dev,
        )

    def cases_to_td(self, cases: Sequence[EpisodeSpec], rom_member: int | Sequence[int] | None = None) -> TensorDict:
        need = f" and, for the observation's forecast, the {self.obs.rows_after_day} rows after it"
        need = need if self.obs.forecast != "none" else ""
        td = _cases_td(cases, self.valid_days, self.T_init_row, self.dtype, self.device, rom_member, need)
        self.rom_member_of(td)  # validate the members now
        return td

    def rom_member_of(self, cases: TensorDictBase, n: int | None = None) -> torch.Tensor:
        """The ``(n,)`` long members of a cases TensorDict of ``n`` cases (default: its batch
        size) — ``-1`` (nominal) where the key is absent — checked against this core's
        ensemble (``ValueError`` naming the bad values)."""
        n = int(cases.batch_size.numel()) if n is None else int(n)
        if ROM_MEMBER_KEY not in cases.keys():
            return torch.full((n,), -1, dtype=torch.long, device=self.device)
        raw = cases.get(ROM_MEMBER_KEY)
        if raw.dtype.is_floating_point or raw.dtype.is_complex or raw.dtype == torch.bool:
            raise ValueError(f"cases[{ROM_MEMBER_KEY!r}] must be an integer tensor (int64), got dtype {raw.dtype}")
        member = raw.to(self.device).long().reshape(n).clone()
        M = len(self.rom_members)
        bad = (member < -1) | (member >= M)
        if bool(bad.any()):
            have = f"members 0..{M - 1} of its ROM ensemble" if M else "no ROM ensemble (only -1, the nominal ROM)"
            raise ValueError(
                f"cases[{ROM_MEMBER_KEY!r}] values {member[bad][:8].tolist()} are not members: this env has {have}"
            )
        return member

    def member_range(self) -> str:
        """The members of this core, in words (for error messages)."""
        M = len(self.rom_members)
        return f"-1 (nominal) or 0..{M - 1}" if M else "this env has no ROM ensemble (only -1, the nominal ROM)"

    def member_params(self, k: int) -> ARXParams:
        """The ARX parameters of member ``k`` (``-1``: the nominal ROM)."""
        M = len(self.rom_members)
        if isinstance(k, bool) or not -1 <= int(k) < M:
            raise IndexError(f"ROM member {k!r}{' out of range' if M else ''}: {self.member_range()}")
        return self.rom_params if int(k) == -1 else self.rom_members[int(k)]

    def episodes(self, cases: TensorDictBase) -> EpisodeTables:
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
            need = f" (the observation's forecast needs the {self.obs.rows_after_day} rows after a day)"
            raise ValueError(
                f"day_row values {bad[:8].tolist()} are not 00:00 rows of usable days"
                + (need if self.obs.forecast != "none" else "")
            )
        if ((start < 0) | (start >= T_STEPS) | (dur < 0)).any():
            raise ValueError("dr_start must be in 0..287 and dr_duration >= 0")
        if ((dur > 0) & (start + dur > T_STEPS)).any():
            i = int(((dur > 0) & (start + dur > T_STEPS)).nonzero()[0])
            raise ValueError(
                f"case {i}: a DR event from step {int(start[i])} for {int(dur[i])} "
                f"steps ends past midnight (step {T_STEPS}); an event lies inside its day"
            )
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
        rows_win = row0.unsqueeze(-1) - HISTORY_STEPS + self.steps_win  # (n, 336)
        T_out_win = self.T_out[rows_win]
        steps = self.steps_win.unsqueeze(0)
        in_dr = (steps >= start.unsqueeze(-1)) & (steps < end.unsqueeze(-1))
        p_bar = torch.where(in_dr, limit.unsqueeze(-1), torch.full_like(T_out_win, C.P_BAR_NORMAL))
        member = self.rom_member_of(cases, n)
        rom = None if self.rom_stack is None else self.rom_stack.gather(member + 1)
        fc: dict[str, torch.Tensor] = {}
        if self.obs.forecast != "none":
            k = self.fc_day[row0]
            fc["fc_T_out"], fc["fc_Q_solar"] = self.fc_T_out_tab[k], self.fc_Q_solar_tab[k]
            fc["fc_T_out_n"] = (fc["fc_T_out"] - T_OUT_LOC) / T_OUT_SCALE
            fc["fc_Q_solar_n"] = (fc["fc_Q_solar"] - Q_SOLAR_LOC) / Q_SOLAR_SCALE
        lags0 = None
        if self.obs.zone_history > 1:  # the baseline run's zone temperatures at the ends of rows r0-2, r0-3, …
            lags0 = self.T_init_row[row0.unsqueeze(-1) - 1 - self.lag_offsets]
        return EpisodeTables(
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
            rom_member=member,
            rom=rom,
            pending0=self.history_at(row0, rom) if self.lags > 1 else None,
            T_lags0=lags0,
            **fc,
        )

    def history_at(self, row0: torch.Tensor, rom: dict[str, torch.Tensor] | None = None) -> torch.Tensor:
        """A ROM of L > 1 lags: the history terms ``(n, L - 1, 5)`` of the baseline run's last
        ``L - 1`` intervals before rows ``row0`` (their measured start temperatures, the
        rule-based actions and the exogenous inputs: the plant's own past), under the nominal
        ROM or, with an ensemble, each entry's member (``rom``: :meth:`LaggedEnsembleModel.gather`)."""
        rows = row0.unsqueeze(-1) - (self.lags - 1) + torch.arange(self.lags - 1, device=row0.device)  # (n, L-1)
        return lagged_history_terms(
            self.rom.coefficients() if rom is None else rom,
            self.T_init_row[rows - 1],
            self.m_dot_row[rows],
            self.T_da_row[rows],
            self.T_out[rows],
            self.Q_solar[rows],
            self.Q_int[rows],
        )

    # ------------------------------------------------------------------ dynamics
    def physical_action(self, a_norm: torch.Tensor) -> torch.Tensor:
        """Check, clip to [-1, 1] and map a normalized ``(n, 6)`` action to physical units.

        Raises ``TypeError`` for a non-tensor, ``ValueError`` for another shape, a bool or
        integer dtype (never cast) and NaN/inf entries (naming them)."""
        if not isinstance(a_norm, torch.Tensor):
            raise TypeError(
                f"the action must be a tensor of shape (…, {C.ACTION_DIM}) "
                f"normalized in [-1, 1], got {type(a_norm).__name__}"
            )
        if a_norm.ndim < 1 or a_norm.shape[-1] != C.ACTION_DIM:
            raise ValueError(
                f"the action must have shape (…, {C.ACTION_DIM}) = [m_dot_1..m_dot_5, T_da] normalized in [-1, 1], "
                f"got shape {tuple(a_norm.shape)}"
            )
        check_action_dtype(a_norm, "BuildingEnv: the action")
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

    def advance(
        self,
        T: torch.Tensor,
        a_phys: torch.Tensor,
        t: int | torch.Tensor,
        ep: EpisodeTables,
        pending: torch.Tensor | None = None,
    ) -> StepTerms:
        """One step of all episodes: ``T_{t+1}`` and the step-``t`` terms (DESIGN.md stage cost).

        ``t`` is a Python int (all episodes at the same step: rollouts, Gymnasium) or a
        ``(n,)`` long tensor (TorchRL env after sub-batch resets). Pure function of its
        inputs (no in-place ops), so autograd passes through it. A ROM of ``L > 1`` lags also
        takes and returns the history terms (``pending``; ``ep.pending0`` at 00:00).
        """
        wd = ep.weekday_idx
        if isinstance(t, int):
            T_out = ep.T_out_win[:, HISTORY_STEPS + t]
            p_now = ep.p_bar[:, t]
            low = self.band_loweight_table[t].index_select(0, wd)
            high = self.band_high_tab[t].index_select(0, wd)
        else:
            T_out = ep.T_out_win.gather(1, (t + HISTORY_STEPS).unsqueeze(-1)).squeeze(-1)
            p_now = ep.p_bar.gather(1, t.unsqueeze(-1)).squeeze(-1)
            low = self.band_loweight_table[t, wd]
            high = self.band_high_tab[t, wd]
        rows = ep.row0 + t
        Q_solar = self.Q_solar.index_select(0, rows)
        Q_int = self.Q_int.index_select(0, rows)
        in_dr = (ep.dr_start <= t) & (ep.dr_end > t)
        m_dot, T_da = a_phys[:, : C.N_ZONES], a_phys[:, C.N_ZONES]
        power = hvac_power(m_dot, T_da, T_out)
        e = energy(power)
        pending_next = None
        if self.lags > 1:
            if pending is None:
                raise ValueError(f"a ROM of {self.lags} lags steps with its history terms (pending)")
            p = self.rom.coefficients() if ep.rom is None else ep.rom
            T_next, pending_next = lagged_step(p, T, pending, m_dot, T_da, T_out, Q_solar, Q_int)
        elif ep.rom is None:
            T_next = self.rom(T, m_dot, T_da, T_out, Q_solar, Q_int)
        else:
            T_next = ARXEnsembleModel.step(ep.rom, T, m_dot, T_da, T_out, Q_solar, Q_int)
        d = discomfort(T_next, low.unsqueeze(-1), high.unsqueeze(-1)).sum(-1)
        v = dr_violation(power, p_now)
        w = self.weight_table.index_select(0, in_dr.long())
        cost = stage_cost(w, d, e, v)
        return StepTerms(T_next, power, e, d, v, cost, low, high, p_now, pending_next)

    def next_lags(self, lags: torch.Tensor | None, T: torch.Tensor) -> torch.Tensor | None:
        """The zone-history state after a step from ``T`` (T_t): ``[T_t, lags[:, :-1]]`` ``(n, h - 1, 5)``
        (out of place: autograd passes); ``None`` for ``zone_history = 1``."""
        if lags is None:
            return None
        return torch.cat([T.unsqueeze(1), lags[:, :-1]], dim=1)

    def _check_lags(self, lags: torch.Tensor | None) -> None:
        if (lags is None) != (self.obs.zone_history == 1):
            raise ValueError(
                f"observation {self.obs.describe()}: the writer takes the previous zone temperatures "
                f"(lags (n, {self.obs.zone_history - 1}, 5)) exactly when zone_history > 1"
            )

    def physical_observation(
        self, T: torch.Tensor, t: torch.Tensor, ep: EpisodeTables, lags: torch.Tensor | None = None
    ) -> dict[str, torch.Tensor]:
        """Physical observation pieces (keys ``self.obs.piece_keys``) at per-episode steps ``t`` ((n,) long);
        ``lags``: the zone-history state (``zone_history > 1``, else None).

        The TorchRL env outputs these next to the normalized vector; ``normalize_observation``
        of them (with ``self.obs``) equals :meth:`write_observation` (tested).
        """
        self._check_lags(lags)
        idx = t.unsqueeze(-1) + self.hist_idx  # (n, 48)
        in_dr = (ep.dr_start <= t) & (ep.dr_end > t)
        f = ep.weekday.to(self.dtype)
        out = {
            "T_zone": T,
            "T_out_hist": ep.T_out_win.gather(1, idx),
            "time_features": torch.stack([f, self.sin_tab[t], self.cos_tab[t]], dim=-1),
            "p_bar": ep.p_bar.gather(1, idx),
            "step_frac": self.frac_tab[t].unsqueeze(-1),
            "weights": self.weight_table.index_select(0, in_dr.long()),
        }
        if lags is not None:
            out["T_zone_lags"] = lags.reshape(T.shape[0], -1)
        if self.obs.forecast != "none":
            out["T_out_forecast"] = ep.fc_T_out.gather(1, idx)
            out["Q_solar_forecast"] = ep.fc_Q_solar.gather(1, idx)
        return out

    def write_observation(
        self, out: torch.Tensor, T: torch.Tensor, t: int, ep: EpisodeTables, lags: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Write the normalized observation at the common step ``t`` into ``out`` ``(n, self.obs.dim)``;
        ``lags``: the zone-history state (``zone_history > 1``, else None).

        The one writer of the normalized vector. The lean rollout and the Gymnasium face
        reuse ``out`` every step; the differentiable rollout passes a fresh tensor each
        step, and autograd records the slice copies, so gradients flow from the
        observation back into ``T`` (and the previous ``T`` in ``lags``). Every slot is written
        (nothing carried over).
        """
        out[:, _S_T_ZONE].copy_(T).sub_(T_ZONE_LOC).div_(T_ZONE_SCALE)
        out[:, _S_T_OUT] = ep.T_out_win_n[:, t : t + HISTORY_STEPS]
        out[:, OBS_WEEKDAY] = ep.weekday_n
        out[:, OBS_SIN_HOUR] = self.sin_tab[t]
        out[:, OBS_COS_HOUR] = self.cos_tab[t]
        out[:, _S_P_BAR] = ep.p_bar_n[:, t : t + HISTORY_STEPS]
        out[:, OBS_STEP_FRAC] = self.frac_tab_n[t]
        in_dr = (ep.dr_start <= t) & (ep.dr_end > t)
        out[:, _S_WEIGHTS] = self.weight_table_normalized.index_select(0, in_dr.long())
        if not self._extra_pieces:
            return out
        spec = self.obs
        self._check_lags(lags)
        if lags is not None:
            out[:, spec.slices["T_zone_lags"]].copy_(lags.reshape(T.shape[0], -1)).sub_(T_ZONE_LOC).div_(T_ZONE_SCALE)
        if spec.forecast != "none":
            out[:, spec.slices["T_out_forecast"]] = ep.fc_T_out_n[:, t : t + FORECAST_STEPS]
            out[:, spec.slices["Q_solar_forecast"]] = ep.fc_Q_solar_n[:, t : t + FORECAST_STEPS]
        return out

    def observation(self, T: torch.Tensor, t: int, ep: EpisodeTables, lags: torch.Tensor | None = None) -> torch.Tensor:
        """A fresh normalized observation ``(n, self.obs.dim)`` (:meth:`write_observation` into a new tensor)."""
        buf = torch.empty(T.shape[0], self.obs.dim, dtype=self.dtype, device=self.device)
        return self.write_observation(buf, T, t, ep, lags)

    # ------------------------------------------------------------------ forecasts
    def exogenous(self, ep: EpisodeTables, i: int) -> dict[str, Any]:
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
            "T_out_hist": f64(self.T_out[r0 - HISTORY_STEPS : r0]),
            "p_bar": f64(ep.p_bar[i]),
            "dr_mask": dr_mask,
            "weights": w,
            "comfort_low": f64(low),
            "comfort_high": f64(high),
            "T_init": f64(ep.T_init[i]),
            "rom_member": int(ep.rom_member[i]),
            **(
                {"T_out_forecast": f64(ep.fc_T_out[i]), "Q_solar_forecast": f64(ep.fc_Q_solar[i])}
                if ep.fc_T_out is not None
                else {}
            ),
        }

    def spec(self, ep: EpisodeTables, i: int) -> EpisodeSpec:
        r0 = int(ep.row0[i])
        dur = int(ep.dr_end[i] - ep.dr_start[i])
        ev = None if dur == 0 else DREvent(int(ep.dr_start[i]), dur, float(ep.dr_limit[i]))
        return EpisodeSpec(int(self.row_month[r0]), int(self.row_day[r0]), ev)


def check_action_dtype(a: torch.Tensor | np.ndarray, what: str) -> None:
    """Refuse a bool/integer (or complex, object…) action tensor or array with a ValueError naming its
    dtype (no silent cast): BuildingEnv's and the Gymnasium face's one check."""
    floating = a.dtype.is_floating_point if isinstance(a, torch.Tensor) else np.issubdtype(a.dtype, np.floating)
    if not floating:
        raise ValueError(
            f"{what} must be a floating-point tensor normalized in [-1, 1] (bool/integer actions are not cast), "
            f"got dtype {a.dtype}"
        )


def check_init_noise_std(value: Any) -> float:
    """``init_noise_std`` (std [K] of the noise on the initial zone temperatures of train draws) as a
    float: a finite number >= 0, else a ValueError naming it (the env faces' one check)."""
    try:
        x = float(value)
    except (TypeError, ValueError):
        x = math.nan
    if isinstance(value, bool) or not (math.isfinite(x) and x >= 0):
        raise ValueError(
            f"init_noise_std={value!r}: must be a finite number >= 0 "
            "(std in K of the noise on the initial zone temperatures)"
        )
    return x


_CORES: dict[tuple, tuple[EnvCore, Any, Any, tuple[ARXParams, ...]]] = {}


def get_core(config: EnvConfig) -> EnvCore:
    """The (cached) core of ``config``; envs of equal configs share it (keyed on the identity
    of the dataset, ROM and ensemble member objects; an ensemble file is read once, so
    configs naming the same file share a core)."""
    dataset = config.resolved_dataset()
    rom = config.rom
    members, meta = config.resolved_rom_ensemble()
    key = (
        id(dataset),
        id(rom),
        tuple(id(m) for m in members),
        config.dtype,
        str(config.device),
        config.train_months,
        config.occupied_hours,
        config.obs,
    )
    hit = _CORES.get(key)
    if hit is not None and hit[1] is dataset and hit[2] is rom and all(a is b for a, b in zip(hit[3], members)):
        return hit[0]
    params = rom if rom is not None else config.resolved_rom()
    core = EnvCore(config, dataset, params, members, meta)
    _CORES[key] = (core, dataset, rom, members)  # keep refs so the ids stay valid
    return core


def _usable_days(series: ExogenousSeries, rows_after: int = 0) -> dict[tuple[int, int], int]:
    """Days with a previous-day history (48 rows), a complete day of rows and ``rows_after`` rows after it."""
    n_rows = int(series.T_out.shape[0])
    return {k: r for k, r in series.days.items() if r >= HISTORY_STEPS and r + T_STEPS + rows_after <= n_rows}


def _cases_td(
    cases: Sequence[EpisodeSpec],
    valid_days: Mapping[tuple[int, int], int],
    T_init_row: torch.Tensor,
    dtype: torch.dtype,
    device: torch.device | str,
    rom_member: int | Sequence[int] | None = None,
    need: str = "",
) -> TensorDict:
    rows, start, dur, limit = [], [], [], []
    for c in cases:
        key = (int(c.month), int(c.day))
        if key not in valid_days:
            raise DayError(
                f"day {key[0]:02d}-{key[1]:02d} is not a usable day of the dataset (it needs the previous "
                f"day for history and a full day of rows{need}; usable: {min(valid_days)}..{max(valid_days)})"
            )
        rows.append(valid_days[key])
        ev = c.dr
        start.append(0 if ev is None else int(ev.start))
        dur.append(0 if ev is None else int(ev.duration))
        limit.append(C.P_BAR_NORMAL if ev is None else float(ev.p_limit))
    rows_t = torch.tensor(rows, dtype=torch.long, device=T_init_row.device)
    member = torch.full((len(rows),), -1, dtype=torch.long)
    if rom_member is not None:
        given = torch.as_tensor(rom_member)
        if given.dtype.is_floating_point or given.dtype == torch.bool or given.ndim > 1:
            raise ValueError(f"rom_member must be an int or a sequence of ints, got {rom_member!r}")
        if given.ndim == 1 and given.shape[0] != len(rows):
            raise ValueError(f"rom_member has {given.shape[0]} entries for {len(rows)} cases")
        member = member.copy_(given.long().expand(len(rows)))
    return TensorDict(
        {
            "day_row": rows_t,
            "dr_start": torch.tensor(start, dtype=torch.long),
            "dr_duration": torch.tensor(dur, dtype=torch.long),
            "dr_limit": torch.tensor(limit, dtype=dtype),
            "T_init": T_init_row[rows_t - 1].to(dtype),
            ROM_MEMBER_KEY: member,
        },
        batch_size=[len(rows)],
    ).to(device)


def cases_to_td(
    cases: Sequence[EpisodeSpec],
    dataset: BuildingDataset | None = None,
    dtype: torch.dtype = torch.float32,
    device: torch.device | str = "cpu",
    rom_member: int | Sequence[int] | None = None,
) -> TensorDict:
    """``list[EpisodeSpec]`` → cases TensorDict (batch ``[len(cases)]``) for ``dataset``
    (default: the shipped dataset): ``day_row``, ``dr_start``, ``dr_duration`` (0 = no
    event), ``dr_limit`` [kW] (80 = no event), ``T_init`` (n, 5) = baseline midnight [°C]
    and ``rom_member`` int64 (``rom_member``: one member for all or one per case; default
    -1 = the nominal ROM; an env checks the values against its ensemble)."""
    dataset = dataset if dataset is not None else default_dataset()
    s = ExogenousSeries.from_trace(dataset.baseline, dtype=dtype)
    return _cases_td(cases, _usable_days(s), s.T_init, dtype, device, rom_member)
