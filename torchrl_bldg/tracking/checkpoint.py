"""Checksummed, atomic training checkpoints and safe tensor-file loading (issue 11 item 3).

A checkpoint is a dict of tensors, numbers, strings, lists and dicts only (no pickled
objects), written to ``<dir>/ckpt_<step:06d>.pt`` with a SHA-256 sidecar
``ckpt_<step:06d>.pt.sha256`` in ``sha256sum`` format (``sha256sum -c`` verifies it by
hand). Both go through temporary files and atomic renames, sidecar first: a kill at any
moment leaves either the previous or the new checkpoint, and a half-written pair fails
verification instead of loading.

Loading (:func:`load_checkpoint`, :func:`safe_torch_load`) verifies the checksum, then reads
with ``torch.load(weights_only=True)``. Every failure is an :class:`IntegrityError`
(a ``ValueError``) whose message names the file and what is wrong — empty, truncated,
checksum mismatch, missing checksum, not a tensor file, or objects other than tensors and
plain containers — and never passes on torch's "weights_only=False will likely succeed"
advice (that would unpickle arbitrary code).

:func:`latest_valid_checkpoint` is what ``--resume`` uses: the newest checkpoint that
verifies, with the reasons the newer ones were skipped.
"""

from __future__ import annotations

import hashlib
import io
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


# ============================================================================ checksums
def sha256_bytes(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def sha256_file(path: str | Path) -> str:
    """Hex SHA-256 of a file's bytes (the dataset layer's :func:`~torchrl_bldg.data.dataset.file_sha256`)."""
    from ..data.dataset import file_sha256

    return file_sha256(path)


def checksum_path(path: str | Path) -> Path:
    p = Path(path)
    return p.with_name(p.name + CHECKSUM_SUFFIX)


def read_checksum_file(path: str | Path) -> str:
    """The hex digest recorded in the sidecar of ``path`` (``sha256sum`` format)."""
    side = checksum_path(path)
    if not side.exists():
        raise IntegrityError(f"{path}: no checksum file {side.name} beside it (written before checksums, or the write was cut); refusing to load an unverified file")
    text = side.read_text().strip()
    digest = text.split()[0] if text else ""
    if not re.fullmatch(r"[0-9a-f]{64}", digest):
        raise IntegrityError(f"{side}: not a SHA-256 checksum file")
    return digest


def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    tmp.replace(path)


def save_tensor_file(path: str | Path, obj: Any, sidecar: bool = True) -> str:
    """``torch.save`` ``obj`` atomically to ``path``; returns its SHA-256 (written to the sidecar)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    buf = io.BytesIO()
    torch.save(obj, buf)
    data = buf.getvalue()
    digest = sha256_bytes(data)
    if sidecar:
        _write_atomic(checksum_path(path), f"{digest}  {path.name}\n".encode())
    _write_atomic(path, data)
    return digest


def _clean_torch_message(e: BaseException) -> str:
    """The useful part of a torch load error, never its "weights_only=False" advice."""
    text = str(e)
    m = re.search(r"WeightsUnpickler error:\s*(.*?)(?:\n\n|Please use|Check the documentation|$)", text, re.S)
    if m and m.group(1).strip():
        msg = " ".join(m.group(1).split())
    else:
        first = re.split(r"(?<=\.)\s", " ".join(text.split()), maxsplit=1)[0] if text.strip() else ""
        msg = "" if "weights_only" in first or "Weights only" in first else first
    msg = re.sub(r"\x1b\[[0-9;]*m", "", msg)[:200]
    return f"{type(e).__name__}: {msg}" if msg else type(e).__name__


def safe_torch_load(path: str | Path, expected_sha256: str | None = None, what: str = "file") -> Any:
    """Verified ``torch.load(weights_only=True)`` of ``path``.

    Args:
        path: the tensor file.
        expected_sha256: digest to check; ``None`` reads it from the ``.sha256`` sidecar
            (a missing sidecar is an error).
        what: what the file is, for messages (``"checkpoint"``, ``"policy weights"``).
    Raises:
        FileNotFoundError: no such file.
        IntegrityError: empty, checksum mismatch, truncated/not a torch file, or unsafe content.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what} {path}: no such file")
    data = path.read_bytes()
    if not data:
        raise IntegrityError(f"{what} {path}: empty file (0 bytes) — the write was cut or the file was truncated")
    digest = expected_sha256 if expected_sha256 is not None else read_checksum_file(path)
    actual = sha256_bytes(data)
    if actual != digest:
        raise IntegrityError(f"{what} {path}: SHA-256 mismatch (file {actual[:12]}…, recorded {digest[:12]}…): the file is corrupted or was modified; refusing to load it")
    try:
        return torch.load(io.BytesIO(data), map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as e:
        glob = re.search(r"Unsupported global: GLOBAL (\S+)", str(e))
        if glob:
            raise IntegrityError(f"{what} {path}: holds objects other than tensors and plain containers (it references {glob.group(1)}); refused — these files are never unpickled as code") from None
        raise IntegrityError(f"{what} {path}: corrupted or not a torch tensor file ({_clean_torch_message(e)})") from None
    except (EOFError, RuntimeError, ValueError, OSError, KeyError, IndexError) as e:
        raise IntegrityError(f"{what} {path}: truncated or not a torch tensor file ({_clean_torch_message(e)})") from None


# ============================================================================ checkpoints
def checkpoint_path(folder: str | Path, step: int) -> Path:
    return Path(folder) / f"ckpt_{int(step):06d}.pt"


def save_checkpoint(folder: str | Path, step: int, payload: dict[str, Any], keep: int | None = None) -> Path:
    """Write ``payload`` atomically as the checkpoint of ``step`` (+ SHA-256 sidecar); keep the newest ``keep``."""
    folder = Path(folder)
    path = checkpoint_path(folder, step)
    save_tensor_file(path, payload)
    if keep is not None and keep > 0:
        for old in list_checkpoints(folder)[:-keep]:
            for p in (old, checksum_path(old)):
                try:
                    p.unlink()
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
    """Newest checkpoint file by step (not verified; see :func:`latest_valid_checkpoint`)."""
    ckpts = list_checkpoints(folder)
    return ckpts[-1] if ckpts else None


def load_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read and verify a checkpoint (SHA-256 sidecar, ``weights_only=True``)."""
    payload = safe_torch_load(path, what="checkpoint")
    if not isinstance(payload, dict):
        raise IntegrityError(f"checkpoint {path}: top level is {type(payload).__name__}, expected a dict")
    return payload


def latest_valid_checkpoint(folder: str | Path) -> tuple[Path | None, dict[str, Any] | None, list[tuple[Path, str]]]:
    """Newest checkpoint in ``folder`` that verifies and loads.

    Returns:
        ``(path, payload, skipped)``: ``skipped`` lists ``(path, reason)`` of the newer
        checkpoints that failed (newest first); ``(None, None, skipped)`` when none is valid.
    """
    skipped: list[tuple[Path, str]] = []
    for path in reversed(list_checkpoints(folder)):
        try:
            return path, load_checkpoint(path), skipped
        except (IntegrityError, FileNotFoundError) as e:
            skipped.append((path, str(e)))
    return None, None, skipped
