"""Quality vs compute: each learner's test cost on the ROM against its training budget.

Usage (after ``make compute-curve-runs``; ``make compute-curve`` runs both)::

    python -m analysis.compute_curve outputs/curve/curve [--reference outputs/evaluate/<run>] [--out analysis]

The curve folder holds one run per learner and seed, ``<key>-s<seed>/`` (:data:`LEARNERS`), each of
``max(CURVE_FRACTIONS)`` × its stage's default budget, with the policy saved at each fraction
(``snapshots/steps<N>/``, ``train.snapshot_env_steps``). Every snapshot runs the test protocol on
the ROM (``recipes/evaluate.py plant=rom`` on the reference evaluation's cases; one evaluation run
``<curve>-eval``), and its cost is compared with MPC-ROM's on the same cases, taken from the
reference evaluation (default: the one behind the committed ``analysis/results.json``; its
``cases.json`` must equal the curve evaluation's). The budget axis of a warm-started learner
(ES→PPO, ES→DPC) includes the ES stage it starts from (the ES run's 1× snapshot): env steps are the
policy's env-step axis, wall time is the ES snapshot's plus the stage's own.

A snapshot of a longer run is not a shorter run: schedules that span the run (DPC's cosine lr)
are at a larger step size at the 1× snapshot than a 1× run ends with. With several seeds a point
is the mean over seeds with the interval of :func:`analysis.stats.stratified_bootstrap_ci` (seeds
and cases; one seed: cases only), and the ratio to MPC-ROM is paired by case.

Writes ``compute_curve.json`` (points, runs, findings) and ``figures/compute_curve.png``;
``analysis.report`` turns them into the report's "Quality vs compute" section.
"""

from __future__ import annotations

import argparse
import json
import math
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from torchrl_bldg.cli import run_main
from torchrl_bldg.data.dataset import ASSETS_DIR, DEFAULT_SITE, file_sha256
from torchrl_bldg.tracking.registry import load_policy_meta

from .sources import EvalRun, daily_costs, seed_name
from .stats import _case_matrix, goal_verdict, stratified_bootstrap_ci

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = Path(__file__).resolve().parent
#: run-folder key -> (curve label, env steps of its stage's default budget (1x), warm-started from the ES run)
LEARNERS = {
    "es": ("RL-ES", 150 * 128 * 2 * 288, False),
    "es683": ("RL-ES (population 683)", 150 * 128 * 2 * 288, False),
    "ppo": ("ES→PPO", 5_600_000, True),
    "ppo-lr5e-6": ("ES→PPO (actor lr 5e-6)", 5_600_000, True),
    "dpc": ("ES→DPC", 400 * 128 * 288, True),
    "scratch": ("PPO from scratch", 5_600_000, False),
}
DAY_TYPES = (("dr", "DR", 1), ("non_dr", "non-DR", 0))
PAPER_PPO = {"dr": 1.19, "non_dr": 1.08}  # the paper's RL-PPO / MPC-ROM
DPC_GOAL = 1.05  # ES→DPC / MPC-ROM on DR days


def discover(curve: Path) -> list[dict[str, Any]]:
    """Every snapshot of every run in ``curve`` with its learner, seed, fraction and budget axes."""
    snaps = []
    for run in sorted(p for p in curve.iterdir() if p.is_dir() and (p / "snapshots").is_dir()):
        key, _, seed = run.name.rpartition("-s")
        if key not in LEARNERS or not seed.isdigit():
            raise ValueError(f"{run}: expected <learner>-s<seed> with learner in {sorted(LEARNERS)}")
        label, unit, warm = LEARNERS[key]
        cfg = yaml.safe_load((run / "config.yaml").read_text())
        base_wall = 0.0
        if warm:
            init = cfg.get("init_policy")
            if not init or not Path(init).is_dir():
                raise ValueError(f"{run}: a warm-started curve run needs its init_policy folder (got {init!r})")
            base_wall = float(load_policy_meta(Path(init)).get("wall_time_s") or 0.0)
        summary = json.loads((run / "summary.json").read_text()) if (run / "summary.json").is_file() else {}
        for d in sorted((run / "snapshots").iterdir()):
            m = load_policy_meta(d)
            snaps.append(
                {
                    "learner": label,
                    "key": key,
                    "seed": int(seed),
                    "fraction": float(m["snapshot_env_steps"]) / unit,
                    "env_steps": int(m["env_steps"]),
                    "wall_time_s": base_wall + float(m["wall_time_s"]),
                    "path": str(d),
                    "run_dir": str(run),
                    "mlflow_run_id": summary.get("mlflow_run_id"),
                    "finished": summary.get("stopped") in ("completed", "max_wall_time"),
                }
            )
    if not snaps:
        raise FileNotFoundError(f"{curve}: no <learner>-s<seed>/snapshots/ (run `make compute-curve-runs` first)")
    return snaps


def entry_name(s: dict[str, Any]) -> str:
    """The snapshot's controller name in the curve evaluation: ``<key>@<fraction>x#s<seed>``."""
    return seed_name(f"{s['key']}@{s['fraction']:g}x", s["seed"])


def _eval_config(folder: Path) -> dict[str, Any]:
    """The ``recipes/evaluate.py`` config behind an evaluation folder (a merged folder,
    :mod:`analysis.merge_eval`: the config of its first input that has one)."""
    if (folder / "config.yaml").is_file():
        return yaml.safe_load((folder / "config.yaml").read_text())
    for src in json.loads((folder / "results.json").read_text()).get("merged_from") or []:
        if Path(src).is_dir():
            return _eval_config(Path(src))
    raise FileNotFoundError(f"{folder}: no config.yaml (nor a merged input with one): its cases cannot be rerun")


def evaluate(snaps: list[dict[str, Any]], reference: Path, out_dir: Path, run_name: str) -> Path:
    """Run the test protocol on the ROM for every snapshot (one ``recipes/evaluate.py`` run)."""
    folder = out_dir / run_name
    if (folder / "results.json").is_file():
        done = json.loads((folder / "controllers.json").read_text())
        if set(done) == {entry_name(s) for s in snaps}:
            return folder  # the same snapshots, evaluated already
    cfg = _eval_config(reference)
    cases = cfg["cases"]
    entries = [f"{entry_name(s)}={s['path']}" for s in snaps]
    cmd = [
        sys.executable,
        str(ROOT / "recipes" / "evaluate.py"),
        "--no-progress",
        f"output_dir={out_dir}",
        f"run_name={run_name}",
        "plant=rom",
        "force=true",
        f"cases.days={json.dumps(cases['days']).replace(' ', '')}",
        f"cases.dr_seed={cases['dr_seed']}",
        f"controllers={json.dumps(entries, ensure_ascii=False).replace(', ', ',')}",
        "tracking.experiment=bldg-curve",
    ]
    if cfg.get("env", {}).get("dataset"):
        cmd.append(f"env.dataset={cfg['env']['dataset']}")
    subprocess.run(cmd, check=True, cwd=ROOT)
    return folder


def points(snaps: list[dict[str, Any]], ev: Path, reference: Path) -> list[dict[str, Any]]:
    """One point per learner and fraction: the mean over seeds, its interval and its ratio to MPC-ROM."""
    ev_run, ref_run = EvalRun.load(ev), EvalRun.load(reference)
    if ev_run.cases != ref_run.cases:
        raise ValueError(f"{ev} and the reference {reference} ran different cases: the ratios would not pair")
    d = daily_costs(ev_run.traces)
    r = daily_costs(ref_run.traces)
    r = r[(r["plant"] == "rom") & (r["controller"] == "MPC-ROM")]
    if r.empty:
        raise ValueError(f"{reference}: no MPC-ROM on the ROM plant to compare with")
    both = pd.concat([d[d["plant"] == "rom"], r], ignore_index=True)  # the snapshots and MPC-ROM, paired by case
    groups: dict[tuple[str, float], list[dict[str, Any]]] = {}
    for s in snaps:
        groups.setdefault((s["learner"], s["fraction"]), []).append(s)
    out = []
    for (learner, frac), g in sorted(groups.items()):
        g = sorted(g, key=lambda s: s["seed"])
        p: dict[str, Any] = {
            "learner": learner,
            "fraction": frac,
            "seeds": [s["seed"] for s in g],
            "env_steps": float(np.mean([s["env_steps"] for s in g])),
            "wall_time_s": float(np.mean([s["wall_time_s"] for s in g])),
            "ci95": {},
            "ratio_to_mpc_rom": {"ci95": {}},
            "per_seed": {},
        }
        for key, _, flag in DAY_TYPES:
            mm = _case_matrix(both[both["has_dr"] == flag], [*map(entry_name, g), "MPC-ROM"], f"{learner} {frac:g}x")
            m, ref = mm[:-1], mm[-1]
            p[key], ci = stratified_bootstrap_ci(m)
            p["ci95"][key] = list(ci)
            p["per_seed"][key] = [float(v) for v in m.mean(axis=1)]
            rr, rci = stratified_bootstrap_ci(m, ref)
            p["ratio_to_mpc_rom"][key], p["ratio_to_mpc_rom"]["ci95"][key] = rr, list(rci)
        out.append(p)
    return out


def _series(pts: list[dict[str, Any]], learner: str) -> list[dict[str, Any]]:
    return sorted((p for p in pts if p["learner"] == learner), key=lambda p: p["fraction"])


def _fmt(p: dict[str, Any], key: str) -> str:
    """``ratio× [lo–hi]`` of a point on one day type."""
    r = p["ratio_to_mpc_rom"]
    return f"{r[key]:.3f}× [{r['ci95'][key][0]:.3f}–{r['ci95'][key][1]:.3f}]"


def _at(s: list[dict[str, Any]], frac: float) -> dict[str, Any]:
    """The point of a series nearest to ``frac`` × the default budget."""
    return min(s, key=lambda p: abs(math.log(p["fraction"] / frac)))


#: the share of its 1× gap to the paper a learner must close by its largest budget to count as closing
CLOSING_SHARE = 0.25


def _per_doubling(s: list[dict[str, Any]], key: str) -> float | None:
    """The local rate: change of the ratio to MPC-ROM per doubling of the budget between the two
    largest budgets of a series."""
    if len(s) < 2:
        return None
    a, b = s[-2], s[-1]
    return (b["ratio_to_mpc_rom"][key] - a["ratio_to_mpc_rom"][key]) / math.log2(b["fraction"] / a["fraction"])


def _short_series(learner: str, s: list[dict[str, Any]], ref: list[dict[str, Any]]) -> str:
    """A series that ends at or below 1×: its last point against the paper, and how it compares with
    ``ref`` (ES→PPO at the default settings) at the budgets both measured."""
    last, parts = s[-1], []
    for key, label, _ in DAY_TYPES:
        verdict = goal_verdict(last["ratio_to_mpc_rom"]["ci95"][key], upper=PAPER_PPO[key])
        text = f"{label} {_fmt(last, key)} at {last['fraction']:g}× (paper {PAPER_PPO[key]:.2f}×: {verdict})"
        by_frac = {p["fraction"]: p["ratio_to_mpc_rom"][key] for p in ref}
        diffs = [p["ratio_to_mpc_rom"][key] - by_frac[p["fraction"]] for p in s if p["fraction"] in by_frac]
        if diffs:
            text += f", above ES→PPO's mean at {sum(d > 0 for d in diffs)} of the {len(diffs)} budgets both measured"
        parts.append(text)
    return f"- {learner} / MPC-ROM on the ROM, measured to {last['fraction']:g}× only: " + "; ".join(parts) + "."


def findings(pts: list[dict[str, Any]]) -> list[str]:
    """The generated answers: does RL-PPO approach the paper's ratios as the budget grows, and at
    which budget ES→DPC reaches ≤ 1.05× MPC-ROM on DR days.

    Per day type the gap to the paper's ratio at 1× and at the largest budget: **reached** where a
    budget's interval is inside the paper's ratio; **closing** where the largest budget closes at
    least :data:`CLOSING_SHARE` of the 1× gap (with the change per doubling between the two largest
    budgets, and the budget at which that rate would reach the paper from the largest one: an
    extrapolation, labelled so); **not closing** otherwise. For ES→PPO: a compute gap when every
    day type is reached, closing (not closed) when every day type is reached or closing, a method
    gap when none is.
    """
    lines = []
    for learner in ("ES→PPO", "ES→PPO (actor lr 5e-6)", "PPO from scratch"):
        s = _series(pts, learner)
        if not s:
            continue
        one, last = _at(s, 1.0), s[-1]
        if last["fraction"] <= one["fraction"]:  # nothing past 1x: no trend to state, only the points
            lines.append(_short_series(learner, s, _series(pts, "ES→PPO") if learner != "ES→PPO" else []))
            continue
        parts, kinds = [], []
        for key, label, _ in DAY_TYPES:
            paper = PAPER_PPO[key]
            verdict = goal_verdict(last["ratio_to_mpc_rom"]["ci95"][key], upper=paper)
            met = [p for p in s if goal_verdict(p["ratio_to_mpc_rom"]["ci95"][key], upper=paper) == "met"]
            g1, gl = one["ratio_to_mpc_rom"][key] - paper, last["ratio_to_mpc_rom"][key] - paper
            slope = _per_doubling(s, key)
            if met:
                kind, word = f"reached at {met[0]['fraction']:g}×", "reached"
            elif g1 > 0 and (g1 - gl) >= CLOSING_SHARE * g1:  # last is past 1x here (short series went above)
                share = math.floor(100 * (g1 - gl) / g1)  # floor: 99.9 % of a gap closed is not 100 %
                kind, word = f"{share} % of the {one['fraction']:g}× gap closed", "closing"
                if slope is not None and slope < 0:
                    at = last["fraction"] * 2.0 ** (gl / -slope)
                    kind += f", {slope:+.3f} per doubling at the end: the paper's ratio at ≈ {at:.0f}× if that held"
            else:
                kind, word = f"gap {g1:+.3f} at {one['fraction']:g}× → {gl:+.3f}", "not closing"
            kinds.append(word)
            parts.append(
                f"{label} {_fmt(one, key)} at {one['fraction']:g}× → {_fmt(last, key)} at {last['fraction']:g}× "
                f"(paper {paper:.2f}×: {verdict}; {kind})"
            )
        if learner == "ES→PPO":
            gap = (
                "a compute gap (closed within the budgets measured)"
                if set(kinds) == {"reached"}
                else f"a compute gap so far: closing with budget, not closed within {last['fraction']:g}×"
                if "not closing" not in kinds
                else "a method gap at these settings (more budget does not close it)"
                if set(kinds) == {"not closing"}
                else "partly a compute gap ("
                + ", ".join(f"{lab}: {k}" for (_, lab, _), k in zip(DAY_TYPES, kinds))
                + ")"
            )
            parts.append(f"within {last['fraction']:g}× its default budget this is **{gap}**")
        lines.append(f"- {learner} / MPC-ROM on the ROM: " + "; ".join(parts) + ".")
    s = _series(pts, "ES→DPC")
    if s:
        hit = [p for p in s if goal_verdict(p["ratio_to_mpc_rom"]["ci95"]["dr"], upper=DPC_GOAL) == "met"]
        if hit:
            p = hit[0]
            lines.append(
                f"- ES→DPC meets ≤ {DPC_GOAL:.2f}× MPC-ROM on DR days at **{p['fraction']:g}×** its default budget "
                f"({_fmt(p, 'dr')}, {p['env_steps'] / 1e6:.1f} M env steps, {p['wall_time_s'] / 60:.0f} min)."
            )
        else:
            b = min(s, key=lambda p: p["ratio_to_mpc_rom"]["dr"])
            v = goal_verdict(b["ratio_to_mpc_rom"]["ci95"]["dr"], upper=DPC_GOAL)
            lines.append(
                f"- ES→DPC does not meet ≤ {DPC_GOAL:.2f}× MPC-ROM on DR days within {s[-1]['fraction']:g}× its "
                f"default budget: best {_fmt(b, 'dr')} at {b['fraction']:g}× (**{v}**"
                + (": the mean is inside the goal, the interval is not)." if v == "undecided" else ").")
            )
    return lines


def md_table(pts: list[dict[str, Any]]) -> str:
    """The curve as a markdown table (ratio to MPC-ROM on the ROM test cases, with intervals)."""
    rows = [
        "| learner | budget | seeds | env steps (M) | wall time (min) | DR / MPC-ROM | non-DR / MPC-ROM |",
        "|---|---:|---|---:|---:|---:|---:|",
    ]
    for p in pts:
        r = p["ratio_to_mpc_rom"]
        cells = [f"{r[k]:.3f} [{r['ci95'][k][0]:.3f}–{r['ci95'][k][1]:.3f}]" for k in ("dr", "non_dr")]
        rows.append(
            f"| {p['learner']} | {p['fraction']:g}× | {','.join(map(str, p['seeds']))} | {p['env_steps'] / 1e6:.1f} | "
            f"{p['wall_time_s'] / 60:.1f} | {cells[0]} | {cells[1]} |"
        )
    return "\n".join(rows) + "\n"


#: the figure's ratio axis stops here; points above it are drawn on the edge as triangles with their value
Y_MAX = 2.5


def plot(pts: list[dict[str, Any]], path: Path) -> Path:
    """2 × 2: ratio to MPC-ROM (DR, non-DR) against env steps and against wall time, one line per
    learner with its interval band; the ratio axis is cut at :data:`Y_MAX` (points above it: ▲ on
    the edge, labelled with their value)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import FuncFormatter, NullFormatter

    fig, axes = plt.subplots(2, 2, figsize=(11, 7.5), sharey="row")
    for i, (key, label, _) in enumerate(DAY_TYPES):
        for j, (x, xl, scale) in enumerate(
            (("env_steps", "env steps (M)", 1e6), ("wall_time_s", "training wall time (min)", 60.0))
        ):
            ax = axes[i, j]
            for learner in dict.fromkeys(p["learner"] for p in pts):
                s = _series(pts, learner)
                xs = np.array([p[x] for p in s]) / scale
                y = np.array([p["ratio_to_mpc_rom"][key] for p in s])
                lo = np.array([p["ratio_to_mpc_rom"]["ci95"][key][0] for p in s])
                hi = np.array([p["ratio_to_mpc_rom"]["ci95"][key][1] for p in s])
                (ln,) = ax.plot(xs, np.minimum(y, Y_MAX), marker="o", label=learner)
                ax.fill_between(xs, np.minimum(lo, Y_MAX), np.minimum(hi, Y_MAX), color=ln.get_color(), alpha=0.15)
                for xv, yv in zip(xs, y):
                    if yv > Y_MAX:
                        ax.plot([xv], [Y_MAX], marker="^", color=ln.get_color(), ms=9)
                        txt = f"{yv:,.0f}×" if yv >= 100 else f"{yv:.2f}×"
                        kw = {"textcoords": "offset points", "xytext": (0, -14), "ha": "center", "fontsize": 7}
                        ax.annotate(txt, (xv, Y_MAX), color=ln.get_color(), **kw)
            ax.axhline(1.0, color="k", lw=0.8)
            ax.axhline(PAPER_PPO[key], color="gray", ls="--", lw=0.8, label=f"paper RL-PPO {PAPER_PPO[key]:.2f}×")
            if key == "dr":
                ax.axhline(DPC_GOAL, color="gray", ls=":", lw=0.8, label=f"goal {DPC_GOAL:.2f}×")
            ax.set_xscale("log")
            ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
            ax.xaxis.set_minor_formatter(NullFormatter())
            ax.set_ylim(0.9, Y_MAX + 0.05)
            ax.set_xlabel(xl)
            ax.set_ylabel(f"{label} cost / MPC-ROM (ROM)")
            ax.grid(alpha=0.3, which="both")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle("Quality vs compute (test protocol on the ROM; band: 95 % interval)")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120, bbox_inches="tight")
    plt.close(fig)
    return path


def default_reference() -> Path:
    src = json.loads((DEFAULT_OUT / "results.json").read_text()).get("source", {})
    return Path(src.get("eval_dir", ""))


SHIPPED_ROM = ASSETS_DIR / DEFAULT_SITE / "rom.json"


def rom_record(path: Path = SHIPPED_ROM) -> dict[str, Any]:
    """Which ROM a curve was measured on: the method and orders of ``rom.json`` and its SHA-256."""
    rom = json.loads(Path(path).read_text())
    meta = rom.get("meta") or {}
    return {
        "method": meta.get("method"),
        "n_a": rom.get("n_a", 1),
        "n_b": rom.get("n_b", 1),
        "sha256": file_sha256(path),
    }


def rom_sentence(data: dict[str, Any], shipped: Path = SHIPPED_ROM) -> str:
    """Says which ROM the curve's learners were trained and evaluated on, and whether it is the one
    shipped now (its ratios divide by MPC-ROM on that ROM)."""
    rec = data.get("rom")
    if not rec:
        return "The curve does not record which ROM it was measured on."
    what = f"`{rec['method']}` (n_a = {rec['n_a']}, n_b = {rec['n_b']}; rom.json SHA-256 {rec['sha256'][:12]}…)"
    if rec["sha256"] == file_sha256(shipped):
        return f"Measured on the shipped ROM {what}."
    now = rom_record(shipped)
    return (
        f"Measured on the ROM {what}, which is **not the shipped ROM** (`{now['method']}`, n_a = {now['n_a']}, "
        f"n_b = {now['n_b']}): the learners were trained and evaluated on it, and the ratios divide by MPC-ROM "
        "on it; rerun `make compute-curve` for the shipped one."
    )


def build(curve: Path, reference: Path, out: Path, eval_dir: Path) -> dict[str, Any]:
    if not curve.is_dir():
        raise FileNotFoundError(f"{curve}: not a curve folder (make compute-curve-runs writes outputs/curve/<run>)")
    if not (reference / "cases.json").is_file():
        raise FileNotFoundError(f"--reference {reference}: not an evaluation folder with MPC-ROM on the ROM")
    snaps = discover(curve)
    ev = evaluate(snaps, reference, eval_dir, f"{curve.name}-eval")
    pts = points(snaps, ev, reference)
    runs = {f"{s['key']}-s{s['seed']}": s["mlflow_run_id"] for s in snaps}
    unfinished = sorted({Path(s["run_dir"]).name for s in snaps if not s["finished"]})
    data = {
        "curve_dir": str(curve),
        "evaluation": str(ev),
        "reference": str(reference),
        "rom": rom_record(),
        "runs": runs,
        "unfinished_runs": unfinished,
        "budgets_1x_env_steps": {v[0]: v[1] for v in LEARNERS.values()},
        "points": pts,
    }
    data["findings"] = findings(pts)
    plot(pts, out / "figures" / "compute_curve.png")
    (out / "compute_curve.json").write_text(json.dumps(data, indent=1, ensure_ascii=False) + "\n")
    return data


def md_section(data: dict[str, Any], fig_rel: str) -> list[str]:
    """The report's "Quality vs compute" section from ``compute_curve.json``."""
    seeds = sorted({s for p in data["points"] for s in p["seeds"]})
    L = [
        "## Quality vs compute",
        "",
        f"Generated by `python -m analysis.compute_curve {data['curve_dir']}`: every learner's policy saved at "
        "fractions of its stage's default budget (one longer run per learner and seed, `make compute-curve-runs`), "
        f"each on the test protocol on the ROM (evaluation `{data['evaluation']}`), over MPC-ROM on the same cases "
        f"(`{data['reference']}`). Seeds per row in the table (all runs: {', '.join(map(str, seeds))}); intervals "
        "over a row's seeds and the cases (one seed: over the cases). Warm-started learners count the ES stage "
        "they start from. " + rom_sentence(data),
        "",
        f"![compute_curve]({fig_rel})",
        "",
        md_table(data["points"]),
    ]
    if data.get("unfinished_runs"):
        L += [f"Runs stopped before their full budget: {', '.join(data['unfinished_runs'])}.", ""]
    L += data["findings"] + [""]
    L += ["MLflow runs (experiment `bldg-curve`): " + ", ".join(f"`{k}` {v}" for k, v in data["runs"].items()), ""]
    return L


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.compute_curve", description=__doc__.split("\n\n")[0])
    ap.add_argument("curve", help="the curve folder (outputs/curve/<run>) of make compute-curve-runs")
    ap.add_argument(
        "--reference",
        default=None,
        help="evaluation folder with MPC-ROM on the ROM, same cases (default: the one behind analysis/results.json)",
    )
    ap.add_argument(
        "--out", default=str(DEFAULT_OUT), help="folder of compute_curve.json and figures/ (default: %(default)s)"
    )
    ap.add_argument("--eval-dir", default="outputs/evaluate", help="where the snapshots' evaluation run goes")
    a = ap.parse_args(argv)
    ref = Path(a.reference) if a.reference else default_reference()
    data = build(Path(a.curve), ref, Path(a.out), Path(a.eval_dir))
    print("\n".join(data["findings"]))
    print(f"wrote {Path(a.out) / 'compute_curve.json'}")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
