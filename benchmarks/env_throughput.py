"""Env throughput: lean path vs stored TorchRL rollout vs Gymnasium SyncVectorEnv.

For each batch size B (default 1, 64, 1024, 4096, 16384), with a uniform random policy
in the normalized action space, measures env steps per second (B × steps / wall time):

* ``lean``   — ``BuildingEnv.evaluate_policy``: one full day (288 steps), episode sums
  only, no trajectory stored (what ES uses);
* ``lean-ens`` — the same on an env with a ROM ensemble of ``--ensemble`` members (default
  16, perturbed copies of the ROM; train mode draws a member per episode, so every step
  runs per-entry parameters and a batched (5, 5) coupling product), and its ratio to
  the single-ROM env at the same B (target >= 0.8, judged on the CPU-time ratio with one
  thread; ``0`` skips it). With it, ``lean`` and ``lean-ens`` are timed interleaved (one run
  of each per round, best of ``max(--repeats, 3)`` rounds), so load that drifts during the
  run hits both alike;
* ``stored`` — ``BuildingEnv.rollout(steps)`` with TorchRL's random action
  (``env.rand_action``), storing the whole trajectory TensorDict (what PPO's collector
  does); ``steps = clip(stored_max_frames // B, 8, 288)`` to bound memory (a full day at
  B = 16384 would be ~10 GB);
* ``gym``    — ``gymnasium.vector.SyncVectorEnv`` of B ``FiveZoneGymEnv`` (the registered
  Gymnasium face, same tensor code with a batch of one) stepped with random actions for
  ``steps = clip(gym_max_frames // B, 4, 287)``; only for ``B <= gym_max_b`` (default 1024),
  larger B is skipped (it would take minutes and says nothing new: cost is linear in B).

Timing is best of ``--repeats`` runs after one warm-up (wall clock; with one thread also
``lean_sps_cpu_time``, the lean path per second of process CPU time, which other jobs on
the cores barely affect; the JSON records the load average), with one torch thread by default
(``--threads``: with two intra-op threads on a 2-core machine that other jobs share, every
op waits for a descheduled thread and throughput drops 10–30×; on an idle machine two
threads gain up to ~1.5× at large B). Prints a table, the ratios, and as
the last line a JSON object with every figure, also written to
``benchmarks/results/env_throughput.json`` (``--out``). Data: the shipped dataset when
complete, else the synthetic stand-in (``torchrl_bldg.generation.synthetic``), reported in the JSON.

The default ROM is the dataset's ``rom.json`` (the shipped Tampa ROM is the (3,3) least-squares fit);
``--rom-order N,M`` runs every column on the least-squares ROM of that order fitted on the dataset
(``ls-N-M`` of the generator) instead (``1,1``: the first-order structure): a ROM of ``L > 1`` lags carries
its history terms as state (``LaggedARXModel``; the ensemble: ``LaggedEnsembleModel``), so this
measures what training on a higher-order ROM costs per step. Its JSON goes to
``benchmarks/results/env_throughput_lsNM.json``.

    python benchmarks/env_throughput.py                 # full table (~3 min on 2 cores)
    python benchmarks/env_throughput.py --sizes 1,1024 --repeats 1 --threads 1
    python benchmarks/env_throughput.py --rom-order 1,1  # the first-order least-squares ROM
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

from torchrl_bldg.cli import run_main

TARGET_LEAN_SPS = 1_000_000
TARGET_RATIO_AT_1024 = 100.0
TARGET_ENSEMBLE_RATIO = 0.8
DEFAULT_OUT = Path(__file__).resolve().parent / "results" / "env_throughput.json"


def _data(force_synthetic: bool):
    from torchrl_bldg.building.rom import ARXParams
    from torchrl_bldg.data.dataset import ASSETS_DIR, DEFAULT_SITE, BuildingDataset

    d = ASSETS_DIR / DEFAULT_SITE
    if not force_synthetic and all((d / f).exists() for f in ("dataset.json", "baseline.csv.gz", "rom.json")):
        return BuildingDataset.default(), ARXParams.load(d / "rom.json"), f"shipped:{DEFAULT_SITE}"
    from torchrl_bldg.generation.synthetic import write_synthetic_dataset

    ds, rom = write_synthetic_dataset(tempfile.mkdtemp(prefix="bench_synth_"))
    return ds, rom, "synthetic"


def _ensemble(rom, m: int) -> list:
    """``m`` perturbed copies of ``rom`` (a, HVAC gain, coupling, offset; fixed seed): a stand-in
    ensemble of the same shape as a fitted one (the throughput does not depend on the values)."""
    from torchrl_bldg.building.rom import ARXParams

    rng = np.random.default_rng(0)
    out = []
    for _ in range(m):
        b = rom.b.copy()
        b[:, 0, 1] *= 1.0 + 0.05 * rng.standard_normal(b.shape[0])
        b[:, 0, 4:] *= 1.0 + 0.05 * rng.standard_normal(b[:, 0, 4:].shape)
        a = rom.a * (1.0 + 0.002 * rng.standard_normal(rom.a.shape))
        out.append(ARXParams(a=a, b=b, offset=rom.offset + 0.05 * rng.standard_normal(rom.offset.shape), c_p=rom.c_p))
    return out


def _best(fn, repeats: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def _best_cpu(fn, repeats: int) -> float:
    """Best process CPU time of ``fn`` (robust to other jobs sharing the cores, one thread)."""
    fn()
    best = float("inf")
    for _ in range(repeats):
        c0 = time.process_time()
        fn()
        best = min(best, time.process_time() - c0)
    return best


def bench_lean_cpu(env, repeats: int) -> float:
    """Lean-path env steps per second of *process CPU time* (see :func:`_best_cpu`)."""
    B = env.batch_size[0]
    gen = torch.Generator().manual_seed(0)

    def policy(obs: torch.Tensor) -> torch.Tensor:
        return torch.rand(obs.shape[0], 6, generator=gen, dtype=obs.dtype).mul_(2.0).sub_(1.0)

    return B * 288 / max(_best_cpu(lambda: env.evaluate_policy(policy), repeats), 1e-9)


def bench_lean(env, repeats: int) -> tuple[float, int]:
    B = env.batch_size[0]
    gen = torch.Generator().manual_seed(0)

    def policy(obs: torch.Tensor) -> torch.Tensor:
        return torch.rand(obs.shape[0], 6, generator=gen, dtype=obs.dtype).mul_(2.0).sub_(1.0)

    dt = _best(lambda: env.evaluate_policy(policy), repeats)
    return B * 288 / dt, 288


def bench_lean_pair(env, env_ens, repeats: int) -> dict[str, float | None]:
    """Lean path of ``env`` and ``env_ens`` (same B) timed *interleaved* (one run of each per
    round, after one warm-up each; best of ``repeats`` rounds), so that load drifting on shared
    cores hits both alike. Returns the ensemble's steps/s (wall, and process CPU time with one
    thread) of both and the ensemble's ratios to the single-ROM env."""
    B = env.batch_size[0]

    def policy_of():
        gen = torch.Generator().manual_seed(0)
        return lambda obs: torch.rand(obs.shape[0], 6, generator=gen, dtype=obs.dtype).mul_(2.0).sub_(1.0)

    pols = [policy_of(), policy_of()]
    envs = [env, env_ens]
    for e, p in zip(envs, pols):
        e.evaluate_policy(p)  # warm-up
    wall, cpu = [float("inf")] * 2, [float("inf")] * 2
    for _ in range(max(repeats, 1)):
        for i, (e, p) in enumerate(zip(envs, pols)):
            t0, c0 = time.perf_counter(), time.process_time()
            e.evaluate_policy(p)
            wall[i] = min(wall[i], time.perf_counter() - t0)
            cpu[i] = min(cpu[i], time.process_time() - c0)
    one = torch.get_num_threads() == 1
    return {
        "lean_sps": B * 288 / max(wall[0], 1e-9),
        "lean_sps_cpu_time": B * 288 / max(cpu[0], 1e-9) if one else None,
        "lean_ens_sps": B * 288 / max(wall[1], 1e-9),
        "lean_ens_sps_cpu_time": B * 288 / max(cpu[1], 1e-9) if one else None,
        "ens_over_single": wall[0] / max(wall[1], 1e-9),
        "ens_over_single_cpu_time": cpu[0] / max(cpu[1], 1e-9) if one else None,
    }


def bench_stored(env, steps: int, repeats: int) -> tuple[float, int]:
    B = env.batch_size[0]
    dt = _best(lambda: env.rollout(steps, break_when_any_done=False), repeats)
    return B * steps / dt, steps


def bench_gym(ds, rom, B: int, steps: int, repeats: int) -> tuple[float, int]:
    import gymnasium as gym

    from torchrl_bldg.envs import FiveZoneGymEnv

    venv = gym.vector.SyncVectorEnv([lambda: FiveZoneGymEnv(dataset=ds, rom=rom) for _ in range(B)])
    rng = np.random.default_rng(0)
    actions = rng.uniform(-1.0, 1.0, (steps, B, 6)).astype(np.float32)

    def run():
        venv.reset(seed=0)
        for k in range(steps):
            venv.step(actions[k])

    # time only the steps: subtract one reset
    t_reset = _best(lambda: venv.reset(seed=0), 1)
    dt = max(_best(run, repeats) - t_reset, 1e-9)
    venv.close()
    return B * steps / dt, steps


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="1,64,1024,4096,16384", help="comma-separated batch sizes")
    ap.add_argument("--repeats", type=int, default=2, help="timed runs per figure (best is kept)")
    ap.add_argument(
        "--threads",
        type=int,
        default=1,
        help="torch intra-op threads (default 1; 0 = torch default). Two threads can be faster on an idle "
        "2-core machine but collapse (10-30x slower) when other jobs share the cores",
    )
    ap.add_argument("--stored-max-frames", type=int, default=1 << 19, help="cap B*steps of the stored rollout")
    ap.add_argument("--gym-max-b", type=int, default=1024, help="largest B run under SyncVectorEnv")
    ap.add_argument("--gym-max-frames", type=int, default=20_000, help="cap B*steps of the gym runs")
    ap.add_argument(
        "--ensemble", type=int, default=16, help="ROM ensemble members of the lean-ens column (0 = skip it)"
    )
    ap.add_argument("--dtype", default="float32", choices=["float32", "float64"])
    ap.add_argument("--synthetic", action="store_true", help="use the synthetic dataset even if assets exist")
    ap.add_argument(
        "--rom-order",
        default=None,
        help="N,M: run on the least-squares ROM of n_a = N, n_b = M fitted on the dataset (generator method "
        "ls-N-M) instead of the dataset's rom.json (default: rom.json, whatever its order)",
    )
    ap.add_argument(
        "--out",
        default=None,
        help=f"where to write the JSON result (default: {DEFAULT_OUT}, or env_throughput_lsNM.json beside it)",
    )
    args = ap.parse_args(argv)
    order = None
    if args.rom_order is not None:
        try:
            order = tuple(int(x) for x in args.rom_order.split(","))
            if len(order) != 2 or min(order) < 1:
                raise ValueError
        except ValueError:
            ap.error(f"--rom-order must be N,M with N, M >= 1, got {args.rom_order!r}")
    if args.out is None:
        args.out = str(
            DEFAULT_OUT if order is None else DEFAULT_OUT.with_name(f"env_throughput_ls{order[0]}{order[1]}.json")
        )
    if args.threads > 0:
        torch.set_num_threads(args.threads)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    dtype = getattr(torch, args.dtype)

    from torchrl_bldg.envs import BuildingEnv

    ds, rom, data_tag = _data(args.synthetic)
    if order is not None:
        from torchrl_bldg.generation.identify import fit_rom

        rom = fit_rom(ds, order[0], order[1], "ls")[0]  # least squares of that order, 1,1 included
        data_tag += f", ls {order[0]},{order[1]} ROM"
    else:
        order = (rom.n_a, rom.n_b)
        data_tag += f", its rom.json (n_a = {rom.n_a}, n_b = {rom.n_b})"
    members = _ensemble(rom, args.ensemble) if args.ensemble > 0 else None
    load_start = os.getloadavg()[0]
    rows = []
    for B in sizes:
        env = BuildingEnv(B, dataset=ds, rom=rom, seed=0, dtype=dtype)
        ens = dict.fromkeys(("lean_ens_sps", "lean_ens_sps_cpu_time", "ens_over_single", "ens_over_single_cpu_time"))
        if members is not None:  # lean and lean-ens from the same interleaved rounds
            env_ens = BuildingEnv(B, dataset=ds, rom=rom, rom_ensemble=members, seed=0, dtype=dtype)
            ens = bench_lean_pair(env, env_ens, max(args.repeats, 3))
            lean, lean_cpu, lean_steps = ens.pop("lean_sps"), ens.pop("lean_sps_cpu_time"), 288
            del env_ens
        else:
            lean, lean_steps = bench_lean(env, args.repeats)
            lean_cpu = bench_lean_cpu(env, args.repeats) if torch.get_num_threads() == 1 else None
        st_steps = int(np.clip(args.stored_max_frames // B, 8, 288))
        stored, st_steps = bench_stored(env, st_steps, args.repeats)
        gym_sps, gym_steps = None, None
        if B <= args.gym_max_b:
            g_steps = int(np.clip(args.gym_max_frames // B, 4, 287))
            gym_sps, gym_steps = bench_gym(ds, rom, B, g_steps, args.repeats)
        rows.append(
            {
                "B": B,
                "lean_sps": lean,
                "lean_steps": lean_steps,
                "lean_sps_cpu_time": lean_cpu,
                **ens,
                "stored_sps": stored,
                "stored_steps": st_steps,
                "gym_sps": gym_sps,
                "gym_steps": gym_steps,
                "lean_over_gym": None if gym_sps is None else lean / gym_sps,
                "stored_over_gym": None if gym_sps is None else stored / gym_sps,
                "lean_over_stored": lean / stored,
            }
        )
        del env

    def f(x, fmt="{:>14,.0f}"):
        return fmt.format(x) if x is not None else f"{'skipped':>14}"

    def r(x):
        return f"{x:>10.1f}x" if x is not None else f"{'-':>11}"

    print(f"env steps/s, random policy, {data_tag} data, torch threads = {torch.get_num_threads()}, dtype {args.dtype}")
    print(
        f"{'B':>6} {'lean':>14} {'lean(cpu-t)':>14} {'lean-ens':>14} {'ens/lean':>11} {'stored':>14} "
        f"{'gym-vector':>14} {'lean/gym':>11} {'stored/gym':>11} {'lean/stored':>11}"
    )

    def q(x):
        return f"{x:>10.2f}x" if x is not None else f"{'-':>11}"

    for row in rows:
        print(
            f"{row['B']:>6} {f(row['lean_sps'])} {f(row['lean_sps_cpu_time'])} "
            f"{f(row['lean_ens_sps'])} {q(row['ens_over_single'])} "
            f"{f(row['stored_sps'])} {f(row['gym_sps'])} "
            f"{r(row['lean_over_gym'])} {r(row['stored_over_gym'])} {r(row['lean_over_stored'])}"
        )
    if members is not None:
        cpu_ratios = [
            None if x["ens_over_single_cpu_time"] is None else round(x["ens_over_single_cpu_time"], 2) for x in rows
        ]
        print(
            f"lean-ens: {args.ensemble}-member ROM ensemble (one member per episode); ens/lean (cpu time): {cpu_ratios}"
        )
    print(f"load average (1 min) {load_start:.1f} at start, {os.getloadavg()[0]:.1f} at end, {os.cpu_count()} cores")
    print(
        f"steps per figure: lean 288 (a full day); stored {[row['stored_steps'] for row in rows]}; "
        f"gym {[row['gym_steps'] for row in rows]} (SyncVectorEnv capped at B <= {args.gym_max_b}, "
        f"B*steps <= {args.gym_max_frames})"
    )
    largest = max(rows, key=lambda x: x["B"])
    at1024 = next((x for x in rows if x["B"] == 1024), None)
    targets = {
        "lean_sps_at_largest_B": largest["lean_sps"],
        "lean_sps_target": TARGET_LEAN_SPS,
        "lean_target_met": largest["lean_sps"] >= TARGET_LEAN_SPS,
        "lean_over_gym_at_1024": None if at1024 is None else at1024["lean_over_gym"],
        "ratio_target": TARGET_RATIO_AT_1024,
        "ratio_target_met": None
        if at1024 is None or at1024["lean_over_gym"] is None
        else at1024["lean_over_gym"] >= TARGET_RATIO_AT_1024,
        "ensemble_members": args.ensemble,
        "ens_over_single_at_largest_B": largest["ens_over_single"],
        "ens_over_single_cpu_time_at_largest_B": largest["ens_over_single_cpu_time"],
        "ens_ratio_target": TARGET_ENSEMBLE_RATIO,
        # judged on the CPU-time ratio where measured (one thread; robust to other jobs), else wall clock
        "ens_target_met": None
        if largest["ens_over_single"] is None
        else (largest["ens_over_single_cpu_time"] or largest["ens_over_single"]) >= TARGET_ENSEMBLE_RATIO,
    }
    print(
        f"targets: lean >= {TARGET_LEAN_SPS:,} steps/s at B={largest['B']}: {targets['lean_target_met']}; "
        f"lean/gym >= {TARGET_RATIO_AT_1024:.0f}x at B=1024: {targets['ratio_target_met']}; "
        f"ens/lean >= {TARGET_ENSEMBLE_RATIO} at B={largest['B']}: {targets['ens_target_met']}"
    )
    result = {
        "benchmark": "env_throughput",
        "data": data_tag,
        "rom_order": list(order),
        "dtype": args.dtype,
        "torch_threads": torch.get_num_threads(),
        "cpu_count": os.cpu_count(),
        "load_avg_1min_at_start": load_start,
        "load_avg_1min_at_end": os.getloadavg()[0],
        "platform": platform.platform(),
        "torch": torch.__version__,
        "results": rows,
        "targets": targets,
    }
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result))
    return result


if __name__ == "__main__":
    sys.exit(run_main(main))
