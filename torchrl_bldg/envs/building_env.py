"""The batched grid-interactive five-zone building environment: the TorchRL face (PROBLEM.md §3, DESIGN.md).

One :class:`BuildingEnv` simulates ``B`` independent one-day episodes (288 steps of 5 min) of the ARX
ROM with one tensor program per step; the simulation is a :class:`~.sim.BuildingSim` (``env.sim``) and
this module adds the TorchRL stepping face (specs, ``_reset``, ``_step``). Its contract — observation
layout, step outputs, action checks, pinned resets, state — is docs/ENV.md.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

from ..building import constants as C
from ..building.rom import ARXParams
from ..data.dataset import BuildingDataset
from ..data.dr import EpisodeSpec
from .config import _UNSET, EnvConfig, RomEnsembleSpec, default_rom
from .controllers import controller_obs
from .core import EnvCore, EpisodeTables, StepTerms, cases_to_td
from .layout import (
    CASE_KEYS,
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
from .sim import BuildingSim, check_batch_size

__all__ = [
    "BuildingEnv",
    "BuildingSim",
    "EnvConfig",
    "StepTerms",
    "OBS_DIM",
    "OBS_SLICES",
    "OBS_LOC",
    "OBS_SCALE",
    "OBS_LOW",
    "OBS_HIGH",
    "INFO_KEYS",
    "PIECE_KEYS",
    "CASE_KEYS",
    "DR_KEYS",
    "ROM_MEMBER_KEY",
    "cases_to_td",
    "controller_obs",
    "normalize_observation",
    "split_observation",
    "default_rom",
]


class _MessageKeyError(KeyError):
    """A KeyError whose message prints as written (not as a quoted repr)."""

    def __str__(self) -> str:
        return str(self.args[0]) if self.args else ""


class BuildingEnv(EnvBase):
    """Batched five-zone ROM environment (TorchRL face of a :class:`BuildingSim`); see the module docstring.

    Args:
        batch_size: number ``B`` of parallel, independent episodes (an ``int`` ≥ 1).
        mode: ``"train"`` (random July days and DR events) or ``"eval"`` (fixed ``cases``).
        cases: eval mode: ``list[EpisodeSpec]`` or cases TensorDict; ``B`` must be a
            multiple of its length (entry ``b`` runs case ``b % len(cases)``).
        dataset: building dataset (default: the shipped one).
        rom: ARX parameters (default: ``rom.json`` beside the dataset).
        seed: seed of the sim's ``torch.Generator`` (episode draws).
        dtype: float dtype of all tensors (``torch.float32`` or ``torch.float64``).
        device: torch device.
        train_months: months whose days are drawn in train mode.
        occupied_hours: ``[start, end)`` hours of the narrow comfort band on weekdays.
        init_noise_std: std [K] of Gaussian noise on the initial zone temperatures (train draws).
        physical_pieces: also output the physical observation pieces (default True).
        rom_ensemble: per-episode ROMs besides ``rom`` (see :class:`~.sim.BuildingSim`).
        obs: the observation (:class:`~.layout.ObservationSpec` or its fields; default the paper's
            108-vector): ``"observation"`` is ``(B, obs.dim)``, and the physical pieces are its pieces.
        config: the building settings (``dataset`` … ``occupied_hours``, ``rom_ensemble``, ``obs``)
            as one :class:`EnvConfig`, instead of the keyword arguments.
    """

    @classmethod
    def __new__(cls, *args, **kwargs):
        # TorchRL's supported way to fix batch_locked (as its GymLikeEnv does): the inputs
        # of step/reset must have the env's batch size
        return super().__new__(cls, *args, _batch_locked=True, **kwargs)

    def __init__(
        self,
        batch_size: int,
        mode: str = "train",
        cases: Sequence[EpisodeSpec] | TensorDictBase | None = None,
        dataset: BuildingDataset | None = _UNSET,
        rom: ARXParams | None = _UNSET,
        seed: int = 0,
        dtype: torch.dtype = _UNSET,
        device: torch.device | str = _UNSET,
        train_months: tuple[int, ...] = _UNSET,
        occupied_hours: tuple[float, float] = _UNSET,
        init_noise_std: float = 0.0,
        physical_pieces: bool = True,
        *,
        rom_ensemble: RomEnsembleSpec = _UNSET,
        obs: Any = _UNSET,
        config: EnvConfig | None = None,
    ) -> None:
        check_batch_size(batch_size, "BuildingEnv")
        sim = BuildingSim(
            batch_size,
            mode,
            cases,
            dataset,
            rom,
            seed,
            dtype,
            device,
            train_months,
            occupied_hours,
            init_noise_std,
            rom_ensemble=rom_ensemble,
            obs=obs,
            config=config,
        )
        super().__init__(device=sim.device, batch_size=sim.batch_size)
        self.sim = sim
        self.physical_pieces = bool(physical_pieces)
        self._ep: EpisodeTables | None = None
        self._T: torch.Tensor | None = None
        self._pending: torch.Tensor | None = None  # a ROM of L > 1 lags: its history terms (n, L - 1, 5)
        self._lags: torch.Tensor | None = None  # zone_history h > 1: the previous zone temperatures (n, h - 1, 5)
        self._t: torch.Tensor | None = None
        self._t_common: int | None = None  # the step of every episode while they are in lockstep (a fast path)
        self._make_specs()

    # ------------------------------------------------------------------ the sim's settings
    @property
    def config(self) -> EnvConfig:
        return self.sim.config

    @property
    def mode(self) -> str:
        return self.sim.mode

    @property
    def obs_spec(self) -> ObservationSpec:
        """What the policy observes (``config.obs``): ``"observation"`` is ``(B, obs_spec.dim)``."""
        return self.sim.obs_spec

    @property
    def dtype(self) -> torch.dtype:
        return self.sim.dtype

    @property
    def init_noise_std(self) -> float:
        return self.sim.init_noise_std

    @property
    def _core(self) -> EnvCore:
        return self.sim._core

    # ------------------------------------------------------------------ specs
    def _make_specs(self) -> None:
        B = self.batch_size
        f, dev = self.dtype, self.device

        def box(*shape: int) -> Unbounded:
            return Unbounded(shape=(*B, *shape), dtype=f, device=dev)

        spec = self.obs_spec
        obs = {"observation": box(spec.dim)}
        if self.physical_pieces:
            obs.update({key: box(s.stop - s.start) for key, s in spec.slices.items()})
        obs.update(
            step_of_day=Bounded(low=0, high=T_STEPS, shape=B, dtype=torch.int64, device=dev),
            month=Unbounded(shape=B, dtype=torch.int64, device=dev),
            day=Unbounded(shape=B, dtype=torch.int64, device=dev),
            dr_start=Bounded(low=0, high=T_STEPS - 1, shape=B, dtype=torch.int64, device=dev),
            dr_duration=Unbounded(shape=B, dtype=torch.int64, device=dev),
            dr_limit=box(),
            **{ROM_MEMBER_KEY: Unbounded(shape=B, dtype=torch.int64, device=dev)},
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

    # ------------------------------------------------------------------ seeding / cases (the sim's)
    def _set_seed(self, seed: int | None) -> None:
        self.sim.set_seed(seed)

    @property
    def generator(self) -> torch.Generator:
        """The sim's generator (episode draws in train mode)."""
        return self.sim.generator

    @property
    def episode_steps(self) -> int:
        """Steps of one episode (288)."""
        return self.sim.episode_steps

    def sample_cases(self, n: int, generator: torch.Generator | None = None) -> TensorDict:
        """Same as :meth:`BuildingSim.sample_cases` (default generator: the env's, which advances)."""
        return self.sim.sample_cases(n, generator)

    def cases_to_td(self, cases: Sequence[EpisodeSpec], rom_member: int | Sequence[int] | None = None) -> TensorDict:
        """:meth:`BuildingSim.cases_to_td`: ``list[EpisodeSpec]`` (and ROM members, default -1) → cases TensorDict."""
        return self.sim.cases_to_td(cases, rom_member)

    @property
    def eval_cases(self) -> TensorDict | None:
        """Eval mode: the cases TensorDict of the ``B`` entries (tiled), else None."""
        return self.sim.eval_cases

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
        # a pin needs "day_row": the env's own outputs carry the DR keys (not day_row)
        pinned = tensordict is not None and "day_row" in tensordict.keys()
        n = B if mask is None else int(mask.sum())
        if n > 0:
            if pinned:
                cases = tensordict.select(*CASE_KEYS, "T_init", ROM_MEMBER_KEY, strict=False)
                cases = cases if mask is None else cases[mask]
            else:
                cases = self.sim.default_cases(n, mask)
            ep = self.sim.episodes(cases)
            if mask is None:
                self._ep = ep
                self._T = ep.T_init.clone()
                self._pending = None if ep.pending0 is None else ep.pending0.clone()
                self._lags = None if ep.T_lags0 is None else ep.T_lags0.clone()
                self._t = torch.zeros(B, dtype=torch.long, device=self.device)
                self._t_common = 0
            else:
                self._ep.assign(mask, ep)
                self._T = torch.where(mask.unsqueeze(-1), self._ep.T_init, self._T)
                if self._pending is not None:
                    self._pending = torch.where(mask[:, None, None], self._ep.pending0, self._pending)
                if self._lags is not None:
                    self._lags = torch.where(mask[:, None, None], self._ep.T_lags0, self._lags)
                self._t = torch.where(mask, torch.zeros_like(self._t), self._t)
                self._t_common = None  # sub-batch reset: episodes at different steps
        out = self._observation_td()
        zeros = torch.zeros(B, dtype=self.dtype, device=self.device)
        for k in INFO_KEYS:
            out.set(
                k,
                torch.zeros(B, C.ACTION_DIM, dtype=self.dtype, device=self.device)
                if k == "action_physical"
                else zeros.clone(),
            )
        done = (self._t >= T_STEPS).unsqueeze(-1)
        out.set("done", done)
        out.set("terminated", done.clone())
        out.set("truncated", torch.zeros_like(done))
        return out

    def _observation_td(self) -> TensorDict:
        core, ep, t = self._core, self._ep, self._t
        if self._t_common is not None and not self.physical_pieces:  # lockstep, lean: the one vector writer
            data: dict[str, torch.Tensor] = {"observation": core.observation(self._T, self._t_common, ep, self._lags)}
        else:
            pieces = core.physical_observation(self._T, t, ep, self._lags)
            data = {"observation": normalize_observation(pieces, core.obs)}
            if self.physical_pieces:
                data.update(pieces)
        data["step_of_day"] = t.clone()
        data["month"] = core.row_month[ep.row0]
        data["day"] = core.row_day[ep.row0]
        # the episode's DR event (copies: sub-batch resets update the episode tensors in place)
        data["dr_start"] = ep.dr_start.clone()
        data["dr_duration"] = ep.dr_end - ep.dr_start
        data["dr_limit"] = ep.dr_limit.clone()
        data[ROM_MEMBER_KEY] = ep.rom_member.clone()
        return TensorDict(data, batch_size=self.batch_size, device=self.device)

    def _action_of(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``tensordict["action"]``, checked: present, a tensor of shape ``(B, 6)``."""
        B = self.batch_size[0]
        want = (
            f'key "action" holding a tensor of shape (…, {C.ACTION_DIM}) '
            f"= (B, {C.ACTION_DIM}) = ({B}, {C.ACTION_DIM}): "
            "[m_dot_1..m_dot_5, T_da] normalized in [-1, 1]"
        )
        a = tensordict.get("action", None)
        if a is None:
            keys = sorted(str(k) for k in tensordict.keys())
            raise _MessageKeyError(f"BuildingEnv.step: the input TensorDict has no {want}; its keys: {keys}")
        if not isinstance(a, torch.Tensor) or tuple(a.shape) != (B, C.ACTION_DIM):
            shape = tuple(a.shape) if hasattr(a, "shape") else type(a).__name__
            raise ValueError(f"BuildingEnv.step: expected {want}, got {shape}")
        return a

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        if self._ep is None:
            raise RuntimeError("BuildingEnv: call reset() before step()")
        finished = self._t >= T_STEPS
        if bool(finished.any()):
            raise RuntimeError(
                "BuildingEnv: step() on finished episodes (batch "
                f"entries {finished.nonzero().squeeze(-1)[:8].tolist()}); "
                "reset them first (a '_reset' mask resets a sub-batch)"
            )
        a_phys = self._core.physical_action(self._action_of(tensordict))
        t = self._t if self._t_common is None else self._t_common  # an int: all episodes at the same step
        s = self._core.advance(self._T, a_phys, t, self._ep, self._pending)
        self._lags = self._core.next_lags(self._lags, self._T)
        self._T, self._pending = s.T_next, s.pending
        self._t = self._t + 1
        if self._t_common is not None:
            self._t_common += 1
        out = self._observation_td()
        out.update(
            {
                "discomfort": s.discomfort,
                "energy": s.energy,
                "dr_violation": s.dr_violation,
                "power": s.power,
                "cost": s.cost,
                "comfort_low": s.comfort_low,
                "comfort_high": s.comfort_high,
                "p_bar_now": s.p_bar_now,
                "action_physical": a_phys,
                "reward": (-s.cost).unsqueeze(-1),
            }
        )
        done = (self._t >= T_STEPS).unsqueeze(-1)
        out.set("done", done)
        out.set("terminated", done.clone())
        out.set("truncated", torch.zeros_like(done))
        return out

    # ------------------------------------------------------------------ lean / differentiable rollout (the sim's)
    def evaluate_policy(
        self,
        policy: Callable[[torch.Tensor], torch.Tensor],
        cases: TensorDictBase | Sequence[EpisodeSpec] | None = None,
        *,
        check_finite: bool = True,
        differentiable: bool = False,
        bptt_truncation: int | None = None,
    ) -> TensorDict:
        """:meth:`BuildingSim.evaluate_policy`: one full day of ``policy`` on each case, episode sums.

        Default cases: ``B`` fresh training draws (train mode, advancing the env's
        generator) or the fixed cases (eval mode). It does not touch the stepping state.
        """
        return self.sim.evaluate_policy(
            policy, cases, check_finite=check_finite, differentiable=differentiable, bptt_truncation=bptt_truncation
        )

    # ------------------------------------------------------------------ introspection
    def _check_reset(self) -> EpisodeTables:
        if self._ep is None:
            raise RuntimeError("BuildingEnv: call reset() first")
        return self._ep

    def episode_spec(self, i: int) -> EpisodeSpec:
        """Day and DR event of batch entry ``i``'s current episode."""
        return self._core.spec(self._check_reset(), int(i))

    def episode_exogenous(self, i: int, cases: TensorDictBase | None = None) -> dict[str, Any]:
        """Perfect forecast of batch entry ``i``'s current episode (or of ``cases[i]``);
        keys as :meth:`BuildingSim.episode_exogenous`."""
        if cases is not None:
            return self.sim.episode_exogenous(i, cases)
        return self._core.exogenous(self._check_reset(), int(i))

    @property
    def rom_params(self) -> ARXParams:
        """The nominal ARX parameters (:attr:`BuildingSim.rom_params`)."""
        return self.sim.rom_params

    @property
    def rom_ensemble(self) -> tuple[ARXParams, ...]:
        """The ROM ensemble members 0 … M-1 (empty without an ensemble)."""
        return self.sim.rom_ensemble

    def rom_member_params(self, k: int) -> ARXParams:
        """:meth:`BuildingSim.rom_member_params`: member ``k``'s ARX parameters (-1: nominal)."""
        return self.sim.rom_member_params(k)

    @property
    def dataset(self) -> BuildingDataset:
        return self.sim.dataset

    @property
    def occupied_hours(self) -> tuple[float, float]:
        return self.sim.occupied_hours

    def controller_obs(self, td: TensorDictBase) -> list[dict[str, Any]]:
        """Same as :func:`controller_obs`."""
        return controller_obs(td)
