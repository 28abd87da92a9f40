"""Stage 2 recipe: PPO on the five-zone building, fine-tuning an ES policy or from scratch (SPEC §4, paper Figs. 2–3).

Usage (from the repository root)::

    python recipes/ppo.py init_policy=models:/bldg-es@champion        # fine-tune the ES champion
    python recipes/ppo.py init_policy=outputs/es/<run>/policy_best     # the env-step axis continues the ES policy's
    python recipes/ppo.py                                              # PPO from scratch
    python recipes/ppo.py --resume outputs/ppo/<run_name>              # exact resume after a kill
    python recipes/ppo.py --help                                       # every config key
    # paper Fig. 3: PPO from scratch at several degrees of parallelism under one budget (wall
    # time here, as make reproduce runs it; or one env-step budget: train.total_env_steps=2000000)
    python recipes/ppo.py -m ppo.num_envs=1,8,64,512 ppo.actor_lr=3e-4 train.total_env_steps=100000000 \
        train.max_wall_time_s=75 train.eval_every_env_steps=4608 tracking.register_name=null

Algorithm (``torchrl_bldg.ppo``): a TorchRL ``Collector`` over one batched ``BuildingEnv``
(``ppo.num_envs`` days per batch; ``ppo.num_workers > 1``: ``MultiSyncCollector``), ``GAE``,
``ClipPPOLoss``, a replay buffer with ``SamplerWithoutReplacement`` minibatches, gradient
clipping, a fixed reward scale, critic-only warm-up batches. The actor is a
``ProbabilisticActor`` whose deterministic action is the ES policy's (warm start: exact copy).

Each run writes ``outputs/ppo/<run_name>/`` (``config.yaml``, ``checkpoints/``, ``policy/``
(final), ``policy_best/`` (best validation cost), ``summary.json``, ``tracking/``) and logs to
MLflow: metrics against env steps (``train.env_steps_offset`` + PPO frames, so a fine-tuning
curve continues the ES axis), the same validation protocol as ES (``val/cost``,
``val/cost_dr``, ``val/cost_nodr``), PPO diagnostics (``ppo/kl``, ``ppo/clip_fraction``,
``ppo/entropy``, ``ppo/value_loss``, ``ppo/explained_variance``, …), training-episode costs
of the exploring policy (``train/episode_cost``). The best policy is registered as
``tracking.register_name`` (alias ``champion`` when best over the model's versions, final
policy alias ``last``). SIGTERM / Ctrl-C: checkpoint, summary ``interrupted``, exit 143 / 130.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import torch

if str(Path(__file__).resolve().parent) not in sys.path:  # recipes/utils.py, as in TorchRL's sota-implementations
    sys.path.insert(0, str(Path(__file__).resolve().parent))
from ppo_utils import make_actor_critic, make_train_env_factories, ppo_metrics  # noqa: E402
from utils import make_env_factory, make_validation, progress_postfix, resolve_env_steps_offset, validation_metrics  # noqa: E402

from torchrl_bldg.modules import PPOActorCritic  # noqa: E402
from torchrl_bldg.ppo import PPOConfig, episode_stats, make_ppo, ppo_update  # noqa: E402
from torchrl_bldg.tracking import ConfigError, RecipeRun, load_config, run_cli  # noqa: E402

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "ppo.yaml"
CKPT_FORMAT = "torchrl_bldg.ppo.recipe/1"

__all__ = ["CKPT_FORMAT", "DEFAULT_CONFIG", "load_config", "main", "train", "validate"]


# ============================================================================ config checks
def validate(cfg: dict[str, Any]) -> None:
    """Value checks of the PPO config (run before any run folder exists)."""
    try:
        PPOConfig.from_dict(cfg["ppo"])
    except (TypeError, ValueError) as e:
        raise ConfigError(f"ppo: {e}") from None
    tr = cfg["train"]
    for k in ("total_env_steps", "eval_every", "checkpoint_every", "keep_checkpoints"):
        if tr[k] is None or int(tr[k]) < 1:
            raise ConfigError(f"train.{k}={tr[k]}: must be a positive integer")
    if tr.get("eval_every_env_steps") is not None and int(tr["eval_every_env_steps"]) < 1:
        raise ConfigError(f"train.eval_every_env_steps={tr['eval_every_env_steps']}: must be a positive integer or null")
    if cfg["task"]["name"] != "building":
        raise ConfigError(f"task.name={cfg['task']['name']!r}: PPO trains on the building env only")
    days = cfg["validation"]["days"] or []
    if not days or any(not isinstance(d, (list, tuple)) or len(d) != 2 for d in days):
        raise ConfigError(f"validation.days={days}: expected a non-empty list of [month, day] pairs")
    m = cfg["model"]
    if m["init_std"] is None or not float(m["init_std"]) > 1e-4:
        raise ConfigError(f"model.init_std={m['init_std']}: must be > 1e-4")
    if not m["hidden"] or any(int(h) < 1 for h in m["hidden"]):
        raise ConfigError(f"model.hidden={m['hidden']}: expected a list of positive widths")


# ============================================================================ training
def train(
    cfg: dict[str, Any],
    run_dir: str | Path | None = None,
    resume: bool = False,
    stop_after_batches: int | None = None,
    progress: bool = True,
    parent_run_id: str | None = None,
) -> dict[str, Any]:
    """Run (or resume) PPO; returns the summary dict (also written to ``summary.json``).

    Args:
        cfg: resolved config (see ``recipes/configs/ppo.yaml``).
        run_dir: output folder of the run (default ``<output_dir>/<run_name>``).
        resume: continue from the newest valid checkpoint in ``run_dir`` (exact).
        stop_after_batches: stop (as if killed, checkpointing nothing extra) once this many
            batches ran in *this* call — for tests and time-sliced runs.
        progress: show a tqdm progress bar.
        parent_run_id: MLflow parent run (the two-stage recipe).
    """
    from tqdm.auto import tqdm

    seed = int(cfg["seed"])
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    torch.manual_seed(seed)
    tr = cfg["train"]
    resolve_env_steps_offset(cfg)  # before the run folder saves the config (a resume reuses the number)
    with RecipeRun("ppo", cfg, run_dir=run_dir, resume=resume, validate=validate, ckpt_format=CKPT_FORMAT) as run:
        pcfg = PPOConfig.from_dict(cfg["ppo"])  # checked by validate() above
        # ------------------------------------------------------------ state
        ckpt = run.state
        if ckpt is None:
            ac, source = make_actor_critic(cfg, seed)  # warm start from init_policy, or fresh
        else:  # the checkpoint's architecture (a warm start took the ES one); weights come below
            ac, source = PPOActorCritic.from_config(ckpt["trainer"]["actor_critic_config"]), ckpt.get("source", "?")
        trainer = make_ppo(ac, make_train_env_factories(cfg["task"], seed, pcfg.num_envs, pcfg.num_workers), pcfg)
        offset = int(tr.get("env_steps_offset", 0) or 0)
        val_steps, best = 0, {}
        if ckpt is not None:
            trainer.load_state_dict(ckpt["trainer"])  # weights, optimizers, counters, torch + env RNGs
            val_steps, best = int(ckpt.get("val_env_steps", 0)), dict(ckpt.get("best", {}))

        validation = make_validation(cfg["validation"], make_env_factory(cfg["task"], seed)())
        baseline = validation.rule_based()

        # ------------------------------------------------------------ tracking
        tracker = run.start_tracking(tags={"stage": "ppo", "init": source}, parent_run_id=parent_run_id)
        if ckpt is None:
            tracker.log_params({"derived.num_parameters": ac.num_parameters(), "derived.frames_per_batch": pcfg.frames_per_batch, "derived.val_protocol": validation.protocol_id(), "derived.init": source})
        if baseline is not None:
            tracker.log_dict(baseline, "rule_based_validation.json")

        def validate_policy() -> dict[str, float]:
            """Validation of the deterministic policy; keeps ``policy_best/`` at the best so far."""
            nonlocal val_steps
            t0, step = time.time(), offset + trainer.env_steps
            v = validation.evaluate(ac.act)
            val_steps += validation.env_steps
            tracker.log_metrics({**validation_metrics(v, baseline), "time/validation_s": time.time() - t0, "train/batches": trainer.batches, "time/wall_s": run.wall_time()}, step=step)
            if not best or v["cost"] < best["val_cost"]:
                best.update(val_cost=v["cost"], batches=trainer.batches, env_steps=step, validation=v)
                run.save_policy(ac, "policy_best", meta={"batches": trainer.batches, "env_steps": step, "validation": v, "val_protocol": validation.protocol_id(), "init": source})
            return v

        def checkpoint() -> None:
            payload = {"trainer": trainer.state_dict(), "val_env_steps": val_steps, "best": dict(best), "source": source, "env_steps": offset + trainer.env_steps, "start_validation": start_val}
            run.checkpoint(trainer.batches, payload, policy=ac)

        # ------------------------------------------------------------ the loop
        total = int(tr["total_env_steps"])
        n_batches = -(-total // pcfg.frames_per_batch)
        val, val_batch = None, -1
        every_steps = tr.get("eval_every_env_steps")

        def due_for_validation(steps_before: int) -> bool:
            """After a batch: every ``eval_every`` batches, or each time the PPO frames cross a
            multiple of ``eval_every_env_steps`` (one validation cost per env-step budget,
            whatever the batch size: the Fig. 3 sweep), and after the last batch."""
            if trainer.batches == n_batches:
                return True
            if every_steps is not None:
                return trainer.env_steps // int(every_steps) > steps_before // int(every_steps)
            return trainer.batches % int(tr["eval_every"]) == 0

        if trainer.batches == 0:
            val, val_batch = validate_policy(), 0
            start_val = val
        else:
            start_val = ckpt.get("start_validation")
        bar = tqdm(total=n_batches * pcfg.frames_per_batch, initial=trainer.env_steps, disable=not progress, desc="PPO", unit="frame", unit_scale=True, dynamic_ncols=True)
        ran, stopped, consistent = 0, "completed", True
        try:
            while trainer.batches < n_batches:
                if run.should_stop():
                    break
                if tr.get("max_wall_time_s") is not None and run.wall_time() >= float(tr["max_wall_time_s"]):
                    stopped = "max_wall_time"
                    break
                if stop_after_batches is not None and ran >= stop_after_batches:
                    stopped = "stop_after_batches"
                    break
                t0, steps_before = time.time(), trainer.env_steps
                consistent = False  # never checkpoint a half-applied update
                data = trainer.collect()  # one batch: num_envs days of the exploring policy
                t_collect = time.time() - t0
                stats = episode_stats(data)  # daily costs of the exploring policy
                stats.update(ppo_update(trainer, data))  # epochs × (GAE → minibatches → ClipPPOLoss step)
                m = trainer_stats = ppo_metrics(stats)
                consistent = True
                ran += 1
                dt = time.time() - t0
                m.update({"train/batches": trainer.batches, "train/env_steps": offset + trainer.env_steps, "train/ppo_env_steps": trainer.env_steps, "time/batch_s": dt, "time/collect_s": t_collect, "time/wall_s": run.wall_time(), "time/env_steps_per_s": pcfg.frames_per_batch / max(dt, 1e-9)})
                tracker.log_metrics(m, step=offset + trainer.env_steps)
                if due_for_validation(steps_before):
                    val, val_batch = validate_policy(), trainer.batches
                if trainer.batches % int(tr["checkpoint_every"]) == 0 or trainer.batches == n_batches:
                    checkpoint()
                bar.update(pcfg.frames_per_batch)
                bar.set_postfix(progress_postfix(val, ep=trainer_stats.get("train/episode_cost", float("nan")), kl=trainer_stats.get("ppo/kl", float("nan"))))
        except KeyboardInterrupt:  # a second signal, mid-batch
            run.note_interrupt()
        finally:
            bar.close()
            trainer.close()
        if run.stop_requested and consistent:
            checkpoint()  # resume continues exactly here (else from the last periodic checkpoint)

        # ------------------------------------------------------------ end of run
        summary: dict[str, Any] = {
            "batches": trainer.batches, "env_steps": offset + trainer.env_steps, "ppo_env_steps": trainer.env_steps, "env_steps_offset": offset,
            "validation_env_steps": val_steps, "validation": val, "start_validation": start_val, "rule_based_validation": baseline, "best": best,
            "val_protocol": validation.protocol_id(), "init": source, "reward_scale": pcfg.reward_scale,
        }
        if stopped in ("completed", "max_wall_time") and not run.stop_requested:
            if val is None or val_batch != trainer.batches:
                val = summary["validation"] = validate_policy()
            if stopped == "max_wall_time":
                checkpoint()
            summary.update(run.save_final_and_register(ac, val, best, offset + trainer.env_steps, validation.protocol_id(), meta={"batches": trainer.batches, "init": source}))
        return run.finish(summary, stopped=None if stopped == "completed" else stopped)


# ============================================================================ CLI
def main(cfg: dict[str, Any], args) -> dict[str, Any]:
    """One job of the command line (``args``: :class:`torchrl_bldg.tracking.CliArgs`)."""
    s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
    import json

    print(json.dumps({k: s.get(k) for k in ("run_dir", "batches", "env_steps", "wall_time_s", "stopped", "exit_code", "tracking_online")}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__, validate))
