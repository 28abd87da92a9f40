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

``recipes/evaluate.py`` adds ``config.yaml``, ``controllers.json`` and ``tracking/``, and
:data:`MARKER_FILE` first (:func:`mark_folder`; ``analysis.merge_eval`` marks its merged folders
too). ``force=true`` / ``--force`` replace only a folder :func:`replace_refusal` has nothing
against: one with the marker, or an older evaluation or merged folder (``controllers.json`` with
``config.yaml`` or ``results.json``), holding only the names of :data:`WRITTEN_NAMES`.

Every table is computed from the traces (:func:`~.kpis.kpis_from_traces`), so reading
``traces.csv.gz`` back and recomputing gives the same numbers (a test checks it).
"""

from __future__ import annotations

import gzip
import json
import math
import zlib
from pathlib import Path
from typing import Any

import pandas as pd

from ..data.dr import EpisodeSpec
from .kpis import ID_COLUMNS, TRACE_COLUMNS, TRACE_UNITS

TRACES_FILE = "traces.csv.gz"
#: written first into every evaluation / merged folder: the tools wrote it, ``force`` may replace it
MARKER_FILE = ".torchrl_bldg-evaluation"
#: every name the evaluation tools write into their folder (the layout above, the recipe's, the marker)
WRITTEN_NAMES = frozenset(
    {MARKER_FILE, TRACES_FILE, "trace_units.json", "cases.json", "episodes.csv", "results.json", "results.json.tmp"}
    | {f"{t}.{ext}" for t in ("table_iii", "kpis") for ext in ("csv", "md")}
    | {"config.yaml", "controllers.json", "tracking"}
)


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


def mark_folder(folder: str | Path, tool: str) -> Path:
    """Write :data:`MARKER_FILE` into ``folder``: ``tool`` (``recipes/evaluate.py``,
    ``analysis.merge_eval``) wrote it."""
    p = Path(folder) / MARKER_FILE
    p.write_text(json.dumps({"written_by": tool}) + "\n")
    return p


def is_evaluation_folder(folder: str | Path) -> bool:
    """``folder`` was written by the evaluation tools: it has :data:`MARKER_FILE` or, an older folder,
    ``controllers.json`` with ``config.yaml`` (an evaluation, also one cut) or ``results.json`` (a merge)."""
    names = {p.name for p in Path(folder).iterdir()}
    return MARKER_FILE in names or ("controllers.json" in names and bool({"config.yaml", "results.json"} & names))


def replace_refusal(folder: str | Path) -> str | None:
    """Why ``force`` may not replace the existing folder ``folder`` (None: it may): it is no evaluation
    or merged folder (:func:`is_evaluation_folder`), or it holds names the tools never write (the user's)."""
    names = sorted(p.name for p in Path(folder).iterdir())
    if not is_evaluation_folder(folder):
        return f"is not an evaluation or merged folder (it holds {shown(names)})"
    foreign = [n for n in names if n not in WRITTEN_NAMES]
    return f"holds files the evaluation tools do not write ({shown(foreign)})" if foreign else None


def shown(names: list[str], k: int = 5) -> str:
    """``a, b, c, …``: the first ``k`` names."""
    return ", ".join(names[:k]) + (", …" if len(names) > k else "")


def write_results_json(path: str | Path, data: dict[str, Any]) -> Path:
    path = Path(path)
    tmp = path.with_suffix(".json.tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=False))
    tmp.replace(path)
    return path


def read_traces(folder: str | Path) -> pd.DataFrame:
    """Read ``traces.csv.gz`` of an evaluation folder, checking its columns; a truncated or damaged
    file is a ValueError naming it."""
    p = Path(folder) / TRACES_FILE
    try:
        df = pd.read_csv(p)
    except (EOFError, gzip.BadGzipFile, zlib.error, UnicodeDecodeError, pd.errors.ParserError) as e:
        raise ValueError(
            f"{p}: unreadable ({type(e).__name__}: {e}): the file is truncated or damaged "
            "(an evaluation cut while writing it?); rerun the evaluation that wrote it"
        ) from None
    want = list(ID_COLUMNS) + list(TRACE_COLUMNS)
    if list(df.columns) != want:
        missing = [c for c in want if c not in df.columns]
        raise ValueError(f"{p}: columns differ from the trace format (missing {missing}, got {list(df.columns)[:8]}…)")
    return df
