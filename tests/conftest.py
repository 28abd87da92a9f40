"""Shared fixtures: the building dataset + ROM the env tests run on.

The shipped default (``torchrl_bldg/data/assets/tampa/{dataset.json, …, rom.json}``) is
used when it is complete; otherwise a synthetic dataset with a hand-made stable ROM
(:mod:`torchrl_bldg.generation.synthetic`) is written into a session temp folder. Which one
is in use is printed in the pytest header — nothing is skipped silently. Set
``TORCHRL_BLDG_TEST_SYNTHETIC=1`` to force the synthetic building.
"""

from __future__ import annotations

import os
from collections.abc import Callable

import pytest

from torchrl_bldg.building.rom import ARXParams
from torchrl_bldg.data.dataset import ASSETS_DIR, DEFAULT_SITE, BuildingDataset


def shipped_assets_complete() -> bool:
    if os.environ.get("TORCHRL_BLDG_TEST_SYNTHETIC", "") not in ("", "0"):
        return False
    d = ASSETS_DIR / DEFAULT_SITE
    return all((d / f).exists() for f in ("dataset.json", "excitation.csv.gz", "baseline.csv.gz", "rom.json"))


def pytest_report_header(config) -> str:
    if shipped_assets_complete():
        return f"building data: shipped {ASSETS_DIR / DEFAULT_SITE}"
    return (
        "building data: synthetic (torchrl_bldg.generation.synthetic); "
        "shipped assets absent/incomplete or TORCHRL_BLDG_TEST_SYNTHETIC set"
    )


@pytest.fixture(scope="session")
def building_data(tmp_path_factory) -> tuple[BuildingDataset, ARXParams]:
    """``(dataset, rom)``: shipped default when complete, else the synthetic stand-in."""
    if shipped_assets_complete():
        return BuildingDataset.default(), ARXParams.load(ASSETS_DIR / DEFAULT_SITE / "rom.json")
    from torchrl_bldg.generation.synthetic import write_synthetic_dataset

    return write_synthetic_dataset(tmp_path_factory.mktemp("synthetic_building"))


@pytest.fixture(scope="session")
def building_dataset(building_data) -> BuildingDataset:
    return building_data[0]


@pytest.fixture(scope="session")
def building_rom(building_data) -> ARXParams:
    return building_data[1]


@pytest.fixture
def make_env(building_data) -> Callable:
    """Factory ``make_env(batch_size, **kwargs) -> BuildingEnv`` on the test building."""
    from torchrl_bldg.envs import BuildingEnv

    ds, rom = building_data

    def factory(batch_size: int, **kwargs) -> BuildingEnv:
        kwargs.setdefault("dataset", ds)
        kwargs.setdefault("rom", rom)
        return BuildingEnv(batch_size, **kwargs)

    return factory
