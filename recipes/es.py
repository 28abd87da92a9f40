"""Stage 1 recipe: OpenAI-ES on the five-zone building (SPEC §4, paper Fig. 2 red curve).

Usage (from the repository root)::

    python recipes/es.py                                   # default config, default building
    python recipes/es.py es.population_size=256 train.generations=300
    python recipes/es.py backend.name=ray backend.num_actors=2          # local Ray cluster
    python recipes/es.py backend.name=ray backend.address=auto          # existing Ray cluster
    python recipes/es.py --resume outputs/es/<run_name>                 # exact resume after a kill
    # ES fine-tuning ablation (paper Fig. 2 green/yellow/black): small lr from a trained policy
    python recipes/es.py init_policy=models:/bldg-es@champion es.lr=5e-6 train.generations=100

Each run writes ``outputs/es/<run_name>/`` (resolved ``config.yaml``, ``checkpoints/``,
``policy/`` (final center), ``policy_best/`` (center with the best validation cost),
``summary.json`` and the local tracking mirror) and logs to MLflow
(``sqlite:///mlruns/mlflow.db`` unless ``MLFLOW_TRACKING_URI`` is set): params = resolved
config, tags = git revision, metrics against env steps (validation cost of the center
policy on fixed training days with/without DR, population statistics, timings),
checkpoints and the final policy as artifacts; the final policy is registered as
``tracking.register_name`` with alias ``last`` and — when its validation cost beats the
current one — ``champion``.
"""

from __future__ import annotations

import argparse
import functools
import json
import math
import signal
import sys
import time
from pathlib import Path
from typing import Any

import torch
import yaml

from torchrl_bldg.es import ESConfig, OpenAIES
from torchrl_bldg.modules import PolicyMLP
from torchrl_bldg.tracking import (
    TrackingRun,
    git_info,
    latest_checkpoint,
    load_checkpoint,
    load_config,
    load_policy,
    register_policy,
    save_checkpoint,
    save_policy,
)
from torchrl_bldg.tracking.config import apply_overrides

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "es.yaml"
CKPT_FORMAT = "torchrl_bldg.es.recipe/1"


# ============================================================================ task + validation
def make_task_factory(task_cfg: dict[str, Any], seed: int):
    """Picklable zero-argument factory of the training task (one per process / Ray actor)."""
    name = task_cfg.get("name", "building")
    if name == "building":
        from torchrl_bldg.envs import BuildingEnv

        kw: dict[str, Any] = {"mode": "train", "seed": int(seed), "init_noise_std": float(task_cfg.get("init_noise_std", 0.0))}
        if task_cfg.get("dataset"):
            from torchrl_bldg.data.dataset import BuildingDataset

            kw["dataset"] = BuildingDataset.load(task_cfg["dataset"])
        return functools.partial(BuildingEnv, 1, **kw)
    if name == "tracking":
        from torchrl_bldg.es.tasks import TrackingTask

        return functools.partial(TrackingTask, episode_steps=int(task_cfg.get("episode_steps", 16)), seed=int(seed))
    raise ValueError(f"unknown task {name!r} (use 'building' or 'tracking')")


class Validation:
    """Fixed validation cases of the center policy (and the rule-based baseline on them).

    Building: each of ``validation.days`` (training days) without DR and with one DR event
    drawn from ``validation.dr_seed`` (:func:`torchrl_bldg.data.dr.evaluation_cases`).
    Tracking task: ``n`` fixed initial states.
    """

    def __init__(self, cfg: dict[str, Any], task) -> None:
        self.task = task
        vcfg = cfg["validation"]
        if cfg["task"]["name"] == "building":
            from torchrl_bldg.data.dr import evaluation_cases

            days = [tuple(int(x) for x in d) for d in vcfg["days"]]
            self.specs = evaluation_cases(days=days, seed=int(vcfg["dr_seed"]))
            self.cases = task.cases_to_td(self.specs)
            self.is_dr = torch.tensor([s.dr is not None for s in self.specs])
        else:
            n = int(vcfg.get("n_cases", 16))
            self.specs = None
            self.cases = task.sample_cases(n, torch.Generator().manual_seed(int(vcfg["dr_seed"])))
            self.is_dr = torch.zeros(n, dtype=torch.bool)

    def metrics(self, out) -> dict[str, float]:
        """Episode sums → mean metrics overall, on DR and on non-DR cases."""
        m: dict[str, float] = {}
        keys = [k for k in ("cost", "discomfort", "energy", "dr_violation", "peak_power") if k in out.keys()]
        for k in keys:
            v = out.get(k).double()
            m[k] = float(v.mean())
            if self.is_dr.any():
                m[f"{k}_dr"] = float(v[self.is_dr].mean())
            if (~self.is_dr).any():
                m[f"{k}_nodr"] = float(v[~self.is_dr].mean())
        return m

    @torch.no_grad()
    def evaluate(self, policy: PolicyMLP) -> dict[str, float]:
        return self.metrics(self.task.evaluate_policy(policy.act, self.cases))

    def rule_based(self) -> dict[str, float] | None:
        """Rule-based controller (SPEC §6) on the same cases, through the env (building only)."""
        if self.specs is None:
            return None
        from torchrl_bldg.building.rule_based import RuleBasedController
        from torchrl_bldg.envs import BuildingEnv, ControllerPolicy

        env = BuildingEnv(len(self.specs), mode="eval", cases=self.specs, dataset=self.task.dataset, rom=self.task.rom_params)
        td = env.rollout(288, ControllerPolicy(env, RuleBasedController()), break_when_any_done=False)
        nxt = td.get("next")
        out = {k: nxt.get(k).sum(1) for k in ("cost", "discomfort", "energy", "dr_violation")}
        out["peak_power"] = nxt.get("power").amax(1)
        from tensordict import TensorDict

        return self.metrics(TensorDict(out, batch_size=[len(self.specs)]))


# ============================================================================ training
def _summary_line(val: dict[str, float] | None, stats: dict[str, float]) -> dict[str, str]:
    d = {"fit": f"{stats.get('fitness_mean', float('nan')):.4g}"}
    if val:
        d["val"] = f"{val['cost']:.4g}"
        if "cost_dr" in val:
            d["dr"] = f"{val['cost_dr']:.4g}"
            d["nodr"] = f"{val['cost_nodr']:.4g}"
    return d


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
        resume: continue from the latest checkpoint in ``run_dir`` (exact).
        stop_after_generations: stop (as if killed, after checkpointing nothing extra) once
            this many generations ran in *this* call — for tests and time-sliced runs.
        progress: show a tqdm progress bar.
    """
    from tqdm.auto import tqdm

    seed = int(cfg["seed"])
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg["threads"]))
    torch.manual_seed(seed)
    run_name = cfg.get("run_name") or time.strftime("es-%Y%m%d-%H%M%S") + f"-s{seed}"
    run_dir = Path(run_dir) if run_dir is not None else Path(cfg["output_dir"]) / run_name
    ckpt_dir = run_dir / "checkpoints"
    run_dir.mkdir(parents=True, exist_ok=True)

    # ---------------------------------------------------------------- state
    ckpt = None
    if resume:
        path = latest_checkpoint(ckpt_dir)
        if path is None:
            raise FileNotFoundError(f"--resume: no checkpoint in {ckpt_dir}")
        ckpt = load_checkpoint(path)
        if ckpt.get("format") != CKPT_FORMAT:
            raise ValueError(f"{path}: not an ES recipe checkpoint")
    (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))

    es_cfg = ESConfig.from_dict({**cfg["es"], "seed": seed})
    if ckpt is None and cfg.get("init_policy"):
        policy = load_policy(cfg["init_policy"])
        if policy.out_dim != 6:
            raise ValueError(f"init_policy has out_dim {policy.out_dim}; ES needs a 6-output policy")
    else:
        policy = PolicyMLP(out_dim=6, seed=seed, **cfg["policy"])
    es = OpenAIES(policy, es_cfg)
    env_steps, wall_offset, val_steps = int(cfg["train"].get("env_steps_offset", 0) or 0), 0.0, 0
    best: dict[str, Any] = {}
    run_id = None
    if ckpt is not None:
        es.load_state_dict(ckpt["es"])
        env_steps, wall_offset, val_steps = int(ckpt["env_steps"]), float(ckpt["wall_time_s"]), int(ckpt.get("val_env_steps", 0))
        best = dict(ckpt.get("best", {}))
        run_id = ckpt.get("mlflow_run_id")
        torch.set_rng_state(ckpt["torch_rng"])

    task_factory = make_task_factory(cfg["task"], seed)
    task = task_factory()
    validation = Validation(cfg, task)

    # ---------------------------------------------------------------- tracking
    tcfg = cfg["tracking"]
    tracker = TrackingRun(
        experiment=tcfg["experiment"],
        local_dir=run_dir / "tracking",
        run_name=run_name,
        uri=tcfg.get("tracking_uri"),
        run_id=run_id,
        enabled=bool(tcfg.get("enabled", True)),
        tags={"recipe": "es", "stage": "es", "resumed": str(ckpt is not None).lower(), "run_dir": str(run_dir)},
    )
    if ckpt is None:
        tracker.log_params(cfg)
        tracker.log_params({"derived.num_parameters": es.policy.num_parameters(), "derived.env_steps_per_generation": es_cfg.population_size * es_cfg.episodes_per_member * int(getattr(task, "episode_steps", 288))})
    tracker.log_artifact(run_dir / "config.yaml")

    baseline = validation.rule_based()
    if baseline is not None:
        (run_dir / "rule_based_validation.json").write_text(json.dumps(baseline, indent=1))
        tracker.log_dict(baseline, "rule_based_validation.json")

    # ---------------------------------------------------------------- backend
    bcfg = cfg["backend"]
    backend = None
    if bcfg["name"] == "ray":
        from torchrl_bldg.es.ray_backend import RayBackend

        backend = RayBackend(
            es,
            task_factory,
            num_actors=int(bcfg.get("num_actors", 2)),
            address=bcfg.get("address"),
            num_cpus_per_actor=int(bcfg.get("num_cpus_per_actor", 1)),
            init_kwargs={"runtime_env": bcfg["runtime_env"]} if bcfg.get("runtime_env") else None,
        )
    elif bcfg["name"] != "local":
        raise ValueError(f"unknown backend {bcfg['name']!r} (use 'local' or 'ray')")

    tr = cfg["train"]
    total = int(tr["generations"])
    ck_every = int(tr["checkpoint_every"])
    ev_every = int(tr["eval_every"])
    max_wall = tr.get("max_wall_time_s")
    sleep_s = float(tr.get("sleep_per_generation_s", 0.0) or 0.0)
    t_start = time.time()
    wall = lambda: wall_offset + (time.time() - t_start)  # noqa: E731

    val_gen = -1

    def log_validation(step: int) -> dict[str, float]:
        nonlocal val_steps, val_gen
        val_gen = es.generation
        t0 = time.time()
        v = validation.evaluate(es.policy)
        val_steps += int(validation.cases.batch_size[0]) * int(getattr(task, "episode_steps", 288))
        m = {f"val/{k}": x for k, x in v.items()}
        if baseline is not None:
            m.update({f"baseline/rule_based_{k}": x for k, x in baseline.items() if k.startswith("cost")})
        m["time/validation_s"] = time.time() - t0
        m["train/generation"] = es.generation
        m["time/wall_s"] = wall()
        tracker.log_metrics(m, step=step)
        if not best or v["cost"] < best["val_cost"]:
            best.update(val_cost=v["cost"], generation=es.generation, env_steps=step, validation=v)
            save_policy(es.policy, run_dir / "policy_best", meta={"recipe": "es", "generation": es.generation, "env_steps": step, "validation": v})
        return v

    def checkpoint() -> Path:
        payload = {
            "format": CKPT_FORMAT,
            "es": es.state_dict(),
            "generation": es.generation,
            "env_steps": env_steps,
            "val_env_steps": val_steps,
            "wall_time_s": wall(),
            "torch_rng": torch.get_rng_state(),
            "mlflow_run_id": tracker.run_id,
            "best": dict(best),
            "config": json.loads(json.dumps(cfg)),
        }
        path = save_checkpoint(ckpt_dir, es.generation, payload, keep=int(tr.get("keep_checkpoints", 3)))
        if tr.get("log_checkpoints", True):
            tracker.log_artifact(path, "checkpoints")
        return path

    val = None
    if es.generation == 0:
        val = log_validation(env_steps)
    bar = tqdm(total=total, initial=min(es.generation, total), disable=not progress, desc="ES", unit="gen", dynamic_ncols=True)
    ran = 0
    status = "FINISHED"
    stopped = "completed"
    consistent = True  # False while the ES state and the counters are being updated
    try:
        while es.generation < total:
            if max_wall is not None and wall() >= float(max_wall):
                stopped = "max_wall_time"
                break
            if stop_after_generations is not None and ran >= stop_after_generations:
                stopped, status = "stop_after_generations", "KILLED"
                break
            t0 = time.time()
            res = backend.evaluate(es) if backend is not None else es.evaluate(task)
            t_eval = time.time() - t0
            consistent = False
            stats = es.update(res.fitness)
            env_steps += res.env_steps
            consistent = True
            ran += 1
            ep = res.episodes
            m = {f"pop/{k}": v for k, v in stats.items() if k.startswith("fitness")}
            m.update({f"es/{k}": v for k, v in stats.items() if not k.startswith("fitness")})
            for k in ("cost", "discomfort", "energy", "dr_violation"):
                if k in ep.keys():
                    m[f"pop/{k}_mean"] = float(ep.get(k).double().mean())
            m.update(
                {
                    "train/generation": es.generation,
                    "train/env_steps": env_steps,
                    "time/generation_s": time.time() - t0,
                    "time/evaluate_s": t_eval,
                    "time/wall_s": wall(),
                    "time/env_steps_per_s": res.env_steps / max(t_eval, 1e-9),
                }
            )
            if backend is not None:
                m.update({f"ray/{k}": float(v) for k, v in backend.stats.as_dict().items()})
            tracker.log_metrics(m, step=env_steps)
            if es.generation % ev_every == 0 or es.generation == total:
                val = log_validation(env_steps)
            if es.generation % ck_every == 0 or es.generation == total:
                checkpoint()
            bar.update(1)
            bar.set_postfix(_summary_line(val, stats))
            if sleep_s:
                time.sleep(sleep_s)
    except KeyboardInterrupt:  # Ctrl-C or SIGTERM: keep the work done so far
        status, stopped = "KILLED", "interrupted"
        if consistent:  # never checkpoint a half-applied update (resume then uses the last periodic one)
            checkpoint()
    except BaseException:
        tracker.finish("FAILED")
        raise
    finally:
        bar.close()
        if backend is not None:
            backend.shutdown()

    summary: dict[str, Any] = {
        "run_dir": str(run_dir),
        "mlflow_run_id": tracker.run_id,
        "tracking_online": tracker.online,
        "tracking_offline_reason": tracker.offline_reason,
        "stopped": stopped,
        "generation": es.generation,
        "env_steps": env_steps,
        "env_steps_offset": int(tr.get("env_steps_offset", 0) or 0),
        "validation_env_steps": val_steps,
        "wall_time_s": wall(),
        "validation": val,
        "rule_based_validation": baseline,
        "best": best,
    }
    if stopped in ("completed", "max_wall_time"):
        if val is None or val_gen != es.generation:
            val = log_validation(env_steps)
            summary["validation"] = val
        if stopped == "max_wall_time":
            checkpoint()
        pdir = save_policy(es.policy, run_dir / "policy", meta={"recipe": "es", "generation": es.generation, "env_steps": env_steps, "validation": val, "git": git_info()["git.commit"]})
        tracker.log_artifact(pdir, "policy")
        if (run_dir / "policy_best").exists():
            tracker.log_artifact(run_dir / "policy_best", "policy_best")
        summary["policy_dir"] = str(pdir)
        summary["policy_best_dir"] = str(run_dir / "policy_best")
        reg = tcfg.get("register_name")
        if reg and tracker.online and tracker.run_id:
            try:
                if not tracker.flush():  # the artifact must be on the server before registering
                    raise RuntimeError(f"tracking went offline before registering ({tracker.offline_reason})")
                summary["registered"] = _register(reg, tracker, val, tcfg)
            except Exception as e:  # registry trouble never loses the run
                summary["registered"] = {"error": f"{type(e).__name__}: {e}"}
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    tracker.log_artifact(run_dir / "summary.json")
    tracker.finish(status)
    summary["tracking_online"] = tracker.online
    summary["tracking_offline_reason"] = tracker.offline_reason
    return summary


def _register(name: str, tracker: TrackingRun, val: dict[str, float] | None, tcfg: dict[str, Any]) -> dict[str, Any]:
    """Register the run's policy; alias ``last`` always, ``champion`` alias if it is the best so far."""
    client = tracker.client
    version = register_policy(tracker.run_id, name, alias="last", uri=tracker.uri)
    cost = None if val is None else float(val["cost"])
    if cost is not None:
        client.set_model_version_tag(name, version, "val_cost", f"{cost:.6g}")
    alias = tcfg.get("register_alias", "champion")
    promoted = False
    if alias:
        try:
            cur = client.get_model_version_by_alias(name, alias)
            cur_cost = float(cur.tags.get("val_cost", "inf"))
        except Exception:
            cur_cost = math.inf
        if cost is not None and cost < cur_cost:
            client.set_registered_model_alias(name, alias, version)
            promoted = True
    return {"name": name, "version": version, "alias_last": True, "promoted_to": alias if promoted else None}


# ============================================================================ CLI
def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default=str(DEFAULT_CONFIG), help="YAML config (default: recipes/configs/es.yaml)")
    ap.add_argument("--resume", default=None, help="run directory to resume from its latest checkpoint")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar")
    ap.add_argument("overrides", nargs="*", help="dotted.key=value config overrides")
    args = ap.parse_args(argv)

    def _terminate(signum, frame):  # schedulers send SIGTERM: stop like Ctrl-C (checkpoint, close the run)
        raise KeyboardInterrupt(f"signal {signum}")

    signal.signal(signal.SIGTERM, _terminate)
    if args.resume:
        saved = Path(args.resume) / "config.yaml"
        cfg = apply_overrides(yaml.safe_load(saved.read_text()), args.overrides)
        summary = train(cfg, run_dir=args.resume, resume=True, progress=not args.no_progress)
    else:
        cfg = load_config(args.config, args.overrides)
        summary = train(cfg, progress=not args.no_progress)
    print(json.dumps({k: summary[k] for k in ("run_dir", "generation", "env_steps", "wall_time_s", "stopped", "tracking_online")}, default=str))
    return summary


if __name__ == "__main__":
    sys.exit(0 if main() else 1)
