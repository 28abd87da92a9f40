"""Closed-loop re-identification: refit the ROM on the policy's own days on the plant, fine-tune, repeat.

A controller built on the ROM exploits the ROM's errors on the EnergyPlus plant (PROBLEM.md §7).
Each round runs the current policy on the plant on July *training* days (with and without a DR
event; the August test days never enter a fit), adds those days to the ROM's fit data, refits
(``torchrl_bldg.generation.refine``), writes ``round<k>/data`` (the dataset and the new ``rom.json``
with its data's digests and the policy that produced them), fine-tunes the policy on the new ROM
with DPC (warm start, ``finetune`` overrides) and registers it (``bldg-dpc-refine``). MLflow: a
parent run with each round's fine-tuning as a child run.

    python recipes/plant_refine.py init_policy=models:/bldg-dpc@champion rounds=2
    python recipes/plant_refine.py --resume outputs/plant_refine/<run>   # finished rounds are kept
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

import yaml

sys.path.insert(0, str(Path(__file__).resolve().parent))
import dpc as dpc_recipe  # noqa: E402
from configs.schema import RefineConfig  # noqa: E402  (types and ranges; the values: configs/plant_refine.yaml)

from torchrl_bldg.recipe import ConfigError, as_dict, run_cli  # noqa: E402
from torchrl_bldg.recipe import load_config as _load_config  # noqa: E402
from torchrl_bldg.tracking import TrackingRun, load_policy  # noqa: E402

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "plant_refine.yaml"


def load_config(path: str | Path = DEFAULT_CONFIG, overrides=(), saved=None) -> RefineConfig:
    return _load_config(path, overrides, saved)


def plant_days(policy, cfg: RefineConfig, dataset, progress: bool) -> list:
    """The policy's closed loop on the plant on the configured July days (one result per case)."""
    from torchrl_bldg.data.dr import evaluation_cases
    from torchrl_bldg.evaluation.energyplus import PlantOptions
    from torchrl_bldg.evaluation.protocol import ControllerSpec, run_protocol

    cases = evaluation_cases(days=[tuple(d) for d in cfg.days], seed=cfg.dr_seed)
    spec = ControllerSpec("policy", "policy", policy=policy)
    opts = PlantOptions.for_dataset(dataset, cfg.lead_days)
    res = run_protocol(
        [spec], cases, ("energyplus",), {"dataset": dataset}, opts, n_workers=cfg.num_workers, progress=progress
    )
    return res.results


def train(cfg: RefineConfig, run_dir=None, resume: bool = False, progress: bool = True) -> dict:
    """Run (or continue) the rounds; returns the summary (also ``<run>/summary.json``)."""
    from torchrl_bldg.data.dataset import BuildingDataset
    from torchrl_bldg.envs import default_rom
    from torchrl_bldg.generation.refine import read_round_days, refit_rom, write_round

    cfg.run_name = cfg.run_name or (
        Path(run_dir).name if run_dir else time.strftime("plant_refine-%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
    )
    out = Path(run_dir or Path(cfg.output_dir) / cfg.run_name)
    if not resume and out.exists() and any(out.iterdir()):
        raise ConfigError(f"run folder {out} is not empty: resume it with --resume {out}, or choose another run_name")
    ds = BuildingDataset.load(cfg.dataset) if cfg.dataset else BuildingDataset.default()
    policy_uri, rom, t = cfg.init_policy, default_rom(ds), cfg.tracking
    load_policy(policy_uri, tracking_uri=t.tracking_uri, action_dim=6)  # a bad URI fails before anything is written
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(as_dict(cfg), sort_keys=False))
    tracker = TrackingRun(
        t.experiment, out / "tracking", cfg.run_name, t.tracking_uri, enabled=t.enabled, tags={"stage": "plant_refine"}
    )
    tracker.log_params(as_dict(cfg))
    rounds, traces = [], []
    for r in range(1, cfg.rounds + 1):
        rdir, data = out / f"round{r}", out / f"round{r}" / "data"
        done = json.loads((rdir / "round.json").read_text()) if (rdir / "round.json").is_file() else None
        if done is None:
            results = plant_days(load_policy(policy_uri, tracking_uri=t.tracking_uri, action_dim=6), cfg, ds, progress)
            traces += [res.raw for res in results]  # all rounds' days so far: the fit data grows
            cost = sum(res.totals["cost"] for res in results) / len(results)
            rom = refit_rom(
                ds,
                traces,
                rom,
                {"round": r, "policy": policy_uri, "policy_plant_cost_train_days": cost},
                cfg.refit_max_iter,
            )
            if not data.is_dir():
                write_round(ds, rom, traces, data)
            over = [
                f"seed={cfg.seed}",
                f"threads={cfg.threads}",
                f"init_policy={policy_uri}",
                f"task.dataset={data}",
                f"output_dir={rdir}",
                "run_name=dpc",
                f"tracking.enabled={str(t.enabled).lower()}",
                f"tracking.register_name={t.register_name}",
            ]
            over += [f"tracking.tracking_uri={t.tracking_uri}"] if t.tracking_uri else []
            s = dpc_recipe.train(
                dpc_recipe.load_config(overrides=[*over, *cfg.finetune]),
                run_dir=rdir / "dpc",
                parent_run_id=tracker.run_id,
                progress=progress,
            )
            if s.get("stopped") not in ("completed", "max_wall_time"):
                tracker.finish("KILLED")
                return {
                    "run_dir": str(out),
                    "rounds": rounds,
                    "stopped": s.get("stopped"),
                    "exit_code": s.get("exit_code", 1),
                }
            best = (
                f"runs:/{s['mlflow_run_id']}/policy_best"
                if s.get("tracking_online")
                else str(rdir / "dpc" / "policy_best")
            )
            done = {
                "round": r,
                "policy_in": policy_uri,
                "policy_out": best,
                "dataset": str(data),
                "plant_cost_train_days": cost,
                "rom_free_run_24h_rmse_K": rom.metrics["free_run_24h_rmse_K"],
                "dpc": {k: s.get(k) for k in ("run_dir", "best", "mlflow_run_id", "registered")},
            }
            (rdir / "round.json").write_text(json.dumps(done, indent=1, default=str))
            tracker.log_metrics(
                {"plant/train_days_cost": cost, "rom/free_run_worst_K": max(rom.metrics["free_run_24h_rmse_K"])}, step=r
            )
        else:  # a finished round: continue from its ROM, its data and its policy
            rom = type(rom).load(Path(done["dataset"]) / "rom.json")
            traces = read_round_days(Path(done["dataset"]))
        rounds.append(done)
        policy_uri = done["policy_out"]
    summary = {"run_dir": str(out), "rounds": rounds, "final_policy": policy_uri, "mlflow_run_id": tracker.run_id}
    summary |= {"stopped": "completed", "exit_code": 0}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    tracker.log_artifact(out / "summary.json")
    tracker.finish("FINISHED")
    return summary


def main(cfg: RefineConfig, args) -> dict:
    s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
    print(json.dumps({k: s.get(k) for k in ("run_dir", "final_policy", "stopped", "exit_code")}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
