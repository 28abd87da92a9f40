"""Model selection for control: which identified ROM controls the EnergyPlus plant best (PROBLEM.md §2).

A ROM is a means to control. The generator's ``auto`` choice among the first-order candidates
(:data:`.identify.ROM_METHODS`: ``ls``, ``oe-excitation``, ``oe``) is, with ``--select closed-loop``
(the default), :data:`CLOSED_LOOP_RULE`: each candidate's MPC-ROM (exact ROM, horizon 48, perfect
forecasts from the dataset's baseline trace: :func:`~torchrl_bldg.evaluation.protocol.standard_controller`
``"mpc-rom"``) runs on the EnergyPlus plant (:func:`~torchrl_bldg.evaluation.energyplus.run_plant_case`,
:meth:`~torchrl_bldg.evaluation.energyplus.PlantOptions.for_dataset`) on a few July *training*
days (:data:`DEFAULT_SELECT_DAYS`; never the August test days), each without DR and with a DR
event drawn from :data:`SELECT_DR_SEED` (:func:`~torchrl_bldg.data.dr.evaluation_cases`: the same
cases for every candidate), scored with the env's cost functions on the plant's trace. The
shipped ROM is the cheapest on the plant among the candidates that meet the free-run target
(:data:`~.fitting.FREE_RUN_TARGET_K` per zone on the validation days), or, when none meets it,
the cheapest on the plant, with a warning (:func:`choose_closed_loop`).

The higher-order least-squares fits the report measures are candidates only with
``--higher-orders`` (:data:`HIGHER_ORDERS_NOTE`); :func:`plant_costs` scores any order (MPC-ROM
plans with any order), which ``python -m analysis.rom_orders`` does too.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..building.rom import ARXParams
from ..data.dataset import BuildingDataset, day_index
from ..data.dr import EpisodeSpec, evaluation_cases
from ..evaluation.energyplus import PlantOptions
from ..evaluation.parallel import map_tasks
from ..evaluation.protocol import WorkItem, run_item, standard_controller
from .fitting import FREE_RUN_TARGET_K, TRAIN_MONTH, VALIDATION_DAYS

logger = logging.getLogger(__name__)

#: July training days of the closed-loop selection (weekdays: the narrow occupied band applies)
DEFAULT_SELECT_DAYS: tuple[tuple[int, int], ...] = ((7, 11), (7, 19), (7, 27))
#: seed of the selection cases' DR events (:func:`~torchrl_bldg.data.dr.evaluation_cases`' default)
SELECT_DR_SEED = 2026
#: the controller each candidate is judged by
SELECT_CONTROLLER = "mpc-rom"
SELECT_MODES: tuple[str, ...] = ("closed-loop", "free-run")
CLOSED_LOOP_RULE = (
    "closed-loop: among the methods whose worst-zone 24-h free-run RMSE on the excitation validation days is "
    f"<= {FREE_RUN_TARGET_K} K, the one whose MPC-ROM has the lowest mean daily cost on the EnergyPlus plant over the "
    "selection cases (July training days, each without DR and with a seeded DR event, the same for every method); "
    "when none meets the target, the lowest plant cost, with a warning"
)
HIGHER_ORDERS_NOTE = (
    "The env, every MPC (MPC-LIN too), the ROM ensemble (least-squares members of the shipped order) and the "
    "closed-loop re-identification (a least-squares refit of that order) take any order. `python -m "
    "analysis.rom_orders` runs each order's MPC-ROM on the plant over these selection cases."
)


def higher_orders_note(candidates: bool) -> str:
    """The fit report's sentence on the higher orders: whether they were ``auto`` candidates here
    (``--higher-orders``), then :data:`HIGHER_ORDERS_NOTE`."""
    first = (
        "The higher orders were candidates for rom.json here (`--higher-orders`)."
        if candidates
        else "The higher orders are not candidates for rom.json unless `--higher-orders` is given "
        "(`--rom-method ls-N-N` ships one by name)."
    )
    return f"{first} {HIGHER_ORDERS_NOTE}"


def parse_days(text: str) -> list[tuple[int, int]]:
    """``"7/11,7/19,7/27"`` → ``[(7, 11), (7, 19), (7, 27)]`` (``M/D`` or ``M-D``; ``ValueError`` otherwise)."""
    days = []
    for part in str(text).split(","):
        p = part.strip().replace("-", "/")
        try:
            m, d = (int(x) for x in p.split("/"))
        except ValueError:
            raise ValueError(f"selection day {part.strip()!r} is not MONTH/DAY (e.g. 7/11)") from None
        days.append((m, d))
    if not days:
        raise ValueError("no selection days given")
    return days


def check_days(ds: BuildingDataset, days: Sequence[tuple[int, int]]) -> list[tuple[int, int]]:
    """The selection days, checked: distinct, in the training month (:data:`~.fitting.TRAIN_MONTH`,
    never a test day of :data:`~.fitting.VALIDATION_DAYS`) and in the dataset. ``ValueError`` otherwise."""
    days = [(int(m), int(d)) for m, d in days]
    if not days:
        raise ValueError("--select-days: no days")
    if len(set(days)) != len(days):
        raise ValueError(f"--select-days: a day appears twice in {days}")
    di = day_index(ds.baseline)
    for m, d in days:
        if (m, d) in VALIDATION_DAYS:
            raise ValueError(f"--select-days: {m}/{d} is a test day (Aug 1–10); the selection uses training days only")
        if m != TRAIN_MONTH:
            raise ValueError(f"--select-days: {m}/{d} is not in the training month {TRAIN_MONTH}")
        if (m, d) not in di:
            raise ValueError(f"--select-days: {m}/{d} is not in the dataset")
    return days


def plant_options(ds: BuildingDataset, lead_days: int = 4) -> PlantOptions:
    """The dataset's plant (:meth:`PlantOptions.for_dataset`); its one-line error says that
    ``--select free-run`` chooses without the plant."""
    try:
        return PlantOptions.for_dataset(ds, lead_days=int(lead_days))
    except FileNotFoundError as e:
        raise FileNotFoundError(f"closed-loop ROM selection: {e}; or choose with --select free-run") from None
    except ValueError as e:
        raise ValueError(f"closed-loop ROM selection: {e}; or choose with --select free-run") from None


@dataclass
class SelectOptions:
    """Settings of the closed-loop selection.

    Attributes:
        days: July training days (each run without DR and with its seeded DR event).
        dr_seed: seed of the DR events.
        lead_days: rule-based days before each case on the plant (:class:`PlantOptions`).
        workers: processes running plant cases in parallel (1 = in this process).
        mpc_options: extra MPC-ROM options (``solver``, ``horizon``, …).
    """

    days: Sequence[tuple[int, int]] = DEFAULT_SELECT_DAYS
    dr_seed: int = SELECT_DR_SEED
    lead_days: int = 4
    workers: int = 1
    mpc_options: dict[str, Any] = field(default_factory=dict)

    def cases(self) -> list[EpisodeSpec]:
        """The selection cases: each day without DR and with its seeded event."""
        return evaluation_cases([tuple(d) for d in self.days], seed=int(self.dr_seed))


def _score_case(item: WorkItem) -> dict[str, Any]:
    """One candidate on one plant case → its daily totals (a failure is recorded, not raised)."""
    case = item.cases[0]
    rec: dict[str, Any] = {"case": case.label, "dr": case.dr is not None}
    t0 = time.perf_counter()
    try:
        res = run_item(item)[0]
    except Exception as e:  # noqa: BLE001 - a candidate whose plant run fails is reported and not chosen
        msg = str(e).splitlines()[0] if str(e) else ""
        rec.update({"error": f"{type(e).__name__}: {msg}", "wall_s": round(time.perf_counter() - t0, 1)})
        return rec
    t = res.totals
    rec.update(
        {
            "cost": float(t["cost"]),
            "energy_kwh": float(t["energy"]),
            "occupied_discomfort_Kh": float(t["occupied_discomfort_Kh"]),
            "dr_energy_above_limit_kwh": float(t["dr_energy_above_limit_kwh"]),
            "peak_power_kw": float(t["peak_power"]),
            "mpc_fallbacks": int(t.get("ctl_fallbacks", 0)),
            "wall_s": round(time.perf_counter() - t0, 1),
        }
    )
    return rec


def plant_costs(
    ds: BuildingDataset,
    candidates: Mapping[str, ARXParams],
    options: SelectOptions | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Every candidate's MPC-ROM on the plant over the selection cases.

    Returns the record stored in ``rom.json`` (``metrics["closed_loop"]``): ``days``,
    ``dr_seed``, ``lead_days``, ``cases`` (labels), ``controller``, ``solver``, ``wall_s`` and
    ``candidates``: ``{name: {"cases": [per-case totals or error], "mean_cost", "errors",
    "mpc_fallbacks", "wall_s"}}`` (``mean_cost`` NaN when a case failed).
    """
    from ..control import default_solver

    opt = options or SelectOptions()
    days = check_days(ds, opt.days)
    cases = opt.cases()
    plant = plant_options(ds, opt.lead_days)
    spec = standard_controller(SELECT_CONTROLLER, dict(opt.mpc_options) or None)
    names = list(candidates)
    items = [
        WorkItem(spec, [case], "energyplus", {"dataset": ds, "rom": candidates[n]}, plant)
        for n in names
        for case in cases
    ]
    t0 = time.perf_counter()

    def postfix(r: dict[str, Any]) -> str:
        return f"{r['case']}: " + (f"cost {r['cost']:.2f}" if "cost" in r else "failed")

    outs = map_tasks(
        _score_case,
        items,
        n_workers=max(1, int(opt.workers)),
        progress=progress,
        desc="closed-loop ROM selection (MPC-ROM on EnergyPlus)",
        postfix=postfix,
    )
    per: dict[str, Any] = {}
    for j, n in enumerate(names):
        recs = outs[j * len(cases) : (j + 1) * len(cases)]
        errors = [f"{r['case']}: {r['error']}" for r in recs if "error" in r]
        per[n] = {
            "cases": recs,
            "mean_cost": float(np.mean([r["cost"] for r in recs])) if not errors else float("nan"),
            "errors": errors,
            "mpc_fallbacks": int(sum(r.get("mpc_fallbacks", 0) for r in recs)),
            "wall_s": round(float(sum(r["wall_s"] for r in recs)), 1),
        }
    return {
        "days": [f"{m:02d}-{d:02d}" for m, d in days],
        "dr_seed": int(opt.dr_seed),
        "lead_days": int(opt.lead_days),
        "cases": [c.label for c in cases],
        "controller": f"{spec.name} {spec.options}, perfect forecasts from the dataset's baseline trace",
        "solver": default_solver() if not opt.mpc_options.get("solver") else str(opt.mpc_options["solver"]),
        "target_K": FREE_RUN_TARGET_K,
        "candidates": per,
        "wall_s": round(time.perf_counter() - t0, 1),
        "workers": max(1, int(opt.workers)),
    }


@dataclass
class Choice:
    """The closed-loop choice: ``chosen``, why each other candidate was not chosen, and a
    ``warning`` when no candidate met the free-run target."""

    chosen: str
    why_not: dict[str, str]
    warning: str | None = None


def choose_closed_loop(
    worst_free_run: Mapping[str, float], plant_cost: Mapping[str, float], target: float = FREE_RUN_TARGET_K
) -> Choice:
    """:data:`CLOSED_LOOP_RULE` on given numbers.

    Args:
        worst_free_run: ``{candidate: worst-zone free-run RMSE on the validation days [K]}``.
        plant_cost: ``{candidate: mean daily plant cost}`` (NaN/inf: its plant run failed).
        target: the free-run target [K].
    Ties in plant cost go to the smaller worst-zone free-run RMSE, then to the name.
    Raises ``RuntimeError`` when no candidate has a finite plant cost.
    """
    names = list(plant_cost)
    missing = [n for n in names if n not in worst_free_run]
    if missing:
        raise KeyError(f"no free-run RMSE for {missing}")
    scored = [n for n in names if np.isfinite(plant_cost[n])]
    if not scored:
        raise RuntimeError(
            "closed-loop ROM selection: no candidate completed its plant runs (see the errors in the report); "
            "use --select free-run"
        )
    meets = [n for n in scored if worst_free_run[n] <= target]
    pool = meets or scored
    chosen = min(pool, key=lambda n: (plant_cost[n], worst_free_run[n], n))
    why = {}
    for n in names:
        if n == chosen:
            continue
        if not np.isfinite(plant_cost[n]):
            why[n] = "its plant runs failed"
        elif meets and worst_free_run[n] > target:
            why[n] = f"misses the free-run target ({worst_free_run[n]:.3f} K > {target} K)"
        else:
            why[n] = f"costs more on the plant ({plant_cost[n]:.3f} vs {plant_cost[chosen]:.3f})"
    warning = None
    if not meets:
        warning = (
            f"no candidate meets the free-run target (<= {target} K per zone on the validation days): shipped the one "
            f"that controls the plant best, `{chosen}` (worst zone {worst_free_run[chosen]:.3f} K)"
        )
        logger.warning("ROM selection: %s", warning)
    return Choice(chosen, why, warning)


def report_lines(record: Mapping[str, Any], worst_free_run: Mapping[str, float], choice: Choice) -> list[str]:
    """The fit report's closed-loop section (markdown lines)."""
    per = record["candidates"]
    names = list(per)
    cases = list(record["cases"])
    lines = [
        "",
        "## Closed-loop selection (MPC-ROM on the EnergyPlus plant)",
        "",
        f"Each candidate's MPC-ROM ({record['controller']}; solver {record['solver']}) controls the EnergyPlus plant "
        f"on the July training days {', '.join(record['days'])}, each without DR and with a DR event of seed "
        f"{record['dr_seed']} (the same {len(cases)} cases for every candidate; {record['lead_days']} lead days under "
        "the rule-based controller before each), scored with the env's cost functions on the plant's trace. "
        f"Wall time {record['wall_s']:.0f} s for {len(names) * len(cases)} plant days "
        f"({record.get('workers', 1)} worker(s)).",
        "",
        "| method | worst zone free-run exc. [K] | "
        f"≤ {record['target_K']} K | mean daily plant cost | "
        + " | ".join(f"`{c}`" for c in cases)
        + " | MPC fallbacks | wall [s] |",
        "|---" * (6 + len(cases)) + "|",
    ]
    for n in names:
        p = per[n]
        w = worst_free_run[n]
        cells = [f"{r['cost']:.3f}" if "cost" in r else "failed" for r in p["cases"]]
        shipped = " (shipped)" if n == choice.chosen else ""
        mean = f"{p['mean_cost']:.3f}" if np.isfinite(p["mean_cost"]) else "—"
        lines.append(
            f"| `{n}`{shipped} | {w:.3f} | {'yes' if w <= record['target_K'] else 'no'} | {mean} | "
            + " | ".join(cells)
            + f" | {p['mpc_fallbacks']} | {p['wall_s']:.0f} |"
        )
    errors = [f"`{n}`: {e}" for n in names for e in per[n]["errors"]]
    if errors:
        lines += ["", "Plant runs that failed: " + "; ".join(errors) + "."]
    lines += [
        "",
        "Per case (energy [kWh] / occupied discomfort [K·h] / DR energy above the limit [kWh]):",
        "",
        "| method | " + " | ".join(f"`{c}`" for c in cases) + " |",
        "|---" * (1 + len(cases)) + "|",
    ]
    for n in names:
        cells = [
            (
                f"{r['energy_kwh']:.1f} / {r['occupied_discomfort_Kh']:.2f} / {r['dr_energy_above_limit_kwh']:.2f}"
                if "cost" in r
                else "failed"
            )
            for r in per[n]["cases"]
        ]
        lines.append(f"| `{n}` | " + " | ".join(cells) + " |")
    if choice.warning:
        lines += ["", f"**Warning:** {choice.warning}."]
    return lines


__all__ = [
    "CLOSED_LOOP_RULE",
    "Choice",
    "DEFAULT_SELECT_DAYS",
    "HIGHER_ORDERS_NOTE",
    "higher_orders_note",
    "SELECT_DR_SEED",
    "SELECT_MODES",
    "SelectOptions",
    "check_days",
    "choose_closed_loop",
    "parse_days",
    "plant_costs",
    "plant_options",
    "report_lines",
]
