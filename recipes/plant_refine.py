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

``--resume`` keeps the finished rounds (``round<k>/round.json``), continues a round whose fine-tuning
was stopped (SIGTERM, a kill) from that fine-tuning's checkpoints with its own config, and starts the
fine-tuning of a round whose data is written; it continues the parent MLflow run (a copied run folder:
a new one tagged ``resumed_from_copy_of``). Only ``rounds``, ``num_workers``, ``finetune`` (rounds not
started yet), ``threads`` and ``tracking.*`` may change. Everything it reads is checked before anything
is written: a refused resume (one line, exit 2) changes nothing. The run folder records absolute paths
(``config.yaml``, ``summary.json``) or paths relative to itself (``round.json``), so it resumes from any
working directory, and after it was copied.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import dpc as dpc_recipe
import yaml
from configs.schema import RefineConfig  # types, ranges, defaults (configs/plant_refine.yaml: changes)

from torchrl_bldg.harness import load_config as _load_config
from torchrl_bldg.harness import refine_rounds as rr
from torchrl_bldg.harness import run_cli
from torchrl_bldg.tracking import load_policy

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


def dpc_config(cfg: RefineConfig, rdir: Path, policy_uri: str | None, step: str):
    """Round ``rdir``'s DPC config: a resumed fine-tuning keeps its own (``config.yaml``; its data must still be
    there), a new one warm-starts from ``policy_uri`` on the round's data with the ``finetune`` overrides."""
    if step == "resume":
        saved = yaml.safe_load((rdir / "dpc" / "config.yaml").read_text())
        dcfg = dpc_recipe.load_config(overrides=rr.tracking_overrides(cfg), saved=saved)
        if not (Path(dcfg.task.dataset or "") / "dataset.json").is_file():
            raise FileNotFoundError(
                f"{rdir / 'dpc'}: its fine-tuning data {dcfg.task.dataset} is gone (the run folder was moved?): "
                "resume it where it was"
            )
        return dcfg
    over = [f"seed={cfg.seed}", f"init_policy={policy_uri}", f"task.dataset={rdir / 'data'}"]
    over += [f"output_dir={rdir}", "run_name=dpc", *rr.tracking_overrides(cfg)]
    return dpc_recipe.load_config(overrides=[*over, *cfg.finetune])


def fine_tune(cfg: RefineConfig, rdir: Path, policy_uri: str, step: str, parent: str | None, progress: bool) -> dict:
    """Round ``rdir``'s DPC run in ``rdir/dpc`` (new, or resumed from its checkpoints); its summary."""
    dcfg = dpc_config(cfg, rdir, policy_uri, step)
    resume = step == "resume"
    return dpc_recipe.train(dcfg, run_dir=rdir / "dpc", resume=resume, parent_run_id=parent, progress=progress)


def run_rounds(cfg, out: Path, ds, done: list, first: int, step: str, tracker, progress: bool) -> dict:
    """Rounds ``first`` … ``cfg.rounds`` (``step``: how round ``first`` goes on, ``rr.next_step``); the summary."""
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.envs import default_rom
    from torchrl_bldg.generation.refine import read_round_days, refit_rom, write_round

    rounds = list(done)
    policy_uri = rounds[-1]["policy_out"] if rounds else cfg.init_policy
    last = Path(rounds[-1]["dataset"]) if rounds else None
    rom = ARXParams.load(last / "rom.json") if last else default_rom(ds)
    traces = read_round_days(last) if last else []  # all rounds' days so far: the fit data grows
    t = cfg.tracking
    for r in range(first, cfg.rounds + 1):
        rdir, data = out / f"round{r}", out / f"round{r}" / "data"
        if step == "plant":
            policy = load_policy(policy_uri, tracking_uri=t.tracking_uri, action_dim=6, obs_dim=None)  # its own obs
            results = plant_days(policy, cfg, ds, progress)
            traces += [res.raw for res in results]
            cost = sum(res.totals["cost"] for res in results) / len(results)
            prov = {"round": r, "policy": policy_uri, "policy_plant_cost_train_days": cost}
            rom = refit_rom(ds, traces, rom, prov, cfg.refit_max_iter)
            write_round(ds, rom, traces, data)
        else:  # the round's data is written: its ROM, its days and its policy's plant cost are there
            rom, traces = ARXParams.load(data / "rom.json"), read_round_days(data)
            cost = rom.meta["policy_plant_cost_train_days"]
        s = fine_tune(cfg, rdir, policy_uri, step, tracker.run_id, progress)
        if s.get("stopped") not in rr.FINISHED:  # stopped (SIGTERM, Ctrl-C): --resume continues this fine-tuning
            stop = {"stopped": s.get("stopped"), "exit_code": s.get("exit_code", 1), "stopped_in": f"round{r}/dpc"}
            return {"rounds": rounds, "final_policy": None, **stop}
        rec = rr.round_record(r, out, policy_uri, cost, rom, s)
        (rdir / "round.json").write_text(json.dumps(rec, indent=1, default=str))
        worst = max(rom.metrics["free_run_24h_rmse_K"])
        tracker.log_metrics({"plant/train_days_cost": cost, "rom/free_run_worst_K": worst}, step=r)
        rounds.append(rr.round_view(rec, out, policy_uri))
        policy_uri, step = rounds[-1]["policy_out"], "plant"
    return {"rounds": rounds, "final_policy": policy_uri, "stopped": "completed", "exit_code": 0}


def train(cfg: RefineConfig, run_dir=None, resume: bool = False, progress: bool = True) -> dict:
    """Run (or continue) the rounds; returns the summary (also ``<run>/summary.json``)."""
    from torchrl_bldg.data.dataset import BuildingDataset

    out = rr.run_folder(cfg, run_dir)
    ds = BuildingDataset.load(cfg.dataset) if cfg.dataset else BuildingDataset.default()
    done, first, step = rr.plan(cfg, out, resume, dpc_config)  # checks everything it reads; writes nothing
    if first is None and resume and (s := rr.already_finished(out, done)) is not None:
        return s
    tracker = rr.start_run(cfg, out, resume)  # the folder, its config.yaml, the parent MLflow run
    try:
        res = run_rounds(cfg, out, ds, done, first, step, tracker, progress) if first else {}
    except BaseException as e:
        tracker.finish("KILLED" if isinstance(e, KeyboardInterrupt) else "FAILED")
        raise
    return rr.finish_run(out, done, res, tracker)


def main(cfg: RefineConfig, args) -> dict:
    s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
    print(json.dumps({k: s.get(k) for k in ("run_dir", "final_policy", "stopped", "exit_code")}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
