"""What defines a building env: :class:`EnvConfig`, and the dataset/ROM it resolves to.

:class:`EnvConfig` holds the settings that used to be repeated by ``EnvCore``,
``_get_core``, ``BuildingEnv`` and the Gymnasium face. Envs built from equal configs (same
dataset and ROM *objects*) share one cached core (exogenous tables, ROM) — important for
Gymnasium vector envs, which hold one object per episode.

ROM resolution (:func:`default_rom`): an explicit ``rom`` wins; else ``rom.json`` in the
dataset's folder. A folder without ``rom.json`` is an error that says how to fit one — the
shipped Tampa ROM is used only with the shipped Tampa dataset, never as a silent fallback.
A ROM file is checked on load: fitted on the dataset's traces (the digests it records,
:func:`~torchrl_bldg.data.dataset.check_fitted_on`) and stable (spectral radius < 1 over the
supply-flow box, :func:`~torchrl_bldg.building.rom_lagged.check_stable`; an ensemble: every member).

ROM ensemble (:func:`resolve_rom_ensemble`): ``rom_ensemble=None`` (none: every episode
runs the nominal ``rom``), a sequence of :class:`ARXParams` (members 0 … M-1), a path to an
ensemble file (:func:`~torchrl_bldg.building.rom.load_rom_ensemble`, verified), or the
string ``"dataset"`` = ``<dataset folder>/rom_ensemble.json``; a missing file is an error
that gives the command creating it. A file is read once per (path, size, mtime) per process,
so envs built from separate configs naming one file share one core.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Union

import torch

from ..building import constants as C
from ..building.rom import ARXParams, check_members, load_rom_ensemble
from ..building.rom_lagged import check_stable
from ..data.dataset import BuildingDataset, check_fitted_on
from .layout import DEFAULT_OBS, ObservationSpec

__all__ = [
    "EnvConfig",
    "ENSEMBLE_FILE",
    "RomEnsembleSpec",
    "default_rom",
    "default_dataset",
    "load_rom_file",
    "resolve_config",
    "resolve_rom_ensemble",
]

_DEFAULT_DATASET: BuildingDataset | None = None
#: file name of a dataset folder's ROM ensemble (``rom_ensemble="dataset"``)
ENSEMBLE_FILE = "rom_ensemble.json"
#: what ``EnvConfig.rom_ensemble`` accepts
RomEnsembleSpec = Union[None, Sequence[ARXParams], str, Path]
#: ensemble files read so far: (resolved path, size, mtime_ns) -> (members, meta)
_ENSEMBLE_FILES: dict[tuple[str, int, int], tuple[tuple[ARXParams, ...], dict[str, Any]]] = {}


def default_dataset() -> BuildingDataset:
    """The shipped dataset (``BuildingDataset.default()``), loaded once per process."""
    global _DEFAULT_DATASET
    if _DEFAULT_DATASET is None:
        _DEFAULT_DATASET = BuildingDataset.default()
    return _DEFAULT_DATASET


def _fit_hint(folder: Path, dataset: BuildingDataset | None) -> str:
    epw = (dataset.meta.get("weather_file") if dataset is not None else None) or "<the site's EPW>"
    return (
        "generate the site's dataset and ROM with "
        f"`python -m torchrl_bldg.generation.generate --epw {epw} --out {folder}` "
        "(fits rom.json from the EnergyPlus runs), or pass rom=ARXParams(...) explicitly"
    )


def load_rom_file(path: str | Path, dataset: BuildingDataset | None = None) -> ARXParams:
    """``ARXParams.load(path)`` with errors that name the file (missing, truncated, invalid), checked:
    fitted on ``dataset``'s traces when given (:func:`~torchrl_bldg.data.dataset.check_fitted_on`:
    ``DatasetError``) and stable (:func:`~torchrl_bldg.building.rom_lagged.check_stable`: ``ValueError``)."""
    params = _read_rom_file(Path(path), dataset)
    if dataset is not None:
        check_fitted_on(path, params.meta.get("dataset_values_sha256"), dataset.meta, dataset.folder)
    check_stable(params, f"ROM file {path}")
    return params


def _read_rom_file(path: Path, dataset: BuildingDataset | None) -> ARXParams:
    if not path.is_file():
        raise FileNotFoundError(f"no ROM file {path}: {_fit_hint(path.parent, dataset)}")
    try:
        return ARXParams.load(path)
    except json.JSONDecodeError as e:
        raise ValueError(
            f"ROM file {path} is not valid JSON (truncated or corrupted? line {e.lineno}, column {e.colno}: {e.msg}); "
            f"{_fit_hint(path.parent, dataset)}"
        ) from e
    except (KeyError, TypeError, ValueError, IndexError) as e:
        raise ValueError(
            f"ROM file {path} is not a valid ARX model ({type(e).__name__}: {e}); {_fit_hint(path.parent, dataset)}"
        ) from e


def default_rom(dataset: BuildingDataset | None = None) -> ARXParams:
    """The ROM that goes with ``dataset`` (default: the shipped dataset): its folder's ``rom.json``.

    Raises:
        FileNotFoundError: the dataset has no folder or its folder has no ``rom.json``
            (the message gives the command that fits one).
        ValueError: ``rom.json`` exists but is truncated or not an ARX model (names the path).
    """
    ds = dataset if dataset is not None else default_dataset()
    if ds.folder is None:
        raise FileNotFoundError(
            "the dataset was not loaded from a folder, so it has no rom.json; pass rom=ARXParams(...) explicitly"
        )
    return load_rom_file(Path(ds.folder) / "rom.json", ds)


def _ensemble_hint(folder: Path) -> str:
    return (
        f"create it with `python -m torchrl_bldg.generation.generate --fit-only --ensemble 16 --out {folder}` "
        "(fits rom_ensemble.json beside rom.json), or pass rom_ensemble=[ARXParams, ...] explicitly"
    )


def resolve_rom_ensemble(
    spec: RomEnsembleSpec, dataset: BuildingDataset | None = None
) -> tuple[tuple[ARXParams, ...], dict[str, Any]]:
    """The members and meta of an ``EnvConfig.rom_ensemble`` value (``((), {})`` for ``None``).

    A file is checked: every member stable (once per file version) and, with a ``dataset``, fitted
    on its traces (``meta.dataset.traces_values_sha256``, every call).

    Raises:
        FileNotFoundError: the file (or ``<dataset folder>/rom_ensemble.json``) is missing;
            the message gives the command that creates it.
        DatasetError: the file was fitted on other traces than ``dataset``'s (names the path and both digests).
        ValueError: the file is truncated, edited or malformed, or a member is unstable (names the
            path, the member and its spectral radius).
    """
    if spec is None:
        return (), {}
    if not isinstance(spec, (str, Path)):
        return tuple(spec), {}
    if isinstance(spec, str) and spec == "dataset":
        ds = dataset if dataset is not None else default_dataset()
        if ds.folder is None:
            raise FileNotFoundError(
                "rom_ensemble='dataset': the dataset was not loaded from a folder, so it has no "
                f"{ENSEMBLE_FILE}; pass rom_ensemble=[ARXParams, ...] or a file path"
            )
        path, dataset = Path(ds.folder) / ENSEMBLE_FILE, ds
    else:
        path = Path(spec)
    if not path.is_file():
        raise FileNotFoundError(f"no ROM ensemble file {path}: {_ensemble_hint(path.parent)}")
    st = path.stat()
    key = (str(path.resolve()), st.st_size, st.st_mtime_ns)
    hit = _ENSEMBLE_FILES.get(key)
    if hit is None:
        members, meta = load_rom_ensemble(path)
        for k, m in enumerate(members):
            check_stable(m, f"ROM ensemble file {path}: member {k}")
        hit = _ENSEMBLE_FILES[key] = (tuple(members), meta)
    if dataset is not None:
        check_fitted_on(path, (hit[1].get("dataset") or {}).get("traces_values_sha256"), dataset.meta, dataset.folder)
    return hit


@dataclass(frozen=True)
class EnvConfig:
    """The building an env simulates and how its tensors are held.

    Args:
        dataset: building dataset (default ``None`` = the shipped one).
        rom: ARX parameters (default ``None`` = ``rom.json`` in the dataset's folder,
            see :func:`default_rom`).
        dtype: float dtype of all env tensors (``torch.float32`` or ``torch.float64``).
        device: torch device.
        train_months: months whose days train-mode resets draw (default July).
        occupied_hours: ``[start, end)`` hours of the narrow weekday comfort band.
        rom_ensemble: per-episode ROMs besides the nominal ``rom``: ``None`` (none, the
            default: every episode runs ``rom``), a sequence of first-order
            :class:`ARXParams` (members 0 … M-1; stored as a tuple), a path to an ensemble
            file or ``"dataset"`` (``<dataset folder>/rom_ensemble.json``); see
            :func:`resolve_rom_ensemble`. A cases TensorDict picks an entry's member with
            its ``rom_member`` key (-1 = the nominal ROM).
        obs: what the policy observes (:class:`~.layout.ObservationSpec`; default the paper's
            108-vector; a mapping of its fields is converted). Its ``zone_history`` may not exceed
            the ROM's lags (checked when the env's core is built).
    """

    dataset: BuildingDataset | None = None
    rom: ARXParams | None = None
    dtype: torch.dtype = torch.float32
    device: torch.device | str = "cpu"
    train_months: tuple[int, ...] = (7,)
    occupied_hours: tuple[float, float] = field(default=C.OCCUPIED_HOURS)
    rom_ensemble: RomEnsembleSpec = None
    obs: ObservationSpec = DEFAULT_OBS

    def __post_init__(self) -> None:
        object.__setattr__(self, "obs", ObservationSpec.coerce(self.obs))
        if self.dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype must be torch.float32 or torch.float64, got {self.dtype}")
        object.__setattr__(self, "device", torch.device(self.device))
        months = tuple(int(m) for m in self.train_months)
        if not months or any(not 1 <= m <= 12 for m in months):
            raise ValueError(f"train_months must be a non-empty sequence of months 1..12, got {self.train_months}")
        object.__setattr__(self, "train_months", months)
        hours = tuple(float(h) for h in self.occupied_hours)
        if len(hours) != 2 or not 0.0 <= hours[0] < hours[1] <= 24.0:
            raise ValueError(
                f"occupied_hours must be (start, end) with 0 <= start < end <= 24, got {self.occupied_hours}"
            )
        object.__setattr__(self, "occupied_hours", hours)
        ens = self.rom_ensemble
        if ens is not None and not isinstance(ens, (str, Path)):
            if isinstance(ens, ARXParams) or not isinstance(ens, Sequence):
                raise TypeError(
                    "rom_ensemble must be None, a sequence of ARXParams, a file path or 'dataset', "
                    f"got {type(ens).__name__}"
                )
            ens = tuple(ens)
            if not ens:
                raise ValueError("rom_ensemble: an empty sequence (pass None for no ensemble)")
            check_members(ens, "rom_ensemble")
            object.__setattr__(self, "rom_ensemble", ens)

    def resolved_dataset(self) -> BuildingDataset:
        """``dataset``, or the shipped one."""
        return self.dataset if self.dataset is not None else default_dataset()

    def resolved_rom(self) -> ARXParams:
        """``rom``, or the dataset folder's ``rom.json`` (:func:`default_rom`)."""
        return self.rom if self.rom is not None else default_rom(self.resolved_dataset())

    def resolved_rom_ensemble(self) -> tuple[tuple[ARXParams, ...], dict[str, Any]]:
        """``(members, meta)`` of ``rom_ensemble`` (``((), {})`` without one; a file is read and
        verified once per process, :func:`resolve_rom_ensemble`)."""
        return resolve_rom_ensemble(self.rom_ensemble, self.resolved_dataset())


class _Unset:
    """Default marker of the building keyword arguments (so ``config=`` can be checked against them)."""

    def __repr__(self) -> str:
        return "<default>"


_UNSET: Any = _Unset()


def resolve_config(config: EnvConfig | None, **kwargs: Any) -> EnvConfig:
    """``config``, or an :class:`EnvConfig` of the keyword arguments given (not both)."""
    given = {k: v for k, v in kwargs.items() if v is not _UNSET}
    if config is not None:
        if not isinstance(config, EnvConfig):
            raise TypeError(f"config must be an EnvConfig, got {type(config).__name__}")
        if given:
            raise ValueError(f"pass either config=EnvConfig(...) or the keyword arguments {sorted(given)}, not both")
        return config
    return EnvConfig(**given)
