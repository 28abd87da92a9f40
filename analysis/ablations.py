"""What moves ES and PPO: one-knob variants of each stage, trained, evaluated on the test protocol, tabled.

Usage::

    python -m analysis.ablations train --seeds 0 [--variants paper,pair-rank] [--budget 1] [--jobs 2]
    python -m analysis.ablations train --stage ppo --seeds 0 --budget 0.5 --jobs 2
    python -m analysis.ablations evaluate        # the test protocol on the ROM: every trained variant + MPC-ROM
    python -m analysis.ablations table           # analysis/ablations.json and ablations.md (the report's section)

An ES variant is the ES stage of ``make reproduce`` (``recipes/es.py``: population 128, 2 days per
member, 150 generations = 1×) with the overrides of :data:`ES_VARIANTS`; a variant that changes the
env steps per generation (population, days per member) gets the generations that keep the env steps
of the budget. A PPO variant is the PPO stage (``recipes/ppo.py``, 5.6 M frames = 1×, its 840 s
wall-time cap, doubled here so that runs sharing the cores still compare at equal frames) with
the overrides of :data:`PPO_VARIANTS`, warm-started from the ES row
:data:`PPO_PARENT` of the same seed and budget 1 (its ``policy_best``). The ES rows pin
:data:`ES_BASELINE` (the settings before this study), so the ``paper`` row stays what it was. A run is
``<out>/<stage>/<variant>-b<budget>-s<seed>/``; a finished one is kept, a cut one is resumed.

``evaluate`` runs ``recipes/evaluate.py plant=rom`` on the Table III cases: MPC-ROM once, then every
trained run's best-validated policy in one run, and each ratio is paired by case; the interval is
:func:`analysis.stats.stratified_bootstrap_ci` (seeds and cases; one seed: cases only). ``table``
also reads each ES run's mean gradient signal-to-noise (``es/snr``,
:func:`torchrl_bldg.es.core.pair_spread`) from its metrics file, and marks rows with fewer than
three seeds as one-seed screens.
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
from .stats import _case_matrix, goal_verdict, stratified_bootstrap_ci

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
}
STAGES = {"es": ES_VARIANTS, "ppo": PPO_VARIANTS}
#: the ES row whose policy (budget 1, same seed) every PPO variant fine-tunes: the shipped ES defaults
PPO_PARENT = "init-rb+obs-norm"
PPO_FRAMES, PPO_WALL_S = 5_600_000, 840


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


def ppo_parent(out: Path, seed: int) -> Path:
    """The ES policy a PPO variant of ``seed`` starts from."""
    return out / "es" / run_name(PPO_PARENT, 1.0, seed) / "policy_best"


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
    parent = ppo_parent(out, seed)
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
    parent = ppo_parent(out, seed)
    if stage == "ppo" and not parent.is_dir():
        raise FileNotFoundError(
            f"{run.name}: its ES parent {parent} is not trained (train --variants {PPO_PARENT} --seeds {seed})"
        )
    if (run / "config.yaml").is_file():
        cmd = [sys.executable, f"recipes/{stage}.py", "--no-progress", "--resume", str(run)]
    log = out / "logs" / f"{run.name}.log"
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


def evaluate(out: Path, days: list[list[int]] = DAYS) -> Path:
    """MPC-ROM on the test cases once (``<out>/reference``), then every finished run's ``policy_best``
    in one ``recipes/evaluate.py plant=rom`` run (``<out>/eval``, rerun whenever called: seconds)."""
    runs = trained_runs(out)
    if not runs:
        raise FileNotFoundError(f"{out}/es: no finished ablation run (python -m analysis.ablations train first)")
    if not (out / "reference" / "results.json").is_file():
        subprocess.run(_evaluate_command(out, "reference", ["mpc-rom"], days), cwd=ROOT, check=True)
    entries = [f"{entry(r)}={r['dir'] / 'policy_best'}" for r in runs]
    subprocess.run(_evaluate_command(out, "eval", entries, days), cwd=ROOT, check=True)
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


def table(out: Path) -> dict[str, Any]:
    """Ratios to MPC-ROM of every (stage, variant, budget) over its seeds, paired by case."""
    runs = trained_runs(out)
    ev, ref = EvalRun.load(out / "eval"), EvalRun.load(out / "reference")
    if ev.cases != ref.cases:
        raise ValueError(f"{out}/eval and {out}/reference ran different cases: the ratios would not pair")
    d = pd.concat([daily_costs(ev.traces), daily_costs(ref.traces)], ignore_index=True)
    d = d[d["plant"] == "rom"]
    names = set(d["controller"])
    groups: dict[tuple[str, str, float], list[dict[str, Any]]] = {}
    for r in runs:
        if entry(r) in names:
            groups.setdefault((r["stage"], r["variant"], r["budget"]), []).append(r)
    stages: dict[str, list[dict[str, Any]]] = {stage: [] for stage in STAGES}
    order = {(st, v): i for st, vs in STAGES.items() for i, v in enumerate(vs)}
    for (stage, variant, budget), g in sorted(groups.items(), key=lambda kv: (order[kv[0][:2]], kv[0][2])):
        g = sorted(g, key=lambda r: r["seed"])
        row: dict[str, Any] = {
            "variant": variant,
            "what": STAGES[stage][variant][1],
            "budget": budget,
            "seeds": [r["seed"] for r in g],
            "screen": len(g) < 3,
            "command": "python "
            + " ".join(train_command(variant, budget, g[0]["seed"], Path("outputs/ablations"), stage)),
            "snr": _mean([mean_snr(r["dir"]) for r in g]) if stage == "es" else None,
            "env_steps": _mean([_summary(r["dir"]).get("env_steps") for r in g]),
            "wall_time_s": _mean([_summary(r["dir"]).get("wall_time_s") for r in g]),
            # env steps of this run (not of its parent) at which its best-validated policy was saved: 0 = the start
            "best_at_env_steps": [_best_at(r["dir"]) for r in g],
            "ratio_to_mpc_rom": {},
            "ci95": {},
        }
        if stage == "es":
            row["generations"] = generations(variant, budget)
        for key, flag in DAY_TYPES:
            mm = _case_matrix(d[d["has_dr"] == flag], [*map(entry, g), "MPC-ROM"], f"{stage} {variant} {budget:g}x")
            ratio, ci = stratified_bootstrap_ci(mm[:-1], mm[-1])
            row["ratio_to_mpc_rom"][key], row["ci95"][key] = ratio, list(ci)
        stages[stage].append(row)
    return {
        "protocol": {
            "plant": "rom",
            "days": sorted({(c["month"], c["day"]) for c in ev.cases}),
            "dr_seed": DR_SEED,
            "reference": "MPC-ROM",
        },
        "base": {
            "es": {"population": BASE_POP, "episodes_per_member": BASE_EPISODES, "generations": BASE_GENERATIONS},
            "ppo": {"frames": PPO_FRAMES, "max_wall_time_s": PPO_WALL_S, "parent": PPO_PARENT},
        },
        "evaluation": {"policies": _shown(out / "eval"), "reference": _shown(out / "reference")},
        # every run trained and was evaluated on the shipped dataset's ROM
        "rom": {"file": _shown(SHIPPED_ROM), "sha256": file_sha256(SHIPPED_ROM)},
        "stages": stages,
    }


def _shown(path: Path) -> str:
    """``path`` relative to the repository when it lies inside it (the JSON is committed)."""
    try:
        return str(path.resolve().relative_to(ROOT))
    except ValueError:
        return str(path)


def _best_at(run: Path) -> int | None:
    s = _summary(run)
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


def md_table(rows: list[dict[str, Any]], snr: bool) -> str:
    """The rows of one stage's table (ES: with the mean SNR; PPO: where its best policy was saved)."""
    last = " mean SNR |" if snr else " best policy at (M frames, per seed) |"
    head = "| variant | what | budget | seeds | DR / MPC-ROM | non-DR / MPC-ROM |" + last
    lines = [head, "|---" * 7 + "|"]
    for r in rows:
        cells = []
        for key, _ in DAY_TYPES:
            lo, hi = r["ci95"][key]
            cells.append(f"{r['ratio_to_mpc_rom'][key]:.3f}× [{lo:.3f}–{hi:.3f}]")
        seeds = ",".join(map(str, r["seeds"])) + (" (screen)" if r["screen"] else "")
        line = f"| `{r['variant']}` | {r['what']} | {r['budget']:g}× | {seeds} | {cells[0]} | {cells[1]} |"
        if snr:
            line += " – |" if r["snr"] is None else f" {r['snr']:.3f} |"
        else:
            at = r.get("best_at_env_steps") or []
            line += " " + ", ".join("–" if b is None else f"{b / 1e6:.2f}" for b in at) + " |"
        lines.append(line)
    return "\n".join(lines)


#: what issue-sized parts of the study these tables do not hold yet (said under them, not hidden)
NOT_MEASURED = {
    "es": "a zone-temperature history in the observation (`obs.zone_history`), the 48-step weather forecast "
    "(`obs.forecast`) and the 4× rows beyond one-seed screens of `paper` and `init-rb+obs-norm`",
    "ppo": "a learning-rate schedule, the zone history and the forecast in the observation, the 1× row beyond a "
    "one-seed screen, and 4×",
}
#: the paper's ratios to MPC-ROM (Table III) that each stage's rows are held against
PAPER = {"es": {"dr": 1.37, "non_dr": 1.13}, "ppo": {"dr": 1.19, "non_dr": 1.08}}
DAY_WORD = {"dr": "DR", "non_dr": "non-DR"}


def findings(res: dict[str, Any], stage: str) -> list[str]:
    """Measured sentences: the best row with three seeds against the paper's ratio, and PPO against its parent."""
    rows = [r for r in res["stages"][stage] if not r["screen"]]
    if not rows:
        return [f"- No {stage.upper()} row has three seeds yet: the screens decide nothing."]
    best = min(rows, key=lambda r: sum(r["ratio_to_mpc_rom"].values()))
    out = []
    for key, _ in DAY_TYPES:
        r, (lo, hi) = best["ratio_to_mpc_rom"][key], best["ci95"][key]
        goal = PAPER[stage][key]
        v = goal_verdict((lo, hi), upper=goal)
        gap = {
            "met": "",
            "not met": f": even the interval's lower end is {lo - goal:.3f} above it",
            "undecided": f": the interval's upper end is {hi - goal:.3f} above it",
        }[v]
        out.append(
            f"- Best {stage.upper()} row over three seeds, `{best['variant']}` ({best['budget']:g}×), {DAY_WORD[key]}: "
            f"{r:.3f}× [{lo:.3f}–{hi:.3f}] against the paper's {goal}×: **{v}**{gap}."
        )
    if stage == "ppo":
        parent = next(
            (r for r in res["stages"]["es"] if r["variant"] == res["base"]["ppo"]["parent"] and r["budget"] == 1), None
        )
        if parent is not None:
            for key, _ in DAY_TYPES:
                ahead = best["ci95"][key][1] < parent["ci95"][key][0]
                out.append(
                    f"- {DAY_WORD[key]}: `{best['variant']}` {best['ratio_to_mpc_rom'][key]:.3f}× against its ES "
                    f"parent's {parent['ratio_to_mpc_rom'][key]:.3f}×: "
                    + ("ahead (the intervals do not overlap)." if ahead else "not shown ahead (the intervals overlap).")
                )
    return out


def md_section(res: dict[str, Any]) -> list[str]:
    """The report's "What moves ES" and "What moves PPO" sections from ``ablations.json``."""
    b = res["base"]["es"]
    L = [
        "## What moves ES",
        "",
        "Generated by `python -m analysis.ablations table` from `analysis/ablations.json`. Each row is the ES "
        f"stage of `make reproduce` (population {b['population']}, {b['episodes_per_member']} days per member, "
        f"{b['generations']} generations = 1×) with the row's change, at equal env steps; its best-validated policy "
        "runs the Table III test cases on the ROM, over MPC-ROM on the same cases (paired by case; 95 % "
        "stratified-bootstrap interval over seeds and cases, over the cases alone for a one-seed screen). "
        "Mean SNR: the fitness spread between the two members of an antithetic pair (same days) over the spread "
        "of the pair means (different days), averaged over the generations. Each row's command is in the JSON "
        "(`stages.<stage>[].command`); `python -m analysis.ablations train --variants <v> --seeds 0,1,2` reruns one.",
        "",
        md_table(res["stages"]["es"], snr=True) if res["stages"]["es"] else "Not measured yet.",
        "",
        *findings(res, "es"),
        f"- Not measured here yet: {NOT_MEASURED['es']}.",
        "",
    ]
    if res["stages"].get("ppo"):
        p = res["base"]["ppo"]
        L += [
            "## What moves PPO",
            "",
            f"The PPO stage ({p['frames'] / 1e6:g} M frames = 1×; its {p['max_wall_time_s']} s cap × the budget "
            "doubled, so rows compare at equal frames) "
            f"warm-started from the policy of the ES row `{p['parent']}` (same seed, 1×), with one change; "
            "the same protocol. Its best-validated policy is the one registered; the last column says after how "
            "many of the run's frames it was saved (0.00: the ES parent itself, PPO never validated better).",
            "",
            md_table(res["stages"]["ppo"], snr=False),
            "",
            *findings(res, "ppo"),
            f"- Not measured here yet: {NOT_MEASURED['ppo']}.",
            "",
        ]
    return L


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
        print(evaluate(a.out, json.loads(a.days) if a.days else DAYS))
    else:
        res = table(a.out)
        a.json.write_text(json.dumps(res, indent=1, ensure_ascii=False) + "\n")
        md = "\n".join(md_section(res))
        a.json.with_suffix(".md").write_text(md)
        print(md)
    return 0


if __name__ == "__main__":
    sys.exit(run_main(main))
