"""MPC solve time per step vs one RL policy decision, and the shrinking-horizon oracle check.

1. **Solve time.** For the controllers ``--models`` (``rom`` = MPC-ROM, ``lin`` = MPC-LIN,
   ``of`` = the offset-free MPC-ROM-OF) at horizons ``--horizons`` (default 12, 24, 48)
   and each solver in ``--solvers`` (default: the default solver — cyipopt/IPOPT when
   installed — then ripopt),
   one full closed-loop day (288 steps) of each case of ``--case`` (default Aug 2 with its DR
   event) runs on ``--plant`` (the ROM env, default, or the EnergyPlus plant); per decision
   we record the wall time of the controller
   call (problem update + solve + checks). Reported: median and p95 per step [s], total
   per simulated day [s] (wall, and CPU of this process + solver processes), fallbacks (and
   those after IPOPT's iteration cap), the day's cost, IPOPT iterations, the solves' starts
   (warm / cold / robust / retry) and the solver phases (setup / solve / load) [s].

   ``--baseline REF`` (e.g. ``HEAD``) times every configuration twice, side by side: on the
   working tree and with ``torchrl_bldg/control`` as committed at ``REF`` (the rest of the
   package from the working tree), each run in its own one-thread process
   (``OMP_NUM_THREADS=1``), alternating which goes first; it prints the ratios baseline / new
   of the seconds per day (wall and CPU) and of the iterations, and the cost difference [%].
2. **RL decision.** A forward pass of the shared policy MLP
   ``[108, 256, 128, 128, 64, 64, 32, 16, 6]`` (tanh) on one observation, one torch
   thread, median over ``--rl-calls`` calls. Ratios MPC step / RL decision are printed.
3. **Oracle check** (``--oracle``, default on): MPC-ROM with the shrinking horizon to the
   end of the day, re-planning every ``--oracle-resolve`` steps, against the rule-based
   controller on all ten test days with and without DR (PROBLEM.md §7 cases), in parallel over
   ``--workers`` processes (tqdm bar). Passes if MPC is never worse on any case.

Literature reference: MPC with a 48-step look-ahead at about 430–480 s per simulated day
with Pyomo + IPOPT. Targets here (one thread, on the ROM, the shipped (3,3) ROM): ≤ 5 s per day
for MPC-ROM and ≤ 60 s per day for MPC-LIN at horizon 48 with the default solver and 0 fallbacks.
The machine's load average is recorded: on a shared 2-core box wall times include waiting
for the CPU (compare the CPU figures).

    python benchmarks/mpc_solve_time.py                        # everything (~15 min on 2 cores)
    python benchmarks/mpc_solve_time.py --horizons 48 --models rom --solvers auto --no-oracle
    python benchmarks/mpc_solve_time.py --horizons 48 --models rom,lin,of --solvers auto --no-oracle --baseline HEAD
    python benchmarks/mpc_solve_time.py --horizons 48 --models of --plant energyplus --solvers auto --no-oracle
The last line printed is a JSON object with every figure; it is also written to
``benchmarks/results/mpc_solve_time.json`` (``--out``). Top-level ``default_solver`` names
the solver ``MPCController(solver="auto")`` uses here.
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):  # one thread (MUMPS's BLAS too)
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import io  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import resource  # noqa: E402
import shutil  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tarfile  # noqa: E402
import tempfile  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

#: targets per simulated day at h = 48 on the ROM, one thread (issue 34): MPC-ROM, MPC-LIN
TARGET_S_PER_DAY = 5.0
TARGET_LIN_S_PER_DAY = 60.0
RESULTS = Path(__file__).resolve().parent / "results" / "mpc_solve_time.json"
LITERATURE_S_PER_DAY = (430.0, 480.0)
ROOT = Path(__file__).resolve().parents[1]
#: ``--models`` keys: controller options
MODELS = {"rom": {"linearized": False}, "lin": {"linearized": True}, "of": {"linearized": False, "offset_free": True}}


def load_building(force_synthetic: bool = False):
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.data.dataset import ASSETS_DIR, DEFAULT_SITE, BuildingDataset

    d = ASSETS_DIR / DEFAULT_SITE
    if not force_synthetic and all(
        (d / f).exists() for f in ("dataset.json", "excitation.csv.gz", "baseline.csv.gz", "rom.json")
    ):
        return BuildingDataset.default(), ARXParams.load(d / "rom.json"), f"shipped:{DEFAULT_SITE}"
    import tempfile

    from torchrl_bldg.generation.synthetic import write_synthetic_dataset

    ds, rom = write_synthetic_dataset(tempfile.mkdtemp(prefix="synthetic_building_"))
    return ds, rom, "synthetic"


def cpu_seconds() -> float:
    s, c = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return s.ru_utime + s.ru_stime + c.ru_utime + c.ru_stime


def rl_decision_time(calls: int) -> dict[str, float]:
    """Median / p95 wall time [s] of one policy forward pass on a single observation."""
    try:
        from torchrl_bldg.modules.policy import PolicyMLP

        net, src = PolicyMLP(out_dim=6, seed=0), "torchrl_bldg.modules.policy.PolicyMLP"
    except ImportError:  # pragma: no cover - stand-in when the module is absent
        sizes = [108, 256, 128, 128, 64, 64, 32, 16, 6]
        layers: list[torch.nn.Module] = []
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
            layers += [torch.nn.Linear(a, b)] + ([torch.nn.Tanh()] if i < len(sizes) - 2 else [])
        net, src = torch.nn.Sequential(torch.nn.Tanh(), *layers), "torch.nn.Sequential"
    net.eval()
    x = torch.randn(1, 108)
    ts = np.empty(calls)
    with torch.no_grad():
        for _ in range(50):
            net(x)
        for i in range(calls):
            t0 = time.perf_counter()
            net(x)
            ts[i] = time.perf_counter() - t0
    return {"median_s": float(np.median(ts)), "p95_s": float(np.percentile(ts, 95)), "module": src}


def time_config(spec, env_kwargs, horizon: int, model: str, solver: str, plant: str = "rom") -> dict:
    """One closed-loop day of controller ``model`` (:data:`MODELS`) on ``plant``."""
    from torchrl_bldg.evaluation.closed_loop import MPCFactory, _make_env, run_episode

    env = _make_env([spec], env_kwargs)
    ctl = MPCFactory({"horizon": horizon, "solver": solver, **MODELS[model]})(env)
    c0, w0 = cpu_seconds(), time.perf_counter()
    if plant == "energyplus":
        from torchrl_bldg.evaluation.energyplus import PlantOptions, run_plant_case
        from torchrl_bldg.evaluation.rollout import ControllerActor

        res = run_plant_case(ControllerActor([ctl]), spec, env, PlantOptions.for_dataset(env_kwargs["dataset"]))
    else:
        res = run_episode(ctl, spec, env=env)
    wall, cpu = time.perf_counter() - w0, cpu_seconds() - c0
    st = np.asarray(ctl.solve_times)
    stats = ctl.stats()
    infos = ctl.solve_infos
    return {
        "controller": ctl.name,
        "model": model,
        "case": spec.label,
        "plant": plant,
        "solver": solver,
        "horizon": horizon,
        "linearized": MODELS[model]["linearized"],
        "median_s": float(np.median(st)),
        "p95_s": float(np.percentile(st, 95)),
        "s_per_day": float(st.sum()),
        "episode_wall_s": wall,
        "cpu_s_per_day": cpu,
        "fallbacks": int(ctl.fallback_count),
        "iteration_cap_fallbacks": sum("Maximum number of iterations" in e.reason for e in ctl.fallback_log),
        "cost": res.totals["cost"],
        "interface": stats["interface"],
        "iterations": stats["iterations"],
        "max_iterations": max((i.iterations for i in infos), default=0),
        "starts": {k: sum(getattr(i, "start", "") == k for i in infos) for k in ("warm", "cold", "robust", "retry")},
        "phase_s": stats["phase_s"],
    }


def baseline_tree(ref: str) -> Path:
    """A copy of the working tree's ``torchrl_bldg`` with ``torchrl_bldg/control`` as committed at
    ``ref`` (``git archive``), in a temporary folder to put first on ``PYTHONPATH``."""
    tmp = Path(tempfile.mkdtemp(prefix="mpc_baseline_"))
    shutil.copytree(ROOT / "torchrl_bldg", tmp / "torchrl_bldg", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.rmtree(tmp / "torchrl_bldg" / "control")
    data = subprocess.run(
        ["git", "-C", str(ROOT), "archive", ref, "torchrl_bldg/control"], check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tf:
        tf.extractall(tmp, filter="data")
    return tmp


def run_worker(job: dict, tree: Path | None) -> dict:
    """:func:`time_config` of ``job`` in a fresh one-thread process importing ``torchrl_bldg`` from
    ``tree`` (a :func:`baseline_tree`) or from the working tree (None)."""
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1", MKL_NUM_THREADS="1")
    env["PYTHONPATH"] = os.pathsep.join([str(tree or ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
    out = subprocess.run(
        [sys.executable, __file__, "--worker", json.dumps(job)], env=env, check=True, capture_output=True, text=True
    ).stdout
    return json.loads(out.strip().splitlines()[-1])


def parse_cases(text: str) -> list:
    """``M-D[-dr]`` (comma-separated) or ``all``: protocol cases (PROBLEM.md §7)."""
    from torchrl_bldg.data.dr import evaluation_cases

    cases = evaluation_cases()
    if text == "all":
        return cases
    proto = {(c.month, c.day, c.dr is not None): c for c in cases}
    out = []
    for item in text.split(","):
        parts = item.split("-")
        out.append(proto[(int(parts[0]), int(parts[1]), len(parts) > 2 and parts[2].lower() == "dr")])
    return out


def case_key(spec) -> str:
    """The ``--case`` key of a protocol case (``M-D`` or ``M-D-dr``)."""
    return f"{spec.month}-{spec.day}" + ("-dr" if spec.dr is not None else "")


def pair_ratios(b: dict, r: dict) -> dict:
    """Baseline ``b`` over new ``r``: time and iteration ratios, the cost difference [%]."""
    return {
        "controller": r["controller"],
        "case": r["case"],
        "s_per_day": b["s_per_day"] / r["s_per_day"],
        "cpu_s_per_day": b["cpu_s_per_day"] / r["cpu_s_per_day"],
        "iterations": b["iterations"] / max(r["iterations"], 1),
        "cost_diff_pct": 100.0 * (r["cost"] - b["cost"]) / abs(b["cost"]),
        "fallbacks": (b["fallbacks"], r["fallbacks"]),
        "iteration_cap_fallbacks": (b["iteration_cap_fallbacks"], r["iteration_cap_fallbacks"]),
    }


def worker_main(job: dict) -> None:
    torch.set_num_threads(1)
    ds, rom, _ = load_building(job.get("synthetic", False))
    (spec,) = parse_cases(job["case"])
    env_kwargs = {"dataset": ds, "rom": rom, "dtype": torch.float64}
    print(json.dumps(time_config(spec, env_kwargs, job["horizon"], job["model"], job["solver"], job["plant"])))


def row_line(r: dict, rl_median: float | None = None) -> str:
    starts = ", ".join(f"{k} {v}" for k, v in r.get("starts", {}).items() if v)
    line = (
        f"{r['controller']:>14s} {r['solver']:>8s} {r['case']:>24s}: median {r['median_s'] * 1e3:7.1f} ms  "
        f"p95 {r['p95_s'] * 1e3:7.1f} ms  {r['s_per_day']:6.1f} s/day (CPU {r['cpu_s_per_day']:6.1f} s)  "
        f"fallbacks {r['fallbacks']} (iteration cap {r['iteration_cap_fallbacks']})  cost {r['cost']:8.3f}  "
        f"iters {r['iterations']} (max {r['max_iterations']}; {starts})  phases "
        f"{', '.join(f'{k} {v:.1f} s' for k, v in r['phase_s'].items())}"
    )
    if rl_median:
        line += f"  = {r['median_s'] / rl_median:9.0f} × RL decision"
    return line


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizons", default="12,24,48")
    ap.add_argument(
        "--solvers",
        default="all",
        help="comma list of cyipopt,ripopt,ipopt; auto = the default solver only; all = default solver + ripopt",
    )
    ap.add_argument("--models", default="rom,lin", help="comma list of rom,lin,of (MPC-ROM, MPC-LIN, MPC-ROM-OF)")
    ap.add_argument(
        "--case", default="8-2-dr", help="M-D[-dr] (comma list, or all): days of the timing runs, with their DR events"
    )
    ap.add_argument("--plant", default="rom", choices=("rom", "energyplus"), help="plant of the timing runs")
    ap.add_argument(
        "--baseline",
        default=None,
        metavar="REF",
        help="also time torchrl_bldg/control as committed at git REF, side by side (separate processes)",
    )
    ap.add_argument("--rl-calls", type=int, default=2000)
    ap.add_argument("--oracle", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--oracle-resolve", type=int, default=12, help="re-plan every N steps in the oracle run")
    ap.add_argument("--oracle-solver", default="auto", help="auto = cyipopt if installed else ripopt")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--out", default=str(RESULTS), help="also write the JSON here ('' = do not)")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)  # internal: one job (JSON), print its row
    args = ap.parse_args()
    if args.worker is not None:
        worker_main(json.loads(args.worker))
        return
    torch.set_num_threads(1)

    from torchrl_bldg.control.mpc import default_solver, describe_solver, solver_available
    from torchrl_bldg.data.dr import evaluation_cases
    from torchrl_bldg.evaluation.closed_loop import MPCFactory, RuleBasedFactory
    from torchrl_bldg.evaluation.parallel import evaluate_parallel

    ds, rom, data_src = load_building(args.synthetic)
    env_kwargs = {"dataset": ds, "rom": rom, "dtype": torch.float64}
    load0 = os.getloadavg()

    specs = parse_cases(args.case)
    dflt = default_solver()
    if args.solvers in ("auto", "all"):
        solvers = [dflt] + (["ripopt"] if args.solvers == "all" and dflt != "ripopt" else [])
    else:
        solvers = args.solvers.split(",")
    horizons = [int(h) for h in args.horizons.split(",")]
    models = args.models.split(",")
    unknown = [m for m in models if m not in MODELS]
    if unknown:
        ap.error(f"unknown --models {unknown}; choose from {sorted(MODELS)}")
    tree = baseline_tree(args.baseline) if args.baseline else None

    rl = rl_decision_time(args.rl_calls)
    print(
        f"data: {data_src}; cases {', '.join(s.label for s in specs)}; plant {args.plant}; "
        f"load average {load0[0]:.2f} (1 min) on {os.cpu_count()} CPUs"
        + ("" if load0[0] <= 1.5 else " (> 1.5: timings include waiting for a CPU; compare the CPU figures)")
    )
    print(f"default MPC solver: {dflt} = {describe_solver(dflt)}")
    print(f"RL policy decision ({rl['module']}): median {rl['median_s'] * 1e6:.1f} µs, p95 {rl['p95_s'] * 1e6:.1f} µs")
    if tree is not None:
        print(f"baseline: torchrl_bldg/control at {args.baseline} (copy in {tree}); each run in its own process")

    rows, base_rows, pairs = [], [], []
    for solver in solvers:
        for model in models:
            for h in horizons:
                for spec in specs:
                    job = {"case": case_key(spec), "horizon": h, "model": model, "solver": solver}
                    job.update(plant=args.plant, synthetic=args.synthetic)
                    if tree is None:
                        r = time_config(spec, env_kwargs, h, model, solver, args.plant)
                    else:  # side by side, alternating which runs first
                        order = [False, True] if len(pairs) % 2 == 0 else [True, False]
                        got = {b: run_worker(job, tree if b else None) for b in order}
                        r, b = got[False], got[True]
                        base_rows.append(b)
                        pairs.append(pair_ratios(b, r))
                    r["ratio_median_to_rl"] = r["median_s"] / rl["median_s"]
                    rows.append(r)
                    print(row_line(r, rl["median_s"]), flush=True)
                    if tree is not None:
                        print("      baseline " + row_line(base_rows[-1]), flush=True)
                        q = pairs[-1]
                        print(
                            f"      baseline / new: s/day {q['s_per_day']:.2f}×, CPU {q['cpu_s_per_day']:.2f}×, "
                            f"iterations {q['iterations']:.2f}×; cost new - baseline {q['cost_diff_pct']:+.4f} %",
                            flush=True,
                        )
    target = {}
    for r in rows:
        if r["horizon"] == 48 and r["model"] in ("rom", "lin") and r["plant"] == "rom":
            goal = TARGET_S_PER_DAY if r["model"] == "rom" else TARGET_LIN_S_PER_DAY
            key = f"{r['controller']}/{r['solver']}/{r['case']}"
            target[key] = {
                "s_per_day": r["s_per_day"],
                "cpu_s_per_day": r["cpu_s_per_day"],
                "target_s_per_day": goal,
                "meets_target": r["s_per_day"] <= goal and r["fallbacks"] == 0,
                "speedup_vs_literature": LITERATURE_S_PER_DAY[0] / r["s_per_day"],
            }
            print(
                f"{r['controller']} ({r['solver']}, {r['case']}): {r['s_per_day']:.1f} s/day (CPU "
                f"{r['cpu_s_per_day']:.1f} s) vs target {goal:.0f} s "
                f"({'met' if r['s_per_day'] <= goal else 'NOT met'}); literature 430–480 s/day → "
                f"{LITERATURE_S_PER_DAY[0] / r['s_per_day']:.0f}× faster"
            )

    oracle = None
    if args.oracle:
        o_solver = args.oracle_solver
        if o_solver == "auto":
            o_solver = "cyipopt" if solver_available("cyipopt") else "ripopt"
        cases = evaluation_cases()
        t0 = time.perf_counter()
        rb = evaluate_parallel(RuleBasedFactory(), cases, n_workers=1, env_kwargs=env_kwargs, progress=False)
        mpc = evaluate_parallel(
            MPCFactory({"horizon": None, "resolve_every": args.oracle_resolve, "solver": o_solver}),
            cases,
            n_workers=args.workers,
            env_kwargs=env_kwargs,
            progress=not args.no_progress,
            desc="MPC-ROM oracle",
        )
        wall = time.perf_counter() - t0
        per_case = []
        for a, b in zip(mpc, rb):
            per_case.append(
                {
                    "case": a.spec.label,
                    "mpc": a.totals["cost"],
                    "rule_based": b.totals["cost"],
                    "fallbacks": a.totals.get("ctl_fallbacks", 0),
                }
            )
            flag = "ok" if a.totals["cost"] <= b.totals["cost"] + 1e-9 else "WORSE"
            print(
                f"oracle {a.spec.label:>24s}: MPC-ROM shrinking "
                f"{a.totals['cost']:8.3f}  rule-based {b.totals['cost']:8.3f}  {flag}"
            )
        never_worse = all(p["mpc"] <= p["rule_based"] + 1e-9 for p in per_case)
        mean = lambda key, dr: float(np.mean([p[key] for p, c in zip(per_case, cases) if (c.dr is not None) == dr]))  # noqa: E731
        oracle = {
            "solver": o_solver,
            "resolve_every": args.oracle_resolve,
            "never_worse_than_rule_based": never_worse,
            "mean_cost": {
                "mpc_dr": mean("mpc", True),
                "mpc_nodr": mean("mpc", False),
                "rb_dr": mean("rule_based", True),
                "rb_nodr": mean("rule_based", False),
            },
            "cases": per_case,
            "wall_s": wall,
        }
        print(
            f"oracle: never worse than rule-based on all {len(cases)} cases: "
            f"{never_worse}; mean cost DR {oracle['mean_cost']['mpc_dr']:.3f} "
            f"vs {oracle['mean_cost']['rb_dr']:.3f}, non-DR {oracle['mean_cost']['mpc_nodr']:.3f} "
            f"vs {oracle['mean_cost']['rb_nodr']:.3f} ({wall:.0f} s)"
        )

    result = {
        "benchmark": "mpc_solve_time",
        "data": data_src,
        "default_solver": dflt,
        "case": spec.label,
        "machine": {
            "cpus": os.cpu_count(),
            "loadavg_start": load0,
            "loadavg_end": os.getloadavg(),
            "python": platform.python_version(),
        },
        "rl_decision": rl,
        "plant": args.plant,
        "mpc": rows,
        "baseline": None if tree is None else {"ref": args.baseline, "mpc": base_rows, "ratios": pairs},
        "target_s_per_day": TARGET_S_PER_DAY,
        "target_lin_s_per_day": TARGET_LIN_S_PER_DAY,
        "target": target,
        "oracle": oracle,
    }
    line = json.dumps(result)
    if args.out:
        Path(args.out).parent.mkdir(parents=True, exist_ok=True)
        Path(args.out).write_text(line + "\n")
    print(line)


if __name__ == "__main__":
    main()
