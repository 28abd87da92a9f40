"""Training summary for the README: the two-stage run (ES, then PPO) and DPC runs, read from
their run folders' ``summary.json`` (written by the recipes) into ``analysis/training.json``.

    python -m analysis.training --two-stage outputs/two_stage/<run> [--dpc outputs/dpc/<run> ...]

Each row: stage, wall time [s], env steps, validation cost (non-DR / DR, the shared protocol of
``recipes/configs/*.yaml`` ``validation``), change vs the ES policy it started from, MLflow run id.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import yaml

from torchrl_bldg.cli import run_main

ROOT = Path(__file__).resolve().parents[1]
OUT = ROOT / "analysis" / "training.json"


def _load(folder: Path) -> dict[str, Any]:
    p = Path(folder) / "summary.json"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no summary.json (not a finished recipe run folder?)")
    return json.loads(p.read_text())


def _row(
    stage: str,
    s: dict[str, Any],
    val: dict[str, float],
    ref: dict[str, float] | None,
    steps: int | None,
    wall: float | None,
) -> dict[str, Any]:
    row = {
        "stage": stage,
        "wall_time_s": wall,
        "env_steps": steps,
        "val_nodr": val["cost_nodr"],
        "val_dr": val["cost_dr"],
        "mlflow_run_id": s.get("mlflow_run_id"),
        "run_dir": s.get("run_dir"),
    }
    if ref is not None:
        row["change_pct_nodr"] = 100.0 * (val["cost_nodr"] / ref["cost_nodr"] - 1.0)
        row["change_pct_dr"] = 100.0 * (val["cost_dr"] / ref["cost_dr"] - 1.0)
    return row


def collect(two_stage: Path, dpc: list[Path] = ()) -> dict[str, Any]:
    ts = _load(two_stage)
    local = ts.get("local", "ppo")  # recipes/two_stage.py local=ppo|dpc (runs before the option: ppo)
    es = _load(Path(two_stage) / "es")
    loc = _load(Path(two_stage) / local)
    es_val = es["best"]["validation"]
    rows = [
        _row("ES (stage 1)", es, es_val, None, es.get("env_steps"), ts.get("es_wall_time_s")),
        _row(
            f"{local.upper()} after ES (stage 2)",
            loc,
            loc["best"]["validation"],
            es_val,
            loc.get("env_steps"),
            ts.get(f"{local}_wall_time_s"),
        ),
    ]
    for d in dpc:
        s = _load(d)
        init = str(s.get("init_policy") or "")
        label = (
            "DPC after ES→DPC (continued)"
            if "dpc" in init.lower()
            else ("DPC after ES" if init else "DPC from scratch")
        )
        cfg = Path(d) / "config.yaml"
        if cfg.is_file() and (yaml.safe_load(cfg.read_text()).get("task") or {}).get("rom_ensemble"):
            label += " (ROM ensemble)"  # task.rom_ensemble: robust training
        rows.append(
            _row(
                label,
                s,
                s["best"]["validation"],
                es_val if s.get("init_policy") else None,
                s.get("env_steps"),
                s.get("wall_time_s"),
            )
        )
    return {
        "rows": rows,
        "two_stage_run": ts.get("mlflow_run_id"),
        "two_stage_wall_time_s": ts.get("wall_time_s"),
        "note": (
            "validation = best policy of each run on the shared validation protocol "
            "(8 July days x {no DR, DR}); env steps on the joined axis (PPO/DPC continue ES's)"
        ),
    }


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--two-stage", required=True, type=Path, help="run folder of recipes/two_stage.py")
    ap.add_argument("--dpc", type=Path, nargs="*", default=[], help="run folders of recipes/dpc.py")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    d = collect(a.two_stage, a.dpc)
    a.out.write_text(json.dumps(d, indent=1))
    print(json.dumps(d))
    return d


if __name__ == "__main__":
    sys.exit(run_main(main))
