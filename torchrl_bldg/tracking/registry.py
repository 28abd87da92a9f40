"""One policy format for every stage, the MLflow model registry, champion promotion (PROBLEM.md §8).

A policy folder (:func:`save_policy`) is ``policy.pt`` (a ``state_dict``) and ``policy.json`` (:data:`POLICY_FIELDS`
only; its class from the :data:`POLICY_CLASSES` whitelist, never imported or unpickled from the file).
:func:`load_policy` takes ``models:/name@alias``, ``models:/name/version``, ``runs:/id/path``, an artifact URI, a
folder or a checkpoint; it checks the SHA-256, reads ``weights_only`` and names what differs (keys, shapes,
observation size or spec, action size); format-1 folders load unverified, with a warning. The observation a policy
reads is in its config (``"obs"``: the ``ObservationSpec``'s fields; absent = the paper's, as in older files).
:func:`register_run` registers a run's best and final policy; alias ``last`` → final, ``champion`` → the lowest
``val_cost`` among versions with the same ``val_protocol`` (or none).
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

from torch import nn

from ..data.pretrained import PREFIX, pretrained_folder, read_manifest
from .checkpoint import IntegrityError, load_checkpoint, safe_torch_load, save_tensor_file, sha256_file, write_json
from .store import check_store_exists, resolve_store_uri

POLICY_FORMAT, POLICY_WEIGHTS, POLICY_CONFIG = 2, "policy.pt", "policy.json"
POLICY_FIELDS = ("format", "class", "config", "obs_dim", "action_dim", "weights", "meta")
#: classes a policy file may name → where they live in this package (imported lazily, never from the file)
POLICY_CLASSES = {
    "PolicyMLP": "torchrl_bldg.modules.policy:PolicyMLP",
    "PPOActorCritic": "torchrl_bldg.modules.ppo:PPOActorCritic",
}


def policy_class(name: str, source: str | Path = "policy") -> type[nn.Module]:
    """The whitelisted class ``name``."""
    if (target := POLICY_CLASSES.get(str(name))) is None:
        raise IntegrityError(f"{source}: unknown policy class {name!r} (allowed: {sorted(POLICY_CLASSES)})")
    try:
        return getattr(importlib.import_module(target.partition(":")[0]), target.partition(":")[2])
    except (ImportError, AttributeError) as e:
        raise IntegrityError(f"{source}: policy class {name!r} ({target}) is not available here: {e}") from None


def policy_spec(module: nn.Module) -> dict[str, Any]:
    """``{"class", "config", "state_dict"}`` of a whitelisted module (a checkpoint holds it for :func:`load_policy`)."""
    if (name := type(module).__name__) not in POLICY_CLASSES or policy_class(name) is not type(module):
        raise TypeError(f"cannot save a {type(module).__module__}.{name}: policy classes are {sorted(POLICY_CLASSES)}")
    state = {k: v.detach().cpu().clone() for k, v in module.state_dict().items()}
    return {"class": name, "config": json.loads(json.dumps(module.config())), "state_dict": state}


def _dims(module: nn.Module) -> tuple[int | None, int | None]:
    """``(obs_dim, action_dim)`` of a policy module (a ``PolicyMLP`` acts with its first 6 outputs)."""
    act = getattr(module, "action_dim", None) or (min(module.out_dim, 6) if hasattr(module, "out_dim") else None)
    return getattr(module, "obs_dim", None), act


def build_policy(class_name: str, config: Mapping, state_dict: Mapping, source="policy", obs_dim=None, action_dim=None):
    """Rebuild a whitelisted module from its config and load ``state_dict`` strictly; ``obs_dim`` / ``action_dim``:
    the sizes it must have (None: no check)."""
    try:
        module = policy_class(class_name, source).from_config(dict(config))
    except (TypeError, ValueError, KeyError) as e:
        raise IntegrityError(f"{source}: {class_name} config {dict(config)} is invalid: {e}") from None
    want, got = module.state_dict(), dict(state_dict)
    bad = [k for k, v in want.items() if k in got and got[k].shape != v.shape][:6]
    shapes = "; ".join(f"{k}: weights {tuple(got[k].shape)} vs config {tuple(want[k].shape)}" for k in bad)
    diffs = {"shapes differ —": shapes, "missing keys": sorted(set(want) - set(got))[:8]}
    diffs["unexpected keys"] = sorted(set(got) - set(want))[:8]
    if msg := ", ".join(f"{what} {v}" for what, v in diffs.items() if v):
        raise IntegrityError(f"{source}: architecture mismatch between the weights and the {class_name} config: {msg}")
    module.load_state_dict(got, strict=True)
    (obs, act), spec = _dims(module), _env_obs(obs_dim)
    size, mine = getattr(spec, "dim", spec), getattr(module, "obs_spec", None)
    both = f" (it reads {mine.describe()}; the env's is {spec.describe()})" if mine and hasattr(spec, "dim") else ""
    if size is not None and obs != size:
        raise IntegrityError(
            f"{source}: the policy takes observations of size {obs}, but this env's observation has {size}{both}"
        )
    if mine is not None and hasattr(spec, "dim") and mine != spec:
        raise IntegrityError(f"{source}: the policy reads another observation than the env's{both}")
    if action_dim is not None and act != action_dim:
        raise IntegrityError(f"{source}: the policy's actions have size {act}, but {action_dim} are expected")
    return module.eval()


def save_policy(module: nn.Module, folder: str | Path, meta: Mapping[str, Any] | None = None) -> Path:
    """Write ``policy.pt`` and ``policy.json`` (class, config, sizes, SHA-256, JSON ``meta``) into ``folder``."""
    spec, (obs, act) = policy_spec(module), _dims(module)
    state = spec.pop("state_dict")
    digest = save_tensor_file(Path(folder) / POLICY_WEIGHTS, state, sidecar=False)
    weights = {"file": POLICY_WEIGHTS, "sha256": digest, "shapes": {k: list(v.shape) for k, v in state.items()}}
    record = {"format": POLICY_FORMAT, **spec, "obs_dim": obs, "action_dim": act, "weights": weights}
    write_json(Path(folder) / POLICY_CONFIG, record | {"meta": dict(meta or {})})
    return Path(folder)


def read_policy_record(folder: str | Path) -> dict[str, Any]:
    """The parsed ``policy.json`` of a policy folder (one-line errors for a missing, broken or foreign record)."""
    if not (path := Path(folder) / POLICY_CONFIG).exists():
        raise FileNotFoundError(f"{folder}: not a policy folder (no {POLICY_CONFIG})")
    try:
        record = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise IntegrityError(f"{path}: not valid JSON ({e.msg} at line {e.lineno}); truncated or corrupted") from None
    if not isinstance(record, dict):
        raise IntegrityError(f"{path}: expected a JSON object")
    if unknown := sorted(set(record) - set(POLICY_FIELDS)):
        raise IntegrityError(f"{path}: unknown fields {unknown} (a policy.json has {list(POLICY_FIELDS)}); refused")
    return record


def _env_obs(obs_dim):
    """``obs_dim`` of the loaders: ``"env"`` (the default env's spec), an ``ObservationSpec`` (that env's), a size
    or None (no check)."""
    from ..envs import DEFAULT_OBS

    return DEFAULT_OBS if isinstance(obs_dim, str) and obs_dim == "env" else obs_dim


def load_policy_dir(folder: str | Path, obs_dim: int | str | None = "env", action_dim: int | None = None) -> nn.Module:
    """A policy from a :func:`save_policy` folder; ``obs_dim="env"`` (the env's size) or None (no check)."""
    record, folder = read_policy_record(folder), Path(folder)
    policy_class(record.get("class"), folder / POLICY_CONFIG)  # the whitelist before any weights are read
    if record.get("format") == 1:
        warnings.warn(f"{folder}: policy written before checksums (format 1); its weights are NOT verified")
        digest = sha256_file(folder / POLICY_WEIGHTS) if (folder / POLICY_WEIGHTS).is_file() else None
    elif record.get("format") != POLICY_FORMAT or not isinstance(
        digest := (record.get("weights") or {}).get("sha256"), str
    ):
        raise IntegrityError(
            f"{folder / POLICY_CONFIG}: format {record.get('format')!r} or no SHA-256 (this version reads 1, 2)"
        )
    if not isinstance(state := safe_torch_load(folder / POLICY_WEIGHTS, digest, what="policy weights"), dict):
        raise IntegrityError(f"{folder / POLICY_WEIGHTS}: expected a state_dict, got {type(state).__name__}")
    module = build_policy(record["class"], record.get("config") or {}, state, folder, obs_dim, action_dim)
    if record.get("obs_dim") not in (None, _dims(module)[0]):
        raise IntegrityError(f"{folder}: records obs_dim {record['obs_dim']} but its config has {_dims(module)[0]}")
    return module


def policy_from_checkpoint(
    path: str | Path, obs_dim: int | str | None = "env", action_dim: int | None = None
) -> nn.Module:
    """The policy of a checkpoint (``payload["policy_spec"]``, else an older ES checkpoint's centre), verified."""
    ckpt = load_checkpoint(path)
    spec, es = ckpt.get("policy_spec"), ckpt.get("es", ckpt)
    if isinstance(spec, Mapping):
        args = spec.get("class"), spec.get("config") or {}, spec.get("state_dict") or {}
    elif isinstance(es, Mapping) and "policy_config" in es and "policy" in es:
        args = "PolicyMLP", es["policy_config"], es["policy"]
    else:
        raise IntegrityError(f"checkpoint {path}: holds no policy (no 'policy_spec' and no ES state)")
    return build_policy(*args, source=path, obs_dim=obs_dim, action_dim=action_dim)


def _client(uri: str | None, reader: bool = False):
    """``MlflowClient`` of the store; a reader's must exist (:func:`.store.check_store_exists`, never created)."""
    from mlflow.tracking import MlflowClient

    u = check_store_exists(uri) if reader else resolve_store_uri(uri)
    return MlflowClient(tracking_uri=u, registry_uri=u)


def register_policy(
    run_id: str, name: str, alias="champion", artifact_path="policy", uri=None, description=None, tags=None
) -> str:
    """Register ``runs:/<run_id>/<artifact_path>`` as a new version of model ``name`` (created if missing), point
    ``alias`` at it; returns the version."""
    from mlflow.exceptions import MlflowException

    client = _client(uri)
    try:
        client.create_registered_model(name, description=description)
    except MlflowException as e:
        if e.error_code != "RESOURCE_ALREADY_EXISTS":
            raise
    tags = {k: str(v) for k, v in (tags or {}).items()}
    mv = client.create_model_version(name, source=f"runs:/{run_id}/{artifact_path}", run_id=run_id, tags=tags)
    if alias:
        client.set_registered_model_alias(name, alias, mv.version)
    return str(mv.version)


def promote_champion(
    name: str, uri: str | None = None, alias: str = "champion", protocol: str | None = None
) -> str | None:
    """Point ``alias`` at the version of ``name`` with the lowest ``val_cost`` among those validated on ``protocol``
    (or untagged; the older version wins a tie); returns it (None: no version has a cost)."""
    client, costs = _client(uri), []
    for mv in client.search_model_versions(f"name='{name}'"):
        with contextlib.suppress(ValueError):
            if protocol is None or mv.tags.get("val_protocol") in (None, protocol):
                costs.append((float(mv.tags.get("val_cost", "nan")), int(mv.version)))
    if not (costs := sorted(c for c in costs if math.isfinite(c[0]))):
        return None
    client.set_registered_model_alias(name, alias, str(costs[0][1]))
    return str(costs[0][1])


def register_run(
    run_id: str,
    name: str,
    best,
    final,
    uri=None,
    champion_alias="champion",
    last_alias="last",
    protocol=None,
    tags=None,
) -> dict:
    """Register a run's ``best`` and ``final`` policy (``{"artifact_path", "val_cost", "step"}``; a final one at the
    best one's step is registered once), move ``last`` and ``champion``; ``protocol``: tag ``val_protocol``;
    ``tags``: more version tags (e.g. the training seed). Returns ``{"name", "best_version", "final_version",
    "champion", "promoted"}``."""
    extra = {k: str(v) for k, v in (tags or {}).items()}

    def register(info: Mapping[str, Any], role: str) -> str:
        tags = {**extra, "role": role, "step": info.get("step"), **({"val_protocol": protocol} if protocol else {})}
        tags |= {} if info.get("val_cost") is None else {"val_cost": f"{float(info['val_cost']):.9g}"}
        return register_policy(run_id, name, None, info["artifact_path"], uri, tags=tags)

    out: dict[str, Any] = {"name": name, "best_version": register(best, "best") if best else None}
    twice = best and final and final.get("step") == best.get("step")
    out["final_version"] = register(final, "final") if final and not twice else out["best_version"]
    if last_alias and out["final_version"]:
        _client(uri).set_registered_model_alias(name, last_alias, out["final_version"])
    out["champion"] = promote_champion(name, uri, champion_alias, protocol) if champion_alias else None
    out["promoted"] = out["champion"] is not None and out["champion"] in (out["best_version"], out["final_version"])
    return out


def model_version(uri: str, client=None, tracking_uri: str | None = None):
    """The MLflow ``ModelVersion`` a ``models:/<name>@<alias>`` or ``models:/<name>/<version>`` URI names."""
    client, body = client or _client(tracking_uri, reader=True), uri.removeprefix("models:/").strip("/")
    if "@" in body:
        return client.get_model_version_by_alias(*body.split("@", 1))
    if not (parts := body.rpartition("/"))[0]:
        raise ValueError(f"{uri!r}: use models:/<name>@<alias> or models:/<name>/<version>")
    return client.get_model_version(parts[0], parts[2])


def load_policy(uri: str | Path, tracking_uri=None, obs_dim: int | str | None = "env", action_dim: int | None = None):
    """A policy of any stage (see the module docstring) as a module with a deterministic ``act(obs) -> action``;
    ``obs_dim``: what it must read (``"env"``: the default env's observation, an ``ObservationSpec``: that one,
    both refused naming the two specs; a size; None: any — it carries its own, ``obs_spec``); ``action_dim``."""
    with _local_policy(uri, tracking_uri) as p:
        return (
            policy_from_checkpoint(p, obs_dim, action_dim) if p.is_file() else load_policy_dir(p, obs_dim, action_dim)
        )


def policy_source(uri: str, tracking_uri: str | None = None) -> dict[str, Any]:
    """Where a policy URI comes from: ``{"uri"}`` plus the registered ``model``, ``version``,
    ``run_id``, ``source`` of a ``models:/`` URI, or the ``run_id`` of a ``runs:/`` one."""
    rec: dict[str, Any] = {"uri": str(uri)}
    if str(uri).startswith("models:/"):
        mv = model_version(str(uri), tracking_uri=tracking_uri)
        rec.update(model=mv.name, version=str(mv.version), run_id=mv.run_id, source=mv.source)
    elif str(uri).startswith(PREFIX):
        rec["pretrained"] = read_manifest()["policies"][str(uri)[len(PREFIX) :]]
    elif str(uri).startswith("runs:/"):
        rec["run_id"] = str(uri).removeprefix("runs:/").split("/", 1)[0]
    return rec


def load_policy_meta(uri: str | Path, tracking_uri: str | None = None) -> dict[str, Any]:
    """The ``meta`` saved with a policy (``env_steps``, ``validation``, …; ``{}`` for a checkpoint)."""
    with _local_policy(uri, tracking_uri) as p:
        return {} if p.is_file() else dict(read_policy_record(p).get("meta") or {})


@contextlib.contextmanager
def _local_policy(uri: str | Path, tracking_uri: str | None = None):
    """A local folder or checkpoint file for ``uri`` (an MLflow URI is downloaded into a temporary folder)."""
    if (s := str(uri)).startswith(PREFIX):
        yield pretrained_folder(s[len(PREFIX) :])
        return
    if (p := Path(s)).exists():
        yield p
        return
    if "://" not in s and not s.startswith(("models:/", "runs:/")):
        raise FileNotFoundError(f"{s}: no such policy folder or checkpoint file (and not a models:/ or runs:/ URI)")
    import mlflow

    u = check_store_exists(tracking_uri)
    with tempfile.TemporaryDirectory() as tmp:
        try:  # MLflow's own models:/ resolution would need a global registry URI
            source = model_version(s, _client(u)).source if s.startswith("models:/") else s
            local = Path(mlflow.artifacts.download_artifacts(artifact_uri=source, dst_path=tmp, tracking_uri=u))
        except Exception as e:  # a missing model / alias / run, an unknown scheme, an unreachable host: one line
            msg = str(e).splitlines()[0] if str(e) else ""
            raise FileNotFoundError(f"{s}: cannot fetch the policy from {u} ({type(e).__name__}: {msg})") from e
        yield local.parent if local.is_file() else local
