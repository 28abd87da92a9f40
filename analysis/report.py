"""The evaluation report: ``analysis/report.md`` and ``analysis/results.json``.

Usage::

    python -m analysis.report --eval outputs/evaluate/<run> [--tracking-uri URI] [--out analysis]
        [--no-figures] [figure options of python -m analysis.figures]

``results.json`` = ``{"rom": {"<controller>": {"non_dr": <mean daily cost>, "dr": …}}, "energyplus":
{…}, "runs": {…MLflow run ids…}, "source": {…}, "ratios": {…}}``. The costs are recomputed from the
evaluation's ``traces.csv.gz`` and checked against its ``table_iii.csv`` (a mismatch is an error).
A learner evaluated with several training seeds (controllers ``<learner>#s<seed>``,
:func:`analysis.sources.split_seed`) is one row: the mean over its seeds, plus ``seeds``,
``per_seed``, ``ci95`` and ``ratio_to_mpc_rom`` / ``ratio_to_mpc_lin`` with their intervals
(:func:`analysis.stats.seed_summary`; then ``results.json`` also has ``statistics``, how the
intervals were made). The report holds Table III and the KPI table, the figures, and the paper's
comparisons (RL-PPO vs RL-ES, RL vs MPC-LIN, RL vs MPC-ROM, on each plant) measured against the
project goal (RL-PPO within 5 % of MPC-ROM and ahead of MPC-LIN, DR and non-DR, on both plants)
and the paper's ratios; every shortfall is stated as a generated sentence from the numbers. A goal
is "met" only when the whole interval is inside it, "not met" when the interval is wholly outside,
"undecided" otherwise (:func:`analysis.stats.goal_verdict`; a row without seeds is one value).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
from pathlib import Path
from typing import Any

import numpy as np

from torchrl_bldg.cli import run_main

from .ablations_report import md_section as ablations_section
from .compute_curve import md_section
from .plant import (
    md_rom_to_plant,
    plant_goal_sentences,
    plot_rounds,
    refit_mpc_sentences,
    structure_mpc_sentences,
)
from .sources import PLANT_LABEL, EvalRun, order_controllers, own_rom_traces, split_seed, table_from_traces
from .stats import BOOTSTRAP_SEED, CONFIDENCE, N_RESAMPLES, goal_verdict, has_seeds, interval, seed_summary

DEFAULT_OUT = Path(__file__).resolve().parent
DAY_TYPES = (("dr", "DR"), ("non_dr", "non-DR"))
#: the paper's Table III (RL-PPO, RL-ES, MPC-LIN, MPC-ROM; DR / non-DR mean daily cost)
PAPER_TABLE_III = {
    "RL-PPO": {"dr": 16.31, "non_dr": 16.50},
    "RL-ES": {"dr": 18.79, "non_dr": 17.28},
    "MPC-LIN": {"dr": 18.50, "non_dr": 17.70},
    "MPC-ROM": {"dr": 13.75, "non_dr": 15.26},
}
#: the ratios to MPC-ROM the issue quotes (rounded from the paper's Table III)
PAPER_RATIOS = {
    "RL-PPO": {"dr": 1.19, "non_dr": 1.08},
    "RL-ES": {"dr": 1.37, "non_dr": 1.13},
    "MPC-LIN": {"dr": 1.35, "non_dr": 1.16},
}
GOAL_GAP = 1.05  # RL-PPO / MPC-ROM <= 1.05
CLASSICAL = ("MPC-ROM", "MPC-LIN", "MPC-ROM-OF", "oracle", "rule-based")


def is_classical(name: str) -> bool:
    """An MPC, the oracle or rule-based, in any forecast mode (``MPC-ROM-OF (persistence)``)."""
    return str(name).split(" (")[0] in CLASSICAL


def learners(res: dict) -> tuple[str, ...]:
    """The learned policies evaluated (every controller that is not classical), in the report order."""
    names = {c for plant in ("rom", "energyplus") for c in res.get(plant, {})}
    return tuple(c for c in order_controllers(names) if not is_classical(c))


def check_against_table(ev: EvalRun, recomputed: dict, rtol: float = 1e-6) -> None:
    """Table III of the run folder must equal the recomputation from its traces."""
    for _, r in ev.table_iii.iterrows():
        got = recomputed.get(r["plant"], {}).get(r["controller"])
        if got is None:
            raise ValueError(
                f"{ev.folder}: table_iii.csv lists {r['plant']}/{r['controller']} but traces.csv.gz has no trace of it"
            )
        for k in ("non_dr", "dr"):
            a, b = float(r[k]), got[k]
            if not (math.isnan(a) and math.isnan(b)) and not math.isclose(a, b, rel_tol=rtol, abs_tol=1e-9):
                raise ValueError(
                    f"{ev.folder}: table_iii.csv {r['plant']}/{r['controller']}/{k} = {a} but the traces give {b}"
                )


def ratio(res: dict, plant: str, a: str, b: str, key: str) -> float | None:
    p = res.get(plant, {})
    if a not in p or b not in p:
        return None
    x, y = p[a][key], p[b][key]
    if not (np.isfinite(x) and np.isfinite(y)) or y == 0:
        return None
    return float(x / y)


def fmt_ratio(r: float | None) -> str:
    return "–" if r is None else f"{r:.3f}×"


def fmt_ci(v: float, ci: tuple[float, float] | None, fmt: str = "{:.3f}×") -> str:
    """``1.234×`` or, with an interval, ``1.234× [1.201–1.270]``."""
    s = fmt.format(v)
    return s if ci is None else f"{s} [{fmt.format(ci[0]).rstrip('×')}–{fmt.format(ci[1]).rstrip('×')}]"


def ratio_ci(res: dict, plant: str, a: str, b: str, key: str) -> tuple[float, float] | None:
    """The 95 % interval of ``a / b`` (b = MPC-ROM or MPC-LIN, a a learner with seeds), else None."""
    return interval(res, plant, a, key, ref=b) if b in ("MPC-ROM", "MPC-LIN") else None


def seed_note(res: dict, plant: str, a: str) -> str:
    """``"; mean of 3 seeds, 95 % interval"`` for a learner with seeds, else ``""``."""
    row = res.get(plant, {}).get(a)
    if not has_seeds(row):
        return ""
    n = len(row["seeds"])
    return f"; mean of {n} seeds, 95 % interval" if n > 1 else "; one seed, 95 % interval over the test cases"


def comparisons(res: dict) -> dict[str, Any]:
    """Every ratio the report states, per plant and day type (None where a controller is absent)."""
    out: dict[str, Any] = {}
    rls = learners(res)
    for plant in ("rom", "energyplus"):
        if plant not in res:
            continue
        p: dict[str, Any] = {}
        for key, _ in DAY_TYPES:
            d = {}
            for rl in rls + ("MPC-LIN", "rule-based", "oracle"):
                d[f"{rl}/MPC-ROM"] = ratio(res, plant, rl, "MPC-ROM", key)
            for rl in rls:
                d[f"{rl}/MPC-LIN"] = ratio(res, plant, rl, "MPC-LIN", key)
            d["RL-PPO/RL-ES"] = ratio(res, plant, "RL-PPO", "RL-ES", key)
            p[key] = {k: v for k, v in d.items() if v is not None}
        out[plant] = p
    return out


def goal_sentences(res: dict, comp: dict) -> list[str]:
    """Generated sentences: the goal (RL-PPO ≤ 1.05 × MPC-ROM and < MPC-LIN) on each plant/day type."""
    lines = []
    for plant in ("rom", "energyplus"):
        P = PLANT_LABEL[plant]
        if plant not in res:
            lines.append(
                f"- **{P}: not measured** — the evaluation run has no "
                f"{P} plant (run `python recipes/evaluate.py plant=both`)."
            )
            continue
        for key, label in DAY_TYPES:
            c = comp[plant][key]
            g = c.get("RL-PPO/MPC-ROM")
            if g is None:
                lines.append(
                    f"- {P}, {label} days: RL-PPO within 5 % of MPC-ROM — "
                    "**not measured** (needs both RL-PPO and MPC-ROM in the evaluation)."
                )
            else:
                ci = ratio_ci(res, plant, "RL-PPO", "MPC-ROM", key)
                lines.append(
                    f"- {P}, {label} days: RL-PPO within 5 % of MPC-ROM — "
                    f"**{goal_verdict(ci or g, upper=GOAL_GAP)}: {fmt_ci(g, ci)} vs ≤ {GOAL_GAP:.2f}×** "
                    f"(gap {100 * (g - 1):+.1f} %{seed_note(res, plant, 'RL-PPO')})."
                )
            dpc = {k: c[f"{k}/MPC-ROM"] for k in learners(res) if "DPC" in k and f"{k}/MPC-ROM" in c}
            if dpc:  # the DPC goal (best DPC pipeline within 5 % of MPC-ROM; best by its mean)
                best = min(dpc, key=dpc.get)
                ci = ratio_ci(res, plant, best, "MPC-ROM", key)
                lines.append(
                    f"- {P}, {label} days: best DPC pipeline ({best}) within 5 % of "
                    f"MPC-ROM — **{goal_verdict(ci or dpc[best], upper=GOAL_GAP)}: "
                    f"{fmt_ci(dpc[best], ci)}** (gap {100 * (dpc[best] - 1):+.1f} %{seed_note(res, plant, best)})."
                )
            o = c.get("oracle/MPC-ROM")
            if o is not None and plant == "rom":
                lines.append(
                    f"- {P}, {label} days: the shrinking-horizon oracle costs {o:.4f}× MPC-ROM "
                    f"(h = 48): MPC-ROM is {'at' if abs(o - 1) < 1e-3 else 'not at'} the oracle's bound."
                )
            elif o is not None:  # its plan is exact only for the ROM: on the plant it is no bound
                lines.append(
                    f"- {P}, {label} days: the oracle is no bound on the plant: it re-plans on "
                    "the ROM only every `mpc.oracle_resolve_every` steps and follows its plan "
                    f"open loop in between, so model mismatch accumulates: {o:.3f}× MPC-ROM."
                )
            l_ = c.get("RL-PPO/MPC-LIN")
            if l_ is None:
                lines.append(
                    f"- {P}, {label} days: RL-PPO ahead of MPC-LIN — **not measured** (needs both RL-PPO and MPC-LIN)."
                )
            else:
                ci = ratio_ci(res, plant, "RL-PPO", "MPC-LIN", key)
                lines.append(
                    f"- {P}, {label} days: RL-PPO ahead of MPC-LIN — "
                    f"**{goal_verdict(ci or l_, upper=1.0, strict=True)}: {fmt_ci(l_, ci)} vs < 1×** "
                    f"({100 * (l_ - 1):+.1f} %{seed_note(res, plant, 'RL-PPO')})."
                )
    return lines


PAPER_TOL = 0.005  # a ratio within ± this of the paper's (rounded to 0.01) is equal to it


def paper_word(r: float, ci: tuple[float, float] | None, paper: float) -> str:
    """How a ratio (or its interval) compares to the paper's: "better than" / "worse than" / "equal
    to" when the whole interval is below / above / within ± :data:`PAPER_TOL` of it, else
    "undecided against" (the goal rule, :func:`analysis.stats.goal_verdict`, on each region)."""
    v = ci or r
    if goal_verdict(v, upper=paper - PAPER_TOL, strict=True) == "met":
        return "better than"
    if goal_verdict(v, lower=paper + PAPER_TOL, strict=True) == "met":
        return "worse than"
    if goal_verdict(v, lower=paper - PAPER_TOL, upper=paper + PAPER_TOL) == "met":
        return "equal to"
    return "**undecided** against"


def paper_sentences(comp: dict, res: dict | None = None) -> list[str]:
    """The paper's ratios to MPC-ROM against ours (with their intervals where ``res`` has seeds)."""
    res = res or {}
    lines = []
    for plant, pc in comp.items():
        for name, rr in PAPER_RATIOS.items():
            for key, label in DAY_TYPES:
                r = pc[key].get(f"{name}/MPC-ROM")
                if r is None:
                    lines.append(
                        f"- {PLANT_LABEL[plant]}, {label}: {name}/MPC-ROM not measured (paper {rr[key]:.2f}×)."
                    )
                    continue
                ci = ratio_ci(res, plant, name, "MPC-ROM", key)
                lines.append(
                    f"- {PLANT_LABEL[plant]}, {label}: {name}/MPC-ROM = "
                    f"{fmt_ci(r, ci)} vs the paper's {rr[key]:.2f}× — {paper_word(r, ci, rr[key])} the paper."
                )
    return lines


def rl_sentences(res: dict, comp: dict) -> list[str]:
    lines = []
    for plant, pc in comp.items():
        P = PLANT_LABEL[plant]
        for key, label in DAY_TYPES:
            r = pc[key].get("RL-PPO/RL-ES")
            if r is not None:
                imp = 100 * (1 - r)
                paper = 100 * (1 - PAPER_TABLE_III["RL-PPO"][key] / PAPER_TABLE_III["RL-ES"][key])
                seeded = any(has_seeds(res[plant].get(k)) for k in ("RL-PPO", "RL-ES"))
                lines.append(
                    f"- {P}, {label}: PPO fine-tuning {'reduces' if imp > 0 else 'does not reduce'} "
                    f"RL-ES's cost: {imp:+.1f} % (paper: {paper:.1f} %)"
                    + ("; from the seed means, no interval." if seeded else ".")
                )
            for rl in learners(res):
                r = pc[key].get(f"{rl}/MPC-LIN")
                if r is not None:
                    ci = ratio_ci(res, plant, rl, "MPC-LIN", key)
                    v = goal_verdict(ci or r, upper=1.0, strict=True)
                    side = {"met": "ahead of", "not met": "behind"}.get(v)
                    lines.append(
                        f"- {P}, {label}: {rl} vs MPC-LIN {fmt_ci(r, ci)} — "
                        + (
                            f"{side} MPC-LIN by {abs(100 * (1 - r)):.1f} %{seed_note(res, plant, rl)}."
                            if side
                            else f"neither ahead of nor behind MPC-LIN: the interval holds 1× "
                            f"(mean {100 * (r - 1):+.1f} %{seed_note(res, plant, rl)})."
                        )
                    )
                r = pc[key].get(f"{rl}/MPC-ROM")
                if r is not None:
                    ci = ratio_ci(res, plant, rl, "MPC-ROM", key)
                    lines.append(
                        f"- {P}, {label}: {rl} vs MPC-ROM {fmt_ci(r, ci)} "
                        f"(gap {100 * (r - 1):+.1f} %{seed_note(res, plant, rl)})."
                    )
    # transfer: the learner whose cost grows least from the ROM to EnergyPlus
    if "rom" in res and "energyplus" in res:
        for key, label in DAY_TYPES:
            growth = {}
            for rl in learners(res) + ("MPC-ROM", "MPC-LIN"):
                if rl in res["rom"] and rl in res["energyplus"] and res["rom"][rl][key]:
                    growth[rl] = res["energyplus"][rl][key] / res["rom"][rl][key]
            if growth:
                lines.append(
                    f"- ROM → EnergyPlus, {label}: cost ratio EnergyPlus/ROM "
                    + ", ".join(f"{k} {v:.3f}×" for k, v in growth.items())
                    + "."
                )
            lg = {k: v for k, v in growth.items() if not is_classical(k) and k != "RL-ES"}
            if "RL-PPO" in lg and len(lg) > 1:
                best = min(lg, key=lg.get)
                lines.append(
                    f"- {label}: **{best}** transfers best to EnergyPlus among the learners "
                    f"(smallest cost growth: {', '.join(f'{k} {v:.3f}×' for k, v in lg.items())})."
                )
    return lines


def controller_lines(ev: EvalRun) -> list[str]:
    """Where each evaluated controller came from (``controllers.json``) and the MPC settings."""
    L = ["## Controllers evaluated", ""]
    for name, rec in (ev.controllers or {}).items():
        if rec.get("kind") == "policy":
            where = (
                f"policy `{rec.get('uri')}`"
                + (f", registered `{rec['model']}` version {rec['version']}" if rec.get("model") else "")
                + (
                    f", MLflow run `{rec['run_id']}`"
                    if rec.get("run_id")
                    else ", no MLflow run (a local policy folder)"
                )
            )
        else:
            opts = rec.get("options") or {}
            where = f"`{rec.get('source')}`" + (f" ({', '.join(f'{k}={v}' for k, v in opts.items())})" if opts else "")
        L.append(f"- **{name}**: {where}")
    cfg_path = ev.folder / "config.yaml"
    if cfg_path.is_file():
        import yaml

        h = ((yaml.safe_load(cfg_path.read_text()) or {}).get("mpc") or {}).get("horizon")
        if (
            h is not None
            and int(h) != 48
            and any((r.get("source") or "").startswith("mpc") for r in ev.controllers.values())
        ):
            L.append(
                f"- Note: MPC ran at horizon {h}, **not the paper's 48** — its numbers are not the paper's baseline."
            )
    return L if len(L) > 2 else []


def md_table_iii(res: dict, plant: str) -> str:
    """Table III of one plant; where a learner has seeds, a ``seeds`` column and each of its cells
    as ``mean [95 % interval]`` (its ratios' intervals paired by test case, :mod:`analysis.stats`)."""
    p = res[plant]
    names = order_controllers(p)
    ref = p.get("MPC-ROM")
    seeded = any(has_seeds(p[n]) for n in names)
    head = ["controller"] + (["seeds"] if seeded else []) + ["DR", "non-DR", "DR / MPC-ROM", "non-DR / MPC-ROM"]
    lines = ["| " + " | ".join(head) + " |", "|" + "|".join("---" for _ in head) + "|"]
    for n in names:
        row = p[n]
        cells = [n]
        if seeded:
            cells.append(str(len(row["seeds"])) if has_seeds(row) else ("–" if is_classical(n) else "1"))
        for k in ("dr", "non_dr"):
            cells.append(fmt_ci(row[k], interval(res, plant, n, k), "{:.2f}"))
        for k in ("dr", "non_dr"):
            cells.append(fmt_ci(row[k] / ref[k], ratio_ci(res, plant, n, "MPC-ROM", k)) if ref else "–")
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def md_per_seed(res: dict) -> str:
    """Per-seed mean daily cost of every learner with seeds (plant, learner, seed, DR, non-DR)."""
    lines = ["| plant | learner | seed | DR | non-DR |", "|---|---|---|---|---|"]
    for plant in ("rom", "energyplus"):
        for n in order_controllers(res.get(plant, {})):
            row = res[plant][n]
            if has_seeds(row):
                for i, s in enumerate(row["seeds"]):
                    dr, nd = row["per_seed"]["dr"][i], row["per_seed"]["non_dr"][i]
                    lines.append(f"| {PLANT_LABEL[plant]} | {n} | {s} | {dr:.2f} | {nd:.2f} |")
    return "\n".join(lines) + "\n"


STATISTICS = {
    "interval": f"{100 * CONFIDENCE:.0f} % percentile bootstrap (scipy.stats.bootstrap)",
    "resampling": (
        "stratified by day type (DR / non-DR); two levels: training seeds with replacement, then "
        "each resampled seed's test cases with replacement; ratios to MPC-ROM / MPC-LIN paired by test case"
    ),
    "n_resamples": N_RESAMPLES,
    "seed": BOOTSTRAP_SEED,
    "goal_rule": "met when the whole interval is inside the goal, not met when wholly outside, else undecided",
}


def training_runs(tracking_uri: str | None, figure_info: dict) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for fig in figure_info.values():
        for k, v in (fig.get("runs") or {}).items():
            if v:
                out[k] = v
    return out


#: the training-run selections of the figures, as their command-line options
RUN_OPTIONS = {
    "two_stage_run": "--two-stage-run",
    "es_finetune_runs": "--es-finetune-runs",
    "dpc_runs": "--dpc-runs",
    "ppo_scratch_runs": "--ppo-scratch-runs",
}


def _command(eval_dir, figure_kwargs: dict[str, Any] | None, own_rom: list | None = None) -> str:
    """The command that regenerates this report: ``--eval`` and the run ids it was given (without
    them the figures take the newest runs of the store, which may be others by then)."""
    parts = ["python -m analysis.report", f"--eval {eval_dir}"] + (
        [f"--own-rom {' '.join(map(str, own_rom))}"] if own_rom else []
    )
    for k, opt in RUN_OPTIONS.items():
        ids = (figure_kwargs or {}).get(k)
        if ids:
            parts.append(f"{opt} {' '.join(ids) if isinstance(ids, (list, tuple)) else ids}")
    return " ".join(parts)


def build(
    eval_dir, out=DEFAULT_OUT, tracking_uri=None, figures=True, figure_kwargs=None, own_rom=None
) -> dict[str, Any]:
    """Write ``report.md`` and ``results.json`` into ``out``; returns the results dict. Every input is
    read and checked (its traces too) before ``out`` is created."""
    out = Path(out)
    ev = EvalRun.load(eval_dir)
    own_traces, own_where = own_rom_traces(ev, own_rom)
    rec = table_from_traces(ev.traces)
    check_against_table(ev, rec)
    out.mkdir(parents=True, exist_ok=True)
    fig_info: dict[str, Any] = {}
    if figures:
        from .figures import make_figures

        fig_info = make_figures(eval_dir, out / "figures", tracking_uri, **(figure_kwargs or {}))
    runs = {
        **(ev.results.get("runs") or {}),
        **{f"training.{k}": v for k, v in training_runs(tracking_uri, fig_info).items()},
    }
    res = seed_summary(ev.traces, {p: rec[p] for p in ("rom", "energyplus") if p in rec}, own_traces)
    seeded = {n: row["seeds"] for p in res.values() for n, row in p.items() if has_seeds(row)}
    results = {
        **res,
        "runs": runs,
        "source": {
            "eval_dir": str(Path(eval_dir).resolve()),
            "evaluate_run_id": ev.eval_run_id,
            "n_cases": len(ev.cases),
        },
    }
    if own_traces is not None:
        own = seed_summary(own_traces, {"rom": table_from_traces(own_traces)["rom"]})["rom"]
        results["own_rom"] = {
            n: {k: row[k] for k in ("non_dr", "dr", "seeds", "ci95") if k in row}
            | {"dataset": sorted({own_where[c] for c in own_where if split_seed(c)[0] == n})}
            for n, row in own.items()
        }
    comp = comparisons(res)
    results["ratios"] = comp
    if figures:
        fig_info["plant_refine_rounds"] = plot_rounds(res, out / "figures" / "plant_refine_rounds.png")
    if seeded:
        results["statistics"] = STATISTICS
    tmp = out / "results.json.tmp"
    tmp.write_text(json.dumps(results, indent=1, ensure_ascii=False) + "\n")
    tmp.replace(out / "results.json")

    L: list[str] = ["# Evaluation report", ""]
    L.append(
        f"Generated by `{_command(eval_dir, figure_kwargs, own_rom)}` from the evaluation run folder `{eval_dir}` "
        f"(MLflow evaluation run `{ev.eval_run_id}`), {len(ev.cases)} cases "
        f"({sorted({(c['month'], c['day']) for c in ev.cases})} × with/without DR). "
        "Every cost below is the mean daily cost recomputed from `traces.csv.gz` (equal to the run's `table_iii.csv`). "
        "Absolute costs differ from the paper (different building data); the ratios are what compare."
    )
    if seeded:
        L += [
            "",
            "Learners with several training seeds (controllers `<learner>#s<seed>`): "
            + ", ".join(f"{n} (seeds {', '.join(map(str, s))})" for n, s in seeded.items())
            + f". Their costs and ratios are the mean over the seeds with a {100 * CONFIDENCE:.0f} % interval "
            "`[low–high]` from a stratified bootstrap (per day type: seeds resampled with replacement, then "
            f"each resampled seed's test cases; {N_RESAMPLES:,} resamples, seed {BOOTSTRAP_SEED}; the ratios "
            "to MPC-ROM / MPC-LIN paired by test case). A goal is **met** only when the whole interval is "
            "inside it, **not met** when it is wholly outside, **undecided** otherwise.",
        ]
    L.append("")
    L += controller_lines(ev)
    L.append("")
    L.append("## Goal (RL-PPO within 5 % of MPC-ROM and ahead of MPC-LIN, DR and non-DR, both plants)")
    L.append("")
    L += goal_sentences(res, comp)
    L.append("")
    L += ["## On the EnergyPlus plant: the best learner against the plant goals", ""]
    L += plant_goal_sentences(res, learners(res)) + refit_mpc_sentences(res)
    L += structure_mpc_sentences(res, learners(res)) + [""]
    if "rom" in res and "energyplus" in res:
        L += ["## ROM → EnergyPlus (each controller's plant cost over its ROM cost, same cases)", ""]
        L += [md_rom_to_plant({**res, "own_rom": results.get("own_rom", {})})]
    for plant in ("rom", "energyplus"):
        if plant in res:
            L += [f"## Table III — {PLANT_LABEL[plant]} plant (mean daily cost)", "", md_table_iii(res, plant)]
    if seeded:
        L += ["## Per-seed mean daily cost", "", md_per_seed(res)]
    rl = rl_sentences(res, comp) or [
        "- none computable: the evaluation needs RL-PPO / RL-ES with MPC-ROM or MPC-LIN (controllers evaluated: "
        + ", ".join(ev.controller_names())
        + ")."
    ]
    L += ["## Comparisons the paper makes", ""] + rl + [""]
    L += (
        [
            "## Against the paper's ratios (PPO/MPC-ROM 1.19 DR, 1.08 "
            "non-DR; ES/MPC-ROM 1.37 / 1.13; MPC-LIN/MPC-ROM 1.35 / 1.16)",
            "",
        ]
        + paper_sentences(comp, res)
        + [""]
    )
    curve = out / "compute_curve.json"  # python -m analysis.compute_curve (make compute-curve)
    if curve.is_file():
        L += md_section(json.loads(curve.read_text()), "figures/compute_curve.png")
    ablations = out / "ablations.json"  # python -m analysis.ablations table
    if ablations.is_file():
        L += ablations_section(json.loads(ablations.read_text()))
    kmd = ev.folder / "kpis.md"
    if kmd.is_file():
        L += ["## KPIs (mean per day; K·h, kWh, kW, s)", "", kmd.read_text(), ""]
    if fig_info:
        L += ["## Figures", ""]
        for name, f in fig_info.items():
            if f.get("path"):
                rel = os.path.relpath(f["path"], out)
                srcs = ", ".join(f"{k}: {v}" for k, v in (f.get("runs") or {}).items() if v) or "evaluation traces"
                L += [f"### {name}", "", f"![{name}]({rel})", "", f"Source: {srcs}.", ""] + figure_findings(name, f)
            else:
                L += [f"### {name}", "", f"Not drawn: {f['skipped']}.", ""]
    L += (
        ["## MLflow runs behind these numbers", ""]
        + [f"- `{k}`: {', '.join(v) if isinstance(v, list) else v}" for k, v in runs.items()]
        + [""]
    )
    (out / "report.md").write_text("\n".join(L))
    return results


def figure_findings(name: str, info: dict[str, Any]) -> list[str]:
    """Measured sentences under a figure (from the numbers the figure was drawn from)."""
    if name != "fig3_ppo_scratch" or not info.get("best_val_cost"):
        return []
    budget = info["budget"]  # per num_envs, written with best_val_cost by figures.fig3_ppo_scratch
    parts = [
        f"{n} env{'s' if n != '1' else ''} per batch {v:.1f} ({budget[n]['env_steps']:,} env steps)"
        for n, v in sorted(info["best_val_cost"].items(), key=lambda kv: int(kv[0]))
    ]
    wall = {b["max_wall_time_s"] for b in budget.values()}
    lr = {b["actor_lr"] for b in budget.values()} - {None}
    how = (
        "wall-time budget " + "/".join(sorted(str(w) for w in wall)) + " s per run"
        if None not in wall
        else "env-step budget"
    )
    if lr:
        how += ", actor lr " + "/".join(sorted(str(x) for x in lr))
    line = f"Best validation cost of PPO from scratch ({how}): " + "; ".join(parts) + "."
    ref = info.get("two_stage_ppo_best")
    if ref is not None:
        best = min(info["best_val_cost"].values())
        line += (
            f" The two-stage ES→PPO run reached {ref:.1f} on the same validation "
            f"protocol: the best from-scratch run is {best / ref:.2f}× that."
        )
    return [line, ""]


def main(argv=None) -> int:
    from .figures import add_common_args

    ap = argparse.ArgumentParser(prog="python -m analysis.report", description=__doc__.split("\n\n")[0])
    add_common_args(ap)
    ap.add_argument(
        "--out", default=str(DEFAULT_OUT), help="folder of report.md, results.json and figures/ (default: %(default)s)"
    )
    ap.add_argument("--no-figures", action="store_true", help="tables and comparisons only")
    ap.add_argument(
        "--own-rom",
        nargs="*",
        default=None,
        help="evaluation runs (plant=rom, the same cases) of learners on the ROM each was trained on "
        "(env.dataset=<its dataset>): their plant/ROM ratio then uses that ROM instead of the shipped one",
    )
    a = ap.parse_args(argv)
    fk = {k: getattr(a, k) for k in (*RUN_OPTIONS, "controller", "day", "plant")}
    try:
        build(a.eval, a.out, a.tracking_uri, figures=not a.no_figures, figure_kwargs=fk, own_rom=a.own_rom)
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {Path(a.out) / 'report.md'} and {Path(a.out) / 'results.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
