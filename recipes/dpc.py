"""DPC recipe: the shared policy trained by backpropagation through the differentiable ROM.

Differentiable predictive control (beyond the paper, SPEC §4): the env's ROM, power and cost
are torch code, so the mean daily cost of a batch of training days is differentiable in the
policy weights; each gradient step draws fresh July days with the training DR distribution
and backpropagates through all 288 steps (or truncated BPTT).

Usage (from the repository root)::

    python recipes/dpc.py                                             # from scratch
    python recipes/dpc.py init_policy=models:/bldg-es@champion     # ES -> DPC (env-step axis continues the ES policy's)
    python recipes/dpc.py dpc.lr=3e-4 dpc.episodes_per_step=64 dpc.bptt_truncation=48
    python recipes/dpc.py --resume outputs/dpc/<run_name>            # exact resume after a kill
    python recipes/dpc.py --help                                      # every config key

Each run writes ``outputs/dpc/<run_name>/`` (``config.yaml``, ``checkpoints/``, ``policy/``,
``policy_best/``, ``summary.json``, ``tracking/``) and logs to MLflow (experiment
``bldg-dpc``): validation cost (the ES/PPO protocol, so the curves join) against env steps,
the training cost, gradient norm and lr per step. The best policy is registered as
``bldg-dpc`` (alias ``champion`` when it is the best so far, ``last`` for the final policy).
SIGTERM / Ctrl-C: checkpoint, summary ``interrupted``, exit 143 / 130.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import torch

if str(Path(__file__).resolve().parent) not in sys.path:  # recipes/utils.py, as in TorchRL's sota-implementations
    sys.path.insert(0, str(Path(__file__).resolve().parent))
from utils import make_env, make_policy, make_validation, progress_postfix, resolve_env_steps_offset, validation_metrics  # noqa: E402

from torchrl_bldg.dpc import DPC, DPCConfig  # noqa: E402
from torchrl_bldg.tracking import ConfigError, RecipeRun, load_config, run_cli  # noqa: E402

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "dpc.yaml"
CKPT_FORMAT = "torchrl_bldg.dpc.recipe/1"

__all__ = ["CKPT_FORMAT", "DEFAULT_CONFIG", "load_config", "main", "train", "validate"]


def validate(cfg: dict[str, Any]) -> None:
    """Value checks of the DPC config (run before any run folder exists)."""
    if cfg["task"]["name"] != "building":
        raise ConfigError(f"task.name={cfg['task']['name']!r}: DPC needs the differentiable building env ('building')")
    try:
        DPCConfig.from_dict(cfg["dpc"])
    except (TypeError, ValueError) as e:
        raise ConfigError(str(e)) from None
    tr = cfg["train"]
    for k in ("eval_every", "checkpoint_every", "keep_checkpoints"):
        if tr[k] is None or int(tr[k]) < 1:
            raise ConfigError(f"train.{k}={tr[k]}: must be a positive integer")
    mw = tr.get("max_wall_time_s")
    if mw is not None and (isinstance(mw, bool) or not isinstance(mw, (int, float)) or mw <= 0):
        raise ConfigError(f"train.max_wall_time_s={mw!r}: expected a positive number of seconds or null")
    days = cfg["validation"]["days"] or []
    if not days or any(not isinstance(d, (list, tuple)) or len(d) != 2 for d in days):
        raise ConfigError(f"validation.days={days}: expected a non-empty list of [month, day] pairs")


def train(
    cfg: dict[str, Any],
    run_dir: str | Path | None = None,
    resume: bool = False,
    stop_after_steps: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run (or resume) DPC training; returns the summary dict (also written to ``summary.json``).

    Args:
        cfg: resolved config (see ``recipes/configs/dpc.yaml``).
        run_dir: output folder of the run (default ``<output_dir>/<run_name>``).
        resume: continue from the newest valid checkpoint in ``run_dir`` (exact).
        stop_after_steps: stop (as if killed) once this many gradient steps ran in *this*
            call — for tests and time-sliced runs.
        progress: show a tqdm progress bar.
    """
    from tqdm.auto import tqdm

    seed = int(cfg["seed"])
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    torch.manual_seed(seed)
    tr = cfg["train"]
    resolve_env_steps_offset(cfg)  # before the run folder saves the config (a resume reuses the number)
    with RecipeRun("dpc", cfg, run_dir=run_dir, resume=resume, validate=validate, ckpt_format=CKPT_FORMAT) as run:
        # ------------------------------------------------------------ state
        ckpt = run.state
        dcfg = DPCConfig.from_dict(cfg["dpc"])
        policy = make_policy(cfg if ckpt is None else {**cfg, "init_policy": None}, seed)
        dpc = DPC(policy, dcfg)
        env = make_env(cfg["task"], seed, batch_size=dcfg.episodes_per_step)  # train mode: July days, paper DR draws
        env_steps, val_steps, best = int(tr.get("env_steps_offset", 0) or 0), 0, {}
        if ckpt is not None:
            dpc.load_state_dict(ckpt["dpc"])
            env.generator.set_state(ckpt["env_generator"])
            env_steps, val_steps, best = int(ckpt["env_steps"]), int(ckpt.get("val_env_steps", 0)), dict(ckpt.get("best", {}))
            torch.set_rng_state(ckpt["torch_rng"])
        validation = make_validation(cfg["validation"], env)
        baseline = validation.rule_based()

        # ------------------------------------------------------------ tracking
        tracker = run.start_tracking(tags={"stage": "dpc", "init_policy": str(cfg.get("init_policy"))})
        if ckpt is None:
            tracker.log_params({"derived.num_parameters": sum(p.numel() for p in policy.parameters()), "derived.env_steps_per_step": dcfg.episodes_per_step * 288, "derived.val_protocol": validation.protocol_id()})
        if baseline is not None:
            tracker.log_dict(baseline, "rule_based_validation.json")

        def validate_policy(step: int) -> dict[str, float]:
            """Validation of the current policy; keeps ``policy_best/`` at the best so far."""
            nonlocal val_steps
            t0 = time.time()
            v = validation.evaluate(policy.act)
            val_steps += validation.env_steps
            tracker.log_metrics({**validation_metrics(v, baseline), "time/validation_s": time.time() - t0, "train/iteration": dpc.iteration, "time/wall_s": run.wall_time()}, step=step)
            if not best or v["cost"] < best["val_cost"]:
                best.update(val_cost=v["cost"], iteration=dpc.iteration, env_steps=step, validation=v)
                run.save_policy(policy, "policy_best", meta={"iteration": dpc.iteration, "env_steps": step, "validation": v, "val_protocol": validation.protocol_id()})
            return v

        def checkpoint() -> None:
            payload = {"dpc": dpc.state_dict(), "env_generator": env.generator.get_state(), "iteration": dpc.iteration, "env_steps": env_steps, "val_env_steps": val_steps, "best": dict(best)}
            run.checkpoint(dpc.iteration, payload, policy=policy)

        # ------------------------------------------------------------ the loop
        total, val, val_it = int(dcfg.steps), None, -1
        if dpc.iteration == 0:
            val, val_it = validate_policy(env_steps), 0
        bar = tqdm(total=total, initial=min(dpc.iteration, total), disable=not progress, desc="DPC", unit="step", dynamic_ncols=True)
        ran, stopped = 0, "completed"
        try:
            while dpc.iteration < total:
                if run.should_stop():
                    break
                if tr.get("max_wall_time_s") is not None and run.wall_time() >= float(tr["max_wall_time_s"]):
                    stopped = "max_wall_time"
                    break
                if stop_after_steps is not None and ran >= stop_after_steps:
                    stopped = "stop_after_steps"
                    break
                stats = dpc.step(env)  # fresh training days → BPTT through the day → clipped Adam step
                env_steps += stats["env_steps"]
                ran += 1
                m = {f"train/{k}": v for k, v in stats.items() if k.endswith("_mean")}
                m.update({"dpc/loss": stats["loss"], "dpc/grad_norm": stats["grad_norm"], "dpc/lr": stats["lr"], "train/iteration": dpc.iteration, "train/env_steps": env_steps, "time/step_s": stats["time_step_s"], "time/forward_s": stats["time_forward_s"], "time/wall_s": run.wall_time()})
                tracker.log_metrics(m, step=env_steps)
                if dpc.iteration % int(tr["eval_every"]) == 0 or dpc.iteration == total:
                    val, val_it = validate_policy(env_steps), dpc.iteration
                if dpc.iteration % int(tr["checkpoint_every"]) == 0 or dpc.iteration == total:
                    checkpoint()
                bar.update(1)
                bar.set_postfix(progress_postfix(val, train=stats["cost_mean"], lr=stats["lr"]))
        except KeyboardInterrupt:  # a second signal, mid-step
            run.note_interrupt()
        finally:
            bar.close()
        if run.stop_requested:
            checkpoint()  # the step either completed or did not start: the state is consistent

        # ------------------------------------------------------------ end of run
        summary: dict[str, Any] = {
            "iteration": dpc.iteration, "env_steps": env_steps, "env_steps_offset": int(tr.get("env_steps_offset", 0) or 0),
            "validation_env_steps": val_steps, "validation": val, "rule_based_validation": baseline, "best": best,
            "val_protocol": validation.protocol_id(), "init_policy": cfg.get("init_policy"),
        }
        if stopped in ("completed", "max_wall_time") and not run.stop_requested:
            if val is None or val_it != dpc.iteration:
                val = summary["validation"] = validate_policy(env_steps)
            if stopped == "max_wall_time":
                checkpoint()
            summary.update(run.save_final_and_register(policy, val, best, env_steps, validation.protocol_id(), meta={"iteration": dpc.iteration}))
        return run.finish(summary, stopped=None if stopped == "completed" else stopped)


def main(cfg: dict[str, Any], args) -> dict[str, Any]:
    """One job of the command line (``args``: :class:`torchrl_bldg.tracking.CliArgs`)."""
    s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
    import json

    print(json.dumps({k: s.get(k) for k in ("run_dir", "iteration", "env_steps", "wall_time_s", "stopped", "exit_code", "tracking_online")}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__, validate))
