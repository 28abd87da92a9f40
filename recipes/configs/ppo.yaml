# Stage 2: PPO on the default building (recipes/ppo.py), fine-tuning an ES policy or from scratch.
# python recipes/ppo.py init_policy=models:/bldg-es@champion ppo.actor_lr=5e-6
defaults:
  - ppo_schema              # the dataclass schema (recipes/ppo.py PPORecipeConfig): key names, types, ranges
  - _self_
seed: 0
run_name: null              # default: ppo-<date>-<time>-s<seed>
output_dir: outputs/ppo     # run folder: <output_dir>/<run_name>
threads: 1                  # torch intra-op threads (1 is robust on a shared 2-core machine; null = torch default)
init_policy: null           # warm start: an ES policy (models:/bldg-es@champion, a policy dir, a checkpoint) or a PPO policy; null = from scratch

task:
  name: building            # PPO trains on the building env (BuildingEnv, shipped Tampa data)
  dataset: null             # building dataset folder (default: the shipped one)
  init_noise_std: 0.0       # K, noise on the initial zone temperatures of training episodes
  rom_ensemble: null        # train over a ROM ensemble (one member per episode): dataset (its rom_ensemble.json) or a file

model:                      # PPOActorCritic (torchrl_bldg/modules/ppo.py)
  hidden: [256, 128, 128, 64, 64, 32, 16]   # from scratch only (a warm start takes the ES architecture)
  init_std: 0.1             # initial exploration sigma in normalized action units (the box is [-1, 1]; paper IV-C)
  value_output_std: 1.0     # normc row norm of the fresh value head

ppo:                        # torchrl_bldg.ppo.PPOConfig (the loop: recipes/ppo.py)
  num_envs: 64              # episodes per batch (degree of parallelism, paper Fig. 3)
  steps_per_env: 288        # steps per env per batch (288 = one whole day, every batch = num_envs days)
  epochs: 4                 # passes over each batch
  minibatch_size: 2048      # samples per gradient step (a random permutation of the batch, without replacement)
  gamma: 0.99
  gae_lambda: 0.95
  gae_every_epoch: false    # recompute GAE with the current critic before every epoch (default: once per batch, as SB3)
  clip_epsilon: 0.2
  actor_lr: 5.0e-5          # alpha_2 (paper: 5e-6). 5e-5 = the issue probe; measured here it improves non-DR days, 3e-4 diverged (KL 2.6)
  critic_lr: 1.0e-3
  adam_eps: 1.0e-5
  max_grad_norm: 0.5        # per network; 0 disables clipping
  entropy_coeff: 0.0
  critic_coeff: 1.0
  loss_critic_type: l2      # l2 | smooth_l1 | l1
  normalize_advantage: true # per minibatch
  reward_scale: 0.01        # PPO reward = -cost * reward_scale (fixed and recorded; DR-day costs reach ~1.5e4/day)
  value_warmup_batches: 5   # critic-only batches before the actor is updated
  num_workers: 1            # > 1: MultiSyncCollector with num_envs/num_workers envs per process (not exactly resumable)

train:
  total_env_steps: 2800000  # PPO env frames (validation excluded); rounded up to whole batches
  max_wall_time_s: null     # stop (with a checkpoint and the final policy) after this much wall time
  eval_every: 2             # batches between validations
  eval_every_env_steps: null  # instead: validate each time the PPO frames cross a multiple of this (same validation cost at any ppo.num_envs; Fig. 3)
  checkpoint_every: 5       # batches between checkpoints (actor-critic, optimizers, RNGs, counters)
  keep_checkpoints: 3
  log_checkpoints: false    # also log each checkpoint to MLflow (6 MB each)
  env_steps_offset: null    # start the env-step axis here; null: where init_policy was saved (its meta env_steps; 0 from scratch), so the curves join (paper Fig. 2)
  snapshot_env_steps: null  # [N, ...]: save the policy to snapshots/steps<N>/ when this run's env steps reach N (analysis.compute_curve)

validation:                 # the ES protocol: fixed training days, each without DR and with one DR event (dr_seed)
  days: [[7, 2], [7, 7], [7, 10], [7, 14], [7, 17], [7, 21], [7, 24], [7, 29]]
  dr_seed: 7
  n_cases: 16               # toy tasks only

tracking:
  enabled: true
  tracking_uri: null        # null: $MLFLOW_TRACKING_URI or sqlite:///mlruns/mlflow.db
  experiment: bldg-ppo
  register_name: bldg-ppo   # registered model name (null: do not register)
  register_alias: champion  # best validation cost over the model's versions (same protocol)
