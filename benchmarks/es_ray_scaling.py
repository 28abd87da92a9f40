"""How the ES Ray backend scales: seconds per generation of the local backend vs Ray with 1…N actors.

For each population P × episodes per member E (default 128 × 2, the recipe's default; 683 × 1,
the paper's population; 1366 × 1) it times, side by side in one run, full ES generations on the
building env (every member's rollout + the update) with

* ``local`` — the population vmapped in this process (``backend.name=local``);
* ``ray<k>`` — :class:`~torchrl_bldg.es.ray_backend.RayBackend` with ``k`` actors of one CPU each
  on a local Ray cluster (k = 1 … ``--max-actors``; only seeds and scalar returns cross the wire).

Reported per population: seconds per generation (best of ``--repeats``, after one warm-up
generation), the speed-up of k actors over one actor, and the **efficiency per actor**
(speed-up / k): 1.0 means every added actor pays in full. A machine with C cores can only
show up to C actors; the population at which adding actors pays (efficiency ≥ 0.8 at the
largest k measured) is the figure a user sizing a cluster needs. One torch thread everywhere.
The last line is JSON, also written to ``benchmarks/results/es_ray_scaling.json`` (``--out``).

Usage: ``python benchmarks/es_ray_scaling.py [--populations 128x2 683x1 1366x1] [--max-actors 2] [--repeats 2]``
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import sys
import time
from pathlib import Path

import torch

from torchrl_bldg.cli import run_main

DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "es_ray_scaling.json"


def _generation_s(es, run, repeats: int) -> float:
    run(es)  # warm-up: vmap tracing, actor start-up, first episodes
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        run(es)
        best = min(best, time.perf_counter() - t0)
    return best


def measure(P: int, E: int, max_actors: int, repeats: int) -> dict:
    from torchrl_bldg.envs import BuildingSim
    from torchrl_bldg.es import ESConfig, OpenAIES
    from torchrl_bldg.es.ray_backend import RayBackend
    from torchrl_bldg.modules import PolicyMLP

    factory = functools.partial(BuildingSim, 1, mode="train", seed=0)
    task = factory()
    es = OpenAIES(PolicyMLP(seed=0), ESConfig(population_size=P, episodes_per_member=E, seed=0))

    def local(es):
        es.update(es.evaluate(task).fitness)

    out = {"population": P, "episodes_per_member": E, "local_s": _generation_s(es, local, repeats)}
    for k in range(1, max_actors + 1):
        backend = RayBackend(es, factory, num_actors=k, num_cpus_per_actor=1)
        try:
            out[f"ray{k}_s"] = _generation_s(es, lambda es: es.update(backend.evaluate(es).fitness), repeats)
        finally:
            backend.shutdown()
    one = out["ray1_s"]
    out["speedup"] = {k: one / out[f"ray{k}_s"] for k in range(1, max_actors + 1)}
    out["efficiency_per_actor"] = {k: one / out[f"ray{k}_s"] / k for k in range(1, max_actors + 1)}
    out["local_over_ray1"] = one / out["local_s"]
    return out


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--populations", nargs="+", default=["128x2", "683x1", "1366x1"], help="P x E pairs")
    ap.add_argument("--max-actors", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT)
    a = ap.parse_args(argv)
    torch.set_num_threads(1)
    os.environ.setdefault("RAY_DEDUP_LOGS", "0")
    import ray

    load0 = os.getloadavg()
    ray.init(num_cpus=max(a.max_actors, 1), include_dashboard=False, log_to_driver=False)
    try:
        rows = [measure(*(int(x) for x in pe.lower().split("x")), a.max_actors, a.repeats) for pe in a.populations]
    finally:
        ray.shutdown()
    k = a.max_actors
    pays = next((r["population"] for r in rows if r["efficiency_per_actor"][k] >= 0.8), None)
    res = {
        "benchmark": "es_ray_scaling",
        "unit": "seconds per ES generation (rollouts + update), best of repeats",
        "rows": rows,
        "max_actors": k,
        "population_where_actors_pay": pays,
        "loadavg_start": list(load0),
        "loadavg_end": list(os.getloadavg()),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "ray": ray.__version__,
        "python": platform.python_version(),
    }
    print(f"ES generation seconds, 1 torch thread, local Ray cluster, load {load0[0]:.1f} on {os.cpu_count()} CPUs")
    for r in rows:
        cells = " ".join(
            f"ray{j} {r[f'ray{j}_s']:.2f} s (eff {r['efficiency_per_actor'][j]:.2f})" for j in range(1, k + 1)
        )
        print(f"P={r['population']:5d} x E={r['episodes_per_member']}: local {r['local_s']:.2f} s | {cells}")
    a.out.parent.mkdir(parents=True, exist_ok=True)
    a.out.write_text(json.dumps(res, indent=1) + "\n")
    print(json.dumps(res), flush=True)
    return res


if __name__ == "__main__":
    sys.exit(run_main(main))
