"""Identification of a dataset's ROM: the methods, their fits on July, the scores on Aug 1–10, the choice.

:data:`ROM_METHODS` are the ``auto`` candidates (least squares and output error of the first-order
ARX), :data:`EXTRA_ROM_METHODS` are fitted only when named, :data:`HIGHER_ORDER_METHODS` are the
higher-order least-squares fits (``ls-<n_a>-<n_b>``: named, or ``auto`` candidates with
``higher_orders``). :func:`fit_rom` fits one method, :func:`fit_all` all of them and picks the
shipped one (:data:`~.selection.CLOSED_LOOP_RULE` or :data:`SELECTION_RULE`). Used by
:mod:`.generate` (the command and its report), ``analysis/rom_orders.py`` and the benchmarks.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from ..building.sysid import Signals, fit_arx
from ..building.sysid_oe import OETerm, fit_arx_oe, fit_arx_oe_blend, window_starts
from ..data.dataset import BuildingDataset, day_index
from . import selection as sel
from .fitting import TRAIN_MONTH, day_rows, score, stability, train_rows

HIGHER_ORDERS = [(2, 1), (2, 2), (3, 3)]
#: Levenberg–Marquardt iteration cap of the output-error fits (``--oe-max-iter``)
OE_MAX_ITER = 200

#: identification methods of the first-order ROM (all fitted on July, scored on Aug 1–10)
ROM_METHODS: dict[str, str] = {
    "ls": "least squares (one-step error) per zone on the excitation run's July rows (numpy.linalg.lstsq, float64)",
    "oe-excitation": "output error: Levenberg–Marquardt on the 24-h free runs (all zones together, from each measured "
    "midnight state) of the excitation run's July days, from the least-squares solution (float64, a = 0.9999 tanh α)",
    "oe": "output error: Levenberg–Marquardt on the 24-h free runs (all zones together, from each measured midnight "
    "state) of the July days of the excitation run and of the rule-based run, from the least-squares solution "
    "(float64, a = 0.9999 tanh α)",
}
#: further methods, fitted only when named (``--rom-method``), not ``auto`` candidates
EXTRA_ROM_METHODS: dict[str, str] = {
    "oe-h48": "output error on the MPC's horizon: Levenberg–Marquardt on 48-step (4-h) free runs started every "
    "12 steps (1 h) inside the July days of the excitation run and of the rule-based run, from the least-squares "
    "solution (float64, a = 0.9999 tanh α)",
}
#: horizon and start spacing [steps] of ``oe-h48``'s free runs
H48_STEPS, H48_EVERY = 48, 12
#: the higher-order least-squares fits as methods (``ls-<n_a>-<n_b>``): named by ``--rom-method``,
#: or ``auto`` candidates with ``--higher-orders``
HIGHER_ORDER_METHODS: dict[str, str] = {
    f"ls-{na}-{nb}": f"least squares (one-step error) of the ARX with n_a = {na}, n_b = {nb} per zone on the "
    "excitation run's July rows (numpy.linalg.lstsq, float64)"
    for na, nb in HIGHER_ORDERS
}
ALL_ROM_METHODS = {**ROM_METHODS, **EXTRA_ROM_METHODS, **HIGHER_ORDER_METHODS}


def method_order(method: str) -> tuple[int, int]:
    """``(n_a, n_b)`` a method fits: ``ls-<n_a>-<n_b>`` its order, every other method the first order."""
    if method in HIGHER_ORDER_METHODS:
        na, nb = method.split("-")[1:]
        return int(na), int(nb)
    return 1, 1


SELECTION_RULE = (
    "auto: among the methods whose free-run RMSE on the rule-based "
    "run is, in every zone, no worse than least squares', "
    "the one with the smallest worst-zone 24-h free-run RMSE on the excitation validation days"
)


def fit_rom(
    ds: BuildingDataset,
    n_a: int = 1,
    n_b: int = 1,
    method: str = "ls",
    init=None,
    progress: bool = False,
    max_iter: int = OE_MAX_ITER,
):
    """Fit the ARX ROM with ``method`` (a key of :data:`ROM_METHODS`) on July; score on Aug 1–10.

    ``init``: the least-squares fit the output-error methods start from (fitted if None);
    ``max_iter``: the output-error fit's Levenberg–Marquardt iteration cap.
    Returns ``(params, preds)``; ``params.metrics`` holds :func:`score`'s metrics,
    ``params.meta`` the provenance and, for output error, the optimizer's record.
    """
    if method not in ALL_ROM_METHODS:
        raise ValueError(f"unknown ROM method {method!r}; choose one of {sorted(ALL_ROM_METHODS)}")
    if method in HIGHER_ORDER_METHODS:
        if (n_a, n_b) not in ((1, 1), method_order(method)):
            raise ValueError(f"ROM method {method!r} fits n_a, n_b = {method_order(method)}, not {(n_a, n_b)}")
        n_a, n_b = method_order(method)
    df = ds.excitation
    sig = Signals.from_trace(df)
    train = train_rows(df, max(n_a, n_b))
    t0, c0 = time.perf_counter(), time.process_time()
    fit_info: dict[str, Any] = {}
    if method == "ls" or method in HIGHER_ORDER_METHODS:
        params = fit_arx(sig, train, n_a, n_b)
        train_desc = f"excitation run, month {TRAIN_MONTH} ({len(train)} rows)"
    else:
        if (n_a, n_b) != (1, 1):
            raise ValueError(f"ROM method {method!r} fits the first-order model only (n_a = n_b = 1)")
        init = fit_arx(sig, train) if init is None else init
        july = [(m, d) for (m, d) in day_index(df) if m == TRAIN_MONTH]
        runs = [(sig, day_rows(df, july))]
        train_desc = f"excitation run, {len(runs[0][1])} July days (24-h free runs)"
        if method == "oe":
            bdays = day_rows(ds.baseline, july)
            runs.append((Signals.from_trace(ds.baseline), bdays))
            train_desc = f"excitation and rule-based runs, {len(runs[0][1])} + {len(bdays)} July days (24-h free runs)"
        if method == "oe-h48":
            windows = [
                (
                    Signals.from_trace(d),
                    window_starts(np.flatnonzero(d["month"].to_numpy() == TRAIN_MONTH), H48_STEPS, H48_EVERY),
                )
                for d in (df, ds.baseline)
            ]
            term = OETerm(windows, H48_STEPS)
            train_desc = (
                f"excitation and rule-based runs, July: {len(windows[0][1])} + {len(windows[1][1])} "
                f"{H48_STEPS}-step free runs every {H48_EVERY} steps"
            )
            params, info = fit_arx_oe_blend([term], init, max_iter=max_iter, progress=progress)
        else:
            params, info = fit_arx_oe(runs, init, max_iter=max_iter, progress=progress)
        fit_info = info.to_dict()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    params.metrics, preds = score(params, ds)
    params.meta = {
        "dataset_values_sha256": ds.meta["traces"]["excitation"]["values_sha256"],
        "weather_file": ds.meta.get("weather_file"),
        "train": train_desc,
        "method": method,
        "fit": ALL_ROM_METHODS[method],
        "fit_wall_s": round(wall, 2),
        "fit_cpu_s": round(cpu, 2),
    }
    if fit_info:
        params.meta["fit_info"] = fit_info
    return params, preds


def choose_method(fits: dict[str, Any]) -> str:
    """The method :data:`SELECTION_RULE` picks from ``{method: params}`` (``"ls"`` required)."""
    ref = np.asarray(fits["ls"].metrics["free_run_24h_rmse_baseline_run_K"])
    best, best_worst = "ls", max(fits["ls"].metrics["free_run_24h_rmse_K"])
    for name, p in fits.items():
        base = np.asarray(p.metrics["free_run_24h_rmse_baseline_run_K"])
        worst = max(p.metrics["free_run_24h_rmse_K"])
        if np.all(base <= ref + 1e-12) and worst < best_worst:
            best, best_worst = name, worst
    return best


def fit_all(
    ds: BuildingDataset,
    rom_method: str = "auto",
    progress: bool = False,
    select: str = "closed-loop",
    select_options: sel.SelectOptions | None = None,
    max_iter: int = OE_MAX_ITER,
    higher_orders: bool = False,
):
    """Fit the methods of :data:`ROM_METHODS` (all for ``"auto"``, else least squares and
    ``rom_method``) and the higher LS orders; pick the shipped one. With ``higher_orders``,
    ``auto``'s candidates also include the higher LS orders (:data:`HIGHER_ORDER_METHODS`).

    With ``rom_method="auto"`` the pick is ``select``'s: ``"closed-loop"``
    (:data:`~.selection.CLOSED_LOOP_RULE`, MPC-ROM of each method on the EnergyPlus plant,
    ``select_options``) or ``"free-run"`` (:data:`SELECTION_RULE`).

    Returns ``(chosen params, {method: (params, preds)}, {(n_a, n_b): (free-run, baseline free-run)})``;
    the chosen params' ``metrics`` also hold every method's metrics (``methods``), the choice
    (``method``, ``selection``; with closed-loop also ``closed_loop``: the plant
    record of :func:`~.selection.plant_costs` and the choice's reasons) and its ``stability``.
    """
    if rom_method != "auto" and rom_method not in ALL_ROM_METHODS:
        raise ValueError(f"unknown ROM method {rom_method!r}; choose auto or one of {sorted(ALL_ROM_METHODS)}")
    if select not in sel.SELECT_MODES:
        raise ValueError(f"unknown selection {select!r}; choose one of {list(sel.SELECT_MODES)}")
    closed_loop = rom_method == "auto" and select == "closed-loop"
    opts = select_options or sel.SelectOptions()
    if closed_loop:  # bad days or a missing weather file fail now, not after the fits
        sel.check_days(ds, opts.days)
        sel.plant_options(ds, opts.lead_days)
    fits = {"ls": fit_rom(ds, method="ls")}  # the reference and the output-error start
    candidates = {**ROM_METHODS, **(HIGHER_ORDER_METHODS if higher_orders else {})}
    for m in ALL_ROM_METHODS:
        if m != "ls" and (rom_method == m or (rom_method == "auto" and m in candidates)):
            fits[m] = fit_rom(ds, method=m, init=fits["ls"][0], progress=progress, max_iter=max_iter)
    free_run_choice = choose_method({k: v[0] for k, v in fits.items()})
    record = None
    if closed_loop:
        record = sel.plant_costs(ds, {k: v[0] for k, v in fits.items()}, opts, progress=progress)
        worst = {k: max(v[0].metrics["free_run_24h_rmse_K"]) for k, v in fits.items()}
        choice = sel.choose_closed_loop(worst, {k: record["candidates"][k]["mean_cost"] for k in fits})
        chosen = choice.chosen
        record |= {"chosen": chosen, "why_not": choice.why_not, "warning": choice.warning}
        record["free_run_rule_choice"] = free_run_choice
    else:
        chosen = free_run_choice if rom_method == "auto" else rom_method
    orders = {}
    for na, nb in HIGHER_ORDERS:
        m = f"ls-{na}-{nb}"
        p = fits[m][0] if m in fits else fit_rom(ds, na, nb, "ls")[0]
        orders[(na, nb)] = (p.metrics["free_run_24h_rmse_K"], p.metrics["free_run_24h_rmse_baseline_run_K"])
    params = fits[chosen][0]
    keys = ("one_step_rmse_K", "free_run_24h_rmse_K", "free_run_24h_rmse_baseline_run_K")
    params.metrics = dict(params.metrics)
    params.metrics["method"] = chosen
    if rom_method != "auto":
        params.metrics["selection"] = f"--rom-method {rom_method}"
    else:
        params.metrics["selection"] = sel.CLOSED_LOOP_RULE if closed_loop else SELECTION_RULE
    params.metrics["methods"] = {
        m: {k: p.metrics[k] for k in keys}
        | {"fit_wall_s": p.meta["fit_wall_s"], "fit_cpu_s": p.meta["fit_cpu_s"]}
        | ({"fit_info": p.meta["fit_info"]} if "fit_info" in p.meta else {})
        for m, (p, _) in fits.items()
    }
    if record is not None:
        params.metrics["closed_loop"] = record
    params.metrics["stability"] = stability(params)
    params.metrics["higher_orders_free_run_24h_rmse_K"] = {f"{na},{nb}": v[0] for (na, nb), v in orders.items()}
    return params, fits, orders


__all__ = [
    "ALL_ROM_METHODS",
    "EXTRA_ROM_METHODS",
    "H48_EVERY",
    "H48_STEPS",
    "HIGHER_ORDERS",
    "HIGHER_ORDER_METHODS",
    "OE_MAX_ITER",
    "ROM_METHODS",
    "SELECTION_RULE",
    "choose_method",
    "fit_all",
    "fit_rom",
    "method_order",
]
