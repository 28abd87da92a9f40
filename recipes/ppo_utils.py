"""The pieces of the PPO recipe (TorchRL sota-implementations style ``make_*``):

* :func:`make_collector` — a TorchRL ``Collector`` over one batched train-mode ``BuildingEnv``
  (``ppo.num_envs`` days per batch, lean: no physical piece keys), or a ``MultiSyncCollector``
  over ``ppo.num_workers`` processes; the reward of each batch is scaled by a ``RewardScaling`` transform;
* :func:`make_actor_critic` — the :class:`~torchrl_bldg.modules.ppo.PPOActorCritic`: a warm
  start from ``init_policy`` (an ES/DPC ``PolicyMLP``: exact copy; a PPO policy: continued), the
  checkpoint's architecture on resume, or fresh from ``model`` (PPO from scratch, paper Fig. 3);
* :func:`make_loss` — ``GAE`` (:class:`torchrl_bldg.ppo.BatchGAE`), ``ClipPPOLoss`` and one Adam with a
  parameter group per network.
"""

from __future__ import annotations

from typing import Any

import torch
from utils import load_init_policy, make_env_factory  # recipes/utils.py (beside the script: on sys.path)

from torchrl_bldg.ppo import BatchGAE

#: ClipPPOLoss outputs -> MLflow names (ppo/<name>)
DIAGNOSTICS = {
    "loss_objective": "loss_objective",
    "loss_critic": "value_loss",
    "kl_approx": "kl",
    "clip_fraction": "clip_fraction",
}
DIAGNOSTICS |= {"explained_variance": "explained_variance"}


def make_collector(cfg: Any, ac):
    """``(collector, base env or None)``: ``ppo.num_envs`` whole days per batch, reset every batch.
    The collecting policy is the stochastic actor."""
    from torchrl.collectors import Collector, MultiSyncCollector
    from torchrl.envs import RewardScaling

    p, per = cfg.ppo, cfg.ppo.num_envs // cfg.ppo.num_workers
    factories = [
        make_env_factory(cfg.task, cfg.seed + 1000 * w, per, stepping=True, obs=cfg.obs, physical_pieces=False)
        for w in range(p.num_workers)
    ]
    # the PPO reward is -cost * reward_scale: TorchRL's transform, applied to each collected batch
    kw = dict(frames_per_batch=p.frames_per_batch, total_frames=-1, reset_at_each_iter=True)
    kw["postproc"] = RewardScaling(loc=0.0, scale=p.reward_scale, in_keys=[("next", "reward")])
    if p.num_workers == 1:
        env = factories[0]()
        # one device for env, policy and storage: no per-step cast of the carrier
        kw |= dict(device=env.device, track_traj_ids=False, auto_register_policy_transforms=False)
        return Collector(env, ac.actor, **kw), env
    return MultiSyncCollector(factories, ac.actor, cat_results="stack", **kw), None


def make_actor_critic(cfg: Any, checkpoint: dict | None = None):
    """``(actor_critic, source)`` — ``source`` says where it came from (for the logs)."""
    from torchrl_bldg.modules import PolicyMLP, PPOActorCritic, make_ppo_actor_critic

    m = cfg.model
    if checkpoint is not None:  # the run's own architecture (a warm start took the ES one); the weights follow
        return PPOActorCritic.from_config(checkpoint["actor_critic_config"]), checkpoint["source"]
    if cfg.init_policy:
        pol = load_init_policy(cfg)
        if isinstance(pol, PPOActorCritic):
            return pol.train(), f"ppo:{cfg.init_policy}"
        if not isinstance(pol, PolicyMLP) or pol.out_dim != 6:
            raise ValueError(
                f"init_policy={cfg.init_policy}: a {type(pol).__name__}; PPO "
                "warm-starts from a 6-output PolicyMLP or a PPOActorCritic"
            )
        return make_ppo_actor_critic(
            pol, init_std=m.init_std, value_output_std=m.value_output_std, seed=cfg.seed
        ), f"es:{cfg.init_policy}"
    kw = dict(init_std=m.init_std, hidden=tuple(m.hidden), value_output_std=m.value_output_std, seed=cfg.seed)
    return make_ppo_actor_critic(None, obs=cfg.obs.spec(), **kw), "scratch"


def make_loss(ac, p):
    """``(advantage, loss, optimizer)``: GAE(γ, λ) on the critic, ClipPPOLoss, and Adam with the
    actor (loc network + log σ) and the critic as two parameter groups (``actor_lr``, ``critic_lr``);
    PyTorch's fused Adam kernel (the same update as the ``foreach`` one up to float rounding, a sixth
    of its time per step)."""
    from torchrl.objectives import ClipPPOLoss

    advantage = BatchGAE(ac.critic, gamma=p.gamma, lmbda=p.gae_lambda)
    loss = ClipPPOLoss(
        ac.actor,
        ac.critic,
        clip_epsilon=p.clip_epsilon,
        entropy_bonus=p.entropy_coeff > 0,
        entropy_coeff=p.entropy_coeff or None,
        critic_coeff=p.critic_coeff,
        loss_critic_type=p.loss_critic_type,
        normalize_advantage=p.normalize_advantage,
        functional=False,  # the modules as they are: no per-call parameter swapping (nothing here needs it)
    )
    actor_params = [*ac.loc_net.parameters(), *ac.scale_module.parameters()]
    groups = [
        {"params": actor_params, "lr": p.actor_lr},
        {"params": list(ac.value_net.parameters()), "lr": p.critic_lr},
    ]
    return advantage, loss, torch.optim.Adam(groups, eps=p.adam_eps, fused=True)
