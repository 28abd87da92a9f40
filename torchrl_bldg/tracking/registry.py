"""One policy file format for every stage, the MLflow model registry, champion promotion (SPEC §8).

Policy folder (format 2), written by :func:`save_policy` whatever recipe produced the module:

* ``policy.pt`` — the ``state_dict`` (tensors only), read with ``torch.load(weights_only=True)``;
* ``policy.json`` — ``{"format": 2, "class": "PolicyMLP", "config": {...}, "obs_dim": 108,
  "action_dim": 6, "weights": {"file": "policy.pt", "sha256": "…", "shapes": {...}},
  "meta": {...}}``.

The class name must be in :data:`POLICY_CLASSES`, a whitelist of ``name → "module:attr"``
inside this package, imported lazily (nothing is ever imported or unpickled from a file).
A whitelisted class has ``config() -> dict``, ``from_config(cfg)`` (classmethod) and a
deterministic ``act(obs: Tensor (n, 108)) -> Tensor (n, 6)`` in ``[-1, 1]``:
``PolicyMLP`` (ES / DPC) and ``PPOActorCritic`` (PPO actor with its distribution settings
plus critic; ``act`` = clamp(loc)).

Loading (:func:`load_policy`) verifies the SHA-256 of ``policy.pt``, rebuilds the module from
the JSON config, and refuses with an :class:`~.checkpoint.IntegrityError` naming what differs
when the weights do not fit the config (missing / unexpected keys, shapes) or the policy's
observation size is not the env's (:data:`torchrl_bldg.envs.OBS_DIM`). Format-1 folders
(written before checksums) load with a warning that they are unverified.

Accepted URIs: ``models:/<name>@<alias>``, ``models:/<name>/<version>``,
``runs:/<run_id>/<path>``, any MLflow artifact URI, a local policy folder, or a checkpoint
file (any recipe's checkpoint holding a ``"policy_spec"``, see :func:`policy_spec`; older ES
checkpoints too).

Registry: :func:`register_policy` creates one model version from a run artifact;
:func:`register_run` is what recipes call at the end of a run: it registers the run's BEST
policy (``policy_best/``, tag ``val_cost``) and, when it differs, the FINAL one
(``policy/``); alias ``last`` → the latest run's final policy; alias ``champion`` → the
version with the lowest ``val_cost`` over all versions of the model validated on the same
protocol (tag ``val_protocol``; untagged older versions count as comparable).
"""

from __future__ import annotations

import contextlib
import importlib
import json
import math
import tempfile
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .checkpoint import IntegrityError, load_checkpoint, safe_torch_load, save_tensor_file

POLICY_FORMAT = 2
POLICY_WEIGHTS = "policy.pt"
POLICY_CONFIG = "policy.json"
#: classes a policy file may name → where they live in this package (imported lazily, never from the file)
POLICY_CLASSES: dict[str, str] = {
    "PolicyMLP": "torchrl_bldg.modules.policy:PolicyMLP",
    "PPOActorCritic": "torchrl_bldg.modules.ppo:PPOActorCritic",
}


# ============================================================================ module specs
def policy_class(name: str, source: str | Path = "policy") -> type[nn.Module]:
    """The whitelisted class ``name`` (lazy import of its package module)."""
    target = POLICY_CLASSES.get(str(name))
    if target is None:
        raise IntegrityError(f"{source}: unknown policy class {name!r} (allowed: {sorted(POLICY_CLASSES)})")
    mod, _, attr = target.partition(":")
    try:
        return getattr(importlib.import_module(mod), attr)
    except (ImportError, AttributeError) as e:
        raise IntegrityError(f"{source}: policy class {name!r} ({target}) is not available in this installation: {e}") from None


def _class_name(module: nn.Module) -> str:
    name = type(module).__name__
    if name not in POLICY_CLASSES or policy_class(name) is not type(module):
        raise TypeError(f"cannot save a {type(module).__module__}.{name}: policy classes are {sorted(POLICY_CLASSES)} (torchrl_bldg.tracking.registry.POLICY_CLASSES)")
    return name


def _obs_dim(module: nn.Module, config: Mapping[str, Any]) -> int | None:
    v = getattr(module, "obs_dim", None)
    if v is None:
        v = config.get("obs_dim")
    return None if v is None else int(v)


def _action_dim(module: nn.Module) -> int | None:
    v = getattr(module, "action_dim", None)
    if v is None and hasattr(module, "out_dim"):
        v = min(int(module.out_dim), 6)
    return None if v is None else int(v)


def policy_spec(module: nn.Module) -> dict[str, Any]:
    """``{"class", "config", "state_dict"}`` of a whitelisted module: what a checkpoint
    stores so that :func:`load_policy` can read its policy back (plain data + tensors)."""
    return {
        "class": _class_name(module),
        "config": json.loads(json.dumps(module.config())),
        "state_dict": {k: v.detach().cpu().clone() for k, v in module.state_dict().items()},
    }


def build_policy(
    class_name: str,
    config: Mapping[str, Any],
    state_dict: Mapping[str, torch.Tensor],
    source: str | Path = "policy",
    obs_dim: int | None = None,
    recorded_obs_dim: int | None = None,
) -> nn.Module:
    """Rebuild a whitelisted module from its config and load ``state_dict`` strictly.

    Args:
        source: file or URI named in error messages.
        obs_dim: required observation size (``None``: no check).
        recorded_obs_dim: obs size the file records (checked against ``obs_dim`` and the config).
    Raises:
        IntegrityError: unknown class, config the class rejects, weights that do not fit the
            config (lists missing / unexpected keys and differing shapes), obs size mismatch.
    """
    cls = policy_class(class_name, source)
    try:
        module = cls.from_config(dict(config))
    except (TypeError, ValueError, KeyError) as e:
        raise IntegrityError(f"{source}: {class_name} config {dict(config)} is invalid: {e}") from None
    want = module.state_dict()
    missing = sorted(set(want) - set(state_dict))
    unexpected = sorted(set(state_dict) - set(want))
    shapes = [f"{k}: weights {tuple(state_dict[k].shape)} vs config {tuple(want[k].shape)}" for k in want if k in state_dict and tuple(state_dict[k].shape) != tuple(want[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if shapes:
            parts.append("shapes differ — " + "; ".join(shapes[:6]) + (" …" if len(shapes) > 6 else ""))
        if missing:
            parts.append(f"missing keys {missing[:8]}")
        if unexpected:
            parts.append(f"unexpected keys {unexpected[:8]}")
        raise IntegrityError(f"{source}: architecture mismatch between the weights and the {class_name} config: " + ", ".join(parts))
    module.load_state_dict(dict(state_dict), strict=True)
    cfg_obs = _obs_dim(module, config)
    if recorded_obs_dim is not None and cfg_obs is not None and int(recorded_obs_dim) != cfg_obs:
        raise IntegrityError(f"{source}: records obs_dim {recorded_obs_dim} but its {class_name} config has obs_dim {cfg_obs}")
    if obs_dim is not None and cfg_obs is not None and cfg_obs != int(obs_dim):
        raise IntegrityError(f"{source}: the policy takes observations of size {cfg_obs}, but this env's observation has {obs_dim} entries (torchrl_bldg.envs.OBS_DIM): it was trained for another observation layout")
    if not callable(getattr(module, "act", None)):
        raise IntegrityError(f"{source}: {class_name} has no deterministic act(obs)")
    module.eval()
    return module


def _env_obs_dim() -> int:
    from ..envs import OBS_DIM

    return int(OBS_DIM)


# ============================================================================ policy folders
def save_policy(module: nn.Module, folder: str | Path, meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``policy.pt`` (+ its SHA-256 in ``policy.json``) into ``folder`` (created); returns it.

    ``module`` must be a whitelisted class (:data:`POLICY_CLASSES`); ``meta`` is free-form
    JSON (recipe, step, validation …).
    """
    folder = Path(folder)
    name = _class_name(module)
    config = json.loads(json.dumps(module.config()))
    state = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
    digest = save_tensor_file(folder / POLICY_WEIGHTS, state, sidecar=False)
    record = {
        "format": POLICY_FORMAT,
        "class": name,
        "config": config,
        "obs_dim": _obs_dim(module, config),
        "action_dim": _action_dim(module),
        "weights": {"file": POLICY_WEIGHTS, "sha256": digest, "shapes": {k: list(v.shape) for k, v in state.items()}},
        "meta": dict(meta or {}),
    }
    tmp = folder / f".{POLICY_CONFIG}.tmp"
    tmp.write_text(json.dumps(record, indent=1, sort_keys=True, default=str))
    tmp.replace(folder / POLICY_CONFIG)
    return folder


def read_policy_record(folder: str | Path) -> dict[str, Any]:
    """The parsed ``policy.json`` of a policy folder (clear errors for missing / broken JSON)."""
    folder = Path(folder)
    cfg_path = folder / POLICY_CONFIG
    if not cfg_path.exists():
        raise FileNotFoundError(f"{folder}: not a policy folder (no {POLICY_CONFIG})")
    text = cfg_path.read_text()
    if not text.strip():
        raise IntegrityError(f"{cfg_path}: empty file")
    try:
        record = json.loads(text)
    except json.JSONDecodeError as e:
        raise IntegrityError(f"{cfg_path}: not valid JSON ({e.msg} at line {e.lineno} column {e.colno}); the file is truncated or corrupted") from None
    if not isinstance(record, dict):
        raise IntegrityError(f"{cfg_path}: expected a JSON object")
    return record


def load_policy_dir(folder: str | Path, obs_dim: int | None | str = "env") -> nn.Module:
    """Rebuild a policy from a folder written by :func:`save_policy` (checksum verified, weights_only).

    ``obs_dim="env"`` (default) requires the env's observation size; ``None`` skips the check.
    """
    folder = Path(folder)
    record = read_policy_record(folder)
    cfg_path, w_path = folder / POLICY_CONFIG, folder / POLICY_WEIGHTS
    fmt = record.get("format")
    policy_class(record.get("class"), cfg_path)  # the whitelist before any weights are read
    if fmt == POLICY_FORMAT:
        weights = record.get("weights") or {}
        digest = weights.get("sha256")
        if not isinstance(digest, str):
            raise IntegrityError(f"{cfg_path}: no SHA-256 of {POLICY_WEIGHTS} recorded")
        state = safe_torch_load(w_path, expected_sha256=digest, what="policy weights")
    elif fmt == 1:
        warnings.warn(f"{folder}: policy written before checksums (format 1); its weights are NOT verified — save it again with save_policy to add a checksum")
        state = safe_torch_load(w_path, expected_sha256=_sha_of(w_path), what="policy weights")  # no recorded digest
    else:
        raise IntegrityError(f"{cfg_path}: unsupported policy format {fmt!r} (this version reads 1 and {POLICY_FORMAT})")
    if not isinstance(state, dict):
        raise IntegrityError(f"{w_path}: expected a state_dict, got {type(state).__name__}")
    want = _env_obs_dim() if obs_dim == "env" else obs_dim
    return build_policy(record.get("class"), record.get("config") or {}, state, source=folder, obs_dim=want, recorded_obs_dim=record.get("obs_dim"))


def _sha_of(path: Path) -> str:
    from .checkpoint import sha256_file

    if not path.is_file():
        raise FileNotFoundError(f"policy weights {path}: no such file")
    return sha256_file(path)


def policy_from_checkpoint(path: str | Path, obs_dim: int | None | str = "env") -> nn.Module:
    """The policy stored in a checkpoint file (checksum verified, weights_only).

    Reads ``payload["policy_spec"]`` (:func:`policy_spec`, written by every recipe through
    :meth:`~.recipe.RecipeRun.checkpoint`), else the ES centre of older ES checkpoints.
    """
    ckpt = load_checkpoint(path)
    want = _env_obs_dim() if obs_dim == "env" else obs_dim
    spec = ckpt.get("policy_spec")
    if isinstance(spec, Mapping):
        return build_policy(spec.get("class"), spec.get("config") or {}, spec.get("state_dict") or {}, source=path, obs_dim=want)
    es_state = ckpt.get("es", ckpt)
    if isinstance(es_state, Mapping) and "policy_config" in es_state and "policy" in es_state:
        return build_policy("PolicyMLP", es_state["policy_config"], es_state["policy"], source=path, obs_dim=want)
    raise IntegrityError(f"checkpoint {path}: holds no policy (no 'policy_spec' and no ES state)")


# ============================================================================ registry
def _client(uri: str | None):
    """``(resolved URI, MlflowClient)`` of the store (one rule: :func:`.store.resolve_store_uri`)."""
    from mlflow.tracking import MlflowClient

    from .store import resolve_store_uri

    u = resolve_store_uri(uri)
    return u, MlflowClient(tracking_uri=u, registry_uri=u)


def _reader_uri(tracking_uri: str | None) -> str:
    """The store a reader (``load_policy``) queries: :func:`.store.check_store_exists` resolves
    it and raises a clear ``StoreError`` naming the path instead of silently creating an
    empty store (e.g. when run from another directory)."""
    from .store import check_store_exists

    return str(check_store_exists(tracking_uri))


def register_policy(
    run_id: str,
    name: str,
    alias: str | None = "champion",
    artifact_path: str = "policy",
    uri: str | None = None,
    description: str | None = None,
    tags: Mapping[str, Any] | None = None,
) -> str:
    """Register ``runs:/<run_id>/<artifact_path>`` as a new version of model ``name``.

    Returns the version (string). Sets ``alias`` (if given) to point at it.
    """
    from mlflow.exceptions import MlflowException

    _, client = _client(uri)
    try:
        client.create_registered_model(name, description=description)
    except MlflowException as e:
        if "already exists" not in str(e).lower() and "RESOURCE_ALREADY_EXISTS" not in str(e):
            raise
    mv = client.create_model_version(name, source=f"runs:/{run_id}/{artifact_path}", run_id=run_id, tags={k: str(v) for k, v in (tags or {}).items()})
    if alias:
        client.set_registered_model_alias(name, alias, mv.version)
    return str(mv.version)


def promote_champion(name: str, uri: str | None = None, alias: str = "champion", protocol: str | None = None) -> str | None:
    """Point ``alias`` at the version of ``name`` with the lowest ``val_cost`` tag.

    Only versions validated on ``protocol`` (tag ``val_protocol``) or untagged ones compete.
    Returns the champion version (``None`` when no version has a cost).
    """
    _, client = _client(uri)
    best_v, best_c = None, math.inf
    for mv in client.search_model_versions(f"name='{name}'"):
        tags = mv.tags or {}
        if protocol is not None and tags.get("val_protocol") not in (None, protocol):
            continue
        try:
            c = float(tags.get("val_cost", "nan"))
        except ValueError:
            continue
        if math.isfinite(c) and (c < best_c or (c == best_c and best_v is not None and int(mv.version) < int(best_v))):
            best_v, best_c = str(mv.version), c
    if best_v is not None:
        client.set_registered_model_alias(name, alias, best_v)
    return best_v


def register_run(
    run_id: str,
    name: str,
    best: Mapping[str, Any] | None,
    final: Mapping[str, Any] | None,
    uri: str | None = None,
    champion_alias: str | None = "champion",
    last_alias: str | None = "last",
    protocol: str | None = None,
) -> dict[str, Any]:
    """Register a finished run's policies and move the aliases.

    Args:
        best / final: ``{"artifact_path": "policy_best", "val_cost": float, "step": int}`` of
            the best-validated and the final policy (``final`` with the same ``step`` as
            ``best`` is not registered twice).
        protocol: validation protocol id (tag ``val_protocol``; see
            :meth:`torchrl_bldg.evaluation.validation.Validation.protocol_id`).
    Returns:
        ``{"name", "best_version", "final_version", "champion", "promoted"}``.
    """
    out: dict[str, Any] = {"name": name, "best_version": None, "final_version": None}

    def tags(info: Mapping[str, Any], role: str) -> dict[str, Any]:
        t = {"role": role, "step": info.get("step")}
        if info.get("val_cost") is not None:
            t["val_cost"] = f"{float(info['val_cost']):.9g}"
        if protocol:
            t["val_protocol"] = protocol
        return t

    if best:
        out["best_version"] = register_policy(run_id, name, alias=None, artifact_path=best["artifact_path"], uri=uri, tags=tags(best, "best"))
    if final and not (best and final.get("step") == best.get("step")):
        out["final_version"] = register_policy(run_id, name, alias=None, artifact_path=final["artifact_path"], uri=uri, tags=tags(final, "final"))
    else:
        out["final_version"] = out["best_version"]
    _, client = _client(uri)
    if last_alias and out["final_version"]:
        client.set_registered_model_alias(name, last_alias, out["final_version"])
    out["champion"] = promote_champion(name, uri, champion_alias, protocol) if champion_alias else None
    out["promoted"] = out["champion"] is not None and out["champion"] in (out["best_version"], out["final_version"])
    return out


def model_version(uri: str, client=None, tracking_uri: str | None = None):
    """The registered model version a ``models:/<name>@<alias>`` or ``models:/<name>/<version>``
    URI names (an MLflow ``ModelVersion``), read from the project's store (never created)."""
    if client is None:
        _, client = _client(_reader_uri(tracking_uri))
    body = uri[len("models:/") :].strip("/")
    if "@" in body:
        name, alias = body.split("@", 1)
        return client.get_model_version_by_alias(name, alias)
    name, _, version = body.rpartition("/")
    if not name:
        raise ValueError(f"{uri!r}: use models:/<name>@<alias> or models:/<name>/<version>")
    return client.get_model_version(name, version)


def load_policy(uri: str | Path, tracking_uri: str | None = None, obs_dim: int | None | str = "env") -> nn.Module:
    """Load a policy of any stage as a module with a deterministic ``act(obs) -> action``.

    ``uri``: ``models:/<name>@<alias>`` (e.g. ``models:/bldg-es@champion``),
    ``models:/<name>/<v>``, ``runs:/<run_id>/policy``, ``file://…``, a folder with
    ``policy.json`` + ``policy.pt``, or a checkpoint ``.pt`` file. Weights are verified
    (SHA-256) and read with ``weights_only=True``. ``obs_dim``: see :func:`load_policy_dir`.
    """
    with _local_policy(uri, tracking_uri) as lp:
        return policy_from_checkpoint(lp, obs_dim) if lp.is_file() else load_policy_dir(lp, obs_dim)


def load_policy_meta(uri: str | Path, tracking_uri: str | None = None) -> dict[str, Any]:
    """The ``meta`` a recipe saved with a policy (``env_steps``, ``validation``, …) for any URI
    :func:`load_policy` accepts (``{}`` for a checkpoint file); weights are not read."""
    with _local_policy(uri, tracking_uri) as lp:
        return {} if lp.is_file() else dict(read_policy_record(lp).get("meta") or {})


@contextlib.contextmanager
def _local_policy(uri: str | Path, tracking_uri: str | None = None):
    """A local policy folder or checkpoint file for ``uri`` (downloaded to a temporary folder
    for ``models:/`` and ``runs:/`` URIs, removed afterwards)."""
    s = str(uri)
    p = Path(s)
    if p.is_dir() or p.is_file():
        yield p
        return
    if not s.startswith(("models:/", "runs:/")) and "://" not in s:
        raise FileNotFoundError(f"{s}: no such policy folder or checkpoint file (and not a models:/ or runs:/ URI)")
    u, client = _client(_reader_uri(tracking_uri))
    source = model_version(s, client).source if s.startswith("models:/") else s
    with tempfile.TemporaryDirectory() as tmp:
        if source.startswith("runs:/"):
            run_id, _, path = source[len("runs:/") :].partition("/")
            local = client.download_artifacts(run_id, path, tmp)
        else:
            import mlflow

            local = mlflow.artifacts.download_artifacts(artifact_uri=source, dst_path=tmp, tracking_uri=u)
        lp = Path(local)
        yield lp.parent if lp.is_file() else lp
