"""The paper's evaluation (PROBLEM.md §7, paper §V): any mix of policies and classical controllers
on identical test cases, on the ROM and/or the EnergyPlus plant.

Usage (from the repository root)::

    python recipes/evaluate.py                                   # default config (ROM plant)
    python recipes/evaluate.py "controllers=[models:/bldg-es@champion, mpc-rom, mpc-lin, rule-based, oracle]" plant=both
    python recipes/evaluate.py 'controllers=["RL-PPO=models:/bldg-ppo@champion",rule-based]' plant=energyplus
    python recipes/evaluate.py backend.name=ray backend.num_workers=2          # local Ray cluster
    python recipes/evaluate.py "cases.days=[[8,2]]" "controllers=[rule-based]"  # one day, quick look

Controller entries: ``rule-based``, ``mpc-rom``, ``mpc-lin`` (h = ``mpc.horizon``), ``mpc-rom-of``
(offset-free), ``oracle`` (shrinking horizon to midnight), each MPC also as ``<key>-persistence`` /
``<key>-noisy`` (its forecast mode), a policy URI (``models:/<name>@<alias>``, ``models:/<name>/<v>``,
``runs:/<id>/policy``, a policy folder, a checkpoint), or ``NAME=<entry>`` (quoted in the list) to
set the table name. Every entry, the days and the plant's weather file are checked before anything
is written. The plant runs the dataset's own weather file and zone multiplier (``dataset.json``).

Writes ``<output_dir>/<run_name>/`` (layout: :mod:`torchrl_bldg.evaluation.outputs`) and an MLflow
evaluation run with the Table III numbers and KPIs as metrics and the files as artifacts. An existing
non-empty run folder is refused; ``force=true`` replaces it only when it is an evaluation folder
holding nothing but what an evaluation writes (any other folder is refused, naming what is in it).

``--resume RUN_DIR``: an evaluation keeps no partial results (its cases are not checkpointed), so a
finished one (``results.json`` with its wall time) is left as it is ("already finished", exit 0) and
one cut before its results runs again from the start in RUN_DIR, with its saved config; overrides
may change only ``backend.*``, ``tracking.*``, ``threads`` and ``force``.
"""

from __future__ import annotations

import datetime as _dt
import functools
import json
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import yaml
from configs.schema import (
    PLANT_CHOICES,
    EvaluateConfig,
)  # types, ranges, defaults (configs/evaluate.yaml: changes)

from torchrl_bldg.harness import ConfigError, as_dict, run_cli
from torchrl_bldg.harness import load_config as _load_config
from torchrl_bldg.harness.evaluation_run import check_pretrained, check_run_folder, obs_record, resume
from torchrl_bldg.tracking import TrackingRun, load_policy
from torchrl_bldg.tracking.registry import policy_source

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "evaluate.yaml"


def load_config(path: str | Path = DEFAULT_CONFIG, overrides=(), saved=None) -> EvaluateConfig:
    return _load_config(path, overrides, saved)


def load_policy_record(source: str, tracking_uri: str | None):
    """``(policy, record)``: the policy (its action size checked; it is evaluated in an env of its own
    observation spec, ``policy.obs_spec``) and where it comes from."""
    policy = load_policy(source, tracking_uri=tracking_uri, obs_dim=None, action_dim=6)
    return policy, {**policy_source(source, tracking_uri), **obs_record(policy)}


def evaluate(cfg: EvaluateConfig, progress: bool = True, resumed: bool = False) -> dict[str, Any]:
    """Run the evaluation a checked config describes; returns ``results.json``'s content.
    ``resumed``: its run folder holds a cut evaluation (:func:`resume`), replaced as with ``force``."""
    import torch

    from torchrl_bldg.data.dataset import BuildingDataset
    from torchrl_bldg.data.dr import evaluation_cases
    from torchrl_bldg.envs import DEFAULT_OBS, BuildingSim
    from torchrl_bldg.evaluation.energyplus import PlantOptions
    from torchrl_bldg.evaluation.outputs import mark_folder, write_outputs, write_results_json
    from torchrl_bldg.evaluation.protocol import build_controllers, plan_with_rom, run_protocol

    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    # ------------------------------------------------------------ every input, before anything is written
    load = functools.partial(load_policy_record, tracking_uri=cfg.tracking.tracking_uri)
    mpc = {k: v for k, v in as_dict(cfg.mpc).items() if v is not None}
    rom_file = mpc.pop("rom", None)
    specs, records = build_controllers(cfg.controllers, mpc, load)
    cases = evaluation_cases(days=[tuple(d) for d in cfg.cases.days], seed=cfg.cases.dr_seed)
    dataset = BuildingDataset.load(cfg.env.dataset) if cfg.env.dataset else BuildingDataset.default()
    if rom_file:
        try:
            plan_with_rom(specs, records, rom_file, dataset)
        except (OSError, ValueError) as e:
            raise ConfigError(f"mpc.rom={rom_file}: {e}") from None
    check_pretrained(records, dataset)  # pretrained policies: trained on this building and ROM?
    for obs in {DEFAULT_OBS} | {s.obs_spec for s in specs if s.kind == "policy"}:  # the days exist (for each obs)
        try:
            BuildingSim(len(cases), mode="eval", cases=cases, dataset=dataset, obs=obs)
        except ValueError as e:  # a forecast's rows after a day, a zone history over the ROM's lags
            if obs.is_default:  # the days themselves: every controller needs them
                raise ConfigError(str(e)) from None
            who = [s.name for s in specs if s.kind == "policy" and s.obs_spec == obs]
            raise ConfigError(f"{', '.join(who)} (observation {obs.describe()}): {e}") from None
    plants, e = PLANT_CHOICES[cfg.plant], cfg.energyplus
    plant = (
        PlantOptions.for_dataset(dataset, e.lead_days, e.epw) if "energyplus" in plants else PlantOptions(e.lead_days)
    )
    cfg.run_name = cfg.run_name or "eval-" + _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
    out = Path(cfg.output_dir) / cfg.run_name
    check_run_folder(out, cfg.force or resumed)
    # ------------------------------------------------------------ the run
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    mark_folder(out, "recipes/evaluate.py")
    (out / "config.yaml").write_text(yaml.safe_dump(as_dict(cfg), sort_keys=False))
    (out / "controllers.json").write_text(json.dumps(records, indent=1, default=str))
    t, b = cfg.tracking, cfg.backend
    tracker = TrackingRun(
        t.experiment, out / "tracking", cfg.run_name, t.tracking_uri, enabled=t.enabled, tags={"stage": "evaluate"}
    )
    params = {k: v for k, v in as_dict(cfg).items() if k != "controllers"}
    tracker.log_params({**params, "controllers": list(records), **{f"controller.{n}": r for n, r in records.items()}})
    t0, status = time.perf_counter(), "FAILED"
    try:
        backend = {"backend": b.name, "n_workers": b.num_workers, "address": b.address, "progress": progress}
        result = run_protocol(specs, cases, plants, env_kwargs={"dataset": dataset}, plant_options=plant, **backend)
        wall = time.perf_counter() - t0
        runs = {"evaluate": tracker.run_id, **{n: r["run_id"] for n, r in records.items() if r.get("run_id")}}
        paths = write_outputs(result, out, runs=runs)
        tracker.log_metrics({**result.metrics(), "wall_time_s": wall}, step=0)
        results = {**json.loads((out / "results.json").read_text()), "runs": runs, "wall_time_s": wall}
        write_results_json(out / "results.json", results)
        for p in (*paths.values(), out / "config.yaml", out / "controllers.json", out / "results.json"):
            tracker.log_artifact(p)
        status = "FINISHED"
    finally:
        tracker.finish(status)
    print(f"Table III (mean daily cost) — {out}\n" + (out / "table_iii.md").read_text())
    tables = {k: v for k, v in results.items() if k in ("rom", "energyplus")}
    print(json.dumps({"run_dir": str(out), "mlflow_run_id": tracker.run_id, "wall_time_s": round(wall, 2), **tables}))
    return results


def main(cfg: EvaluateConfig, args=None) -> dict[str, Any]:
    """``run_cli`` entry: one evaluation per (sweep) job; returns its summary."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    folder = getattr(args, "resume", None)
    done = resume(cfg, Path(folder)) if folder is not None else None
    if done is not None:
        return {"exit_code": 0, **done}
    return {"exit_code": 0, **evaluate(cfg, progress=bool(getattr(args, "progress", True)), resumed=folder is not None)}


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
