"""The bookkeeping of ``recipes/plant_refine.py`` (closed-loop re-identification rounds): the paths its run
folder records, the checks of a ``--resume`` before anything is written, the rounds' records, the parent
tracking run and the summary. The recipe keeps the visible loop over the rounds."""

from __future__ import annotations

import json
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import yaml

from ..tracking import TrackingRun, latest_valid_checkpoint, list_checkpoints, load_policy
from ..tracking.run import previous_run_id
from .config import ConfigError, as_dict
from .resume import refuse_frozen, saved_config

#: config keys a resumed refine may change (prefixes); the others fix the finished rounds' plant days and fits
MUTABLE_ON_RESUME = ("rounds", "num_workers", "finetune", "threads", "run_name", "output_dir", "tracking.")
#: a round's data folder once written, in the order of writing (dataset.json last of the dataset's files)
DATA_FILES = ("dataset.json", "rom.json", "closed_loop.csv.gz")
FINISHED = ("completed", "max_wall_time")
# ``cfg`` below: the recipe's ``RefineConfig`` (recipes/configs/schema.py; the harness imports no recipe)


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


def run_folder(cfg: Any, run_dir: str | Path | None) -> Path:
    """The run folder (absolute): ``run_dir`` (``--resume``), else ``output_dir/run_name`` (a new name when
    unset). Sets ``cfg.run_name`` and makes ``cfg.init_policy`` and ``cfg.dataset`` absolute (:func:`absolute`)."""
    cfg.run_name = cfg.run_name or (
        Path(run_dir).name if run_dir else time.strftime("plant_refine-%Y%m%d-%H%M%S") + f"-s{cfg.seed}"
    )
    out = Path(os.path.abspath(run_dir or Path(cfg.output_dir) / cfg.run_name))
    cfg.init_policy, cfg.dataset = absolute(cfg.init_policy), absolute(cfg.dataset)
    return out


# ============================================================================ checks before anything is written
def check_frozen(cfg: Any, out: Path) -> None:
    """``--resume``: only :data:`MUTABLE_ON_RESUME` keys may differ from the run's ``config.yaml``
    (local paths compared absolute). Raises :class:`ConfigError` naming the key."""
    saved = saved_config(out)
    old = {**saved, **{k: absolute(saved.get(k)) for k in ("init_policy", "dataset")}}
    why = "it fixes the finished rounds' plant days and fits; start a new run"
    refuse_frozen(old, as_dict(cfg), MUTABLE_ON_RESUME, why)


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


def tracking_overrides(cfg: Any) -> list[str]:
    """The DPC overrides a round takes from the refine's own config (threads, tracking)."""
    t, null = cfg.tracking, lambda v: "null" if v is None else v
    over = [f"threads={null(cfg.threads)}", f"tracking.enabled={str(t.enabled).lower()}"]
    over += [f"tracking.register_name={null(t.register_name)}"]
    return over + ([f"tracking.tracking_uri={t.tracking_uri}"] if t.tracking_uri else [])


def plan(
    cfg: Any, out: Path, resume: bool, dpc_config: Callable[..., Any]
) -> tuple[list[dict[str, Any]], int | None, str | None]:
    """``(finished rounds, next round, how it goes on)`` (``None, None``: every round finished), after checking
    everything the run will read: the frozen keys, the finished rounds' files, the next round's folder, its DPC
    config (``dpc_config(cfg, rdir, policy, step)``, the recipe's) and the policy it starts from. Writes nothing."""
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
        dcfg = dpc_config(cfg, rdir, policy, step)  # a bad finetune key, or a resumed round's data gone
        if step != "resume":  # the plant days and the fine-tuning (its obs.*: the policy's) start from it
            load_policy(policy, tracking_uri=cfg.tracking.tracking_uri, action_dim=6, obs_dim=dcfg.obs.spec())
        return done, r, step
    return done, None, None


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


# ============================================================================ the records of the rounds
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


def start_run(cfg: Any, out: Path, resume: bool) -> TrackingRun:
    """Creates the run folder, writes its ``config.yaml`` and opens the parent tracking run (a resumed run
    continues its parent run; a new run, or a copy's, logs the config as its params)."""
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
    return tracker


def finish_run(out: Path, done: list, res: dict[str, Any], tracker: TrackingRun) -> dict[str, Any]:
    """The summary (``done``: the rounds finished before this call, ``res``: this call's rounds), written to
    ``<run>/summary.json`` and logged; closes the parent tracking run."""
    summary = {"run_dir": str(out), "rounds": done, "final_policy": done[-1]["policy_out"] if done else None}
    summary |= {"stopped": "completed", "exit_code": 0, **res, "mlflow_run_id": tracker.run_id}  # res: this call's
    summary |= {"resumed_from_copy_of": tracker.copied_from} if tracker.copied_from else {}
    (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    tracker.log_artifact(out / "summary.json")
    tracker.finish("FINISHED" if summary["stopped"] == "completed" else "KILLED")
    return summary
