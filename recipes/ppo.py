"""Stage 2: PPO on the five-zone building, fine-tuning an ES policy or from scratch (PROBLEM.md §4, paper Figs. 2–3).

Usage (from the repository root)::

    python recipes/ppo.py init_policy=models:/bldg-es@champion     # fine-tune the ES champion
                                                                    # (the curve continues on its env-step axis)
    python recipes/ppo.py                                           # PPO from scratch
    python recipes/ppo.py --resume outputs/ppo/<run_name>           # exact resume after a kill
    python recipes/ppo.py --help                                    # every config key
    # paper Fig. 3: PPO from scratch at several degrees of parallelism under one wall-time budget
    python recipes/ppo.py -m ppo.num_envs=1,8,64,512 ppo.actor_lr=3e-4 train.total_env_steps=100000000 \\
        train.max_wall_time_s=75 train.eval_every_env_steps=4608 tracking.register_name=null \\
        'run_name=scratch${ppo.num_envs}'

One iteration: collect ``ppo.num_envs`` whole days with the exploring policy, GAE once, ``ppo.epochs``
passes of ``ClipPPOLoss`` minibatch steps (the critic only in the first ``ppo.value_warmup_batches``
batches), log, validate. A warm-started actor acts exactly like its ES policy. The best policy is
registered as ``bldg-ppo``. SIGTERM / Ctrl-C: checkpoint, exit 143 / 130.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path

import torch
from configs.schema import PPORecipeConfig  # types, ranges, defaults (configs/ppo.yaml: changes)
from ppo_utils import DIAGNOSTICS, make_actor_critic, make_collector, make_loss
from utils import make_env, make_validation, resolve_env_steps_offset

from torchrl_bldg.envs import T_STEPS
from torchrl_bldg.harness import RecipeRun, run_cli, training_main
from torchrl_bldg.harness import load_config as _load_config
from torchrl_bldg.ppo import PPOConfig, clip_grad_norms

DEFAULT_CONFIG = Path(__file__).resolve().parent / "configs" / "ppo.yaml"
CKPT_FORMAT = "torchrl_bldg.ppo.recipe/2"
TERMS = ("cost", "discomfort", "energy", "dr_violation")


def load_config(path: str | Path = DEFAULT_CONFIG, overrides=(), saved=None) -> PPORecipeConfig:
    return _load_config(path, overrides, saved)


def update(data, advantage, loss_fn, optim, p: PPOConfig, warmup: bool) -> dict[str, float]:
    """``p.epochs`` passes of ``ClipPPOLoss`` minibatch steps over one batch ``[num_envs, T]`` whose
    ``advantage`` / ``value_target`` GAE wrote (``p.gae_every_epoch``: GAE again, with the current
    critic, before every later epoch); the critic only in ``warmup``. The mean diagnostics."""
    keys = [*loss_fn.actor_network.in_keys, "action", "action_log_prob", "advantage", "value_target"]
    sums = dict.fromkeys((*DIAGNOSTICS.values(), "grad_norm_actor", "grad_norm_critic"), 0.0)
    n = 0
    for epoch in range(p.epochs):
        if epoch and p.gae_every_epoch:
            with torch.no_grad():
                advantage(data)
        if epoch == 0 or p.gae_every_epoch:
            flat = data.select(*keys).reshape(-1)  # only the keys the loss reads
        shuffled = flat[torch.randperm(flat.numel())]  # one gather per epoch; the minibatches are its slices
        for mb in shuffled.split(p.minibatch_size):
            loss = loss_fn(mb)
            total = loss["loss_critic"] if warmup else loss["loss_critic"] + loss["loss_objective"]
            if "loss_entropy" in loss.keys() and not warmup:
                total = total + loss["loss_entropy"]
            optim.zero_grad(set_to_none=True)
            total.backward()
            grad_actor, grad_critic = clip_grad_norms(optim, p.max_grad_norm)  # no actor gradient in warm-up
            optim.step()
            for k, name in DIAGNOSTICS.items():
                sums[name] += float(loss[k].detach().mean()) if k in loss.keys() else math.nan
            sums["grad_norm_actor"] += grad_actor
            sums["grad_norm_critic"] += grad_critic
            n += 1
    return {**{k: v / n for k, v in sums.items()}, "advantage_std": float(flat["advantage"].std())}


def train(cfg: PPORecipeConfig, run_dir=None, resume=False, progress=True, stop_after=None, parent_run_id=None) -> dict:
    """Run (or resume) PPO; returns the summary (also ``summary.json``). ``stop_after``: stop, as if
    killed, after this many batches of this call (tests, time slices)."""
    resolve_env_steps_offset(cfg)
    p = cfg.ppo
    with RecipeRun("ppo", cfg, run_dir, resume, ckpt_format=CKPT_FORMAT) as run:
        ac, source = make_actor_critic(cfg, run.state)
        collector, env = make_collector(cfg, ac)  # env: the single-process collector's env (its draws resume)
        advantage, loss_fn, optim = make_loss(ac, p)
        if run.resumed:  # weights, optimizer, the env's episode draws (the torch RNG: RecipeRun)
            ac.load_state_dict(run.state["actor_critic"])
            optim.load_state_dict(run.state["optimizer"])
            if env is not None:
                env.generator.set_state(run.state["env_rng"])
        run.meta["init"] = source

        def state() -> dict:
            rng = None if env is None else env.generator.get_state()
            weights = {"actor_critic": ac.state_dict(), "actor_critic_config": ac.config(), "source": source}
            return {**weights, "optimizer": optim.state_dict(), "env_rng": rng}

        validation = make_validation(cfg.validation, make_env(cfg.task, cfg.seed, obs=cfg.obs))
        info = {"num_parameters": ac.num_parameters(), "frames_per_batch": p.frames_per_batch, "init": source}
        tags = {"stage": "ppo", **info}  # the analysis finds the two-stage PPO child by its stage (Fig. 2)
        n_batches = -(-cfg.train.total_env_steps // p.frames_per_batch)
        run.start(n_batches, validation, ac, state, tags=tags, params=info, parent_run_id=parent_run_id)
        batches = iter(collector)
        try:
            for it in run.iterations("batch", progress, stop_after, show=["train/episode_cost", "ppo/kl"]):
                t0 = time.time()
                data = next(batches)  # [num_envs, steps_per_env]: num_envs days of the exploring policy
                with torch.no_grad():
                    advantage(data)  # GAE(gamma, lambda) once, with the critic that saw the batch
                t_collect = time.time() - t0
                for group, lr in zip(optim.param_groups, p.lrs_at(it, n_batches)):  # ppo.lr_schedule
                    group["lr"] = lr
                # critic-only batches first: a warm-started actor would follow noisy advantages
                stats = update(data, advantage, loss_fn, optim, p, warmup=it < p.value_warmup_batches)
                if env is None:
                    collector.update_policy_weights_()  # multi-process collector: the new weights to the workers
                run.env_steps += data.numel()
                day = "episode" if p.steps_per_env == T_STEPS else "batch"  # per env: a whole day, or a part of one
                m = {f"ppo/{k}": v for k, v in stats.items()}
                m |= {f"train/{day}_{k}": float(data["next", k].double().sum(-1).mean()) for k in TERMS}
                m |= {"ppo/entropy": ac.entropy(), "ppo/std_mean": float(ac.std().mean())}
                m |= {"ppo/value_warmup": float(it < p.value_warmup_batches), "time/collect_s": t_collect}
                m |= {"ppo/actor_lr": optim.param_groups[0]["lr"], "ppo/critic_lr": optim.param_groups[1]["lr"]}
                run.log({**m, "time/batch_s": time.time() - t0})
        finally:
            collector.shutdown()
        run.end({"batches": run.iteration, "ppo_env_steps": run.env_steps - run.offset, "init": source})
    return run.summary


main = training_main(train, "batches")

if __name__ == "__main__":
    sys.exit(run_cli(main, DEFAULT_CONFIG, __doc__))
