"""What defines a building env: :class:`EnvConfig`, and the dataset/ROM it resolves to.

:class:`EnvConfig` holds the six settings that used to be repeated by ``_Core``,
``_get_core``, ``BuildingEnv`` and the Gymnasium face. Envs built from equal configs (same
dataset and ROM *objects*) share one cached core (exogenous tables, ROM) — important for
Gymnasium vector envs, which hold one object per episode.

ROM resolution (:func:`default_rom`): an explicit ``rom`` wins; else ``rom.json`` in the
dataset's folder. A folder without ``rom.json`` is an error that says how to fit one — the
shipped Tampa ROM is used only with the shipped Tampa dataset, never as a silent fallback.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from ..building import constants as C
from ..building.rom import ARXParams
from ..data.dataset import BuildingDataset

__all__ = ["EnvConfig", "default_rom", "default_dataset", "load_rom_file", "resolve_config"]

_DEFAULT_DATASET: BuildingDataset | None = None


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
    """``ARXParams.load(path)`` with errors that name the file (missing, truncated, invalid)."""
    path = Path(path)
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
    """

    dataset: BuildingDataset | None = None
    rom: ARXParams | None = None
    dtype: torch.dtype = torch.float32
    device: torch.device | str = "cpu"
    train_months: tuple[int, ...] = (7,)
    occupied_hours: tuple[float, float] = field(default=C.OCCUPIED_HOURS)

    def __post_init__(self) -> None:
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

    def resolved_dataset(self) -> BuildingDataset:
        """``dataset``, or the shipped one."""
        return self.dataset if self.dataset is not None else default_dataset()

    def resolved_rom(self) -> ARXParams:
        """``rom``, or the dataset folder's ``rom.json`` (:func:`default_rom`)."""
        return self.rom if self.rom is not None else default_rom(self.resolved_dataset())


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
