"""The batched grid-interactive five-zone building environment (SPEC §3, DESIGN.md).

One :class:`BuildingEnv` object simulates ``B`` independent one-day episodes (288 steps of
5 minutes, 00:00–24:00) of the ARX reduced-order model with one tensor program per step —
there is no Python loop over episodes. ``B`` may be anything from 1 to tens of thousands.

Construction
------------
``BuildingEnv(batch_size, mode="train", cases=None, dataset=None, rom=None, seed=0,
dtype=torch.float32, device="cpu", train_months=(7,), occupied_hours=(7.0, 19.0),
init_noise_std=0.0, physical_pieces=True, *, config=None)``

* The six building settings (``dataset``, ``rom``, ``dtype``, ``device``,
  ``train_months``, ``occupied_hours``) may instead come as one
  ``config=EnvConfig(...)`` (:mod:`.config`); giving both is an error.
* ``dataset`` defaults to ``BuildingDataset.default()`` (the shipped Tampa data); the
  exogenous series and the initial states are read from its *baseline* trace.
* ``rom`` defaults to ``rom.json`` beside the dataset (``dataset.folder / "rom.json"``); a
  dataset folder without one is an error that gives the command fitting it (never a
  silent fallback to the shipped Tampa ROM); a truncated/invalid file names its path.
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
constants (never running statistics). The layout is named once: the slots in
:mod:`torchrl_bldg.building.constants` (``OBS_PIECES`` → ``OBS_SLICES``, ``OBS_DIM``,
``OBS_WEEKDAY``, …), the normalization in :mod:`.layout` (table there): ``T_zone`` (5),
``T_out_hist`` (48, rows r0+t-48 … r0+t-1), ``time_features`` (weekday, sin, cos of the
hour), ``p_bar`` (48, P̄_t … P̄_{t+47}), ``step_frac`` (t/288), ``weights`` (w_t).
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
``ValueError`` naming the batch entries and values; a missing ``"action"`` key or another
shape raises an error saying what is expected (key ``"action"``, shape ``(B, 6)``).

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

Whole-day rollouts: lean (ES) and differentiable (DPC)
------------------------------------------------------
``env.evaluate_policy(policy, cases=None, *, check_finite=True, differentiable=False,
bptt_truncation=None)`` runs ``policy: Tensor (n, 108) → Tensor (n, 6)`` (normalized obs →
normalized action) for 288 steps on ``n`` episodes (``cases``, or ``batch_size`` fresh
draws in train mode / the fixed cases in eval mode) without TensorDicts inside the loop and
without storing the trajectory. Returns ``TensorDict(batch [n])`` with episode sums
``"return"``, ``"cost"``, ``"discomfort"``, ``"energy"`` [kWh], ``"dr_violation"`` [kW²]
and the episode maximum ``"peak_power"`` [kW]. It does not touch the env's stepping state.

* lean (default): under ``torch.no_grad``; the observation tensor handed to the policy is
  a buffer reused every step (a policy must not keep a reference to it). Throughput
  (``benchmarks/env_throughput.py``): > 1e6 env steps/s from B ≈ 1024 on 2 CPU cores;
  when the cores are shared with other jobs, ``torch.set_num_threads(1)`` is much faster
  than two intra-op threads.
* ``differentiable=True``: the same step and observation code (:mod:`.rollout`) with a
  fresh observation tensor per step and out-of-place sums, so the returned sums carry the
  autograd graph to the policy's parameters (and to a ``T_init`` that requires grad);
  ``bptt_truncation=k`` detaches the zone-temperature state every ``k`` steps.

State and stepping
------------------
The env is stateful (like a simulator): zone temperatures, step counters and the
per-episode exogenous windows (built once per reset) live in the env object; ``step``
reads only ``"action"`` from its input. Stepping an entry whose day is over raises
``RuntimeError`` (reset it first). All entries of a fresh reset share the step index, but
after sub-batch resets they may differ — every entry has its own ``step_of_day``.

Module constants (:mod:`.layout`): :data:`OBS_DIM` (108), :data:`OBS_SLICES`,
:data:`OBS_LOC` / :data:`OBS_SCALE` (the affine constants, numpy (108,)), :data:`OBS_LOW`
/ :data:`OBS_HIGH` (bounds of the Gymnasium Box: ±10 for temperatures, ±3 for P̄, ±1 for
the rest), :data:`PIECE_KEYS`, :data:`INFO_KEYS`, :data:`CASE_KEYS`.

Classical controllers (:mod:`.controllers`)
-------------------------------------------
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
from .config import _UNSET, EnvConfig, default_rom, resolve_config
from .controllers import ControllerPolicy, controller_obs
from .core import StepTerms, _Episodes, cases_to_td, get_core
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
    T_STEPS,
    normalize_observation,
    split_observation,
)
from .rollout import rollout_sums

__all__ = [
    "BuildingEnv",
    "ControllerPolicy",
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
        config: the six building settings (``dataset`` … ``occupied_hours``) as one
            :class:`EnvConfig`, instead of the keyword arguments.
    """

    batch_locked = True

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
        config: EnvConfig | None = None,
    ) -> None:
        if int(batch_size) < 1:
            raise ValueError(f"batch_size must be >= 1, got {batch_size}")
        if mode not in ("train", "eval"):
            raise ValueError(f"mode must be 'train' or 'eval', got {mode!r}")
        if init_noise_std < 0:
            raise ValueError("init_noise_std must be >= 0")
        cfg = resolve_config(
            config,
            dataset=dataset,
            rom=rom,
            dtype=dtype,
            device=device,
            train_months=train_months,
            occupied_hours=occupied_hours,
        )
        device = cfg.device
        super().__init__(device=device, batch_size=torch.Size([int(batch_size)]))
        self.config = cfg
        self.mode = mode
        self.dtype = cfg.dtype
        self.init_noise_std = float(init_noise_std)
        self.physical_pieces = bool(physical_pieces)
        self._core = get_core(cfg)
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
            obs.update({key: box(s.stop - s.start) for key, s in OBS_SLICES.items()})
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

    def _action_of(self, tensordict: TensorDictBase) -> torch.Tensor:
        """``tensordict["action"]``, checked: present, a tensor of shape ``(B, 6)``."""
        B = self.batch_size[0]
        want = (
            f'key "action" holding a tensor of shape (…, {C.ACTION_DIM}) = (B, {C.ACTION_DIM}) = ({B}, {C.ACTION_DIM}): '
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
                f"BuildingEnv: step() on finished episodes (batch entries {finished.nonzero().squeeze(-1)[:8].tolist()}); "
                "reset them first (a '_reset' mask resets a sub-batch)"
            )
        a_phys = self._core.physical_action(self._action_of(tensordict))
        s = self._core.advance(self._T, a_phys, self._t, self._ep)
        self._T = s.T_next
        self._t = self._t + 1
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

        Args:
            policy: ``obs (n, 108) normalized → action (n, 6) normalized``; in the lean
                mode the obs tensor is a reused buffer (do not keep references to it).
            cases: cases TensorDict or ``list[EpisodeSpec]`` (any ``n``); default: ``B``
                fresh training draws (train mode, advancing the env generator) or the
                fixed cases (eval mode).
            check_finite: raise ``ValueError`` on NaN/inf actions (one reduction per step).
            differentiable: keep the autograd graph (DPC); default: the lean no-grad path.
            bptt_truncation: with ``differentiable``: detach the zone temperatures every
                this many steps (truncated BPTT; values unchanged).
        Returns:
            TensorDict(batch ``[n]``): ``"return"`` (Σ reward), ``"cost"``, ``"discomfort"``,
            ``"energy"`` [kWh], ``"dr_violation"`` [kW²], ``"peak_power"`` [kW] — with grad
            when ``differentiable``.
        """
        core = self._core
        if cases is None:
            cases = self._default_cases(self.batch_size[0])
        elif not isinstance(cases, TensorDictBase):
            cases = core.cases_to_td(list(cases))
        return rollout_sums(
            core,
            policy,
            core.episodes(cases),
            check_finite=check_finite,
            differentiable=differentiable,
            bptt_truncation=bptt_truncation,
        )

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


