"""MPC solve time per step vs one RL policy decision, and the shrinking-horizon oracle check.

1. **Solve time.** For MPC-ROM and MPC-LIN at horizons ``--horizons`` (default 12, 24, 48)
   and each solver in ``--solvers`` (default: the default solver — cyipopt/IPOPT when
   installed — then ripopt),
   one full closed-loop day (288 steps) of ``--case`` (default Aug 2 with its DR event)
   runs through ``BuildingEnv``; per decision we record the wall time of the controller
   call (problem update + solve + checks). Reported: median and p95 per step [s], total
   per simulated day [s] (wall, and CPU of this process + solver processes), fallbacks,
   the day's cost, IPOPT iterations and the solver phases (setup / solve / load) [s].
2. **RL decision.** A forward pass of the shared policy MLP
   ``[108, 256, 128, 128, 64, 64, 32, 16, 6]`` (tanh) on one observation, one torch
   thread, median over ``--rl-calls`` calls. Ratios MPC step / RL decision are printed.
3. **Oracle check** (``--oracle``, default on): MPC-ROM with the shrinking horizon to the
   end of the day, re-planning every ``--oracle-resolve`` steps, against the rule-based
   controller on all ten test days with and without DR (PROBLEM.md §7 cases), in parallel over
   ``--workers`` processes (tqdm bar). Passes if MPC is never worse on any case.

Literature reference: MPC with a 48-step look-ahead at about 430–480 s per simulated day
with Pyomo + IPOPT. Target here: ≤ 10 s per day for MPC-ROM at horizon 48 with the
default solver and 0 fallbacks.
The machine's load average is recorded: on a shared 2-core box wall times include waiting
for the CPU (compare the CPU figures).

    python benchmarks/mpc_solve_time.py                        # everything (~15 min on 2 cores)
    python benchmarks/mpc_solve_time.py --horizons 48 --models rom --solvers auto --no-oracle
The last line printed is a JSON object with every figure; it is also written to
``benchmarks/results/mpc_solve_time.json`` (``--out``). Top-level ``default_solver`` names
the solver ``MPCController(solver="auto")`` uses here.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import resource
import time
from pathlib import Path

import numpy as np
import torch

TARGET_S_PER_DAY = 10.0
RESULTS = Path(__file__).resolve().parent / "results" / "mpc_solve_time.json"
LITERATURE_S_PER_DAY = (430.0, 480.0)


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


def time_config(spec, env_kwargs, horizon: int, linearized: bool, solver: str) -> dict:
    from torchrl_bldg.evaluation.closed_loop import MPCFactory, _make_env, run_episode

    env = _make_env([spec], env_kwargs)
    ctl = MPCFactory({"horizon": horizon, "linearized": linearized, "solver": solver})(env)
    c0, w0 = cpu_seconds(), time.perf_counter()
    res = run_episode(ctl, spec, env=env)
    wall, cpu = time.perf_counter() - w0, cpu_seconds() - c0
    st = np.asarray(ctl.solve_times)
    stats = ctl.stats()
    return {
        "controller": ctl.name,
        "solver": solver,
        "horizon": horizon,
        "linearized": linearized,
        "median_s": float(np.median(st)),
        "p95_s": float(np.percentile(st, 95)),
        "s_per_day": float(st.sum()),
        "episode_wall_s": wall,
        "cpu_s_per_day": cpu,
        "fallbacks": int(ctl.fallback_count),
        "cost": res.totals["cost"],
        "interface": stats["interface"],
        "iterations": stats["iterations"],
        "phase_s": stats["phase_s"],
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--horizons", default="12,24,48")
    ap.add_argument(
        "--solvers",
        default="all",
        help="comma list of cyipopt,ripopt,ipopt; auto = the default solver only; all = default solver + ripopt",
    )
    ap.add_argument("--models", default="rom,lin", help="comma list of rom,lin")
    ap.add_argument("--case", default="8-2-dr", help="M-D[-dr]: day of the timing runs, with its protocol DR event")
    ap.add_argument("--rl-calls", type=int, default=2000)
    ap.add_argument("--oracle", action=argparse.BooleanOptionalAction, default=True)
    ap.add_argument("--oracle-resolve", type=int, default=12, help="re-plan every N steps in the oracle run")
    ap.add_argument("--oracle-solver", default="auto", help="auto = cyipopt if installed else ripopt")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--synthetic", action="store_true")
    ap.add_argument("--no-progress", action="store_true")
    ap.add_argument("--out", default=str(RESULTS), help="also write the JSON here ('' = do not)")
    args = ap.parse_args()
    torch.set_num_threads(1)

    from torchrl_bldg.control.mpc import default_solver, describe_solver, solver_available
    from torchrl_bldg.data.dr import evaluation_cases
    from torchrl_bldg.evaluation.closed_loop import MPCFactory, RuleBasedFactory
    from torchrl_bldg.evaluation.parallel import evaluate_parallel

    ds, rom, data_src = load_building(args.synthetic)
    env_kwargs = {"dataset": ds, "rom": rom, "dtype": torch.float64}
    load0 = os.getloadavg()

    parts = args.case.split("-")
    month, day = int(parts[0]), int(parts[1])
    proto = {(c.month, c.day, c.dr is not None): c for c in evaluation_cases()}
    spec = proto[(month, day, len(parts) > 2 and parts[2].lower() == "dr")]
    dflt = default_solver()
    if args.solvers in ("auto", "all"):
        solvers = [dflt] + (["ripopt"] if args.solvers == "all" and dflt != "ripopt" else [])
    else:
        solvers = args.solvers.split(",")
    horizons = [int(h) for h in args.horizons.split(",")]
    models = args.models.split(",")

    rl = rl_decision_time(args.rl_calls)
    print(f"data: {data_src}; case {spec.label}; load average {load0[0]:.2f} (1 min) on {os.cpu_count()} CPUs")
    print(f"default MPC solver: {dflt} = {describe_solver(dflt)}")
    print(f"RL policy decision ({rl['module']}): median {rl['median_s'] * 1e6:.1f} µs, p95 {rl['p95_s'] * 1e6:.1f} µs")

    rows = []
    for solver in solvers:
        for model in models:
            for h in horizons:
                r = time_config(spec, env_kwargs, h, model == "lin", solver)
                r["ratio_median_to_rl"] = r["median_s"] / rl["median_s"]
                rows.append(r)
                print(
                    f"{r['controller']:>14s} {solver:>8s}: median "
                    f"{r['median_s'] * 1e3:7.1f} ms  p95 {r['p95_s'] * 1e3:7.1f} ms  "
                    f"{r['s_per_day']:6.1f} s/day (CPU {r['cpu_s_per_day']:6.1f} s)  fallbacks {r['fallbacks']}  "
                    f"cost {r['cost']:8.3f}  iters {r['iterations']}  phases "
                    f"{', '.join(f'{k} {v:.1f} s' for k, v in r['phase_s'].items())}  "
                    f"= {r['ratio_median_to_rl']:9.0f} × RL decision",
                    flush=True,
                )
    target = {}
    for r in rows:
        if r["horizon"] == 48 and not r["linearized"]:
            target[r["solver"]] = {
                "s_per_day": r["s_per_day"],
                "cpu_s_per_day": r["cpu_s_per_day"],
                "meets_target": r["s_per_day"] <= TARGET_S_PER_DAY and r["fallbacks"] == 0,
                "speedup_vs_literature": LITERATURE_S_PER_DAY[0] / r["s_per_day"],
            }
            print(
                f"MPC-ROM-H48 ({r['solver']}): {r['s_per_day']:.1f} s/day vs target {TARGET_S_PER_DAY:.0f} s "
                f"({'met' if r['s_per_day'] <= TARGET_S_PER_DAY else 'NOT met'}); literature 430–480 s/day → "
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
        "mpc": rows,
        "target_s_per_day": TARGET_S_PER_DAY,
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
