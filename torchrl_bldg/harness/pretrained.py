"""The shipped pretrained policies (:mod:`torchrl_bldg.data.pretrained`) from the command line: list, register, refresh.

    python -m torchrl_bldg.harness.pretrained list       # names, what they were trained on, reference costs
    python -m torchrl_bldg.harness.pretrained register   # versions of bldg-dpc / bldg-ppo with alias @pretrained
    python -m torchrl_bldg.harness.pretrained refresh --name es-dpc --from outputs/two_stage/<run>/dpc/policy_best

``make pretrained`` retrains the default ES→DPC and ES→PPO and refreshes both.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import shutil
import tempfile
from pathlib import Path
from typing import Any

from ..data.dataset import DEFAULT_SITE, BuildingDataset, file_sha256
from ..data.pretrained import (
    MANIFEST,
    PREFIX,
    PRETRAINED,
    REFERENCE_DAY,
    REFERENCE_DR_SEED,
    pretrained_dir,
    pretrained_folder,
    read_manifest,
    training_digests,
)
from ..tracking.checkpoint import write_json
from ..tracking.registry import POLICY_CONFIG, load_policy_dir, read_policy_record


def reference_cost(policy, dataset: BuildingDataset | None = None) -> dict[str, float]:
    """Daily cost of ``policy`` on the reference test day on the ROM: ``{case label: cost}``."""
    from ..data.dr import evaluation_cases
    from ..evaluation.protocol import ControllerSpec, run_protocol

    cases = evaluation_cases(days=[REFERENCE_DAY], seed=REFERENCE_DR_SEED)
    spec = ControllerSpec("policy", "policy", policy=policy.eval())
    env = {"dataset": dataset} if dataset is not None else None
    res = run_protocol([spec], cases, ("rom",), env_kwargs=env, progress=False)
    return {r.spec.label: float(r.totals["cost"]) for r in res.results}


def _shown(path: Path) -> str:
    """``path`` relative to the project root when it lies inside it (the manifest names no machine)."""
    root = Path(__file__).resolve().parents[2]
    try:
        return str(path.resolve().relative_to(root))
    except ValueError:
        return str(path.resolve())


def refresh(name: str, source: str | Path, command: str = "", site: str = DEFAULT_SITE) -> dict[str, Any]:
    """Copy the policy folder ``source`` in as pretrained ``name`` and rewrite its manifest entry
    (digests, provenance, reference cost). The new folder replaces the old only once it is complete."""
    if name not in PRETRAINED:
        raise KeyError(f"{PREFIX}{name}: unknown pretrained policy (shipped: {', '.join(sorted(PRETRAINED))})")
    source = Path(source)
    policy = load_policy_dir(source, action_dim=6)  # verified (class whitelist, weights SHA-256, sizes)
    dataset = BuildingDataset.default(site)
    meta = dict(read_policy_record(source).get("meta") or {})
    root = pretrained_dir(site)
    root.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=root) as tmp:
        staged = Path(tmp) / name
        staged.mkdir()
        for f in ("policy.pt", POLICY_CONFIG):
            shutil.copy2(source / f, staged / f)
        entry = {
            "policy_json_sha256": file_sha256(staged / POLICY_CONFIG),
            "size_bytes": sum(p.stat().st_size for p in staged.iterdir()),
            "trained_on": training_digests(dataset),
            "trained_by": {"command": command, "source": _shown(source), "env_steps": meta.get("env_steps")},
            "created": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
            "reference": {
                "day": list(REFERENCE_DAY),
                "dr_seed": REFERENCE_DR_SEED,
                "plant": "rom",
                "cost": reference_cost(policy, dataset),
            },
        }
        if (root / name).exists():
            shutil.rmtree(root / name)
        staged.rename(root / name)
    manifest = read_manifest(site) or {"format": 1, "policies": {}}
    manifest["policies"][name] = entry
    write_json(root / MANIFEST, manifest)
    return entry


def register(tracking_uri: str | None = None, site: str = DEFAULT_SITE) -> dict[str, str]:
    """Register every shipped policy as a version of its model (``bldg-dpc`` / ``bldg-ppo``) with alias
    ``pretrained`` (the champion alias is left alone); returns ``{name: "models:/<model>@pretrained"}``."""
    from ..tracking.registry import register_policy
    from ..tracking.run import TrackingRun

    out = {}
    for name, entry in sorted(read_manifest(site).get("policies", {}).items()):
        folder, model = pretrained_folder(name, site=site), PRETRAINED[name]
        with tempfile.TemporaryDirectory() as tmp:
            tracker = TrackingRun("bldg-pretrained", Path(tmp) / "tracking", f"pretrained-{name}", tracking_uri)
            tracker.log_params({"pretrained": name, **entry["trained_on"]})
            tracker.log_artifact(folder, "policy")
            tracker.finish("FINISHED")
            if not tracker.online:
                raise RuntimeError(f"cannot register {PREFIX}{name}: MLflow store offline ({tracker.offline_reason})")
            tags = {"source": f"{PREFIX}{name}", "policy_json_sha256": entry["policy_json_sha256"]}
            register_policy(tracker.run_id, model, "pretrained", "policy", tracking_uri, tags=tags)
        out[name] = f"models:/{model}@pretrained"
    if not out:
        raise FileNotFoundError(f"no pretrained policies in {pretrained_dir(site)} (`make pretrained`)")
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m torchrl_bldg.harness.pretrained", description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    sub.add_parser("list", help="the shipped policies, what they were trained on, their reference cost")
    r = sub.add_parser("register", help="register them in the MLflow registry (alias @pretrained)")
    r.add_argument("--tracking-uri", default=None, help="default: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db")
    f = sub.add_parser("refresh", help="package a trained policy folder as a shipped one (make pretrained)")
    f.add_argument("--name", required=True, choices=sorted(PRETRAINED))
    f.add_argument("--from", dest="source", required=True, help="a policy folder (e.g. <run>/dpc/policy_best)")
    f.add_argument("--command", default="", help="the command that trained it (recorded)")
    a = ap.parse_args(argv)
    if a.cmd == "list":
        for name, e in sorted(read_manifest().get("policies", {}).items()):
            pretrained_folder(name)
            cost = ", ".join(f"{k} {v:.3f}" for k, v in e["reference"]["cost"].items())
            print(f"{PREFIX}{name}  {e['size_bytes']} B  trained {e['created']}  cost on ROM: {cost}")
    elif a.cmd == "register":
        for name, uri in register(a.tracking_uri).items():
            print(f"{PREFIX}{name} -> {uri}")
    else:
        e = refresh(a.name, a.source, a.command)
        print(json.dumps({"name": a.name, **e}))
    return 0


if __name__ == "__main__":
    from ..cli import run_main

    raise SystemExit(run_main(main))
