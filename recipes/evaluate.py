"""The paper's evaluation (SPEC §7, paper §V): any mix of policies and classical controllers
on identical test cases, on the ROM and/or the EnergyPlus plant.

Usage (from the repository root)::

    python recipes/evaluate.py                                   # default config (ROM plant)
    python recipes/evaluate.py "controllers=[models:/bldg-es@champion, mpc-rom, mpc-lin, rule-based, oracle]" plant=both
    python recipes/evaluate.py 'controllers=["RL-PPO=models:/bldg-ppo@champion",rule-based]' plant=energyplus
    python recipes/evaluate.py backend.name=ray backend.num_workers=2          # local Ray cluster
    python recipes/evaluate.py "cases.days=[[8,2]]" "controllers=[rule-based]"  # one day, quick look

Controller entries: ``rule-based``, ``mpc-rom``, ``mpc-lin`` (h = ``mpc.horizon``),
``oracle`` (shrinking horizon to midnight), a policy URI (``models:/<name>@<alias>``,
``models:/<name>/<version>``, ``runs:/<id>/policy``, a policy folder, an ES checkpoint),
or ``NAME=<entry>`` (quoted inside the list) to set the table name. Policies of ``bldg-es`` / ``bldg-ppo`` /
``bldg-dpc`` are named ``RL-ES`` / ``RL-PPO`` / ``RL-DPC``.

Writes ``<output_dir>/<run_name>/`` (layout: :mod:`torchrl_bldg.evaluation.outputs`):
``table_iii.{csv,md}``, ``kpis.{csv,md}``, ``episodes.csv``, ``traces.csv.gz``,
``trace_units.json``, ``cases.json``, ``results.json``, ``config.yaml``, ``controllers.json``
(source, registered version and run of every policy) and an MLflow evaluation run
(experiment ``tracking.experiment``) with the Table III numbers and KPIs as metrics, the
files as artifacts and the evaluated model URIs / versions as params.
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import yaml

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_CONFIG = ROOT / "recipes" / "configs" / "evaluate.yaml"
PLANT_CHOICES = {"rom": ("rom",), "energyplus": ("energyplus",), "both": ("rom", "energyplus")}


def parse_controller_entry(entry: str) -> tuple[str | None, str]:
    """``"NAME=source"`` → ``(NAME, source)``; ``"source"`` → ``(None, source)``."""
    s = str(entry).strip()
    head, sep, tail = s.partition("=")
    if sep and ":" not in head and "/" not in head:
        return head.strip(), tail.strip()
    return None, s


def policy_record(source: str, tracking_uri: str | None) -> dict[str, Any]:
    """Registered version / run of a ``models:/`` URI (for the params), else just the source."""
    rec: dict[str, Any] = {"uri": source}
    if not source.startswith("models:/"):
        if source.startswith("runs:/"):
            rec["run_id"] = source[len("runs:/") :].split("/", 1)[0]
        return rec
    from torchrl_bldg.tracking.registry import model_version

    mv = model_version(source, tracking_uri=tracking_uri)
    rec.update({"model": mv.name, "version": str(mv.version), "run_id": mv.run_id, "source": mv.source})
    return rec


def build_controllers(cfg: dict[str, Any]) -> tuple[list, dict[str, dict[str, Any]]]:
    """Config → ``ControllerSpec`` list and the records of where each came from."""
    from torchrl_bldg.evaluation.protocol import STANDARD_CONTROLLERS, ControllerSpec, policy_name, standard_controller
    from torchrl_bldg.tracking import load_policy

    entries = cfg["controllers"]
    if isinstance(entries, str):
        entries = [entries]
    if not entries:
        raise ValueError("config key 'controllers' is empty")
    mcfg = dict(cfg.get("mpc") or {})
    mpc_options = {k: v for k, v in mcfg.items() if v is not None}
    turi = cfg["tracking"].get("tracking_uri")
    specs, records = [], {}
    for entry in entries:
        name, source = parse_controller_entry(entry)
        if source.lower() in STANDARD_CONTROLLERS:
            spec = standard_controller(source, mpc_options, name)
            records[spec.name] = {"kind": spec.kind, "source": source, "options": spec.options}
        else:
            try:
                policy = load_policy(source, tracking_uri=turi)
            except Exception as e:
                raise ValueError(f"controllers: cannot load policy {source!r} ({type(e).__name__}: {e})") from e
            policy.eval()
            spec = ControllerSpec(name or policy_name(source), "policy", policy=policy, source=source)
            records[spec.name] = {"kind": "policy", **policy_record(source, turi)}
        specs.append(spec)
    return specs, records


def validate(cfg: dict[str, Any]) -> None:
    """Value checks before anything is written (``run_cli`` runs them for every job)."""
    from torchrl_bldg.tracking import ConfigError

    if cfg["plant"] not in PLANT_CHOICES:
        raise ConfigError(f"plant={cfg['plant']!r}: must be one of {sorted(PLANT_CHOICES)}")
    if cfg["backend"]["name"] not in ("local", "ray"):
        raise ConfigError(f"backend.name={cfg['backend']['name']!r}: must be 'local' or 'ray'")
    days = cfg["cases"]["days"]
    if not days or not all(isinstance(d, (list, tuple)) and len(d) == 2 for d in days):
        raise ConfigError(f"cases.days={days!r}: must be a non-empty list of [month, day] pairs")
    if int(cfg["energyplus"]["lead_days"]) < 1:
        raise ConfigError(f"energyplus.lead_days={cfg['energyplus']['lead_days']}: must be >= 1")
    if not cfg["controllers"]:
        raise ConfigError("controllers=[]: name at least one controller or policy")


def evaluate(cfg: dict[str, Any], progress: bool = True) -> dict[str, Any]:
    """Run the evaluation described by a resolved config; returns ``results.json``'s content."""
    import torch

    from torchrl_bldg.data.dr import evaluation_cases
    from torchrl_bldg.evaluation.energyplus import PlantOptions
    from torchrl_bldg.evaluation.outputs import write_outputs, write_results_json
    from torchrl_bldg.evaluation.protocol import run_protocol
    from torchrl_bldg.tracking import TrackingRun

    validate(cfg)
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    run_name = cfg.get("run_name") or "eval-" + _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path(cfg["output_dir"]) / run_name
    out.mkdir(parents=True, exist_ok=True)
    cfg = {**cfg, "run_name": run_name}
    (out / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    specs, records = build_controllers(cfg)
    (out / "controllers.json").write_text(json.dumps(records, indent=1, default=str))
    cases = evaluation_cases(days=[tuple(int(x) for x in d) for d in cfg["cases"]["days"]], seed=int(cfg["cases"]["dr_seed"]))
    env_kwargs = None
    if cfg["env"].get("dataset"):
        from torchrl_bldg.data.dataset import BuildingDataset

        env_kwargs = {"dataset": BuildingDataset.load(cfg["env"]["dataset"])}
    ecfg = cfg["energyplus"]
    plant_options = PlantOptions(lead_days=int(ecfg["lead_days"]), epw=ecfg.get("epw"))
    b = cfg["backend"]
    tcfg = cfg["tracking"]
    tracker = TrackingRun(tcfg["experiment"], out / "tracking", run_name=run_name, uri=tcfg.get("tracking_uri"), enabled=bool(tcfg["enabled"]), tags={"stage": "evaluate"})
    params = {k: v for k, v in cfg.items() if k != "controllers"}
    params["controllers"] = list(records)
    for name, rec in records.items():
        params[f"controller.{name}"] = {k: v for k, v in rec.items() if k != "options"} | ({"options": rec["options"]} if rec.get("options") else {})
    tracker.log_params(params)
    t0 = time.perf_counter()
    status = "FAILED"
    try:
        result = run_protocol(
            specs,
            cases,
            plants=PLANT_CHOICES[cfg["plant"]],
            env_kwargs=env_kwargs,
            plant_options=plant_options,
            backend=b["name"],
            n_workers=b.get("num_workers"),
            address=b.get("address"),
            progress=progress,
        )
        wall = time.perf_counter() - t0
        runs = {"evaluate": tracker.run_id, **{n: r["run_id"] for n, r in records.items() if r.get("run_id")}}
        paths = write_outputs(result, out, runs=runs)
        t3, kt = result.table_iii(), result.kpi_table()
        metrics: dict[str, float] = {"wall_time_s": wall}
        for _, r in t3.iterrows():
            metrics[f"{r['plant']}/{r['controller']}/cost_non_dr"] = float(r["non_dr"])
            metrics[f"{r['plant']}/{r['controller']}/cost_dr"] = float(r["dr"])
        for _, r in kt.iterrows():
            for k in ("occupied_discomfort_Kh", "energy", "peak_power", "dr_energy_above_limit_kwh", "dr_max_exceedance_kw", "decision_time_mean_s"):
                metrics[f"{r['plant']}/{r['controller']}/{r['day_type']}/{k}"] = float(r[k])
        tracker.log_metrics({k.replace("@", "_"): v for k, v in metrics.items() if v == v}, step=0)
        for key, p in paths.items():
            tracker.log_artifact(p)
        for extra in ("config.yaml", "controllers.json"):
            tracker.log_artifact(out / extra)
        results = json.loads((out / "results.json").read_text())
        results["runs"] = runs
        results["wall_time_s"] = wall
        write_results_json(out / "results.json", results)
        tracker.log_artifact(out / "results.json")
        status = "FINISHED"
    finally:
        tracker.finish(status)
    print(f"Table III (mean daily cost) — {out}")
    print((out / "table_iii.md").read_text())
    print(json.dumps({"run_dir": str(out), "mlflow_run_id": tracker.run_id, "wall_time_s": round(wall, 2), **{k: v for k, v in results.items() if k in ("rom", "energyplus")}}))
    return results


def main(cfg: dict[str, Any], args=None) -> dict[str, Any]:
    """``run_cli`` entry: one evaluation per (sweep) job; returns its summary."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    results = evaluate(cfg, progress=bool(getattr(args, "progress", True)))
    return {"exit_code": 0, **results}


if __name__ == "__main__":
    from torchrl_bldg.tracking import run_cli

    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__, validate))
