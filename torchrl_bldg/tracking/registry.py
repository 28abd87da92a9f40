"""Policy files, the MLflow model registry, and safe policy loading (SPEC §8).

A saved policy is a directory with

* ``policy.pt`` — the ``state_dict`` (tensors only), read with ``torch.load(weights_only=True)``;
* ``policy.json`` — ``{"format": 1, "class": "PolicyMLP", "config": {...}, "meta": {...}}``.

Loading rebuilds the network from the JSON config with a whitelisted class and then loads
the weights: nothing is unpickled, no code is imported from the file.

Registry: :func:`register_policy` creates a model version whose source is a run's policy
artifact directory and points an alias (e.g. ``champion``) at it; :func:`load_policy` accepts
``models:/<name>@<alias>``, ``models:/<name>/<version>``, ``runs:/<run_id>/<path>``, any
artifact URI, a local policy directory, or an ES checkpoint file.
"""

from __future__ import annotations

import json
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch

from ..modules.policy import PolicyMLP

POLICY_FORMAT = 1
POLICY_WEIGHTS = "policy.pt"
POLICY_CONFIG = "policy.json"
#: classes a policy file may name (never imported from the file itself)
POLICY_CLASSES: dict[str, type[PolicyMLP]] = {"PolicyMLP": PolicyMLP}


def save_policy(policy: PolicyMLP, folder: str | Path, meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``policy.pt`` + ``policy.json`` into ``folder`` (created); returns the folder."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    state = {k: v.detach().cpu().clone() for k, v in policy.state_dict().items()}
    tmp = folder / f".{POLICY_WEIGHTS}.tmp"
    torch.save(state, tmp)
    tmp.replace(folder / POLICY_WEIGHTS)
    record = {"format": POLICY_FORMAT, "class": type(policy).__name__, "config": policy.config(), "meta": dict(meta or {})}
    (folder / POLICY_CONFIG).write_text(json.dumps(record, indent=1, sort_keys=True, default=str))
    return folder


def load_policy_dir(folder: str | Path) -> PolicyMLP:
    """Rebuild a policy from a directory written by :func:`save_policy` (weights_only load)."""
    folder = Path(folder)
    cfg_path, w_path = folder / POLICY_CONFIG, folder / POLICY_WEIGHTS
    if not cfg_path.exists() or not w_path.exists():
        raise FileNotFoundError(f"{folder}: expected {POLICY_CONFIG} and {POLICY_WEIGHTS}")
    record = json.loads(cfg_path.read_text())
    if record.get("format") != POLICY_FORMAT:
        raise ValueError(f"{cfg_path}: unsupported policy format {record.get('format')!r}")
    cls = POLICY_CLASSES.get(record.get("class"))
    if cls is None:
        raise ValueError(f"{cfg_path}: unknown policy class {record.get('class')!r} (allowed: {sorted(POLICY_CLASSES)})")
    policy = cls.from_config(record["config"])
    state = torch.load(w_path, map_location="cpu", weights_only=True)
    policy.load_state_dict(state, strict=True)
    return policy


def policy_from_checkpoint(path: str | Path) -> PolicyMLP:
    """The center policy of an ES checkpoint file (weights_only load)."""
    ckpt = torch.load(path, map_location="cpu", weights_only=True)
    es_state = ckpt.get("es", ckpt)
    policy = PolicyMLP.from_config(es_state["policy_config"])
    policy.load_state_dict(es_state["policy"], strict=True)
    return policy


def register_policy(
    run_id: str,
    name: str,
    alias: str | None = "champion",
    artifact_path: str = "policy",
    uri: str | None = None,
    description: str | None = None,
) -> str:
    """Register ``runs:/<run_id>/<artifact_path>`` as a new version of model ``name``.

    Returns the version (string). Sets ``alias`` (if given) to point at it.
    """
    from mlflow.exceptions import MlflowException
    from mlflow.tracking import MlflowClient

    from .run import resolve_tracking_uri

    u = resolve_tracking_uri(uri)
    client = MlflowClient(tracking_uri=u, registry_uri=u)
    try:
        client.create_registered_model(name, description=description)
    except MlflowException as e:
        if "already exists" not in str(e).lower() and "RESOURCE_ALREADY_EXISTS" not in str(e):
            raise
    mv = client.create_model_version(name, source=f"runs:/{run_id}/{artifact_path}", run_id=run_id)
    if alias:
        client.set_registered_model_alias(name, alias, mv.version)
    return str(mv.version)


def load_policy(uri: str | Path, tracking_uri: str | None = None) -> PolicyMLP:
    """Load a policy from a registry URI, a run artifact URI, a local directory or a checkpoint.

    ``models:/<name>@<alias>`` (e.g. ``models:/bldg-es@champion``), ``models:/<name>/<v>``,
    ``runs:/<run_id>/policy``, ``file://…``, a directory with ``policy.json`` + ``policy.pt``,
    or an ES checkpoint ``.pt`` file. Weights are always read with ``weights_only=True``.
    """
    s = str(uri)
    p = Path(s)
    if p.is_dir():
        return load_policy_dir(p)
    if p.is_file():
        return policy_from_checkpoint(p)
    from mlflow.tracking import MlflowClient

    from .run import resolve_tracking_uri

    u = resolve_tracking_uri(tracking_uri)
    client = MlflowClient(tracking_uri=u, registry_uri=u)  # explicit: no global MLflow state
    source = s
    if s.startswith("models:/"):
        body = s[len("models:/") :].strip("/")
        if "@" in body:
            name, alias = body.split("@", 1)
            mv = client.get_model_version_by_alias(name, alias)
        else:
            name, _, version = body.rpartition("/")
            if not name:
                raise ValueError(f"{s!r}: use models:/<name>@<alias> or models:/<name>/<version>")
            mv = client.get_model_version(name, version)
        source = mv.source
    with tempfile.TemporaryDirectory() as tmp:
        if source.startswith("runs:/"):
            run_id, _, path = source[len("runs:/") :].partition("/")
            local = client.download_artifacts(run_id, path, tmp)
        else:
            import mlflow

            local = mlflow.artifacts.download_artifacts(artifact_uri=source, dst_path=tmp, tracking_uri=u)
        lp = Path(local)
        if lp.is_file():
            lp = lp.parent
        return load_policy_dir(lp)
