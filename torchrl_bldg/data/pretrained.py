"""Pretrained policies shipped with the package: the default ES→DPC and ES→PPO of the shipped building.

They live beside the dataset they were trained on (``data/assets/<site>/pretrained/<name>/``, a
:func:`~.registry.save_policy` folder each) with ``manifest.json``: per policy the SHA-256 of its
``policy.json`` (which holds its weights' SHA-256), the digests of the dataset traces and of the
``rom.json`` it was trained on, the command and run that trained it, and its reference cost on one
test day on the ROM. ``pretrained:<name>`` (e.g. in ``recipes/evaluate.py controllers=[...]``) loads
one after checking all of these against the files and the shipped dataset; a policy of another
dataset or ROM is refused, not evaluated.

Listing, registering and refreshing them: :mod:`torchrl_bldg.harness.pretrained` (``make pretrained`` retrains the
defaults and refreshes both).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from .dataset import DEFAULT_SITE, BuildingDataset, DatasetError, file_sha256, site_dir

PREFIX = "pretrained:"
MANIFEST = "manifest.json"
#: the shipped policies: name → the registered model ``register`` adds a version of it to
PRETRAINED: dict[str, str] = {"es-dpc": "bldg-dpc", "es-ppo": "bldg-ppo"}
#: the test day of the reference cost (with and without its seeded DR event) and its protocol seed
REFERENCE_DAY, REFERENCE_DR_SEED = (8, 1), 2026


def pretrained_dir(site: str = DEFAULT_SITE) -> Path:
    """The folder of a shipped site's pretrained policies."""
    return site_dir(site) / "pretrained"


def read_manifest(site: str = DEFAULT_SITE) -> dict[str, Any]:
    """``manifest.json`` of the site's pretrained policies (``{}`` when none are shipped)."""
    path = pretrained_dir(site) / MANIFEST
    if not path.is_file():
        return {}
    try:
        manifest = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e.msg} at line {e.lineno}); truncated or edited") from None
    if not isinstance(manifest, dict) or not isinstance(manifest.get("policies"), dict):
        raise DatasetError(f"{path}: expected an object with 'policies'")
    return manifest


def training_digests(dataset: BuildingDataset) -> dict[str, str]:
    """What a policy was trained on: the dataset's excitation trace digest and its ``rom.json``'s SHA-256."""
    trace = dataset.meta.get("traces", {}).get("excitation", {}).get("values_sha256")
    rom = Path(dataset.folder) / "rom.json" if dataset.folder is not None else None
    return {
        "dataset_values_sha256": str(trace),
        "rom_sha256": file_sha256(rom) if rom is not None and rom.is_file() else "none",
    }


def _entry(name: str, site: str) -> dict[str, Any]:
    if name not in PRETRAINED:
        raise KeyError(f"{PREFIX}{name}: unknown pretrained policy (shipped: {', '.join(sorted(PRETRAINED))})")
    entry = read_manifest(site).get("policies", {}).get(name)
    if entry is None:
        raise FileNotFoundError(
            f"{PREFIX}{name}: not shipped in {pretrained_dir(site)} (train and package it with `make pretrained`)"
        )
    return entry


def pretrained_folder(name: str, dataset: BuildingDataset | None = None, site: str = DEFAULT_SITE) -> Path:
    """The verified folder of pretrained policy ``name``: its ``policy.json`` is the one the manifest
    records (the weights' digest is checked on load), and it was trained on ``dataset`` (default: the
    shipped one) and that dataset's ``rom.json``. Raises ``DatasetError`` / ``KeyError`` /
    ``FileNotFoundError`` with one line."""
    entry, folder = _entry(name, site), pretrained_dir(site) / name
    record = folder / "policy.json"
    if not record.is_file():
        raise FileNotFoundError(f"{PREFIX}{name}: {record} is missing (reinstall the package or `make pretrained`)")
    if (got := file_sha256(record)) != entry.get("policy_json_sha256"):
        raise DatasetError(
            f"{record}: SHA-256 {got[:12]}… differs from the manifest's {str(entry.get('policy_json_sha256'))[:12]}…; "
            "edited or replaced: restore it or `make pretrained`"
        )
    ds = dataset if dataset is not None else BuildingDataset.default(site)
    want, have = entry.get("trained_on", {}), training_digests(ds)
    for key in ("dataset_values_sha256", "rom_sha256"):
        if want.get(key) != have[key]:
            raise DatasetError(
                f"{PREFIX}{name} was trained on {key.split('_sha')[0]} {str(want.get(key))[:12]}…, this dataset's is "
                f"{have[key][:12]}… ({ds.folder}): retrain it on this building (`make pretrained`)"
            )
    return folder
