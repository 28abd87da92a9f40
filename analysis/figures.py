"""The paper's figures from MLflow runs and an evaluation run folder (matplotlib, Agg).

Usage::

    python -m analysis.figures --eval outputs/evaluate/<run> [--tracking-uri URI] [--out analysis/figures]
        [--two-stage-run ID] [--es-finetune-runs ID ...] [--dpc-runs ID ...] [--ppo-scratch-runs ID ...]
        [--controller RL-PPO] [--day 8-2] [--plant rom]

==================  =========================================================================
file                source
==================  =========================================================================
``fig2_two_stage``  MLflow: two-stage parent (``bldg-two-stage``) → ES and PPO child runs,
                    ``val/cost_dr`` / ``val/cost_nodr`` vs env steps; ES fine-tuning runs
                    (``bldg-es`` with ``init_policy``) and DPC runs (``bldg-dpc``) when present
``fig3_ppo_scratch`` MLflow: ``bldg-ppo`` runs tagged ``init = scratch``, one curve per ``ppo.num_envs``
``fig5_day_profile`` ``traces.csv.gz``: one controller, one test day, with and without its DR event
``fig6_controllers`` ``traces.csv.gz``: daily cost per controller and test day (DR / non-DR)
``rom_vs_energyplus`` ``table_iii.csv``: mean daily cost per controller on both plants
==================  =========================================================================

A figure whose source is absent is skipped with the reason (returned and printed). Several
training seeds: runs of one stage that differ only in their ``seed`` param are one curve of Fig. 2,
their mean with a min–max band (:func:`analysis.sources.group_seeds`); a learner evaluated with
seeds (controllers ``<learner>#s<seed>``) is one bar of Fig. 6 / ROM vs EnergyPlus, the seed mean
with a min–max error bar; Fig. 5 draws one seed (``--controller RL-PPO``: the lowest).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from torchrl_bldg.cli import run_main

from .sources import (  # noqa: E402
    PLANT_LABEL,
    EvalRun,
    Runs,
    daily_costs,
    group_seeds,
    order_controllers,
    param,
    run_label,
    seed_of,
    split_seed,
)

DEFAULT_OUT = Path(__file__).resolve().parent / "figures"
DPI = 120
ZONE_NAMES = ("1 south", "2 east", "3 north", "4 west", "5 core")


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, bbox_inches="tight")
    plt.close(fig)
    return path


def _log_if_wide(ax, values) -> None:
    v = np.asarray([x for x in values if np.isfinite(x) and x > 0])
    if len(v) and v.max() / v.min() > 30:
        ax.set_yscale("log")


# ============================================================================ Fig. 2
def seed_curve(hists: list[pd.DataFrame]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """``(step, mean, low, high)`` over the seeds' curves ``hists`` (``step, value`` each): each
    curve linearly interpolated onto the union of their steps where all of them are defined (the
    common step range), the mean and the min–max band over the seeds. None without a common range."""
    hs = [h for h in hists if not h.empty]
    if not hs:
        return None
    a, b = max(h["step"].min() for h in hs), min(h["step"].max() for h in hs)
    grid = np.unique(np.concatenate([h["step"].to_numpy() for h in hs]))
    grid = grid[(grid >= a) & (grid <= b)]
    if not len(grid):
        return None
    y = np.stack([np.interp(grid, h["step"].to_numpy(float), h["value"].to_numpy(float)) for h in hs])
    return grid, y.mean(0), y.min(0), y.max(0)


def _plot_seeds(ax, hists: list[pd.DataFrame], label: str, style: dict) -> list[float]:
    """One curve: the run's own (one seed), or the seed mean with a min–max band; returns the values drawn."""
    hs = [h for h in hists if not h.empty]
    if len(hs) == 1:
        ax.plot(hs[0]["step"], hs[0]["value"], label=label, **style)
        return hs[0]["value"].tolist()
    band = seed_curve(hs)
    if band is None:  # the seeds' step ranges do not overlap: each seed's curve, one colour
        for i, h in enumerate(hs):
            ax.plot(h["step"], h["value"], label=label if i == 0 else None, **{**style, "lw": 0.8})
        return [v for h in hs for v in h["value"].tolist()]
    x, m, lo, hi = band
    ax.plot(x, m, label=label, **style)
    ax.fill_between(x, lo, hi, color=style.get("color"), alpha=0.2, lw=0)
    return [*lo.tolist(), *hi.tolist()]


def dpc_label(run, warm: bool) -> str:
    """Fig. 2's name of a DPC configuration: ``ES→DPC`` (warm start) or ``DPC``, with
    ``(ensemble)`` when it trained over a ROM ensemble and ``(refit)`` when on a re-identified
    round's dataset (``recipes/plant_refine.py``: ``task.dataset`` is a ``round<k>/data`` folder)."""
    name = "ES→DPC" if warm else "DPC"
    if param(run, "task.rom_ensemble") is not None:
        name += " (ensemble)"
    if "round" in str(param(run, "task.dataset") or ""):
        name += " (refit)"
    return name


def _seeds_label(rs: list) -> str:
    if len(rs) == 1:
        return run_label(rs[0])
    seeds = ", ".join(str(seed_of(r)) for r in rs)
    return f"mean of {len(rs)} seeds ({seeds}), band min–max"


def _ids(rs: list) -> str | list[str]:
    """One run id, or the list of the seeds' run ids."""
    return rs[0].info.run_id if len(rs) == 1 else [r.info.run_id for r in rs]


def fig2_two_stage(
    runs: Runs, out: Path, parent_id=None, es_ft_ids=None, dpc_ids=None
) -> tuple[Path | None, dict[str, Any]]:
    """Two-stage validation curves (ES then PPO on one env-step axis), DR and non-DR panels.
    Several training runs of one stage over different seeds (MLflow param ``seed``; the
    two-stage runs of :meth:`Runs.two_stage_seeds`, the ES fine-tuning and DPC runs grouped by
    :func:`group_seeds`) are drawn as their seed mean with a min–max band; one seed: its curve."""
    info: dict[str, Any] = {"runs": {}, "seeds": {}}
    parent_ids = [parent_id] if isinstance(parent_id, str) else (list(parent_id) if parent_id else None)
    group = runs.two_stage_seeds(parent_ids)
    curves: list[tuple[str, list, dict]] = []  # (label, runs over seeds, style)
    if group:
        info["runs"]["two_stage_parent"] = _ids([t["parent"] for t in group])
        for key, color in (("es", "tab:red"), ("ppo", "tab:blue")):
            rs = [t[key] for t in group if t[key] is not None]
            if rs:
                info["runs"][f"two_stage_{key}"] = _ids(rs)
                label = f"stage {1 if key == 'es' else 2}: {key.upper()} {_seeds_label(rs)}"
                curves.append((label, rs, {"color": color, "lw": 2}))
    ft_colors = iter(["tab:green", "goldenrod", "black", "tab:gray", "tab:brown"])
    for rs in group_seeds(runs.es_finetune(es_ft_ids)):
        lr = rs[0].data.params.get("es.lr", "?")
        info["runs"].setdefault("es_finetune", []).extend(r.info.run_id for r in rs)
        style = {"color": next(ft_colors, "tab:gray"), "lw": 1.2}
        curves.append((f"ES fine-tuning lr {lr} {_seeds_label(rs)}", rs, style))
    dpc_colors = iter(["tab:purple", "tab:pink", "tab:olive", "tab:cyan", "indigo"])  # one per DPC configuration
    for rs in group_seeds(runs.dpc(dpc_ids)):
        info["runs"].setdefault("dpc", []).extend(r.info.run_id for r in rs)
        warm = param(rs[0], "init_policy") is not None
        style = {"color": next(dpc_colors, "tab:gray"), "lw": 1.2, "ls": "-." if warm else ":"}
        curves.append((f"{dpc_label(rs[0], warm)} {_seeds_label(rs)}", rs, style))
    info["seeds"] = {label: [seed_of(r) for r in rs] for label, rs, _ in curves if len(rs) > 1}
    if not curves:
        info["skipped"] = f"no two-stage, ES fine-tuning or DPC runs in the MLflow store {runs.uri}"
        return None, info
    fig, axes = plt.subplots(1, 2, figsize=(13, 4.8), sharex=True)
    plotted = 0
    for ax, key, title in zip(axes, ("val/cost_dr", "val/cost_nodr"), ("DR validation days", "non-DR validation days")):
        vals = []
        for label, rs, style in curves:
            hists = [runs.history(r.info.run_id, key) for r in rs]
            if all(h.empty for h in hists):
                continue
            vals.extend(_plot_seeds(ax, hists, label, style))
            plotted += 1
        ax.set_title(title)
        ax.set_xlabel("env steps (ES and PPO on one axis)")
        ax.set_ylabel("mean daily validation cost [cost units / day]")
        ax.grid(alpha=0.3)
        _log_if_wide(ax, vals)
    if plotted == 0:
        plt.close(fig)
        info["skipped"] = "the runs found log no val/cost_dr or val/cost_nodr"
        return None, info
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(
        handles, labels, loc="lower center", ncol=2, fontsize=8, bbox_to_anchor=(0.5, -0.12 - 0.03 * (len(labels) // 2))
    )
    fig.suptitle("Fig. 2 — two-stage learning curves (validation cost vs env steps)")
    return _save(fig, out / "fig2_two_stage.png"), info


# ============================================================================ Fig. 3
def fig3_ppo_scratch(runs: Runs, out: Path, run_ids=None, parent_id=None) -> tuple[Path | None, dict[str, Any]]:
    """PPO from scratch, one curve per degree of parallelism (``ppo.num_envs``), against env
    steps and against wall time (the sweep's budget), with the two-stage result for reference."""
    rs = runs.ppo_scratch(run_ids)
    info: dict[str, Any] = {"runs": {"ppo_scratch": [r.info.run_id for r in rs]}}
    if not rs:
        info["skipped"] = (
            "no PPO-from-scratch runs (bldg-ppo, tag init=scratch); run e.g. "
            "`python recipes/ppo.py -m ppo.num_envs=1,8,64,512 tracking.register_name=null`"
        )
        return None, info
    fig, (ax_s, ax_t) = plt.subplots(1, 2, figsize=(12, 4.8), sharey=True)
    cmap = plt.get_cmap("viridis")

    def num_envs(r) -> int:
        return int(r.data.params.get("ppo.num_envs", "0") or 0)

    nums = sorted({num_envs(r) for r in rs})
    vals, best, budget, protocols = [], {}, {}, set()
    for r in sorted(rs, key=num_envs):
        n = num_envs(r)
        h = runs.history(r.info.run_id, "val/cost")
        if h.empty:
            continue
        c = cmap(nums.index(n) / max(1, len(nums) - 1))
        label = f"{n} env{'s' if n != 1 else ''} per batch {run_label(r)}"
        ax_s.plot(h["step"].clip(lower=1), h["value"], color=c, label=label, marker=".", ms=3)
        wall = runs.history(r.info.run_id, "time/wall_s").rename(columns={"value": "wall"})
        hw = h.merge(wall, on="step", how="inner")
        if not hw.empty:
            ax_t.plot(hw["wall"].clip(lower=1), hw["value"], color=c, marker=".", ms=3)
        vals.extend(h["value"].tolist())
        best[str(n)] = float(h["value"].min())
        budget[str(n)] = {
            "env_steps": int(h["step"].max()),
            "max_wall_time_s": param(r, "train.max_wall_time_s"),
            "actor_lr": param(r, "ppo.actor_lr"),
        }
        protocols.add(param(r, "derived.val_protocol"))
    if not vals:
        plt.close(fig)
        info["skipped"] = "the PPO-from-scratch runs log no val/cost"
        return None, info
    ts = runs.two_stage(parent_id)
    if ts is not None and ts.get("ppo") is not None:  # the same validation protocol (val_protocol)
        h = runs.history(ts["ppo"].info.run_id, "val/cost")
        if not h.empty and protocols <= {param(ts["ppo"], "derived.val_protocol")}:  # else not comparable
            ref = float(h["value"].min())
            for ax in (ax_s, ax_t):
                ax.axhline(
                    ref,
                    color="tab:red",
                    ls="--",
                    lw=1.2,
                    label=f"two-stage ES→PPO best {run_label(ts['ppo'])}" if ax is ax_s else None,
                )
            info["two_stage_ppo_best"] = ref
            info["runs"]["two_stage_ppo"] = ts["ppo"].info.run_id
            vals.append(ref)
    _log_if_wide(ax_s, vals)
    for ax, xl in ((ax_s, "PPO env steps (log)"), (ax_t, "wall time [s] (log)")):
        ax.set_xscale("log")
        ax.set_xlabel(xl)
        ax.grid(alpha=0.3, which="both")
    ax_s.set_ylabel("mean daily validation cost [cost units / day]")
    ax_s.legend(fontsize=8)
    fig.suptitle("Fig. 3 — PPO from scratch at several degrees of parallelism (same budget per run)")
    info["num_envs"] = nums
    info["best_val_cost"], info["budget"] = best, budget
    return _save(fig, out / "fig3_ppo_scratch.png"), info


# ============================================================================ Fig. 5
def pick_controller(ev: EvalRun, plant: str, wanted: str | None = None) -> str:
    """``wanted`` (a controller name, or a learner with seeds: its lowest seed) or the first evaluated."""
    names = ev.controller_names(plant)
    if wanted:
        if wanted in names:
            return wanted
        seeds = [n for n in names if split_seed(n)[0] == wanted]
        if not seeds:
            raise ValueError(f"--controller {wanted!r}: not in the evaluation ({names})")
        return seeds[0]
    return names[0]


def by_learner(names) -> dict[str, list[str]]:
    """``{row: [controller names]}``: the seeds of a learner (``<learner>#s<seed>``) under the
    learner, every other controller alone; in the report's order."""
    out: dict[str, list[str]] = {}
    for n in order_controllers(names):
        out.setdefault(split_seed(n)[0], []).append(n)
    return out


def _row_label(row: str, names: list[str]) -> str:
    return row if split_seed(names[0])[1] is None else f"{row} ({len(names)} seed{'s' if len(names) > 1 else ''})"


def pick_day(traces: pd.DataFrame, wanted: str | None = None) -> tuple[int, int]:
    """``(month, day)``: ``wanted`` ("M-D") or the first day evaluated with and without DR."""
    days = traces.groupby(["month", "day"])["has_dr"].nunique()
    if wanted:
        m, d = (int(x) for x in wanted.split("-"))
        if (m, d) not in days.index:
            raise ValueError(f"--day {wanted}: not among the evaluated days {[f'{a}-{b}' for a, b in days.index]}")
        return m, d
    both = days[days == 2]
    return tuple(int(x) for x in (both.index[0] if len(both) else days.index[0]))


def fig5_day_profile(
    ev: EvalRun, out: Path, controller=None, day=None, plant=None
) -> tuple[Path | None, dict[str, Any]]:
    """Seven panels: five zones (temperature, comfort band, flow), T_da, power with P̄."""
    plant = plant or ev.plants[0]
    tr = ev.traces
    tr = tr[tr["plant"] == plant]
    ctl = pick_controller(ev, plant, controller)
    m, d = pick_day(tr[tr["controller"] == ctl], day)
    g = tr[(tr["controller"] == ctl) & (tr["month"] == m) & (tr["day"] == d)]
    info = {"controller": ctl, "day": f"{m}-{d}", "plant": plant}
    fig, axes = plt.subplots(7, 1, figsize=(10, 16), sharex=True)
    styles = {1: ("-", "DR day"), 0: ("--", "non-DR day")}
    for has_dr, ep in g.groupby("has_dr"):
        ep = ep.sort_values("step")
        ls, tag = styles[int(has_dr)]
        h = ep["hour"].to_numpy() + 1.0 / 24  # step midpoint not needed; hour of step start
        for i in range(5):
            ax = axes[i]
            if has_dr == g["has_dr"].min():
                ax.fill_between(
                    h,
                    ep["comfort_low"],
                    ep["comfort_high"],
                    step="post",
                    color="tab:green",
                    alpha=0.15,
                    label="comfort band",
                )
            ax.plot(h, ep[f"T_next_{i + 1}"], color="black", ls=ls, lw=1.3, label=f"zone temperature, {tag}")
            ax2 = ax.twinx() if not hasattr(ax, "_flow") else ax._flow
            ax._flow = ax2
            ax2.plot(h, ep[f"m_dot_{i + 1}"], color="tab:blue", ls=ls, lw=1.0, label=f"air flow, {tag}")
            ax2.set_ylabel("ṁ [kg/s]", color="tab:blue")
            ax.set_ylabel(f"zone {ZONE_NAMES[i]}\nT [°C]")
        axes[5].plot(h, ep["T_da"], color="tab:orange", ls=ls, label=f"T_da, {tag}")
        axes[6].plot(h, ep["power"], color="tab:red", ls=ls, label=f"P, {tag}")
        if has_dr:
            axes[6].step(h, ep["p_bar"], where="post", color="black", lw=1.0, label="P̄ (DR limit)")
            on = ep["dr"].to_numpy().astype(bool)
            if on.any():
                a, b = h[on].min(), h[on].max() + 1.0 / 12
                for ax in axes:
                    ax.axvspan(a, b, color="gold", alpha=0.15, lw=0)
                info["dr_window_h"] = [float(a), float(b)]
    axes[5].set_ylabel("T_da [°C]")
    axes[6].set_ylabel("HVAC power [kW]")
    axes[6].set_xlabel("hour of day [h]")
    axes[6].set_xlim(0, 24)
    axes[6].set_xticks(range(0, 25, 2))
    for ax in axes:
        ax.grid(alpha=0.3)
    h1, l1 = axes[0].get_legend_handles_labels()
    h2, l2 = axes[0]._flow.get_legend_handles_labels() if hasattr(axes[0], "_flow") else ([], [])
    axes[0].legend(h1 + h2, l1 + l2, fontsize=7, loc="upper left", ncol=2)
    axes[5].legend(fontsize=7, loc="upper left")
    axes[6].legend(fontsize=7, loc="upper left")
    fig.suptitle(
        f"Fig. 5 — {ctl} on {PLANT_LABEL.get(plant, plant)}, {m}/{d}: DR (solid, event shaded) vs non-DR (dashed)",
        y=0.995,
    )
    fig.tight_layout()
    return _save(fig, out / "fig5_day_profile.png"), info


# ============================================================================ Fig. 6
def fig6_controllers(ev: EvalRun, out: Path, plant=None) -> tuple[Path | None, dict[str, Any]]:
    """Daily cost per controller and test day, DR and non-DR panels; a learner with several
    seeds is one bar per day (the seed mean) with a min–max error bar over its seeds."""
    plant = plant or ev.plants[0]
    d = daily_costs(ev.traces)
    d = d[d["plant"] == plant]
    rows = by_learner(d["controller"])
    ctls = list(rows)
    fig, axes = plt.subplots(2, 1, figsize=(min(18, max(8, 0.25 * d["case"].nunique() / 2 * len(ctls) + 4)), 8))
    for ax, has_dr, title in zip(axes, (1, 0), ("(a) DR scenarios", "(b) non-DR scenarios")):
        g = d[d["has_dr"] == has_dr]
        days = sorted({(int(a), int(b)) for a, b in zip(g["month"], g["day"])})
        x = np.arange(len(days))
        w = 0.8 / max(1, len(ctls))
        for k, c in enumerate(ctls):
            s = g[g["controller"].isin(rows[c])].groupby(["month", "day"])["cost"]
            mean, lo, hi = s.mean(), s.min(), s.max()
            y = np.array([float(mean.get(dd, np.nan)) for dd in days])
            err = None
            if len(rows[c]) > 1:
                err = np.abs(
                    np.array([[float(lo.get(dd, np.nan)) for dd in days], [float(hi.get(dd, np.nan)) for dd in days]])
                    - y
                )
            ax.bar(x + (k - (len(ctls) - 1) / 2) * w, y, w, yerr=err, capsize=2, label=_row_label(c, rows[c]))
        ax.set_xticks(x, [f"{a}/{b}" for a, b in days])
        ax.set_xlabel("test day [month/day]")
        ax.set_ylabel("daily cost [cost units]")
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
        _log_if_wide(ax, g["cost"].tolist())
    axes[0].legend(fontsize=8, ncol=min(4, len(ctls)))
    fig.suptitle(f"Fig. 6 — controller comparison per test day on {PLANT_LABEL.get(plant, plant)}")
    fig.tight_layout()
    info = {"plant": plant, "controllers": ctls, "seeds": {c: rows[c] for c in ctls if len(rows[c]) > 1}}
    return _save(fig, out / "fig6_controllers.png"), info


# ============================================================================ ROM vs EnergyPlus
def fig_rom_vs_energyplus(ev: EvalRun, out: Path) -> tuple[Path | None, dict[str, Any]]:
    t3 = ev.table_iii
    if not {"rom", "energyplus"} <= set(t3["plant"]):
        return None, {"skipped": "the evaluation run has not both plants (run recipes/evaluate.py plant=both)"}
    both = [c for c in ev.controller_names() if set(t3[t3["controller"] == c]["plant"]) >= {"rom", "energyplus"}]
    rows = by_learner(both)  # a learner with seeds: the seed mean, min–max error bar
    ctls = list(rows)
    fig, axes = plt.subplots(1, 2, figsize=(13, 5.5))
    x = np.arange(len(ctls))
    for ax, col, title in zip(axes, ("dr", "non_dr"), ("DR days", "non-DR days")):
        vals = []
        for k, plant in enumerate(("rom", "energyplus")):
            s = t3[t3["plant"] == plant].set_index("controller")[col]
            per = [s.reindex(rows[c]).to_numpy(dtype=float) for c in ctls]
            y = np.array([v.mean() for v in per])
            err = np.array(  # min–max over the seeds; none for a single row
                [
                    [y[i] - v.min() if len(v) > 1 else np.nan for i, v in enumerate(per)],
                    [v.max() - y[i] if len(v) > 1 else np.nan for i, v in enumerate(per)],
                ]
            )
            vals += y.tolist()
            seeded = any(len(rows[c]) > 1 for c in ctls)
            ax.bar(x + (k - 0.5) * 0.38, y, 0.38, yerr=err if seeded else None, capsize=2, label=PLANT_LABEL[plant])
        ax.set_xticks(x, [_row_label(c, rows[c]) for c in ctls], rotation=40, ha="right", rotation_mode="anchor")
        ax.set_ylabel("mean daily cost [cost units / day]")
        ax.set_xlabel("controller")
        ax.set_title(title)
        ax.grid(alpha=0.3, axis="y")
        _log_if_wide(ax, vals)
        ax.legend(fontsize=8)
    fig.suptitle("ROM vs EnergyPlus plant — mean daily cost per controller")
    fig.tight_layout()
    info = {"controllers": ctls, "seeds": {c: rows[c] for c in ctls if len(rows[c]) > 1}}
    return _save(fig, out / "rom_vs_energyplus.png"), info


# ============================================================================ all
def make_figures(
    eval_dir,
    out=DEFAULT_OUT,
    tracking_uri=None,
    two_stage_run=None,
    es_finetune_runs=None,
    dpc_runs=None,
    ppo_scratch_runs=None,
    controller=None,
    day=None,
    plant=None,
) -> dict[str, dict[str, Any]]:
    """Write every figure whose source exists; returns ``{name: {"path": …, "skipped": …, …}}``."""
    out = Path(out)
    ev = EvalRun.load(eval_dir)
    done: dict[str, dict[str, Any]] = {}

    def rec(name, res):
        path, info = res
        done[name] = {"path": str(path) if path else None, **info}

    rec("fig5_day_profile", fig5_day_profile(ev, out, controller, day, plant))
    rec("fig6_controllers", fig6_controllers(ev, out, plant))
    rec("rom_vs_energyplus", fig_rom_vs_energyplus(ev, out))
    try:
        runs = Runs(tracking_uri)
    except Exception as e:  # no store: the MLflow figures are skipped, the report says why
        for k in ("fig2_two_stage", "fig3_ppo_scratch"):
            done[k] = {"path": None, "skipped": f"MLflow store unusable ({type(e).__name__}: {e})"}
        return done
    parents = [two_stage_run] if isinstance(two_stage_run, str) else list(two_stage_run or [])
    rec("fig2_two_stage", fig2_two_stage(runs, out, parents or None, es_finetune_runs, dpc_runs))
    rec("fig3_ppo_scratch", fig3_ppo_scratch(runs, out, ppo_scratch_runs, parents[0] if parents else None))
    return done


def add_common_args(ap: argparse.ArgumentParser) -> None:
    ap.add_argument(
        "--eval", required=True, help="evaluation run folder written by recipes/evaluate.py (outputs/evaluate/<run>)"
    )
    ap.add_argument(
        "--tracking-uri",
        default=None,
        help="MLflow store (default: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db)",
    )
    ap.add_argument(
        "--two-stage-run",
        nargs="+",
        default=None,
        help="run id(s) of the two-stage parent run, several for several seeds (Fig. 2 draws their mean and "
        "band; Fig. 3 compares with the first); default: the newest in bldg-two-stage and its other seeds",
    )
    ap.add_argument(
        "--es-finetune-runs",
        nargs="*",
        default=None,
        help="run ids of ES fine-tuning runs (default: bldg-es runs with init_policy)",
    )
    ap.add_argument(
        "--dpc-runs", nargs="*", default=None, help="run ids of DPC runs (default: the 3 newest finished bldg-dpc runs)"
    )
    ap.add_argument(
        "--ppo-scratch-runs",
        nargs="*",
        default=None,
        help="run ids of PPO-from-scratch runs (default: bldg-ppo runs tagged init=scratch)",
    )
    ap.add_argument(
        "--controller",
        default=None,
        help="controller of Fig. 5 (default: the first of RL-PPO, RL-ES, RL-DPC, MPC-ROM, … evaluated)",
    )
    ap.add_argument(
        "--day",
        default=None,
        help="test day of Fig. 5 as M-D, e.g. 8-2 (default: the first day run with and without DR)",
    )
    ap.add_argument(
        "--plant",
        default=None,
        choices=["rom", "energyplus"],
        help="plant of Fig. 5 / Fig. 6 (default: rom when evaluated)",
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m analysis.figures",
        description=__doc__.split("\n\n")[0] + " Writes PNGs named in the module docstring.",
    )
    add_common_args(ap)
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="figure folder (default: %(default)s)")
    a = ap.parse_args(argv)
    try:
        done = make_figures(
            a.eval,
            a.out,
            a.tracking_uri,
            a.two_stage_run,
            a.es_finetune_runs,
            a.dpc_runs,
            a.ppo_scratch_runs,
            a.controller,
            a.day,
            a.plant,
        )
    except (FileNotFoundError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for name, r in done.items():
        print(f"{name}: {r['path'] if r['path'] else 'skipped — ' + r['skipped']}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
