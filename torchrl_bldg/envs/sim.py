"""The building simulation without the TorchRL face: cases and whole-day rollouts (ES, DPC, validation).

:class:`BuildingSim` holds the simulation core (:class:`~.core.EnvCore`: exogenous series,
ROM, per-step tables), the episode cases (train-mode draws from its own generator, or the
fixed eval-mode cases) and the lean and differentiable whole-day rollouts
(:mod:`.rollout`). It is a plain object — no TorchRL ``EnvBase``, no stepping state — so
ES, DPC and the validation protocol need nothing more. :class:`~.building_env.BuildingEnv`
holds one and adds only the TorchRL stepping face (specs, ``reset``, ``step``); both take
the same construction arguments (the env adds ``physical_pieces``).

Construction
------------
``BuildingSim(batch_size, mode="train", cases=None, dataset=None, rom=None, seed=0,
dtype=torch.float32, device="cpu", train_months=(7,), occupied_hours=(7.0, 19.0),
init_noise_std=0.0, *, rom_ensemble=None, obs=None, config=None)``

* ``batch_size``: a positive ``int`` ``B`` (a bool, a float or a tensor is refused): the
  number of episodes of a default run (``evaluate_policy()`` without cases; the batch of
  the TorchRL env).
* The building settings (``dataset``, ``rom``, ``dtype``, ``device``,
  ``train_months``, ``occupied_hours``, ``rom_ensemble``, ``obs``) may instead come as one
  ``config=EnvConfig(...)`` (:mod:`.config`); giving both is an error.
* ``obs``: what the policy observes (an :class:`~.layout.ObservationSpec` or a mapping of its
  fields; default the paper's 108-vector): its ``dim`` is the policy's input size (``obs_spec``).
* ``dataset`` defaults to ``BuildingDataset.default()`` (the shipped Tampa data); the
  exogenous series and the initial states are read from its *baseline* trace.
* ``rom`` defaults to ``rom.json`` beside the dataset (``dataset.folder / "rom.json"``); a
  dataset folder without one is an error that gives the command fitting it (never a
  silent fallback to the shipped Tampa ROM); a truncated/invalid file names its path.
* ``rom_ensemble`` (default ``None``: every episode runs ``rom``, exactly the single-ROM
  code): ``M`` more ROMs, numbered 0 … M-1 — a list of ``ARXParams``, an ensemble file
  (:func:`~torchrl_bldg.building.rom.load_rom_ensemble`) or ``"dataset"``
  (``<dataset folder>/rom_ensemble.json``). Each episode then runs the member of its case's
  ``rom_member`` (-1 = the nominal ``rom``); the parameters are gathered per entry once per
  episode set and a step stays one tensor program. Train draws add one member per episode,
  uniform on 0 … M-1 from the generator, drawn after the day, the event and the noise
  (without an ensemble the generator is not consumed for it: the draws are as before);
  eval cases carry theirs (``cases_to_td(specs, rom_member=k)``; -1 by default).
  ``rom_params`` stays the nominal ROM; :meth:`BuildingSim.rom_member_params` gives a member's.
* ``mode="train"``: every default run draws, per episode, a day uniformly from the days of
  ``train_months`` present in the dataset (default July) and a DR event from the paper's
  distribution (:func:`torchrl_bldg.data.dr.sample_dr_batch`: probability 0.5, start on the
  5-minute grid in [11:00, 18:00], ``χ ~ U(0,1)``, ``d = 120(χ+1)`` min, ``P^DR = 30+20χ`` kW);
  the initial zone temperatures are the baseline run's midnight values plus
  ``N(0, init_noise_std²)`` °C. Draws come from the object's own ``torch.Generator``
  (seeded by ``seed`` / :meth:`BuildingSim.set_seed`): same seed, same sequence of episodes.
* ``mode="eval"``: ``cases`` (a ``list[EpisodeSpec]`` or a cases TensorDict) fixes day and
  DR event of every batch entry. ``batch_size`` must be a multiple of ``len(cases)``;
  entry ``b`` gets ``cases[b % len(cases)]`` (so ``batch_size == len(cases)`` is one
  controller pass over the protocol, and a ``(k, n)`` reshape of the batch gives ``k``
  copies), with no noise.

Explicit cases (common random numbers, the evaluation protocol)
----------------------------------------------------------------
A *cases TensorDict* (batch ``[n]``) has ``"day_row"`` int64 (dataset row of the day's
00:00 interval), ``"dr_start"`` int64 step, ``"dr_duration"`` int64 steps (0 = no
event), ``"dr_limit"`` float kW (80 when no event) and optionally ``"T_init"`` ``(n, 5)``
°C (default: the baseline midnight value) and ``"rom_member"`` int64 (-1 = the nominal
ROM, the default; 0 … M-1 = member of ``rom_ensemble``). ``sample_cases(n, generator=None)`` draws
training cases (noise included in ``T_init``); :func:`~.core.cases_to_td` /
:meth:`BuildingSim.cases_to_td` convert ``list[EpisodeSpec]``.

Whole-day rollouts: lean (ES) and differentiable (DPC)
------------------------------------------------------
``evaluate_policy(policy, cases=None, *, check_finite=True, differentiable=False,
bptt_truncation=None)`` runs ``policy: Tensor (n, obs_spec.dim) → Tensor (n, 6)`` (normalized obs →
normalized floating-point action; a bool/integer result is a ``ValueError`` naming its
dtype) for 288 steps on ``n`` episodes (``cases``, or ``batch_size`` fresh draws in train
mode / the fixed cases in eval mode) without TensorDicts inside the loop and without
storing the trajectory. Returns ``TensorDict(batch [n])`` with episode sums ``"return"``,
``"cost"``, ``"discomfort"``, ``"energy"`` [kWh], ``"dr_violation"`` [kW²] and the episode
maximum ``"peak_power"`` [kW]. It touches no stepping state.

* lean (default): under ``torch.no_grad``; the observation tensor handed to the policy is
  a buffer reused every step (a policy must not keep a reference to it). Throughput
  (``benchmarks/env_throughput.py``): > 1e6 env steps/s from B ≈ 1024 on 2 CPU cores;
  when the cores are shared with other jobs, ``torch.set_num_threads(1)`` is much faster
  than two intra-op threads.
* ``differentiable=True``: the same step and observation code (:mod:`.rollout`) with a
  fresh observation tensor per step and out-of-place sums, so the returned sums carry the
  autograd graph to the policy's parameters (and to a ``T_init`` that requires grad);
  ``bptt_truncation=k`` detaches the zone-temperature state every ``k`` steps.

``episode_exogenous(i, cases=None)`` is the perfect forecast of ``cases[i]`` (default: the
eval-mode case of entry ``i``): T_out, Q_solar, Q_int of the day's 288 rows, P̄, weights,
comfort band, initial state (MPC with perfect forecasts on exactly the simulated cases).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from numbers import Integral
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase

from ..building.rom import ARXParams
from ..data.dataset import BuildingDataset
from ..data.dr import EpisodeSpec
from .config import _UNSET, EnvConfig, RomEnsembleSpec, resolve_config
from .core import EnvCore, EpisodeTables, check_init_noise_std, get_core
from .layout import T_STEPS, ObservationSpec
from .rollout import rollout_sums

__all__ = ["BuildingSim", "check_batch_size"]


def check_batch_size(batch_size: Any, owner: str = "BuildingSim") -> int:
    """``batch_size`` as an ``int`` ≥ 1; anything else (a bool, a float, a tensor) is a one-line ValueError."""
    if isinstance(batch_size, bool) or not isinstance(batch_size, Integral):
        raise ValueError(
            f"{owner}: batch_size must be an int (the number of parallel episodes), "
            f"got {batch_size!r} of type {type(batch_size).__name__}"
        )
    if int(batch_size) < 1:
        raise ValueError(f"batch_size must be >= 1, got {batch_size}")
    return int(batch_size)


class BuildingSim:
    """The five-zone building simulation: cases and whole-day rollouts; see the module docstring.

    Args:
        batch_size: number ``B`` of episodes of a default run (an ``int`` ≥ 1).
        mode: ``"train"`` (random July days and DR events) or ``"eval"`` (fixed ``cases``).
        cases: eval mode: ``list[EpisodeSpec]`` or cases TensorDict; ``B`` must be a
            multiple of its length (entry ``b`` runs case ``b % len(cases)``).
        dataset: building dataset (default: the shipped one).
        rom: ARX parameters (default: ``rom.json`` beside the dataset).
        seed: seed of the object's ``torch.Generator`` (episode draws).
        dtype: float dtype of all tensors (``torch.float32`` or ``torch.float64``).
        device: torch device.
        train_months: months whose days are drawn in train mode.
        occupied_hours: ``[start, end)`` hours of the narrow comfort band on weekdays.
        init_noise_std: std [K] of Gaussian noise on the initial zone temperatures (train draws).
        rom_ensemble: per-episode ROMs besides ``rom`` (``None``, a list of ``ARXParams``, a
            file path or ``"dataset"``; see the module docstring).
        obs: the observation (:class:`~.layout.ObservationSpec` or its fields; default the paper's).
        config: the building settings (``dataset`` … ``occupied_hours``, ``rom_ensemble``, ``obs``)
            as one :class:`EnvConfig`, instead of the keyword arguments.
    """

    #: steps of one episode (a day of 5-minute steps)
    episode_steps: int = T_STEPS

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
        *,
        rom_ensemble: RomEnsembleSpec = _UNSET,
        obs: Any = _UNSET,
        config: EnvConfig | None = None,
    ) -> None:
        B = check_batch_size(batch_size)
        if mode not in ("train", "eval"):
            raise ValueError(f"mode must be 'train' or 'eval', got {mode!r}")
        cfg = resolve_config(
            config,
            dataset=dataset,
            rom=rom,
            dtype=dtype,
            device=device,
            train_months=train_months,
            occupied_hours=occupied_hours,
            rom_ensemble=rom_ensemble,
            obs=obs,
        )
        device = cfg.device
        self.config = cfg
        self.mode = mode
        self.dtype = cfg.dtype
        self.device = device
        self.batch_size = torch.Size([B])
        self.init_noise_std = check_init_noise_std(init_noise_std)
        self._core: EnvCore = get_core(cfg)
        self._gen = torch.Generator(device=device)
        self._gen.manual_seed(int(seed))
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
            raise ValueError(
                "cases are only used with mode='eval' (pass them to reset()/evaluate_policy() in train mode)"
            )

    # ------------------------------------------------------------------ seeding / cases
    def set_seed(self, seed: int | None) -> None:
        """Reseed the generator of the episode draws (``None``: a fresh random seed)."""
        if seed is None:
            seed = int(torch.empty((), dtype=torch.int64).random_().item())
        self._gen.manual_seed(int(seed))

    @property
    def generator(self) -> torch.Generator:
        """The generator of the episode draws in train mode."""
        return self._gen

    def sample_cases(self, n: int, generator: torch.Generator | None = None) -> TensorDict:
        """Draw ``n`` training cases (July days, paper DR distribution, noisy ``T_init``).

        Args:
            n: number of cases.
            generator: torch generator (default: the object's own, which advances).
        Returns:
            TensorDict(batch ``[n]``) with ``day_row``, ``dr_start``, ``dr_duration``,
            ``dr_limit`` [kW], ``T_init`` ``(n, 5)`` [°C] and ``rom_member`` (int64: drawn
            uniformly from 0 … M-1 with an ensemble, else -1 without touching the generator).
        """
        return self._core.sample_cases(int(n), generator if generator is not None else self._gen, self.init_noise_std)

    def cases_to_td(self, cases: Sequence[EpisodeSpec], rom_member: int | Sequence[int] | None = None) -> TensorDict:
        """``list[EpisodeSpec]`` → cases TensorDict of this dataset/dtype/device.

        Args:
            cases: the days and DR events.
            rom_member: the ROM member of every case (an int) or of each case (a sequence);
                default -1 (the nominal ROM). Checked against this sim's ensemble.
        """
        return self._core.cases_to_td(list(cases), rom_member)

    @property
    def eval_cases(self) -> TensorDict | None:
        """Eval mode: the cases TensorDict of the ``B`` entries (tiled), else None."""
        return self._eval_cases

    def default_cases(self, n: int, mask: torch.Tensor | None = None) -> TensorDict:
        """The cases of a run without explicit cases: eval mode: the fixed cases (of the
        entries ``mask``); train mode: ``n`` fresh draws (the generator advances)."""
        if self.mode == "eval":
            return self._eval_cases if mask is None else self._eval_cases[mask]
        return self.sample_cases(n)

    def as_cases(self, cases: TensorDictBase | Sequence[EpisodeSpec] | None) -> TensorDictBase:
        """A cases TensorDict: ``cases`` as given, converted, or :meth:`default_cases` of ``B``."""
        if cases is None:
            return self.default_cases(self.batch_size[0])
        if isinstance(cases, TensorDictBase):
            return cases
        return self._core.cases_to_td(list(cases))

    def episodes(self, cases: TensorDictBase) -> EpisodeTables:
        """Validate a cases TensorDict and build its per-episode tensors."""
        return self._core.episodes(cases)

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
            policy: ``obs (n, obs_spec.dim) normalized → action (n, 6)`` normalized, floating point;
                in the lean mode the obs tensor is a reused buffer (do not keep references to it).
            cases: cases TensorDict or ``list[EpisodeSpec]`` (any ``n``); default: ``B``
                fresh training draws (train mode, advancing the generator) or the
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
        return rollout_sums(
            core,
            policy,
            core.episodes(self.as_cases(cases)),
            check_finite=check_finite,
            differentiable=differentiable,
            bptt_truncation=bptt_truncation,
        )

    # ------------------------------------------------------------------ forecasts and building
    def episode_exogenous(self, i: int, cases: TensorDictBase | None = None) -> dict[str, Any]:
        """Perfect forecast of ``cases[i]`` (default: entry ``i``'s eval-mode case).

        Returns a dict of numpy float64 arrays / Python scalars: ``spec`` (EpisodeSpec),
        ``rom_member`` (int, -1 = nominal; its parameters: :meth:`rom_member_params`),
        ``month``, ``day``, ``weekday``, ``row`` (dataset row of 00:00), ``hour`` (288,) h,
        ``T_out`` (288,) °C, ``Q_solar`` (288, 5) kW, ``Q_int`` (288, 5) kW for steps
        0…287 (rows r0 … r0+287), ``T_out_hist`` (48,) °C (rows r0-48 … r0-1), ``p_bar``
        (336,) kW (P̄ of steps 0…335), ``dr_mask`` (288,) bool, ``weights`` (288, 3),
        ``comfort_low``/``comfort_high`` (288,) °C and ``T_init`` (5,) °C; with a forecast in the
        observation also ``T_out_forecast`` / ``Q_solar_forecast`` (336,) (rows r0 … r0+335, °C / kW:
        the windows the observation's forecast pieces are read from).
        """
        if cases is None:
            if self._eval_cases is None:
                raise ValueError("episode_exogenous: train mode has no fixed cases; pass cases=<cases TensorDict>")
            cases = self._eval_cases
        ep = self._core.episodes(cases[int(i) : int(i) + 1])
        return self._core.exogenous(ep, 0)

    @property
    def obs_spec(self) -> ObservationSpec:
        """What the policy observes (``config.obs``): its ``dim`` is the policy's input size."""
        return self._core.obs

    @property
    def rom_params(self) -> ARXParams:
        """The nominal ARX parameters (those of every episode without an ensemble, and of ``rom_member = -1``)."""
        return self._core.rom_params

    @property
    def rom_ensemble(self) -> tuple[ARXParams, ...]:
        """The ROM ensemble members 0 … M-1 (empty without an ensemble)."""
        return self._core.rom_members

    @property
    def rom_ensemble_meta(self) -> dict[str, Any]:
        """The ensemble file's ``meta`` (how the members were fitted; ``{}`` for a list or no ensemble)."""
        return self._core.rom_ensemble_meta

    def rom_member_params(self, k: int) -> ARXParams:
        """The ARX parameters of ensemble member ``k`` (``-1``: the nominal :attr:`rom_params`);
        ``IndexError`` outside -1 … M-1."""
        return self._core.member_params(k)

    @property
    def dataset(self) -> BuildingDataset:
        return self._core.dataset

    @property
    def occupied_hours(self) -> tuple[float, float]:
        return self._core.occupied_hours

    def __repr__(self) -> str:
        return (
            f"{type(self).__name__}(batch_size={self.batch_size[0]}, "
            f"mode={self.mode!r}, dtype={self.dtype}, device={self.device}"
            + ("" if self.obs_spec.is_default else f", obs=({self.obs_spec.describe()})")
            + ")"
        )
