"""Seconds per ES generation: vmap population paths vs a Python loop vs the roofline.

For each population size P (default 64, 256, 683) × E episodes per member (default 1) it
times, side by side in one process:

* ``roofline`` — the same network with *shared* weights on the same P·E observations: one
  batched matmul chain per env step (what evaluating the population could cost at best);
* ``vmap_lowrank`` — the ES fast path: vmap over members of the fused low-rank perturbed
  forward (shared center matmul + rank-r per-member terms; :mod:`torchrl_bldg.es.population`);
* ``vmap_dense`` — the tensordict ``from_module``/``to_module`` vmap over materialized
  per-member parameters (i.i.d. Gaussian perturbations; batched matmuls);
* ``loop`` — a Python loop over members (per-member weights), measured on fewer steps;
* ``hand_batched`` (diagnostic) — the same low-rank math written with explicit batched ops,
  no ``vmap``: the gap to ``vmap_lowrank`` is ``vmap``'s dispatch overhead.

Policy times are per generation = 288 env steps of forward passes (measured on
``--steps`` steps and scaled; each timing is the best of ``--repeats`` interleaved
rounds to resist load from other processes). ``generation_s`` is one full ES generation
on the building env (rollout of P·E episodes + update) with the default path.
Ratios are to the roofline. The last line is JSON, also written to
``benchmarks/results/es_generation.json`` (``--out``).

Usage: ``python benchmarks/es_generation.py [--populations 64 256 683] [--episodes 1]
[--threads 1] [--steps 32] [--repeats 3] [--no-env]``
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

from torchrl_bldg.cli import run_main
from torchrl_bldg.es import ESConfig, OpenAIES
from torchrl_bldg.es.population import count_flops_per_obs, lowrank_factors, population_policy
from torchrl_bldg.modules import PolicyMLP

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "es_generation.json"

STEPS_PER_DAY = 288


def per_step_seconds(fn, x: torch.Tensor, steps: int) -> float:
    fn(x)  # warm-up (vmap tracing, allocator)
    t0 = time.perf_counter()
    for _ in range(steps):
        fn(x)
    return (time.perf_counter() - t0) / steps


def hand_batched(policy: PolicyMLP, factors, P: int, E: int):
    """Rank-1 perturbed forward with explicit (P, E, ·) batched ops (no vmap) — a diagnostic."""
    layers = list(policy.layers)

    def fwd(x: torch.Tensor) -> torch.Tensor:
        h = x.view(P, E, -1)
        for k, (lin, (u, v, vb)) in enumerate(zip(layers, factors)):
            z = torch.baddbmm(vb[:, None, None], h, v[:, :, None])  # (P, E, 1)
            x_k = torch.addcmul(lin.bias, z, u[:, None, :])  # bias + rank-1 term
            h = torch.addmm(x_k.view(P * E, -1), h.reshape(P * E, -1), lin.weight.t()).view(P, E, -1)
            if k < len(layers) - 1:
                h = torch.tanh(h)
        return h.reshape(P * E, -1)

    return fwd


def bench_policy(P: int, E: int, steps: int, loop_steps: int, repeats: int, dense: bool) -> dict:
    es = OpenAIES(PolicyMLP(seed=0), ESConfig(population_size=P, episodes_per_member=E, seed=0, perturbation="lowrank"))
    es_dense = OpenAIES(
        PolicyMLP(seed=0), ESConfig(population_size=P, episodes_per_member=E, seed=0, perturbation="dense")
    )
    noise = es.member_noise(0, 0, es.n_pairs)
    fns = {
        "roofline": lambda x: es.policy(x),
        "vmap_lowrank": population_policy(es.policy, noise, es.layout, es.config.sigma, E, "lowrank"),
        "hand_batched": hand_batched(es.policy, lowrank_factors(noise, es.layout, es.config.sigma), P, E),
    }
    if dense:
        dnoise = es_dense.member_noise(0, 0, es_dense.n_pairs)
        fns["vmap_dense"] = population_policy(es_dense.policy, dnoise, es_dense.layout, es.config.sigma, E, "dense")
        fns["loop"] = population_policy(es_dense.policy, dnoise, es_dense.layout, es.config.sigma, E, "loop")
    x = torch.randn(P * E, 108)
    best = {k: float("inf") for k in fns}
    with torch.no_grad():
        for _ in range(repeats):
            for k, fn in fns.items():
                n = loop_steps if k in ("loop", "vmap_dense") else steps
                best[k] = min(best[k], per_step_seconds(fn, x, n))
    out = {f"{k}_s": v * STEPS_PER_DAY for k, v in best.items()}
    roof = best["roofline"]
    out.update({f"{k}_ratio": v / roof for k, v in best.items() if k != "roofline"})
    out["roofline_gflops"] = count_flops_per_obs(es.policy) * P * E / roof / 1e9
    return out


def bench_generation(P: int, E: int, repeats: int) -> dict:
    from torchrl_bldg.envs import BuildingEnv

    env = BuildingEnv(1, mode="train", seed=0)
    es = OpenAIES(PolicyMLP(seed=0), ESConfig(population_size=P, episodes_per_member=E, seed=0))
    shared = es.policy.act
    best_gen, best_env_roof = float("inf"), float("inf")
    cases = es.member_cases(es.generation_cases(env, 0), range(P))
    for _ in range(repeats):
        t0 = time.perf_counter()
        res = es.evaluate(env)
        es.update(res.fitness)
        best_gen = min(best_gen, time.perf_counter() - t0)
        t0 = time.perf_counter()
        env.evaluate_policy(shared, cases)  # same rollout with the shared-weight network
        best_env_roof = min(best_env_roof, time.perf_counter() - t0)
    return {
        "generation_s": best_gen,
        "rollout_shared_weights_s": best_env_roof,
        "generation_ratio": best_gen / best_env_roof,
    }


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--populations", type=int, nargs="+", default=[64, 256, 683])
    ap.add_argument("--episodes", type=int, nargs="+", default=[1])
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1 is robust on a shared machine)")
    ap.add_argument("--steps", type=int, default=32, help="timed env steps per measurement (fast paths)")
    ap.add_argument("--loop-steps", type=int, default=4, help="timed env steps per measurement (loop, dense)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--no-env", action="store_true", help="skip the full-generation timing on the building env")
    ap.add_argument("--out", default=str(DEFAULT_OUT), help="where to write the JSON (also printed as the last line)")
    args = ap.parse_args(argv)
    torch.set_num_threads(args.threads)
    rows = []
    for E in args.episodes:
        for P in args.populations:
            r = {
                "population": P,
                "episodes_per_member": E,
                **bench_policy(P, E, args.steps, args.loop_steps, args.repeats, dense=True),
            }
            if not args.no_env:
                r.update(bench_generation(P, E, max(1, args.repeats - 1)))
            rows.append(r)
            print(
                f"P={P:4d} E={E}: roofline {r['roofline_s']:.3f}s  vmap_lowrank {r['vmap_lowrank_s']:.3f}s "
                f"({r['vmap_lowrank_ratio']:.2f}x)  vmap_dense "
                f"{r['vmap_dense_s']:.2f}s ({r['vmap_dense_ratio']:.1f}x)  "
                f"loop {r['loop_s']:.2f}s ({r['loop_ratio']:.1f}x)  hand_batched {r['hand_batched_ratio']:.2f}x"
                + (
                    (
                        f"  | generation {r['generation_s']:.2f}s (shared-weight rollout "
                        f"{r['rollout_shared_weights_s']:.2f}s, {r['generation_ratio']:.2f}x)"
                    )
                    if "generation_s" in r
                    else ""
                ),
                flush=True,
            )
    target = next((r for r in rows if r["population"] == 683 and r["episodes_per_member"] == 1), None)
    result = {
        "benchmark": "es_generation",
        "unit": "seconds per generation (288 steps) of policy forward passes",
        "threads": args.threads,
        "torch": torch.__version__,
        "cpu": platform.processor() or platform.machine(),
        "rows": rows,
        "target": "vmap_lowrank_ratio <= 2 at population 683, 1 episode per member",
        "target_met": None if target is None else bool(target["vmap_lowrank_ratio"] <= 2.0),
        "load_average": list(os.getloadavg()),
    }
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text(json.dumps(result, indent=1))
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    sys.exit(run_main(main))
