"""DPC step time: forward + backward through the 288-step ROM rollout vs a forward-only rollout.

For each batch of training days (``--episodes``, default 16, 128) with the shared policy MLP
``[108, 256, 128, 128, 64, 64, 32, 16, 6]``, measures side by side in one run, interleaved
(A, B, A, B … so load changes hit both):

* ``lean``     — ``BuildingEnv.evaluate_policy`` (no grad, reused buffers: the ES path);
* ``forward``  — the same rollout with ``differentiable=True`` (graph kept), forward only;
* ``step``     — one full DPC gradient step (:meth:`torchrl_bldg.dpc.DPC.step`: fresh cases,
  forward with graph, backward through all 288 steps, clipping, Adam), and with truncated
  BPTT (``--bptt``, default 48) for comparison.

Reports the median wall time of ``--repeats`` timed runs after one warm-up, with one torch
thread, and the ratios ``step / lean`` and ``step / forward`` (the price of the gradient).
The last line is a JSON object with every figure, also written to
``benchmarks/results/dpc_step.json`` (``--out``)::

    python benchmarks/dpc_step.py                       # ~1–2 min on 2 quiet cores
    python benchmarks/dpc_step.py --episodes 16 --repeats 2
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time
from pathlib import Path

import torch

from torchrl_bldg.cli import run_main

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "dpc_step.json"


def _timed(fn) -> float:
    t0 = time.perf_counter()
    fn()
    return time.perf_counter() - t0


def bench(episodes: int, repeats: int, bptt: int) -> dict:
    from torchrl_bldg.dpc import DPC, DPCConfig
    from torchrl_bldg.envs import BuildingEnv
    from torchrl_bldg.modules import PolicyMLP

    env = BuildingEnv(episodes, mode="train", seed=0)
    policy = PolicyMLP(seed=0)
    cases = env.sample_cases(episodes)
    full = DPC(policy, DPCConfig(episodes_per_step=episodes, steps=10**6))
    trunc = DPC(PolicyMLP(seed=0), DPCConfig(episodes_per_step=episodes, steps=10**6, bptt_truncation=bptt))

    def lean():
        env.evaluate_policy(policy.act, cases)

    def forward():
        out = env.evaluate_policy(policy.act, cases, differentiable=True)
        del out

    runs = {
        "lean": lean,
        "forward": forward,
        "step": lambda: full.step(env),
        f"step_bptt{bptt}": lambda: trunc.step(env),
    }
    for fn in runs.values():  # warm-up
        fn()
    times: dict[str, list[float]] = {k: [] for k in runs}
    for _ in range(repeats):
        for k, fn in runs.items():
            times[k].append(_timed(fn))
    med = {k: statistics.median(v) for k, v in times.items()}
    steps = episodes * 288
    row = {"episodes": episodes, "env_steps": steps}
    row.update({f"{k}_s": v for k, v in med.items()})
    row["step_over_lean"] = med["step"] / med["lean"]
    row["step_over_forward"] = med["step"] / med["forward"]
    row[f"step_bptt{bptt}_over_step"] = med[f"step_bptt{bptt}"] / med["step"]
    row["lean_env_steps_per_s"] = steps / med["lean"]
    row["dpc_env_steps_per_s"] = steps / med["step"]
    return row


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument(
        "--episodes", type=int, nargs="+", default=[16, 128], help="training days per gradient step (batch sizes)"
    )
    ap.add_argument("--repeats", type=int, default=3, help="timed runs per measurement (median)")
    ap.add_argument("--bptt", type=int, default=48, help="truncation length of the truncated-BPTT comparison")
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1: robust on a shared machine)")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="where to write the JSON (also printed as the last line)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = []
    print(f"{'episodes':>8} {'lean s':>8} {'fwd s':>8} {'step s':>8} {'bptt s':>8} {'step/lean':>9} {'step/fwd':>9}")
    for n in args.episodes:
        r = bench(n, args.repeats, args.bptt)
        rows.append(r)
        print(
            f"{n:>8} {r['lean_s']:>8.3f} {r['forward_s']:>8.3f} {r['step_s']:>8.3f} "
            f"{r[f'step_bptt{args.bptt}_s']:>8.3f} {r['step_over_lean']:>8.1f}x {r['step_over_forward']:>8.1f}x"
        )
    out = {
        "benchmark": "dpc_step",
        "rows": rows,
        "bptt": args.bptt,
        "repeats": args.repeats,
        "threads": args.threads,
        "load_average": list(os.getloadavg()),
        "torch": torch.__version__,
        "machine": f"{platform.machine()} {os.cpu_count()} cpus",
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(out, indent=1))
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    sys.exit(run_main(main))
