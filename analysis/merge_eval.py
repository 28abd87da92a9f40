"""Merge evaluation run folders that ran different controllers on the same cases.

The expensive controllers (MPC-LIN, the oracle, anything on EnergyPlus) need not run in the same
``recipes/evaluate.py`` call as the rest: evaluate them separately on the same protocol, then ::

    python -m analysis.merge_eval outputs/evaluate/<run A> outputs/evaluate/<run B> --out outputs/evaluate/<merged>
    python -m analysis.report --eval outputs/evaluate/<merged>

The merged folder has the layout of one evaluation run (Table III, KPIs, traces, cases,
controllers, ``results.json``) and is checked like one: every input must have exactly the same
cases (day and DR event), and no (plant, controller) may appear in two inputs. ``results.json``
lists every input's MLflow evaluation run (``runs.evaluate``) and folder (``merged_from``).

The output folder must be new (or empty): an existing non-empty folder — e.g. another
evaluation run, whose ``config.yaml`` and ``tracking/`` would then describe a different run —
is refused unless ``--force``, which replaces it only once the merge has succeeded (the merge is
written to a temporary folder beside it, then renamed into place), and only when it is an
evaluation or merged folder holding nothing but what those write (any other folder, e.g. a
dataset with notes, is refused, naming what is in it). An input is never the output. Every input
is read (its traces too) before anything is written.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import uuid
from pathlib import Path
from typing import Any

import pandas as pd

from torchrl_bldg.cli import ArgumentParser, run_main
from torchrl_bldg.evaluation.outputs import (
    TRACES_FILE,
    mark_folder,
    markdown_table,
    replace_refusal,
    shown,
    write_results_json,
)

from .sources import PLANTS, EvalRun, order_controllers


def _check_output(out: Path, inputs: list[Path], force: bool) -> None:
    """Refuse an output that is (or holds) an input, an existing non-empty folder without ``force``, and
    with ``force`` one that is no evaluation or merged folder or holds files those do not write."""
    o = out.resolve()
    for f in inputs:
        r = f.resolve()
        if o == r:
            raise ValueError(f"--out {out} is one of the inputs ({f}): the merged folder must be a new folder")
        if o in r.parents:
            raise ValueError(f"--out {out} contains the input {f}: the merged folder must be a new folder")
    if out.is_symlink():
        raise ValueError(f"--out {out} is a symbolic link: give a new folder")
    if out.exists():
        if not out.is_dir():
            raise ValueError(f"--out {out} exists and is not a folder")
        entries = sorted(p.name for p in out.iterdir())
        if entries and not force:
            raise ValueError(
                f"--out {out} exists and is not empty ({shown(entries)}): choose a new folder, "
                "or pass --force to replace it"
            )
        why = replace_refusal(out) if entries else None
        if why:
            raise ValueError(
                f"--out {out} {why}: --force replaces only an evaluation or merged folder; choose a new folder"
            )


def merge(folders: list[str | Path], out: str | Path, force: bool = False) -> Path:
    """Write the merged evaluation folder ``out``; returns it.

    Raises ValueError on a mismatch of the inputs, when ``out`` is (or contains) an input, and
    when ``out`` is an existing non-empty folder unless ``force``. The merge is written to a
    temporary folder beside ``out`` and renamed into place only when complete, so a failed
    merge leaves ``out`` (new or existing) as it was.
    """
    if len(folders) < 2:
        raise ValueError("merge needs at least two evaluation folders")
    out = Path(out)
    _check_output(out, [Path(f) for f in folders], force)  # before reading: cheap, and never touch an input
    runs = [EvalRun.load(f) for f in folders]
    ref = runs[0]
    for r in runs[1:]:
        if r.cases != ref.cases:
            a = {c["case"] for c in ref.cases}
            b = {c["case"] for c in r.cases}
            raise ValueError(
                f"{r.folder}: its cases differ from {ref.folder}'s (only in one "
                f"of them: {sorted(a ^ b) or 'same labels, different DR events'}); "
                "evaluate both with the same cases.* settings"
            )
    seen: dict[tuple[str, str], Path] = {}
    for r in runs:
        for plant, ctl in r.table_iii[["plant", "controller"]].itertuples(index=False):
            if (plant, ctl) in seen:
                raise ValueError(f"{ctl} on {plant} is in both {seen[(plant, ctl)]} and {r.folder}: keep one")
            seen[(plant, ctl)] = r.folder
    for r in runs:
        r.traces  # read (and checked) before anything is written
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = _sibling(out, "merging")
    tmp.mkdir()  # (not mkdtemp: the folder keeps the usual permissions once renamed)
    try:
        _write_merged(runs, tmp)
        _replace_folder(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def _replace_folder(new: Path, out: Path) -> None:
    """Put the complete folder ``new`` at ``out`` (same file system): a rename; an existing
    ``out`` is first moved aside and deleted only after the rename succeeded."""
    if not out.exists():
        os.rename(new, out)
        return
    if not any(out.iterdir()):
        os.replace(new, out)  # an empty folder is replaced atomically
        return
    old = _sibling(out, "replaced")
    os.rename(out, old)
    try:
        os.rename(new, out)
    except BaseException:
        os.rename(old, out)  # put the original back
        raise
    shutil.rmtree(old, ignore_errors=True)


def _sibling(out: Path, what: str) -> Path:
    """An unused hidden name beside ``out`` (same file system, so renames are atomic)."""
    return out.parent / f".{out.name}.{what}-{os.getpid()}-{uuid.uuid4().hex[:8]}"


def _write_merged(runs: list[EvalRun], out: Path) -> None:
    ref = runs[0]
    mark_folder(out, "analysis.merge_eval")
    t3 = pd.concat([r.table_iii for r in runs], ignore_index=True)  # as EvalRun.load read (and checked) them
    kpis = pd.concat([r.kpis for r in runs], ignore_index=True)
    order = {c: i for i, c in enumerate(order_controllers(t3["controller"]))}
    porder = {p: i for i, p in enumerate(PLANTS)}
    t3 = t3.sort_values(
        ["plant", "controller"], key=lambda s: s.map(order if s.name == "controller" else porder), kind="stable"
    )
    t3.to_csv(out / "table_iii.csv", index=False)
    kpis.to_csv(out / "kpis.csv", index=False)
    (out / "table_iii.md").write_text(markdown_table(t3) + "\n")
    (out / "kpis.md").write_text(markdown_table(kpis) + "\n")
    if all((r.folder / "episodes.csv").is_file() for r in runs):
        pd.concat([pd.read_csv(r.folder / "episodes.csv") for r in runs], ignore_index=True).to_csv(
            out / "episodes.csv", index=False
        )
    pd.concat([r.traces for r in runs], ignore_index=True).to_csv(out / TRACES_FILE, index=False)
    (out / "cases.json").write_text(json.dumps(ref.cases, indent=1))
    controllers: dict[str, Any] = {}
    for r in runs:
        controllers.update(r.controllers)
    (out / "controllers.json").write_text(json.dumps(controllers, indent=1, ensure_ascii=False))
    if (ref.folder / "trace_units.json").is_file():
        shutil.copy(ref.folder / "trace_units.json", out / "trace_units.json")
    results: dict[str, Any] = {}
    run_ids: dict[str, Any] = {}
    for r in runs:
        for plant, table in r.results.items():
            if plant in ("rom", "energyplus"):
                results.setdefault(plant, {}).update(table)
        for k, v in (r.results.get("runs") or {}).items():
            if k != "evaluate":
                run_ids[k] = v
    run_ids["evaluate"] = [r.eval_run_id for r in runs]
    results["runs"] = run_ids
    results["merged_from"] = [str(r.folder.resolve()) for r in runs]
    results["wall_time_s"] = [r.results.get("wall_time_s") for r in runs]
    write_results_json(out / "results.json", results)


def main(argv: list[str] | None = None) -> int:
    """The command (raises on errors; ``python -m analysis.merge_eval`` runs it under :func:`run_main`)."""
    ap = ArgumentParser(prog="python -m analysis.merge_eval", description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="evaluation run folders (recipes/evaluate.py) with the same cases")
    ap.add_argument("--out", required=True, help="the merged folder: new (or empty) unless --force")
    ap.add_argument(
        "--force", action="store_true", help="replace an existing --out folder (only after the merge succeeded)"
    )
    a = ap.parse_args(argv)
    out = merge(a.folders, a.out, force=a.force)
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
