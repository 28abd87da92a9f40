"""PPO throughput: this project's TorchRL PPO vs Stable-Baselines3 PPO, side by side in one run.

Frames per second of whole PPO iterations (collect one batch + update on it), for

* ``torchrl_bldg`` — the PPO recipe's own pieces on a fresh
  :func:`torchrl_bldg.modules.make_ppo_actor_critic` (the from-scratch setup):
  ``recipes/ppo_utils.py``'s ``make_collector`` (a TorchRL ``Collector`` over ONE batched
  ``BuildingEnv`` of ``num_envs`` episodes, lean, ``RewardScaling`` transform) and ``make_loss``
  (GAE, ``ClipPPOLoss``, one fused Adam with a group per network); the recipe's GAE once per batch
  (one critic call over the batch's T+1 observations), then ``recipes/ppo.py``'s ``update``
  (``ClipPPOLoss`` epochs over random-permutation minibatches);
* ``sb3`` — ``stable_baselines3.PPO("MlpPolicy")`` on the registered Gymnasium id
  ``torchrl_bldg:torchrl_bldg/FiveZone-v0`` (same dynamics and costs, one episode per env
  object), vectorized with ``make_vec_env(..., vec_env_cls=DummyVecEnv)`` over ``num_envs``
  envs. Timed with SB3's own loop pieces: ``collect_rollouts`` then ``train`` (what
  ``PPO.learn`` runs per iteration, without its console logging).

The split is SB3's: its ``collect_rollouts`` computes the values (during the rollout) and GAE
(``compute_returns_and_advantage``), its ``train`` runs the epochs; here "collection" is the
collector's batch plus the recipe's GAE call, "update" the epochs (``--gae-every-epoch``: GAE
again before every later epoch, inside the update).

Same on both sides: network widths ``obs 108 → 256,128,128,64,64,32,16 → 6`` (policy) and
``→ 1`` (value), two separate tanh MLPs (SB3 ``net_arch=dict(pi=[...], vf=[...])``,
``activation_fn=Tanh``); state-independent Gaussian log-std (σ0 = ``--init-std``); frames
per batch ``num_envs × steps``; ``epochs``; ``minibatch`` size; γ, λ, clip 0.2, value
coefficient 1, no entropy bonus, grad-norm clip 0.5, advantage normalization per
minibatch; GAE once per batch with the critic of the batch; one torch thread. What differs
(each is the library's normal behaviour): the project clips the gradient norm per network
(SB3: one clip over all parameters) and its Adam (PyTorch's fused kernel; SB3: the default
for-loop one) has a parameter group per network; weight init (normc vs orthogonal); the
project's value network is the actor's architecture initialized from the same (ES) hidden
layers in fine-tuning — here both are fresh, which costs the same. The project's value
warm-up is off (``value_warmup_batches=0``) so that
every timed batch updates actor and critic, as SB3.

Protocol: one warm-up iteration per side (excluded), then ``--iters`` timed iterations
interleaved (project, SB3, project, SB3, …) so that load from other processes hits both
alike. Reported per side: frames/s of wall time (total frames / total time of the timed
iterations), the collection and update split, and frames per second of *process CPU
time* (one thread: barely affected by other jobs on shared cores); ``ratio_vs_sb3`` is
the wall-clock ratio, ``ratio_vs_sb3_cpu`` the CPU-time one. Prints a table and, as the
last line, one JSON object, also written to ``benchmarks/results/ppo_throughput.json``
(``--out``).

    python benchmarks/ppo_throughput.py            # 64 envs × 288 steps, 4 epochs, minibatch 2048 (recipe default)
    python benchmarks/ppo_throughput.py --quick    # 8 envs × 96 steps, 2 epochs, minibatch 256 (< 1 min)
    python benchmarks/ppo_throughput.py --quick --no-sb3
    python benchmarks/ppo_throughput.py --gae-every-epoch   # the per-epoch GAE variant (ppo.gae_every_epoch=true)
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import torch

from torchrl_bldg.cli import run_main

ROOT = Path(__file__).resolve().parents[1]
DEFAULT_OUT = ROOT / "benchmarks" / "results" / "ppo_throughput.json"
GYM_ID = "torchrl_bldg:torchrl_bldg/FiveZone-v0"
TARGET_RATIO = 5.0
HIDDEN = (256, 128, 128, 64, 64, 32, 16)
PRESETS = {
    "default": {"num_envs": 64, "steps": 288, "epochs": 4, "minibatch": 2048, "iters": 3},
    "quick": {"num_envs": 8, "steps": 96, "epochs": 2, "minibatch": 256, "iters": 2},
}


class _Side:
    """One PPO implementation: ``iterate()`` runs one collect + update and returns (collect, update) seconds."""

    name = ""
    frames_trained = 0
    updates = 0

    def __init__(self) -> None:
        self.wall = {"collect": [], "update": []}
        self.cpu = {"collect": [], "update": []}

    def timed(self, record: bool) -> None:
        w0, c0 = time.perf_counter(), time.process_time()
        self._collect()
        w1, c1 = time.perf_counter(), time.process_time()
        self._update()
        w2, c2 = time.perf_counter(), time.process_time()
        if record:
            self.wall["collect"].append(w1 - w0)
            self.wall["update"].append(w2 - w1)
            self.cpu["collect"].append(c1 - c0)
            self.cpu["update"].append(c2 - c1)

    def summary(self, frames_per_batch: int) -> dict:
        n = len(self.wall["collect"])
        frames = n * frames_per_batch
        out: dict = {"timed_iterations": n, "frames_trained": self.frames_trained, "gradient_steps": self.updates}
        for kind, d in (("", self.wall), ("_cpu", self.cpu)):
            tc, tu = sum(d["collect"]), sum(d["update"])
            out[f"frames_per_s{kind}"] = frames / (tc + tu)
            out[f"collect_frames_per_s{kind}"] = frames / tc
            out[f"update_frames_per_s{kind}"] = frames / tu
            out[f"iteration_s{kind}"] = [round(a + b, 4) for a, b in zip(d["collect"], d["update"])]
        return out


class TorchRLSide(_Side):
    name = "torchrl_bldg"

    def __init__(
        self,
        num_envs: int,
        steps: int,
        epochs: int,
        minibatch: int,
        init_std: float,
        seed: int,
        gae_every_epoch: bool = False,
    ) -> None:
        super().__init__()
        sys.path.insert(0, str(ROOT / "recipes"))
        import ppo as recipe  # recipes/ppo.py: the update the recipe runs
        from ppo_utils import make_collector, make_loss

        from torchrl_bldg.modules import make_ppo_actor_critic

        self.recipe, self.ac = recipe, None
        over = [
            f"ppo.num_envs={num_envs}",
            f"ppo.steps_per_env={steps}",
            f"ppo.epochs={epochs}",
            f"ppo.minibatch_size={minibatch}",
            "ppo.value_warmup_batches=0",
            f"ppo.gae_every_epoch={str(gae_every_epoch).lower()}",
            f"seed={seed}",
        ]
        self.cfg = recipe.load_config(overrides=over)
        ac = self.ac = make_ppo_actor_critic(None, init_std=init_std, hidden=HIDDEN, seed=seed)
        self.collector, _ = make_collector(self.cfg, ac)  # one batched BuildingEnv, lean, reward scaled by a transform
        self.advantage, self.loss, self.optim = make_loss(ac, self.cfg.ppo)
        self._batches = iter(self.collector)
        self._data = None
        self.optimizer_steps = 0  # gradient steps, counted on the optimizer (stepped every minibatch)
        self.optim.register_step_post_hook(self._count_step)

    def _count_step(self, *_args) -> None:
        self.optimizer_steps += 1

    def _collect(self) -> None:
        self._data = next(self._batches)
        with torch.no_grad():
            self.advantage(self._data)  # GAE once per batch: part of collection, as SB3's collect_rollouts

    def _update(self) -> None:
        self.recipe.update(self._data, self.advantage, self.loss, self.optim, self.cfg.ppo, warmup=False)
        self.frames_trained += self._data.numel()
        self._data = None
        self.updates = self.optimizer_steps

    def close(self) -> None:
        self.collector.shutdown()


class SB3Side(_Side):
    name = "sb3"

    def __init__(
        self, num_envs: int, steps: int, epochs: int, minibatch: int, init_std: float, seed: int, total_iters: int, ref
    ) -> None:
        super().__init__()
        try:
            from stable_baselines3 import PPO
        except ImportError as e:
            raise SystemExit(
                f"stable_baselines3 is not importable ({e}): pip install -e '.[bench]', or pass --no-sb3"
            ) from e
        import gymnasium
        from stable_baselines3.common.env_util import make_vec_env
        from stable_baselines3.common.vec_env import DummyVecEnv

        c = ref.cfg.ppo  # the project's PPOConfig: one source for the shared hyper-parameters
        # a callable, not the id string: make_vec_env(str) passes render_mode="rgb_array",
        # which FiveZoneGymEnv refuses with a ValueError (SB3 only retries on TypeError)
        self.env = make_vec_env(
            functools.partial(gymnasium.make, GYM_ID), n_envs=num_envs, seed=seed, vec_env_cls=DummyVecEnv
        )
        self.model = PPO(
            "MlpPolicy",
            self.env,
            learning_rate=c.actor_lr,
            n_steps=steps,
            batch_size=minibatch,
            n_epochs=epochs,
            gamma=c.gamma,
            gae_lambda=c.gae_lambda,
            clip_range=c.clip_epsilon,
            normalize_advantage=c.normalize_advantage,
            ent_coef=c.entropy_coeff,
            vf_coef=c.critic_coeff,
            max_grad_norm=c.max_grad_norm,
            policy_kwargs=dict(
                net_arch=dict(pi=list(HIDDEN), vf=list(HIDDEN)),
                activation_fn=torch.nn.Tanh,
                log_std_init=math.log(init_std),
            ),
            device="cpu",
            seed=seed,
            verbose=0,
        )
        self.optimizer_steps = 0  # counted on the optimizer itself (a measured, not derived, figure)
        self.model.policy.optimizer.register_step_post_hook(self._count_step)
        # PPO.learn's set-up, then its loop body (collect_rollouts → train) one iteration at a time
        self.frames_per_batch = num_envs * steps
        _, self.callback = self.model._setup_learn(total_iters * self.frames_per_batch, None)
        self.callback.on_training_start(locals(), globals())

    def _count_step(self, *_args) -> None:
        self.optimizer_steps += 1

    def _collect(self) -> None:
        m = self.model
        ok = m.collect_rollouts(m.env, self.callback, m.rollout_buffer, n_rollout_steps=m.n_steps)
        if not ok:
            raise RuntimeError("SB3 collect_rollouts stopped early")
        m._update_current_progress_remaining(m.num_timesteps, m._total_timesteps)

    def _update(self) -> None:
        self.model.train()
        self.frames_trained = int(self.model.num_timesteps)
        self.updates = self.optimizer_steps

    def close(self) -> None:
        self.env.close()


def _sizes(args: argparse.Namespace) -> dict:
    base = PRESETS["quick" if args.quick else "default"]
    return {k: (getattr(args, k) if getattr(args, k) is not None else v) for k, v in base.items()}


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0],
        epilog=__doc__.split("\n\n", 1)[1],
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument(
        "--quick",
        action="store_true",
        help="small sizes (8 envs × 96 steps, 2 epochs, minibatch 256, 2 timed iterations): < 1 min",
    )
    ap.add_argument("--num-envs", type=int, default=None, help="envs per batch (default 64; quick 8)")
    ap.add_argument("--steps", type=int, default=None, help="steps per env per batch (default 288 = one day; quick 96)")
    ap.add_argument("--epochs", type=int, default=None, help="passes over each batch (default 4; quick 2)")
    ap.add_argument("--minibatch", type=int, default=None, help="samples per gradient step (default 2048; quick 256)")
    ap.add_argument(
        "--iters", type=int, default=None, help="timed iterations per side after one warm-up (default 3; quick 2)"
    )
    ap.add_argument("--init-std", type=float, default=0.1, help="initial exploration sigma, both sides")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--gae-every-epoch",
        action="store_true",
        help="recompute GAE before every epoch (ppo.gae_every_epoch=true; default: once per batch)",
    )
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads (1: robust on a shared machine)")
    ap.add_argument("--no-sb3", action="store_true", help="time only this project's PPO (no ratio)")
    ap.add_argument("--out", type=Path, default=DEFAULT_OUT, help=f"JSON result file (default {DEFAULT_OUT})")
    args = ap.parse_args(argv)
    s = _sizes(args)
    if min(s.values()) < 1:
        ap.error(f"sizes must be positive, got {s}")
    torch.set_num_threads(args.threads)
    fpb = s["num_envs"] * s["steps"]
    load0 = os.getloadavg()

    sides: list[_Side] = [
        TorchRLSide(
            s["num_envs"], s["steps"], s["epochs"], s["minibatch"], args.init_std, args.seed, args.gae_every_epoch
        )
    ]
    if not args.no_sb3:
        sides.append(
            SB3Side(
                s["num_envs"],
                s["steps"],
                s["epochs"],
                s["minibatch"],
                args.init_std,
                args.seed,
                s["iters"] + 1,
                sides[0],
            )
        )
    try:
        from tqdm import tqdm
    except ImportError:  # pragma: no cover
        tqdm = None
    rounds = [(r, side) for r in range(s["iters"] + 1) for side in sides]  # round 0 = warm-up (excluded)
    bar = tqdm(rounds, desc="ppo iterations", unit="it", leave=False) if tqdm else rounds
    for r, side in bar:
        side.timed(record=r > 0)
    for side in sides:
        side.close()
    load1 = os.getloadavg()

    res = {side.name: side.summary(fpb) for side in sides}
    a = res["torchrl_bldg"]
    b = res.get("sb3")
    import torchrl

    result = {
        "benchmark": "ppo_throughput",
        "unit": "PPO frames (env steps) per second, collection + update",
        "frames_per_s": a["frames_per_s"],
        "sb3_frames_per_s": None if b is None else b["frames_per_s"],
        "ratio_vs_sb3": None if b is None else a["frames_per_s"] / b["frames_per_s"],
        "ratio_vs_sb3_cpu": None if b is None else a["frames_per_s_cpu"] / b["frames_per_s_cpu"],
        "collect_ratio_vs_sb3": None if b is None else a["collect_frames_per_s"] / b["collect_frames_per_s"],
        "update_ratio_vs_sb3": None if b is None else a["update_frames_per_s"] / b["update_frames_per_s"],
        "target_ratio": TARGET_RATIO,
        "target_met": None
        if b is None
        else bool(a["frames_per_s"] / b["frames_per_s"] >= TARGET_RATIO),  # wall clock (see ratio_vs_sb3_cpu)
        "config": {
            **s,
            "frames_per_batch": fpb,
            "hidden": list(HIDDEN),
            "init_std": args.init_std,
            "seed": args.seed,
            "threads": args.threads,
            "quick": args.quick,
            "gae_every_epoch": args.gae_every_epoch,
            "warmup_iterations": 1,
            "order": "interleaved",
        },
        "torchrl_bldg": a,
        "sb3": b,
        "sb3_skipped": "--no-sb3" if b is None else None,
        "loadavg_start": list(load0),
        "loadavg_end": list(load1),
        "cpu_count": os.cpu_count(),
        "torch": torch.__version__,
        "torchrl": torchrl.__version__,
        "stable_baselines3": _sb3_version(),
        "python": platform.python_version(),
        "cpu": platform.processor() or platform.machine(),
    }
    _print_table(result)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result), flush=True)
    return result


def _sb3_version() -> str | None:
    try:
        import stable_baselines3

        return stable_baselines3.__version__
    except ImportError:
        return None


def _print_table(r: dict) -> None:
    c = r["config"]
    print(
        f"PPO throughput: {c['num_envs']} envs × {c['steps']} steps = "
        f"{c['frames_per_batch']} frames/batch, {c['epochs']} epochs, "
        f"minibatch {c['minibatch']}, {c['iters']} timed iterations per "
        f"side (interleaved, 1 warm-up excluded), {c['threads']} thread"
    )
    print(
        f"load average {r['loadavg_start'][0]:.1f} → {r['loadavg_end'][0]:.1f} on {r['cpu_count']} "
        "CPUs (wall-clock figures are shared-machine figures; the CPU-time ones are robust)"
    )
    hdr = (
        f"{'side':14s} {'frames/s':>10s} {'collect f/s':>12s} {'update f/s':>11s} {'frames/CPU-s':>13s} {'frames':>9s}"
    )
    print(hdr)
    print("-" * len(hdr))
    for name in ("torchrl_bldg", "sb3"):
        x = r[name]
        if x is None:
            continue
        print(
            f"{name:14s} {x['frames_per_s']:10.0f} {x['collect_frames_per_s']:12.0f} "
            f"{x['update_frames_per_s']:11.0f} {x['frames_per_s_cpu']:13.0f} {x['frames_trained']:9d}"
        )
    if r["sb3"] is not None:
        print(
            f"{'ratio':14s} {r['ratio_vs_sb3']:9.1f}x {r['collect_ratio_vs_sb3']:11.1f}x "
            f"{r['update_ratio_vs_sb3']:10.1f}x {r['ratio_vs_sb3_cpu']:12.1f}x"
            f"   (goal ≥ {r['target_ratio']:.0f}x: wall {'met' if r['target_met'] else 'NOT met'}, "
            f"CPU time {'met' if r['ratio_vs_sb3_cpu'] >= r['target_ratio'] else 'NOT met'})"
        )
    else:
        print("SB3 side skipped (--no-sb3): no ratio")


if __name__ == "__main__":
    sys.exit(run_main(main))
