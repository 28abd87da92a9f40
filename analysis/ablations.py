"""What moves ES, PPO and DPC, and what a forecast is worth: one-knob variants of each stage, trained,
evaluated on the test protocol, tabled.

Usage::

    python -m analysis.ablations train --seeds 0 [--variants paper,pair-rank] [--budget 1] [--jobs 2]
    python -m analysis.ablations train --stage ppo --seeds 0 --budget 0.5 --jobs 2
    python -m analysis.ablations train --stage dpc --variants default,forecast-perfect --seeds 0
    python -m analysis.ablations evaluate        # the test protocol on the ROM: every trained variant + the planners
    python -m analysis.ablations table           # analysis/ablations.json and ablations.md (the report's section)

An ES variant is the ES stage of ``make reproduce`` (``recipes/es.py``: population 128, 2 days per
member, 150 generations = 1×) with the overrides of :data:`ES_VARIANTS`; a variant that changes the
env steps per generation (population, days per member) gets the generations that keep the env steps
of the budget. A PPO variant is the PPO stage (``recipes/ppo.py``, 5.6 M frames = 1×, its 840 s
wall-time cap, doubled here so that runs sharing the cores still compare at equal frames) with
the overrides of :data:`PPO_VARIANTS`, warm-started from the ES row
:data:`PPO_PARENT` of the same seed and budget 1 (its ``policy_best``); a DPC variant likewise
(``recipes/dpc.py``, 400 steps = 1×, make reproduce's 900 s cap doubled). The observation variants
:data:`OBS_VARIANTS` (zone history, forecast) are rows of every stage: the ES row is the shipped
defaults plus the observation, and its PPO and DPC rows start from that ES row. The ES rows pin
:data:`ES_BASELINE` (the settings before this study), so the ``paper`` row stays what it was. A run is
``<out>/<stage>/<variant>-b<budget>-s<seed>/``; a finished one is kept, a cut one is resumed.

``evaluate`` runs ``recipes/evaluate.py plant=rom`` on the Table III cases: the planners of
:data:`REFERENCE` once (MPC-ROM, MPC-ROM with the noisy forecast, MPC-ROM-OF), then every
trained run's best-validated policy in one run, and each ratio is paired by case. The value of
information (the forecast rows with each learner's no-forecast row and the planners) is evaluated
the same way on the test days but the dataset's last one (``<out>/voi-*``: a forecast observation
needs the 48 rows after a day); the interval is
:func:`analysis.stats.stratified_bootstrap_ci` (seeds and cases; one seed: cases only). ``table``
also reads each ES run's mean gradient signal-to-noise (``es/snr``,
:func:`torchrl_bldg.es.core.pair_spread`) from its metrics file, and marks rows with fewer than
three seeds as one-seed screens. ``table`` keeps the rows of the committed table whose runs are not
under ``--out`` (trained on another machine; refused when MPC-ROM's cost moved), so a new row does
not need the whole study retrained (``--fresh``: only the runs under ``--out``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from torchrl_bldg.cli import run_main
from torchrl_bldg.data.dataset import ASSETS_DIR, DEFAULT_SITE, file_sha256

from .sources import EvalRun, daily_costs, seed_name
from .stats import _case_matrix, stratified_bootstrap_ci

ROOT = Path(__file__).resolve().parent.parent
DEFAULT_OUT = ROOT / "outputs" / "ablations"
DEFAULT_JSON = Path(__file__).resolve().parent / "ablations.json"
SHIPPED_ROM = ASSETS_DIR / DEFAULT_SITE / "rom.json"
#: make reproduce's ES stage (recipes/configs/two_stage.yaml es:): population, days per member, generations
BASE_POP, BASE_EPISODES, BASE_GENERATIONS = 128, 2, 150
#: Table III's test cases (recipes/configs/evaluate.yaml)
DAYS = [[8, d] for d in range(1, 11)]
DR_SEED = 2026
DAY_TYPES = (("dr", 1), ("non_dr", 0))
#: the ES stage before this study (RLlib's OpenAI-ES as the paper ran it), pinned so that its row does
#: not move when a default changes: every ES variant is this plus its own overrides
ES_BASELINE: dict[str, str] = {"policy.init_action": "center", "policy.obs_norm": "false"}
#: variant -> (recipes/es.py overrides on ES_BASELINE, what it changes)
ES_VARIANTS: dict[str, tuple[list[str], str]] = {
    "paper": ([], "OpenAI-ES as the paper ran it: Adam lr 1e-2, σ 0.02, L2 5e-3, centered ranks, box-centre start"),
    "lr-cosine": (["es.lr_schedule=cosine"], "lr cosine-decayed to 0.1× over the run"),
    "sigma-cosine": (["es.sigma_schedule=cosine"], "σ cosine-decayed to 0.5× over the run"),
    "sgd": (["es.optimizer=sgd", "es.lr=1.0"], "SGD with momentum 0.9 (OpenAI-ES), lr 1.0"),
    "episodes-4": (["es.episodes_per_member=4"], "4 days per member (equal env steps: half the generations)"),
    "episodes-8": (["es.episodes_per_member=8"], "8 days per member (a quarter of the generations)"),
    "pop-683": (["es.population_size=683"], "population 683, the paper's (equal env steps: 28 generations)"),
    "no-l2": (["es.l2_coeff=0"], "no weight decay"),
    "pair-rank": (["es.fitness_shaping=pair_rank"], "signed ranks of the pair differences instead of population ranks"),
    "init-rule-based": (
        ["policy.init_action=rule-based"],
        "the initial action (output bias) at the rule-based controller's mean action instead of the box centre",
    ),
    "obs-norm": (
        ["policy.obs_norm=true"],
        "a running observation normalizer (MeanStdFilter) instead of the fixed affine one",
    ),
    "init-rb+lr-cosine": (
        ["policy.init_action=rule-based", "es.lr_schedule=cosine"],
        "the rule-based initial action and the cosine lr schedule",
    ),
    "init-rb+obs-norm": (
        ["policy.init_action=rule-based", "policy.obs_norm=true"],
        "the rule-based initial action and the running observation normalizer",
    ),
    "init-rb+obs-norm+lr-cosine": (
        ["policy.init_action=rule-based", "policy.obs_norm=true", "es.lr_schedule=cosine"],
        "the rule-based initial action, the running observation normalizer and the cosine lr schedule",
    ),
}


#: variant -> (recipes/ppo.py overrides, what it changes)
PPO_VARIANTS: dict[str, tuple[list[str], str]] = {
    "default": ([], "the PPO stage as shipped: actor lr 5e-5, σ_0 0.1, λ 0.95, clip 0.2, 5 critic-only batches"),
    "no-warmup": (["ppo.value_warmup_batches=0"], "no critic-only batches"),
    "warmup-20": (["ppo.value_warmup_batches=20"], "20 critic-only batches"),
    "init-std-0.03": (["model.init_std=0.03"], "initial exploration σ 0.03"),
    "gae-0.99": (["ppo.gae_lambda=0.99"], "GAE λ 0.99"),
    "clip-0.1": (["ppo.clip_epsilon=0.1"], "clip range 0.1"),
    "entropy-1e-3": (["ppo.entropy_coeff=0.001"], "entropy coefficient 1e-3"),
    "minibatch-512": (["ppo.minibatch_size=512", "ppo.epochs=2"], "minibatches of 512, 2 epochs"),
    "reward-scale-1e-3": (["ppo.reward_scale=0.001"], "reward scale 1e-3"),
    "lr-cosine": (["ppo.lr_schedule=cosine"], "both learning rates cosine-decayed to 0.1× over the run"),
}
#: the ES row whose policy (budget 1, same seed) every PPO and DPC variant fine-tunes: the shipped ES defaults
PPO_PARENT = "init-rb+obs-norm"
#: what the policy observes beyond the paper's 108-vector (envs/layout.py ObservationSpec): variant ->
#: (overrides, what it adds). Each is an ES row (the shipped ES defaults plus it) and a PPO and a DPC row
#: warm-started from that ES row, so the value of information is measured learner by learner
OBS_VARIANTS: dict[str, tuple[list[str], str]] = {
    "zh-3": (["obs.zone_history=3"], "the zone temperatures of the last 3 steps (the ROM's order) in the observation"),
    "forecast-perfect": (
        ["obs.forecast=perfect"],
        "the next 48 steps' T_out and solar gain, exact, in the observation",
    ),
    "forecast-noisy": (
        ["obs.forecast=noisy"],
        "the next 48 steps' T_out and solar gain with MPC's noisy-forecast error, in the observation",
    ),
}
_SHIPPED_ES = ES_VARIANTS[PPO_PARENT][0]
ES_VARIANTS.update({v: ([*_SHIPPED_ES, *ov], f"`{PPO_PARENT}` with {w}") for v, (ov, w) in OBS_VARIANTS.items()})
PPO_VARIANTS.update({v: (ov, f"{w}, from the ES row `{v}`") for v, (ov, w) in OBS_VARIANTS.items()})
#: variant -> (recipes/dpc.py overrides, what it changes): ES -> DPC as make reproduce runs it
DPC_VARIANTS: dict[str, tuple[list[str], str]] = {
    "default": ([], "ES -> DPC as make reproduce runs it: 400 steps of 128 days, full 288-step BPTT"),
    **{v: (ov, f"{w}, from the ES row `{v}`") for v, (ov, w) in OBS_VARIANTS.items()},
}
STAGES = {"es": ES_VARIANTS, "ppo": PPO_VARIANTS, "dpc": DPC_VARIANTS}
PPO_FRAMES, PPO_WALL_S = 5_600_000, 840
#: make reproduce's DPC stage: its wall-time cap (doubled here, as PPO's, so rows compare at equal steps)
DPC_WALL_S = 900


def _override(overrides: list[str], key: str, default: int) -> int:
    for o in overrides:
        k, _, v = o.partition("=")
        if k == key:
            return int(v)
    return default


def generations(variant: str, budget: float) -> int:
    """Generations of ``variant`` at ``budget`` × the ES stage's env steps."""
    ov = overrides("es", variant)
    per_gen = _override(ov, "es.population_size", BASE_POP) * _override(ov, "es.episodes_per_member", BASE_EPISODES)
    return max(1, round(budget * BASE_GENERATIONS * BASE_POP * BASE_EPISODES / per_gen))


def overrides(stage: str, variant: str) -> list[str]:
    """The recipe overrides of a variant: ES_BASELINE (ES) updated with the variant's own."""
    merged = dict(ES_BASELINE) if stage == "es" else {}
    merged.update(o.split("=", 1) for o in STAGES[stage][variant][0])
    return [f"{k}={v}" for k, v in merged.items()]


def parent_variant(variant: str) -> str:
    """The ES row a PPO or DPC variant starts from: its own observation's, else the shipped defaults'."""
    return variant if variant in OBS_VARIANTS else PPO_PARENT


def es_parent(out: Path, seed: int, variant: str = "default") -> Path:
    """The ES policy a PPO or DPC variant of ``seed`` starts from."""
    return out / "es" / run_name(parent_variant(variant), 1.0, seed) / "policy_best"


def run_name(variant: str, budget: float, seed: int) -> str:
    return f"{variant}-b{budget:g}-s{seed}"


def train_command(variant: str, budget: float, seed: int, out: Path, stage: str = "es") -> list[str]:
    """The ``recipes/<stage>.py`` call of one variant, budget and seed."""
    common = [
        "--no-progress",
        f"seed={seed}",
        f"run_name={run_name(variant, budget, seed)}",
        f"output_dir={out / stage}",
        "tracking.experiment=bldg-ablations",
        "tracking.register_name=null",
    ]
    if stage == "es":
        return [
            "recipes/es.py",
            *common,
            f"train.generations={generations(variant, budget)}",
            *overrides(stage, variant),
        ]
    parent = es_parent(out, seed, variant)
    if stage == "dpc":
        return [
            "recipes/dpc.py",
            *common,
            f"init_policy={parent}",
            f"dpc.steps={round(budget * 400)}",
            f"train.max_wall_time_s={2 * budget * DPC_WALL_S:g}",  # twice the stage's cap: rows compare at equal steps
            *overrides(stage, variant),
        ]
    return [
        "recipes/ppo.py",
        *common,
        f"init_policy={parent}",
        f"train.total_env_steps={round(budget * PPO_FRAMES)}",
        f"train.max_wall_time_s={2 * budget * PPO_WALL_S:g}",  # twice the stage's cap: rows compare at equal frames
        *overrides(stage, variant),
    ]


def _finished(run: Path) -> bool:
    try:
        return json.loads((run / "summary.json").read_text()).get("stopped") in ("completed", "max_wall_time")
    except (OSError, ValueError):
        return False


def train_one(stage: str, variant: str, budget: float, seed: int, out: Path) -> str:
    run = out / stage / run_name(variant, budget, seed)
    if _finished(run):
        return f"{run}: finished, kept"
    cmd = [sys.executable, *train_command(variant, budget, seed, out, stage)]
    parent = es_parent(out, seed, variant)
    if stage != "es" and not parent.is_dir():
        raise FileNotFoundError(
            f"{run.name}: its ES parent {parent} is not trained "
            f"(train --variants {parent_variant(variant)} --seeds {seed})"
        )
    if (run / "config.yaml").is_file():
        cmd = [sys.executable, f"recipes/{stage}.py", "--no-progress", "--resume", str(run)]
    log = out / "logs" / f"{stage}-{run.name}.log"
    log.parent.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    with log.open("a") as fh:
        rc = subprocess.run(cmd, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT).returncode
    if rc:
        raise RuntimeError(f"{run.name}: recipes/{stage}.py exited {rc} (log {log})")
    return f"{run}: trained in {time.time() - t0:.0f} s"


def trained_runs(out: Path) -> list[dict[str, Any]]:
    """Every finished run under ``out/<stage>`` with its stage, variant, budget and seed."""
    runs = []
    for stage, variants in STAGES.items():
        for run in sorted((out / stage).glob("*-b*-s*")):
            head, _, seed = run.name.rpartition("-s")
            variant, _, budget = head.rpartition("-b")
            if variant in variants and seed.isdigit() and _finished(run):
                runs.append(
                    {"stage": stage, "variant": variant, "budget": float(budget), "seed": int(seed), "dir": run}
                )
    return runs


def entry(r: dict[str, Any]) -> str:
    return seed_name(f"{r['stage'].upper()} {r['variant']}@{r['budget']:g}x", r["seed"])


def _evaluate_command(out: Path, name: str, entries: list[str], days: list[list[int]] = DAYS) -> list[str]:
    return [
        sys.executable,
        "recipes/evaluate.py",
        "--no-progress",
        f"output_dir={out}",
        f"run_name={name}",
        "plant=rom",
        "force=true",
        f"cases.days={json.dumps(days).replace(' ', '')}",
        f"cases.dr_seed={DR_SEED}",
        f"controllers={json.dumps(entries, ensure_ascii=False).replace(', ', ',')}",
        "tracking.experiment=bldg-ablations",
    ]


#: the planners on the same cases (``<out>/reference``): MPC-ROM (the ratios' denominator) with the perfect
#: forecast, with MPC's noisy one, and the offset-free MPC-ROM-OF, so the value-of-information table
#: holds the learners beside the planner with the same information
REFERENCE = {"mpc-rom": "MPC-ROM", "mpc-rom-noisy": "MPC-ROM (noisy)", "mpc-rom-of": "MPC-ROM-OF"}


def _reference_done(folder: Path, planners: list[str]) -> bool:
    try:
        return {REFERENCE[p] for p in planners} <= set(EvalRun.load(folder).table_iii["controller"])
    except (OSError, ValueError):
        return False


#: the forecast variants: their policies need the 48 rows after a test day, which the shipped dataset
#: lacks after its last day, so they are evaluated on the value-of-information cases only
FORECAST_VARIANTS = ("forecast-perfect", "forecast-noisy")
#: the dataset's last day (no rows after it for a forecast; MPC truncates its horizon at midnight)
LAST_DATA_DAY = (8, 10)


#: each learner's no-forecast row in the value-of-information study (ES: the shipped defaults)
VOI_NONE = {"es": PPO_PARENT, "ppo": "default", "dpc": "default"}


def in_voi(r: dict[str, Any]) -> bool:
    """A run of the value-of-information study: a learner's no-forecast row or a forecast row, at 1×."""
    return r["budget"] == 1 and r["variant"] in (VOI_NONE[r["stage"]], *FORECAST_VARIANTS)


def voi_days(days: list[list[int]]) -> list[list[int]]:
    """The value-of-information cases: ``days`` without the dataset's last day."""
    return [d for d in days if tuple(d) != LAST_DATA_DAY]


def evaluate(out: Path, days: list[list[int]] = DAYS, planners: list[str] = list(REFERENCE)) -> Path:
    """The planners of :data:`REFERENCE` on the test cases once (``<out>/reference``), then every finished
    run's ``policy_best`` but the forecast variants' in one ``recipes/evaluate.py plant=rom`` run
    (``<out>/eval``, rerun whenever called: seconds); then the value of information the same way on
    :func:`voi_days` (``<out>/voi-reference``, ``<out>/voi``: the no-forecast and forecast rows)."""
    runs = trained_runs(out)
    if not runs:
        raise FileNotFoundError(f"{out}/es: no finished ablation run (python -m analysis.ablations train first)")
    if "mpc-rom" not in planners:
        raise ValueError(f"planners={planners}: MPC-ROM is the ratios' denominator, it must be among them")
    studies = [("", [r for r in runs if r["variant"] not in FORECAST_VARIANTS], days)]
    if any(r["variant"] in FORECAST_VARIANTS for r in runs):
        studies.append(("voi-", [r for r in runs if in_voi(r)], voi_days(days)))
    for prefix, chosen, cases in studies:
        if not _reference_done(out / f"{prefix}reference", planners):
            subprocess.run(_evaluate_command(out, f"{prefix}reference", planners, cases), cwd=ROOT, check=True)
        entries = [f"{entry(r)}={r['dir'] / 'policy_best'}" for r in chosen]
        subprocess.run(_evaluate_command(out, f"{prefix}eval", entries, cases), cwd=ROOT, check=True)
    return out / "eval"


def mean_snr(run: Path) -> float | None:
    """Mean ``es/snr`` over the run's generations (its metrics file)."""
    vals = []
    path = run / "tracking" / "metrics.jsonl"
    if not path.is_file():
        return None
    for line in path.read_text().splitlines():
        v = json.loads(line).get("metrics", {}).get("es/snr")
        if v is not None and np.isfinite(v):
            vals.append(float(v))
    return float(np.mean(vals)) if vals else None


def _costs(out: Path, prefix: str = "") -> pd.DataFrame:
    """Daily ROM costs of ``<out>/<prefix>eval`` and ``<out>/<prefix>reference``, checked to pair."""
    ev, ref = EvalRun.load(out / f"{prefix}eval"), EvalRun.load(out / f"{prefix}reference")
    if ev.cases != ref.cases:
        raise ValueError(f"{out}/{prefix}eval and {prefix}reference ran different cases: the ratios would not pair")
    d = pd.concat([daily_costs(ev.traces), daily_costs(ref.traces)], ignore_index=True)
    return d[d["plant"] == "rom"]


def _ratio(d: pd.DataFrame, names: list[str], what: str) -> tuple[dict[str, float], dict[str, list[float]]]:
    """``names``' ratio to MPC-ROM per day type with its interval (paired by case)."""
    ratio, ci = {}, {}
    for key, flag in DAY_TYPES:
        mm = _case_matrix(d[d["has_dr"] == flag], [*names, "MPC-ROM"], what)
        ratio[key], lohi = stratified_bootstrap_ci(mm[:-1], mm[-1])
        ci[key] = list(lohi)
    return ratio, ci


def _rows(runs: list[dict[str, Any]], d: pd.DataFrame) -> dict[str, list[dict[str, Any]]]:
    """One row per (stage, variant, budget) of ``runs`` evaluated in ``d``, over its seeds."""
    names = set(d["controller"])
    groups: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in runs:
        if entry(r) in names:
            groups.setdefault((r["stage"], r["variant"], r["budget"]), []).append(r)
    stages: dict[str, list[dict[str, Any]]] = {stage: [] for stage in STAGES}
    order = {(st, v): i for st, vs in STAGES.items() for i, v in enumerate(vs)}
    for (stage, variant, budget), g in sorted(groups.items(), key=lambda kv: (order[kv[0][:2]], kv[0][2])):
        g = sorted(g, key=lambda r: r["seed"])
        sums = [_summary(r["dir"]) for r in g]
        ratio, ci = _ratio(d, [*map(entry, g)], f"{stage} {variant} {budget:g}x")
        row: dict[str, Any] = {
            "variant": variant,
            "what": STAGES[stage][variant][1],
            "budget": budget,
            "seeds": [r["seed"] for r in g],
            "screen": len(g) < 3,
            "command": "python "
            + " ".join(train_command(variant, budget, g[0]["seed"], Path("outputs/ablations"), stage)),
            "snr": _mean([mean_snr(r["dir"]) for r in g]) if stage == "es" else None,
            "env_steps": _mean([x.get("env_steps") for x in sums]),
            "wall_time_s": _mean([x.get("wall_time_s") for x in sums]),
            # env steps of this run (not of its parent) at which its best-validated policy was saved: 0 = the start
            "best_at_env_steps": [_best_at(x) for x in sums],
            # the best policy's validation cost (the July training days of the recipe's validation section)
            "val_cost": _mean([(x.get("best") or {}).get("val_cost") for x in sums]),
            "ratio_to_mpc_rom": ratio,
            "ci95": ci,
        }
        if stage == "es":
            row["generations"] = generations(variant, budget)
        stages[stage].append(row)
    return stages


def _planners(d: pd.DataFrame) -> dict[str, dict[str, Any]]:
    """The planners of :data:`REFERENCE` but MPC-ROM over MPC-ROM (over the cases alone)."""
    out = {}
    for name in REFERENCE.values():
        if name != "MPC-ROM" and name in set(d["controller"]):
            ratio, ci = _ratio(d, [name], name)
            out[name] = {"ratio_to_mpc_rom": ratio, "ci95": ci}
    return out


def _protocol(d: pd.DataFrame) -> dict[str, Any]:
    days = sorted({(int(m), int(dd)) for m, dd in zip(d["month"], d["day"])})
    return {"plant": "rom", "days": [list(x) for x in days], "dr_seed": DR_SEED, "reference": "MPC-ROM"}


def table(out: Path, previous: dict[str, Any] | None = None) -> dict[str, Any]:
    """Ratios to MPC-ROM of every (stage, variant, budget) over its seeds, paired by case, and of the
    other planners of :data:`REFERENCE`; the value-of-information rows on their own cases
    (``voi``); a row of ``previous`` (the committed table) whose runs are not under ``out`` is kept
    (see :func:`merge`)."""
    runs = trained_runs(out)
    d = _costs(out)
    ref_cost = {k: float(d[(d["controller"] == "MPC-ROM") & (d["has_dr"] == f)]["cost"].mean()) for k, f in DAY_TYPES}
    res = {
        "protocol": _protocol(d),
        "base": {
            "es": {"population": BASE_POP, "episodes_per_member": BASE_EPISODES, "generations": BASE_GENERATIONS},
            "ppo": {"frames": PPO_FRAMES, "max_wall_time_s": PPO_WALL_S, "parent": PPO_PARENT},
            "dpc": {"steps": 400, "max_wall_time_s": DPC_WALL_S},
        },
        "evaluation": {"policies": _shown(out / "eval"), "reference": _shown(out / "reference")},
        # every run trained and was evaluated on the shipped dataset's ROM
        "rom": {"file": _shown(SHIPPED_ROM), "sha256": file_sha256(SHIPPED_ROM)},
        # MPC-ROM's mean daily cost on the cases: a kept row's denominator must be this one
        "reference_cost": ref_cost,
        "planners": _planners(d),
        "stages": _rows([r for r in runs if r["variant"] not in FORECAST_VARIANTS], d),
        "kept": [],  # rows of the previous table kept because their runs are not here (merge)
    }
    if (out / "voi-eval").is_dir():
        dv = _costs(out, "voi-")
        res["voi"] = {
            "protocol": _protocol(dv),
            "evaluation": {"policies": _shown(out / "voi-eval"), "reference": _shown(out / "voi-reference")},
            "planners": _planners(dv),
            "stages": _rows([r for r in runs if in_voi(r)], dv),
        }
    return merge(res, previous) if previous else res


def merge(res: dict[str, Any], previous: dict[str, Any]) -> dict[str, Any]:
    """``res`` plus every row of ``previous`` that ``res`` does not recompute over at least its seeds
    (runs trained on another machine: only their table is committed); the kept rows are listed in
    ``res["kept"]``. Refused when the two tables ran different protocols or ROMs, or when MPC-ROM's
    daily cost moved by more than 0.1 % (the kept ratios would then not be over the same denominator)."""
    for key in ("protocol", "rom"):
        if json.loads(json.dumps(previous.get(key))) != json.loads(json.dumps(res[key])):  # as the JSON holds them
            raise ValueError(f"the previous table's {key} {previous.get(key)} is not this one's {res[key]}: not merged")
    old_cost = previous.get("reference_cost") or res["reference_cost"]
    for k, c in res["reference_cost"].items():
        if abs(c / old_cost[k] - 1) > 1e-3:
            raise ValueError(
                f"MPC-ROM's {k} cost moved from {old_cost[k]:.3f} to {c:.3f}: the kept rows would not pair"
            )
    kept = []
    for stage, rows in previous.get("stages", {}).items():
        new = {(r["variant"], r["budget"]): r for r in res["stages"].setdefault(stage, [])}
        for r in rows:
            mine = new.get((r["variant"], r["budget"]))
            if mine is None or not set(r["seeds"]) <= set(mine["seeds"]):
                new[(r["variant"], r["budget"])] = r
                kept.append(f"{stage} {r['variant']} {r['budget']:g}x")
        order = {v: i for i, v in enumerate(STAGES[stage])}
        res["stages"][stage] = sorted(new.values(), key=lambda r: (order.get(r["variant"], len(order)), r["budget"]))
    if "voi" not in res and "voi" in previous:  # its runs are not here either
        res["voi"] = previous["voi"]
        kept.append("voi")
    res["kept"] = kept
    return res


def _shown(path: Path) -> str:
    """``path`` relative to the repository when it lies inside it (the JSON is committed)."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def _best_at(s: dict[str, Any]) -> int | None:
    """Env steps of a run (its ``summary.json``) at which its best policy was saved, past its start."""
    best = (s.get("best") or {}).get("env_steps")
    return None if best is None else int(best) - int(s.get("env_steps_offset") or 0)


def _summary(run: Path) -> dict[str, Any]:
    try:
        return json.loads((run / "summary.json").read_text())
    except (OSError, ValueError):
        return {}


def _mean(xs: list[float | None]) -> float | None:
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="python -m analysis.ablations", description=__doc__.split("\n\n")[0])
    ap.add_argument("command", choices=("train", "evaluate", "table"))
    ap.add_argument("--stage", choices=tuple(STAGES), default="es", help="the stage whose variants train (default es)")
    ap.add_argument("--variants", default=None, help="comma-separated (default: all of the stage's)")
    ap.add_argument("--seeds", default="0", help="comma-separated training seeds (default 0: a one-seed screen)")
    ap.add_argument("--budget", type=float, default=1.0, help="× the stage's env steps (default 1)")
    ap.add_argument("--jobs", type=int, default=1, help="runs trained at once (each one torch thread)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help="runs and the evaluation (default outputs/ablations)")
    ap.add_argument("--json", type=Path, default=DEFAULT_JSON, help="the table (default analysis/ablations.json)")
    ap.add_argument(
        "--days", default=None, help="evaluate: test days as JSON, e.g. [[8,1]] (default: Table III's ten August days)"
    )
    ap.add_argument(
        "--planners",
        default=",".join(REFERENCE),
        help=f"evaluate: the planners run once on the cases (default {','.join(REFERENCE)}; mpc-rom is required)",
    )
    ap.add_argument(
        "--fresh",
        action="store_true",
        help="table: only the runs under --out (default: also keep the rows of --json whose runs are not there)",
    )
    a = ap.parse_args(argv)
    known = STAGES[a.stage]
    variants = [v for v in (a.variants or ",".join(known)).split(",") if v]
    bad = sorted(set(variants) - set(known))
    if bad:
        raise ValueError(f"--variants: unknown {a.stage} variants {bad}; known: {', '.join(known)}")
    try:
        seeds = [int(s) for s in a.seeds.split(",") if s]
    except ValueError:
        raise ValueError(f"--seeds={a.seeds!r}: expected comma-separated integers") from None
    if not 0 < a.budget < 100 or a.jobs < 1 or not seeds:
        raise ValueError("--budget must be in (0, 100), --jobs >= 1 and --seeds non-empty")
    if a.command == "train":
        jobs = [(v, a.budget, s) for s in seeds for v in variants]
        with ThreadPoolExecutor(a.jobs) as pool:
            for msg in pool.map(lambda j: train_one(a.stage, *j, a.out), jobs):
                print(msg, flush=True)
    elif a.command == "evaluate":
        planners = [p for p in a.planners.split(",") if p]
        bad = sorted(set(planners) - set(REFERENCE))
        if bad:
            raise ValueError(f"--planners: unknown {bad}; known: {', '.join(REFERENCE)}")
        print(evaluate(a.out, json.loads(a.days) if a.days else DAYS, planners))
    else:
        res = table(a.out, json.loads(a.json.read_text()) if a.json.is_file() and not a.fresh else None)
        a.json.write_text(json.dumps(res, indent=1, ensure_ascii=False) + "\n")
        from .ablations_report import md_section  # the report renders this module's table

        md = "\n".join(md_section(res))
        a.json.with_suffix(".md").write_text(md)
        print(md)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
