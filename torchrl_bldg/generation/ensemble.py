"""A ROM ensemble identified from the plant data: the shipped structure fitted on bootstrap resamples of the fit days.

``python -m torchrl_bldg.generation.generate --fit-only --ensemble N --out <dataset folder>``
fits ``N`` members and writes them beside ``rom.json`` as ``rom_ensemble.json``
(:func:`torchrl_bldg.building.rom.save_rom_ensemble`); the fit report shows their spread.

**Members.** Every member has the shipped ROM's structure (its order ``(n_a, n_b)``, the Table I
inputs, an offset). A first-order member is identified by the output-error method (``oe`` of
:data:`.identify.ROM_METHODS`: least squares on the excitation run's rows as the start, then
Levenberg–Marquardt on the 24-h free runs of the excitation *and* rule-based runs,
:func:`~torchrl_bldg.building.sysid_oe.fit_arx_oe`); a member of a higher order, like the
higher-order ROMs, by least squares on the excitation run's rows (:data:`LS_ENSEMBLE_FIT`). Each member is
fitted on its own *bootstrap resample of the July days*: from each run's July days (31 per run), as
many days as the run has are drawn with replacement (a stratified bootstrap: the two operating
regimes keep their equal weight; a day drawn twice counts twice in the least-squares rows and in the
free-run cost). Draw ``k`` uses ``numpy.random.default_rng([seed, k])``, so a member does not depend
on ``N`` (the first 4 of an ensemble of 16 are an ensemble of 4).

**Perturbation** (``--ensemble-perturbation σ``, default 0): on top of the fit, every coefficient
``θ_j`` (``a``, ``b``, ``offset``) of a member gets ``σ · |θ_j| · ε_j`` added, ``ε_j ~ N(0, 1)``
independent, drawn from ``default_rng([seed, k, 1])``: σ is the relative standard deviation
(0.02 = 2 % of each coefficient's magnitude); coefficients that are exactly 0 (the core zone's
solar gain) stay 0.

**Left out.** A member whose fit raises, or whose state matrix has a spectral radius ≥ 1 at any
corner of the supply-flow box (:func:`.fitting.max_spectral_radius`; after the perturbation), is
reported with the reason and not written; fewer than 2 surviving members is an error
(:class:`EnsembleError`).

**Spread** (:func:`report_lines`): every member's per-zone 24-h free-run RMSE on the validation
days (Aug 1–10, which no fit sees), and per zone the steady-state gain and the time constant
(time to 63.2 % of the final change) of a step of the zone's own supply flow (+0.1 kg/s) and of
the outdoor temperature (+1 K) from the steady state at the July operating point of the
rule-based run (:func:`.responses.operating_point`, :func:`.responses.step_responses`): min /
median / max over the members, next to the shipped ROM's.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..building import constants as C
from ..building.rom import ARXParams, load_rom_ensemble, save_rom_ensemble
from ..building.sysid import Signals, fit_arx
from ..building.sysid_oe import fit_arx_oe
from ..data.dataset import BuildingDataset, day_index
from .fitting import FREE_RUN_TARGET_K, TRAIN_MONTH, VALIDATION_DAYS, max_spectral_radius, score, stability
from .responses import STEP_M_DOT, STEP_T_OUT, step_responses

#: file name of a dataset folder's ROM ensemble (beside ``rom.json``)
ENSEMBLE_FILE = "rom_ensemble.json"
#: the most members an ensemble may have (``--ensemble N``): per member about 0.1 s (least squares) to
#: 10 s (output error) of fitting plus 0.1 s of scoring, ~9 kB of file and a row of the report;
#: 1000 members are hours of output-error fits and a 9 MB file, far beyond the 16 of the shipped one
MAX_MEMBERS = 1000
ENSEMBLE_METHOD = "oe-bootstrap"
#: the method of the members of a higher-order ensemble
LS_ENSEMBLE_METHOD = "ls-bootstrap"
ENSEMBLE_FIT = (
    "the shipped structure (n_a = n_b = 1, Table I inputs, offset) identified by the `oe` method (least squares on "
    "the resampled excitation days as the start, then Levenberg–Marquardt on the 24-h free runs of the resampled "
    f"days of both runs) on a stratified bootstrap of the month-{TRAIN_MONTH} days: per run (excitation, rule-based) "
    "as many days as it has, drawn with replacement; draw k uses numpy.random.default_rng([seed, k])"
)
LS_ENSEMBLE_FIT = (
    "the shipped structure (its order n_a, n_b; Table I inputs, offset) identified by least squares per zone on "
    "the resampled excitation days' rows (numpy.linalg.lstsq, float64; the rule-based days are drawn too, as for "
    f"the first order, and not used) on a stratified bootstrap of the month-{TRAIN_MONTH} days: per run "
    "(excitation, rule-based) as many days as it has, drawn with replacement; draw k uses "
    "numpy.random.default_rng([seed, k])"
)
PERTURBATION_RULE = (
    "every coefficient theta_j (a, b, offset) + sigma * |theta_j| * eps_j, eps_j ~ N(0, 1) independent "
    "(numpy.random.default_rng([seed, k, 1])); sigma = the relative standard deviation; zero coefficients stay 0"
)
#: the runs whose July days are resampled (dataset trace names)
RUNS: tuple[str, ...] = ("excitation", "baseline")


class EnsembleError(RuntimeError):
    """Fewer than two members survived (the message lists why each one was left out)."""


def _label(day: tuple[int, int]) -> str:
    return f"{day[0]:02d}-{day[1]:02d}"


def resample_days(ds: BuildingDataset, n: int, seed: int) -> list[dict[str, list[tuple[int, int]]]]:
    """The ``n`` bootstrap draws: ``[{run: sorted (month, day) list with repeats}, ...]``.

    Draw ``k`` takes, from each run's :data:`~.fitting.TRAIN_MONTH` days that have a measured
    state before midnight (start row ≥ 1), as many days as there are, with replacement, from
    ``numpy.random.default_rng([seed, k])`` (excitation first, then the rule-based run)."""
    pools = {}
    for run in RUNS:
        di = day_index(getattr(ds, run))
        pools[run] = [d for d in di if d[0] == TRAIN_MONTH and di[d] >= 1]
        if not pools[run]:
            raise ValueError(f"dataset {ds.folder}: the {run} run has no month-{TRAIN_MONTH} days to resample")
    draws = []
    for k in range(int(n)):
        rng = np.random.default_rng([int(seed), k])
        draws.append(
            {run: sorted(pools[run][i] for i in rng.integers(0, len(pools[run]), len(pools[run]))) for run in RUNS}
        )
    return draws


def perturb(params: ARXParams, scale: float, rng: np.random.Generator) -> ARXParams:
    """``params`` with :data:`PERTURBATION_RULE` applied (a new object; ``metrics``/``meta`` empty)."""
    out = {}
    for name in ("a", "b", "offset"):
        x = getattr(params, name)
        out[name] = x + float(scale) * np.abs(x) * rng.standard_normal(x.shape)
    return ARXParams(out["a"], out["b"], out["offset"], c_p=params.c_p)


@dataclass
class MemberTask:
    """One member's fit (picklable: runs in a worker process when ``workers > 1``)."""

    draw: int
    seed: int
    days: dict[str, list[tuple[int, int]]]
    signals: dict[str, Signals]
    starts: dict[str, list[int]]
    perturbation: float
    max_iter: int
    order: tuple[int, int] = (1, 1)


def method_of(order: tuple[int, int]) -> tuple[str, str]:
    """``(method, description)`` of the members of an ensemble of ``order``."""
    return (ENSEMBLE_METHOD, ENSEMBLE_FIT) if tuple(order) == (1, 1) else (LS_ENSEMBLE_METHOD, LS_ENSEMBLE_FIT)


@dataclass
class MemberFit:
    """What one draw gave: ``status`` ``"ok"``, ``"fit failed"`` or ``"unstable"``."""

    draw: int
    days: dict[str, list[tuple[int, int]]]
    params: ARXParams | None
    status: str
    reason: str = ""
    fit_info: dict[str, Any] = field(default_factory=dict)
    wall_s: float = 0.0
    cpu_s: float = 0.0
    spectral_radius: float = float("nan")

    def days_labels(self) -> dict[str, list[str]]:
        return {run: [_label(d) for d in days] for run, days in self.days.items()}


def fit_member(task: MemberTask) -> MemberFit:
    """Fit one member (:func:`method_of` its order on the task's days, then the perturbation); a
    fit that raises gives ``status="fit failed"`` with the error as the reason (never raises)."""
    t0, c0 = time.perf_counter(), time.process_time()
    S = C.STEPS_PER_DAY
    try:
        sig_e, sig_b = task.signals["excitation"], task.signals["baseline"]
        rows = np.concatenate([np.arange(r, r + S) for r in task.starts["excitation"]])
        if tuple(task.order) == (1, 1):
            init = fit_arx(sig_e, rows)
            params, info = fit_arx_oe(
                [(sig_e, task.starts["excitation"]), (sig_b, task.starts["baseline"])], init, max_iter=task.max_iter
            )
            fit_info = info.to_dict()
        else:
            params = fit_arx(sig_e, rows, *task.order)
            fit_info = {"method": "least squares", "rows": int(len(rows))}
        if task.perturbation > 0.0:
            params = perturb(params, task.perturbation, np.random.default_rng([task.seed, task.draw, 1]))
    except Exception as e:  # noqa: BLE001 - a failed member is reported and left out, never shipped
        msg = str(e).splitlines()[0] if str(e) else ""
        return MemberFit(
            task.draw,
            task.days,
            None,
            "fit failed",
            f"{type(e).__name__}: {msg}",
            wall_s=time.perf_counter() - t0,
            cpu_s=time.process_time() - c0,
        )
    return MemberFit(
        task.draw,
        task.days,
        params,
        "ok",
        fit_info=fit_info,
        wall_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - c0,
    )


def _run_tasks(tasks: Sequence[MemberTask], workers: int, progress: bool) -> list[MemberFit]:
    """:func:`fit_member` of every task, in-process or in ``workers`` spawned processes, with a
    tqdm bar over the members; results in draw order."""
    from tqdm import tqdm

    out: dict[int, MemberFit] = {}
    kind = "OE" if not tasks or tuple(tasks[0].order) == (1, 1) else "LS"
    bar = tqdm(total=len(tasks), desc=f"ROM ensemble ({kind} fits)", unit="member", disable=not progress)

    def finish(f: MemberFit) -> None:
        out[f.draw] = f
        bar.update(1)
        it = f.fit_info.get("iterations", "-")
        bar.set_postfix_str(f"draw {f.draw}: {f.status}, {it} LM it., {f.wall_s:.0f} s")

    try:
        if workers <= 1 or len(tasks) == 1:
            for t in tasks:
                finish(fit_member(t))
        else:
            from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
            from multiprocessing import get_context

            with ProcessPoolExecutor(min(int(workers), len(tasks)), mp_context=get_context("spawn")) as pool:
                futs = {pool.submit(fit_member, t) for t in tasks}
                while futs:
                    done, futs = wait(futs, return_when=FIRST_COMPLETED)
                    for f in done:
                        finish(f.result())
    finally:
        bar.close()
    return [out[t.draw] for t in tasks]


@dataclass
class Ensemble:
    """The fitted ensemble: the surviving ``members`` (written), every draw's record
    (``fits``, left-out ones included), the file's ``meta`` and the wall time."""

    members: list[ARXParams]
    fits: list[MemberFit]
    meta: dict[str, Any]
    wall_s: float

    @property
    def left_out(self) -> list[MemberFit]:
        return [f for f in self.fits if f.status != "ok"]

    def save(self, path: str | Path) -> str:
        """Write the members through :func:`~torchrl_bldg.building.rom.save_rom_ensemble`; returns their SHA-256."""
        return save_rom_ensemble(self.members, path, self.meta)


def dataset_digests(ds: BuildingDataset) -> dict[str, Any]:
    """The dataset's identity as an ensemble records it: the traces' value digests and the weather file."""
    traces = ds.meta.get("traces", {})
    return {
        "traces_values_sha256": {run: traces.get(run, {}).get("values_sha256") for run in RUNS},
        "weather_file": ds.meta.get("weather_file"),
        "weather_sha256": ds.meta.get("weather_sha256"),
    }


def check_size(n: int) -> int:
    """``n`` as the number of members of an ensemble: 2 … :data:`MAX_MEMBERS`, else a one-line ``ValueError``."""
    n = int(n)
    if n < 2:
        raise ValueError(f"an ROM ensemble needs at least 2 members, got {n}")
    if n > MAX_MEMBERS:
        raise ValueError(f"{n}: at most {MAX_MEMBERS} members")
    return n


def _check_and_score(fits: list[MemberFit], ds: BuildingDataset, progress: bool) -> None:
    """Per fitted member, in place: left out when unstable (:func:`.fitting.max_spectral_radius`
    ≥ 1), else its validation metrics and stability (a tqdm bar over the members)."""
    from tqdm import tqdm

    for f in tqdm(fits, desc="ROM ensemble (checking and scoring)", unit="member", disable=not progress):
        if f.params is None:
            continue
        try:
            rho = max_spectral_radius(f.params)
        except (ValueError, np.linalg.LinAlgError) as e:
            f.status, f.reason, f.params = "unstable", f"spectral radius not computable ({e})", None
            continue
        f.spectral_radius = rho
        if not np.isfinite(rho) or rho >= 1.0:
            f.status, f.reason = "unstable", f"spectral radius {rho:.4f} >= 1 (supply-flow box corners)"
            f.params = None
            continue
        f.params.metrics, _ = score(f.params, ds)
        f.params.metrics["stability"] = stability(f.params) | {"max_spectral_radius_flow_box": rho}


def fit_ensemble(
    ds: BuildingDataset,
    n: int,
    seed: int = 0,
    perturbation: float = 0.0,
    max_iter: int = 200,
    workers: int = 1,
    progress: bool = True,
    order: tuple[int, int] = (1, 1),
) -> Ensemble:
    """Fit ``n`` members (module docstring), check and score them.

    Args:
        ds: the dataset (both runs' July days are resampled; Aug 1–10 score the members).
        n: number of draws (≥ 2).
        seed: bootstrap (and perturbation) seed.
        perturbation: σ of :data:`PERTURBATION_RULE` (≥ 0; 0 = none).
        max_iter: Levenberg–Marquardt iteration cap of each member's fit (the shipped fit's: 200;
            first order only).
        workers: processes fitting members in parallel (1 = in this process).
        progress: tqdm bar over the members.
        order: ``(n_a, n_b)`` of the members: the shipped ROM's (:func:`method_of` fits them).
    Raises:
        ValueError: ``n < 2``, a negative or non-finite ``perturbation``, no July days.
        EnsembleError: fewer than 2 members survive (fit failures, spectral radius ≥ 1).
    """
    n = check_size(n)
    perturbation = float(perturbation)
    if not np.isfinite(perturbation) or perturbation < 0.0:
        raise ValueError(f"the ensemble perturbation must be a finite number >= 0, got {perturbation}")
    if int(max_iter) < 1:
        raise ValueError(f"max_iter must be >= 1, got {max_iter}")
    t0 = time.perf_counter()
    draws = resample_days(ds, n, seed)
    signals = {run: Signals.from_trace(getattr(ds, run)) for run in RUNS}
    index = {run: day_index(getattr(ds, run)) for run in RUNS}
    tasks = [
        MemberTask(
            k,
            int(seed),
            draw,
            signals,
            {run: [index[run][d] for d in draw[run]] for run in RUNS},
            perturbation,
            int(max_iter),
            (int(order[0]), int(order[1])),
        )
        for k, draw in enumerate(draws)
    ]
    fits = _run_tasks(tasks, workers, progress)
    _check_and_score(fits, ds, progress)
    members: list[ARXParams] = []
    digests = dataset_digests(ds)
    method, fit_desc = method_of(order)
    for f in fits:
        if f.params is None:
            continue
        p = f.params
        p.meta = {
            "method": method,
            "fit": fit_desc,
            "draw": f.draw,
            "seed": int(seed),
            "days": f.days_labels(),
            "perturbation": perturbation,
            "dataset_values_sha256": digests["traces_values_sha256"]["excitation"],
            "weather_file": digests["weather_file"],
            "fit_info": f.fit_info,
            "fit_wall_s": round(f.wall_s, 2),
            "fit_cpu_s": round(f.cpu_s, 2),
        }
        members.append(p)
    wall = time.perf_counter() - t0
    if len(members) < 2:
        why = "; ".join(f"draw {f.draw}: {f.status} ({f.reason})" for f in fits if f.status != "ok")
        raise EnsembleError(
            f"ROM ensemble: only {len(members)} of {n} members survived (at least 2 are needed): "
            f"{why or 'none left out'}"
        )
    meta = {
        "method": method,
        "fit": fit_desc,
        "order": [int(order[0]), int(order[1])],
        "seed": int(seed),
        "n_requested": n,
        "n_members": len(members),
        "max_iter": int(max_iter),
        "perturbation": {"scale": perturbation, "rule": PERTURBATION_RULE},
        "members": [{"draw": p.meta["draw"], "days": p.meta["days"]} for p in members],
        "left_out": [
            {"draw": f.draw, "status": f.status, "reason": f.reason, "days": f.days_labels()}
            for f in fits
            if f.status != "ok"
        ],
        "dataset": digests,
        "validation_days": [_label(d) for d in VALIDATION_DAYS],
        "fit_wall_s": round(wall, 1),
    }
    return Ensemble(members, fits, meta, wall)


def spread(ens: Ensemble, op: dict[str, Any]) -> dict[str, dict[str, list[float]]]:
    """Min / median / max over the members, per zone, of every :func:`.responses.step_responses` quantity
    (NaN-aware: a time constant not reached within the horizon is left out of its statistics)."""
    resp = [step_responses(p, op) for p in ens.members]
    out = {}
    for key in resp[0]:
        x = np.stack([r[key] for r in resp])  # (M, 5)
        with np.errstate(all="ignore"):
            out[key] = {
                "min": np.nanmin(x, 0).tolist() if np.isfinite(x).any() else [float("nan")] * x.shape[1],
                "median": np.nanmedian(x, 0).tolist() if np.isfinite(x).any() else [float("nan")] * x.shape[1],
                "max": np.nanmax(x, 0).tolist() if np.isfinite(x).any() else [float("nan")] * x.shape[1],
            }
    return out


# ------------------------------------------------------------------------------------ report
def report_lines(ens: Ensemble, shipped: ARXParams, op: dict[str, Any], file_name: str = ENSEMBLE_FILE) -> list[str]:
    """The fit report's ensemble section (markdown lines)."""
    meta = ens.meta
    pert = meta["perturbation"]["scale"]
    lines = [
        "",
        f"## ROM ensemble (`{file_name}`)",
        "",
        f"{meta['n_members']} of {meta['n_requested']} members written (seed {meta['seed']}): {meta['fit']}"
        + (f"; each fit capped at {meta['max_iter']} LM iterations. " if meta["method"] == ENSEMBLE_METHOD else ". ")
        + (
            f"Perturbation σ = {pert:g} on top: {PERTURBATION_RULE}. "
            if pert > 0
            else "No parameter perturbation (--ensemble-perturbation 0). "
        )
        + f"Fit wall time {ens.wall_s:.1f} s for {meta['n_requested']} draws "
        f"({np.mean([f.wall_s for f in ens.fits]):.1f} s per member on average). "
        f"The resampled days of each member are in the file's meta (`members[].days`).",
        "",
    ]
    if ens.left_out:
        lines.append("Left out (not written):")
        lines.append("")
        for f in ens.left_out:
            lines.append(f"- draw {f.draw}: {f.status} — {f.reason}")
    else:
        lines.append("Left out: none (every draw fitted, spectral radius < 1 at every corner of the supply-flow box).")
    lines += [
        "",
        "24-h free-run RMSE [K] per member on the validation days (Aug 1–10, excitation run; never used for fitting), "
        "worst zone on the rule-based run, spectral radius (max over the supply-flow box), LM iterations:",
        "",
        "| member (draw) | distinct days exc. + rule-based | "
        + " | ".join(f"{i + 1} ({C.ZONE_LABELS[i]})" for i in range(C.N_ZONES))
        + f" | worst (≤ {FREE_RUN_TARGET_K} K) | worst rule-based | ρ max | LM it. |",
        "|---" * (C.N_ZONES + 6) + "|",
    ]

    def row(name: str, p: ARXParams, days: str, rho: float, it: str) -> str:
        fr = p.metrics["free_run_24h_rmse_K"]
        fb = p.metrics["free_run_24h_rmse_baseline_run_K"]
        return (
            f"| {name} | {days} | "
            + " | ".join(f"{x:.3f}" for x in fr)
            + f" | {max(fr):.3f} | {max(fb):.3f} | {rho:.3f} | {it} |"
        )

    by_draw = {f.draw: f for f in ens.fits}
    for j, p in enumerate(ens.members):
        f = by_draw[p.meta["draw"]]
        dd = " + ".join(str(len(set(f.days[r]))) for r in RUNS) + " of " + " + ".join(str(len(f.days[r])) for r in RUNS)
        info = f.fit_info
        it = f"{info.get('iterations', '-')}" + ("" if info.get("converged", True) else " (cap)")
        lines.append(row(f"{j} ({f.draw})", p, dd, f.spectral_radius, it))
    lines.append(
        row(f"shipped (`{shipped.metrics.get('method', '?')}`)", shipped, "all", max_spectral_radius(shipped), "-")
    )
    worst = np.array([max(p.metrics["free_run_24h_rmse_K"]) for p in ens.members])
    lines += [
        "",
        f"Worst-zone free-run RMSE over the members: min {worst.min():.3f}, median {np.median(worst):.3f}, "
        f"max {worst.max():.3f} K; {int((worst <= FREE_RUN_TARGET_K).sum())} of {len(worst)} meet the "
        f"≤ {FREE_RUN_TARGET_K} K target.",
    ]
    sp = spread(ens, op)
    ship = step_responses(shipped, op)
    lines += [
        "",
        f"Step responses from the steady state at the July operating point of the rule-based run (T_out "
        f"{op['T_out']:.1f} °C, T_da {op['T_da']:.1f} °C, mean flows and gains): steady-state gain and time constant "
        f"(63.2 % of the final change) of a +{STEP_M_DOT} kg/s step of the zone's own supply flow and of a "
        f"+{STEP_T_OUT:g} K step of T_out; min / median / max over the members [shipped ROM]:",
        "",
        "| zone | gain ṁ [K/(kg/s)] | τ ṁ [h] | gain T_out [K/K] | τ T_out [h] |",
        "|---|---|---|---|---|",
    ]
    keys = ("gain_m_dot", "tau_m_dot_h", "gain_T_out", "tau_T_out_h")
    for i in range(C.N_ZONES):
        cells = []
        for k in keys:
            s = sp[k]
            fmt = "{:.2f}" if k.startswith("tau") else "{:.3f}"
            cells.append(
                " / ".join(fmt.format(s[q][i]) for q in ("min", "median", "max")) + f" [{fmt.format(ship[k][i])}]"
            )
        lines.append(f"| {i + 1} ({C.ZONE_LABELS[i]}) | " + " | ".join(cells) + " |")
    return lines


def existing_ensemble_note(folder: Path, ds: BuildingDataset) -> tuple[str | None, bool]:
    """About a ``rom_ensemble.json`` already in ``folder`` when no ensemble is fitted:
    ``(report sentence or None, stale)`` — stale when it was fitted on other traces
    (its recorded trace digests differ from the dataset's) or cannot be read."""
    path = Path(folder) / ENSEMBLE_FILE
    if not path.is_file():
        return None, False
    try:
        members, meta = load_rom_ensemble(path)
    except (OSError, ValueError) as e:
        return f"`{ENSEMBLE_FILE}` cannot be read ({str(e).splitlines()[0]}): removed.", True
    recorded = (meta.get("dataset") or {}).get("traces_values_sha256")
    if recorded != dataset_digests(ds)["traces_values_sha256"]:
        return f"`{ENSEMBLE_FILE}` was fitted on other traces (trace digests differ): removed.", True
    return (
        f"`{ENSEMBLE_FILE}` ({len(members)} members, seed {meta.get('seed')}) is from an earlier run on these traces "
        "and was left as it is (not refitted here; `--ensemble N` refits it and reports its spread).",
        False,
    )


__all__ = [
    "ENSEMBLE_FILE",
    "ENSEMBLE_METHOD",
    "LS_ENSEMBLE_METHOD",
    "MAX_MEMBERS",
    "Ensemble",
    "EnsembleError",
    "MemberFit",
    "check_size",
    "existing_ensemble_note",
    "fit_ensemble",
    "fit_member",
    "method_of",
    "perturb",
    "report_lines",
    "resample_days",
    "spread",
]
