"""Closed-loop re-identification (identification for control, PROBLEM.md §2 and §7 "Model mismatch").

A controller's own days on the plant are data the ROM should fit: :func:`refit_rom` adds closed-loop
plant traces (one July *training* day each — never a test day) to the open-loop fit data of the
dataset and refits the ROM by its own method: a first-order ROM by the output-error method of the
first-order candidates (24-h free runs from each day's first state, on the July days of the
excitation and rule-based runs plus the closed-loop days), a higher-order ROM by the least squares
the higher orders are fitted with (:data:`~.identify.HIGHER_ORDER_METHODS`: the excitation run's
July rows plus the closed-loop days' rows that have the order's history inside the trace); scored
on Aug 1–10 like every ROM. :func:`write_round` writes a dataset folder for the new ROM (the
dataset's traces, the new ``rom.json`` with its provenance, the closed-loop traces beside them)
that any recipe takes as ``task.dataset`` / ``env.dataset``.
"""

from __future__ import annotations

import hashlib
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from ..building import constants as C
from ..building.rom import ARXParams
from ..building.sysid import Signals, fit_arx_runs
from ..building.sysid_oe import fit_arx_oe
from ..data.dataset import BuildingDataset, dataset_files
from .fitting import TRAIN_MONTH, day_rows, max_spectral_radius, score, train_days, train_rows

#: the file of a round folder holding the closed-loop plant traces it was fitted on
CLOSED_LOOP_FILE = "closed_loop.csv.gz"


def trace_digest(df: pd.DataFrame) -> str:
    """SHA-256 of a trace's values (float64, its column order)."""
    return hashlib.sha256(np.ascontiguousarray(df.to_numpy(dtype=np.float64)).tobytes()).hexdigest()


def check_closed_loop_day(df: pd.DataFrame) -> tuple[int, int]:
    """A closed-loop trace is one training day: its first row the state before 00:00, then 288 rows."""
    if len(df) != C.STEPS_PER_DAY + 1:
        raise ValueError(
            f"a closed-loop trace has {len(df)} rows: expected the row before the day and its {C.STEPS_PER_DAY}"
        )
    month, day = int(df["month"].iat[1]), int(df["day"].iat[1])
    if month != TRAIN_MONTH or not (df["hour"].iat[1] == 0 and df["minute"].iat[1] == 0):
        raise ValueError(f"closed-loop day {month:02d}-{day:02d}: only whole July training days may enter a fit")
    return month, day


def refit_rom(
    ds: BuildingDataset,
    traces: Sequence[pd.DataFrame],
    init: ARXParams,
    provenance: Mapping[str, Any],
    max_iter: int = 200,
) -> ARXParams:
    """The ROM of the dataset's July days plus the closed-loop ``traces`` (module docstring), of
    ``init``'s order: the first order by output error started from ``init`` (e.g. the current ROM),
    a higher order by least squares (``init`` gives the order). ``provenance`` (the policy that
    produced the traces, the round) goes into ``meta`` with the digests of every piece of data the
    fit saw."""
    days = [check_closed_loop_day(df) for df in traces]
    ex = Signals.from_trace(ds.excitation)
    lags = max(init.n_a, init.n_b)
    if lags == 1:
        runs = [(ex, day_rows(ds.excitation, train_days(ds.excitation)))]
        runs.append((Signals.from_trace(ds.baseline), day_rows(ds.baseline, train_days(ds.baseline))))
        runs += [(Signals.from_trace(df), [1]) for df in traces]
        params, info = fit_arx_oe(runs, init, max_iter=max_iter)
        method, fit_info = "oe-closed-loop", info.to_dict()
        train = f"excitation and rule-based July days + {len(traces)} closed-loop plant days (24-h free runs)"
    else:
        runs = [(ex, train_rows(ds.excitation, lags))] + [
            (Signals.from_trace(df), np.arange(lags, len(df))) for df in traces
        ]
        params = fit_arx_runs(runs, init.n_a, init.n_b)
        rho = max_spectral_radius(params)
        if not rho < 1.0:  # least squares has no stability guard of its own (output error has)
            raise ValueError(
                f"closed-loop re-identification: the least-squares refit (n_a={init.n_a}, n_b={init.n_b}) is unstable "
                f"(spectral radius {rho:.4f} >= 1 at a corner of the supply-flow box); not written"
            )
        n_rows = sum(len(r) for _, r in runs)
        method, fit_info = "ls-closed-loop", {"method": "least squares", "rows": int(n_rows)}
        train = (
            f"excitation run's July rows + {len(traces)} closed-loop plant days (least squares, n_a={init.n_a}, "
            f"n_b={init.n_b}; {n_rows} rows)"
        )
    params.metrics, _ = score(params, ds)
    params.meta = {
        "method": method,
        "train": train,
        "closed_loop_days": [f"{m:02d}-{d:02d}" for m, d in days],
        "dataset_values_sha256": {k: v["values_sha256"] for k, v in ds.meta["traces"].items()},
        "closed_loop_values_sha256": [trace_digest(df) for df in traces],
        "weather_file": ds.meta.get("weather_file"),
        "fit_info": fit_info,
        **dict(provenance),
    }
    return params


def write_with_rom(ds: BuildingDataset, params: ARXParams, folder: str | Path) -> Path:
    """A dataset folder for ``params``: the dataset's files (verified on load as always) and
    ``params`` as its ``rom.json`` (any order: e.g. a higher-order ROM to train on). The folder
    must be new or empty (written once). Returns the folder."""
    folder = Path(folder)
    if folder.exists() and any(folder.iterdir()):
        raise FileExistsError(f"{folder} is not empty: a dataset folder is written once")
    folder.mkdir(parents=True, exist_ok=True)
    for name in dataset_files(ds.meta):  # the traces, the weather copy; dataset.json last: a complete folder
        shutil.copy2(Path(ds.folder) / name, folder / name)
    params.save(folder / "rom.json")
    return folder


def write_round(ds: BuildingDataset, params: ARXParams, traces: Sequence[pd.DataFrame], folder: str | Path) -> Path:
    """A dataset folder for ``params`` (:func:`write_with_rom`) with the closed-loop traces it
    was fitted on. Returns the folder."""
    folder = write_with_rom(ds, params, folder)
    pd.concat(list(traces), ignore_index=True).to_csv(folder / CLOSED_LOOP_FILE, index=False)
    return folder


def read_round_days(folder: str | Path) -> list[pd.DataFrame]:
    """The closed-loop days a round folder was fitted on (each: the row before the day + its 288)."""
    df, n = pd.read_csv(Path(folder) / CLOSED_LOOP_FILE), C.STEPS_PER_DAY + 1
    return [df.iloc[i * n : (i + 1) * n].reset_index(drop=True) for i in range(len(df) // n)]
