"""Checksummed, atomic checkpoints and safe tensor-file loading.

``<dir>/ckpt_<step:06d>.pt`` (tensors and plain containers) and its ``sha256sum`` sidecar ``.sha256`` are written
through temporary files and atomic renames, sidecar first. Loading checks the SHA-256, then ``torch.load(weights_only=
True)``; every failure is an :class:`IntegrityError` naming the file and the fault, never torch's "weights_only=False".
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pickle
import re
from pathlib import Path
from typing import Any

import torch

_CKPT_RE = re.compile(r"^ckpt_(\d+)\.pt$")
CHECKSUM_SUFFIX = ".sha256"


class IntegrityError(ValueError):
    """A checkpoint or policy file is missing, empty, corrupted or not a safe tensor file."""


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file (the dataset layer's :func:`~torchrl_bldg.data.dataset.file_sha256`)."""
    from ..data.dataset import file_sha256

    return file_sha256(path)


def checksum_path(path: str | Path) -> Path:
    return Path(f"{path}{CHECKSUM_SUFFIX}")


def write_atomic(path: str | Path, data: bytes | str) -> None:
    """Write ``data`` to ``path`` through a temporary file, fsync and an atomic rename."""
    path = Path(path)
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data.encode() if isinstance(data, str) else data)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def write_json(path: str | Path, obj: Any) -> None:
    """:func:`write_atomic` of ``obj`` as indented, key-sorted JSON."""
    write_atomic(path, json.dumps(obj, indent=1, sort_keys=True, default=str))


def save_tensor_file(path: str | Path, obj: Any, sidecar: bool = True) -> str:
    """``torch.save`` ``obj`` atomically to ``path``; returns its SHA-256 (also written to the sidecar)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(obj, buf)
    digest = hashlib.sha256(buf.getvalue()).hexdigest()
    if sidecar:
        write_atomic(checksum_path(path), f"{digest}  {path.name}\n")
    write_atomic(path, buf.getvalue())
    return digest


def _torch_message(e: BaseException) -> str:
    """The first sentence of a torch load error, never its "weights_only=False" advice."""
    msg = re.sub(r"\x1b\[[0-9;]*m", "", " ".join(re.split(r"(?<=\.)\s", str(e).strip(), maxsplit=1)[0].split()))
    return type(e).__name__ + ("" if not msg or "eights only" in msg or "weights_only" in msg else f": {msg[:200]}")


def safe_torch_load(path: str | Path, expected_sha256: str | None = None, what: str = "file") -> Any:
    """Verified ``torch.load(weights_only=True)``; ``expected_sha256=None``: the digest in the sidecar."""
    path, side = Path(path), checksum_path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: no such file")
    if not (data := path.read_bytes()):
        raise IntegrityError(f"{what} {path}: empty file (0 bytes) — the write was cut or the file was truncated")
    if expected_sha256 is None and not side.exists():
        raise IntegrityError(f"{path}: no checksum file {side.name} beside it; refusing to load an unverified file")
    digest = expected_sha256 or (side.read_text().split() or [""])[0]
    if (actual := hashlib.sha256(data).hexdigest()) != digest:
        raise IntegrityError(f"{what} {path}: SHA-256 mismatch (file {actual[:12]}…, recorded {digest[:12]}…)")
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        if glob := re.search(r"Unsupported global: GLOBAL (\S+)", str(e)):
            raise IntegrityError(
                f"{what} {path}: holds objects other than tensors ({glob.group(1)}); refused"
            ) from None
        raise IntegrityError(f"{what} {path}: corrupted or not a torch tensor file ({_torch_message(e)})") from None
    except (EOFError, RuntimeError, ValueError, OSError, KeyError, IndexError) as e:
        raise IntegrityError(f"{what} {path}: truncated or not a torch tensor file ({_torch_message(e)})") from None


def save_checkpoint(folder: str | Path, step: int, payload: dict[str, Any], keep: int | None = None) -> Path:
    """Write ``payload`` atomically as ``ckpt_<step>.pt`` (+ sidecar); keep the newest ``keep``."""
    save_tensor_file(path := Path(folder) / f"ckpt_{int(step):06d}.pt", payload)
    for old in list_checkpoints(folder)[:-keep] if keep and keep > 0 else []:
        old.unlink(missing_ok=True)
        checksum_path(old).unlink(missing_ok=True)
    return path


def list_checkpoints(folder: str | Path) -> list[Path]:
    """Checkpoint files in ``folder``, oldest first."""
    found = [(int(m.group(1)), p) for p in Path(folder).glob("ckpt_*.pt") if (m := _CKPT_RE.match(p.name))]
    return [p for _, p in sorted(found)]


def latest_checkpoint(folder: str | Path) -> Path | None:
    """Newest checkpoint file by step (not verified; see :func:`latest_valid_checkpoint`)."""
    return (list_checkpoints(folder) or [None])[-1]


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and verify a checkpoint (SHA-256 sidecar, ``weights_only=True``)."""
    payload = safe_torch_load(path, what="checkpoint")
    if not isinstance(payload, dict):
        raise IntegrityError(f"checkpoint {path}: top level is {type(payload).__name__}, expected a dict")
    return payload


def latest_valid_checkpoint(folder: str | Path) -> tuple[Path | None, dict[str, Any] | None, list[tuple[Path, str]]]:
    """``(path, payload, skipped)`` of the newest checkpoint that verifies; ``skipped``: ``(path, reason)``
    of the newer ones that failed, newest first; ``(None, None, skipped)`` when none is valid."""
    skipped: list[tuple[Path, str]] = []
    for path in reversed(list_checkpoints(folder)):
        try:
            return path, load_checkpoint(path), skipped
        except (IntegrityError, FileNotFoundError) as e:
            skipped.append((path, str(e)))
    return None, None, skipped
