# DPC: the shared policy MLP trained by backpropagation through the differentiable ROM rollout
# (recipes/dpc.py). From scratch by default; ES -> DPC (global then gradient local search):
#   python recipes/dpc.py init_policy=models:/bldg-es@champion
defaults:
  - dpc_schema              # the dataclass schema (recipes/dpc.py DPCRecipeConfig): key names, types, ranges
  - _self_
seed: 0
run_name: null              # default: dpc-<date>-<time>-s<seed>
output_dir: outputs/dpc     # run folder: <output_dir>/<run_name>
threads: 1                  # torch intra-op threads (1 is robust on a shared 2-core machine; null = torch default)
init_policy: null           # warm start: models:/<name>@<alias>, runs:/<id>/policy, a policy dir or a checkpoint

task:
  name: building            # DPC needs the differentiable building env (building)
  dataset: null             # building dataset folder (default: the shipped one)
  init_noise_std: 0.0       # K, noise on the initial zone temperatures of training episodes
  rom_ensemble: null        # train over a ROM ensemble (one member per episode): dataset (its rom_ensemble.json) or a file

policy:                     # the shared MLP [108, 256, 128, 128, 64, 64, 32, 16, 6], tanh
  hidden: [256, 128, 128, 64, 64, 32, 16]
  init: normc               # normc | torch
  output_std: 0.01

dpc:
  lr: 1.0e-3                # Adam step size at the start (after warm-up)
  lr_final: 1.0e-4          # step size at the end of the schedule
  schedule: cosine          # cosine | linear | constant
  warmup_steps: 10          # linear warm-up from lr/10
  steps: 400                # gradient steps (each: episodes_per_step fresh July days, BPTT over 288 steps)
  episodes_per_step: 128    # training episodes per gradient step (train-mode draws: July days, paper DR distribution)
  grad_clip: 1.0            # max global gradient norm (null: none)
  bptt_truncation: null     # detach the zone temperatures every k steps (null: full-day BPTT)
  cost_scale: 0.01          # loss = cost_scale * mean daily cost
  weight_decay: 0.0         # AdamW decoupled weight decay (0: Adam)
  adam_beta1: 0.9
  adam_beta2: 0.999
  adam_eps: 1.0e-8

train:
  max_wall_time_s: null     # stop (with a checkpoint and the final policy) after this much wall time
  eval_every: 10            # gradient steps between validations
  checkpoint_every: 20      # gradient steps between checkpoints (policy, Adam, schedule, env generator, RNG, counters)
  keep_checkpoints: 3
  log_checkpoints: true
  env_steps_offset: null    # start the env-step axis here; null: where init_policy was saved (its meta env_steps; 0 from scratch), so the curves join (paper Fig. 2)
  snapshot_env_steps: null  # [N, ...]: save the policy to snapshots/steps<N>/ when this run's env steps reach N (analysis.compute_curve)

validation:                 # the same fixed training days as ES and PPO, each without DR and with one DR event
  days: [[7, 2], [7, 7], [7, 10], [7, 14], [7, 17], [7, 21], [7, 24], [7, 29]]
  dr_seed: 7
  n_cases: 16               # toy tasks only

tracking:
  enabled: true
  tracking_uri: null        # null: $MLFLOW_TRACKING_URI or the project's mlruns/ store
  experiment: bldg-dpc
  register_name: bldg-dpc   # registered model name (null: do not register)
  register_alias: champion  # moved to this run's best version when its validation cost is the best so far
