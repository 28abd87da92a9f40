"""Regenerate the result tables of README.md and docs/RESULTS.md (its detail page) from the measurement files.

Usage::

    python -m analysis.readme_tables            # rewrite the generated blocks of README.md and docs/RESULTS.md
    python -m analysis.readme_tables --check    # exit 1 when a block is stale (CI), 0 when current
    python -m analysis.readme_tables --readme other.md --results benchmarks/results --analysis analysis/results.json

A block is the text between ``<!-- BEGIN generated:<name> -->`` and ``<!-- END generated:<name> -->``;
each name has one generator (:data:`GENERATORS`) that reads one source file:

======================  =============================================  ===========================================
name                    source                                         command that writes it
======================  =============================================  ===========================================
``env_throughput``      ``benchmarks/results/env_throughput.json``     ``python benchmarks/env_throughput.py``
``mpc_solve_time``      ``benchmarks/results/mpc_solve_time.json``     ``python benchmarks/mpc_solve_time.py``
``es_generation``       ``benchmarks/results/es_generation.json``      ``python benchmarks/es_generation.py``
``ppo_throughput``      ``benchmarks/results/ppo_throughput.json``     ``python benchmarks/ppo_throughput.py``
``dpc_step``            ``benchmarks/results/dpc_step.json``           ``python benchmarks/dpc_step.py``
``headline``            ``analysis/results.json`` (README.md)         ``python -m analysis.report --eval <run>``
``table_iii_rom``       ``analysis/results.json`` (``rom``)            ``python -m analysis.report --eval <run>``
``table_iii_energyplus`` ``analysis/results.json`` (``energyplus``)    ``python -m analysis.report --eval <run>``
``goals``               ``analysis/results.json``                      ``python -m analysis.report --eval <run>``
``plant``               ``analysis/results.json`` (``energyplus``)     ``python -m analysis.report --eval <run>``
``es_ray_scaling``      ``benchmarks/results/es_ray_scaling.json``     ``python benchmarks/es_ray_scaling.py``
``compute_curve``       ``analysis/compute_curve.json``                ``make compute-curve``
======================  =============================================  ===========================================

A missing source at its default place leaves a one-line "not measured yet: run <command>" note in
its block; a ``--results`` folder or ``--analysis`` file named on the command line must exist
(else exit 2, nothing rewritten).
"""

from __future__ import annotations

import argparse
import json
import re
import sys
from pathlib import Path
from typing import Any, Callable

from torchrl_bldg.cli import run_main

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(
    r"(<!-- BEGIN generated:(?P<name>[A-Za-z0-9_]+) -->\n)(?P<body>.*?)(<!-- END generated:(?P=name) -->)", re.S
)


def _n(x: Any, fmt: str = "{:,.0f}") -> str:
    return "–" if x is None else fmt.format(x)


def _table(header: list[str], rows: list[list[str]]) -> str:
    return (
        "\n".join(
            ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
            + ["| " + " | ".join(r) + " |" for r in rows]
        )
        + "\n"
    )


def _src(rel: str, extra: str = "") -> str:
    return f"\n_Generated from `{rel}` by `python -m analysis.readme_tables`{extra}._\n"


def _load_avg(d: dict) -> str:
    a = d.get("load_avg_1min_at_start", d.get("loadavg_start", (d.get("machine") or {}).get("loadavg_start")))
    if isinstance(a, (list, tuple)):
        a = a[0]
    return (
        f"; load average at start {a:.1f} on {d.get('cpu_count') or (d.get('machine') or {}).get('cpus', '?')} cores"
        if isinstance(a, (int, float))
        else ""
    )


# ============================================================================ generators (data → markdown)
def gen_env_throughput(d: dict, source: str = "benchmarks/results/env_throughput.json") -> str:
    rows = []
    ens = any("lean_ens_sps" in r for r in d["results"])
    for r in d["results"]:
        rows.append(
            [
                str(r["B"]),
                _n(r["lean_sps"]),
                _n(r.get("lean_sps_cpu_time")),
                *([_n(r.get("lean_ens_sps")), _n(r.get("ens_over_single_cpu_time"), "{:.2f}×")] if ens else []),
                _n(r["stored_sps"]),
                _n(r.get("gym_sps")),
                _n(r.get("lean_over_gym"), "{:.1f}×"),
            ]
        )
    t = d.get("targets") or {}
    note = ""
    if t:
        note = (
            f"\nTargets: lean ≥ {t.get('lean_sps_target', 0):,} steps/s at the "
            f"largest B — **{'met' if t.get('lean_target_met') else 'not met'}**; "
            f"lean / gym ≥ {t.get('ratio_target', 0):.0f}× at B = 1024 — "
            f"**{ {True: 'met', False: 'not met', None: 'not measured'}[t.get('ratio_target_met')] }**"
        )
        if "ens_target_met" in t:
            note += (
                f"; a {t.get('ensemble_members')}-member ROM ensemble ≥ {t.get('ens_ratio_target', 0):.1f}× the "
                f"single-ROM throughput at the largest B (CPU time) — **{'met' if t['ens_target_met'] else 'not met'}**"
            )
        note += ".\n"
    hdr = [
        "B",
        "lean (`evaluate_policy`)",
        "lean per CPU-second",
        *([f"lean, {t.get('ensemble_members', '?')}-ROM ensemble", "ensemble / single (CPU time)"] if ens else []),
        "stored (`env.rollout`)",
        "Gymnasium `SyncVectorEnv`",
        "lean / gym",
    ]
    return (
        _table(hdr, rows)
        + note
        + _src(
            source,
            f"; {d.get('data', '?')} data, {d.get('dtype', '?')}, "
            f"{d.get('torch_threads', '?')} torch thread(s){_load_avg(d)}",
        )
    )


def gen_mpc_solve_time(d: dict, source: str = "benchmarks/results/mpc_solve_time.json") -> str:
    rows = []
    cases = len({r.get("case") for r in d["mpc"]}) > 1
    for r in d["mpc"]:
        rows.append(
            ([str(r.get("case", "?"))] if cases else [])
            + [
                str(r["controller"]),
                str(r["solver"]),
                f"{r['median_s'] * 1e3:.0f} ms",
                f"{r['p95_s'] * 1e3:.0f} ms",
                f"{r['s_per_day']:.1f}",
                _n(r.get("cpu_s_per_day"), "{:.1f}"),
                str(r["fallbacks"]),
                f"{r['cost']:.2f}",
                _n(r.get("ratio_median_to_rl"), "{:,.0f}"),
                str(r.get("iteration_cap_fallbacks", "?")),
            ]
        )
    extra = []
    if d.get("default_solver"):
        extra.append(f'default solver (`solver="auto"`): **{d["default_solver"]}**')
    for key, t in (d.get("target") or {}).items():  # key: controller/solver/case
        controller, solver = (key.split("/") + ["?"])[:2]
        extra.append(
            f"{controller} with {solver}: {t['s_per_day']:.1f} s/day vs target "
            f"{t.get('target_s_per_day', d.get('target_s_per_day', '?'))} s — "
            f"**{'met' if t['meets_target'] else 'not met'}**"
        )
    base = d.get("baseline") or {}
    if base.get("ratios"):
        extra.append(
            f"side by side with `torchrl_bldg/control` at {base.get('ref', '?')}: "
            + ", ".join(
                f"{r['controller']}{' ' + r['case'] if cases else ''} {r['s_per_day']:.2f}× faster "
                f"(cost {r['cost_diff_pct']:+.4f} %, fallbacks {r['fallbacks'][0]} → {r['fallbacks'][1]})"
                for r in base["ratios"]
            )
        )
    o = d.get("oracle")
    if o:
        mc = o["mean_cost"]
        extra.append(
            f"oracle (shrinking horizon, {o['solver']}): never worse than rule-based on all "
            f"{len(o['cases'])} cases: **{o['never_worse_than_rule_based']}**; mean cost DR "
            f"{mc['mpc_dr']:.1f} vs {mc['rb_dr']:.1f}, non-DR {mc['mpc_nodr']:.1f} vs {mc['rb_nodr']:.1f}"
        )
    hdr = ["case"] * cases + [
        "controller",
        "solver",
        "median / step",
        "p95 / step",
        "s per day",
        "CPU s per day",
        "fallbacks",
        "day cost",
        "× RL decision",
        "iteration-cap fallbacks",
    ]
    rl = d.get("rl_decision") or {}
    tail = "".join(f"\n- {e}" for e in extra)
    return (
        _table(hdr, rows)
        + (f"\nRL decision: median {rl['median_s'] * 1e6:.0f} µs per step." if rl.get("median_s") else "")
        + tail
        + "\n"
        + _src(
            source,
            f"; plant {d.get('plant', 'rom')}{'' if cases else '; case ' + str(d.get('case', '?'))}{_load_avg(d)}",
        )
    )


def gen_es_generation(d: dict) -> str:
    rows = []
    for r in d["rows"]:
        rows.append(
            [
                f"{r['population']} × {r['episodes_per_member']}",
                f"{r['roofline_s']:.3f} s",
                f"{r['vmap_lowrank_s']:.3f} s ({r['vmap_lowrank_ratio']:.2f}×)",
                f"{r['vmap_dense_ratio']:.1f}×",
                f"{r['loop_ratio']:.0f}×",
                _n(r.get("hand_batched_ratio"), "{:.2f}×"),
                _n(r.get("generation_ratio"), "{:.2f}×"),
            ]
        )
    hdr = [
        "population × episodes",
        "roofline",
        "vmap, low-rank (default)",
        "vmap, dense",
        "Python loop",
        "same maths without vmap",
        "full generation vs shared-weight rollout",
    ]
    tm = d.get("target_met")
    return (
        _table(hdr, rows)
        + f"\nTarget ({d.get('target', '?')}): **{ {True: 'met', False: 'not met', None: 'not measured'}[tm] }**.\n"
        + _src("benchmarks/results/es_generation.json", f"; {d.get('threads', '?')} thread(s)")
    )


def gen_ppo_throughput(d: dict) -> str:
    a, b = d.get("torchrl_bldg") or {}, d.get("sb3") or {}
    rows = []
    for name, s in (("torchrl_bldg (TorchRL)", a), ("Stable-Baselines3", b)):
        if s:
            rows.append(
                [
                    name,
                    _n(s.get("frames_per_s")),
                    _n(s.get("frames_per_s_cpu")),
                    _n(s.get("collect_frames_per_s")),
                    _n(s.get("update_frames_per_s")),
                ]
            )
    if d.get("ratio_vs_sb3") is not None:
        rows.append(
            [
                "ratio",
                f"**{d['ratio_vs_sb3']:.2f}×**",
                _n(d.get("ratio_vs_sb3_cpu"), "{:.2f}×"),
                _n(d.get("collect_ratio_vs_sb3"), "{:.2f}×"),
                _n(d.get("update_ratio_vs_sb3"), "{:.2f}×"),
            ]
        )
    c = d.get("config") or {}
    tm = d.get("target_met")
    hdr = ["PPO frames / s", "wall", "per CPU-second", "collection", "update"]
    return (
        _table(hdr, rows)
        + (
            f"\nTarget ≥ {d.get('target_ratio', '?')}× SB3: "
            f"**{ {True: 'met', False: 'not met', None: 'not measured'}[tm] }**.\n"
        )
        + _src(
            "benchmarks/results/ppo_throughput.json",
            f"; {c.get('num_envs', '?')} envs × {c.get('steps', '?')} steps per batch, "
            f"{c.get('epochs', '?')} epochs, minibatch {c.get('minibatch', '?')}{_load_avg(d)}",
        )
    )


def gen_generic(d: dict, rel: str) -> str:
    """Any benchmark JSON: its ``rows``/``results`` list as a table, else its scalar entries."""
    rows = d.get("rows") or d.get("results")
    if isinstance(rows, list) and rows and isinstance(rows[0], dict):
        cols = [k for k, v in rows[0].items() if isinstance(v, (int, float, str, bool)) or v is None]
        body = [[_n(r.get(k), "{:.4g}") if isinstance(r.get(k), float) else str(r.get(k)) for k in cols] for r in rows]
        return _table(cols, body) + _src(rel)
    items = [
        [k, (f"{v:.4g}" if isinstance(v, float) else str(v))]
        for k, v in d.items()
        if isinstance(v, (int, float, str, bool))
    ]
    return _table(["quantity", "value"], items) + _src(rel)


def _eval_runs(res: dict) -> str:
    """The MLflow evaluation run id(s) of ``analysis/results.json``, for a source line."""
    rid = (res.get("runs") or {}).get("evaluate")
    rid = (
        "`, `".join(map(str, rid)) if isinstance(rid, list) else rid
    )  # merged evaluation folders (analysis.merge_eval)
    return f"; MLflow evaluation run(s) `{rid}`"


def gen_table_iii(res: dict, plant: str) -> str:
    from .report import md_table_iii

    return md_table_iii(res, plant) + _src(
        "analysis/results.json", _eval_runs(res) + "; full report: [analysis/report.md](../analysis/report.md)"
    )


#: the README's headline rows: the paper's learners, the best learner and the baselines (when present)
HEADLINE = ("ES→DPC (refit 1)", "ES→DPC", "RL-PPO", "RL-ES", "MPC-ROM", "MPC-LIN", "rule-based")


def gen_headline(res: dict) -> str:
    """The README's results table: each headline controller's cost over MPC-ROM's on both plants (95 % CI)."""
    from .report import fmt_ci, ratio_ci

    plants = [p for p in ("rom", "energyplus") if p in res and "MPC-ROM" in res[p]]
    label = {"rom": "ROM", "energyplus": "EnergyPlus"}
    head = ["controller"] + [f"{label[p]} {k}" for p in plants for k in ("DR", "non-DR")]
    rows = []
    for n in HEADLINE:
        if not all(n in res[p] for p in plants):
            continue
        cells = [n]
        for p in plants:
            ref = res[p]["MPC-ROM"]
            cells += [fmt_ci(res[p][n][k] / ref[k], ratio_ci(res, p, n, "MPC-ROM", k)) for k in ("dr", "non_dr")]
        rows.append(cells)
    note = (
        "Mean daily cost over MPC-ROM's (lower is better; MPC-ROM = 1) on the August test days, with and without "
        "a DR event; learners over their training seeds with a 95 % interval."
    )
    src = "_Generated from `analysis/results.json` by `python -m analysis.readme_tables`; every row and plant: "
    return note + "\n\n" + _table(head, rows) + "\n" + src + "[docs/RESULTS.md](docs/RESULTS.md)._\n"


def gen_goals(res: dict) -> str:
    """The goal and the paper's ratios as the report states them (sentences from the numbers)."""
    from .report import comparisons, goal_sentences, paper_sentences

    plants = {p: res[p] for p in ("rom", "energyplus") if p in res}
    comp = comparisons(plants)
    return (
        "\n".join(goal_sentences(plants, comp) + [""] + paper_sentences(comp, plants))
        + "\n"
        + _src("analysis/results.json", _eval_runs(res))
    )


def gen_plant(res: dict) -> str:
    """The ROM → EnergyPlus table and the best learner against the plant goals (as in the report)."""
    from .plant import md_rom_to_plant, plant_goal_sentences, refit_mpc_sentences, structure_mpc_sentences
    from .report import learners

    plants = {p: res[p] for p in ("rom", "energyplus", "own_rom") if p in res}
    return (
        md_rom_to_plant(plants)
        + "\n"
        + "\n".join(
            plant_goal_sentences(plants, learners(plants))
            + refit_mpc_sentences(plants)
            + structure_mpc_sentences(plants, learners(plants))
        )
        + "\n"
        + _src("analysis/results.json", _eval_runs(res))
    )


def gen_es_ray_scaling(d: dict) -> str:
    k = int(d["max_actors"])

    def eff(r: dict) -> float:  # JSON turned the actor counts into string keys
        e = r["efficiency_per_actor"]
        return float(e.get(str(k), e.get(k)))

    rows = [
        [f"{r['population']} × {r['episodes_per_member']}", f"{r['local_s']:.2f}"]
        + [f"{r[f'ray{j}_s']:.2f}" for j in range(1, k + 1)]
        + [f"{eff(r):.2f}"]
        for r in d["rows"]
    ]
    hdr = ["population × days", "local [s]"] + [f"Ray, {j} actor{'s' * (j > 1)} [s]" for j in range(1, k + 1)]
    hdr.append(f"efficiency per actor at {k}")
    pays = d.get("population_where_actors_pay")
    note = (
        f"Adding actors pays (efficiency ≥ 0.8 at {k} actors) from population {pays} on"
        if pays
        else f"At no population measured does adding actors pay (efficiency ≥ 0.8 at {k} actors)"
    )
    return (
        _table(hdr, rows)
        + f"\nSeconds per ES generation (rollouts + update), best of the repeats, one torch thread{_load_avg(d)}. "
        + note
        + ".\n"
        + _src("benchmarks/results/es_ray_scaling.json")
    )


def gen_training(d: dict) -> str:
    def f(x, fmt="{:,.1f}"):
        return "–" if x is None else fmt.format(x)

    rows = [
        [
            r["stage"],
            f(r.get("wall_time_s"), "{:,.0f}"),
            f(r.get("env_steps"), "{:,.0f}"),
            f(r["val_nodr"]),
            f(r["val_dr"]),
            f(r.get("change_pct_nodr"), "{:+.1f} %"),
            f(r.get("change_pct_dr"), "{:+.1f} %"),
            f"`{r.get('mlflow_run_id')}`",
        ]
        for r in d["rows"]
    ]
    hdr = [
        "stage",
        "wall time [s]",
        "env steps (joined axis)",
        "val. cost non-DR",
        "val. cost DR",
        "vs ES non-DR",
        "vs ES DR",
        "MLflow run",
    ]
    return (
        _table(hdr, rows)
        + f"\n{d.get('note', '')}.\n"
        + _src("analysis/training.json", f"; two-stage parent run `{d.get('two_stage_run')}`")
    )


def gen_compute_curve(d: dict) -> str:
    from .compute_curve import md_table

    return (
        md_table(d["points"])
        + "\n"
        + "\n".join(d["findings"])
        + "\n\nTest protocol on the ROM over MPC-ROM on the same cases; a row's interval is over its seeds and the"
        " cases (one seed: over the cases).\n"
        + _src("analysis/compute_curve.json", "; figure `analysis/figures/compute_curve.png`")
    )


def gen_rom_orders(d: dict) -> str:
    from .rom_orders import md_table

    sel = d["selection"]
    return (
        md_table(d)
        + f"\n{d['verdict']}\n\nController: {sel['controller']}; solver {sel['solver']}. EnergyPlus plant, July "
        f"training days {', '.join(sel['days'])}, each without DR and with a DR event of seed {sel['dr_seed']}; "
        f"{sel['lead_days']} lead days under the rule-based controller; free runs: 24 h on the validation days "
        "Aug 1–10 of the excitation run.\n" + _src("analysis/rom_orders.json")
    )


def _bench(name: str, fn: Callable[[dict], str] | None = None, command: str | None = None):
    rel = f"benchmarks/results/{name}.json"
    return {
        "source": rel,
        "command": command or f"python benchmarks/{name}.py",
        "render": fn or (lambda d: gen_generic(d, rel)),
    }


GENERATORS: dict[str, dict[str, Any]] = {
    "env_throughput": _bench("env_throughput", gen_env_throughput),
    "env_throughput_ls11": _bench(
        "env_throughput_ls11",
        lambda d: gen_env_throughput(d, "benchmarks/results/env_throughput_ls11.json"),
        "python benchmarks/env_throughput.py --rom-order 1,1",
    ),
    "mpc_solve_time": _bench("mpc_solve_time", gen_mpc_solve_time),
    "mpc_of_energyplus": _bench(
        "mpc_of_energyplus",
        lambda d: gen_mpc_solve_time(d, "benchmarks/results/mpc_of_energyplus.json"),
        "python benchmarks/mpc_solve_time.py --horizons 48 --models of --plant energyplus --solvers auto "
        "--no-oracle --case 8-3-dr,8-7-dr --baseline <ref> --out benchmarks/results/mpc_of_energyplus.json",
    ),
    "es_generation": _bench("es_generation", gen_es_generation),
    "ppo_throughput": _bench("ppo_throughput", gen_ppo_throughput),
    "dpc_step": _bench("dpc_step"),
    "training": {
        "source": "analysis/training.json",
        "command": "python -m analysis.training --two-stage outputs/two_stage/<run> --dpc outputs/dpc/<run>",
        "render": gen_training,
    },
    "table_iii_rom": {
        "source": "analysis/results.json",
        "key": "rom",
        "command": "python -m analysis.report --eval outputs/evaluate/<run>",
        "render": lambda d: gen_table_iii(d, "rom"),
    },
    "headline": {
        "source": "analysis/results.json",
        "key": "rom",
        "command": "python -m analysis.report --eval outputs/evaluate/<run>",
        "render": gen_headline,
    },
    "goals": {
        "source": "analysis/results.json",
        "key": "rom",
        "command": "python -m analysis.report --eval outputs/evaluate/<run>",
        "render": gen_goals,
    },
    "es_ray_scaling": _bench("es_ray_scaling", gen_es_ray_scaling),
    "compute_curve": {
        "source": "analysis/compute_curve.json",
        "key": "points",
        "command": "make compute-curve",
        "render": gen_compute_curve,
    },
    "rom_orders": {
        "source": "analysis/rom_orders.json",
        "key": "rows",
        "command": "python -m analysis.rom_orders",
        "render": gen_rom_orders,
    },
    "plant": {
        "source": "analysis/results.json",
        "key": "energyplus",
        "command": "python -m analysis.report --eval outputs/evaluate/<run> (evaluation with plant=both)",
        "render": gen_plant,
    },
    "table_iii_energyplus": {
        "source": "analysis/results.json",
        "key": "energyplus",
        "command": "python -m analysis.report --eval outputs/evaluate/<run> (evaluation with plant=both)",
        "render": lambda d: gen_table_iii(d, "energyplus"),
    },
}


def render_block(
    name: str, root: Path = ROOT, results_dir: Path | None = None, analysis_json: Path | None = None
) -> str:
    """The markdown of one block (a "not measured yet" line when its source is absent)."""
    g = GENERATORS[name]
    src = Path(g["source"])
    if src.parts[0] == "benchmarks" and results_dir is not None:
        path = Path(results_dir) / src.name
    elif src.parts[0] == "analysis" and analysis_json is not None:  # results.json as given, the others beside it
        path = Path(analysis_json) if src.name == "results.json" else Path(analysis_json).parent / src.name
    else:
        path = root / src
    if not path.is_file():
        return f"_Not measured yet: run `{g['command']}` (writes `{g['source']}`)._\n"
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise ValueError(f"{path}: not valid JSON ({e}); rerun `{g['command']}`") from e
    if "key" in g and g["key"] not in data:
        return f"_Not measured yet: `{g['source']}` has no `{g['key']}` results; run `{g['command']}`._\n"
    try:
        return g["render"](data)
    except (KeyError, TypeError) as e:
        raise ValueError(f"{path}: unexpected layout for block {name!r} (missing {e}); rerun `{g['command']}`") from e


def regenerate(text: str, **kw) -> tuple[str, list[str], list[str]]:
    """``(new_text, names_of_blocks_found, names_of_unknown_blocks)``."""
    found, unknown = [], []
    begins = re.findall(r"<!-- BEGIN generated:([A-Za-z0-9_]+) -->", text)
    ends = re.findall(r"<!-- END generated:([A-Za-z0-9_]+) -->", text)
    if sorted(begins) != sorted(ends):
        raise ValueError(f"unbalanced generated markers: BEGIN {begins} vs END {ends}")

    def sub(m: re.Match) -> str:
        name = m.group("name")
        found.append(name)
        if name not in GENERATORS:
            unknown.append(name)
            return m.group(0)
        return m.group(1) + render_block(name, **kw) + m.group(4)

    return MARKER.sub(sub, text), found, unknown


def missing_input(option: str, given: str | None, folder: bool) -> str | None:
    """The error line for a named input (``--results`` folder, ``--analysis`` file) that does not exist."""
    if given is None or (Path(given).is_dir() if folder else Path(given).is_file()):
        return None
    what = "folder" if folder else "file"
    return (
        f"error: {option} {given}: no such {what} (a named input must exist; without {option} "
        "the default's missing files read as not measured yet)"
    )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m analysis.readme_tables",
        description=__doc__.split("\n\n")[0] + " Blocks: " + ", ".join(GENERATORS) + ".",
    )
    ap.add_argument(
        "--readme",
        action="append",
        default=None,
        help="markdown file to update; repeat for several (default: README.md and docs/RESULTS.md)",
    )
    ap.add_argument("--results", default=None, help="benchmark JSON folder (default: benchmarks/results)")
    ap.add_argument(
        "--analysis",
        default=None,
        help="evaluation results JSON (default: analysis/results.json); training.json and compute_curve.json beside it",
    )
    ap.add_argument(
        "--check", action="store_true", help="write nothing; exit 1 when a block differs from what the sources give"
    )
    a = ap.parse_args(argv)
    files = [Path(f) for f in a.readme] if a.readme else [ROOT / "README.md", ROOT / "docs" / "RESULTS.md"]
    for readme in files:
        if not readme.is_file():
            print(f"error: {readme}: no such file", file=sys.stderr)
            return 2
    for line in (missing_input("--results", a.results, True), missing_input("--analysis", a.analysis, False)):
        if line:
            print(line, file=sys.stderr)
            return 2
    kw = {
        "results_dir": Path(a.results) if a.results else None,
        "analysis_json": Path(a.analysis) if a.analysis else None,
    }
    codes = [update(readme, a.check, kw) for readme in files]
    return max(codes)


def update(readme: Path, check: bool, kw: dict) -> int:
    """Regenerate (or with ``check`` compare) the blocks of one markdown file; the exit status."""
    text = readme.read_text()
    try:
        new, found, unknown = regenerate(text, **kw)
    except ValueError as e:
        print(f"error: {readme}: {e}", file=sys.stderr)
        return 2
    for u in unknown:
        print(f"warning: {readme}: no generator for block {u!r} (known: {', '.join(GENERATORS)})", file=sys.stderr)
    if not found:
        print(
            f"warning: {readme}: no <!-- BEGIN generated:<name> --> blocks (known names: {', '.join(GENERATORS)})",
            file=sys.stderr,
        )
    if check:
        old_blocks = {m.group("name"): m.group("body") for m in MARKER.finditer(text)}
        new_blocks = {m.group("name"): m.group("body") for m in MARKER.finditer(new)}
        stale = [n for n in found if old_blocks.get(n) != new_blocks.get(n)]
        if stale:
            print(f"{readme}: stale generated blocks: {', '.join(stale)} (run `python -m analysis.readme_tables`)")
            return 1
        print(f"{readme}: {len(found)} generated blocks up to date")
        return 0
    if new != text:
        tmp = readme.with_suffix(readme.suffix + ".tmp")
        tmp.write_text(new)
        tmp.replace(readme)
    print(f"{readme}: regenerated {len(found)} blocks ({', '.join(found) or 'none'})")
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
