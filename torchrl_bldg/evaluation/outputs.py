"""Files of an evaluation run (the layout ``recipes/evaluate.py`` writes; read by figures/report).

``write_outputs(result, folder)`` writes into ``folder``:

==========================  ================================================================
file                        content
==========================  ================================================================
``table_iii.csv`` / ``.md``  the paper's Table III: ``plant, controller, non_dr, dr, n_non_dr,
                            n_dr`` — mean daily cost on non-DR / DR days
``kpis.csv`` / ``.md``      mean daily KPIs per ``plant, controller, day_type`` (``non_dr`` /
                            ``dr``), columns :data:`~.kpis.KPI_KEYS` (K·h, kWh, kW, s; cost terms)
``episodes.csv``            one row per ``plant, controller, case`` (ids + every daily KPI +
                            ``ctl_*`` controller statistics, ``plant_*`` EnergyPlus wall times)
``traces.csv.gz``           long-format per-step traces: :data:`~.kpis.ID_COLUMNS` then
                            :data:`~.kpis.TRACE_COLUMNS` (288 rows per episode)
``trace_units.json``        unit of every trace column
``cases.json``              the evaluated cases (day, DR start step, duration, limit kW, χ)
``results.json``            ``{"rom": {"<controller>": {"non_dr": …, "dr": …}}, "energyplus":
                            {…}, "runs": {…}}`` (Table III as JSON; "runs" filled by the caller)
==========================  ================================================================

Every table is computed from the traces (:func:`~.kpis.kpis_from_traces`), so reading
``traces.csv.gz`` back and recomputing gives the same numbers (a test checks it).
"""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Any

import pandas as pd

from ..data.dr import EpisodeSpec
from .kpis import ID_COLUMNS, TRACE_COLUMNS, TRACE_UNITS

TRACES_FILE = "traces.csv.gz"


def markdown_table(df: pd.DataFrame, floatfmt: str = ".4g") -> str:
    """A GitHub-flavoured Markdown table of ``df`` (no extra dependency)."""

    def fmt(v: Any) -> str:
        if isinstance(v, float):
            return "" if math.isnan(v) else format(v, floatfmt)
        return str(v)

    cols = [str(c) for c in df.columns]
    lines = ["| " + " | ".join(cols) + " |", "|" + "|".join("---" for _ in cols) + "|"]
    for _, row in df.iterrows():
        lines.append("| " + " | ".join(fmt(v) for v in row.tolist()) + " |")
    return "\n".join(lines) + "\n"


def case_record(spec: EpisodeSpec) -> dict[str, Any]:
    ev = spec.dr
    return {
        "case": spec.label,
        "month": spec.month,
        "day": spec.day,
        "dr": None
        if ev is None
        else {
            "start_step": ev.start,
            "duration_steps": ev.duration,
            "p_limit_kw": ev.p_limit,
            "chi": None if math.isnan(ev.chi) else ev.chi,
        },
    }


def write_outputs(result, folder: str | Path, runs: dict[str, Any] | None = None) -> dict[str, Path]:
    """Write a :class:`~.protocol.ProtocolResult` into ``folder`` (layout above); returns the paths."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}
    traces = result.traces()
    p = folder / TRACES_FILE
    traces.to_csv(p, index=False, float_format="%.10g")
    paths["traces"] = p
    from .kpis import kpis_from_traces
    from .protocol import kpi_table, results_dict, table_iii

    episodes = result.kpis()
    t3, kt = table_iii(episodes), kpi_table(episodes)
    for name, df in (("table_iii", t3), ("kpis", kt)):
        df.to_csv(folder / f"{name}.csv", index=False)
        (folder / f"{name}.md").write_text(markdown_table(df))
        paths[name] = folder / f"{name}.csv"
        paths[f"{name}_md"] = folder / f"{name}.md"
    episodes.to_csv(folder / "episodes.csv", index=False)
    paths["episodes"] = folder / "episodes.csv"
    (folder / "trace_units.json").write_text(json.dumps({**{c: "-" for c in ID_COLUMNS}, **TRACE_UNITS}, indent=1))
    paths["trace_units"] = folder / "trace_units.json"
    (folder / "cases.json").write_text(json.dumps([case_record(c) for c in result.cases], indent=1))
    paths["cases"] = folder / "cases.json"
    res = results_dict(t3)
    res["runs"] = dict(runs or {})
    write_results_json(folder / "results.json", res)
    paths["results"] = folder / "results.json"
    assert len(kpis_from_traces(traces)) == len(episodes)
    return paths


def write_results_json(path: str | Path, data: dict[str, Any]) -> Path:
    path = Path(path)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False))
    tmp.replace(path)
    return path


def read_traces(folder: str | Path) -> pd.DataFrame:
    """Read ``traces.csv.gz`` of an evaluation folder, checking its columns."""
    p = Path(folder) / TRACES_FILE
    df = pd.read_csv(p)
    want = list(ID_COLUMNS) + list(TRACE_COLUMNS)
    if list(df.columns) != want:
        missing = [c for c in want if c not in df.columns]
        raise ValueError(f"{p}: columns differ from the trace format (missing {missing}, got {list(df.columns)[:8]}…)")
    return df
