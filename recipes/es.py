"""Stage 1 recipe: OpenAI-ES on the five-zone building (SPEC §4, paper Fig. 2 red curve).

Usage (from the repository root)::

    python recipes/es.py                                   # default config, default building
    python recipes/es.py es.population_size=256 train.generations=300
    python recipes/es.py backend.name=ray backend.num_actors=2          # local Ray cluster
    python recipes/es.py backend.name=ray backend.address=auto          # existing Ray cluster
    python recipes/es.py --resume outputs/es/<run_name>                 # exact resume after a kill
    python recipes/es.py --help                                         # every config key
    python recipes/es.py --cfg job es.lr=5e-6                           # print the resolved config
    # ES fine-tuning ablation (paper Fig. 2 green/yellow/black): three small lrs from a trained policy
    python recipes/es.py -m init_policy=models:/bldg-es@champion es.lr=5e-6,1e-5,1e-6 train.generations=100

Each run writes ``outputs/es/<run_name>/`` (resolved ``config.yaml``, ``checkpoints/``,
``policy/`` (final centre), ``policy_best/`` (centre with the best validation cost),
``summary.json`` and the local tracking mirror ``tracking/``) and logs to MLflow: params =
resolved config, tags = git revision, metrics against env steps (validation cost of the
centre on fixed training days with/without DR, population statistics, timings), checkpoints
and policies as artifacts. The BEST policy is registered as ``tracking.register_name``
(alias ``champion`` when its validation cost is the best of all versions; the final policy
gets alias ``last``). SIGTERM / Ctrl-C: checkpoint, summary ``interrupted``, exit 143 / 130.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import Any

import torch

if str(Path(__file__).resolve().parent) not in sys.path:  # recipes/utils.py, as in TorchRL's sota-implementations
    sys.path.insert(0, str(Path(__file__).resolve().parent))
from utils import TASKS, make_env_factory, make_policy, make_validation, progress_postfix, resolve_env_steps_offset, validation_metrics  # noqa: E402

from torchrl_bldg.es import ESConfig, OpenAIES  # noqa: E402
from torchrl_bldg.tracking import ConfigError, RecipeRun, load_config, run_cli  # noqa: E402

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "es.yaml"
CKPT_FORMAT = "torchrl_bldg.es.recipe/1"

__all__ = ["CKPT_FORMAT", "DEFAULT_CONFIG", "load_config", "main", "train", "validate"]


# ============================================================================ config checks
def validate(cfg: dict[str, Any]) -> None:
    """Value checks of the ES config (run before any run folder exists)."""
    es, tr = cfg["es"], cfg["train"]
    if es["population_size"] is None or int(es["population_size"]) < 2:
        raise ConfigError(f"es.population_size={es['population_size']}: must be >= 2 (antithetic pairs)")
    if es["lr"] is None or not float(es["lr"]) > 0:
        raise ConfigError(f"es.lr={es['lr']}: must be > 0")
    try:
        ESConfig.from_dict({**es, "seed": int(cfg["seed"])})
    except (TypeError, ValueError) as e:
        raise ConfigError(f"es: {e}") from None
    for k in ("generations", "eval_every", "checkpoint_every", "keep_checkpoints"):
        if tr[k] is None or int(tr[k]) < 1:
            raise ConfigError(f"train.{k}={tr[k]}: must be a positive integer")
    mw = tr.get("max_wall_time_s")
    if mw is not None and (isinstance(mw, bool) or not isinstance(mw, (int, float)) or mw <= 0):
        raise ConfigError(f"train.max_wall_time_s={mw!r}: expected a positive number of seconds or null")
    if cfg["backend"]["name"] == "ray" and int(cfg["backend"]["num_actors"]) < 1:
        raise ConfigError(f"backend.num_actors={cfg['backend']['num_actors']}: must be >= 1")
    if cfg["task"]["name"] not in TASKS:
        raise ConfigError(f"task.name={cfg['task']['name']!r}: use one of {list(TASKS)}")
    if cfg["backend"]["name"] not in ("local", "ray"):
        raise ConfigError(f"backend.name={cfg['backend']['name']!r}: use 'local' or 'ray'")
    if cfg["task"]["name"] == "building":
        days = cfg["validation"]["days"] or []
        if not days or any(not isinstance(d, (list, tuple)) or len(d) != 2 for d in days):
            raise ConfigError(f"validation.days={days}: expected a non-empty list of [month, day] pairs")
    pol = cfg["policy"]
    if not pol["hidden"] or any(int(h) < 1 for h in pol["hidden"]):
        raise ConfigError(f"policy.hidden={pol['hidden']}: expected a list of positive widths")
    if pol["init"] not in ("normc", "torch"):
        raise ConfigError(f"policy.init={pol['init']!r}: use 'normc' or 'torch'")


# ============================================================================ training
def train(
    cfg: dict[str, Any],
    run_dir: str | Path | None = None,
    resume: bool = False,
    stop_after_generations: int | None = None,
    progress: bool = True,
) -> dict[str, Any]:
    """Run (or resume) ES training; returns the summary dict (also written to ``summary.json``).

    Args:
        cfg: resolved config (see ``recipes/configs/es.yaml``).
        run_dir: output folder of the run (default ``<output_dir>/<run_name>``).
        resume: continue from the newest valid checkpoint in ``run_dir`` (exact).
        stop_after_generations: stop (as if killed, checkpointing nothing extra) once this
            many generations ran in *this* call — for tests and time-sliced runs.
        progress: show a tqdm progress bar.
    """
    from tqdm.auto import tqdm

    seed = int(cfg["seed"])
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    torch.manual_seed(seed)
    tr, tcfg = cfg["train"], cfg["tracking"]
    resolve_env_steps_offset(cfg)  # before the run folder saves the config (a resume reuses the number)
    with RecipeRun("es", cfg, run_dir=run_dir, resume=resume, validate=validate, ckpt_format=CKPT_FORMAT) as run:
        # ------------------------------------------------------------ state
        ckpt = run.state
        policy = make_policy(cfg if ckpt is None else {**cfg, "init_policy": None}, seed)
        es_cfg = ESConfig.from_dict({**cfg["es"], "seed": seed})
        es = OpenAIES(policy, es_cfg)
        env_steps, val_steps, best = int(tr.get("env_steps_offset", 0) or 0), 0, {}
        if ckpt is not None:
            es.load_state_dict(ckpt["es"])
            env_steps, val_steps, best = int(ckpt["env_steps"]), int(ckpt.get("val_env_steps", 0)), dict(ckpt.get("best", {}))
            torch.set_rng_state(ckpt["torch_rng"])

        task_factory = make_env_factory(cfg["task"], seed)
        task = task_factory()
        validation = make_validation(cfg["validation"], task)
        baseline = validation.rule_based()
        steps_per_episode = int(getattr(task, "episode_steps", 288))

        # ------------------------------------------------------------ tracking
        tracker = run.start_tracking(tags={"stage": "es"})
        if ckpt is None:
            tracker.log_params({"derived.num_parameters": es.policy.num_parameters(), "derived.env_steps_per_generation": es_cfg.population_size * es_cfg.episodes_per_member * steps_per_episode, "derived.val_protocol": validation.protocol_id()})
        if baseline is not None:
            tracker.log_dict(baseline, "rule_based_validation.json")

        # ------------------------------------------------------------ backend
        bcfg, backend = cfg["backend"], None
        if bcfg["name"] == "ray":
            from torchrl_bldg.es.ray_backend import RayBackend

            backend = RayBackend(
                es, task_factory, num_actors=int(bcfg["num_actors"]), address=bcfg.get("address"),
                num_cpus_per_actor=int(bcfg["num_cpus_per_actor"]),
                init_kwargs={"runtime_env": bcfg["runtime_env"]} if bcfg.get("runtime_env") else None,
            )

        def validate_centre(step: int) -> dict[str, float]:
            """Validation of the centre; keeps ``policy_best/`` at the best so far."""
            nonlocal val_steps
            t0 = time.time()
            v = validation.evaluate(es.policy.act)
            val_steps += validation.env_steps
            tracker.log_metrics({**validation_metrics(v, baseline), "time/validation_s": time.time() - t0, "train/generation": es.generation, "time/wall_s": run.wall_time()}, step=step)
            if not best or v["cost"] < best["val_cost"]:
                best.update(val_cost=v["cost"], generation=es.generation, env_steps=step, validation=v)
                run.save_policy(es.policy, "policy_best", meta={"generation": es.generation, "env_steps": step, "validation": v, "val_protocol": validation.protocol_id()})
            return v

        def checkpoint() -> None:
            payload = {"es": es.state_dict(), "generation": es.generation, "env_steps": env_steps, "val_env_steps": val_steps, "best": dict(best)}
            run.checkpoint(es.generation, payload, policy=es.policy)

        # ------------------------------------------------------------ the loop
        total, val, val_gen = int(tr["generations"]), None, -1
        if es.generation == 0:
            val, val_gen = validate_centre(env_steps), 0
        bar = tqdm(total=total, initial=min(es.generation, total), disable=not progress, desc="ES", unit="gen", dynamic_ncols=True)
        ran, stopped, consistent = 0, "completed", True
        try:
            while es.generation < total:
                if run.should_stop():
                    break
                if tr.get("max_wall_time_s") is not None and run.wall_time() >= float(tr["max_wall_time_s"]):
                    stopped = "max_wall_time"
                    break
                if stop_after_generations is not None and ran >= stop_after_generations:
                    stopped = "stop_after_generations"
                    break
                t0 = time.time()
                res = backend.evaluate(es) if backend is not None else es.evaluate(task)  # population rollout
                t_eval = time.time() - t0
                consistent = False  # never checkpoint a half-applied update
                stats = es.update(res.fitness)  # ranks → gradient estimate → Adam step of the centre
                env_steps += res.env_steps
                consistent = True
                ran += 1

                m = {f"pop/{k}": v for k, v in stats.items() if k.startswith("fitness")}
                m.update({f"es/{k}": v for k, v in stats.items() if not k.startswith("fitness")})
                m.update({f"pop/{k}_mean": float(res.episodes.get(k).double().mean()) for k in ("cost", "discomfort", "energy", "dr_violation") if k in res.episodes.keys()})
                m.update({"train/generation": es.generation, "train/env_steps": env_steps, "time/generation_s": time.time() - t0, "time/evaluate_s": t_eval, "time/wall_s": run.wall_time(), "time/env_steps_per_s": res.env_steps / max(t_eval, 1e-9)})
                if backend is not None:
                    m.update({f"ray/{k}": float(v) for k, v in backend.stats.as_dict().items()})
                tracker.log_metrics(m, step=env_steps)

                if es.generation % int(tr["eval_every"]) == 0 or es.generation == total:
                    val, val_gen = validate_centre(env_steps), es.generation
                if es.generation % int(tr["checkpoint_every"]) == 0 or es.generation == total:
                    checkpoint()
                bar.update(1)
                bar.set_postfix(progress_postfix(val, fit=stats.get("fitness_mean", float("nan"))))
                if tr.get("sleep_per_generation_s"):
                    time.sleep(float(tr["sleep_per_generation_s"]))
        except KeyboardInterrupt:  # a second signal, mid-generation
            run.note_interrupt()
        finally:
            bar.close()
            if backend is not None:
                backend.shutdown()
        if run.stop_requested and consistent:
            checkpoint()  # resume continues exactly here (else from the last periodic checkpoint)

        # ------------------------------------------------------------ end of run
        summary: dict[str, Any] = {
            "generation": es.generation, "env_steps": env_steps, "env_steps_offset": int(tr.get("env_steps_offset", 0) or 0),
            "validation_env_steps": val_steps, "validation": val, "rule_based_validation": baseline, "best": best,
            "val_protocol": validation.protocol_id(),
        }
        if stopped in ("completed", "max_wall_time") and not run.stop_requested:
            if val is None or val_gen != es.generation:
                val = summary["validation"] = validate_centre(env_steps)
            if stopped == "max_wall_time":
                checkpoint()
            summary.update(run.save_final_and_register(es.policy, val, best, env_steps, validation.protocol_id(), meta={"generation": es.generation}))
        return run.finish(summary, stopped=None if stopped == "completed" else stopped)


# ============================================================================ CLI
def main(cfg: dict[str, Any], args) -> dict[str, Any]:
    """One job of the command line (``args``: :class:`torchrl_bldg.tracking.CliArgs`)."""
    s = train(cfg, run_dir=args.resume, resume=args.resume is not None, progress=args.progress)
    import json

    print(json.dumps({k: s.get(k) for k in ("run_dir", "generation", "env_steps", "wall_time_s", "stopped", "exit_code", "tracking_online")}, default=str))
    return s


if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__, validate))
