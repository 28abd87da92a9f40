"""Merge evaluation run folders that ran different controllers on the same cases.

The expensive controllers (MPC-LIN, the oracle, anything on EnergyPlus) need not run in the same
``recipes/evaluate.py`` call as the rest: evaluate them separately on the same protocol, then ::

    python -m analysis.merge_eval outputs/evaluate/<run A> outputs/evaluate/<run B> --out outputs/evaluate/<merged>
    python -m analysis.report --eval outputs/evaluate/<merged>

The merged folder has the layout of one evaluation run (Table III, KPIs, traces, cases,
controllers, ``results.json``) and is checked like one: every input must have exactly the same
cases (day and DR event), and no (plant, controller) may appear in two inputs. ``results.json``
lists every input's MLflow evaluation run (``runs.evaluate``) and folder (``merged_from``).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
from pathlib import Path
from typing import Any

import pandas as pd

from torchrl_bldg.evaluation.outputs import TRACES_FILE, markdown_table, write_results_json

from .sources import PLANTS, EvalRun, order_controllers


def merge(folders: list[str | Path], out: str | Path) -> Path:
    """Write the merged evaluation folder ``out``; returns it. Raises ValueError on a mismatch."""
    if len(folders) < 2:
        raise ValueError("merge needs at least two evaluation folders")
    runs = [EvalRun.load(f) for f in folders]
    ref = runs[0]
    for r in runs[1:]:
        if r.cases != ref.cases:
            a = {c["case"] for c in ref.cases}
            b = {c["case"] for c in r.cases}
            raise ValueError(f"{r.folder}: its cases differ from {ref.folder}'s (only in one of them: {sorted(a ^ b) or 'same labels, different DR events'}); evaluate both with the same cases.* settings")
    seen: dict[tuple[str, str], Path] = {}
    for r in runs:
        for plant, ctl in r.table_iii[["plant", "controller"]].itertuples(index=False):
            if (plant, ctl) in seen:
                raise ValueError(f"{ctl} on {plant} is in both {seen[(plant, ctl)]} and {r.folder}: keep one")
            seen[(plant, ctl)] = r.folder
    out = Path(out)
    if out.resolve() in {r.folder.resolve() for r in runs}:
        raise ValueError("--out must be a new folder, not one of the inputs")
    out.mkdir(parents=True, exist_ok=True)

    t3 = pd.concat([r.table_iii for r in runs], ignore_index=True)  # as EvalRun.load read (and checked) them
    kpis = pd.concat([r.kpis for r in runs], ignore_index=True)
    order = {c: i for i, c in enumerate(order_controllers(t3["controller"]))}
    porder = {p: i for i, p in enumerate(PLANTS)}
    t3 = t3.sort_values(["plant", "controller"], key=lambda s: s.map(order if s.name == "controller" else porder), kind="stable")
    t3.to_csv(out / "table_iii.csv", index=False)
    kpis.to_csv(out / "kpis.csv", index=False)
    (out / "table_iii.md").write_text(markdown_table(t3) + "\n")
    (out / "kpis.md").write_text(markdown_table(kpis) + "\n")
    if all((r.folder / "episodes.csv").is_file() for r in runs):
        pd.concat([pd.read_csv(r.folder / "episodes.csv") for r in runs], ignore_index=True).to_csv(out / "episodes.csv", index=False)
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
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.merge_eval", description=__doc__.split("\n\n")[0])
    ap.add_argument("folders", nargs="+", help="evaluation run folders (recipes/evaluate.py) with the same cases")
    ap.add_argument("--out", required=True, help="the merged folder (new)")
    a = ap.parse_args(argv)
    try:
        out = merge(a.folders, a.out)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
