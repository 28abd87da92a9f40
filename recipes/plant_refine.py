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
import os
import sys
import time
from pathlib import Path
from typing import Any

import dpc as dpc_recipe
import yaml
from configs.schema import RefineConfig  # types, ranges, defaults (configs/plant_refine.yaml: changes)

from torchrl_bldg.harness import ConfigError, as_dict, run_cli
from torchrl_bldg.harness import load_config as _load_config
from torchrl_bldg.tracking import TrackingRun, latest_valid_checkpoint, list_checkpoints, load_policy
from torchrl_bldg.tracking.run import flatten_dict, previous_run_id

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "plant_refine.yaml"
#: config keys a resumed refine may change (prefixes); the others fix the finished rounds' plant days and fits
MUTABLE_ON_RESUME = ("rounds", "num_workers", "finetune", "threads", "run_name", "output_dir", "tracking.")
#: a round's data folder once written, in the order of writing (dataset.json last of the dataset's files)
DATA_FILES = ("dataset.json", "rom.json", "closed_loop.csv.gz")
FINISHED = ("completed", "max_wall_time")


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


# ============================================================================ paths the run folder records
def absolute(source: str | None) -> str | None:
    """A policy or dataset given as an existing local path, made absolute (the run folder's records hold from
    any working directory); a URI, null or a missing path (refused when it is loaded) as it is."""
    return os.path.abspath(source) if source and Path(source).exists() else source


def is_uri(source: str) -> bool:
    """``runs:/…``, ``models:/…`` or ``scheme://…``: not a local path."""
    return source.startswith(("runs:/", "models:/")) or "://" in source


def relative(source: str, out: Path) -> str:
    """``source`` relative to the run folder ``out`` when it lies inside it (``round.json`` survives a copy)."""
    p = Path(source)
    return str(p.relative_to(out)) if not is_uri(source) and p.is_absolute() and p.is_relative_to(out) else source


def round_view(rec: dict[str, Any], out: Path, policy_in: str | None) -> dict[str, Any]:
    """A ``round.json`` record with its folder's paths resolved in the run folder ``out`` (from the layout
    ``round<k>/{data,dpc}``, so a record of any version reads the same): what the summary lists."""
    rdir = out / f"round{rec['round']}"
    best = rec["policy_out"] if is_uri(str(rec["policy_out"])) else str(rdir / "dpc" / "policy_best")
    dpc = {**(rec.get("dpc") or {}), "run_dir": str(rdir / "dpc")}
    return {**rec, "policy_in": policy_in, "policy_out": best, "dataset": str(rdir / "data"), "dpc": dpc}


# ============================================================================ checks before anything is written
def check_frozen(cfg: RefineConfig, out: Path) -> None:
    """``--resume``: only :data:`MUTABLE_ON_RESUME` keys may differ from the run's ``config.yaml``
    (local paths compared absolute). Raises :class:`ConfigError` naming the key."""
    if not (out / "config.yaml").is_file():
        raise ConfigError(f"--resume {out}: no config.yaml there (not a run folder of a recipe?)")
    saved = yaml.safe_load((out / "config.yaml").read_text()) or {}
    old = flatten_dict({**saved, **{k: absolute(saved.get(k)) for k in ("init_policy", "dataset")}})
    new = flatten_dict(as_dict(cfg))
    for key in sorted(set(old) | set(new)):
        if old.get(key) != new.get(key) and not key.startswith(MUTABLE_ON_RESUME):
            raise ConfigError(
                f"--resume: {key} cannot change in a resumed run (was {old.get(key)!r}, now {new.get(key)!r}): "
                "it fixes the finished rounds' plant days and fits; start a new run"
            )


def check_data(data: Path, why: str) -> None:
    """A round's data folder holds every file it is written with, else a one-line error naming the first
    missing one, then ``why`` (what it means, what to do)."""
    if missing := [f for f in DATA_FILES if not (data / f).is_file()]:
        raise FileNotFoundError(f"{data}: no {missing[0]} ({why})")


def finished_round(out: Path, r: int, policy_in: str | None) -> dict[str, Any]:
    """Round ``r``'s ``round.json`` (resolved, :func:`round_view`) after checking what a resume reads of it."""
    rdir = out / f"round{r}"
    try:
        rec = json.loads((rdir / "round.json").read_text())
    except ValueError as e:
        raise ValueError(f"{rdir / 'round.json'}: not valid JSON ({e})") from None
    check_data(rdir / "data", f"round {r} finished on it; the later rounds continue from it")
    view = round_view(rec, out, policy_in)
    if not is_uri(view["policy_out"]) and not Path(view["policy_out"]).is_dir():
        raise FileNotFoundError(f"{view['policy_out']}: no such policy folder (round {r}'s fine-tuned policy)")
    return view


def next_step(rdir: Path, r: int) -> str:
    """How round ``r`` (no ``round.json`` yet) goes on: ``plant`` (its plant days first), ``finetune`` (its data
    is written: start the fine-tuning) or ``resume`` (continue the fine-tuning from its checkpoints)."""
    data, dpc = rdir / "data", rdir / "dpc"
    written = data.is_dir() and any(data.iterdir())
    if written:
        check_data(data, f"round {r} was cut while writing it: remove {data} to run round {r} again")
    if list_checkpoints(dpc / "checkpoints"):
        if not written:
            raise FileNotFoundError(
                f"{data}: no such folder, yet {dpc} fine-tuned on it: remove {dpc} to redo round {r}"
            )
        if latest_valid_checkpoint(dpc / "checkpoints")[1] is None or not (dpc / "config.yaml").is_file():
            raise FileNotFoundError(
                f"{dpc}: no config.yaml, or no checkpoint that verifies: remove {dpc} to redo its fine-tuning"
            )
        return "resume"
    if dpc.is_dir() and any(dpc.iterdir()):
        raise ConfigError(
            f"{dpc}: round {r}'s fine-tuning was cut before its first checkpoint: remove {dpc} to redo it"
        )
    return "finetune" if written else "plant"


def tracking_overrides(cfg: RefineConfig) -> list[str]:
    """The DPC overrides a round takes from the refine's own config (threads, tracking)."""
    t, null = cfg.tracking, lambda v: "null" if v is None else v
    over = [f"threads={null(cfg.threads)}", f"tracking.enabled={str(t.enabled).lower()}"]
    over += [f"tracking.register_name={null(t.register_name)}"]
    return over + ([f"tracking.tracking_uri={t.tracking_uri}"] if t.tracking_uri else [])


def dpc_config(cfg: RefineConfig, rdir: Path, policy_uri: str | None, step: str):
    """Round ``rdir``'s DPC config: a resumed fine-tuning keeps its own (``config.yaml``; its data must still be
    there), a new one warm-starts from ``policy_uri`` on the round's data with the ``finetune`` overrides."""
    if step == "resume":
        saved = yaml.safe_load((rdir / "dpc" / "config.yaml").read_text())
        dcfg = dpc_recipe.load_config(overrides=tracking_overrides(cfg), saved=saved)
        if not (Path(dcfg.task.dataset or "") / "dataset.json").is_file():
            raise FileNotFoundError(
                f"{rdir / 'dpc'}: its fine-tuning data {dcfg.task.dataset} is gone (the run folder was moved?): "
                "resume it where it was"
            )
        return dcfg
    over = [f"seed={cfg.seed}", f"init_policy={policy_uri}", f"task.dataset={rdir / 'data'}"]
    over += [f"output_dir={rdir}", "run_name=dpc", *tracking_overrides(cfg)]
    return dpc_recipe.load_config(overrides=[*over, *cfg.finetune])


def plan(cfg: RefineConfig, out: Path, resume: bool) -> tuple[list[dict[str, Any]], int | None, str | None]:
    """``(finished rounds, next round, how it goes on)`` (``None, None``: every round finished), after checking
    everything the run will read: the frozen keys, the finished rounds' files, the next round's folder, its DPC
    config and the policy it starts from. Writes nothing."""
    if not resume and out.exists() and any(out.iterdir()):
        raise ConfigError(f"run folder {out} is not empty: resume it with --resume {out}, or choose another run_name")
    if resume:
        check_frozen(cfg, out)
    done: list[dict[str, Any]] = []
    for r in range(1, cfg.rounds + 1):
        policy = done[-1]["policy_out"] if done else cfg.init_policy
        rdir = out / f"round{r}"
        if (rdir / "round.json").is_file():
            done.append(finished_round(out, r, policy))
            continue
        step = next_step(rdir, r)
        dpc_config(cfg, rdir, policy, step)  # a bad finetune key, or a resumed round's data gone
        if step != "resume":  # the plant days or the fine-tuning start from it: a bad URI fails now
            load_policy(policy, tracking_uri=cfg.tracking.tracking_uri, action_dim=6)
        return done, r, step
    return done, None, None


# ============================================================================ the rounds
def fine_tune(cfg: RefineConfig, rdir: Path, policy_uri: str, step: str, parent: str | None, progress: bool) -> dict:
    """Round ``rdir``'s DPC run in ``rdir/dpc`` (new, or resumed from its checkpoints); its summary."""
    dcfg = dpc_config(cfg, rdir, policy_uri, step)
    resume = step == "resume"
    return dpc_recipe.train(dcfg, run_dir=rdir / "dpc", resume=resume, parent_run_id=parent, progress=progress)


def round_record(r: int, out: Path, policy_uri: str, cost: float, rom, s: dict) -> dict[str, Any]:
    """``round.json`` of round ``r``: its policy in and out, cost on the plant's training days (mean daily
    cost), the ROM's 24-h free-run RMSE per zone (K) and the DPC run; paths relative to the run folder."""
    rd = f"round{r}"
    best = f"runs:/{s['mlflow_run_id']}/policy_best" if s.get("tracking_online") else f"{rd}/dpc/policy_best"
    return {
        "round": r,
        "policy_in": relative(policy_uri, out),
        "policy_out": best,
        "dataset": f"{rd}/data",
        "plant_cost_train_days": cost,
        "rom_free_run_24h_rmse_K": rom.metrics["free_run_24h_rmse_K"],
        "dpc": {"run_dir": f"{rd}/dpc", **{k: s.get(k) for k in ("best", "mlflow_run_id", "registered")}},
    }


def run_rounds(cfg, out: Path, ds, done: list, first: int, step: str, tracker, progress: bool) -> dict[str, Any]:
    """Rounds ``first`` … ``cfg.rounds`` (``step``: how round ``first`` goes on, :func:`next_step`); the summary."""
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
            results = plant_days(load_policy(policy_uri, tracking_uri=t.tracking_uri, action_dim=6), cfg, ds, progress)
            traces += [res.raw for res in results]
            cost = sum(res.totals["cost"] for res in results) / len(results)
            prov = {"round": r, "policy": policy_uri, "policy_plant_cost_train_days": cost}
            rom = refit_rom(ds, traces, rom, prov, cfg.refit_max_iter)
            write_round(ds, rom, traces, data)
        else:  # the round's data is written: its ROM, its days and its policy's plant cost are there
            rom, traces = ARXParams.load(data / "rom.json"), read_round_days(data)
            cost = rom.meta["policy_plant_cost_train_days"]
        s = fine_tune(cfg, rdir, policy_uri, step, tracker.run_id, progress)
        if s.get("stopped") not in FINISHED:  # stopped (SIGTERM, Ctrl-C): --resume continues this fine-tuning
            stop = {"stopped": s.get("stopped"), "exit_code": s.get("exit_code", 1), "stopped_in": f"round{r}/dpc"}
            return {"rounds": rounds, "final_policy": None, **stop}
        rec = round_record(r, out, policy_uri, cost, rom, s)
        (rdir / "round.json").write_text(json.dumps(rec, indent=1, default=str))
        worst = max(rom.metrics["free_run_24h_rmse_K"])
        tracker.log_metrics({"plant/train_days_cost": cost, "rom/free_run_worst_K": worst}, step=r)
        rounds.append(round_view(rec, out, policy_uri))
        policy_uri, step = rounds[-1]["policy_out"], "plant"
    return {"rounds": rounds, "final_policy": policy_uri, "stopped": "completed", "exit_code": 0}


def already_finished(out: Path, done: list) -> dict[str, Any] | None:
    """The summary of a resumed run whose rounds all finished before (a larger ``rounds=`` continues it)."""
    p = out / "summary.json"
    old = json.loads(p.read_text()) if p.is_file() else {}
    if old.get("stopped") != "completed" or len(old.get("rounds") or ()) < len(done):
        return None
    n = f"{len(done)} round" + "s" * (len(done) != 1)
    print(f"{out}: the run already finished ({n}); nothing to do (give more rounds= to continue it)")
    here = {"run_dir": str(out), "rounds": done, "final_policy": done[-1]["policy_out"] if done else None}
    return {**old, **here, "already_finished": True, "exit_code": 0}


def train(cfg: RefineConfig, run_dir=None, resume: bool = False, progress: bool = True) -> dict:
    """Run (or continue) the rounds; returns the summary (also ``<run>/summary.json``)."""
    from torchrl_bldg.data.dataset import BuildingDataset

    cfg.run_name = cfg.run_name or (
        Path(run_dir).name if run_dir else time.strftime("plant_refine-%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
    )
    out = Path(os.path.abspath(run_dir or Path(cfg.output_dir) / cfg.run_name))
    cfg.init_policy, cfg.dataset = absolute(cfg.init_policy), absolute(cfg.dataset)
    ds = BuildingDataset.load(cfg.dataset) if cfg.dataset else BuildingDataset.default()
    done, first, step = plan(cfg, out, resume)
    if first is None and resume and (s := already_finished(out, done)) is not None:
        return s
    out.mkdir(parents=True, exist_ok=True)
    (out / "config.yaml").write_text(yaml.safe_dump(as_dict(cfg), sort_keys=False))
    t = cfg.tracking
    prev = previous_run_id(out / "tracking", t.tracking_uri) if resume else None
    tags = {"stage": "plant_refine", "run_dir": str(out)}
    tracker = TrackingRun(
        t.experiment, out / "tracking", cfg.run_name, t.tracking_uri, prev, enabled=t.enabled, tags=tags
    )
    if prev is None:  # a new run (a copy's run takes the mirror's params)
        tracker.log_params(as_dict(cfg))
    try:
        res = run_rounds(cfg, out, ds, done, first, step, tracker, progress) if first else {}
    except BaseException as e:
        tracker.finish("KILLED" if isinstance(e, KeyboardInterrupt) else "FAILED")
        raise
    summary = {"run_dir": str(out), "rounds": done, "final_policy": done[-1]["policy_out"] if done else None}
    summary |= {"stopped": "completed", "exit_code": 0, **res, "mlflow_run_id": tracker.run_id}  # res: this call's
    summary |= {"resumed_from_copy_of": tracker.copied_from} if tracker.copied_from else {}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    tracker.log_artifact(out / "summary.json")
    tracker.finish("FINISHED" if summary["stopped"] == "completed" else "KILLED")
    return summary


def main(cfg: RefineConfig, args) -> dict:
    s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
    print(json.dumps({k: s.get(k) for k in ("run_dir", "final_policy", "stopped", "exit_code")}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
