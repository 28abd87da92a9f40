"""Atomic training checkpoints, loadable with ``torch.load(weights_only=True)``.

A checkpoint is a dict of tensors, numbers, strings, lists and dicts only (no pickled
objects), written to ``<dir>/ckpt_<generation:06d>.pt`` through a temporary file and an
atomic rename, so a kill at any moment leaves either the previous or the new checkpoint,
never a torn one.
"""

from __future__ import annotations

import os
import re
from pathlib import Path
from typing import Any

import torch

_CKPT_RE = re.compile(r"^ckpt_(\d+)\.pt$")


def checkpoint_path(folder: str | Path, generation: int) -> Path:
    return Path(folder) / f"ckpt_{int(generation):06d}.pt"


def save_checkpoint(folder: str | Path, generation: int, payload: dict[str, Any], keep: int | None = None) -> Path:
    """Write ``payload`` atomically as the checkpoint of ``generation``; keep the newest ``keep``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    path = checkpoint_path(folder, generation)
    tmp = folder / f".{path.name}.tmp"
    with open(tmp, "wb") as f:
        torch.save(payload, f)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)
    if keep is not None and keep > 0:
        for old in list_checkpoints(folder)[:-keep]:
            try:
                old.unlink()
            except OSError:
                pass
    return path


def list_checkpoints(folder: str | Path) -> list[Path]:
    """Checkpoint files in ``folder``, oldest first."""
    folder = Path(folder)
    if not folder.is_dir():
        return []
    found = [(int(m.group(1)), p) for p in folder.iterdir() if (m := _CKPT_RE.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(folder: str | Path) -> Path | None:
    ckpts = list_checkpoints(folder)
    return ckpts[-1] if ckpts else None


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a checkpoint (``weights_only=True``: tensors and plain containers only)."""
    return torch.load(path, map_location="cpu", weights_only=True)
