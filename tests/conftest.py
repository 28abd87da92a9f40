"""Shared fixtures: the building dataset + ROM the env tests run on.

The shipped default (``torchrl_bldg/data/assets/tampa/{dataset.json, …, rom.json}``) is
used when it is complete; otherwise a synthetic dataset with a hand-made stable ROM
(:mod:`torchrl_bldg.generation.synthetic`) is written into a session temp folder. Which one
is in use is printed in the pytest header — nothing is skipped silently. Set
``TORCHRL_BLDG_TEST_SYNTHETIC=1`` to force the synthetic building.
"""

from __future__ import annotations

import os
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from torchrl_bldg.building.rom import ARXParams
from torchrl_bldg.data.dataset import ASSETS_DIR, DEFAULT_SITE, BuildingDataset

# the recipes import their siblings (configs.schema, utils) as a script does: from their own folder
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes"))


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


@pytest.fixture(scope="session")
def first_order_data(building_data, tmp_path_factory) -> tuple[BuildingDataset, ARXParams]:
    """``(dataset, rom)`` with a first-order ROM (n_a = n_b = 1), for the tests whose subject is the
    first-order step (``RomNumpy``, ``ARXModel``, MPC-LIN's Taylor expansion, the first-order
    ensemble): the test building itself while its ROM is first order (the shipped one is), else
    the same traces with the first-order least-squares ROM in a dataset folder of their own, so
    the suite holds whichever order the shipped ``rom.json`` has."""
    ds, rom = building_data
    if rom.n_a == rom.n_b == 1:
        return ds, rom
    from torchrl_bldg.generation.identify import fit_rom
    from torchrl_bldg.generation.refine import write_with_rom

    rom1 = fit_rom(ds, method="ls")[0]
    return BuildingDataset.load(write_with_rom(ds, rom1, tmp_path_factory.mktemp("first_order") / "data")), rom1


@pytest.fixture(scope="session")
def first_order_dataset(first_order_data) -> BuildingDataset:
    return first_order_data[0]


@pytest.fixture(scope="session")
def first_order_rom(first_order_data) -> ARXParams:
    return first_order_data[1]


def _env_factory(ds: BuildingDataset, rom: ARXParams) -> Callable:
    from torchrl_bldg.envs import BuildingEnv

    def factory(batch_size: int, **kwargs) -> BuildingEnv:
        kwargs.setdefault("dataset", ds)
        kwargs.setdefault("rom", rom)
        return BuildingEnv(batch_size, **kwargs)

    return factory


@pytest.fixture
def make_env1(first_order_data) -> Callable:
    """:func:`make_env` on :func:`first_order_data`."""
    return _env_factory(*first_order_data)


@pytest.fixture
def make_env(building_data) -> Callable:
    """Factory ``make_env(batch_size, **kwargs) -> BuildingEnv`` on the test building."""
    return _env_factory(*building_data)
