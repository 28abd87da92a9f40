"""DPC: the shared policy trained by backpropagation through the differentiable ROM (beyond the paper).

Differentiable predictive control (PROBLEM.md §4): the env's ROM, power and cost are torch code,
so the mean daily cost of a batch of training days is differentiable in the policy weights; each
gradient step draws fresh July days with the training DR distribution and backpropagates through
all 288 steps (or truncated BPTT).

Usage (from the repository root)::

    python recipes/dpc.py                                          # from scratch
    python recipes/dpc.py init_policy=models:/bldg-es@champion     # ES -> DPC (the env-step axis continues
                                                                   # the ES policy's)
    python recipes/dpc.py dpc.lr=3e-4 dpc.episodes_per_step=64 dpc.bptt_truncation=48
    python recipes/dpc.py --resume outputs/dpc/<run_name>          # exact resume after a kill
    python recipes/dpc.py --help                                   # every config key

Each run writes ``outputs/dpc/<run_name>/`` (``config.yaml``, ``checkpoints/``, ``policy/``,
``policy_best/``, ``summary.json``, ``tracking/``) and logs to MLflow (experiment ``bldg-dpc``)
the validation cost (the ES/PPO protocol, so the curves join) against env steps, the training
cost, gradient norm and lr. The best policy is registered as ``bldg-dpc``. SIGTERM / Ctrl-C:
checkpoint, exit 143 / 130.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from configs.schema import DPCRecipeConfig  # types, ranges, defaults (configs/dpc.yaml: changes)
from utils import make_env, make_policy, make_validation, resolve_env_steps_offset

from torchrl_bldg.dpc import DPC
from torchrl_bldg.envs import T_STEPS
from torchrl_bldg.harness import RecipeRun, run_cli, training_main
from torchrl_bldg.harness import load_config as _load_config
from torchrl_bldg.modules import PolicyMLP

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "dpc.yaml"
CKPT_FORMAT = "torchrl_bldg.dpc.recipe/1"


def load_config(path: str | Path = DEFAULT_CONFIG, overrides=(), saved=None) -> DPCRecipeConfig:
    return _load_config(path, overrides, saved)


def train(cfg: DPCRecipeConfig, run_dir=None, resume=False, progress=True, stop_after=None, parent_run_id=None) -> dict:
    """Run (or resume) DPC; returns the summary (also ``summary.json``). ``stop_after``: stop, as if
    killed, after this many gradient steps of this call (tests, time slices)."""
    resolve_env_steps_offset(cfg)
    with RecipeRun("dpc", cfg, run_dir, resume, ckpt_format=CKPT_FORMAT, budget_keys=("dpc.steps",)) as run:
        saved = (run.state or {}).get("dpc", {}).get("policy_config") if run.resumed else None
        # a resume rebuilds the checkpoint's own architecture (a warm start took the init policy's, normalizer included)
        policy = PolicyMLP.from_config(saved) if saved else make_policy(cfg, fresh=run.resumed)
        dpc = DPC(policy, cfg.dpc)  # Adam (or AdamW) on the policy, lr schedule over dpc.steps
        env = make_env(cfg.task, cfg.seed, cfg.dpc.episodes_per_step, obs=cfg.obs)  # train mode: July, paper DR draws
        if run.resumed:
            dpc.load_state_dict(run.state["dpc"])
            env.generator.set_state(run.state["env_generator"])

        def state() -> dict:
            return {"dpc": dpc.state_dict(), "env_generator": env.generator.get_state()}

        tags, info = {"stage": "dpc", "init_policy": str(cfg.init_policy)}, {"num_parameters": policy.num_parameters()}
        run.start(cfg.dpc.steps, make_validation(cfg.validation, env), policy, state, tags, info, parent_run_id)
        for _ in run.iterations("step", progress, stop_after, show=["train/cost_mean", "dpc/lr"]):
            t0 = time.time()
            cases = env.sample_cases(cfg.dpc.episodes_per_step)  # fresh training days and DR events
            loss, out = dpc.loss(env, cases)  # scaled mean daily cost, differentiable through all T_STEPS steps
            t_fwd = time.time() - t0
            # backprop through time -> clip the gradient norm -> Adam step at the schedule's lr
            stats = dpc.update(loss, out)
            run.env_steps += cfg.dpc.episodes_per_step * T_STEPS
            m = {f"train/{k}": v for k, v in stats.items() if k.endswith("_mean")}
            m |= {f"dpc/{k}": stats[k] for k in ("loss", "grad_norm", "lr")}
            run.log({**m, "time/step_s": time.time() - t0, "time/forward_s": t_fwd})
        run.end({"iteration": dpc.iteration, "init_policy": cfg.init_policy})
    return run.summary


main = training_main(train, "iteration")

if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
