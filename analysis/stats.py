"""Results over training seeds: the seed summary of an evaluation, its bootstrap intervals, and
the rule that turns an interval into a verdict on a goal.

An evaluation may hold several training seeds of one learner, named ``<learner>#s<seed>``
(:func:`analysis.sources.split_seed`). Each learner with seeds becomes one row per plant: the mean
over its seeds of the mean daily cost, per day type (DR / non-DR), the per-seed values, and a
95 % interval from a **stratified two-level bootstrap** (:func:`stratified_bootstrap_ci`): the
seeds are resampled with replacement, and within each resampled seed its test cases are
resampled with replacement, separately for each day type (the strata). The ratio of the learner
to MPC-ROM (and to MPC-LIN) gets its interval from the same resampling, paired by test case: the
MPC's cost is averaged over the same resampled cases (the MPCs are deterministic, one value per
case, so the cases are their only variation, and the pairing removes the day-to-day variation
both share). Rows without seeds keep their single value.
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import pandas as pd

from .sources import daily_costs, split_seed

CONFIDENCE = 0.95
N_RESAMPLES = 9999
BOOTSTRAP_SEED = 0  # fixed: the interval is reproducible
DAY_TYPE_FLAG = {"non_dr": 0, "dr": 1}
#: the deterministic references each learner is divided by (results.json key → controller)
REFERENCES = {
    "ratio_to_mpc_rom": "MPC-ROM",
    "ratio_to_mpc_lin": "MPC-LIN",
    "ratio_to_mpc_rom_of": "MPC-ROM-OF",
}
#: results.json key of a learner's EnergyPlus cost over its own ROM cost (same seeds, same cases)
PLANT_OVER_ROM = "ratio_energyplus_to_rom"


def stratified_bootstrap_ci(
    costs,
    reference=None,
    *,
    confidence: float = CONFIDENCE,
    n_resamples: int = N_RESAMPLES,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[float, tuple[float, float]]:
    """``(point, (lo, hi))``: the mean over seeds of the mean over cases of ``costs`` and its
    percentile bootstrap interval — or, with ``reference``, the ratio of that mean to the mean of
    ``reference`` over the same cases.

    Args:
        costs: ``(n_seeds, n_cases)`` daily costs of one learner on one day type (one stratum):
            row = training seed, column = test case (the same cases for every seed).
        reference: ``(n_cases,)`` daily costs of a deterministic controller on the same cases
            (e.g. MPC-ROM), or ``(n_seeds, n_cases)`` costs paired by seed and case (e.g. the
            same policies on the other plant), or None.

    The scheme is two-level (as rliable's stratified bootstrap over runs, with the cases as a
    second level): a resample draws ``n_seeds`` seeds with replacement and, for each drawn seed,
    ``n_cases`` of its cases with replacement; its statistic is the mean over the drawn seeds of
    each seed's mean over its drawn cases (with ``reference``: the sum of those seed means over
    the sum of the reference's means over the same drawn cases, a paired ratio of means).
    :func:`scipy.stats.bootstrap` (percentile method, ``rng`` seeded with ``seed``) does the outer
    level: its data are the seed indices; the statistic it is given does the inner level, the
    case draws of each resampled seed, with its own generator seeded from ``seed`` — so the
    interval is reproducible. With one seed the outer level is the identity and scipy resamples
    the cases directly; with one seed and one case the interval is the point. The percentile
    method only (BCa's jackknife would call the statistic on leave-one-out samples whose inner
    draws are random, and the method assumes a deterministic statistic).
    """
    from scipy.stats import bootstrap

    x = np.asarray(costs, dtype=np.float64)
    x = x[None, :] if x.ndim == 1 else x
    if x.ndim != 2:
        raise ValueError(f"costs: expected (n_seeds, n_cases), got shape {x.shape}")
    n_seeds, n_cases = x.shape
    ref = None if reference is None else np.asarray(reference, dtype=np.float64)
    if ref is not None and ref.shape not in ((n_cases,), (n_seeds, n_cases)):
        raise ValueError(f"reference: shape {ref.shape}; costs {x.shape} need ({n_cases},) or {x.shape}")
    if n_seeds == 0 or n_cases == 0:
        return math.nan, (math.nan, math.nan)
    point = float(x.mean()) if ref is None else float(x.mean() / ref.mean())

    def value(seeds: np.ndarray, cases: np.ndarray) -> np.ndarray:
        """``seeds`` ``(B, S)``, ``cases`` ``(B, S, C)`` → the statistic of each of the B resamples."""
        m = x[seeds[..., None], cases].mean(-1)  # (B, S): each drawn seed's mean over its drawn cases
        if ref is None:
            return m.mean(-1)
        r = ref[cases] if ref.ndim == 1 else ref[seeds[..., None], cases]  # paired by case (and seed)
        return m.sum(-1) / r.mean(-1).sum(-1)

    inner = np.random.default_rng([seed, 1])
    if n_seeds >= 2:
        data = (np.arange(n_seeds),)

        def statistic(idx, axis=-1):
            idx = np.moveaxis(np.asarray(idx), axis, -1)
            flat = idx.reshape(-1, n_seeds)
            cases = inner.integers(0, n_cases, size=(*flat.shape, n_cases))
            return value(flat, cases).reshape(idx.shape[:-1])

    elif n_cases >= 2:
        data = (np.arange(n_cases),)

        def statistic(idx, axis=-1):
            idx = np.moveaxis(np.asarray(idx), axis, -1)
            cases = idx.reshape(-1, 1, n_cases)
            return value(np.zeros(cases.shape[:2], dtype=int), cases).reshape(idx.shape[:-1])

    else:
        return point, (point, point)
    r = bootstrap(
        data,
        statistic,
        n_resamples=n_resamples,
        batch=1000,
        vectorized=True,
        method="percentile",
        confidence_level=confidence,
        rng=np.random.default_rng(seed),
    )
    lo, hi = float(r.confidence_interval.low), float(r.confidence_interval.high)
    return point, (lo, hi)


# ============================================================================ the goal rule
def goal_verdict(ci, *, upper: float | None = None, lower: float | None = None, strict: bool = False) -> str:
    """The verdict of an interval on a goal region ``lower ≤ x ≤ upper`` (``<`` with ``strict``;
    a missing bound is open): **"met"** when the whole interval ``ci = (lo, hi)`` lies inside
    the region, **"not met"** when it lies wholly outside, **"undecided"** otherwise (it
    straddles a bound). A single value ``x`` (a row without seeds) is the interval ``(x, x)``,
    so it is met or not met. An interval with a NaN end decides nothing ("undecided").

    >>> goal_verdict((1.00, 1.04), upper=1.05), goal_verdict((1.06, 1.2), upper=1.05)
    ('met', 'not met')
    >>> goal_verdict((1.01, 1.09), upper=1.05), goal_verdict(0.99, upper=1.0, strict=True)
    ('undecided', 'met')
    """
    if upper is None and lower is None:
        raise ValueError("goal_verdict: give the goal's upper and/or lower bound")
    lo, hi = (ci, ci) if np.ndim(ci) == 0 else ci
    lo, hi = float(lo), float(hi)
    if math.isnan(lo) or math.isnan(hi):
        return "undecided"
    if lo > hi:
        raise ValueError(f"goal_verdict: interval ({lo}, {hi}) has low > high")

    def inside(v: float) -> bool:
        return (upper is None or (v < upper if strict else v <= upper)) and (
            lower is None or (v > lower if strict else v >= lower)
        )

    if inside(lo) and inside(hi):  # the region is an interval: both ends inside → all inside
        return "met"
    above = upper is not None and (lo >= upper if strict else lo > upper)
    below = lower is not None and (hi <= lower if strict else hi < lower)
    return "not met" if above or below else "undecided"


# ============================================================================ the seed summary
def _case_matrix(d: pd.DataFrame, names: Sequence[str], where: str) -> np.ndarray:
    """``(len(names), n_cases)`` daily costs of ``names`` on the cases of ``d`` (one plant and
    day type), columns = the cases in sorted label order; every name must have every case."""
    piv = d.pivot_table(index="controller", columns="case", values="cost", aggfunc="sum")
    piv = piv.reindex(list(names))
    if piv.isna().any().any():
        miss = {n: sorted(piv.columns[piv.loc[n].isna()]) for n in names if piv.loc[n].isna().any()}
        raise ValueError(f"{where}: not every controller ran the same test cases (missing: {miss})")
    return piv.sort_index(axis=1).to_numpy(dtype=np.float64)


def seed_groups(names) -> dict[str, list[tuple[int | None, str]]]:
    """``{learner: [(seed, controller name), …]}`` (seeds ascending; ``[(None, name)]`` for a
    row without seeds). A learner named both with and without ``#s<seed>`` is an error."""
    groups: dict[str, list[tuple[int | None, str]]] = {}
    for n in dict.fromkeys(names):
        learner, s = split_seed(n)
        groups.setdefault(learner, []).append((s, n))
    for learner, g in groups.items():
        if len(g) > 1 and any(s is None for s, _ in g):
            raise ValueError(
                f"controllers {[n for _, n in g]}: {learner!r} appears with and without a seed "
                f"(name every seed '{learner}#s<seed>')"
            )
        g.sort(key=lambda t: -1 if t[0] is None else t[0])
    return groups


def seed_summary(
    traces: pd.DataFrame,
    single: dict[str, dict[str, dict[str, float]]],
    own_rom_traces: pd.DataFrame | None = None,
    **bootstrap_kw: Any,
) -> dict[str, dict[str, dict[str, Any]]]:
    """``{plant: {row: {...}}}``, one row per learner and per controller without seeds.

    ``single`` is :func:`analysis.sources.table_from_traces` (per controller name); a row without
    seeds is its entry unchanged (``{"non_dr", "dr"}``). A learner with seeds (controllers
    ``<learner>#s<seed>``) becomes::

        {"non_dr": mean over seeds, "dr": …, "seeds": [0, 1, 2],
         "per_seed": {"non_dr": [per-seed mean daily cost, …], "dr": […]},
         "ci95": {"non_dr": [lo, hi], "dr": [lo, hi]},
         "ratio_to_mpc_rom": {"non_dr": ratio of means, "dr": …, "ci95": {"non_dr": [lo, hi], "dr": …}},
         "ratio_to_mpc_lin": {…}, "ratio_to_mpc_rom_of": {…},  # each MPC evaluated on the plant
         "ratio_energyplus_to_rom": {…, "reference": "shipped ROM" | "own ROM"}}
             # EnergyPlus rows: the same seeds' cost on the ROM as reference

    with the intervals of :func:`stratified_bootstrap_ci` (``bootstrap_kw``: its keywords). The ROM
    reference of a learner is its cost on Table III's ROM plant (the dataset's ROM), or, when
    ``own_rom_traces`` (ROM-plant traces of evaluations on other ROMs, the same cases) have every
    seed of it, its cost on the ROM it was trained on ("own ROM").
    """
    d = daily_costs(traces)
    d_own = daily_costs(own_rom_traces) if own_rom_traces is not None and len(own_rom_traces) else None
    out: dict[str, dict[str, dict[str, Any]]] = {}
    for plant, rows in single.items():
        dp = d[d["plant"] == plant]
        p: dict[str, dict[str, Any]] = {}
        for learner, g in seed_groups(rows).items():
            if g[0][0] is None:  # no seeds: the single row as it is
                p[learner] = rows[g[0][1]]
                continue
            names = [n for _, n in g]
            row: dict[str, Any] = {"non_dr": math.nan, "dr": math.nan, "seeds": [s for s, _ in g]}
            row["per_seed"] = {k: [rows[n][k] for n in names] for k in DAY_TYPE_FLAG}
            row["ci95"] = {}
            ratios: dict[str, dict[str, Any]] = {}
            for k, flag in DAY_TYPE_FLAG.items():
                dk = dp[dp["has_dr"] == flag]
                if dk.empty:
                    row["ci95"][k] = [math.nan, math.nan]
                    continue
                refs = [r for r in REFERENCES.values() if r in set(dk["controller"]) and r in rows]
                m = _case_matrix(dk, names + refs, f"{plant}/{learner}/{k}")
                x = m[: len(names)]
                row[k], ci = stratified_bootstrap_ci(x, **bootstrap_kw)
                row["ci95"][k] = list(ci)
                for key, ref in REFERENCES.items():
                    if ref in refs:
                        r, rci = stratified_bootstrap_ci(x, m[len(names) + refs.index(ref)], **bootstrap_kw)
                        ratios.setdefault(key, {"ci95": {}})
                        ratios[key][k] = r
                        ratios[key]["ci95"][k] = list(rci)
            own = d_own is not None and all(n in set(d_own["controller"]) for n in names)
            if plant == "energyplus" and ("rom" in single or own):  # the same policies on a ROM, same cases
                dr_ = d_own[d_own["plant"] == "rom"] if own else d[d["plant"] == "rom"]
                for k, flag in DAY_TYPE_FLAG.items():
                    dk, rk = dp[dp["has_dr"] == flag], dr_[dr_["has_dr"] == flag]
                    if dk.empty or rk.empty or not all(n in set(rk["controller"]) for n in names):
                        continue
                    x = _case_matrix(dk, names, f"{plant}/{learner}/{k}")
                    r, rci = stratified_bootstrap_ci(x, _case_matrix(rk, names, f"rom/{learner}/{k}"), **bootstrap_kw)
                    ratios.setdefault(PLANT_OVER_ROM, {"ci95": {}})
                    ratios[PLANT_OVER_ROM][k] = r
                    ratios[PLANT_OVER_ROM]["ci95"][k] = list(rci)
            for key in (*REFERENCES, PLANT_OVER_ROM):  # key order: non_dr, dr, ci95
                if key in ratios:
                    row[key] = {k: ratios[key].get(k, math.nan) for k in DAY_TYPE_FLAG} | {"ci95": ratios[key]["ci95"]}
            if PLANT_OVER_ROM in row:
                row[PLANT_OVER_ROM]["reference"] = "own ROM" if own else "shipped ROM"
            p[learner] = row
        out[plant] = p
    return out


def has_seeds(row: dict[str, Any] | None) -> bool:
    """Whether a results row is a learner over several seeds (``seeds`` / ``ci95`` present)."""
    return bool(row) and "seeds" in row


def interval(res: dict, plant: str, a: str, key: str, ref: str | None = None) -> tuple[float, float] | None:
    """The 95 % interval of row ``a``'s cost (``ref`` None) or of its ratio to ``ref``
    (MPC-ROM / MPC-LIN) on ``plant`` / day type ``key``; None for a row without seeds."""
    row = (res.get(plant) or {}).get(a)
    if not has_seeds(row):
        return None
    if ref is None:
        ci = row["ci95"].get(key)
    else:
        rk = PLANT_OVER_ROM if ref == PLANT_OVER_ROM else next((k for k, v in REFERENCES.items() if v == ref), None)
        ci = ((row.get(rk) or {}).get("ci95") or {}).get(key) if rk else None
    return None if ci is None else (float(ci[0]), float(ci[1]))
