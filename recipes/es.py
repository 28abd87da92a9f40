"""Stage 1: OpenAI-ES on the five-zone building (PROBLEM.md §4, paper Fig. 2 red curve).

Usage (from the repository root)::

    python recipes/es.py                                             # default config, default building
    python recipes/es.py es.population_size=256 train.generations=300
    python recipes/es.py backend.name=ray backend.num_actors=2       # local Ray cluster
                                                                     # (backend.address=auto: an existing one)
    python recipes/es.py --resume outputs/es/<run_name>              # exact resume after a kill
    python recipes/es.py --help                                      # every config key
    # the ES fine-tuning ablation (paper Fig. 2): three small learning rates from a trained policy
    python recipes/es.py -m init_policy=models:/bldg-es@champion es.lr=5e-6,1e-5,1e-6 'run_name=ft-lr${es.lr}'

Each run writes ``outputs/es/<run_name>/`` (``config.yaml``, ``checkpoints/``, ``policy/``,
``policy_best/``, ``summary.json``, ``tracking/``) and logs to MLflow against env steps: the
validation cost of the centre (fixed training days with / without DR), population statistics and
timings. The best centre is registered as ``tracking.register_name`` (alias ``champion`` when it
is the best validated version, ``last`` for the final one). SIGTERM / Ctrl-C: checkpoint, exit 143 / 130.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

from configs.schema import ESRecipeConfig  # types, ranges, defaults (configs/es.yaml: changes)
from utils import (
    es_config,
    make_backend,
    make_env_factory,
    make_policy,
    make_validation,
    resolve_env_steps_offset,
)

from torchrl_bldg.envs import T_STEPS
from torchrl_bldg.es import OpenAIES
from torchrl_bldg.harness import RecipeRun, run_cli, training_main
from torchrl_bldg.harness import load_config as _load_config
from torchrl_bldg.modules import PolicyMLP

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "es.yaml"
CKPT_FORMAT = "torchrl_bldg.es.recipe/1"
TERMS = ("cost", "discomfort", "energy", "dr_violation")


def load_config(path: str | Path = DEFAULT_CONFIG, overrides=(), saved=None) -> ESRecipeConfig:
    return _load_config(path, overrides, saved)


def train(cfg: ESRecipeConfig, run_dir=None, resume=False, progress=True, stop_after=None, parent_run_id=None) -> dict:
    """Run (or resume) ES; returns the summary (also ``summary.json``). ``stop_after``: stop, as if
    killed, after this many generations of this call (tests, time slices)."""
    resolve_env_steps_offset(cfg)
    with RecipeRun("es", cfg, run_dir, resume, ckpt_format=CKPT_FORMAT) as run:
        # a resumed run rebuilds the checkpoint's own architecture (its weights come with the ES state)
        policy = PolicyMLP.from_config(run.state["es"]["policy_config"]) if run.resumed else make_policy(cfg)
        es = OpenAIES(policy, es_config(cfg))
        if run.resumed:
            es.load_state_dict(run.state["es"])
        task_factory = make_env_factory(cfg.task, cfg.seed, obs=cfg.obs)  # the policy observes cfg.obs
        task = task_factory()
        backend = make_backend(cfg.backend, es, task_factory)  # None: the local vmapped population
        per_gen = cfg.es.population_size * cfg.es.episodes_per_member * int(getattr(task, "episode_steps", T_STEPS))
        info = {"num_parameters": es.policy.num_parameters(), "env_steps_per_generation": per_gen}
        validation = make_validation(cfg.validation, task)
        run.start(
            cfg.train.generations,
            validation,
            es.policy,
            lambda: {"es": es.state_dict()},
            {"stage": "es"},
            info,
            parent_run_id,
        )
        try:
            for _ in run.iterations("gen", progress, stop_after, show=["pop/fitness_mean"]):
                t0 = time.time()
                # the population's rollouts: every member x episodes_per_member days in one batched rollout
                res = backend.evaluate(es) if backend is not None else es.evaluate(task)
                t_eval = time.time() - t0
                # centered ranks -> search-gradient estimate -> Adam step of the centre
                stats = es.update(res.fitness, res.obs_sums)
                run.env_steps += res.env_steps
                m = {f"pop/{k}" if k.startswith("fitness") else f"es/{k}": v for k, v in stats.items()}
                m |= {
                    f"pop/{k}_mean": float(res.episodes[k].double().mean()) for k in TERMS if k in res.episodes.keys()
                }
                m |= {"time/evaluate_s": t_eval, "time/env_steps_per_s": res.env_steps / max(t_eval, 1e-9)}
                m |= {f"ray/{k}": float(v) for k, v in (backend.stats.as_dict() if backend else {}).items()}
                run.log({**m, "time/generation_s": time.time() - t0})
        finally:
            if backend is not None:
                backend.shutdown()
        run.end({"generation": es.generation})
    return run.summary


main = training_main(train, "generation")

if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
